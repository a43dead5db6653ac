"""The compiled closed-loop kernel (:mod:`workbench.kernel`) beside the numpy path, python-control and the flop limit.

Answers first: the kernel's traces against :func:`workbench.sim.simulate` on drawn scenarios
with noise and quantisation (the same noise streams), largest relative difference. Then:

* **compute**: the sweep's work, 1000 scenarios × 10 s with the report's LQG (in-loop metrics,
  no traces, :func:`workbench.kernel.sweep_metrics`), on one thread and on all cores, without
  sensors (the loop python-control runs) and with them (the sweep's), on the vectorised fast
  path :mod:`workbench._kernel_lqg` (what ``sweep_metrics`` takes for this case) beside the
  generic scalar kernel (the fast path disabled), their metrics checked equal first; per
  scenario-second against the fused python-control loop and the numpy path (their numbers
  from the sim-vs-python-control section of this run), and per scenario-step against the flop
  bound of the physical-limit section (its hand count, one core's matmul rate; measured here
  the same way when that section does not run);
* **end to end**: the real ``workbench sweep --scenarios 1000 --duration 10`` process (imports,
  draw, plants, the kernel loaded from numba's cache, CSV) against python-control's fused
  ``input_output_response`` loop per scenario-second times the sweep's 10000 scenario-seconds;
  the numpy path's process (``--engine numpy``) beside it; the adaptive ``--controller lqg_mit``
  (the MRAS layer under the supervisor, in the kernel since issue 14) on the same 1000 × 10 s, and
  on the numpy path (``--engine numpy``, 100 scenarios: what it cost before);
* **compilation**: a fresh process with an empty numba cache (the first run on a machine) and
  one with the cache filled (every later run); the fast path's module on its own, and what its
  compiled loops are made of (packed AVX instructions against scalar ones, from numba's
  ``inspect_asm`` in that fresh process).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from workbench import _kernel_lqg, kernel
from workbench.control.robustness import sine_reference
from workbench.sim import knee_plant, simulate
from workbench.controllers import make_controller
from workbench.sweep import DT_S, draw_scenarios, scenario_params

TITLE = "Compiled kernel: the closed loop in numba, against python-control, the numpy path and the flop limit"

HERE = Path(__file__).resolve().parent


def _sibling(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", HERE / f"bench_{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# a fresh process: the fast path compiled (or loaded) by its first sweep_metrics call, then the
# packed and scalar arithmetic in its code (inspect_asm works on a fresh compile, not a cached one)
_FAST_COMPILE = r"""
import collections, json, re, time
import numpy as np
from workbench import _kernel_lqg, kernel
from workbench.controllers import make_controller
from workbench.params import retuned_build
from workbench.sim import knee_plant
p = retuned_build()
plant = knee_plant([p, p.replace(delay_s=7.4e-3)])
ctrl = make_controller("lqg")
assert _kernel_lqg.reason(plant, kernel._spec(ctrl, 2)) is None
t = time.perf_counter()
kernel.sweep_metrics(plant, ctrl, np.sin(np.arange(40) * 0.1))
s = time.perf_counter() - t
out = {"s": s, "packed": 0, "scalar": 0, "widths": [], "packed_by_op": {}}
try:
    asm = "\n".join(_kernel_lqg._fn.inspect_asm().values())
except Exception:
    asm = ""
ops = r"(mul|add|sub|div|max|min|cmp[a-z]*|blendm|round|fmadd[0-9]*|fmsub[0-9]*)"
packed = re.findall(r"\sv" + ops + r"pd\s[^\n]*%([yz]mm)", asm)
out["scalar"] = len(re.findall(r"\sv" + ops + r"sd\s", asm))
out["packed"] = len(packed)
out["widths"] = sorted({w for _, w in packed})
c = collections.Counter(re.sub("^cmp.*", "cmp", o) for o, _ in packed)
out["packed_by_op"] = {"v" + k + "pd": v for k, v in c.most_common()}
print(json.dumps(out))
"""


def _best(f, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def _env(**extra):
    root = str(HERE.parent)
    return {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]), **extra}


def _process(argv, *, env=None, cwd=None) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *argv], check=True, capture_output=True, env=env or _env(), cwd=cwd, timeout=3600)
    return time.perf_counter() - t0


def _python_control_peer(context, quick) -> tuple[float, float, str]:
    """(fused, interconnected) python-control s per scenario-second, from this run or measured here."""
    if "python_control_s_per_scenario_second" in context:
        return (context["python_control_s_per_scenario_second"],
                context["python_control_interconnected_s_per_scenario_second"], "the sim-vs-python-control section")
    pc = _sibling("sim_vs_python_control")
    p = scenario_params(draw_scenarios(n_scenarios=1, seed=0).iloc[0].to_dict())
    ref = sine_reference(duration_s=0.3 if quick else 1.0, dt_s=DT_S)
    inter, fused, x0 = pc.python_control_loops(knee_plant(p, sensors=False), make_controller("lqg"))
    dur = ref.size * DT_S
    return (_best(lambda: pc._pc_run(fused, x0, ref), 1) / dur, _best(lambda: pc._pc_run(inter, x0, ref), 1) / dur,
            "measured here on one scenario")


def build(report, *, quick, context):
    n = 100 if quick else 1000
    duration_s = 1.0 if quick else 10.0
    repeats = 1 if quick else 3
    n_steps = int(round(duration_s / DT_S))
    table = draw_scenarios(n_scenarios=n, seed=0)
    params = [scenario_params(r) for r in table.drop(columns="scenario").to_dict(orient="records")]
    ctrl = make_controller("lqg")

    # 1. answers: traces of 20 drawn scenarios with sensors, 2 s, every registered controller the kernel runs
    check = knee_plant(params[:20], dt_s=DT_S)
    cref = sine_reference(duration_s=2.0, dt_s=DT_S)
    worst = {}
    for name in ("lqg", "lqg_kf", "pid", "lqg_mit", "lqg_lyapunov"):
        c = make_controller(name)
        a = simulate(check, c, cref, seed=0)
        b, state = kernel.simulate_compiled_state(check, c, cref, seed=0)
        pairs = [(getattr(a, f), getattr(b, f)) for f in ("u", "torque_nm", "y", "y_true", "friction_nm")]
        if state is not None:  # the adapted gains at the end (the numpy object holds them after simulate)
            pairs.append((c.primary.theta, state.theta))
            if not np.array_equal(c.interventions, state.interventions):
                raise RuntimeError(f"kernel and numpy path disagree on the supervisor's interventions ({name})")
        w = 0.0
        for x, y in pairs:
            scale = np.max(np.abs(x).reshape(x.shape[0], -1), axis=1)
            rel = np.max(np.abs(x - y).reshape(x.shape[0], -1), axis=1) / np.maximum(scale, 1e-300)
            w = max(w, float(np.max(rel)))
        worst[name] = w
        if not np.array_equal(a.saturated, b.saturated) or not np.array_equal(a.fault_step, b.fault_step):
            raise RuntimeError(f"kernel and numpy path disagree on saturation or faults ({name}); not timing")
    if not max(worst.values()) <= 1e-10:
        raise RuntimeError(f"kernel and numpy path disagree (relative {max(worst.values()):.3g} > 1e-10); not timing")

    # 2. compute: the sweep's work in the kernel, the fast path and the generic kernel side by side
    ref = sine_reference(duration_s=duration_s, dt_s=DT_S)
    plants = {"no sensors": knee_plant(params, sensors=False), "sensors": knee_plant(params)}
    spec = kernel._spec(ctrl, 2)
    why = [_kernel_lqg.reason(p, spec) for p in plants.values()]
    if any(why):
        raise RuntimeError(f"the fast path does not take the report's LQG on the knee ({why}); not timing")
    kernel.sweep_metrics(plants["sensors"], ctrl, ref[:100])  # loaded (or compiled) before timing
    with _kernel_lqg.disabled():
        kernel.sweep_metrics(plants["sensors"], ctrl, ref[:100])
    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    t = {}
    out = {}
    paths = ("fast", "generic")
    for label, plant in plants.items():
        for threads in sorted({1, cores}):
            for path in paths:
                def run(plant=plant, threads=threads, path=path):
                    with _kernel_lqg.disabled() if path == "generic" else contextlib.nullcontext():
                        out[path, label] = kernel.sweep_metrics(plant, ctrl, ref, threads=threads)
                t[path, label, threads] = _best(run, repeats)
    for label in plants:  # one answer: the fast path's metrics are the generic kernel's, to the bit
        a, b = out["fast", label], out["generic", label]
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                raise RuntimeError(f"fast path and generic kernel disagree on {f.name} ({label}); not timing")
    # the noise alone: per-scenario numpy Generators, as the numpy path draws it
    from workbench.sim import _noise_source

    def draw():
        it = _noise_source(0, np.arange(n), 2, kernel.NOISE_BLOCK)
        for _ in range(-(-n_steps // kernel.NOISE_BLOCK)):
            next(it)
    t_noise = _best(draw, repeats)

    pc_fused, pc_inter, pc_src = _python_control_peer(context, quick)
    sim_per = context.get("sim_s_per_scenario_second")
    flop_ns = context.get("flop_bound_ns_per_scenario_step")
    flop_src = "the physical-limit section"
    if flop_ns is None:  # that section did not run: its hand count at one core's matmul rate, measured here
        pl = _sibling("physical_limit")
        rate_one = pl._rate_with_threads(1024 if quick else 2000, 2 if quick else 3, 1)
        if rate_one:
            flop_ns = sum(f for _, f, _ in pl.PLANT_OPS + pl.LQG_OPS) / rate_one * 1e9
            flop_src = "the physical-limit section's hand count at one core's matmul rate, measured here"
    scen_s = n * duration_s
    best_ns = {k: v / (n * n_steps) * 1e9 for k, v in t.items()}
    rows = []
    for (path, label, threads), secs in t.items():
        per = secs / scen_s
        name = "fast path" if path == "fast" else "generic kernel"
        rows.append({"kernel run": f"{name}, {label}, {threads} thread{'s' if threads > 1 else ''}", "time (s)": secs,
                     "ns per scenario-step": best_ns[path, label, threads],
                     "× fused python-control": pc_fused / per,
                     "× numpy path": (sim_per / per) if sim_per else "not measured",
                     "× flop bound (time)": (best_ns[path, label, threads] / flop_ns) if flop_ns else "not measured"})
    report.text(f"""
Answers first: on 20 drawn scenarios × 2 s with noise and quantisation, the kernel's traces (command,
torque, friction, measured and true outputs; for the MRAS layers also the adapted gains at the end) agree
with the numpy path's to a fraction of each signal's largest value: {", ".join(f"`{k}` {v:.1e}" for k, v in worst.items())};
saturation, faults and the supervisor's interventions exactly. The fast path's metrics below equal the generic
kernel's on every scenario, to the bit (both runs of each row pair compared).

**Compute.** {n} drawn scenarios × {duration_s:g} s with the report's LQG, the sweep's metrics accumulated in
the loop (best of {repeats}): the vectorised fast path (`workbench/_kernel_lqg.py`, which `sweep_metrics`, the sweep,
the border searches and the studies take for this case) and the generic scalar kernel beside it. Peers:
python-control's fused loop ({pc_fused * 1e3:.1f} ms per scenario-second, {pc_src}), the numpy path (`simulate`,
this run's sim-vs-python-control section) and the flop bound ({f"{flop_ns:.1f} ns" if flop_ns else "not measured"}
per scenario-step: {flop_src}).
""")
    report.table(rows, digits=3)
    nos = [k for k in t if k[0] == "fast" and k[1] == "no sensors"]
    k1 = t["fast", "no sensors", 1] / scen_s
    kbest = min(t[k] for k in nos) / scen_s
    ks = min(t[k] for k in t if k[0] == "fast" and k[1] == "sensors")
    gbest = min(t[k] for k in t if k[0] == "generic" and k[1] == "no sensors") / scen_s
    fast_ns = min(best_ns[k] for k in nos)
    gen_ns = min(best_ns[k] for k in t if k[0] == "generic" and k[1] == "no sensors")
    flop_ratio = fast_ns / flop_ns if flop_ns else None
    report.text(f"""
Against the fused python-control loop: {pc_fused / kbest:.0f}× on the fast path (best thread count; {pc_fused / k1:.0f}× on
one thread; the generic kernel {pc_fused / gbest:.0f}×); target ≥ 1500× {"(met)" if pc_fused / kbest >= 1500 else "(**not met**)"}.
{"Against the flop bound: " + f"{flop_ratio:.1f}× its time ({fast_ns:.1f} against {flop_ns:.1f} ns per scenario-step; the generic kernel {gen_ns / flop_ns:.1f}×); target within 5× " + ("(met)." if flop_ratio <= 5 else f"(**not met**: {flop_ratio / 5:.2f}× too slow for it).") if flop_ns else "The flop bound was not measured."}
The fast path is {gen_ns / fast_ns:.1f}× the generic kernel without sensors. With the sensors the sweep runs with,
the noise costs most of the difference: drawing it alone, from one numpy Generator per scenario as the numpy
path does (so all paths see the same numbers), takes {t_noise:.2f} s of the fast path's {ks:.2f} s.

Why the fast path is faster: the generic kernel steps one scenario at a time in scalar code (8 scenarios side by
side to overlap their chains of dependent operations), the controller chosen per sample, its state in rows of
memory. The fast path lays the scenarios out contiguously and innermost (state and parameters as rows of
scenarios, segments of {_kernel_lqg.SEGMENT} scenarios of one whole-sample delay, so the delay line is read at a row the
segment shares), runs the time loop outside and a few loops over a segment's scenarios per sample with no
branch per scenario (min/max and the plant's options as selects), which LLVM compiles to packed AVX2-width
(ymm, 4 doubles) instructions: multiplies, adds, divisions, compares and blends (see the compilation
paragraph). Why not at the flop bound: that bound counts a fused multiply-add as two flops at one core's
AVX-512 matmul rate, and the kernel may not fuse (no fastmath: its numbers must be the generic kernel's, which
are the numpy path's to rounding), LLVM picks 256-bit vectors on this CPU, each scenario-step has two
divisions (the command, the friction; the torque rate's a third in its window, the quantisation two more
with the sensors) that pipeline far slower than multiplies, and the step's state, parameters (the 4×4 Φ and
four input columns per scenario) and rings pass through the L1 cache every sample: over a hundred loads and
stores per scenario-step against 125 flops.
""")
    # 3. end to end: the sweep process
    with tempfile.TemporaryDirectory() as tmp:
        sweep_args = ["-m", "workbench.cli", "sweep", "--scenarios", str(n), "--duration", f"{duration_s:g}", "--quiet",
                      "--force"]
        _process(sweep_args + ["--out", str(Path(tmp) / "warm.csv")])  # numba's cache, the files: warm
        e2e = {}
        e2e["kernel"] = min(_process(sweep_args + ["--out", str(Path(tmp) / "k.csv")]) for _ in range(2 if not quick else 1))
        e2e["numpy"] = _process(sweep_args + ["--engine", "numpy", "--out", str(Path(tmp) / "n.csv")])
        ad_n = 20 if quick else 100
        ad_args = ["-m", "workbench.cli", "sweep", "--scenarios", str(ad_n), "--duration", f"{duration_s:g}", "--quiet",
                   "--force", "--controller", "lqg_mit", "--engine", "numpy"]
        e2e["lqg_mit_numpy"] = _process(ad_args + ["--out", str(Path(tmp) / "a.csv")])
        mit_args = sweep_args + ["--controller", "lqg_mit"]
        e2e["lqg_mit"] = min(_process(mit_args + ["--out", str(Path(tmp) / "m.csv")]) for _ in range(2 if not quick else 1))
        # compilation: an empty cache (the first run on a machine), then the filled one
        cache = Path(tmp) / "numba-cache"
        code = "import time; t=time.perf_counter(); from workbench import kernel; kernel.warm_up(); print(time.perf_counter()-t)"
        cold = float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                    env=_env(NUMBA_CACHE_DIR=str(cache))).stdout.split()[-1])
        warm = float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                    env=_env(NUMBA_CACHE_DIR=str(cache))).stdout.split()[-1])
        # the fast path's module alone, in a fresh cache: compile time, then what its loops are made of
        fresh = Path(tmp) / "numba-cache-fast"
        fast_cold = json.loads(subprocess.run([sys.executable, "-c", _FAST_COMPILE], check=True, capture_output=True,
                                              text=True, env=_env(NUMBA_CACHE_DIR=str(fresh))).stdout.splitlines()[-1])
        fast_warm = json.loads(subprocess.run([sys.executable, "-c", _FAST_COMPILE], check=True, capture_output=True,
                                              text=True, env=_env(NUMBA_CACHE_DIR=str(fresh))).stdout.splitlines()[-1])
    peer = pc_fused * scen_s
    peer_inter = pc_inter * scen_s
    ad_peer = pc_fused * ad_n * duration_s
    report.text(f"""
**End to end**, the `workbench sweep` process as a user runs it (fresh interpreter; imports, draw, plants,
kernel from numba's cache, CSV and sidecar), against python-control's `input_output_response` loop for
the same scenario-seconds ({pc_fused * 1e3:.1f} ms each fused, {pc_inter * 1e3:.1f} ms interconnected):
""")
    report.table([
        {"process": f"sweep --scenarios {n} --duration {duration_s:g} (kernel, default)", "wall (s)": e2e["kernel"],
         "× python-control fused": peer / e2e["kernel"], "× interconnected": peer_inter / e2e["kernel"]},
        {"process": "same, --engine numpy", "wall (s)": e2e["numpy"],
         "× python-control fused": peer / e2e["numpy"], "× interconnected": peer_inter / e2e["numpy"]},
        {"process": f"sweep --scenarios {n} --duration {duration_s:g} --controller lqg_mit (kernel, default)",
         "wall (s)": e2e["lqg_mit"], "× python-control fused": peer / e2e["lqg_mit"],
         "× interconnected": peer_inter / e2e["lqg_mit"]},
        {"process": f"sweep --scenarios {ad_n} --duration {duration_s:g} --controller lqg_mit --engine numpy",
         "wall (s)": e2e["lqg_mit_numpy"], "× python-control fused": ad_peer / e2e["lqg_mit_numpy"],
         "× interconnected": pc_inter * ad_n * duration_s / e2e["lqg_mit_numpy"]},
    ], digits=3)
    report.text(f"""
Targets: the sweep process ≥ 200× python-control ({"met" if peer / e2e["kernel"] >= 200 else "**not met**"}: {peer / e2e["kernel"]:.0f}×); the
adaptive `lqg_mit` sweep ≥ 100× ({"met" if peer / e2e["lqg_mit"] >= 100 else "**not met**"}: {peer / e2e["lqg_mit"]:.0f}×; the MRAS
layer, its `lqg_kf` fallback and the supervisor run in the kernel, against {ad_peer / e2e["lqg_mit_numpy"]:.0f}× on the numpy path,
one batched numpy step per sample; the peer is the plain LQG loop in python-control, cheaper than an
adaptive one, so the ratio flatters python-control). Of the kernel sweep's {e2e["kernel"]:.2f} s, the loop is about {ks:.2f} s (compute above; its
noise {t_noise:.2f} s); the rest is the interpreter, the imports (numpy, pandas, scipy.linalg, numba and the
workbench's; python-control, with the scipy.signal and matplotlib it pulls in, is not imported by a kernel sweep:
`tests/test_sweep.py` checks), loading the compiled kernel (with numba's import {warm:.2f} s), the draw and the
{n} plants (one batched matrix exponential, `workbench.sim.expm_stack`).

**Compilation**: the first process on a machine (empty numba cache) pays {cold:.1f} s to import and compile
the kernel; every later one imports and loads it in {warm:.2f} s. The fast path is its own module with its own
cache: its first compile takes {fast_cold["s"]:.1f} s (the first `sweep_metrics` call of the report's LQG on the knee,
imports excluded), {fast_warm["s"]:.2f} s once cached. Its compiled code (numba's `inspect_asm`, fresh compile):
{fast_cold["packed"]} packed arithmetic instructions (multiply, add, subtract, divide, min/max, compare, blend, round on
{" and ".join(fast_cold["widths"]) or "no"} registers: {", ".join(f"{k} {v}" for k, v in fast_cold["packed_by_op"].items())}) against
{fast_cold["scalar"]} scalar ones (the loops' remainders, the set-up and the noise copy). `pip install -e .` brings numba;
nothing else is needed.
""")
    report.results.update({
        "kernel_ns_per_scenario_step": {f"{k[1]}, {k[2]} threads": v for k, v in best_ns.items() if k[0] == "fast"},
        "kernel_speedup_vs_python_control": pc_fused / kbest,
        "kernel_speedup_vs_python_control_one_thread": pc_fused / k1,
        "kernel_speedup_vs_numpy_path": (sim_per / kbest) if sim_per else None,
        "kernel_time_vs_flop_bound": flop_ratio,
        "kernel_noise_draw_s": t_noise, "kernel_sweep_compute_s": ks,
        "sweep_process_s": e2e["kernel"], "sweep_process_numpy_s": e2e["numpy"], "sweep_process_lqg_mit_s": e2e["lqg_mit"],
        "sweep_process_lqg_mit_numpy_s": e2e["lqg_mit_numpy"], "kernel_agreement_relative": worst,
        "sweep_process_lqg_mit_numpy_speedup_vs_python_control": ad_peer / e2e["lqg_mit_numpy"],
        "sweep_process_speedup_vs_python_control": peer / e2e["kernel"],
        "sweep_process_numpy_speedup_vs_python_control": peer / e2e["numpy"],
        "sweep_process_lqg_mit_speedup_vs_python_control": peer / e2e["lqg_mit"],
        "kernel_compile_cold_s": cold, "kernel_load_cached_s": warm,
        "kernel_fast_compile_cold_s": fast_cold["s"], "kernel_fast_load_cached_s": fast_warm["s"],
        "kernel_fast_packed_instructions": fast_cold["packed"], "kernel_fast_scalar_instructions": fast_cold["scalar"],
        "kernel_fast_ns_per_scenario_step": {f"{k[1]}, {k[2]} threads": v for k, v in best_ns.items() if k[0] == "fast"},
        "kernel_generic_ns_per_scenario_step": {f"{k[1]}, {k[2]} threads": v for k, v in best_ns.items()
                                                if k[0] == "generic"},
        "kernel_fast_speedup_vs_generic": gen_ns / fast_ns,
        "kernel_bench_scenarios": n, "kernel_bench_duration_s": duration_s,
    })
