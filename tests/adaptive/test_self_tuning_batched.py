"""The batched self-tuning LQG against its per-scenario reference (issue 14, deliverable 2).

Reference: :class:`SelfTuningLqgPerScenario`, one ``KalmanLqgController`` and one ``OnlineSopdt``
per scenario, a Python loop over them every sample (the implementation before the batching).
The batched one must give the same commands, retunes (time, scenario, estimate) and θ
history, to 1e-10 relative, on scenarios that retune, that are never excited, and that
run on different delays.
"""

import dataclasses
import itertools

import numpy as np
import pytest

from workbench.adaptive.self_tuning import SelfTuningLqg, SelfTuningLqgPerScenario
from workbench.control.lqg_kf import BatchedKalmanLqg, KalmanLqgController, kalman_design
from workbench.control.robustness import sine_reference
from workbench.controllers import make_controller
from workbench.online.sopdt import BatchedOnlineSopdt
from workbench.params import Sopdt, first_build, reduce, retuned_build
from workbench.signals import multisine
from workbench.sim import knee_plant, simulate

RTOL = 1e-10
DESIGN = first_build()  # designed on the first build: the retuned knee is the "spring change"
KNEE = retuned_build()


def _case(name):
    """(plants, reference (N, T), options, scenarios expected to retune, scenarios never excited)."""
    if name == "probe":  # the registry's settings: the probe excites every scenario
        plants = [KNEE, dataclasses.replace(KNEE, delay_s=12e-3), dataclasses.replace(DESIGN, delay_s=3e-3)]
        ref = np.tile(sine_reference(duration_s=2.0), (3, 1))
        return plants, ref, {}, {0, 1}, set()
    # no probe: a multisine reference excites the estimator, the 4 Hz sine and rest do not
    t_n = 1500
    ms = multisine(fs_hz=1000, period_s=1.0, band_hz=(1.0, 20.0), rms=0.5e-3, seed=2, n_periods=2).u[:t_n]
    plants = [KNEE, dataclasses.replace(DESIGN, delay_s=3e-3), DESIGN]
    ref = np.stack([ms, sine_reference(duration_s=1.5), np.zeros(t_n)])
    return plants, ref, dict(probe_rms_a=0.0, check_every_s=0.25), {0}, {1, 2}


def _run(cls, plants, ref, opts):
    st = cls(DESIGN, record=True, **opts)
    res = simulate(knee_plant(plants), st, ref, seed=5)
    return res, st


@pytest.mark.parametrize("name", ["probe", "mixed"])
def test_batched_self_tuning_equals_the_per_scenario_runs(name):
    plants, ref, opts, retuning, unexcited = _case(name)
    res_a, a = _run(SelfTuningLqgPerScenario, plants, ref, opts)
    res_b, b = _run(SelfTuningLqg, plants, ref, opts)
    assert isinstance(b.estimator, BatchedOnlineSopdt)  # the batched estimator ran, not one per scenario
    # the same commands (the plant's noise is seeded: the same y follow from the same u)
    np.testing.assert_allclose(res_b.u, res_a.u, rtol=RTOL, atol=RTOL * np.abs(res_a.u).max())
    # the same retunes: times, scenarios, and the estimates they designed on
    assert [(t, i) for t, i, _ in b.retunes] == [(t, i) for t, i, _ in a.retunes]
    for (_, _, eb), (_, _, ea) in zip(b.retunes, a.retunes):
        np.testing.assert_allclose([eb.b0, eb.a1, eb.a0, eb.delay_s], [ea.b0, ea.a1, ea.a0, ea.delay_s], rtol=RTOL)
    np.testing.assert_allclose(b.history(), a.history(), rtol=RTOL)
    # the cases are what they claim: retunes where expected, on different delays; never excited elsewhere
    assert {i for _, i, _ in a.retunes} == retuning
    assert [c.m for c in a.ctrls] == list(b.ctrl.m) == [c.m for c in b.ctrls]
    assert len({int(m) for m in b.ctrl.m}) >= 2
    for i in unexcited:
        assert a.ests[i].n_updates == 0 and b.estimator.n_updates[i] == 0  # frozen throughout: never excited
    for i in range(len(plants)):
        ea, eb = a.ests[i].estimate(), b.estimator.estimate(i)
        assert (ea.excited, ea.candidate, ea.n_updates) == (eb.excited, eb.candidate, eb.n_updates)


def test_registry_builds_the_batched_self_tuning_lqg():
    c = make_controller("self_tuning_lqg", DESIGN)
    assert type(c.primary) is SelfTuningLqg
    c.reset(3)
    assert isinstance(c.primary.ctrl, BatchedKalmanLqg) and isinstance(c.primary.estimator, BatchedOnlineSopdt)


class _Fixed:
    """An online estimator stub: the next model of its list at every check (as tests/control/test_lqg_delay.py)."""

    def __init__(self, models):
        self.models, self.i = models, 0

    def update(self, u, y):
        pass


def _read(est):
    m = est.models[min(est.i, len(est.models) - 1)]
    est.i += 1
    return m, True


def test_batched_retunes_through_a_delay_of_zero_samples_as_the_reference():
    # issue 16: an estimated delay that rounds to m = 0 (or below zero) must not break a retune;
    # here each scenario sweeps its own delays, so the scenarios' m differ at every check
    nominal = reduce(DESIGN).sopdt()
    sweeps = [[3e-3, 1e-3, 0.4e-3, 0.0, -0.4e-3, 12e-3, 2e-3], [0.0, 7e-3, -1e-3, 0.3e-3, 0.6e-3, 0.0, 5e-3]]
    lists = [[Sopdt(b0=nominal.b0 * 1.2 ** (k + 1), a1=nominal.a1, a0=nominal.a0, delay_s=d) for k, d in enumerate(s)]
             for s in sweeps]
    ref = np.tile(sine_reference(duration_s=0.1 * (len(sweeps[0]) + 1) + 0.05), (2, 1))
    runs = []
    for cls in (SelfTuningLqgPerScenario, SelfTuningLqg):
        models = itertools.cycle(lists)
        st = cls(DESIGN, check_every_s=0.1, warmup_s=0.1, confirm_checks=1,
                 estimator_factory=lambda: _Fixed(next(models)), read=_read)
        runs.append((simulate(knee_plant([KNEE, KNEE]), st, ref, seed=1), st))
    (res_a, a), (res_b, b) = runs
    assert np.all(np.isfinite(res_b.torque_nm))
    np.testing.assert_allclose(res_b.u, res_a.u, rtol=RTOL, atol=RTOL * np.abs(res_a.u).max())
    assert [(t, i, e.delay_s) for t, i, e in b.retunes] == [(t, i, e.delay_s) for t, i, e in a.retunes]
    # every estimate with a delay >= 0 was designed on, per scenario; the negative ones not
    for i, s in enumerate(sweeps):
        assert [e.delay_s for _, j, e in b.retunes if j == i] == [d for d in s if d >= 0]
    assert list(b.ctrl.m) == [2, 5] == [c.m for c in a.ctrls]


def _designs(delays_s):
    return [kalman_design(KNEE, reduced=dataclasses.replace(reduce(KNEE), delay_s=d)) for d in delays_s]


@pytest.mark.parametrize("rate_m_per_s", [np.inf, 0.05])
def test_batched_kalman_lqg_equals_the_controllers_and_retunes_bumplessly_as_the_self_tuning_lqg(rate_m_per_s):
    # per-scenario delays 0 (0.4 ms rounds to 0), 3, 7 and 12 samples; then scenario 0 goes to 12,
    # 2 to 0 and 3 to 5 samples, with the carry-over of SelfTuningLqgPerScenario._maybe_retune
    rng = np.random.default_rng(7)
    designs = _designs([0.0, 0.4e-3, 3e-3, 7e-3, 12e-3])
    kw = dict(torque_per_amp_nm=KNEE.torque_per_amp_nm, torque_limit_nm=KNEE.torque_limit_nm,
              reference_rate_limit_m_per_s=rate_m_per_s)
    bat = BatchedKalmanLqg(designs, **kw)
    refs = [KalmanLqgController(d, **kw) for d in designs]
    for c in refs:
        c.reset(1)
    assert list(bat.m) == [0, 0, 3, 7, 12]
    new = dict(zip([0, 2, 3], _designs([12e-3, 0.0, 5e-3])))
    worst = 0.0
    for k in range(300):
        if k == 150:
            for i, d in new.items():
                old, c = refs[i], KalmanLqgController(d, **kw)
                c.reset(1)
                c.x_hat, c.r_f = old.x_hat.copy(), np.array(old.r_f, copy=True)
                n = min(old.buf.shape[1], c.buf.shape[1])
                c.buf[:, -n:] = old.buf[:, -n:]
                refs[i] = c
                bat.replace(i, d)
            assert list(bat.m) == [12, 0, 0, 5, 12]
        r = 1e-3 * rng.standard_normal(5)
        y = np.column_stack([1e-3 * rng.standard_normal(5), rng.standard_normal(5)])
        u = bat.step(r, y)
        u_ref = np.array([c.step(r[i:i + 1], y[i:i + 1])[0] for i, c in enumerate(refs)])
        assert np.all(np.isfinite(u))
        worst = max(worst, float(np.max(np.abs(u - u_ref) / np.maximum(np.abs(u_ref), 1e-300))))
        for i, c in enumerate(refs):
            s = bat.scenario(i)  # the inspection copy holds the reference's state
            assert s.m == c.m
            np.testing.assert_allclose(s.buf, c.buf, rtol=RTOL, atol=0.0)
            np.testing.assert_allclose(s.x_hat, c.x_hat, rtol=RTOL, atol=0.0)
            assert s.r_f.shape == c.r_f.shape  # the filtered reference too (an empty slice survived mutation)
            np.testing.assert_allclose(s.r_f, c.r_f, rtol=RTOL, atol=0.0)
    assert worst <= RTOL
