"""LqgController and lqg_kf as properties against an exact reference plant (issue 16).

The reference plant is python-control's own ZOH discretisation (``control.sample_system``) of
the 2nd-order design model, stepped here sample by sample with a whole-sample input delay, so
nothing of the controller under test (its ``_zoh``, its buffers) is reused as the reference.
"""

import control
import numpy as np
import pytest

from workbench.control.lqg import REPORT_WEIGHTS, LqgController, fused_lqg, lqg_design, report_lqg
from workbench.control.lqg_kf import KalmanLqgController, kalman_design
from workbench.params import reduce, retuned_build
from workbench.plant import second_order

DT = 1e-3


def exact_plant(p):
    d = control.sample_system(second_order(p), DT, method="zoh")
    return np.asarray(d.A), np.asarray(d.B)[:, 0], np.asarray(d.C)


def run_exact(ctrl, p, r, *, delay_samples, x0=(0.0, 0.0)):
    """Closed loop on the exact plant; returns x[k] (T, 2) and the torque sent u[k] (T,)."""
    phi, gam, c = exact_plant(p)
    ctrl.reset(1)
    x = np.array(x0, dtype=float)
    queue = [0.0] * delay_samples
    xs, taus = [], []
    for rk in r:
        xs.append(x.copy())
        tau = float(ctrl.step(np.array([rk]), (c @ x)[None, :])[0]) * p.torque_per_amp_nm
        taus.append(tau)
        queue.append(tau)
        x = phi @ x + gam * queue.pop(0)
    return np.array(xs), np.array(taus)


def sine(n, amp=1e-3):
    t = np.arange(n) * DT
    return amp * np.sin(2 * np.pi * 4 * t) + 0.3 * amp * np.sin(2 * np.pi * 11 * t)


class Recorder:
    """Records x̂[k] before each step (the estimate the step's feedback starts from)."""

    def __init__(self, inner):
        self.inner, self.x_hat = inner, []

    def reset(self, n):
        self.inner.reset(n)
        self.x_hat = []

    def step(self, r, y):
        self.x_hat.append(self.inner.x_hat[0].copy())
        return self.inner.step(r, y)


def sensor_trusting(p):
    # Rn = 1e-10 m²: a filter that corrects from the LVDT (estimator poles far from the plant's)
    return lqg_design(reduce(p), **dict(REPORT_WEIGHTS, rn=1e-10))


@pytest.mark.parametrize("delay_ms, mode", [(0, "none"), (0, "predict"), (7, "predict"), (3, "aligned")])
def test_estimate_converges_to_the_true_state_from_a_wrong_start(delay_ms, mode):
    # kills: a − L c → a + L c (and any sign error of the correction): the estimator started at
    # 0 on a plant started at θ = 5 mrad must converge; with a sensor-trusting L its error decays
    # at the estimator poles (tens of ms), and the held-y discretisation leaves only a small
    # steady error on a moving plant (issue 11: 0.6 % angle, 2.4 % velocity at 7 ms)
    p = retuned_build().replace(delay_s=delay_ms * 1e-3)
    ctrl = Recorder(LqgController(sensor_trusting(p), dt_s=DT, delay_s=p.delay_s, torque_per_amp_nm=p.torque_per_amp_nm,
                                  delay_compensation=mode))
    x, _ = run_exact(ctrl, p, sine(800), delay_samples=delay_ms, x0=(5e-3, 0.0))
    x_hat = np.array(ctrl.x_hat)
    scale = np.max(np.abs(x[400:]), axis=0)
    err = np.max(np.abs(x_hat[400:] - x[400:]), axis=0) / scale
    assert np.all(err < 0.05), err
    assert abs(x_hat[0, 0] - x[0, 0]) == pytest.approx(5e-3)  # it did start wrong


@pytest.mark.parametrize("delay_ms", [2, 7, 12])
def test_predicted_feedback_is_the_plant_state_m_samples_ahead(delay_ms):
    # with the report's design (its estimator runs the exact model, x̂ = x to ~1e-7 on a
    # noise-free plant started at rest), "predict" sends u[k] = −K x[k+m] + Kdc r[k]: the state
    # when u[k] starts to act (Smith-predictor property). Kills the predictor's power Φ^m, its
    # weights Φ^(m−1−i)Γ, the buffer's order and the command it feeds the estimator.
    p = retuned_build().replace(delay_s=delay_ms * 1e-3)
    d = report_lqg(p)
    r = sine(600)
    ctrl = LqgController(d, dt_s=DT, delay_s=p.delay_s, torque_per_amp_nm=p.torque_per_amp_nm)
    x, tau = run_exact(ctrl, p, r, delay_samples=delay_ms)
    m = delay_ms
    ideal = -(x[m:] @ d.K[0]) + d.Kdc * r[: len(x) - m]
    np.testing.assert_allclose(tau[: len(x) - m], ideal, atol=1e-4 * np.max(np.abs(ideal)))


@pytest.mark.parametrize("mode, exact", [("aligned", True), ("predict", True), ("none", False)])
def test_estimator_is_fed_the_command_acting_on_the_plant(mode, exact):
    # "aligned"/"predict" feed u[k − m] (what acts now): x̂ = x on the exact plant; "none" feeds
    # u[k] and its estimate leads the plant (kills tau_acting = tau / buf[:, 0] swaps)
    p = retuned_build().replace(delay_s=3e-3)
    ctrl = Recorder(LqgController(report_lqg(p), dt_s=DT, delay_s=p.delay_s, torque_per_amp_nm=p.torque_per_amp_nm,
                                  delay_compensation=mode))
    x, _ = run_exact(ctrl, p, sine(400), delay_samples=3)
    err = np.max(np.abs(np.array(ctrl.x_hat) - x), axis=0) / np.max(np.abs(x), axis=0)
    assert (np.max(err) < 1e-5) if exact else (np.max(err) > 1e-2), err


def discrete_controller(ctrl):
    """(A, B, C, D) of LqgController (m = 0, linear, no limits), inputs (r, y), by basis vectors."""
    ctrl.reset(1)
    n = ctrl.design.a.shape[0]
    cols_a, cols_c = [], []
    for e in np.eye(n):
        ctrl.x_hat = e[None].copy()
        cols_c.append(ctrl.step(np.zeros(1), np.zeros((1, 2)))[0])
        cols_a.append(ctrl.x_hat[0].copy())
    cols_b, cols_d = [], []
    for r, y in ((1.0, 0.0), (0.0, 1.0)):
        ctrl.reset(1)
        cols_d.append(ctrl.step(np.array([r]), np.array([[y, 0.0]]))[0])
        cols_b.append(ctrl.x_hat[0].copy())
    return (np.array(cols_a).T, np.array(cols_b).T, np.array(cols_c)[None, :], np.array(cols_d)[None, :])


@pytest.mark.parametrize("design", ["report", "sensor_trusting"])
def test_controller_ss_is_the_controller_that_runs(design):
    # the DC gain of a ZOH discretisation is the continuous one exactly, so LqgController's
    # gains from r and from y at DC must equal controller_ss's; its poles are those of
    # A − BK − LC up to the torque held over a sample (half a sample's lag: |s|·dt ≈ 0.25 on
    # the report's design moves them by 7.5 %, hence 10 %; a sign error moves them far more).
    # Kills: −L c → +L c, b·Kdc → b/Kdc, c_k = −K → K, d_k's Kdc.
    p = retuned_build().replace(delay_s=0.0)
    d = report_lqg(p) if design == "report" else sensor_trusting(p)
    ss = d.controller_ss()
    a, b, c, dd = discrete_controller(LqgController(d, dt_s=DT, delay_s=0.0, torque_per_amp_nm=1.0,
                                                    delay_compensation="none"))
    dc_discrete = c @ np.linalg.solve(np.eye(2) - a, b) + dd
    dc_cont = control.dcgain(ss).reshape(1, -1)
    np.testing.assert_allclose(dc_discrete, dc_cont, rtol=1e-6)
    np.testing.assert_allclose(dd, ss.D, rtol=1e-12, atol=1e-12)
    s_discrete = np.sort_complex(np.log(np.linalg.eigvals(a).astype(complex)) / DT)
    np.testing.assert_allclose(s_discrete, np.sort_complex(np.linalg.eigvals(ss.A)), rtol=0.1)
    assert ss.input_labels == ["r", "lvdt"] and ss.output_labels == ["torque"]


@pytest.mark.parametrize("cls", ["lqg", "lqg_kf"])
def test_reference_rate_limiter_ramps_at_the_limit(cls):
    # a 1 mm step with 20 mm/s allowed: r_f climbs 20e-6 m per 1 ms sample, reaches 1 mm after
    # 50 samples and stays; then a step down to −1 mm ramps down at the same rate
    p = retuned_build()
    if cls == "lqg":
        ctrl = LqgController(report_lqg(p), dt_s=DT, delay_s=p.delay_s, torque_per_amp_nm=1.0,
                             reference_rate_limit_m_per_s=0.02)
    else:
        ctrl = KalmanLqgController(kalman_design(p), torque_per_amp_nm=1.0, reference_rate_limit_m_per_s=0.02)
    ctrl.reset(2)
    r_f = []
    for k in range(250):
        level = 1e-3 if k < 100 else -1e-3
        ctrl.step(np.array([level, -level]), np.zeros((2, 2)))
        r_f.append(ctrl.r_f.copy())
    r_f = np.array(r_f)
    k = np.arange(250)
    up = np.minimum((k + 1) * 20e-6, 1e-3)
    down = np.maximum(1e-3 - (k - 99) * 20e-6, -1e-3)
    expected = np.where(k < 100, up, down)
    np.testing.assert_allclose(r_f[:, 0], expected, atol=1e-12)
    np.testing.assert_allclose(r_f[:, 1], -expected, atol=1e-12)


def test_unlimited_reference_passes_through_and_torque_is_limited():
    p = retuned_build()
    ctrl = LqgController(report_lqg(p), dt_s=DT, delay_s=p.delay_s, torque_per_amp_nm=2.0, torque_limit_nm=0.1)
    ctrl.reset(3)
    u = ctrl.step(np.array([1.0, -1.0, 1e-6]), np.zeros((3, 2)))
    np.testing.assert_array_equal(ctrl.r_f, [1.0, -1.0, 1e-6])
    # x̂ = 0: u = Kdc r / gain, limited to ±limit / gain
    np.testing.assert_allclose(u, [0.05, -0.05, report_lqg(p).Kdc * 1e-6 / 2.0], rtol=1e-12)
    np.testing.assert_allclose(ctrl.buf[:, -1], [0.1, -0.1, report_lqg(p).Kdc * 1e-6])


def test_fused_weights_follow_the_sensors_noise():
    # recommendation 2: both sensors get the same trust factor α = Rn/σ²_lvdt on their own noise,
    # so Rn_enc / Rn_lvdt = (q_enc²/12) / (σ²_lvdt + res²/12), q_enc = 2π / counts per rev
    p = retuned_build()
    d = fused_lqg(p)
    rn = np.asarray(d.weights["rn"])
    sigma2 = p.lvdt_noise_m**2 + p.lvdt_resolution_m**2 / 12
    q_enc = 2 * np.pi / p.encoder_counts_per_rev
    assert rn[0, 0] == REPORT_WEIGHTS["rn"]
    assert rn[1, 1] / rn[0, 0] == pytest.approx((q_enc**2 / 12) / sigma2, rel=1e-12)
    assert rn[0, 1] == rn[1, 0] == 0.0
    s = second_order(p)
    l_ref, _, _ = control.lqe(s.A, np.array([[1.0], [0.5]]), s.C, 1.0, rn)
    np.testing.assert_allclose(d.L, l_ref, rtol=1e-9)


def test_fused_controller_reads_the_encoder_column():
    # the fused design's estimator uses y columns (lvdt, encoder); with the plant's outputs given
    # in the other order the controller must pick them by name (same torques)
    p = retuned_build()
    d = fused_lqg(p)
    y = np.array([[1e-4, 2e-3]])
    a = LqgController(d, dt_s=DT, delay_s=0.0, torque_per_amp_nm=1.0)
    b = LqgController(d, dt_s=DT, delay_s=0.0, torque_per_amp_nm=1.0, plant_outputs=("encoder", "lvdt"))
    a.reset(1), b.reset(1)
    for _ in range(3):
        ua, ub = a.step(np.zeros(1), y), b.step(np.zeros(1), y[:, ::-1])
    np.testing.assert_allclose(ua, ub, rtol=1e-12)
    assert abs(ua[0]) > 0


def test_report_lqg_from_reduced_params_and_its_recorded_weights():
    # the retuned build's reduced model gives the same design as the build itself, and the design
    # records the weights it was computed with (the report's), by name
    p = retuned_build()
    a, b = report_lqg(p), report_lqg(reduce(p))
    np.testing.assert_array_equal(a.K, b.K)
    np.testing.assert_array_equal(a.L, b.L)
    assert set(a.weights) == set(REPORT_WEIGHTS)
    for k, v in REPORT_WEIGHTS.items():
        np.testing.assert_array_equal(a.weights[k], v)
