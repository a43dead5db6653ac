"""The CUSUM recursion, run_online's bookkeeping and the small helpers of track, by hand (issue 16).

Reference for the detector: Page's CUSUM on block log mean squares (Basseville & Nikiforov 1993,
sec. 2.2; module docstring of workbench/online/track.py): per block of B samples,
z = ln(mean e²) − ln σ0² − ½ ln κ, g = max(0, g + z), alarm at g > h with onset the end of the
last block at g = 0. The errors below are block-constant (|e| = c over a block, so mean e² = c²),
which makes every g a sum of logarithms written out in the test.
"""

import dataclasses
import math

import numpy as np
import pytest

from workbench.data import make_record
from workbench.errors import FitError
from workbench.online.track import CusumDetector, _delay_window, _physical_delay, _prefilter_band, convergence_time, run_online

DT = 1e-3


def feed_blocks(det, levels, block):
    """Feed blocks of constant |e| = level (NaN: a block of missing errors); the alarms' (block index, onset)."""
    alarms = []
    for j, c in enumerate(levels):
        for i in range(block):
            out = det.update(c if i % 2 else -c)  # the sign is irrelevant: e² is tested
            if out is not None:
                alarms.append((j, out))
    return alarms


def test_statistic_is_the_sum_of_log_ratios_minus_the_drift():
    # κ = e² (drift 1), reference from the first block (ln σ0² = 0), no warm-up: a block at e = e^1.5 adds
    # ln(e³) − 0 − 1 = 2 to g: g = 2, 4, 6 > h = 5 at the third such block; the onset is the end of
    # the last block with g = 0 (block 4, t = 5 blocks)
    block = 10
    det = CusumDetector(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=5.0, warmup_s=0.0,
                        reference_s=1.0)
    g = []
    levels = [1.0] * 5 + [math.exp(1.5)] * 3
    alarms = []
    for j, c in enumerate(levels):
        a = feed_blocks(det, [c], block)
        alarms += [(j, o) for _, o in a]
        g.append(det.statistic)
    assert g[:5] == [0.0] * 5
    assert g[5:7] == [pytest.approx(2.0), pytest.approx(4.0)]
    assert alarms == [(7, pytest.approx(5 * block * DT))]
    assert det.change_times_s == [pytest.approx(5 * block * DT)]
    assert det.statistic == 0.0  # reset at the alarm


def test_a_rise_below_the_drift_never_alarms():
    # ln(mean e²/σ0²) = 2 ln 2 < ½ ln κ = ½ ln 30: z < 0 every block
    det = CusumDetector(dt_s=DT, block_s=0.01, warmup_s=0.0, reference_s=1e9)
    assert feed_blocks(det, [1.0] + [2.0] * 500, 10) == []
    assert det.statistic == 0.0


def test_the_reference_follows_quiet_blocks_at_its_gain():
    # reference_s = block_s: gain 1, the reference is the last quiet block's level. After blocks at
    # e = 1 then 10 (a rise of ln 100 − drift 1 = 3.6 per block, h = 100 not reached) the statistic is
    # measured against ln 1; the same run with blocks at e = 0.1 first (quiet: the reference follows
    # down to ln 0.01) gives 2·ln 100 more in the first rising block
    block = 10
    kw = dict(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=100.0, warmup_s=0.0,
              reference_s=block * DT)
    a = CusumDetector(**kw)
    feed_blocks(a, [1.0, 1.0, 10.0], block)
    assert a.statistic == pytest.approx(math.log(100.0) - 1.0)
    b = CusumDetector(**kw)
    feed_blocks(b, [1.0, 0.1, 10.0], block)
    assert b.statistic == pytest.approx(math.log(100.0) - math.log(0.01) - 1.0)
    # gain ½ (reference_s = 2 blocks): the reference goes half way, ln σ0² = ½ ln 0.01
    c = CusumDetector(**dict(kw, reference_s=2 * block * DT))
    feed_blocks(c, [1.0, 0.1, 10.0], block)
    assert c.statistic == pytest.approx(math.log(100.0) - 0.5 * math.log(0.01) - 1.0)


def test_no_test_during_warm_up_and_hold_off():
    # warm-up 0.1 s = 10 blocks of 10 ms from the first block: a rise inside it is learned, not tested;
    # after an alarm the hold-off (0.05 s) also raises none, and the level is re-learned at gain
    # min(1, 3·block/holdoff) = 0.6
    block = 10
    det = CusumDetector(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=5.0, warmup_s=0.1,
                        holdoff_s=0.05, reference_s=1e9)
    assert feed_blocks(det, [1.0] * 5 + [1e3] * 5, block) == []  # all inside the warm-up
    assert det.statistic == 0.0
    det2 = CusumDetector(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=5.0, warmup_s=0.0,
                         holdoff_s=0.05, reference_s=1e9)
    alarms = feed_blocks(det2, [1.0, 1e3, 1e6, 1e6, 1e6, 1e6, 1e6, 1e9], block)
    # ln(1e6) − 1 = 12.8 > 5 at block 1 (onset t = 0.01, the end of block 0); the hold-off (t < 0.02 + 0.05)
    # covers blocks 2-5; the reference is then the alarm block's level, which stays, so g stays 0 until
    # the jump to 1e9 at block 7 (onset the end of block 6, t = 0.07)
    assert [j for j, _ in alarms] == [1, 7]
    assert alarms[0][1] == pytest.approx(0.01) and alarms[1][1] == pytest.approx(0.07)


def test_relearning_gain_after_an_alarm():
    # the alarm at block 1 (level 1 → e^3: 6 − 1 > h = 2) resets the reference to that block's ln e^6 = 6;
    # through the hold-off (0.095 s from t = 0.02: blocks 2-10) it moves toward each block's level at
    # gain min(1, 3·block/holdoff) = 0.3158: blocks at e^4 (ln mean e² = 8) take it to
    # 8 − 2·(1 − 0.3158)^9; the first tested block, at e^4.8, adds 9.6 − ref − 1 (> 0, < h)
    block, holdoff = 10, 0.095
    det = CusumDetector(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=2.0, warmup_s=0.0,
                        holdoff_s=holdoff, reference_s=1e9)
    feed_blocks(det, [1.0, math.exp(3.0)], block)
    assert det.change_times_s == [pytest.approx(0.01)]
    feed_blocks(det, [math.exp(4.0)] * 9, block)
    assert det.statistic == 0.0
    ref = 8.0 - 2.0 * (1 - 3 * block * DT / holdoff) ** 9
    feed_blocks(det, [math.exp(4.8)], block)
    assert det.statistic == pytest.approx(9.6 - ref - 1.0, rel=1e-9)
    assert 0 < det.statistic < 2.0


def test_missing_errors_are_left_out_of_the_block_mean():
    # a block with half its errors NaN: the mean square is over the finite ones only
    block = 10
    kw = dict(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=100.0, warmup_s=0.0, reference_s=1e9)
    det = CusumDetector(**kw)
    feed_blocks(det, [1.0], block)
    for i in range(block):
        det.update(math.nan if i < 5 else 10.0)
    assert det.statistic == pytest.approx(math.log(100.0) - 1.0)
    # a block of NaN only: no decision, no change
    feed_blocks(det, [math.nan], block)
    assert det.statistic == pytest.approx(math.log(100.0) - 1.0)


def test_block_length_is_rounded_to_whole_samples():
    det = CusumDetector(dt_s=DT, block_s=0.0204)
    assert det.block == 20 and det.block_s == pytest.approx(0.020)
    assert CusumDetector(dt_s=DT, block_s=1e-4).block == 1


class Scripted:
    """An estimator returning scripted errors and frozen flags; counts restarts."""

    def __init__(self, errors, frozen):
        self.errors, self.frozen_at = list(errors), list(frozen)
        self.k, self.restarts, self.frozen = 0, 0, True
        self.seen = []

    def update(self, u, y):
        self.seen.append((u, y))
        e = self.errors[self.k]
        self.frozen = self.frozen_at[self.k]
        self.k += 1
        return e

    def estimate(self):
        k = self.k

        class Est:
            n_updates = k
            excited = k % 2 == 0
            excitation_level = 0.1 * k

            def values(self):
                return {"a": float(k), "b": -float(k)}

        return Est()

    def restart(self):
        self.restarts += 1


def test_run_online_rows_errors_and_counts():
    # 23 samples, every 5: rows after samples 4, 9, 14, 19 and the last, 22; the rms over each row's samples
    n = 23
    errors = np.arange(1.0, n + 1)
    errors[7] = math.nan
    frozen = [k % 3 == 0 for k in range(n)]
    est = Scripted(errors, frozen)
    u, y = np.arange(n) * 0.5, -np.arange(n) * 1.0
    tr = run_online(est, u, y, dt_s=0.01, t0_s=2.0, every=5)
    assert est.seen == list(zip(u.tolist(), y.tolist()))
    ends = [4, 9, 14, 19, 22]
    np.testing.assert_allclose(tr.estimates["time"], 2.0 + 0.01 * np.array(ends))
    np.testing.assert_allclose(tr.estimates["a"], np.array(ends) + 1.0)  # estimate() after sample k: k + 1 updates
    starts = [0, 5, 10, 15, 20]
    rms = [math.sqrt(np.nanmean(errors[s:e + 1] ** 2)) for s, e in zip(starts, ends)]
    np.testing.assert_allclose(tr.diagnostics["prediction_error_rms"], rms, rtol=1e-12)
    assert tr.diagnostics["frozen"].tolist() == [frozen[e] for e in ends]
    assert tr.diagnostics["excited"].tolist() == [(e + 1) % 2 == 0 for e in ends]
    np.testing.assert_allclose(tr.diagnostics["excitation_level"], 0.1 * (np.array(ends) + 1))
    # updated: a finite error from an unfrozen step
    updated = sum(1 for k in range(n) if errors[k] == errors[k] and not frozen[k])
    assert tr.excited_fraction == pytest.approx(updated / n)
    assert tr.final == {"a": 23.0, "b": -23.0}
    assert tr.model == "custom" and tr.every == 5 and tr.dt_s == 0.01
    assert tr.keys == ("a", "b")


def test_run_online_keys_and_mapping():
    n = 10
    est = Scripted(np.ones(n), [False] * n)
    calls = []

    def mapping(e):
        calls.append(e.n_updates)
        if e.n_updates < 6:
            raise ValueError("not physical yet")
        return {"m": 2.0 * e.n_updates}

    tr = run_online(est, np.zeros(n), np.zeros(n), dt_s=1e-3, every=2, keys=("b",), mapping=mapping)
    assert list(tr.estimates.columns) == ["time", "b", "m"]
    assert np.isnan(tr.estimates["m"].iloc[:2]).all()  # rows before the first successful mapping
    np.testing.assert_allclose(tr.estimates["m"].iloc[2:], [12.0, 16.0, 20.0])
    assert calls == [2, 4, 6, 8, 10]


def test_run_online_feeds_the_detector_and_restarts_at_an_alarm():
    # errors at 1 then 1e3 from sample 200; the detector (block 10, no warm-up) alarms once; with
    # restart_on_change the estimator is restarted once, without it never; frozen samples are fed as NaN
    n = 400
    errors = np.where(np.arange(n) < 200, 1.0, 1e3)
    for restart, count in ((True, 1), (False, 0)):
        est = Scripted(errors, [False] * n)
        det = CusumDetector(dt_s=DT, block_s=0.01, warmup_s=0.0, holdoff_s=10.0)
        tr = run_online(est, np.zeros(n), np.zeros(n), dt_s=DT, t0_s=5.0, detector=det, restart_on_change=restart)
        assert est.restarts == count
        assert tr.change_times_s == (pytest.approx(5.0 + 0.2),)
    # all frozen: the detector sees only NaN, so no alarm
    est = Scripted(errors, [True] * n)
    tr = run_online(est, np.zeros(n), np.zeros(n), dt_s=DT, detector=CusumDetector(dt_s=DT, block_s=0.01, warmup_s=0.0))
    assert tr.change_times_s == () and est.restarts == 0 and tr.excited_fraction == 0.0


def test_run_online_rejects_bad_input():
    est = Scripted([1.0], [False])
    with pytest.raises(ValueError, match="same, non-zero length"):
        run_online(est, np.zeros(3), np.zeros(2), dt_s=DT)
    with pytest.raises(ValueError, match="same, non-zero length"):
        run_online(est, np.zeros(0), np.zeros(0), dt_s=DT)
    for every in (0, True, 2.0):
        with pytest.raises(ValueError, match="every"):
            run_online(est, np.zeros(3), np.zeros(3), dt_s=DT, every=every)


def test_convergence_time_counts_only_after_and_nan_as_outside():
    t = np.arange(8) * 0.5
    x = np.array([9.0, 1.0, 1.0, math.nan, 1.0, 1.0, 1.0, 1.0])
    # after 0.5 s: the NaN at t = 1.5 is outside, so inside for good from t = 2.0
    assert convergence_time(t, x, after_s=0.5, target=1.0, tolerance=0.0) == pytest.approx(1.5)
    # a band edge counts as inside: |x − target| <= tolerance
    assert convergence_time(t, np.r_[9.0, np.full(7, 1.5)], after_s=0.0, target=1.0, tolerance=0.5) == 0.5
    assert math.isnan(convergence_time(t, x, after_s=10.0, target=1.0, tolerance=1.0))


def record(fs_hz, band_hz=None, n=64):
    t = np.arange(n) / fs_hz
    return make_record(t, {"u": np.sin(t), "y": np.cos(t)}, band_hz=band_hz)


@pytest.mark.parametrize("fs, band, expected", [
    (1000.0, None, (1.0, 60.0)),
    (1000.0, (2.0, 40.0), (1.0, 80.0)),  # hi = 2·40
    (1000.0, (0.5, 300.0), (0.25, 400.0)),  # lo = 0.5·0.5, hi capped at 0.8·Nyquist
    (1000.0, (0.0, 10.0), (1.0, 60.0)),  # a band from 0 leaves lo at 1 Hz
    (100.0, None, (1.0, 40.0)),
    (20.0, None, (0.8, 8.0)),  # lo at most a tenth of hi
])
def test_prefilter_band(fs, band, expected):
    assert _prefilter_band(record(fs, band)) == pytest.approx(expected)


def test_delay_window_is_the_start_of_the_record_and_at_least_32_samples():
    rec = record(1000.0, (1.0, 30.0), n=200)
    u = np.arange(200.0)
    w = _delay_window(rec, u, 0.1)
    assert w.n_samples == 100 and np.array_equal(w.u, u[:100]) and np.array_equal(w.y, rec.y[:100])
    assert w.band_hz == rec.band_hz
    assert _delay_window(rec, u, 0.001).n_samples == 32
    assert _delay_window(rec, u, 5.0).n_samples == 200


def test_physical_delay_given_and_sidecar():
    rec = record(1000.0, n=64)
    assert _physical_delay(rec, rec.u, input_delay_s=0.004, stiffness=True, window_s=2.0) == (0.004, "given", None, ())
    side = make_record(rec.t, {"u": rec.u, "y": rec.y}, meta={"delay_s": 0})
    assert _physical_delay(side, side.u, input_delay_s=None, stiffness=True, window_s=2.0) == (0.0, "sidecar", None, ())
    for bad in (-1e-3, True, [0.007]):
        with pytest.raises(FitError, match="meta.delay_s"):
            _physical_delay(make_record(rec.t, {"u": rec.u, "y": rec.y}, meta={"delay_s": bad}), rec.u,
                            input_delay_s=None, stiffness=True, window_s=2.0)


def sopdt_record(seconds=1):
    import scipy.signal

    from workbench.ident.sopdt import sopdt_discrete
    from workbench.params import reduce, retuned_build
    from workbench.signals import multisine

    ms = multisine(fs_hz=1000, period_s=1.0, band_hz=(5, 30), n_periods=seconds, rms=1.0, seed=0)
    num, den = sopdt_discrete(reduce(retuned_build()).sopdt(), dt_s=DT)
    y = scipy.signal.lfilter(num, den, ms.u) + 1e-6 * np.random.default_rng(0).standard_normal(ms.u.size)
    return make_record(ms.t, {"u": ms.u, "y": y}, band_hz=(5, 30))


@pytest.mark.parametrize("rows_per_s, every", [(2000.0, 1), (1000.0, 1), (300.0, 3), (100.0, 10)])
def test_track_rows_are_floor_of_fs_over_rows_per_s_and_at_least_one_per_sample(rows_per_s, every):
    from workbench.online.track import track

    rec = sopdt_record()
    rec = make_record(rec.t[:300], {"u": rec.u[:300], "y": rec.y[:300]}, band_hz=(5, 30))
    tr = track(rec, rows_per_s=rows_per_s, detect_changes=False, start_window_s=0.3)
    assert tr.every == every and len(tr.estimates) == math.ceil(300 / every)


@pytest.mark.parametrize("rows_per_s", [0.0, math.inf, -5.0])
def test_track_refuses_rows_per_s_that_is_not_a_positive_number(rows_per_s):
    from workbench.online.track import track

    with pytest.raises(ValueError, match="rows_per_s"):
        track(record(1000.0, (1.0, 30.0)), rows_per_s=rows_per_s)


def test_run_online_carries_the_sopdt_intervals_candidate_and_noise():
    # with OnlineSopdt(estimator="iv") every row has the 95 % half-widths of the kept keys (only those),
    # and the diagnostics the estimate's candidate and delay and the online noise estimate
    from workbench.online.sopdt import OnlineSopdt

    rec = sopdt_record()
    for keys, ci in ((("b0", "a0"), ["b0_ci95", "a0_ci95"]), (None, ["b0_ci95", "a1_ci95", "a0_ci95", "delay_s_ci95"])):
        est = OnlineSopdt(dt_s=DT, estimator="iv")
        tr = run_online(est, rec.u[:900], rec.y[:900], dt_s=DT, every=300, keys=keys)
        assert [c for c in tr.estimates.columns if c.endswith("_ci95")] == ci
        final = est.estimate()
        want = est.intervals(final)
        assert dict(tr.intervals) == pytest.approx({f"{k}_ci95": want[k] for k in (keys or want)})
        assert tr.diagnostics["candidate"].iloc[-1] == final.candidate
        assert tr.diagnostics["delay_samples"].iloc[-1] == final.delay_samples
        assert tr.diagnostics["noise_std"].iloc[-1] == est.output_noise_std == tr.output_noise_std
        assert tr.estimator == "iv" and tr.model == "sopdt" and final.n_updates > 0
        assert np.isfinite(list(tr.intervals.values())).all()


@pytest.mark.parametrize("name", ["dt_s", "block_s", "threshold", "reference_s"])
def test_cusum_refusals_name_the_option(name):
    with pytest.raises(ValueError, match=rf"^{name} must be a finite number > 0"):
        CusumDetector(**{"dt_s": DT, name: 0.0})


def test_a_block_of_exactly_zero_errors_is_skipped():
    # mean e² = 0 has no logarithm: no decision, the statistic kept
    det = CusumDetector(dt_s=DT, block_s=0.01, variance_ratio=math.e**2, threshold=100.0, warmup_s=0.0, reference_s=1e9)
    feed_blocks(det, [1.0, 10.0, 0.0], 10)
    assert det.statistic == pytest.approx(math.log(100.0) - 1.0)


def test_warm_up_learns_the_level_toward_each_block():
    # in the warm-up the reference moves toward each block's level at block_s/reference_s (here ½), so after
    # blocks at ln mean e² = 0 then 2 the reference is 1, and a first tested block at e^2 (ln 4) adds 4 − 1 − 1
    block = 10
    det = CusumDetector(dt_s=DT, block_s=block * DT, variance_ratio=math.e**2, threshold=100.0, warmup_s=0.015,
                        reference_s=2 * block * DT)
    feed_blocks(det, [1.0, math.e, math.e**2], block)
    assert det.statistic == pytest.approx(4.0 - 1.0 - 1.0)


def test_track_sopdt_maps_to_physical_with_the_input_gain_and_takes_a_nominal():
    from workbench.online.sopdt import REPORT_SOPDT, start_scales
    from workbench.online.track import _prefilter_band, track

    rec = sopdt_record()
    # (to_physical needs the gain: without it the mapping fails and the columns are NaN)
    tr = track(rec, input_gain_nm_per_a=0.3957, detect_changes=False)
    est = tr.final
    assert {"mass", "damping", "stiffness"} <= set(tr.estimates.columns)
    assert np.isfinite([est["mass"], est["damping"], est["stiffness"]]).all()
    nominal = dataclasses.replace(REPORT_SOPDT, b0=2.0 * REPORT_SOPDT.b0)
    given = track(rec, options={"nominal": nominal}, detect_changes=False)
    assert given.scales == start_scales(rec.u, rec.y, dt_s=DT, band_hz=_prefilter_band(rec), nominal=nominal)


def test_track_physical_reports_its_estimator_and_errors_name_the_record():
    from workbench.online.track import track

    force, q = physical_record()
    rec = make_record(np.arange(q.size) * DT, {"u": force, "y": q}, source="axis.csv")
    assert track(rec, model="physical", input_delay_s=0.0, detect_changes=False).estimator == "iv"
    assert track(rec, model="physical", input_delay_s=0.0, detect_changes=False, estimator="rls").estimator == "rls"
    with pytest.raises(FitError) as err:
        track(rec, model="physical", input_delay_s=0.0, options={"scheme": "fast"})
    assert err.value.path == "axis.csv"


def physical_record(n=1500):
    t = np.arange(n) * DT
    q = 0.05 * np.sin(2 * np.pi * 1.3 * t) + 0.02 * np.sin(2 * np.pi * 4.1 * t)
    v = np.gradient(q, DT)
    acc = np.gradient(v, DT)
    return 2.0 * acc + 3.0 * v + 40.0 * q, q


@pytest.mark.parametrize("kw, message", [(dict(model="arx"), "model must be one of sopdt, physical, got 'arx'"),
                                         (dict(estimator="ls"), "estimator must be one of rls, iv, got 'ls'")])
def test_track_refuses_an_unknown_model_or_estimator_naming_the_choices(kw, message):
    from workbench.online.track import track

    with pytest.raises(FitError, match=f"^{message}$"):
        track(record(1000.0), **kw)


def test_track_physical_filters_at_twice_the_records_band():
    # a record with a band: the state-variable filter's cutoff is 2·f_hi (at most 0.4 fs), as the batch
    # `identify --model physical` filters; the same run as OnlinePhysical at that cutoff
    from workbench.online.physical import OnlinePhysical
    from workbench.online.track import track

    force, q = physical_record()
    rec = make_record(np.arange(q.size) * DT, {"u": force, "y": q}, band_hz=(1.0, 10.0))
    tr = track(rec, model="physical", input_delay_s=0.0, detect_changes=False)
    ref = run_online(OnlinePhysical(dt_s=DT, cutoff_hz=20.0, input_delay_s=0.0, estimator="iv"), force, q, dt_s=DT,
                     every=tr.every, keys=tr.keys)
    np.testing.assert_allclose(tr.estimates.to_numpy(float), ref.estimates.to_numpy(float), rtol=1e-12, equal_nan=True)
