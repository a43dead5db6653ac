"""The supervisor's rules one at a time, on stub controllers (fast; issue 16's mutation tests).

Each test drives :class:`Supervisor` with scripted primary/fallback commands and LVDT readings
and checks the command, the switch time, the weight and the log against the rule stated in
the module's docstring, computed here by hand (no plant, no simulation).
"""

import math

import numpy as np
import pytest

from workbench.adaptive.supervisor import Intervention, Supervisor

DT = 1e-3
GAIN = 0.5  # N·m/A


class Stub:
    """A controller returning ``command(k)`` (shape (N,)) and recording what it was given.

    ``theta`` is ``theta(k)`` with k the number of steps taken (the supervisor reads it after the step).
    """

    def __init__(self, command, theta=None):
        self.command, self.theta_of = command, theta
        self.seen_r, self.seen_y, self.n = [], [], None

    def reset(self, n):
        self.n, self.k = n, 0
        self.seen_r, self.seen_y = [], []

    def step(self, r, y):
        self.seen_r.append(np.array(r))
        self.seen_y.append(np.array(y))
        out = np.broadcast_to(np.asarray(self.command(self.k), dtype=float), (self.n,)).copy()
        self.k += 1
        return out

    @property
    def theta(self):
        return np.atleast_2d(self.theta_of(self.k))


def make(primary=1.0, fallback=-1.0, *, n=1, theta=None, **kw):
    p = Stub(primary if callable(primary) else (lambda k: primary), theta)
    f = Stub(fallback if callable(fallback) else (lambda k: fallback))
    opts = dict(dt_s=DT, torque_per_amp_nm=GAIN, torque_limit_nm=1e6, torque_rate_limit_nm_per_s=1e12,
                error_limit_m=1e6)
    opts.update(kw)
    sup = Supervisor(p, f, **opts)
    sup.reset(n)
    return sup, p, f


def run(sup, ys, rs=None, ny=2):
    """Step through LVDT readings ``ys`` (K, N); returns the commands (K, N) and the weights (K, N)."""
    ys = np.asarray(ys, dtype=float)
    rs = np.zeros_like(ys) if rs is None else np.asarray(rs, dtype=float)
    out, w = [], []
    for y, r in zip(ys, rs):
        meas = np.zeros((y.size, ny))
        meas[:, 0] = y
        out.append(sup.step(r, meas))
        w.append(sup.w.copy())
    return np.array(out), np.array(w)


def test_blend_is_a_linear_ramp_of_the_weight_over_blend_s():
    # fallback at sample k0 (a θ bound): w_k = 1 − (k − k0 + 1)·dt/blend_s until 0, and the command
    # is w·u_p + (1 − w)·u_f (both in A; the torque is gain × that)
    k0, blend_s = 5, 0.01  # 10 samples
    sup, _, _ = make(2.0, -3.0, theta=lambda k: [1.0 if k <= k0 else 9.0],
                     theta_bounds=(np.array([0.0]), np.array([2.0])), blend_s=blend_s)
    u, w = run(sup, np.zeros((30, 1)))
    k = np.arange(30)
    w_ref = np.clip(1.0 - (k - k0 + 1) * DT / blend_s, 0.0, 1.0)
    np.testing.assert_allclose(w[:, 0], w_ref, atol=1e-12)
    np.testing.assert_allclose(u[:, 0], w_ref * 2.0 + (1 - w_ref) * -3.0, atol=1e-12)
    assert [e.reason for e in sup.log] == ["fallback: adapted parameters left their set"]
    assert sup.log[0] == Intervention(time_s=pytest.approx(k0 * DT), scenario=0,
                                      reason="fallback: adapted parameters left their set")
    assert sup.mode[0] == "fallback" and sup.fallen[0]


def test_mode_names_the_weight():
    sup, _, _ = make(theta=lambda k: [1.0 if k < 3 else 9.0], theta_bounds=(np.array([0.0]), np.array([2.0])),
                     blend_s=0.004)
    modes = []
    for _ in range(8):
        run(sup, np.zeros((1, 1)))
        modes.append(str(sup.mode[0]))
    # θ (read after the primary's step) leaves at the 3rd sample: w = 0.75, 0.5, 0.25, then 0
    assert modes == ["adaptive"] * 2 + ["blending"] * 3 + ["fallback"] * 3


def test_zero_blend_switches_in_one_sample():
    sup, _, _ = make(1.0, 0.0, theta=lambda k: [9.0], theta_bounds=(np.array([0.0]), np.array([2.0])), blend_s=0.0)
    u, w = run(sup, np.zeros((2, 1)))
    assert w[0, 0] == 0.0 and u[0, 0] == 0.0


@pytest.mark.parametrize("theta0, falls", [(1.0, False), (0.4, True), (2.1, True), (0.5, False), (2.0, False)])
def test_theta_bounds_are_a_closed_set_and_per_scenario(theta0, falls):
    # the set [0.5, 2] (its ends inside): scenario 0 holds θ0 throughout, scenario 1 is inside (1.7)
    # and leaves (3) from the second sample; each falls back on its own, and stays fallen
    sup, _, _ = make(n=2, theta=lambda k: [[theta0], [1.7 if k < 2 else 3.0]],
                     theta_bounds=(np.array([0.5]), np.array([2.0])))
    run(sup, np.zeros((6, 2)))
    assert sup.fallen.tolist() == [falls, True]
    assert sup.interventions.tolist() == [int(falls), 1]
    assert [(e.scenario, e.time_s) for e in sup.log] == [(0, 0.0)] * falls + [(1, pytest.approx(DT))]


def test_torque_rate_and_magnitude_limits_are_both_kept():
    # from 0 toward u_p·gain = 10 N·m, with rate 1 N·m/sample and limit 4 N·m: τ_k = min(k + 1, 4)
    sup, _, _ = make(20.0, 0.0, torque_limit_nm=4.0, torque_rate_limit_nm_per_s=1.0 / DT)
    u, _ = run(sup, np.zeros((8, 1)))
    tau = u[:, 0] * GAIN
    np.testing.assert_allclose(tau, np.minimum(np.arange(1, 9), 4.0), atol=1e-12)
    assert sup.interventions[0] == 8  # every sample clipped: counted, not logged
    assert sup.log == []
    # and downward, negative side: toward −10 from +4, by −1 a sample, to −4
    sup.primary.command = lambda k: -20.0
    u, _ = run(sup, np.zeros((10, 1)))
    np.testing.assert_allclose(u[:, 0] * GAIN, np.maximum(3.0 - np.arange(10), -4.0), atol=1e-12)


def test_a_small_clip_is_counted():
    # 4.5 N·m asked, 4 allowed: clipped by 0.5 N·m every sample, each counted
    sup, _, _ = make(9.0, 0.0, torque_limit_nm=4.0)
    u, _ = run(sup, np.zeros((3, 1)))
    np.testing.assert_allclose(u[:, 0] * GAIN, 4.0)
    assert sup.interventions[0] == 3


def test_unclipped_command_is_not_counted():
    sup, _, _ = make(1.0, 0.0, torque_limit_nm=4.0, torque_rate_limit_nm_per_s=1.0 / DT)
    u, _ = run(sup, np.zeros((5, 1)))
    np.testing.assert_allclose(u[:, 0], 1.0)
    assert sup.interventions[0] == 0


def test_spike_is_replaced_by_the_last_good_reading_and_logged_once_per_run():
    # |Δy| > spike_m against the last good reading: held; a jump just under it passes
    spike = 1e-3
    ys = np.array([0.0, 0.2e-3, 5e-3, 5e-3, 0.4e-3, 1.3e-3])[:, None]
    sup, p, f = make(spike_m=spike, sensor_fault_s=0.01)
    run(sup, ys)
    seen = [y[0, 0] for y in p.seen_y]
    assert seen == [0.0, 0.2e-3, 0.2e-3, 0.2e-3, 0.4e-3, 1.3e-3]
    assert [y[0, 0] for y in f.seen_y] == seen  # the fallback gets the same checked readings
    assert [r.tolist() for r in f.seen_r] == [r.tolist() for r in p.seen_r] == [[0.0]] * 6  # and the reference
    rejected = [e for e in sup.log if e.reason.startswith("sensor reading rejected")]
    assert [e.time_s for e in rejected] == [pytest.approx(2 * DT)]  # once for the run of two
    assert not sup.fallen.any()


def test_a_jump_of_exactly_spike_m_is_not_a_spike():
    # "a jump larger than spike_m": dyadic numbers, so the differences are exact
    spike = 2.0**-10
    ys = np.array([0.0, spike, 2 * spike, 3 * spike + 2.0**-14])[:, None]
    sup, p, _ = make(spike_m=spike)
    run(sup, ys)
    assert [y[0, 0] for y in p.seen_y] == [0.0, spike, 2 * spike, 2 * spike]


def test_the_measurements_given_are_not_modified():
    sup, _, _ = make()
    meas = np.array([[1e-4, np.nan]])
    sup.step(np.zeros(1), meas)
    assert meas[0, 0] == 1e-4 and np.isnan(meas[0, 1])


def test_non_finite_readings_are_held_and_other_channels_zeroed():
    sup, p, _ = make(sensor_fault_s=0.01)
    meas = np.array([[1e-4, np.inf]])
    sup.step(np.zeros(1), meas)
    sup.step(np.zeros(1), np.array([[np.nan, 2.0]]))
    assert p.seen_y[0].tolist() == [[1e-4, 0.0]]
    assert p.seen_y[1].tolist() == [[1e-4, 2.0]]


@pytest.mark.parametrize("fault_s, n_fault", [(0.005, 5), (0.0, 1), (0.0034, 3)])
def test_a_sensor_fault_lasting_sensor_fault_s_falls_back_at_that_sample(fault_s, n_fault):
    # fault_n = max(round(sensor_fault_s/dt), 1) consecutive bad readings: the fallback is at the
    # n_fault-th bad sample (bad readings from sample 3)
    ys = np.r_[np.zeros(3), np.full(10, np.nan)][:, None]
    sup, _, _ = make(sensor_fault_s=fault_s)
    run(sup, ys)
    falls = [e for e in sup.log if e.reason == "fallback: sensor fault"]
    assert [e.time_s for e in falls] == [pytest.approx((3 + n_fault - 1) * DT)]
    assert sup.interventions[0] == 2  # the first rejected reading and the fallback, each counted once


def test_good_readings_reset_the_fault_count():
    # 4 bad, 1 good, 4 bad with fault_n = 5: never 5 in a row
    ys = np.r_[0.0, [np.nan] * 4, 0.0, [np.nan] * 4, 0.0][:, None]
    sup, _, _ = make(sensor_fault_s=0.005)
    run(sup, ys)
    assert not sup.fallen.any()
    assert sum(e.reason.startswith("sensor reading rejected") for e in sup.log) == 2


@pytest.mark.parametrize("stuck_s, n_stuck", [(0.005, 5), (0.0, 2)])
def test_stuck_lvdt_while_the_reference_moves_falls_back_after_stuck_s(stuck_s, n_stuck):
    # y bit-identical from sample 0 on, r moving: same_run counts the repeats (the first reading has
    # nothing to repeat), the fallback at the n_stuck-th repeat, i.e. sample n_stuck
    # (stuck_n = max(round(stuck_s/dt), 2))
    k = np.arange(20)
    sup, _, _ = make(stuck_s=stuck_s)
    run(sup, np.full((20, 1), 1e-4), rs=(1e-5 * k)[:, None])
    falls = [e for e in sup.log if e.reason == "fallback: LVDT stuck while the reference moves"]
    assert [e.time_s for e in falls] == [pytest.approx(n_stuck * DT)]


def test_a_still_reference_or_a_moving_reading_is_not_stuck():
    k = np.arange(40)
    sup, _, _ = make(stuck_s=0.005)
    run(sup, np.full((40, 1), 1e-4))  # r = 0 throughout: a still knee at rest
    assert not sup.fallen.any()
    # a still reference away from zero (the knee held at an angle) is still "not moving"
    sup, _, _ = make(stuck_s=0.005)
    run(sup, np.full((40, 1), 1e-4), rs=np.full((40, 1), 0.02))
    assert not sup.fallen.any()
    # repeats broken by a new reading every 5th sample: 4 repeats at most, one short of stuck_n = 5
    sup, _, _ = make(stuck_s=0.005)
    run(sup, (1e-6 * (k // 5))[:, None], rs=(1e-5 * k)[:, None])
    assert not sup.fallen.any()


def test_a_rejected_reading_does_not_break_a_stuck_run():
    # frozen reading, a NaN in the middle (held: not counted, not a change), frozen again: the
    # repeats before and after the NaN add up (4 + 1 = 5 = stuck_n), fallback at sample 6
    ys = np.r_[np.full(5, 1e-4), np.nan, np.full(5, 1e-4)][:, None]
    k = np.arange(ys.size)
    sup, _, _ = make(stuck_s=0.005, sensor_fault_s=0.01)
    run(sup, ys, rs=(1e-5 * k)[:, None])
    falls = [e for e in sup.log if "stuck" in e.reason]
    assert [e.time_s for e in falls] == [pytest.approx(6 * DT)]


def test_tracking_error_is_an_exponentially_weighted_rms():
    # constant error e from the start: e²_k = e²(1 − (1 − λ)^(k+1)), λ = dt/window; the fallback at the
    # first k with √e²_k > limit
    e, window, limit = 2e-3, 0.05, 1.5e-3
    lam = DT / window
    k_ref = next(k for k in range(1000) if math.sqrt(e**2 * (1 - (1 - lam) ** (k + 1))) > limit)
    # (the knee held at r = 0.01 m, the reading e above it)
    sup, _, _ = make(error_limit_m=limit, error_window_s=window)
    run(sup, np.full((200, 1), 0.01 + e), rs=np.full((200, 1), 0.01))
    falls = [x for x in sup.log if x.reason == "fallback: tracking error above its limit"]
    assert [x.time_s for x in falls] == [pytest.approx(k_ref * DT)]
    assert sup.e2[0] == pytest.approx(e**2 * (1 - (1 - lam) ** 200), rel=1e-6)


def test_tracking_error_under_the_limit_does_not_fall_back():
    sup, _, _ = make(error_limit_m=2.01e-3, error_window_s=0.05)
    run(sup, np.full((500, 1), -2e-3), rs=np.zeros((500, 1)))
    assert not sup.fallen.any()


def test_non_finite_adaptive_command_falls_back_and_is_not_passed_on():
    sup, _, _ = make(lambda k: np.nan if k >= 2 else 1.0, -1.0, blend_s=0.004)
    u, w = run(sup, np.zeros((8, 1)))
    assert np.all(np.isfinite(u))
    # at k = 2: w = 0.75 of u_p (taken as 0) plus 0.25 of −1
    assert u[2, 0] == pytest.approx(-0.25)
    assert [e.reason for e in sup.log] == ["fallback: adaptive controller returned a non-finite command"]
    assert sup.interventions[0] == 1


def test_fallback_is_latched_and_logged_once():
    sup, _, _ = make(theta=lambda k: [9.0 if k == 1 else 1.0], theta_bounds=(np.array([0.0]), np.array([2.0])),
                     blend_s=0.005)
    run(sup, np.zeros((10, 1)))
    assert sup.fallen[0] and len(sup.log) == 1 and sup.interventions[0] == 1
    assert sup.mode[0] == "fallback"


def test_reset_clears_the_state():
    sup, _, _ = make(theta=lambda k: [9.0], theta_bounds=(np.array([0.0]), np.array([2.0])))
    run(sup, np.zeros((3, 1)))
    sup.reset(2)
    assert not sup.fallen.any() and sup.log == [] and sup.interventions.tolist() == [0, 0]
    assert sup.w.tolist() == [1.0, 1.0] and sup.k == 0
    assert sup.interventions.dtype.kind == "i"  # a count per scenario
