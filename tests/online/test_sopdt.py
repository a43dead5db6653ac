"""Online SOPDT + delay: exact ZOH mapping, recovery on the simulated linear knee, freezing, change tracking."""

import dataclasses
import math

import numpy as np
import pytest

from workbench.ident.sopdt import sopdt_discrete
from workbench.online.sopdt import (OnlineSopdt, discrete_to_sopdt, sopdt_to_regression, start_scales,
                                    to_physical)
from workbench.online.track import CusumDetector, run_online
from workbench.params import Sopdt, reduce, retuned_build
from workbench.signals import multisine
from workbench.sim import Replay, knee_plant, simulate

DT = 1e-3
TRUE = reduce(retuned_build()).sopdt()


@pytest.mark.parametrize("model", [
    Sopdt(5.867, 65.0, 4072.0, 7.3e-3), Sopdt(2.0, 300.0, 40000.0, 0.1e-3), Sopdt(1.0, 10.0, 100.0, 12.5e-3),
    Sopdt(1.0, 400.0, 30000.0, 3e-3),  # real poles
])
def test_regression_parameters_map_back_exactly(model):
    # reference: the forward map is ident.sopdt.sopdt_discrete (exact ZOH with fractional delay)
    theta, m = sopdt_to_regression(model, dt_s=DT)
    num, den = sopdt_discrete(model, dt_s=DT)
    np.testing.assert_allclose(theta[2:] * DT**2, num[m + 1:m + 4] if num.size >= m + 4 else
                               np.r_[num[m + 1:], 0.0], rtol=1e-12)
    b0, a1, a0, delay, valid = discrete_to_sopdt(theta, m, dt_s=DT)
    assert valid
    assert (b0, a1, a0) == pytest.approx((model.b0, model.a1, model.a0), rel=1e-9)
    # the tap centroid is linear in f to 3e-5 samples for the knee, 3e-4 for the fast model1
    assert delay * DT == pytest.approx(model.delay_s, abs=1e-3 * DT)


def test_a_negative_real_pole_has_no_continuous_equivalent():
    # z² + 0.5 z − 0.5 = (z + 1)(z − 0.5): z = −1 is not e^{s·dt} for any real s-plane pair
    a1d, a2d = 0.5, -0.5
    theta = [(1 + a1d + a2d) / DT**2, (1 - a2d) / DT, 1.0, 1.0, 0.0]
    assert discrete_to_sopdt(theta, 3, dt_s=DT)[4] is False


def linear_knee(delay_s, *, noise_m=0.0, seconds=6, seed=0):
    """Multisine on the linear 2nd-order knee (the SOPDT is then the true model)."""
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=seconds // 2, rms=1.0, seed=seed)
    p = dataclasses.replace(retuned_build(), delay_s=delay_s, lvdt_noise_m=noise_m, lvdt_resolution_m=0.0)
    res = simulate(knee_plant(p, order=2, friction=False), Replay(ms.u), np.zeros(ms.u.size), seed=seed)
    return ms.u, res.output("lvdt")[0]


def run(u, y, **options):
    est = OnlineSopdt(dt_s=DT, **options)
    for k in range(u.size):
        est.update(u[k], y[k])
    return est


@pytest.mark.parametrize("delay_s", [7e-3, 7.4e-3, 12.3e-3])
def test_noise_free_linear_knee_gives_the_model_and_the_fractional_delay(delay_s):
    # reference: the simulator's exact fractional-delay ZOH plant, reduce(retuned_build()).sopdt();
    # 0.2 %: what the prior on the taps' curvature (module docstring) leaves with a finite memory
    u, y = linear_knee(delay_s, noise_m=0.0)
    e = run(u, y).estimate()
    assert e.valid and e.excited
    for k in ("b0", "a1", "a0"):
        assert getattr(e, k) == pytest.approx(getattr(TRUE, k), rel=2e-3), k
    assert e.delay_s == pytest.approx(delay_s, abs=0.01 * DT)  # a hundredth of a sample


def test_noisy_linear_knee_within_half_a_percent_and_a_twentieth_of_a_sample():
    # 1 µm LVDT noise (the rig's): the prefilter keeps the equation-error bias small
    u, y = linear_knee(7.4e-3, noise_m=1e-6, seconds=8, seed=3)
    e = run(u, y).estimate()
    for k in ("b0", "a1", "a0"):
        assert getattr(e, k) == pytest.approx(getattr(TRUE, k), rel=5e-3), k
    assert e.delay_s == pytest.approx(7.4e-3, abs=0.05 * DT)


def test_the_prefilter_is_what_removes_the_noise_bias():
    # the same noisy data without the band-pass: equation-error bias of several percent on a1
    u, y = linear_knee(7e-3, noise_m=1e-6, seconds=6, seed=4)
    with_filter = run(u, y).estimate()
    without = run(u, y, band_hz=None, freeze=False).estimate()  # unfiltered, the monitor would freeze it
    assert abs(with_filter.a1 / TRUE.a1 - 1) < 0.01
    assert abs(without.a1 / TRUE.a1 - 1) > 0.03


def switched_plant(models, switch_k, u, *, noise_m, seed=0):
    """Exact ZOH difference equations, the coefficients switched at ``switch_k`` (a plant change)."""
    rng = np.random.default_rng(seed)
    coeffs = [sopdt_discrete(m, dt_s=DT) for m in models]
    y = np.zeros(u.size)
    for k in range(u.size):
        num, den = coeffs[0] if k < switch_k else coeffs[1]
        acc = sum(num[j] * u[k - j] for j in range(num.size) if k - j >= 0 and num[j] != 0.0)
        acc -= sum(den[j] * y[k - j] for j in (1, 2) if k - j >= 0)
        y[k] = acc
    return y + noise_m * rng.standard_normal(u.size)


def test_a_stiffness_change_is_detected_and_tracked_within_a_second():
    before = Sopdt(TRUE.b0 * 0.67, TRUE.a1, TRUE.a0 * 1.71, 7e-3)  # ~ the 180e3 N/m spring
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=5, rms=1.0, seed=5)
    y = switched_plant([before, TRUE], 5000, ms.u, noise_m=1e-6)
    tr = run_online(OnlineSopdt(dt_s=DT), ms.u, y, dt_s=DT, detector=CusumDetector(dt_s=DT))
    assert len(tr.change_times_s) == 1 and abs(tr.change_times_s[0] - 5.0) < 0.05
    e = tr.estimates.set_index("time")
    at = e.index[np.searchsorted(e.index, 4.9)]
    assert e.loc[at, "a0"] == pytest.approx(before.a0, rel=0.01)
    late = e[e.index >= 6.0]  # from 1 s after the change on
    assert np.all(np.abs(late["a0"] / TRUE.a0 - 1) < 0.02)
    assert np.all(np.abs(late["delay_s"] - 7e-3) < 0.1 * DT)


def test_a_single_sine_freezes_the_estimate_instead_of_drifting():
    # 4 s multisine, then 6 s of a 4 Hz sine (two directions of five excited)
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=2, rms=1.0, seed=6)
    t = np.arange(6000) * DT
    u = np.r_[ms.u, 1.0 * np.sin(2 * np.pi * 4 * t)]
    y = switched_plant([TRUE, TRUE], 0, u, noise_m=1e-6, seed=6)
    frozen = OnlineSopdt(dt_s=DT, scheme="exponential", forgetting=0.998)
    drifting = OnlineSopdt(dt_s=DT, scheme="exponential", forgetting=0.998, freeze=False)
    at_freeze = None
    for k in range(u.size):
        frozen.update(u[k], y[k])
        drifting.update(u[k], y[k])
        if at_freeze is None and k > 4000 and frozen.frozen:
            at_freeze, k_freeze = frozen.estimate(), k
            trace_at_freeze = float(drifting.bank.covariance_trace.max())
    end = frozen.estimate()
    assert at_freeze is not None and k_freeze < 7000  # the window lost the information within 3 s
    assert not end.excited and end.n_updates == at_freeze.n_updates
    assert (end.b0, end.a1, end.a0, end.delay_s) == (at_freeze.b0, at_freeze.a1, at_freeze.a0, at_freeze.delay_s)
    assert end.a0 == pytest.approx(TRUE.a0, rel=0.01)  # and it froze at the right values
    # the same estimator without the freeze winds its covariance up in the unexcited directions
    assert float(drifting.bank.covariance_trace.max()) > 100 * trace_at_freeze


def test_nothing_is_estimated_before_any_excitation():
    t = np.arange(3000) * DT
    u = np.sin(2 * np.pi * 4 * t)
    est = run(u, switched_plant([TRUE, TRUE], 0, u, noise_m=1e-6))
    e = est.estimate()
    assert e.n_updates == 0 and not e.excited and math.isnan(e.a0)


@pytest.mark.parametrize("spring", [70.6e3, 180e3])
def test_to_physical_with_the_gain_known_finds_the_spring(spring):
    # reference: the reduced model of the knee with that spring (params.reduce)
    p = retuned_build().with_spring(spring)
    red = reduce(p)
    phys = to_physical(red.sopdt(), input_gain_nm_per_a=p.torque_per_amp_nm, params=retuned_build())
    assert phys.stiffness_nm_per_rad == pytest.approx(red.stiffness_nm_per_rad, rel=1e-9)
    assert phys.inertia_kgm2 == pytest.approx(red.inertia_kgm2, rel=1e-9)
    assert phys.spring_n_per_m == pytest.approx(spring, rel=1e-9)


@pytest.mark.parametrize("kw, match", [
    (dict(delay_range_s=(0.02, 0.01)), "delay_range_s"),
    (dict(band_hz=(10.0, 600.0)), "band_hz"),
    (dict(forgetting=1.0), "forgetting"),
    (dict(scheme="kalman", forgetting=0.99), "forgetting"),
    (dict(process_noise=1e-3), "process_noise"),
    (dict(scheme="unknown"), "scheme"),
    (dict(nominal=Sopdt(1.0, -1.0, 1.0)), "nominal"),
    (dict(y_scale=0.0), "y_scale"),
    (dict(noise_std=-1.0), "noise_std"),
])
def test_bad_options_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        OnlineSopdt(dt_s=DT, **kw)


def test_start_scales_give_the_gain_of_a_record_made_by_the_nominal_model():
    # reference: y = G u exactly (the same exact-ZOH difference equation, zero initial state), so
    # with both band-passed by the same linear filter rms(y_f) / rms(G1 u_f) is b0 to rounding;
    # the u and y scales are the band-passed RMS, computed here with scipy on the same window
    import scipy.signal

    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=2, rms=1.0, seed=1)
    model = Sopdt(3.0, TRUE.a1, TRUE.a0, TRUE.delay_s)
    num, den = sopdt_discrete(model, dt_s=DT)
    y = scipy.signal.lfilter(num, den, ms.u)
    sc = start_scales(ms.u, y, dt_s=DT, band_hz=(1.0, 60.0), window_s=2.0, nominal=model)
    assert sc.n_samples == 2000 and sc.window_s == pytest.approx(2.0)
    assert sc.b0 == pytest.approx(3.0, rel=1e-9)
    sos = scipy.signal.butter(2, [1.0, 60.0], btype="bandpass", fs=1000, output="sos")
    zi = scipy.signal.sosfilt_zi(sos)
    for got, x in ((sc.u_rms, ms.u[:2000]), (sc.y_rms, y[:2000])):
        xf = scipy.signal.sosfilt(sos, x, zi=zi * x[0])[0]
        assert got == pytest.approx(np.sqrt(np.mean(xf**2)), rel=1e-12)
    # units: u in mA and y in mm scale the RMS by 1e3 each and b0 not at all
    sc2 = start_scales(1e3 * ms.u, 1e3 * y, dt_s=DT, band_hz=(1.0, 60.0), window_s=2.0, nominal=model)
    assert (sc2.u_rms, sc2.y_rms, sc2.b0) == pytest.approx((1e3 * sc.u_rms, 1e3 * sc.y_rms, sc.b0), rel=1e-12)
    with pytest.raises(ValueError, match="input has no signal"):
        start_scales(np.ones(3000), y[:3000], dt_s=DT)


def test_scales_leave_a1_a0_delay_alone_and_scale_b0():
    # the estimator on (c_u·u, c_y·y) with u_scale, y_scale multiplied by c_u, c_y and the nominal b0
    # by c_y/c_u sees the same normalised samples (to rounding): the same a1, a0, delay, b0·c_y/c_u
    # (rel 1e-9: rounding, 1e-16, through the estimator's conditioning; measured <= 1e-13)
    u, y = linear_knee(7.2e-3, noise_m=1e-6, seconds=4)
    a = run(u, y, u_scale=0.9, y_scale=1e-3, noise_std=1e3, nominal=TRUE)
    nominal = Sopdt(TRUE.b0 * 50.0 / 1e-2, TRUE.a1, TRUE.a0, TRUE.delay_s)
    b = run(1e-2 * u, 50.0 * y, u_scale=0.9e-2, y_scale=50e-3, noise_std=1e3, nominal=nominal)
    ea, eb = a.estimate(), b.estimate()
    assert ea.valid and a.n_updates == b.n_updates > 0.9 * u.size
    assert (eb.a1, eb.a0, eb.delay_s) == pytest.approx((ea.a1, ea.a0, ea.delay_s), rel=1e-9)
    assert eb.b0 == pytest.approx(ea.b0 * 50.0 / 1e-2, rel=1e-9)
    # without the scales the second record is judged against the knee's b0, 5000 times off
    c = run(1e-2 * u, 50.0 * y, noise_std=1e3)
    assert c.n_updates < 0.1 * u.size or abs(c.estimate().a1 / ea.a1 - 1) > 1e-3
