"""The baseline-control studies (workbench.control.study): shapes and known answers on short runs."""

import numpy as np
import pytest

from workbench import params as wp
from workbench.control.study import (STATUS, cable_damping_cases, delay_bracketed, knee_side_damped, lqg_study,
                                     model_reduction, parameter_variation, reduction_error_db, robustness_map,
                                     spring_change, zeta_knee_side_only)


def test_robustness_map_nominal_cell_tracks_and_heavy_friction_sticks():
    r = robustness_map(coulomb_factors=[1.0, 50.0], springs_n_per_m=[70.6e3], delays_s=[7e-3, 40e-3],
                       duration_s=1.0, window_s=0.5)
    assert set(r.maps) == {"lqg_stiffness", "pid_stiffness", "lqg_delay", "pid_delay"}
    assert r.maps["lqg_stiffness"].status.shape == (1, 2) and r.maps["pid_delay"].status.shape == (2, 2)
    for name in ("lqg", "pid"):
        m = r.maps[f"{name}_stiffness"]
        # the nominal knee tracks; ×50 Coulomb friction: the command cannot break the joint away
        assert STATUS[m.status[0, 0]] == "tracks" and STATUS[m.status[0, 1]] == "stable, does not track"
        # the nominal cell is the nominal knee with other noise: its error is the yardstick's
        assert m.rms_error_m[0, 0] == pytest.approx(m.nominal_rms_error_m, rel=0.05)
        assert m.summary()["n_scenarios"] == 2
    # 4 Hz for whole periods: RMS of a 1 mm sine is 1 mm/√2
    assert r.reference_rms_m == pytest.approx(1e-3 / np.sqrt(2), rel=1e-9)
    assert r.pid_delay_margin_s > 0


@pytest.mark.parametrize("predicted_s, expected", [(25e-3, True), (35e-3, False), (15e-3, False)])
def test_delay_bracketed(predicted_s, expected):
    # grid 0, 10, 20, 30 ms, first unstable at 30: only a prediction in (20, 30] is bracketed
    assert delay_bracketed(30e-3, predicted_s, np.array([0.0, 10e-3, 20e-3, 30e-3])) is expected


def test_lqg_study_report_weights_give_a_feedforward_that_tracks():
    s = lqg_study(duration_s=1.5, sine_window_s=(1.0, 1.5), step_window_s=(0.3, 1.5))
    assert set(s.analyses) == {"lqg", "lqg_4th", "pid", "fused"} and all(a.stable for a in s.analyses.values())
    assert len(s.runs) == 5 and set(s.lqg_spread) == {"sine_tracking", "step"}
    # Rn = 1e-3 m² against µm noise: the loop gain stays far below 1 (the report's 3 s run: 1.4e-6)
    assert s.max_loop_gain < 1e-4
    # the nominal LQG on the nonlinear knee (3 s report: 0.31 mm RMS error)
    assert s.runs["LQG, delay predicted"].metrics.rms_error_m[0] < 0.4e-3
    # the three LQG variants coincide (the estimator hardly feeds back): below 1 µm and 1e-5 N·m
    for dy, du in s.lqg_spread.values():
        assert dy < 1e-6 and du < 1e-5
    assert s.pid.ms == pytest.approx(1.4, rel=1e-3)  # SIMC tuned to the Ms bound


def test_parameter_variation_pid_stability_border_is_its_delay_margin():
    pv = parameter_variation(grids={"delay": [0.0, 0.01]}, names=("delay",), duration_s=2.0, window_s=1.0,
                             iterations=4)
    assert set(pv.borders) == {"lqg", "pid", "open_loop"} and set(pv.curves["delay"]) == set(pv.borders)
    assert pv.curves["delay"]["pid"].rms_error_m.shape == (2,)
    b = pv.stability["pid"]["delay"]
    assert b.reason == "unstable"
    # 4 halvings of the 0-100 ms interval: within a step (6.25 ms) plus the 1 kHz loop's ZOH lag
    assert b.value == pytest.approx(pv.pid_delay_margin_s, abs=100e-3 / 2**4 + 2e-3)
    assert pv.lqg_always_stable  # a feedforward on a stable plant
    assert pv.n_unstable == {"lqg_delay": 0, "pid_delay": 0, "open_loop_delay": 0}


def test_spring_change_retuned_design_stable_and_tracking_on_the_new_spring():
    sc = spring_change(duration_s=1.5, window_s=(1.0, 1.5), record_options=dict(n_periods=4))
    assert set(sc.cases) == {"before", "after_old_controller", "after_retuned"} and sc.warnings == ()
    new = sc.cases["after_retuned"]
    assert new.analysis.stable and new.params.spring_stiffness_n_per_m == 70.6e3
    assert new.metrics.rms_error_m[0] < 0.4e-3
    # the old LQG is a feedforward: the new knee moves by the ratio of the DC gains c/k
    assert sc.cases["after_old_controller"].metrics.amplitude_ratio[0] == pytest.approx(sc.dc_ratio, rel=0.05)
    assert sc.pid_ms["retuned_design"] == pytest.approx(1.4, rel=1e-3)
    assert sc.pid_ms["old_gains_on_new_knee"] > sc.pid_ms["retuned_design"]


def test_cable_damping_moved_to_the_knee_side_keeps_the_2nd_order_model():
    mr = model_reduction({"retuned": wp.retuned_build()}, main_build="retuned")
    d = mr.cable_damping
    assert list(d) == ["assumed", "critical", "knee_side_only"]
    p = mr.main.params
    for c in d.values():
        q = knee_side_damped(p, c.zeta)
        # the reduced model (what the identification sees) is unchanged: d = d_m + dc1·n² + dc2·(s·n)²
        assert wp.reduce(q).damping_nms_per_rad == pytest.approx(wp.reduce(p).damping_nms_per_rad, rel=1e-12)
    # the assumed case is the main case: its lag at 30 Hz is the band's largest phase error
    assert d["assumed"].zeta == wp.CABLE_MODE_DAMPING_RATIO and not d["assumed"].real
    assert d["assumed"].phase_lag_deg == pytest.approx(mr.main.max_phase_error_deg, rel=1e-9)
    assert d["assumed"].poles_hz[0] == pytest.approx(d["assumed"].poles_hz[1], rel=1e-12)
    # critical: real poles there, a complex pair just below; the mode (174 Hz) is nearly decoupled from the
    # 10 Hz one, so its critical damping is close to ζ = 1 of the single-mode formula
    z = d["critical"].zeta
    assert d["critical"].real and z == pytest.approx(1.0, abs=0.02)
    assert not cable_damping_cases(p, [z - 1e-4])[0].real
    assert d["critical"].phase_lag_deg > 5 * d["assumed"].phase_lag_deg
    # all damping on the knee side: dc1 = 0, and one real pole falls into the band
    full = d["knee_side_only"]
    assert full.dc1_ns_per_m == pytest.approx(0.0, abs=1e-9) and full.zeta == pytest.approx(zeta_knee_side_only(p))
    assert 5.0 < full.poles_hz[0] < 30.0 and full.max_mag_error_db > mr.main.max_mag_error_db
    with pytest.raises(ValueError, match="must be >= 0"):
        knee_side_damped(p, 1.01 * full.zeta)


def test_model_reduction_static_reduction_within_the_reports_bound():
    mr = model_reduction({"first": wp.first_build(), "retuned": wp.retuned_build()}, main_build="retuned")
    assert len(mr.cases) == 4
    m = mr.main
    # the report: the static reduction within 0.26 dB (and 2.0°) of the 4th-order model in 5-30 Hz
    assert m.max_mag_error_db < 0.3 and m.max_phase_error_deg < 2.5
    assert m.max_mag_error_db_rigid > m.max_mag_error_db
    f = np.linspace(5.0, 30.0, 501)
    assert np.max(np.abs(reduction_error_db(m.params, f))) == pytest.approx(m.max_mag_error_db, rel=1e-12)
    # the physical model's cable-side mode is the undamped √((S_c+S_m)/M)/2π, shifted little by the coupling
    for label in ("first", "retuned"):
        c = mr.cases[(label, "physical")]
        assert np.max(c.c4.mode_frequencies_hz) == pytest.approx(c.cable_mode_hz, rel=0.01)
