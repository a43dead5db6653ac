"""The online-estimation study's runs (workbench.online.studies), short: a few seconds each."""

import math

import numpy as np
import pytest

from workbench.online.studies import (EMPS_PUBLISHED, delay_step, emps_online, forgetting_schemes,
                                      operating_motion, shared, spring_change, spring_pair, windup)
from workbench.online.study import knee_physical_noise
from workbench.params import reduce, retuned_build

BEFORE, AFTER = retuned_build().with_spring(180e3), retuned_build()
SHORT = dict(duration_s=12.0, change_s=6.0)  # three 2 s periods a half: fit_sopdt drops one, averages two


@pytest.fixture(scope="module")
def sc():
    return spring_change(BEFORE, AFTER, seed=0, **SHORT)


def test_spring_change_follows_the_plant_through_the_change(sc):
    assert sc.u.shape == sc.y.shape == (12000,) and sc.period_samples == 2000
    # the reference is the reduced model of each knee (the same as params.reduce's)
    assert sc.true_after == reduce(AFTER).sopdt() and sc.true_before == reduce(BEFORE).sopdt()
    s = sc.summary
    # online a0/b0 against the truth: within 3 % before and after (the full report, 20 s, is within 0.1 % for a0);
    # a1 is not (friction lumps into damping: about +8 %), so it is not checked against the truth
    for k in ("a0", "b0"):
        assert s[f"{k}_before"] == pytest.approx(getattr(sc.true_before, k), rel=0.03), k
        assert s[f"{k}_after"] == pytest.approx(getattr(sc.true_after, k), rel=0.03), k
    # the spring change is found within 0.2 s, and the restart lets a0 settle well before the memory would
    assert any(sc.change_s <= t < sc.change_s + 0.2 for t in s["detected_change_times_s"])
    assert s["convergence_time_s"] < 0.5 < s["convergence_time_without_restart_s"]
    # k ∝ a0/b0 with the input gain known: the mapped stiffness follows the spring (the truth's ratio ~ 0.59)
    assert s["stiffness_after"] / s["stiffness_before"] == pytest.approx(sc.stiffness_true[1] / sc.stiffness_true[0],
                                                                         rel=0.05)


def test_forgetting_schemes_reuse_the_default_runs_and_all_settle_with_the_restart(sc):
    runs = forgetting_schemes(sc, last_s=2.0, schemes=("directional (default)", "exponential"))
    assert [(r.scheme, r.restart) for r in runs] == [("directional (default)", True), ("directional (default)", False),
                                                     ("exponential", True), ("exponential", False)]
    assert runs[0].a0_end == sc.tracking.final["a0"] and runs[1].a0_end == sc.no_restart.final["a0"]
    for r in runs:
        assert r.a0_end == pytest.approx(sc.true_after.a0, rel=0.03) and 0 < r.a0_scatter < 0.05
    assert all(r.convergence_s < 0.5 for r in runs if r.restart)


def test_delay_step_estimates_both_delays():
    dl = delay_step(AFTER, delay_after_s=12e-3, seed=0, **SHORT)
    s = dl.summary
    assert (s["true_before_s"], s["true_after_s"]) == (AFTER.delay_s, 12e-3)
    # online and batch agree to ¼ sample; both within 0.5 ms of the drive (the cable mode adds about 0.2 ms)
    for when, truth in (("before", 7e-3), ("after", 12e-3)):
        assert abs(s["error_vs_batch_samples"][when]) < 0.25, when
        assert abs(s[f"batch_{when}_s"] - truth) < 0.5e-3, when
    assert math.isfinite(s["convergence_time_s"])


def test_windup_exponential_forgetting_winds_up_and_the_monitor_freezes():
    wu = windup(AFTER, seed=0, multisine_s=2.0, sine_s=3.0)
    assert set(wu.traces) == set(wu.trace_growth)
    for w in wu.traces.values():
        assert w.t_s.shape == w.trace.shape == w.a0.shape == (100,)  # a row per 50 samples of 5 s
    g = wu.trace_growth
    # λ^−k bounds the exponential growth, k = 3200 samples from the reference row (1.8 s) to the end (5 s):
    # λ = 1 − 1/2500, λ^−3200 ≈ 3.6; the sine refreshes two directions, so the trace grows by less
    assert wu.traces["exponential, no freeze"].t_s[35] == pytest.approx(1.8)
    assert 1.5 < g["exponential, no freeze"] < (1 / wu.forgetting) ** 3200
    assert g["directional, no freeze"] < 0.5 * g["exponential, no freeze"]
    assert g["bounded (trace ≤ 1), no freeze"] < g["exponential, no freeze"]
    frozen = wu.traces["exponential + monitor freeze"].frozen_at_s
    assert frozen is not None and wu.sine_start_s < frozen < 5.0


def test_operating_motion_the_dither_makes_the_closed_loop_identifiable():
    op = operating_motion(BEFORE, AFTER, seed=0, **SHORT)
    ps, od = op.summary["pure_sine"], op.summary["with_dither"]
    assert od["excited_fraction"] > 0.5 > ps["excited_fraction"]
    assert od["command_rms_a"] > ps["command_rms_a"]
    # closed loop: biased by a few percent, within 10 % of the truth after the change
    assert od["a0_after"] == pytest.approx(reduce(AFTER).sopdt().a0, rel=0.10)
    assert 0 < op.freeze_threshold < 1


def test_emps_online_agrees_with_the_published_idim_ls():
    em = emps_online()
    # the report: online (rls) and iv within a few percent of the published IDIM-LS for M and Fv
    for k in ("mass", "damping"):
        assert em.summary[k] == pytest.approx(EMPS_PUBLISHED[k], rel=0.05), k
        assert em.iv[k] == pytest.approx(EMPS_PUBLISHED[k], rel=0.05), k
    assert set(em.summary["difference_from_batch_percent"]) == {"mass", "damping", "coulomb", "offset"}
    assert math.isfinite(em.convergence_s) and em.warnings == ()


def test_knee_physical_noise_iv_is_unbiased_without_noise():
    kp = knee_physical_noise(fractions=(0.0,), seeds=range(2))
    assert [p.estimator for p in kp.points] == ["iv", "rls"] and kp.input_delay_s == pytest.approx(7e-3)
    # the noise-free record against its own batch IDIM-LS: M and K within 1 % (the report: 0.0x %)
    for p in kp.points:
        for k in ("mass", "stiffness"):
            assert abs(p.bias[k]) < 0.01, (p.estimator, k)
        assert np.isfinite(p.scatter["mass"])


def test_spring_pair_is_the_retuned_build_with_the_first_builds_spring_then_its_own():
    before, after = spring_pair()
    assert (before, after) == (BEFORE, AFTER)
    assert before.spring_stiffness_n_per_m == 180e3 and after.spring_stiffness_n_per_m == pytest.approx(70.6e3)


def test_shared_runs_a_study_once_per_arguments():
    calls = []

    def study(a, *, b=0):
        calls.append((a, b))
        return [a, b]

    first = shared(study, 1, b=2)
    # the same arguments (however the options are ordered) give the very same object, computed once
    assert shared(study, 1, b=2) is first and calls == [(1, 2)]
    assert shared(study, 1, b=3) == [1, 3] and calls == [(1, 2), (1, 3)]
