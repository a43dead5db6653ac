"""Validation of saved models (workbench.ident.validate) and the simulators and ARX options behind it."""

import control
import numpy as np
import pytest

from workbench.data import make_record
from workbench.errors import DataError
from workbench.ident.arx import arx, fit_percent
from workbench.ident.identify import _with_context, identify_arx, identify_sopdt
from workbench.ident.sopdt import fit_sopdt, simulate_continuous, simulate_sopdt, sopdt_frequency_response
from workbench.ident.validate import check_model, default_init_window, validate
from workbench.params import Sopdt
from workbench.signals import multisine

FS = 1000.0
DT = 1.0 / FS
#: a lightly damped 15 Hz plant with a fractional 8.6-sample delay (the issue's band-limited case)
TRUE = Sopdt(b0=8000.0, a1=2 * 0.2 * 2 * np.pi * 15, a0=(2 * np.pi * 15) ** 2, delay_s=0.0086)


def _u(seed, periods=6):
    return np.asarray(multisine(fs_hz=FS, period_s=1.0, band_hz=(1.0, 40.0), n_periods=periods, seed=seed).u)


def _record(seed, *, noise=0.0, intersample="bl", offset=0.0, periods=6):
    """Multisine record of TRUE with white output noise ``noise`` x the signal's std; also its fit ceiling (%)."""
    u = _u(seed, periods)
    y0 = simulate_sopdt(TRUE, u, dt_s=DT, intersample=intersample)
    e = noise * np.std(y0) * np.random.default_rng(seed + 100).standard_normal(u.size)
    rec = make_record(np.arange(u.size) * DT, {"u": u, "y": y0 + e + offset}, intersample=intersample,
                      band_hz=(1.0, 40.0), period_samples=1000, n_periods=periods)
    return rec, fit_percent(y0 + e + offset, y0 + offset)  # the noise floor: the true model's own fit


def _h(s):
    return TRUE.b0 / (s**2 + TRUE.a1 * s + TRUE.a0) * np.exp(-s * TRUE.delay_s)


POLES = np.roots([1.0, TRUE.a1, TRUE.a0])


# --------------------------------------------------------------------------- simulators


def test_continuous_zoh_simulation_is_the_exact_discretisation():
    # reference: the exact ZOH discretisation with fractional delay (sopdt_discrete, lfilter)
    u = np.random.default_rng(0).standard_normal(4000)
    ref = simulate_sopdt(TRUE, u, dt_s=DT)
    y = simulate_continuous(_h, u, dt_s=DT, intersample="zoh", poles=POLES, delay_s=TRUE.delay_s)
    assert np.max(np.abs(y - ref)) < 1e-7 * np.max(np.abs(ref))


def test_foh_simulation_matches_a_fine_zoh_of_the_linear_interpolation():
    # reference: the linear interpolant sampled 50x finer (at the fine steps' midpoints), ZOH-simulated
    u = np.random.default_rng(1).standard_normal(1500)
    u[0] = 0.0  # the FOH ramp from u[-1] = 0 to u[0] starts before t = 0, the fine grid does not
    up = 50
    fine = np.interp((np.arange(u.size * up) + 0.5) / up, np.arange(u.size), u)
    ref = simulate_sopdt(TRUE, fine, dt_s=DT / up)[::up]
    y = simulate_sopdt(TRUE, u, dt_s=DT, intersample="foh")
    assert np.max(np.abs(y[:-5] - ref[:-5])) < 1e-5 * np.max(np.abs(ref))


def test_bl_simulation_of_a_sine_is_the_frequency_response():
    # steady state of a band-limited sine: |H| sin(w t + angle H), H the continuous response
    f = 23.0
    t = np.arange(6000) * DT
    y = simulate_sopdt(TRUE, np.sin(2 * np.pi * f * t), dt_s=DT, intersample="bl")
    h = sopdt_frequency_response(TRUE, f, intersample="bl")
    ref = np.abs(h) * np.sin(2 * np.pi * f * t + np.angle(h))
    # (away from the end, where the band-limited interpolant sees the sine stop)
    assert np.max(np.abs(y[3000:5500] - ref[3000:5500])) < 1e-7 * np.abs(h)


# --------------------------------------------------------------------------- validate


def _sopdt_dict(model, intersample, y_offset=0.0):
    return dict(model="sopdt", b0=model.b0, a1=model.a1, a0=model.a0, delay_s=model.delay_s, y_offset=y_offset,
                input="u", output="y", dt_s=DT, intersample=intersample, input_unit=None, output_unit=None)


@pytest.mark.parametrize("intersample", ["zoh", "foh", "bl"])
def test_true_model_validates_perfectly_on_noise_free_data(intersample):
    rec, _ = _record(3, intersample=intersample, offset=2.5, periods=3)
    v = validate(_sopdt_dict(TRUE, "zoh", y_offset=2.5), rec)
    assert v.fit_percent > 99.999 and v.rms < 1e-5 * np.std(rec.y)
    assert v.n_samples == rec.n_samples - v.init_window and v.init_window == default_init_window(
        _sopdt_dict(TRUE, "zoh"), rec)
    # the slowest mode (1/(zeta w_n) = 53 ms) decays to 1 % in 4.6 x 53 ms, after the 8.6 ms delay
    assert v.init_window == int(np.ceil((TRUE.delay_s + np.log(100) / (TRUE.a1 / 2)) / DT))


def test_a_zoh_simulation_of_a_bl_record_would_not_fit_perfectly():
    # the intersample matters: the same model simulated with a hold misses the bl record
    rec, _ = _record(3, intersample="bl", periods=3)
    y_zoh = simulate_sopdt(TRUE, rec.u, dt_s=DT, intersample="zoh")
    assert fit_percent(rec.y[200:], y_zoh[200:]) < 99.0


def test_physical_model_matches_python_control_without_friction():
    # reference: python-control's ZOH discretisation of 1/(M s^2 + Fv s + K), delay of 3 whole samples
    mass, damping, k, offset, gain = 2e-3, 0.05, 40.0, 0.8, 1.5
    u = np.random.default_rng(4).standard_normal(3000)
    sys = control.c2d(control.tf([gain], [mass, damping, k]), DT, method="zoh")
    _, ref = control.forced_response(sys, T=np.arange(u.size) * DT, U=np.r_[np.zeros(3), u[:-3]])
    rec = make_record(np.arange(u.size) * DT, {"u": u, "y": ref - offset / k})
    m = dict(model="physical", mass=mass, damping=damping, coulomb=0.0, stiffness=k, offset=offset, delay_s=3 * DT,
             input_gain=gain, input="u", output="y", dt_s=DT, intersample="zoh")
    v = validate(m, rec, init_window=0)
    assert v.rms < 1e-9 * np.std(ref)


def test_model_checks_are_one_line_data_errors():
    rec, _ = _record(3, periods=3)
    with pytest.raises(DataError, match="not a workbench model file"):
        check_model({"K": [1, 2]})
    with pytest.raises(DataError, match="not one of"):
        check_model({"model": "lqg"})
    with pytest.raises(DataError, match="lacks .*y_offset"):
        check_model({k: v for k, v in _sopdt_dict(TRUE, "bl").items() if k != "y_offset"})
    arx1 = dict(model="arx", na=1, nb=1, nk=0, a=[1, -0.5], b=[1.0], u_offset=0, y_offset=0, input="u",
                output="y", dt_s=DT, intersample="bl")
    with pytest.raises(DataError, match="do not match na"):
        check_model({**arx1, "a": [1, -0.5, 0.1]})
    with pytest.raises(DataError, match="list of finite numbers"):
        check_model({**arx1, "b": "1.0"})
    with pytest.raises(DataError, match="finite number"):
        check_model({**_sopdt_dict(TRUE, "bl"), "a0": None})
    with pytest.raises(DataError, match="output is 'qm'"):
        validate({**_sopdt_dict(TRUE, "bl"), "output": "qm"}, rec)
    with pytest.raises(DataError, match="sampled at"):
        validate(dict(model="arx", na=1, nb=1, nk=0, a=[1, -0.5], b=[1.0], u_offset=0, y_offset=0, input="u",
                      output="y", dt_s=2e-3, intersample="bl"), rec)


# --------------------------------------------------------------------------- ARX done properly


def test_arx_offset_matches_an_arx_with_a_constant():
    # a record whose output sits around 5 V: the means are stored and re-applied
    tr, _ = _record(5, noise=0.02, intersample="zoh", offset=5.0)
    te, floor = _record(6, noise=0.02, intersample="zoh", offset=5.0)
    ident = _with_context(identify_arx(tr), tr)
    assert ident.values["y_offset"] == pytest.approx(5.0, abs=0.05)
    v = validate(ident, te)
    # reference: plain LS ARX of the same structure with a constant regressor (an input column of ones)
    na, nb, nk = (ident.values[k] for k in ("na", "nb", "nk"))
    u, y = np.asarray(tr.u), np.asarray(tr.y)
    start = max(na, nk + nb - 1)
    phi = np.column_stack([-y[start - i: y.size - i] for i in range(1, na + 1)]
                          + [u[start - nk - j: u.size - nk - j] for j in range(nb)] + [np.ones(y.size - start)])
    th = np.linalg.lstsq(phi, y[start:], rcond=None)[0]
    a_c, b_c, c = np.r_[1.0, th[:na]], th[na:na + nb], th[-1]
    import scipy.signal
    y_c = scipy.signal.lfilter(np.r_[np.zeros(nk), b_c], a_c, te.u) + c / a_c.sum()
    ref_fit = fit_percent(te.y[v.init_window:], y_c[v.init_window:])
    assert v.fit_percent >= ref_fit - 0.5
    assert v.fit_percent > floor - 1.0
    # without the offsets the same model is far off
    bare = validate({**ident.values, "model": "arx", "u_offset": 0.0, "y_offset": 0.0}, te)
    assert bare.fit_percent < v.fit_percent - 20


def test_prefilter_reaches_the_noise_floor_on_band_limited_multisine():
    # the case: bl multisine with output noise, a 97 % floor; LS on the raw data weights the
    # unexcited band (Ljung sec. 14.4) and stays well below it
    tr, _ = _record(1, noise=0.03)
    te, floor = _record(2, noise=0.03)
    pre = identify_arx(tr)
    raw = identify_arx(tr, prefilter=False)
    assert pre.values["prefilter_hz"] == pytest.approx([1.0 / 1.5, 40.0 * 1.5])
    assert raw.values["prefilter_hz"] is None
    fit_pre = validate(_with_context(pre, tr), te).fit_percent
    fit_raw = validate(_with_context(raw, tr), te).fit_percent
    assert fit_pre > floor - 0.5
    assert fit_raw < floor - 2.0


def test_iv_removes_the_output_noise_bias():
    # 20 % output noise without prefilter: LS ARX is biased far below the floor, IV reaches it
    tr, _ = _record(1, noise=0.2)
    te, floor = _record(2, noise=0.2)
    ls = validate(_with_context(identify_arx(tr, prefilter=False), tr), te).fit_percent
    iv_ident = identify_arx(tr, prefilter=False, estimator="iv")
    assert iv_ident.values["estimator"] == "iv"
    iv = validate(_with_context(iv_ident, tr), te).fit_percent
    assert iv > floor - 1.0
    assert ls < floor - 10.0


def test_arx_allows_no_delay():
    u = np.random.default_rng(7).standard_normal(3000)
    y = np.convolve(u, [0.5, 0.25])[: u.size]
    m = arx(u, y + 1e-9 * np.random.default_rng(8).standard_normal(u.size), na=0, nb=2, nk=0, dt_s=DT)
    assert m.b == pytest.approx([0.5, 0.25], abs=1e-6)


# --------------------------------------------------------------------------- SOPDT


def test_sopdt_fit_on_a_bl_record_is_computed_with_a_bl_simulation():
    rec, floor = _record(9, noise=0.03)
    fit = fit_sopdt(rec)
    assert fit.intersample == "bl"
    assert fit.fit_percent > floor - 0.3  # at the noise level, as a consistent simulation gives
    te, floor_te = _record(10, noise=0.03)
    v = validate(_with_context(identify_sopdt(rec), rec), te)
    assert v.fit_percent > floor_te - 0.5


@pytest.mark.parametrize("delay_s", [3e-3, 3.4e-3])
def test_physical_simulation_is_the_package_simulator_with_friction(delay_s):
    # reference: workbench.sim.simulate (batched, implicit Coulomb friction with sticking), open loop
    from workbench.ident.validate import _simulate_one
    from workbench.sim import Replay, discrete_plant, simulate

    plant = discrete_plant(np.array([[0.0, 1.0], [-40 / 2e-3, -0.05 / 2e-3]]), np.array([0.0, 1 / 2e-3]),
                           np.array([[1.0, 0.0]]), dt_s=DT, delay_s=delay_s, torque_per_amp_nm=1.5, coulomb_nm=1.0,
                           velocity_index=1)
    u = np.random.default_rng(0).standard_normal(3000)
    res = simulate(plant, Replay(u), np.zeros(u.size), load_torque_nm=np.full(u.size, -0.2), x0=[0.005, 0.0],
                   keep_states=True)
    ref = res.y_true[0, :, 0]
    ours = _simulate_one(plant, u, load=-0.2, x0=(0.005, 0.0))
    assert np.max(np.abs(ours - ref)) < 1e-12 * np.max(np.abs(ref))
    assert np.count_nonzero(res.x[0, :, 1] == 0) > 100  # the joint stuck often: the test covers the friction


def test_non_periodic_bl_record_is_refined_in_the_time_domain():
    # a band-limited random input (not periodic: a Welch FRF start); the output-error refinement,
    # simulated band-limited, lands closer to the truth than the start, at the noise floor
    import scipy.signal

    sos = scipy.signal.butter(6, 40, fs=FS, output="sos")
    err_frf, err_td = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        u = scipy.signal.sosfiltfilt(sos, rng.standard_normal(20000))
        y0 = simulate_sopdt(TRUE, u, dt_s=DT, intersample="bl")
        y = y0 + 0.1 * np.std(y0) * rng.standard_normal(u.size)
        rec = make_record(np.arange(u.size) * DT, {"u": u, "y": y}, intersample="bl", band_hz=(0.5, 40.0))
        fit = fit_sopdt(rec)
        assert fit.refined
        assert fit.fit_percent > fit_percent(y[2000:], y0[2000:]) - 0.3
        for errs, m in ((err_frf, fit.frf_model), (err_td, fit.model)):
            errs.append([(getattr(m, k) - getattr(TRUE, k)) / getattr(TRUE, k) for k in ("b0", "a1", "a0")])
    assert np.sqrt(np.mean(np.square(err_td))) < np.sqrt(np.mean(np.square(err_frf)))
