"""The self-tuning LQG batched over scenarios against its per-scenario reference.

``SelfTuningLqg`` (what ``--controller self_tuning_lqg`` runs) steps N scenarios with one
batched Kalman-LQG and one batched online SOPDT estimator (one compiled call a sample);
its peer is ``SelfTuningLqgPerScenario``, a controller and an estimator object per scenario
and a Python loop over them every sample (the implementation before). The plants: the
study's spring-change scenario (``workbench.adaptive.study.named_plants``, spread 0.2), the
4 Hz reference, the registry's supervisor around both, 1.5 s (the first retunes fall at
1.5 s). The commands are checked equal before anything is timed; the time is the whole
closed loop (plant included), best of a few repeats after a warm-up, as µs per
scenario-step.
"""

from __future__ import annotations

import time

import numpy as np

from workbench.adaptive.self_tuning import SelfTuningLqg, SelfTuningLqgPerScenario
from workbench.adaptive.study import named_plants
from workbench.control.robustness import sine_reference
from workbench.controllers import supervised
from workbench.sim import knee_plant, simulate

TITLE = "Self-tuning LQG: batched over scenarios vs one controller per scenario"


def _run(cls, plants, design_p, ref):
    c = supervised(cls(design_p), design_p)
    t0 = time.perf_counter()
    res = simulate(knee_plant(plants), c, ref, seed=0, scenario_ids=np.arange(len(plants)))
    return time.perf_counter() - t0, res, c


def _best(cls, plants, design_p, ref, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t, res, c = _run(cls, plants, design_p, ref)
        best, out = min(best, t), (res, c)
    return best, out


def build(report, *, quick, context):
    n_ref, n_big = (8, 50) if quick else (16, 100)
    repeats = 1 if quick else 2
    duration = 1.5
    plants, design_p = named_plants("spring_change", list(range(n_big)), spread=0.2)
    ref = sine_reference(duration_s=duration)
    _run(SelfTuningLqg, plants[:2], design_p, ref[:200])  # warm-up (the kernel's compilation is cached)
    t_ref, (res_ref, c_ref) = _best(SelfTuningLqgPerScenario, plants[:n_ref], design_p, ref, repeats)
    t_bat, (res_bat, c_bat) = _best(SelfTuningLqg, plants[:n_ref], design_p, ref, repeats)
    scale = float(np.abs(res_ref.u).max())
    diff = float(np.abs(res_bat.u - res_ref.u).max()) / scale
    same_retunes = [(t, i) for t, i, _ in c_bat.primary.retunes] == [(t, i) for t, i, _ in c_ref.primary.retunes]
    if not (diff <= 1e-10 and same_retunes):
        raise RuntimeError(f"the batched self-tuning LQG differs from the per-scenario one (max rel. {diff:.2g}, "
                           f"retunes equal: {same_retunes})")
    t_big, (_, c_big) = _best(SelfTuningLqg, plants, design_p, ref, repeats)
    steps = ref.size
    us = {k: 1e6 * t / (n * steps) for k, t, n in (("ref", t_ref, n_ref), ("bat", t_bat, n_ref), ("big", t_big, n_big))}
    report.text(f"""
The study's spring-change plants, {duration:g} s of the 4 Hz reference, supervised as the registry builds it;
the whole closed loop timed (best of {repeats}). Checked first: the batched commands equal the per-scenario ones
(largest difference {diff:.1g} of the largest command) with the same retunes ({len(c_ref.primary.retunes)} on
{n_ref} scenarios). The reference runs {n_ref} scenarios only (its cost per scenario-step is a Python loop
per scenario, nearly independent of N); the last row's ratio is against it.
""")
    report.table([
        {"controller": "SelfTuningLqgPerScenario (reference)", "scenarios": n_ref,
         "µs per scenario-step": f"{us['ref']:.1f}", "ratio": "1"},
        {"controller": "SelfTuningLqg (batched)", "scenarios": n_ref, "µs per scenario-step": f"{us['bat']:.1f}",
         "ratio": f"{us['ref'] / us['bat']:.1f}×"},
        {"controller": "SelfTuningLqg (batched)", "scenarios": n_big, "µs per scenario-step": f"{us['big']:.1f}",
         "ratio": f"{us['ref'] / us['big']:.1f}×"},
    ])
    report.text(f"""
What is left per scenario-step at N = {n_big}: the estimator's compiled sample (its bank of
{c_big.primary.estimator.candidates.size} delay candidates, each a 5-parameter square-root RLS), the per-block
folds and assessments (numpy, stacked over the scenarios) and the simulator's own numpy step. The checks
(every 0.5 s) read the estimates scenario by scenario, and a retune re-solves the design (two Riccati
equations) for that scenario.
""")
    report.results.update({
        "self_tuning_per_scenario_us_per_scenario_step": us["ref"],
        "self_tuning_batched_us_per_scenario_step": us["bat"],
        "self_tuning_batched_big_us_per_scenario_step": us["big"],
        "self_tuning_batched_speedup": us["ref"] / us["bat"],
        "self_tuning_batched_big_speedup": us["ref"] / us["big"],
        "self_tuning_bench_scenarios": [n_ref, n_big],
    })
