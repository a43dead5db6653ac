"""What the online-estimation and online-noise reports state (workbench.online.report_data), on hand-made study results.

Each study result is a stand-in with round numbers, so every table cell and claim has a
known answer worked out by hand in the comments (the functions only read attributes).
"""

import math
from types import SimpleNamespace as NS

import numpy as np
import pandas as pd
import pytest

from workbench.online.report_data import (bench_table, emps_facts, noise_results, noise_sweep_facts, noisy_table,
                                          online_results, operating_facts, physical_noise_facts, scheme_facts,
                                          spring_facts)
from workbench.online.studies import DELAY_TOL_S, EMPS_PUBLISHED, SETTLE_TOL, SchemeRun
from workbench.online.study import NoisePoint, NoiseSweep, PhysicalNoisePoint


def _spring_change():
    true = {"a0_before": 400.0, "a0_after": 300.0, "b0_before": 2.0, "b0_after": 2.0, "a1_before": 10.0,
            "a1_after": 10.0, "stiffness_before": 5.0, "stiffness_after": 4.0, "delay_s": 7e-3}
    batch = {"a0_before": 404.0, "a0_after": 303.0, "b0_before": 2.1, "b0_after": 2.1, "a1_before": 12.0,
             "a1_after": 12.5, "stiffness_before": 5.1, "stiffness_after": 4.1, "delay_before_s": 8e-3,
             "delay_after_s": 8.5e-3}
    summary = {"a0_before": 402.0, "a0_after": 333.3, "b0_before": 2.05, "b0_after": 2.31, "a1_before": 11.0,
               "a1_after": 12.0, "stiffness_before": 5.05, "stiffness_after": 4.2, "delay_before_s": 8.2e-3,
               "delay_after_s": 8.25e-3, "true": true, "batch": batch}
    return NS(summary=summary, batch_after=NS(a0=303.0, b0=2.1, a1=12.5, delay_s=8.5e-3),
              true_after=NS(a0=300.0, b0=2.0, a1=10.0, delay_s=7e-3))


def test_spring_facts_table_and_claims():
    f = spring_facts(_spring_change())
    t = f.table.set_index("quantity")
    assert list(t.index) == ["b0", "a1 (1/s)", "a0 (1/s²)", "stiffness k (N·m/rad)", "delay (ms)"]
    assert t.loc["a0 (1/s²)"].tolist() == [400.0, 404.0, 402.0, 300.0, 303.0, 333.3]
    # the delay in ms; its truth is the drive's delay on both sides of the change
    np.testing.assert_allclose(t.loc["delay (ms)"].to_numpy(dtype=float), [7.0, 8.0, 8.2, 7.0, 8.5, 8.25], rtol=1e-12)
    assert f.a0_vs_batch == pytest.approx(333.3 / 303 - 1)  # +10 %
    assert f.b0_vs_batch == pytest.approx(0.1)  # 2.31 / 2.1
    assert f.delay_vs_batch_s == pytest.approx(-0.25e-3)  # 8.25 − 8.5 ms
    assert f.batch_a1_bias == pytest.approx(0.25)  # 12.5 / 10: friction lumped into damping
    assert f.cable_delay_s == pytest.approx(1.5e-3)  # 8.5 − 7 ms


def test_scheme_facts_take_the_restart_runs_only():
    runs = [SchemeRun("directional (default)", True, 0.5, 300.0, 0.01, 8e-3, 5.0),
            SchemeRun("directional (default)", False, 4.0, 290.0, 0.02, 8e-3, 5.0),
            SchemeRun("kalman", True, 0.8, 301.0, 0.03, 8.1e-3, 5.0),
            SchemeRun("kalman", False, 9.0, 280.0, 0.04, 8.2e-3, 5.0)]
    f = scheme_facts(runs)
    assert f.slowest_with_restart_s == 0.8  # not the 9 s of the run without the restart
    assert f.scatter_with_restart == {"directional (default)": 0.01, "kalman": 0.03}
    assert list(f.table.columns) == ["scheme", "restart at detected change", "convergence after the change (s)",
                                     "a0 at the end (1/s²)", "a0 scatter, last 5 s (%)", "delay at the end (ms)"]
    assert f.table["a0 scatter, last 5 s (%)"].tolist() == pytest.approx([1.0, 2.0, 3.0, 4.0])
    assert f.table["delay at the end (ms)"].tolist() == pytest.approx([8.0, 8.0, 8.1, 8.2])


def test_operating_facts_count_only_finite_estimates():
    op = NS(pure=NS(estimates=pd.DataFrame({"a0": [np.nan, 1.0, np.inf, 2.0]})),
            summary={"with_dither": {"a0_after": 270.0, "batch_a0_after": 300.0}})
    f = operating_facts(op)
    assert f.n_pure_estimates == 2  # NaN (frozen) and inf rows are no estimates
    assert f.a0_vs_batch == pytest.approx(-0.1)


def _point(est, frac, bias, scatter, crb, coverage=None, updated=1.0, ratio=math.nan):
    keys = ("b0", "a1", "a0", "delay_s")
    return NoisePoint(estimator=est, noise_fraction=frac, noise_std=frac * 1e-4, bias=dict(zip(keys, bias)),
                      scatter=dict(zip(keys, scatter)), crb=dict(zip(keys, crb)), coverage=coverage or {},
                      updated_fraction=updated, noise_ratio=ratio, n_runs=8)


def _sweep():
    return NoiseSweep(model=None, seconds=8.0, memory_samples=2500.0, points=(
        _point("iv", 0.01, (0.002, 0.004, 0.001, 0.01), (0.001, 0.002, 0.001, 0.05), (0.001, 0.001, 0.001, 0.05),
               coverage={"a1": 0.9}, ratio=1.02),
        _point("iv", 0.1, (0.01, -0.02, 0.005, 0.1), (0.01, 0.02, 0.01, 0.5), (0.01, 0.01, 0.01, 0.4),
               coverage={"a1": 0.95}, ratio=0.97),
        _point("rls", 0.01, (0.0, -0.01, 0.0, 0.0), (0.01, 0.002, 0.01, 0.1), (1, 1, 1, 1)),
        _point("rls", 0.1, (0.0, -0.3, 0.0, 0.0), (0.01, 0.05, 0.01, 0.1), (1, 1, 1, 1)),
        _point("rls + its monitor", 0.01, (0.0,) * 4, (0.01,) * 4, (1,) * 4, updated=0.4),
        _point("rls + its monitor", 0.1, (math.nan,) * 4, (math.nan,) * 4, (1,) * 4, updated=0.0)))


def test_noise_sweep_facts_claims():
    f = noise_sweep_facts(_sweep())
    assert f.iv_scatter_over_crb_max == pytest.approx(2.0)  # a1 at 10 %: 0.02 / 0.01
    assert f.iv_bias_over_scatter_max == pytest.approx(2.0)  # b0 and a1 at 1 %: 0.002 / 0.001, 0.004 / 0.002
    assert f.iv_noise_estimate_error_max == pytest.approx(0.03)  # |0.97 − 1|
    assert f.iv_bias_at_lowest_noise == {"a1": 0.004, "b0": 0.002}
    assert f.noise_range == (0.01, 0.1)
    assert f.frozen_fractions == (0.1,)  # never updated only at 10 %
    assert f.rls_a1_bias_over_scatter == pytest.approx((5.0, 6.0))  # 0.01 / 0.002, 0.3 / 0.05
    assert f.rls_worst_a1_bias == (0.3, 0.1)


def test_noise_sweep_table_leaves_the_coverage_blank_where_there_is_none():
    t = noise_sweep_facts(_sweep()).table
    assert len(t) == 6 and t.columns[-2:].tolist() == ["95 % interval coverage a1", "noise estimate / truth"]
    assert t["95 % interval coverage a1"].tolist() == [0.9, 0.95, "", "", "", ""]  # blank, not NaN, for rls
    assert t["a1 bias (%)"].iloc[3] == pytest.approx(-30.0) and math.isnan(t["a1 bias (%)"].iloc[5])
    assert t["noise (µm)"].iloc[1] == pytest.approx(10.0)  # 0.1 × 1e-4 m


def test_noisy_table_rows():
    noisy = NS(settle_s=2.0, runs={"iv": NS(excited_fraction=0.5, change_times_s=(10.12, 12.5)),
                                   "rls": NS(excited_fraction=0.0, change_times_s=())},
               convergence_s={"iv": {"a0": 1.0, "a1": 2.0, "delay_s": 3.0},
                              "rls": {"a0": math.nan, "a1": math.nan, "delay_s": math.nan}},
               max_error_after={"iv": {"a0": 0.01, "a1": 0.02, "delay_s": 1e-4},
                                "rls": {"a0": 0.5, "a1": 0.6, "delay_s": 2e-3}})
    t = noisy_table(noisy).set_index("estimator")
    assert t.loc["iv", "updated (%)"] == 50.0 and t.loc["iv", "delay settles (s)"] == 3.0
    assert t.loc["iv", "max delay error after 2 s (ms)"] == pytest.approx(0.1)
    assert t.loc["iv", "detected changes (s)"] == "10.12, 12.50" and t.loc["rls", "detected changes (s)"] == "none"


def _emps():
    t = np.arange(6.0)
    est = pd.DataFrame({"time": t, "mass": [0.0, 50.0, 100.0, 100.0, 100.0, 100.0],
                        "damping": [200.0, 200.0, 200.0, 300.0, 210.0, 200.0], "coulomb": [20.0] * 6,
                        "offset": [-3.0] * 6})
    batch = NS(mass=100.0, damping=200.0, coulomb=20.0, offset=-3.0)
    summary = {"mass": 100.0, "damping": 200.0, "coulomb": 20.0, "offset": -3.0,
               "difference_from_batch_percent": {"mass": 0.0, "damping": 0.0, "coulomb": 0.0, "offset": 0.0}}
    return NS(tracking=NS(estimates=est), batch=batch, summary=summary,
              iv={"mass": 95.1089 * 1.01, "damping": 203.5034 * 0.98, "coulomb": 20.3935, "offset": -3.1648})


def test_emps_facts_last_time_outside_the_span():
    f = emps_facts(_emps(), span=0.3)
    # mass 0 and 50 are outside ±30 % of 100 (t = 0, 1); damping 300 (t = 3) is too; 210 (t = 4) is inside
    assert f.last_outside_s == 3.0
    assert emps_facts(_emps(), span=0.6).last_outside_s == 0.0  # only the mass at 0 is 100 % off
    assert emps_facts(_emps(), span=2.0).last_outside_s is None
    assert f.table["published IDIM-LS"].tolist() == [EMPS_PUBLISHED[k] for k in ("mass", "damping", "coulomb", "offset")]
    assert f.table["parameter"].iloc[1] == "damping (N·s/m)"


def _ppoint(est, frac, bias, scatter, updated=1.0):
    keys = ("mass", "damping", "coulomb", "stiffness")
    return PhysicalNoisePoint(estimator=est, noise_fraction=frac, noise_std=frac, bias=dict(zip(keys, bias)),
                              scatter=dict(zip(keys, scatter)), updated_fraction=updated, n_runs=5)


def test_physical_noise_facts_claims():
    kp = NS(points=(_ppoint("iv", 0.0, (0.01, 0.0, -0.05, 0.02), (0.0,) * 4),
                    _ppoint("iv", 0.1, (0.013, 0.0, -0.05, 0.016), (0.01, 0.01, 0.2, 0.01)),
                    _ppoint("iv", 0.2, (0.008, 0.0, -0.05, 0.02), (0.02, 0.02, 0.5, 0.02), updated=0.8),
                    _ppoint("rls", 0.0, (0.0,) * 4, (0.0,) * 4),
                    _ppoint("rls", 0.1, (-0.2, 0.0, -0.3, -0.25), (0.01, 0.01, 0.3, 0.01), updated=0.4),
                    _ppoint("rls", 0.2, (-0.5, 0.0, -0.6, -0.55), (0.01, 0.01, 0.4, 0.01), updated=0.1)),
            reference={})
    f = physical_noise_facts(kp, _emps(), noise_fraction=0.1)
    assert f.iv_noise_range == (0.1, 0.2)
    assert f.iv_worst_shift == pytest.approx(0.004)  # K at 10 %: |0.016 − 0.02|
    assert f.iv_noise_free_coulomb_bias == -0.05
    assert f.rls_bias_at == {"mass": -0.2, "stiffness": -0.25}
    assert f.top_coulomb_scatter == 0.4  # the smaller of iv's 0.5 and rls's 0.4 at 20 %
    assert f.rls_mostly_frozen == (0.1, 0.2)
    # over M, Fv, Fc (not the offset) of rls (the summary: 100, 200, 20) and iv (+1 %, −2 %, 0 %): rls's mass
    assert f.emps_worst_percent == pytest.approx(100 * (100 / 95.1089 - 1))
    assert f.table["K bias (%)"].tolist() == pytest.approx([2.0, 1.6, 2.0, 0.0, -25.0, -55.0])
    with pytest.raises(StopIteration):  # a level the sweep did not run
        physical_noise_facts(kp, _emps(), noise_fraction=0.05)


def test_bench_table_one_row_per_update():
    bench = {"bank_update": {"workbench": {"median_us_per_sample": 2.0, "p99_us_per_sample": 5.0,
                                           "realtime_margin": 500.0, "ratio_to_workbench_exponential": 1.0},
                             "numpy loop": {"median_us_per_sample": 20.0, "p99_us_per_sample": 40.0,
                                            "realtime_margin": 50.0, "ratio_to_workbench_exponential": 10.0}}}
    t = bench_table(bench)
    assert t["update of one sample"].tolist() == ["workbench", "numpy loop"]
    assert t["× workbench bank"].tolist() == [1.0, 10.0]
    assert bench_table({}).empty


#: The results.json keys each report's prose and tables draw on (the sections it holds); together the
#: keys of the one report before the split (issue 15), none in both.
ESTIMATION_KEYS = {"spring_change", "delay_step", "emps", "operating_motion", "schemes", "windup_trace_growth",
                   "windup_frozen_at_s", "settle_tolerance", "delay_tolerance_s"}
NOISE_KEYS = {"noise_sweep", "physical_noise_sweep", "noisy_spring_change"}


def _estimation_results():
    runs = [SchemeRun("kalman", True, 0.8, 301.0, 0.03, 8.1e-3, 5.0)]
    wu = NS(trace_growth={"exponential, no freeze": 1e6},
            traces={"exponential + monitor freeze": NS(frozen_at_s=6.2)})
    return online_results(sc=NS(summary={"a": 1}), schemes=runs, wu=wu, op=NS(summary={"o": 1}),
                          dl=NS(summary={"d": 1}), em=NS(summary={"e": 1}, iv={"mass": 2.0}))


def _noise_results():
    kp = NS(reference={"mass": 1.0}, points=(_ppoint("iv", 0.0, (0.0,) * 4, (0.0,) * 4),))
    noisy = NS(noise_fraction=0.1, noise_std=1e-5, convergence_s={"iv": {}}, max_error_after={"iv": {}},
               runs={"iv": NS(excited_fraction=0.9, change_times_s=(10.1,), output_noise_std=2e-5)})
    return noise_results(sweep=_sweep(), noisy=noisy, kp=kp, em=_emps())


def test_each_report_has_the_keys_of_its_sections():
    assert set(_estimation_results()) == ESTIMATION_KEYS
    assert set(_noise_results()) == NOISE_KEYS
    assert not ESTIMATION_KEYS & NOISE_KEYS


def test_online_results_gathers_the_summaries():
    r = _estimation_results()
    assert r["schemes"] == [{"scheme": "kalman", "restart at detected change": True,
                             "convergence after the change (s)": 0.8, "a0 at the end (1/s²)": 301.0,
                             "a0 scatter, last 5 s (%)": 3.0, "delay at the end (ms)": pytest.approx(8.1)}]
    assert (r["spring_change"], r["delay_step"], r["emps"], r["operating_motion"]) == ({"a": 1}, {"d": 1}, {"e": 1},
                                                                                      {"o": 1})
    assert (r["windup_frozen_at_s"], r["settle_tolerance"], r["delay_tolerance_s"]) == (6.2, SETTLE_TOL, DELAY_TOL_S)


def test_noise_results_gathers_the_sweeps_and_the_emps_values_its_table_states():
    r = _noise_results()
    assert len(r["noise_sweep"]) == 6 and r["noise_sweep"][1]["noise_ratio"] == 0.97
    assert r["noisy_spring_change"]["detected_change_times_s"] == {"iv": [10.1]}
    assert r["noisy_spring_change"]["output_noise_std_estimate_m"] == 2e-5
    ph = r["physical_noise_sweep"]
    assert ph["emps_iv"] == _emps().iv and ph["emps_published"] == EMPS_PUBLISHED
    # the EMPS table's rls column: the summary's final values, without its batch and difference entries
    assert ph["emps_rls"] == {"mass": 100.0, "damping": 200.0, "coulomb": 20.0, "offset": -3.0}
