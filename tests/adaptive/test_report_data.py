"""The adaptive-vs-lqg report's tables and figure data (workbench.adaptive.report_data), on a hand-made study.

The study result is built from round numbers (two scenarios, lqg_kf and lqg_mit), so each
table cell, error bar and CDF step has a known answer; the verdicts and tallies the tables
show are tested on a real small study in test_study.py.
"""

from types import SimpleNamespace as NS

import numpy as np
import pytest

from workbench.adaptive.report_data import (AgainstBaseline, ControllerTally, VsBaseline, empirical_cdf, error_bars,
                                            study_tables, verdict_table)
from workbench.adaptive.study import Cell, Paired, StudyResult, TuningResult


def _cell(scen, ctrl, err, ci):
    return Cell(scenario=scen, controller=ctrl, n=3, rms_error_mm_mean=err, rms_error_mm_ci95=ci,
                peak_torque_nm_max=5.0, peak_torque_nm_mean=4.0, peak_torque_nm_ci95=(3.0, 5.0),
                torque_rate_rms_mean=100.0, torque_rate_rms_ci95=(90.0, 110.0), lqr_cost_mean=0.012,
                lqr_cost_ci95=(0.011, 0.0131), interventions_mean=0.0, fell_back_fraction=0.0, stable_fraction=1.0,
                unstable_with_fallback_in_window=0)


def _result(tuning=None):
    cells = (_cell("nominal", "lqg_kf", 0.1, (0.09, 0.11)), _cell("nominal", "lqg_mit", 0.08, (0.07, 0.0912)),
             _cell("population", "lqg_kf", 0.2, (0.15, 0.25)), _cell("population", "lqg_mit", 0.3, (0.2, 0.4)))
    paired = (Paired("nominal", "lqg_mit", "lqg_kf", -0.02, (-0.03, -0.01), "pays"),
              Paired("population", "lqg_mit", "lqg_kf", 0.1, (-0.05, 0.25), "no difference"))
    runs = {("population", "lqg_mit"): NS(rms_error_m=np.array([3e-4, 1e-4, 2e-4, 4e-4]))}
    return StudyResult(config=None, hyperparameters={}, tuning=tuning, cells=cells, paired=paired, certificate=None,
                       runs=runs)


def test_study_tables():
    rows = ({"controller": "lqg_mit", "gamma": 0.3, "sigma": 0.0, "score": 0.02, "fell_back_fraction": 0.0,
             "n_runs": 12},
            {"controller": "lqg_lyapunov", "gamma": [0.5, 1.0], "sigma": 0.1, "score": -0.01,
             "fell_back_fraction": 0.25, "n_runs": 12})
    t = study_tables(_result(TuningResult(chosen={}, table=rows)), level=0.95)
    assert t.tuning["γ"].tolist() == [0.3, "(0.5, 1.0)"]  # a pair of gains as text, one gain as a number
    assert t.tuning["runs"].tolist() == [12, 12]
    assert list(t.cells.columns)[:5] == ["scenario", "controller", "n", "RMS error (mm)", "95 % CI (mm)"]
    assert t.cells["95 % CI (mm)"].tolist() == ["[0.09, 0.11]", "[0.07, 0.0912]", "[0.15, 0.25]", "[0.2, 0.4]"]
    assert t.cells["LQR 95 % CI"].iloc[0] == "[0.011, 0.0131]"
    assert t.paired["Δ RMS error (mm)"].tolist() == [-0.02, 0.1]
    assert t.paired["95 % CI (mm)"].tolist() == ["[-0.03, -0.01]", "[-0.05, 0.25]"]
    assert t.paired["verdict"].tolist() == ["pays", "no difference"]
    assert study_tables(_result(), level=0.9).tuning is None  # no tuning, no table
    assert "90 % CI (mm)" in study_tables(_result(), level=0.9).cells.columns


def test_verdict_table_one_column_per_controller():
    items = (VsBaseline("nominal", "lqg_mit", "pays", -0.02, (-0.03, -0.01), -0.2, 0.0),
             VsBaseline("nominal", "lqg_lyapunov", "hurts", 0.01, (0.005, 0.02), 0.1, 0.0),
             VsBaseline("population", "lqg_mit", "no difference", 0.1, (-0.05, 0.25), 0.5, 0.0),
             VsBaseline("population", "lqg_lyapunov", "pays", -0.1, (-0.2, -0.05), -0.5, 0.0))
    tallies = tuple(ControllerTally(c, 2, 1, 0, 1, (), (1.0, 1.0), 0.0) for c in ("lqg_mit", "lqg_lyapunov"))
    vs = AgainstBaseline(baseline="lqg_kf", big_fraction=0.05, scenarios=("nominal", "population"), items=items,
                         tallies=tallies)
    t = verdict_table(vs)
    assert t.columns.tolist() == ["scenario", "lqg_mit", "lqg_lyapunov"]
    assert t.values.tolist() == [["nominal", "pays", "hurts"], ["population", "no difference", "pays"]]


def test_error_bars_in_the_order_asked():
    b = error_bars(_result(), ["population", "nominal"], ["lqg_mit", "lqg_kf"])
    assert [x.controller for x in b] == ["lqg_mit", "lqg_kf"]
    np.testing.assert_array_equal(b[0].mean_mm, [0.3, 0.08])
    np.testing.assert_array_equal(b[0].lo_mm, [0.2, 0.07])
    np.testing.assert_array_equal(b[1].hi_mm, [0.25, 0.11])


def test_empirical_cdf_steps():
    e, frac = empirical_cdf(_result(), "lqg_mit")
    np.testing.assert_allclose(e, [0.1, 0.2, 0.3, 0.4])  # sorted, in mm
    np.testing.assert_array_equal(frac, [0.25, 0.5, 0.75, 1.0])
    with pytest.raises(KeyError):
        empirical_cdf(_result(), "lqg_kf")  # the study kept no runs for it
