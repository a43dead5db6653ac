"""Properties of the online SOPDT's mappings and start-up scales (workbench.online.sopdt), for mutation testing.

References: the exact ZOH discretisation (workbench.ident.sopdt.sopdt_discrete) as the forward map;
its whole-sample delay m = ⌊τ/dt⌋ (the first nonzero tap is u[k − m − 1]); the prior's tap
structure ψ = T·B (tap sum, asymmetry, curvature: the function's docstring) with the stated
standard deviations; the RMS of a band-passed signal; the physical mapping of
workbench.ident.physical with the spring the estimate implies, a0/b0 = S_m·n/gain.
"""

import math

import numpy as np
import pytest
import scipy.signal

from workbench.errors import FitError
from workbench.ident.physical import physical_from_sopdt
from workbench.ident.sopdt import sopdt_discrete
from workbench.online.sopdt import (
    SopdtEstimate,
    StartScales,
    _structured_covariance,
    discrete_to_sopdt,
    sopdt_to_regression,
    start_scales,
    to_physical,
)
from workbench.params import REPORT_SOPDT, Sopdt, reduce, retuned_build
from workbench.signals import multisine

DT = 1e-3


@pytest.mark.parametrize("delay_s, m", [(0.0, 0), (0.4e-3, 0), (1e-3, 1), (2.5e-3, 2), (7.3e-3, 7), (19.9e-3, 19)])
def test_the_whole_sample_delay_is_the_floor_of_the_delay(delay_s, m):
    theta, got = sopdt_to_regression(Sopdt(5.867, 65.0, 4072.0, delay_s), dt_s=DT)
    assert got == m
    b0, a1, a0, delay, valid = discrete_to_sopdt(theta, m, dt_s=DT)
    assert valid and delay == pytest.approx(delay_s / DT, abs=2e-3)


def test_regression_parameters_are_the_conditioned_difference_equation():
    # A0 = (1 + a1d + a2d)/dt², A1 = (1 − a2d)/dt, Bj = cj/dt² (module docstring) from the exact ZOH model
    model = Sopdt(5.867, 65.0, 4072.0, 3.4e-3)
    num, den = sopdt_discrete(model, dt_s=DT)
    theta, m = sopdt_to_regression(model, dt_s=DT)
    assert m == 3
    np.testing.assert_allclose(theta[:2], [(1 + den[1] + den[2]) / DT**2, (1 - den[2]) / DT], rtol=1e-12)
    np.testing.assert_allclose(theta[2:], num[4:7] / DT**2, rtol=1e-12)
    # A0 ≈ a0, A1 ≈ a1, ΣB ≈ b0 (every parameter of the size of its continuous counterpart)
    assert theta[0] == pytest.approx(model.a0, rel=0.05) and theta[1] == pytest.approx(model.a1, rel=0.05)
    assert theta[2:].sum() == pytest.approx(model.b0, rel=0.05)


@pytest.mark.parametrize("model", [Sopdt(1.0, 200.0, 10000.0, 4.2e-3), Sopdt(3.0, 60.0, 900.0, 0.7e-3)])
def test_a_repeated_real_pole_maps_back(model):
    # a1² = 4 a0: the critically damped case takes the repeated-pole branch of the step response
    theta, m = sopdt_to_regression(model, dt_s=DT)
    b0, a1, a0, delay, valid = discrete_to_sopdt(theta, m, dt_s=DT)
    assert valid
    assert (b0, a1, a0) == pytest.approx((model.b0, model.a1, model.a0), rel=1e-6)
    assert delay * DT == pytest.approx(model.delay_s, abs=1e-3 * DT)


def test_a_model_with_no_gain_or_a_pole_at_zero_is_not_valid():
    theta, m = sopdt_to_regression(REPORT_SOPDT, dt_s=DT)
    no_taps = theta.copy()
    no_taps[2:] = 0.0
    assert discrete_to_sopdt(no_taps, m, dt_s=DT)[4] is False
    assert all(math.isnan(v) for v in discrete_to_sopdt(no_taps, m, dt_s=DT)[:4])
    # a2d = 0 (α1 = 1): a pole at z = 0 is e^{s dt} for no finite s
    zero_pole = theta.copy()
    zero_pole[1] = 1.0 / DT
    assert discrete_to_sopdt(zero_pole, m, dt_s=DT)[4] is False
    # negative gain: maps, but is not a valid (physical) model
    neg = theta.copy()
    neg[2:] *= -1.0
    b0, a1, a0, delay, valid = discrete_to_sopdt(neg, m, dt_s=DT)
    assert b0 == pytest.approx(-REPORT_SOPDT.b0, rel=1e-9) and not valid


def test_the_prior_has_the_stated_tap_structure():
    # ψ = T·B with T's rows (1, 1, 1), (−1, 0, 1), (1, −2, 1): cov(ψ) = diag((2·[s, s, c])²), A0 and A1 apart
    cov = _structured_covariance(0.3, 0.2, 0.1)
    t = np.array([[1.0, 1.0, 1.0], [-1.0, 0.0, 1.0], [1.0, -2.0, 1.0]])
    np.testing.assert_allclose(t @ cov[2:, 2:] @ t.T, np.diag([0.4**2, 0.4**2, 0.2**2]), atol=1e-15)
    assert cov[0, 0] == cov[1, 1] == pytest.approx(0.09, rel=1e-15)
    assert cov[0, 1] == 0.0 and np.all(cov[:2, 2:] == 0.0) and np.allclose(cov, cov.T)


def test_start_scales_wait_for_a_start_at_rest():
    # 2.5 s at rest, then a multisine: the 2 s window has no signal, the doubled 4 s one has
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=3, rms=1.0, seed=2)
    u = np.r_[np.zeros(2500), ms.u]
    num, den = sopdt_discrete(REPORT_SOPDT, dt_s=DT)
    y = scipy.signal.lfilter(num, den, u)
    sc = start_scales(u, y, dt_s=DT, nominal=REPORT_SOPDT)
    assert sc.window_s == pytest.approx(4.0) and sc.n_samples == 4000
    assert sc.b0 == pytest.approx(REPORT_SOPDT.b0, rel=1e-6)
    assert isinstance(sc, StartScales) and sc.band_hz == (1.0, 60.0)
    nominal = sc.nominal(Sopdt(1.0, 50.0, 3000.0, 5e-3))
    assert (nominal.b0, nominal.a1, nominal.a0, nominal.delay_s) == (sc.b0, 50.0, 3000.0, 5e-3)


def test_start_scales_without_a_band_are_the_plain_rms():
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=1, rms=1.0, seed=3)
    num, den = sopdt_discrete(REPORT_SOPDT, dt_s=DT)
    y = scipy.signal.lfilter(num, den, ms.u)
    sc = start_scales(ms.u, y, dt_s=DT, band_hz=None, window_s=1.0, nominal=REPORT_SOPDT)
    assert sc.u_rms == pytest.approx(np.sqrt(np.mean(ms.u[:1000] ** 2)), rel=1e-12)
    assert sc.y_rms == pytest.approx(np.sqrt(np.mean(y[:1000] ** 2)), rel=1e-12)
    assert sc.b0 == pytest.approx(REPORT_SOPDT.b0, rel=1e-9) and sc.band_hz is None


def test_start_scales_refuse_a_window_too_short_for_the_data_or_the_delay():
    u = np.random.default_rng(4).standard_normal(3000)
    with pytest.raises(ValueError, match="at least 10"):
        start_scales(u, u, dt_s=DT, window_s=9e-3)
    # a 12-sample window and a 20 ms nominal delay: the nominal response is still zero there
    with pytest.raises(ValueError, match="nominal delay"):
        start_scales(u[:12], u[:12], dt_s=DT, window_s=12e-3, band_hz=None, nominal=Sopdt(1.0, 65.0, 4072.0, 20e-3))
    with pytest.raises(ValueError, match="output has no signal"):
        start_scales(u, np.full(3000, 2.0), dt_s=DT)
    for bad in (0.0, -1e-3, math.inf, True):
        with pytest.raises(ValueError, match="dt_s"):
            start_scales(u, u, dt_s=bad)


def test_estimate_read_outs():
    e = SopdtEstimate(b0=5.0, a1=60.0, a0=4000.0, delay_s=7e-3, delay_samples=7.0, candidate=7, valid=True,
                      excited=True, excitation_level=0.05, n_updates=10)
    assert e.sopdt() == Sopdt(5.0, 60.0, 4000.0, 7e-3)
    assert e.values() == {"b0": 5.0, "a1": 60.0, "a0": 4000.0, "delay_s": 7e-3}


def test_to_physical_with_the_gain_known_uses_the_spring_the_estimate_implies():
    # a0/b0 = S_m·n/gain: the spring, then physical_from_sopdt with params.with_spring(S_m)
    p = retuned_build().with_spring(120e3)
    red = reduce(p)
    s = red.sopdt()
    n = p.motor_to_cable_m_per_rad
    spring = s.a0 * red.torque_per_amp_nm / (s.b0 * n)
    assert spring == pytest.approx(120e3, rel=1e-9)
    est = SopdtEstimate(b0=s.b0, a1=s.a1, a0=s.a0, delay_s=s.delay_s, delay_samples=s.delay_s / DT, candidate=7,
                        valid=True, excited=True, excitation_level=0.0, n_updates=1)
    got = to_physical(est, input_gain_nm_per_a=red.torque_per_amp_nm)
    want = physical_from_sopdt(s, input_gain_nm_per_a=red.torque_per_amp_nm, params=retuned_build().with_spring(spring))
    assert got == want
    # stiffness known: as in identification, with the default params
    assert to_physical(s, stiffness_nm_per_rad=0.7) == physical_from_sopdt(s, stiffness_nm_per_rad=0.7)
    with pytest.raises(FitError, match="non-physical"):
        to_physical(Sopdt(-1.0, 60.0, 4000.0), input_gain_nm_per_a=0.4)
    for a0 in (-4000.0, 0.0):  # refused as a non-physical model before any spring is derived from it
        with pytest.raises(FitError, match="non-physical model"):
            to_physical(Sopdt(1.0, 60.0, a0), input_gain_nm_per_a=0.4)


@pytest.mark.parametrize("delay_range_s, first, last", [((0.0, 0.02), 0, 19), ((3e-3, 9.5e-3), 3, 9),
                                                        ((5e-3, 5.2e-3), 5, 5)])
def test_one_candidate_per_whole_sample_of_the_delay_range(delay_range_s, first, last):
    # a delay τ in [m, m + 1) samples belongs to candidate m: the range [lo, hi) needs ⌊lo⌋ .. ⌈hi⌉ − 1
    from workbench.online.sopdt import OnlineSopdt

    est = OnlineSopdt(dt_s=DT, delay_range_s=delay_range_s)
    assert est.candidates.tolist() == list(range(first, last + 1))


def test_the_kalman_schemes_process_noise_is_the_one_given():
    # the random walk's std per sample (relative) sets how fast the estimate moves: the documented
    # default 2e-3 given explicitly is the default, 2e-2 is another estimator
    from workbench.online.sopdt import OnlineSopdt

    ms = multisine(fs_hz=1000, period_s=1.0, band_hz=(5, 30), n_periods=2, rms=1.0, seed=5)
    num, den = sopdt_discrete(REPORT_SOPDT, dt_s=DT)
    y = scipy.signal.lfilter(num, den, ms.u) + 1e-6 * np.random.default_rng(5).standard_normal(ms.u.size)

    def run(**kw):
        est = OnlineSopdt(dt_s=DT, scheme="kalman", forgetting=None, **kw)
        for u_k, y_k in zip(ms.u, y):
            est.update(u_k, y_k)
        return est.candidate_theta(est.best_candidate)

    default = run()
    np.testing.assert_array_equal(run(process_noise=2e-3), default)
    assert np.max(np.abs(run(process_noise=2e-2) / default - 1)) > 1e-6
