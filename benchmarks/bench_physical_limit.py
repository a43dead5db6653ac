"""How far the simulator is from the machine: arithmetic per scenario-step against the measured flop rate.

The count is by hand, from the inner loop of :func:`workbench.sim.simulate` (4th-order
knee, two outputs, whole-sample delay) and :meth:`workbench.control.lqg.LqgController.step`
(2 estimator states, 7-sample prediction): multiplications, additions and divisions, a
``round`` as one; comparisons, selections and copies are listed apart (they cost
instructions, not flops). The machine's rate is a large float64 matmul (BLAS, in
subprocesses with as many threads as cores and with one), its memory bandwidth a
large array copy, and the cost of one numpy call on a 1-element array; the simulator's
time per step is fitted as ``fixed + N · marginal`` on the throughput benchmark's numbers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

TITLE = "Physical limit: flops per scenario-step, the machine's flop rate and bandwidth"

#: (what, flops, other operations) per scenario-step; see the module docstring.
PLANT_OPS = [
    ("sensors y = C x (2×4)", 14, 0),
    ("noise y + σ·n (2 outputs)", 4, 0),
    ("quantisation round(y/q)·q", 6, 0),
    ("command finite? (one test)", 0, 1),
    ("torque = gain·u(k−m), clip to ±limit", 1, 3),
    ("Φ x (4×4)", 28, 0),
    ("+ Γ_new τ (4)", 8, 0),
    ("saturated? (compare)", 0, 1),
    ("friction: v/g, |f| ≤ limit, Coulomb·sign", 2, 5),
    ("− Γ f (4)", 8, 0),
    ("stuck → velocity 0", 0, 2),
    ("store y, y_true, u, τ, f, sat; ring buffer", 0, 8),
]
LQG_OPS = [
    ("prediction x̂Φᵐ (2×2) + buffer·w (7×2)", 34, 0),
    ("τ = −K x + Kdc r, clip", 5, 2),
    ("estimator x̂Φₑ + γᵤ τ + γ_y y", 14, 0),
    ("buffer shift (7 copies), τ/gain", 1, 7),
]


def _matmul_rate(n: int, repeats: int) -> float:
    a = np.random.default_rng(0).standard_normal((n, n))
    b = a.T.copy()
    a @ b  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 / best


def _rate_with_threads(n: int, repeats: int, threads: int) -> float | None:
    """The matmul rate in a fresh process whose BLAS uses ``threads`` threads (set before numpy loads)."""
    t = str(threads)
    env = dict(os.environ, OPENBLAS_NUM_THREADS=t, OMP_NUM_THREADS=t, MKL_NUM_THREADS=t)
    code = (f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); import bench_physical_limit as b; "
            f"print(b._matmul_rate({n}, {repeats}))")
    try:
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300,
                             check=True)
        return float(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError, OSError):
        return None


def _bandwidth(n_bytes: int, repeats: int) -> float:
    src = np.ones(n_bytes // 8)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * src.nbytes / best  # read + write


def _call_overhead(repeats: int = 20000) -> float:
    a, b, c = np.ones(1), np.ones(1), np.empty(1)
    np.add(a, b, out=c)
    t0 = time.perf_counter()
    for _ in range(repeats):
        np.add(a, b, out=c)
    t_out = (time.perf_counter() - t0) / repeats
    t0 = time.perf_counter()
    for _ in range(repeats):
        a * b  # with allocation of the result, as most of the loop's operations
    t_alloc = (time.perf_counter() - t0) / repeats
    return max(t_out, t_alloc)


def build(report, *, quick, context):
    flops_plant = sum(f for _, f, _ in PLANT_OPS)
    flops_lqg = sum(f for _, f, _ in LQG_OPS)
    other = sum(o for _, _, o in PLANT_OPS + LQG_OPS)
    flops = flops_plant + flops_lqg
    n_mat = 1024 if quick else 3000
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    rate_all = _rate_with_threads(n_mat, 2 if quick else 3, cores) or float("nan")
    rate_one = None if quick else _rate_with_threads(2000, 3, 1)
    bw = _bandwidth((64 if quick else 512) * 2**20, 3)
    call_s = _call_overhead()

    tp = context.get("throughput")
    if tp:
        sizes = np.array(tp["sizes"], dtype=float)
        per_step = np.array([n / tp["rate"][n] for n in tp["sizes"]])  # s per step of the whole batch
        # least squares per_step = fixed + N·marginal, weighted so every N counts alike
        w = 1.0 / per_step
        a = np.stack([np.ones_like(sizes), sizes], axis=1) * w[:, None]
        fixed_s, marginal_s = np.linalg.lstsq(a, per_step * w, rcond=None)[0]
        best_n = int(max(tp["sizes"], key=lambda n: tp["rate"][n]))
        best_rate = tp["rate"][best_n]
    else:
        fixed_s = marginal_s = best_rate = float("nan")
        best_n = 0
    achieved = flops * best_rate
    core_rate = rate_one if rate_one else rate_all / cores
    # what must move to memory per scenario-step at least: the outputs kept (57 B), their final
    # transpose to scenario-major (read + write), the reference copy and the noise (drawn, transposed)
    bytes_min = 57 + 2 * 57 + 8 + 3 * 16

    report.table([{"part": w, "flops": f, "other ops": o} for w, f, o in PLANT_OPS]
                 + [{"part": "LQG: " + w, "flops": f, "other ops": o} for w, f, o in LQG_OPS]
                 + [{"part": "**total per scenario-step**", "flops": flops, "other ops": other}])
    rows = [
        {"quantity": f"matmul {n_mat}² float64, all cores (GFlop/s)", "value": rate_all / 1e9},
        {"quantity": "matmul 2000² float64, one core (GFlop/s)", "value": (rate_one / 1e9) if rate_one else "not measured"},
        {"quantity": "memory bandwidth, large copy (GB/s, read + write)", "value": bw / 1e9},
        {"quantity": "one numpy call on a 1-element array (µs)", "value": call_s * 1e6},
        {"quantity": "simulator: fixed cost per step, fitted (µs)", "value": fixed_s * 1e6},
        {"quantity": "simulator: marginal cost per scenario-step, fitted (ns)", "value": marginal_s * 1e9},
        {"quantity": f"simulator at N = {best_n}: scenario-steps/s", "value": best_rate},
        {"quantity": f"simulator at N = {best_n}: GFlop/s achieved", "value": achieved / 1e9},
    ]
    report.table(rows, digits=3)
    flop_bound_ns = flops / core_rate * 1e9
    mem_bound_ns = bytes_min / bw * 1e9
    if not tp:
        report.text("The simulator's side needs the throughput benchmark's numbers: run both "
                    "(`workbench bench --only throughput,physical_limit`).")
    else:
        report.text(f"""
**How far.** A scenario-step is {flops} flops ({flops_plant} plant and sensors, {flops_lqg} LQG) and about {other} other
operations. At its best (N = {best_n}) the simulator does {achieved / 1e9:.2f} GFlop/s, {100 * achieved / core_rate:.1f} % of one core's
matmul rate ({core_rate / 1e9:.1f} GFlop/s) and {100 * achieved / rate_all:.1f} % of the machine's: a flop-bound loop would take
{flop_bound_ns:.1f} ns per scenario-step on one core, the simulator takes {1e9 / best_rate:.0f} ns, {best_rate and (1e9 / best_rate) / flop_bound_ns:.0f}× more.
Flops are not what limits it. The fitted cost is {fixed_s * 1e6:.0f} µs per step whatever N ({fixed_s / call_s:.0f}× the
cheapest numpy call, {call_s * 1e6:.2f} µs: the plant and sensors make about 40 numpy calls per step and the LQG
about 15, each with its dispatch, allocation and broadcasting, and the per-run set-up is spread over
the steps) plus {marginal_s * 1e9:.0f} ns per scenario-step. That marginal cost is memory traffic, not arithmetic:
every one of those calls streams its (N,)- or (N, 4)-arrays through the cache once, a few hundred bytes
per scenario-step in all, for about two flops each. Even the compulsory traffic to memory (≈ {bytes_min} B per
scenario-step: the kept outputs, their transpose, the reference and the noise) takes {mem_bound_ns:.0f} ns at the
measured {bw / 1e9:.1f} GB/s, {100 * mem_bound_ns / max(marginal_s * 1e9, 1e-9):.0f} % of the marginal cost. So the simulator is ≈ {(1e9 / best_rate) / flop_bound_ns:.0f}× from
the flop limit and ≈ {marginal_s * 1e9 / max(mem_bound_ns, 1e-9):.0f}× from the memory limit of its output format; closing that
would take a compiled inner loop (a whole step per scenario in registers, one pass over memory),
not more numpy.
""")
    context["flop_bound_ns_per_scenario_step"] = flop_bound_ns
    report.results.update({
        "flop_bound_ns_per_scenario_step": flop_bound_ns,
        "flops_per_scenario_step": flops, "flops_per_scenario_step_plant": flops_plant,
        "flops_per_scenario_step_lqg": flops_lqg, "other_ops_per_scenario_step": other,
        "machine_matmul_flops_per_s": rate_all, "machine_matmul_flops_per_s_one_core": rate_one,
        "machine_memory_bandwidth_bytes_per_s": bw, "numpy_call_overhead_s": call_s,
        "sim_fixed_cost_per_step_s": fixed_s, "sim_marginal_cost_per_scenario_step_s": marginal_s,
        "sim_flops_per_s": achieved, "sim_fraction_of_one_core_matmul_rate": achieved / core_rate,
        "sim_fraction_of_machine_matmul_rate": achieved / rate_all,
        "sim_compulsory_bytes_per_scenario_step": bytes_min,
    })


if __name__ == "__main__":
    print(json.dumps({"matmul_flops_per_s": _matmul_rate(2000, 3)}))
