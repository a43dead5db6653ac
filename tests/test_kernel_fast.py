"""The vectorised fast path (:mod:`workbench._kernel_lqg`) against the generic kernel: the same metrics, to the bit.

Reference: :func:`workbench.kernel.sweep_metrics` with the fast path disabled (the generic
scalar kernel, itself checked against the numpy path in ``tests/test_kernel.py``) on the same
plants, controller, reference, seed and scenario ids. Both run each scenario's arithmetic in the
same order without fastmath, so every field must be *equal* (NaN where NaN), not merely close.
Cases: without sensors, with sensors (noise, quantisation), friction sticking, saturation,
whole and fractional delays mixed, a blow-up to non-finite values (the drive's trip), a NaN in
the reference (the fault step), N = 1 and N not a multiple of the segment width.
"""

import dataclasses

import numpy as np
import pytest

from workbench import _kernel_lqg, kernel
from workbench.control.robustness import sine_reference
from workbench.control.lqg import LqgController, report_lqg
from workbench.controllers import make_controller
from workbench.params import retuned_build
from workbench.sim import knee_plant, simulate
from workbench.sweep import DT_S, draw_scenarios, scenario_params

P = retuned_build()


def _drawn(n: int, seed: int = 0):
    t = draw_scenarios(n_scenarios=n, seed=seed)
    return [scenario_params(r) for r in t.drop(columns="scenario").to_dict(orient="records")]


def _both(plant, ref, *, seed=0, scenario_ids=None, window_s=0.2, ctrl=None):
    ctrl = make_controller("lqg") if ctrl is None else ctrl
    spec = kernel._spec(ctrl, plant.n_outputs)
    assert _kernel_lqg.reason(plant, spec) is None  # the case the fast path is for
    fast = kernel.sweep_metrics(plant, ctrl, ref, seed=seed, scenario_ids=scenario_ids, window_s=window_s)
    with _kernel_lqg.disabled():
        assert _kernel_lqg.reason(plant, spec) is not None
        slow = kernel.sweep_metrics(plant, ctrl, ref, seed=seed, scenario_ids=scenario_ids, window_s=window_s)
    return fast, slow


def _assert_same(fast, slow):
    for f in dataclasses.fields(kernel.KernelMetrics):
        a, b = getattr(fast, f.name), getattr(slow, f.name)
        assert a.shape == b.shape and a.dtype == b.dtype, f.name
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (f.name, a, b)


REF = sine_reference(duration_s=0.6, dt_s=DT_S)


@pytest.mark.parametrize("sensors", [False, True])
def test_drawn_scenarios_equal_generic(sensors):
    # 37 drawn scenarios: five whole-sample delays, so segments of uneven width, none a multiple of 4
    params = _drawn(37)
    plant = knee_plant(params, sensors=sensors)
    assert (plant.noise_std > 0).any() == sensors and len(set(plant.delay_samples.tolist())) > 1
    fast, slow = _both(plant, REF, seed=5, scenario_ids=np.arange(100, 137))
    _assert_same(fast, slow)
    assert np.all(np.isfinite(fast.rms_error_m)) and np.all(fast.fault_step == -1)


def test_sticking_saturation_and_whole_and_fractional_delays():
    # stiction ×20 (the joint sticks), a drive limit of 0.05 N m (saturates), delays of exactly 7 and
    # 7.4 samples side by side (b_old zero and not), a noisy LVDT
    ps = [P, P.replace(delay_s=7.4e-3), P.replace(coulomb_nm=20 * P.coulomb_nm, stiction_nm=20 * P.stiction_nm),
          P.replace(torque_limit_nm=0.05), P.replace(delay_s=5e-3, lvdt_noise_m=5e-6)]
    plant = knee_plant(ps)
    assert plant.delay_fraction[0] == 0 and plant.delay_fraction[1] > 0
    res = simulate(plant, make_controller("lqg"), REF)  # the numpy path shows the cases happen
    stuck = (res.friction_nm != 0) & (np.abs(res.friction_nm) < plant.coulomb_nm[:, None])
    assert stuck[2].any() and res.saturated[3].any()
    fast, slow = _both(plant, REF)
    _assert_same(fast, slow)
    assert fast.saturated_fraction[3] > 0


def test_options_off():
    # every delay a whole number of samples (no b_old), no friction, no saturation (an infinite limit),
    # no sensors: the batch-wide flags off, the selects keep the values untouched
    plant = knee_plant([P, P.replace(delay_s=5e-3), P.replace(delay_s=9e-3)], friction=False, saturation=False,
                       sensors=False)
    assert not (plant.delay_fraction > 0).any() and not (plant.stiction_nm > 0).any()
    fast, slow = _both(plant, REF)
    _assert_same(fast, slow)


@pytest.mark.parametrize("m, rate", [(1, np.inf), (3, np.inf), (5, 0.02), (9, np.inf), (14, 0.02)])
def test_predictor_lengths_and_reference_rate(m, rate):
    # the predictor's m terms in loops of six, three, two and one: m = 1, 3, 5, 9, 14 run each kind;
    # a rate-limited reference filter (finite rate) on two of them
    ctrl = LqgController(report_lqg(P), dt_s=DT_S, delay_s=m * DT_S, torque_per_amp_nm=P.torque_per_amp_nm,
                         torque_limit_nm=P.torque_limit_nm, reference_rate_limit_m_per_s=rate)
    assert ctrl.m == m
    fast, slow = _both(knee_plant(_drawn(9, seed=3)), REF, ctrl=ctrl)
    _assert_same(fast, slow)


def test_blow_up_and_nan_reference_trip_the_drive():
    # scenario 1's plant made unstable (Φ tripled: its state reaches inf, then NaN), and a NaN in the
    # reference at sample 150 for all: the command turns NaN, the drive trips at that sample
    params = _drawn(3, seed=1)
    plant = knee_plant(params)
    ad = plant.ad.copy()
    ad[1] *= 3.0
    bad = dataclasses.replace(plant, ad=ad)
    ref = sine_reference(duration_s=1.2, dt_s=DT_S)
    fast, slow = _both(bad, ref)
    _assert_same(fast, slow)
    assert not fast.stable[1] and not np.isfinite(fast.peak_lvdt_m[1]) and fast.fault_step[1] >= 0
    ref_nan = REF.copy()
    ref_nan[150] = np.nan
    fast, slow = _both(plant, ref_nan)
    _assert_same(fast, slow)
    assert np.all(fast.fault_step == 150)


@pytest.mark.parametrize("n", [1, _kernel_lqg.SEGMENT + 3])
def test_batch_sizes(n):
    plant = knee_plant(_drawn(n, seed=2))
    fast, slow = _both(plant, REF, seed=1)
    _assert_same(fast, slow)
    # a scenario's numbers do not depend on the batch it runs in (its own noise stream, its own lanes)
    one = kernel.sweep_metrics(knee_plant(_drawn(n, seed=2)[-1:]), make_controller("lqg"), REF, seed=1,
                               scenario_ids=[n - 1], window_s=0.2)
    assert one.rms_error_m[0] == fast.rms_error_m[-1]


def test_taken_only_for_the_report_lqg_on_the_knee():
    plant = knee_plant(_drawn(2))
    assert _kernel_lqg.reason(plant, kernel._spec(make_controller("lqg"), 2)) is None
    assert _kernel_lqg.reason(plant, kernel._spec(make_controller("lqg_kf"), 2)) is not None
    assert _kernel_lqg.reason(plant, kernel._spec(make_controller("pid"), 2)) is not None
    for mode in ("aligned", "none"):
        c = LqgController(report_lqg(P), dt_s=DT_S, delay_s=P.delay_s, torque_per_amp_nm=P.torque_per_amp_nm,
                          delay_compensation=mode)
        assert _kernel_lqg.reason(plant, kernel._spec(c, 2)) is not None
    second = knee_plant(_drawn(2), order=2)
    assert _kernel_lqg.reason(second, kernel._spec(make_controller("lqg"), 2)) is not None
