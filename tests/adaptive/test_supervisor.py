"""The supervisor under injected faults: dropouts, spikes, a stuck LVDT, runaway gains."""

import numpy as np
import pytest

from workbench.adaptive.faults import FaultyLvdt, SensorFault
from workbench.adaptive.mrac import KneeMrac
from workbench.adaptive.supervisor import Supervisor
from workbench.control.lqg import LqgController, report_lqg
from workbench.control.robustness import sine_reference
from workbench.params import retuned_build
from workbench.sim import knee_plant, simulate

P = retuned_build()
RATE = 200.0  # N·m/s


def supervised(faults=(), *, gamma=None, rule="mit"):
    d = report_lqg(P)
    primary = KneeMrac(d, P, rule=rule, gamma=gamma)
    fallback = LqgController(d, dt_s=1e-3, delay_s=P.delay_s, torque_per_amp_nm=P.torque_per_amp_nm,
                             torque_limit_nm=P.torque_limit_nm, delay_compensation="predict")
    sup = Supervisor(primary, fallback, dt_s=1e-3, torque_per_amp_nm=P.torque_per_amp_nm,
                     torque_rate_limit_nm_per_s=RATE, theta_bounds=(np.array([0.25]), np.array([4.0])))
    return sup, (FaultyLvdt(sup, list(faults), dt_s=1e-3) if faults else sup)


def run(faults=(), **kw):
    sup, ctl = supervised(faults, **kw)
    res = simulate(knee_plant(P), ctl, sine_reference(duration_s=2.0))
    return sup, res


def reasons(sup):
    return {e.reason for e in sup.log}


def test_nominal_run_needs_no_intervention():
    sup, res = run()
    assert not sup.fallen.any() and sup.log == []
    assert np.max(np.abs(np.diff(res.torque_nm[0]))) <= RATE * 1e-3 + 1e-12


def test_short_dropout_is_bridged_without_fallback():
    sup, res = run([SensorFault("dropout", 1.0, 1.005)])
    assert not sup.fallen.any()
    assert "sensor reading rejected (non-finite or spike), held" in reasons(sup)
    assert np.all(np.isfinite(res.torque_nm))


def test_long_dropout_falls_back_and_blends():
    sup, res = run([SensorFault("dropout", 1.0, 1.2)])
    assert sup.fallen.all() and "fallback: sensor fault" in reasons(sup)
    assert sup.mode[0] == "fallback"
    # the switch is a ramp, not a step: the torque never moves faster than the rate limit
    assert np.max(np.abs(np.diff(res.torque_nm[0]))) <= RATE * 1e-3 + 1e-12


def test_spike_is_rejected():
    sup, res = run([SensorFault("spike", 1.0, 1.001, offset_m=5e-3)])
    assert not sup.fallen.any()
    assert sup.interventions[0] >= 1
    assert np.max(np.abs(res.torque_nm[0])) < 1.0


def test_stuck_lvdt_is_detected():
    sup, _ = run([SensorFault("stuck", 1.0, 2.0)])
    assert sup.fallen.all() and "fallback: LVDT stuck while the reference moves" in reasons(sup)
    t_fall = [e.time_s for e in sup.log if "stuck" in e.reason][0]
    assert 1.0 < t_fall < 1.2


def test_runaway_adaptation_falls_back_to_the_fixed_lqg():
    # the MIT rule with a huge gain on the knee: its input gain leaves [0.25, 4] (on lqg_kf's
    # observer, issue 11, the loop stays inside up to γ = 1e9; 1e10 runs away)
    sup, res = run(gamma=1e10)
    assert sup.fallen.all()
    assert any(r.startswith("fallback: adapted parameters") or r.startswith("fallback: tracking") for r in reasons(sup))
    assert np.all(np.abs(res.torque_nm) <= P.torque_limit_nm + 1e-12)
    assert np.max(np.abs(np.diff(res.torque_nm[0]))) <= RATE * 1e-3 + 1e-12


def test_bad_fault_kind_rejected():
    with pytest.raises(ValueError, match="fault kind"):
        SensorFault("glitch", 0.0, 1.0)
