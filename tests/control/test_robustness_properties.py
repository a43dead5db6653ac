"""Tracking metrics, the stability criterion and the reference helpers (control.robustness) on
signals whose metrics are known in closed form, each threshold probed just inside and just outside."""

import dataclasses

import numpy as np
import pytest

from workbench.control.robustness import (VARIATIONS, deviation_rms, kernel_threads, loop_stable, reference_period,
                                          sine_reference, tracking_metrics, use_kernel, vary)
from workbench.kernel import LANES
from workbench.params import retuned_build
from workbench.sim import Feedforward, SimResult

DT = 1e-3
A = 1e-3  # the reference's amplitude (m)


def result(y: np.ndarray, r: np.ndarray, *, torque=None, saturated=None) -> SimResult:
    """A SimResult holding the LVDT trajectories ``y`` (N, T) against the reference ``r`` (T,) or (N, T)."""
    n, t_len = y.shape
    tau = np.zeros((n, t_len)) if torque is None else torque
    ys = np.stack([y, np.zeros_like(y)], axis=2)
    return SimResult(t=np.arange(t_len) * DT, r=np.broadcast_to(r, (n, t_len)), u=tau, torque_nm=tau,
                     friction_nm=np.zeros((n, t_len)), y=ys, y_true=ys, x=None,
                     saturated=np.zeros((n, t_len), bool) if saturated is None else saturated,
                     fault_step=np.full(n, -1), output_names=("lvdt", "encoder"))


# --------------------------------------------------------------------------- reference helpers


@pytest.mark.parametrize("duration_s, dt_s, f_hz, amp", [(0.5, 1e-3, 4.0, 1e-3), (0.3, 2e-4, 7.0, 2e-3)])
def test_sine_reference_is_the_sine(duration_s, dt_s, f_hz, amp):
    r = sine_reference(duration_s=duration_s, dt_s=dt_s, amplitude_m=amp, frequency_hz=f_hz)
    k = np.arange(int(round(duration_s / dt_s)))
    np.testing.assert_allclose(r, amp * np.sin(2 * np.pi * f_hz * k * dt_s), rtol=0, atol=1e-15)
    # the defaults: 1 mm, 4 Hz at 1 kHz
    np.testing.assert_allclose(sine_reference(duration_s=0.25), 1e-3 * np.sin(2 * np.pi * 4.0 * np.arange(250) * 1e-3),
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize("period", [20, 50, 125, 250])
def test_reference_period_of_periodic_signals(period):
    # a sine with a harmonic, whole period in samples; 2000 samples: periods up to n/4 = 500 are found
    k = np.arange(2000)
    r = np.sin(2 * np.pi * k / period) + 0.3 * np.cos(4 * np.pi * k / period)
    assert reference_period(r) == period


def test_reference_period_limits_and_tolerance():
    k = np.arange(2000)
    assert reference_period(np.sin(2 * np.pi * k / 600)) == 0  # longer than a quarter of the record
    assert reference_period(np.sin(2 * np.pi * k / 500)) == 500  # exactly a quarter
    r = 1.0 + 1e-10 * np.sin(2 * np.pi * k / 37)  # a ripple of 1e-10 of the level
    assert reference_period(r) == 1  # constant to the default rtol = 1e-9
    assert reference_period(r, rtol=2e-10) == 1
    assert reference_period(r, rtol=1e-11) == 37
    assert reference_period(np.array([0.5])) == 1 and reference_period(np.array([0.5, 0.7])) == 1


# --------------------------------------------------------------------------- deviation RMS


def test_deviation_of_a_ramp_on_the_periodic_steady_state():
    # y = r + c t: y(t) − y(t − P) = c P in every window (P = 250 for 4 Hz); a second row at 5 Hz
    # (its own reference, P = 200)
    t = np.arange(2000) * DT
    r4, r5 = sine_reference(duration_s=2.0), sine_reference(duration_s=2.0, frequency_hz=5.0)
    c = 1e-3
    res = result(np.stack([r4 + c * t, r5 + c * t]), np.stack([r4, r5]))
    np.testing.assert_allclose(deviation_rms(res), [[c * 0.25] * 4, [c * 0.2] * 4], rtol=1e-9)
    # shared reference, 3 windows of (2000 − 1000)//3 = 333 samples ending the run
    res = result(np.stack([r4 + c * t, 2 * r4]), r4)
    d = deviation_rms(res, windows=3)
    assert d.shape == (2, 3)
    np.testing.assert_allclose(d[0], c * 0.25, rtol=1e-9)
    # 2 r: y(t) − y(t − P) = 0 exactly on a periodic motion
    np.testing.assert_allclose(d[1], 0, atol=1e-15)


def test_deviation_without_a_periodic_reference_is_y_itself():
    # a chirp repeats nowhere (period 0): the deviation is y; y = 2 mm on [1000, 1500), 3 mm after
    t = np.arange(2000) * DT
    r = np.sin(2 * np.pi * (2 + 3 * t) * t) * A
    y = np.where(t < 1.5, 2e-3, 3e-3)
    np.testing.assert_allclose(deviation_rms(result(y[None], r), windows=2)[0], [2e-3, 3e-3], rtol=1e-12)


def test_deviation_needs_four_samples_a_window():
    y = np.exp(np.arange(32) * 0.3)[None] * 1e-3  # growing fast, on a zero reference (period 1)
    assert deviation_rms(result(y, np.zeros(32)), windows=4).shape == (1, 4)  # 16 samples, 4 windows of 4
    assert deviation_rms(result(y[:, :30], np.zeros(30)), windows=4) is None  # 15 // 4 = 3 samples
    # the stability criterion then judges without the growth test
    assert loop_stable(result(y[:, :30], np.zeros(30))).tolist() == [True]


# --------------------------------------------------------------------------- loop_stable thresholds


def _growing(t, factor, level):
    """r plus a 6.6 Hz mode whose RMS grows by ``factor`` across the second half and ends at ``level``."""
    rate = np.log(factor) / 0.75  # window centres 1.125 s ... 1.875 s apart by 0.75 s
    env = np.exp(rate * (t - 1.875))
    return level * np.sqrt(2) * env * np.sin(2 * np.pi * 6.6 * t)


def test_growth_threshold_and_visibility():
    t = np.arange(2000) * DT
    r = sine_reference(duration_s=2.0)
    r_rms = A / np.sqrt(2)
    rows = [r + _growing(t, 1.3, 3 * r_rms),  # grows, visible, but less than 1.5x: stable
            r + _growing(t, 2.0, 3 * r_rms),  # grows 2x, visible: unstable
            r + _growing(t, 2.0, 0.5 * r_rms)]  # grows 2x, below the reference's RMS: stable
    res = result(np.stack(rows), r)
    assert loop_stable(res).tolist() == [True, False, True]
    assert loop_stable(res, growth=2.5).tolist() == [True, True, True]
    assert loop_stable(res, growth=1.2).tolist() == [False, False, True]
    assert loop_stable(res, visible=0.3).tolist() == [True, False, False]
    assert loop_stable(res, visible=5.0).tolist() == [True, True, True]
    # the deviation RMS of the mode alone, against the growth built in (windows of 250 samples)
    d = deviation_rms(res)
    assert d[1, -1] / d[1, 0] > 1.5 and d[0, -1] / d[0, 0] < 1.5


def test_a_deviation_that_rises_and_falls_is_not_growth():
    # 2x from the first to the last window, but falling in between: not sustained growth
    # (a chirp reference: not periodic, so the deviation is y itself; y a 50 Hz tone whose level is constant
    # in each of the four windows of the second half: RMS = level/√2)
    t = np.arange(2000) * DT
    r = np.sin(2 * np.pi * (2 + 3 * t) * t) * A
    tone = np.sqrt(2) * np.sin(2 * np.pi * 50 * t)
    window = np.clip((np.arange(2000) - 1000) // 250, 0, 3)
    rows = [np.array(lv)[window] * A * tone for lv in ([1.0, 3.0, 1.5, 2.5], [1.0, 1.5, 2.0, 2.5])]
    res = result(np.stack(rows), r)
    np.testing.assert_allclose(deviation_rms(res), [[1e-3, 3e-3, 1.5e-3, 2.5e-3], [1e-3, 1.5e-3, 2e-3, 2.5e-3]],
                               rtol=1e-6)
    assert loop_stable(res).tolist() == [True, False]


def test_blow_up_and_pinned_thresholds():
    t_len = 2000
    r = sine_reference(duration_s=2.0)
    y = np.tile(0.5 * r, (4, 1))
    y[0, 1500] = 9.9 * A  # one sample of the second half below 10x the amplitude
    y[1, 1500] = 10.1 * A  # and above
    y[2, 500] = 50 * A  # in the first half: not judged
    sat = np.zeros((4, t_len), bool)
    sat[0, 1000:1490] = True  # 49 % of the second half at the limit
    sat[3, 1000:1510] = True  # 51 %
    sat[2, :1000] = True  # the whole first half: not judged
    res = result(y, r, saturated=sat)
    assert loop_stable(res).tolist() == [True, False, True, False]
    assert loop_stable(res, blowup=11.0, pinned=0.52).tolist() == [True, True, True, True]
    assert loop_stable(res, blowup=9.0, pinned=0.48).tolist() == [False, False, True, False]
    # a zero reference has no amplitude to blow up against
    assert loop_stable(result(np.full((1, t_len), 1e-3), np.zeros(t_len))).tolist() == [True]


def test_non_finite_anywhere_is_unstable():
    r = sine_reference(duration_s=2.0)
    y = np.tile(0.5 * r, (3, 1))
    tau = np.zeros_like(y)
    y[0, 100] = np.nan  # in the first half
    tau[1, 100] = np.inf  # the torque, not the output
    assert loop_stable(result(y, r, torque=tau)).tolist() == [False, False, True]


# --------------------------------------------------------------------------- tracking metrics


def test_tracking_metrics_against_hand_computed_values():
    # y = 0.6 r: error −0.4 r, RMS 0.4 A/√2 over whole periods; RMS(y)/RMS(r) = 0.6; the torque a ramp of
    # slope 3 N·m/s (rate RMS 3) with a peak of 2 N·m before the window (the peak is over the whole run)
    t_len = 3000
    r = sine_reference(duration_s=3.0)
    t = np.arange(t_len) * DT
    tau = 3.0 * t - 8.0
    tau[100] = -2.0 + 0.0  # |−8 + 0.3| < 8: the start dominates
    tau[0] = -8.5
    sat = np.zeros((2, t_len), bool)
    sat[:, -250:] = True  # a quarter of a 1 s window
    y = np.stack([0.6 * r, r])
    m = tracking_metrics(result(y, r, torque=np.stack([tau, tau]), saturated=sat))
    np.testing.assert_allclose(m.rms_error_m, [0.4 * A / np.sqrt(2), 0.0], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(m.amplitude_ratio, [0.6, 1.0], rtol=1e-9)
    np.testing.assert_allclose(m.peak_torque_nm, [8.5, 8.5], rtol=1e-12)
    np.testing.assert_allclose(m.torque_rate_rms_nm_per_s, [3.0, 3.0], rtol=1e-9)
    np.testing.assert_allclose(m.saturated_fraction, [0.25, 0.25], rtol=1e-12)
    assert m.stable.tolist() == [True, True]


def test_tracking_window_and_sample_period():
    # the error steps from 0 to 1 mm at 2.5 s: over the last 0.5 s it is 1 mm, over the last 1 s 1/√2 mm
    t_len = 3000
    r = np.zeros(t_len)
    y = np.where(np.arange(t_len) >= 2500, 1e-3, 0.0)[None]
    tau = np.arange(t_len, dtype=float)[None] * 1e-3  # 1 N·m per second at dt = 1 ms
    res = result(y, r, torque=tau)
    assert tracking_metrics(res, window_s=0.5).rms_error_m[0] == pytest.approx(1e-3, rel=1e-12)
    assert tracking_metrics(res).rms_error_m[0] == pytest.approx(1e-3 / np.sqrt(2), rel=1e-12)
    # the same samples read at dt = 2 ms: 0.5 s is 250 samples; the torque rate halves
    m = tracking_metrics(res, window_s=0.5, dt_s=2e-3)
    assert m.rms_error_m[0] == pytest.approx(1e-3, rel=1e-12)
    assert m.torque_rate_rms_nm_per_s[0] == pytest.approx(0.5, rel=1e-9)
    # at least 4 samples: 1 ms of window is 4 samples of the 1 mm error
    assert tracking_metrics(res, window_s=1e-3).rms_error_m[0] == pytest.approx(1e-3, rel=1e-12)
    # a zero reference: the ratio is finite (RMS(r) floored), not NaN
    assert np.isfinite(tracking_metrics(res).amplitude_ratio[0])


def test_amplitude_ratio_against_each_scenarios_own_reference():
    # y = r₁ in both rows, the references r₁ and 2 r₁: RMS(y)/RMS(r) = 1 and 0.5, row by row
    r = sine_reference(duration_s=2.0)
    m = tracking_metrics(result(np.stack([r, r]), np.stack([r, 2 * r])))
    np.testing.assert_allclose(m.amplitude_ratio, [1.0, 0.5], rtol=1e-9)
    np.testing.assert_allclose(m.rms_error_m, [0.0, A / np.sqrt(2)], rtol=1e-9, atol=1e-18)


# --------------------------------------------------------------------------- variations, engines


def test_variations_scale_what_they_name():
    p = retuned_build().replace(cable_damping_motor_side_ns_per_m=3.0, cable_damping_knee_side_ns_per_m=5.0)
    c = vary(p, "coulomb", 0.5)
    assert (c.coulomb_nm, c.stiction_nm) == pytest.approx((1.5 * p.coulomb_nm, 1.5 * p.stiction_nm), rel=1e-12)
    assert c.motor_viscous_nms_per_rad == p.motor_viscous_nms_per_rad
    v = vary(p, "viscous", 2.0)
    assert (v.motor_viscous_nms_per_rad, v.cable_damping_motor_side_ns_per_m, v.cable_damping_knee_side_ns_per_m) == \
        pytest.approx((3 * p.motor_viscous_nms_per_rad, 9.0, 15.0), rel=1e-12)
    assert v.coulomb_nm == p.coulomb_nm
    b = vary(p, "both", 1.0)
    assert (b.coulomb_nm, b.stiction_nm, b.motor_viscous_nms_per_rad, b.cable_damping_knee_side_ns_per_m) == \
        pytest.approx((2 * p.coulomb_nm, 2 * p.stiction_nm, 2 * p.motor_viscous_nms_per_rad, 10.0), rel=1e-12)
    s = vary(p, "stiffness", 0.25)
    assert s.spring_stiffness_n_per_m == pytest.approx(0.75 * p.spring_stiffness_n_per_m, rel=1e-12)
    assert s == p.with_spring(0.75 * p.spring_stiffness_n_per_m)
    d = vary(p, "delay", 0.004)
    assert d.delay_s == pytest.approx(p.delay_s + 0.004, rel=1e-12)
    assert dataclasses.replace(d, delay_s=p.delay_s) == p
    # search intervals start at no change; the delay's is in seconds, the others fractions
    assert all(lo == 0.0 for _, (lo, _), _ in VARIATIONS.values())
    assert {n: u for n, (_, _, u) in VARIATIONS.items()} == {"coulomb": "fraction", "viscous": "fraction",
                                                             "both": "fraction", "stiffness": "fraction", "delay": "s"}
    assert VARIATIONS["stiffness"][1][1] < 1  # the spring cannot soften by 100 %


def test_engine_choice_and_threads():
    ff = Feedforward(0.0)
    assert use_kernel("numpy", ff) is False
    with pytest.raises(ValueError, match="unknown engine"):
        use_kernel("gpu", ff)

    class Opaque:  # a controller the kernel does not know
        def step(self, r, y):
            return 0.0

    assert use_kernel(None, Opaque()) is False
    with pytest.raises(ValueError, match="cannot run"):
        use_kernel("kernel", Opaque())
    assert kernel_threads(1) == 1 and kernel_threads(LANES) == 1 and kernel_threads(LANES + 1) is None


@pytest.mark.parametrize("n, period", [(2000, 400), (2000, 333), (3000, 104), (10001, 250), (2000, 1)])
def test_reference_period_finds_periods_the_tail_does_not_hold_whole(n, period):
    # r[k] = r[k − P] exactly; the second half (1000 samples) holds 2.5 periods of 400: a spectral
    # peak alone (the old method) fell between two bins and returned 0, "not periodic"
    t = np.arange(n)
    r = np.sin(2 * np.pi * t / period) + 0.3 * np.sin(2 * np.pi * 3 * t / period + 0.2) if period > 1 else np.ones(n)
    assert reference_period(r) == period


def test_reference_period_of_noise_or_a_non_whole_period_is_zero():
    assert reference_period(np.random.default_rng(0).standard_normal(2000)) == 0
    assert reference_period(np.sin(2 * np.pi * 4.3e-3 * np.arange(10000))) == 0  # 232.56 samples: no whole period


def test_reference_period_is_decided_sample_by_sample_not_by_the_energy_filter():
    # the FFT's squared differences only shortlist shifts (their rounding allowance is ~1e-9 of the
    # energy); the period is the shortest shift with max |r[k] − r[k − P]| <= rtol·max|r|, exactly
    k = np.arange(2000)
    base = np.sin(2 * np.pi * k / 250)
    glitch = base.copy()
    glitch[1500] += 5e-9  # 5× the tolerance (1e-9 of the amplitude), but 5e-9/√1000 in RMS
    assert reference_period(base) == 250 and reference_period(glitch) == 0
    # a 1e-7 subharmonic: 250 is shortlisted (RMS difference ~1e-7) but fails the exact test, 500 passes
    assert reference_period(base + 1e-7 * np.sin(2 * np.pi * k / 500)) == 500
