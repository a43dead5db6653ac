"""Monte-Carlo parameter sweeps of the closed-loop knee, on one core, all cores or a dask cluster.

A sweep draws ``N`` variations of the nonlinear knee around the retuned build, runs a
controller designed on the *nominal* knee (fixed, never retuned) against each for
``duration_s`` at 1 kHz on the report's 1 mm 4 Hz sine, and returns one row per
scenario: the drawn parameters, the tracking metrics of
:func:`workbench.control.robustness.tracking_metrics` (judged on the last
``window_s``) and ``stable`` (:func:`workbench.control.robustness.loop_stable`, judged
on the run's second half: no sustained growth, blow-up or non-finite value; a
transient that settles is not instability).

Drawn parameters (:class:`ScenarioSpace`; every range settable from a TOML or JSON
file, :func:`load_space`), each applied to the retuned build:

* ``coulomb_factor``, 0.5 – 5, log-uniform: Coulomb and break-away friction × factor;
* ``viscous_factor``, 0.5 – 5, log-uniform: every damper (motor, cable) × factor;
* ``spring_stiffness_n_per_m``, 50e3 – 100e3 N/m, uniform: the measure spring (nominal 70.6e3);
* ``delay_s``, 5e-3 – 10e-3 s, uniform: the loop delay (nominal 7 ms; fractions are exact);
* ``lvdt_noise_m``, 0.5e-6 – 5e-6 m, log-uniform: the LVDT's noise std (nominal 1 µm).

The friction factors reach the report's border (Coulomb +380 %, i.e. × 4.8) and the
stiffness from 30 % softer to 40 % stiffer than the fitted spring; the delay covers the identification's
uncertainty and beyond; the noise spans a good to a poor LVDT.

Reproducibility: scenario ``i``'s parameters come from row ``i`` of one uniform draw
seeded by ``seed`` (so the first 100 scenarios of a 1000-scenario sweep are the 100 of
a 100-scenario sweep), and its sensor noise from ``(seed, i)`` alone
(:func:`workbench.sim.simulate`); the batched arithmetic is row by row. So the rows do
not depend on how the scenarios are chunked or which executor runs the chunks
(``tests/test_sweep.py`` checks local, processes and dask against each other).

Engines: a chunk runs on the compiled kernel (:mod:`workbench.kernel`: the closed loop in
numba, the metrics accumulated in the loop, no traces kept) when the kernel runs the
controller (``lqg``, ``lqg_kf``, ``pid``, ``lqg_mit``, ``lqg_lyapunov``), else on the numpy path
(:func:`workbench.sim.simulate` and :func:`workbench.control.robustness.tracking_metrics`), the
reference; the two agree to 1e-10 (``tests/test_kernel.py``, ``tests/adaptive/test_kernel_mras.py``).
``engine="numpy"`` forces the reference path; which engine
ran, and why, is in the result and the sidecar (``engine``, ``engine_note``). On the kernel,
``local`` spreads a chunk's scenarios over numba's threads; worker processes run one thread each.

Executors: ``local`` runs the chunks one after the other in this process (one batched
simulation per chunk: the fast path); ``processes`` runs them on a
``concurrent.futures.ProcessPoolExecutor``; ``dask`` on a ``dask.distributed`` cluster,
an existing one (``scheduler``) or a ``LocalCluster`` (optional extra ``dask``). Chunks
travel as parameters and a controller instance, so a registered controller must pickle,
and a remote cluster's workers need the workbench installed (they run ``workbench.sweep``).
Chunks bound the memory: a :class:`workbench.sim.SimResult` holds about
:data:`BYTES_PER_SCENARIO_STEP` bytes per scenario and sample, so a chunk is at most
:data:`CHUNK_MEMORY_BYTES` of it.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from .control.robustness import sine_reference, tracking_metrics, vary
from .controllers import make_controller
from .errors import WorkbenchError
from .executors import EXECUTORS, dask_client, run_dask, run_local, run_processes
from .files import atomic_write_all, check_writable, json_bytes
from .data import sidecar_path  # the sweep's settings sit beside its CSV as a record's sidecar does
from .params import DT_S, KneeParams, retuned_build
from .sim import Controller, knee_plant, simulate

__all__ = [
    "DT_S",
    "Range",
    "ScenarioSpace",
    "PARAMETERS",
    "load_space",
    "draw_scenarios",
    "nominal_values",
    "scenario_params",
    "chunk_plan",
    "SweepResult",
    "run_scenarios",
    "run_sweep",
    "write_sweep",
    "ENGINES",
    "check_sweep_output",
    "BYTES_PER_SCENARIO_STEP",
    "CHUNK_MEMORY_BYTES",
]



# --- the scenario space ------------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """A closed interval ``[low, high]`` drawn uniformly (``linear``) or log-uniformly (``log``).

    ``low == high`` fixes the parameter at that value.
    """

    low: float
    high: float
    scale: Literal["linear", "log"] = "linear"

    def __post_init__(self) -> None:
        for name in ("low", "high"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if self.scale not in ("linear", "log"):
            raise ValueError(f"scale must be 'linear' or 'log', got {self.scale!r}")
        if self.low > self.high:
            raise ValueError(f"low ({self.low:g}) must not exceed high ({self.high:g})")
        if self.scale == "log" and self.low <= 0:
            raise ValueError(f"a log range needs low > 0, got {self.low:g}")

    def draw(self, u: np.ndarray) -> np.ndarray:
        """Map uniform numbers ``u`` in [0, 1) onto the range."""
        if self.low == self.high:
            return np.full(np.shape(u), float(self.low))  # exactly the fixed value, not low + 0·u
        if self.scale == "log":
            lo, hi = math.log(self.low), math.log(self.high)
            return np.exp(lo + (hi - lo) * u)
        return self.low + (self.high - self.low) * u


def _range(low: float, high: float, scale: str = "linear", *, minimum: float, strict: bool):
    # the physical lower bound travels with the field, so files and code are checked alike
    return field(default=Range(low, high, scale), metadata={"minimum": minimum, "strict": strict})


@dataclass(frozen=True)
class ScenarioSpace:
    """Ranges of the drawn parameters (see the module docstring for what each changes)."""

    coulomb_factor: Range = _range(0.5, 5.0, "log", minimum=0.0, strict=False)
    viscous_factor: Range = _range(0.5, 5.0, "log", minimum=0.0, strict=False)
    spring_stiffness_n_per_m: Range = _range(50e3, 100e3, minimum=0.0, strict=True)
    delay_s: Range = _range(5e-3, 10e-3, minimum=0.0, strict=False)
    lvdt_noise_m: Range = _range(0.5e-6, 5e-6, "log", minimum=0.0, strict=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            r = getattr(self, f.name)
            if not isinstance(r, Range):
                raise TypeError(f"ScenarioSpace.{f.name} must be a Range, got {type(r).__name__}")
            lo, strict = f.metadata["minimum"], f.metadata["strict"]
            if r.low < lo or (strict and r.low == lo):
                raise ValueError(f"{f.name} must be {'>' if strict else '>='} {lo:g}, got low = {r.low:g}")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {f.name: dataclasses.asdict(getattr(self, f.name)) for f in dataclasses.fields(self)}


#: The drawn parameters, in the (fixed) order of the uniform draw's columns.
PARAMETERS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ScenarioSpace))


def _range_from(value: Any, default: Range) -> Range:
    """A file's entry: a number (fixed), ``[low, high]`` (the default scale) or a table."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return Range(float(value), float(value), default.scale if value > 0 else "linear")
    if isinstance(value, list):
        if len(value) != 2:
            raise ValueError(f"a range is [low, high], got {len(value)} values")
        return Range(value[0], value[1], default.scale)
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - {"low", "high", "scale"})
        if unknown:
            raise ValueError(f"unknown key '{unknown[0]}' (known: low, high, scale)")
        if "low" not in value or "high" not in value:
            raise ValueError("a range table needs both low and high")
        return Range(value["low"], value["high"], value.get("scale", default.scale))
    raise ValueError(f"expected a number, [low, high] or a table with low/high/scale, got {type(value).__name__}")


def load_space(path: str | Path) -> ScenarioSpace:
    """Read a scenario file (``.toml`` or ``.json``); keys not given keep their defaults.

    Each top-level key is a parameter of :class:`ScenarioSpace`, for example (TOML)::

        coulomb_factor = [1.0, 10.0]                        # default scale (log)
        spring_stiffness_n_per_m = {low = 40e3, high = 90e3, scale = "linear"}
        delay_s = 7e-3                                      # fixed

    Unknown keys and bad values are a :class:`WorkbenchError` naming the file.
    """
    p = Path(path)
    if not p.is_file():
        raise WorkbenchError("file not found" if not p.exists() else "is not a file", path=p)
    suffix = p.suffix.lower()
    try:
        if suffix == ".toml":
            try:
                import tomllib
            except ModuleNotFoundError:  # Python 3.10
                raise WorkbenchError("TOML scenario files need Python >= 3.11 (tomllib); use a .json file",
                                     path=p) from None
            with p.open("rb") as fh:
                data = tomllib.load(fh)
        elif suffix == ".json":
            data = json.loads(p.read_text(encoding="utf-8-sig"))
        else:
            raise WorkbenchError("a scenario file must end in .toml or .json", path=p)
    except (ValueError, UnicodeDecodeError) as exc:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise WorkbenchError(f"not valid {suffix[1:].upper()}: {exc}", path=p) from None
    except OSError as exc:
        raise WorkbenchError(f"cannot read ({exc.strerror or type(exc).__name__})", path=p) from None
    if not isinstance(data, dict):
        raise WorkbenchError("the scenario file must hold a table of parameter ranges", path=p)
    defaults = ScenarioSpace()
    changes = {}
    for key, value in data.items():
        if key not in PARAMETERS:
            raise WorkbenchError(f"unknown key '{key}' (known: {', '.join(PARAMETERS)})", path=p)
        try:
            changes[key] = _range_from(value, getattr(defaults, key))
        except (ValueError, TypeError) as exc:
            raise WorkbenchError(f"{key}: {exc}", path=p) from None
    try:
        return dataclasses.replace(defaults, **changes)
    except ValueError as exc:
        raise WorkbenchError(str(exc), path=p) from None


# Separate entropy from the simulator's noise streams (SeedSequence(seed, spawn_key=(i,))),
# so a scenario's parameters and its noise are independent draws.
_PARAMETER_STREAM = 0x5CE7A210


def draw_scenarios(space: ScenarioSpace | None = None, n_scenarios: int = 1000, *, seed: int = 0) -> pd.DataFrame:
    """``n_scenarios`` rows: ``scenario`` (0..N−1) and one column per :data:`PARAMETERS`.

    Row ``i`` depends only on ``(seed, i)`` and the ranges: every parameter is drawn
    (a fixed one too), so changing one range does not move the others.
    """
    space = ScenarioSpace() if space is None else space
    n = _count(n_scenarios, "n_scenarios")
    rng = np.random.default_rng(np.random.SeedSequence([_seed(seed), _PARAMETER_STREAM]))
    u = rng.random((n, len(PARAMETERS)))  # row-major: the first rows are the same for any n
    table = {"scenario": np.arange(n)}
    for j, name in enumerate(PARAMETERS):
        table[name] = getattr(space, name).draw(u[:, j])
    return pd.DataFrame(table)


def nominal_values(base: KneeParams | None = None) -> dict[str, float]:
    """The parameter values that reproduce ``base`` (default the retuned build)."""
    b = retuned_build() if base is None else base
    return {"coulomb_factor": 1.0, "viscous_factor": 1.0, "spring_stiffness_n_per_m": b.spring_stiffness_n_per_m,
            "delay_s": b.delay_s, "lvdt_noise_m": b.lvdt_noise_m}


def scenario_params(values: Mapping[str, float], *, base: KneeParams | None = None) -> KneeParams:
    """The knee of one scenario: ``base`` (default the retuned build) changed by ``values``."""
    p = retuned_build() if base is None else base
    missing = [n for n in PARAMETERS if n not in values]
    if missing:
        raise ValueError(f"scenario values lack {', '.join(missing)}")
    # the factors go through robustness.vary, so a sweep and a border search mean the same change
    p = vary(p, "coulomb", float(values["coulomb_factor"]) - 1.0)
    p = vary(p, "viscous", float(values["viscous_factor"]) - 1.0)
    p = p.with_spring(float(values["spring_stiffness_n_per_m"]))
    return p.replace(delay_s=float(values["delay_s"]), lvdt_noise_m=float(values["lvdt_noise_m"]))


# --- chunks ------------------------------------------------------------------------------------

#: Peak bytes of one chunk per scenario and sample: the SimResult (u, torque, friction, r:
#: 8 B each; y and y_true: 8 B per output each; saturated: 1 B) plus the simulator's
#: transposing copy and noise blocks and the metrics' temporaries (75 B measured at 10 s).
BYTES_PER_SCENARIO_STEP = 80
#: Memory of one chunk's SimResult; chunks are made small enough to stay below it.
CHUNK_MEMORY_BYTES = 512 * 2**20



def chunk_plan(n_scenarios: int, *, n_steps: int, chunk_scenarios: int | None = None,
               min_chunks: int = 1) -> list[np.ndarray]:
    """Scenario ids split into contiguous, near-equal chunks.

    At most ``chunk_scenarios`` per chunk (default: what fits in
    :data:`CHUNK_MEMORY_BYTES`), and at least ``min_chunks`` chunks (one per worker).
    """
    n = _count(n_scenarios, "n_scenarios")
    cap = max(1, CHUNK_MEMORY_BYTES // (BYTES_PER_SCENARIO_STEP * max(int(n_steps), 1)))
    if chunk_scenarios is not None:
        cap = _count(chunk_scenarios, "chunk_scenarios")
    n_chunks = min(n, max(math.ceil(n / cap), int(min_chunks)))
    return [ids for ids in np.array_split(np.arange(n), n_chunks) if ids.size]


@dataclass(frozen=True)
class _Chunk:
    """One unit of work, small to ship: parameters, not matrices (the worker builds the plant).

    ``controller`` is the instance designed in the parent, or None when it does not pickle
    (a lambda inside, say): the worker then designs it again from the registry by
    ``controller_name`` on ``base``, which gives the same controller.
    """

    ids: np.ndarray
    params: tuple[KneeParams, ...]
    controller: Controller | None
    controller_name: str
    base: KneeParams
    n_steps: int
    seed: int
    window_s: float
    engine: str = "numpy"
    threads: int | None = None

    @property
    def scenario_steps(self) -> int:
        """The chunk's work, in scenario-steps (what the progress bar counts)."""
        return int(self.ids.size * self.n_steps)


class _Progress:
    """Forwards to the controller and advances a bar every ``every`` samples.

    Why: a local chunk is one long batched call; without this the bar would stand
    still until the chunk ends. It only counts; what the loop sees is unchanged.
    """

    def __init__(self, inner: Controller, bar, *, every: int = 250):
        self.inner, self.bar, self.every = inner, bar, every

    def reset(self, n_scenarios: int) -> None:
        self.n, self.k = n_scenarios, 0
        self.inner.reset(n_scenarios)

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        self.k += 1
        if self.k % self.every == 0:
            self.bar.update(self.every * self.n)
        return self.inner.step(r, y)


_METRICS = ("rms_error_m", "amplitude_ratio", "peak_torque_nm", "torque_rate_rms_nm_per_s", "saturated_fraction")


def _run_chunk(chunk: _Chunk, bar=None) -> dict[str, np.ndarray]:
    """Simulate one chunk and reduce it to per-scenario metrics (workers return only these)."""
    # a private copy: chunks may run side by side in threads (dask with processes=False)
    ctrl: Controller = (copy.deepcopy(chunk.controller) if chunk.controller is not None
                        else make_controller(chunk.controller_name, chunk.base))
    if chunk.engine == "kernel":
        return _run_chunk_kernel(chunk, ctrl, bar)
    if bar is not None:
        ctrl = _Progress(ctrl, bar)
    ref = sine_reference(duration_s=chunk.n_steps * DT_S, dt_s=DT_S)
    res = simulate(knee_plant(list(chunk.params), dt_s=DT_S), ctrl, ref, seed=chunk.seed, scenario_ids=chunk.ids)
    m = tracking_metrics(res, window_s=chunk.window_s, dt_s=DT_S)
    out = {name: getattr(m, name) for name in _METRICS}
    out["peak_lvdt_m"] = np.max(np.abs(res.output("lvdt", measured=False)), axis=1)  # how far a failure went
    fault = res.fault_step >= 0
    out["controller_fault"] = fault
    out["stable"] = m.stable & ~fault  # a tripped drive is a failed run, however quiet it then is
    if bar is not None:
        bar.update(chunk.ids.size * chunk.n_steps - (ctrl.k // ctrl.every) * ctrl.every * ctrl.n)
    return out


def _run_chunk_kernel(chunk: _Chunk, ctrl: Controller, bar) -> dict[str, np.ndarray]:
    """The chunk on the compiled loop (:mod:`workbench.kernel`): the metrics come out of the loop, no traces."""
    from . import kernel

    ref = sine_reference(duration_s=chunk.n_steps * DT_S, dt_s=DT_S)
    m = kernel.sweep_metrics(knee_plant(list(chunk.params), dt_s=DT_S), ctrl, ref, window_s=chunk.window_s,
                             seed=chunk.seed, scenario_ids=chunk.ids, threads=chunk.threads,
                             progress=None if bar is None else bar.update)
    out = {name: getattr(m, name) for name in _METRICS}
    out["peak_lvdt_m"] = m.peak_lvdt_m
    fault = m.fault_step >= 0
    out["controller_fault"] = fault
    out["stable"] = m.stable & ~fault
    return out


#: ``engine`` of :func:`run_scenarios`: the compiled loop or the numpy reference path.
ENGINES = ("kernel", "numpy")


def _choose_engine(engine: str | None, ctrl: Controller, controller: str) -> tuple[str, str]:
    """(engine, note): the kernel when it runs the controller, unless told otherwise; never a silent switch."""
    from . import kernel

    if engine is not None and engine not in ENGINES:
        raise WorkbenchError(f"unknown engine '{engine}' (available: {', '.join(ENGINES)})")
    if engine == "numpy":
        return "numpy", "numpy path as asked"
    why = kernel.unsupported_reason(ctrl)
    if why is None and not kernel.available():
        why = "numba does not import"
    if why is None:
        return "kernel", "compiled kernel (workbench.kernel)"
    if engine == "kernel":
        raise WorkbenchError(f"the kernel cannot run controller '{controller}': {why}")
    return "numpy", f"numpy path: {why}"


# --- results -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepResult:
    """A finished sweep. ``rows``: one per scenario, sorted by ``scenario`` (see :func:`run_scenarios`)."""

    rows: pd.DataFrame
    controller: str
    duration_s: float
    window_s: float
    seed: int
    executor: str
    n_chunks: int
    n_workers: int
    wall_time_s: float
    space: ScenarioSpace | None = None
    engine: str = "numpy"
    engine_note: str = ""

    @property
    def n_scenarios(self) -> int:
        return len(self.rows)

    @property
    def scenario_steps_per_s(self) -> float:
        """Simulated scenario-samples per second of wall time (everything included)."""
        return self.n_scenarios * round(self.duration_s / DT_S) / self.wall_time_s

    def summary(self) -> dict[str, Any]:
        """Counts and percentiles over the scenarios (errors in m, torques in N·m)."""
        r = self.rows
        stable = r["stable"].to_numpy()
        err = r["rms_error_m"].to_numpy()
        worst = int(r["scenario"].iloc[int(np.nanargmax(np.where(np.isfinite(err), err, np.inf)))]) if len(r) else -1
        q = lambda col, p: float(np.nanpercentile(r[col].to_numpy(), p))  # noqa: E731
        return {
            "n_scenarios": self.n_scenarios, "n_stable": int(stable.sum()), "stable_fraction": float(stable.mean()),
            "n_controller_fault": int(r["controller_fault"].sum()),
            "n_saturating_in_window": int((r["saturated_fraction"] > 0).sum()),
            "rms_error_m_median": q("rms_error_m", 50), "rms_error_m_p95": q("rms_error_m", 95),
            "rms_error_m_max": float(np.nanmax(err)), "peak_torque_nm_median": q("peak_torque_nm", 50),
            "peak_torque_nm_max": float(r["peak_torque_nm"].max()), "worst_scenario": worst,
            "wall_time_s": self.wall_time_s, "scenario_steps_per_s": self.scenario_steps_per_s,
            "engine": self.engine, "engine_note": self.engine_note,
        }

    def summary_lines(self) -> list[str]:
        """The summary as printed by ``workbench sweep``."""
        s = self.summary()
        return [
            f"{s['n_scenarios']} scenarios x {self.duration_s:g} s, controller {self.controller}, seed {self.seed}, "
            f"executor {self.executor} ({self.n_workers} worker{'s' if self.n_workers != 1 else ''}, "
            f"{self.n_chunks} chunk{'s' if self.n_chunks != 1 else ''})",
            f"  stable       {s['n_stable']}/{s['n_scenarios']} ({100 * s['stable_fraction']:.1f} %), "
            f"{s['n_controller_fault']} controller faults, {s['n_saturating_in_window']} at the torque limit in the judged window",
            f"  RMS error    median {s['rms_error_m_median'] * 1e6:.2f} µm, 95 % {s['rms_error_m_p95'] * 1e6:.2f} µm, "
            f"max {s['rms_error_m_max'] * 1e6:.2f} µm (scenario {s['worst_scenario']}; last {self.window_s:g} s)",
            f"  peak torque  median {s['peak_torque_nm_median']:.3g} N·m, max {s['peak_torque_nm_max']:.3g} N·m (whole run)",
            f"  time         {s['wall_time_s']:.2f} s, {s['scenario_steps_per_s'] / 1e6:.2f} M scenario-steps/s",
            f"  engine       {self.engine_note or self.engine}",
        ]


def _count(v, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise WorkbenchError(f"{name} must be a whole number >= 1, got {v!r}")
    return int(v)


def _seed(v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        raise WorkbenchError(f"seed must be a whole number >= 0, got {v!r}")
    return int(v)


def _pickles(obj) -> bool:
    import pickle

    try:
        pickle.dumps(obj)
    except (pickle.PicklingError, AttributeError, TypeError):
        return False
    return True


def _default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def run_scenarios(table: pd.DataFrame, *, controller: str = "lqg", duration_s: float = 10.0, seed: int = 0,
                  executor: str = "local", scheduler: str | None = None, workers: int | None = None,
                  chunk_scenarios: int | None = None, window_s: float | None = None, base: KneeParams | None = None,
                  progress: bool = False, space: ScenarioSpace | None = None,
                  engine: str | None = None) -> SweepResult:
    """Run the closed loop on every row of ``table`` and return the rows with their metrics.

    Parameters
    ----------
    table : one row per scenario: the :data:`PARAMETERS` columns and, optionally,
        ``scenario`` (the global id that seeds its noise; default 0..N−1).
    controller : a name in :data:`workbench.controllers.CONTROLLERS`, designed once on ``base``.
    duration_s : simulated time per scenario (s), at 1 kHz, on the 1 mm 4 Hz sine.
    seed : noise seed (scenario ``i``'s noise depends on ``(seed, i)`` only).
    executor : ``local``, ``processes`` or ``dask``.
    scheduler : address of a running dask scheduler (``dask`` only; default a LocalCluster).
    workers : processes or LocalCluster workers (default: the usable cores).
    chunk_scenarios : scenarios per chunk (default: what fits in :data:`CHUNK_MEMORY_BYTES`,
        and at least one chunk per worker).
    window_s : the tracking metrics judge the last ``window_s``, at most the duration (default
        1 s, or the whole run if shorter). Stability is judged on the run's second half
        (:func:`workbench.control.robustness.loop_stable`).
    base : the nominal knee the scenarios vary and the controller is designed on
        (default the retuned build).
    progress : draw a tqdm bar (scenario-steps) on stderr.
    space : the ranges the table was drawn from, kept in the result for the record.
    engine : ``kernel`` (the compiled loop of :mod:`workbench.kernel`; an error if it does not
        run the controller), ``numpy`` (the reference path, :func:`workbench.sim.simulate`) or
        None (default): the kernel when it runs the controller, else the numpy path. Which one
        ran, and why, is in the result (``engine``, ``engine_note``). The two agree to rounding
        (``tests/test_kernel.py``).

    Returns
    -------
    SweepResult whose ``rows`` hold ``scenario``, the parameters, the resulting
    ``coulomb_nm``, ``stiction_nm``, ``viscous_motor_nms_per_rad``, then
    ``rms_error_m``, ``amplitude_ratio``, ``peak_torque_nm``,
    ``torque_rate_rms_nm_per_s``, ``saturated_fraction``, ``peak_lvdt_m`` (largest
    true spring deflection over the whole run), ``controller_fault`` and ``stable``
    (:func:`workbench.control.robustness.loop_stable` passed and the controller never faulted).
    """
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise WorkbenchError(f"unknown executor '{executor}' (available: {', '.join(EXECUTORS)})")
    if scheduler is not None and executor != "dask":
        raise WorkbenchError("a scheduler needs the dask executor")
    if workers is not None and executor == "local":
        raise WorkbenchError("workers apply to the processes and dask executors, not local")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s >= 8 * DT_S):
        raise WorkbenchError(f"duration must be at least {8 * DT_S:g} s, got {duration_s!r}")
    if window_s is not None and not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s > 0):
        raise WorkbenchError(f"window must be a number > 0, got {window_s!r}")
    if window_s is not None and window_s > round(duration_s / DT_S) * DT_S + 1e-12:
        raise WorkbenchError(f"the window ({window_s:g} s) is longer than the duration ({duration_s:g} s)")
    seed = _seed(seed)
    missing = [n for n in PARAMETERS if n not in table.columns]
    if missing:
        raise WorkbenchError(f"the scenario table lacks {', '.join(missing)}")
    extra = sorted(set(table.columns) - set(PARAMETERS) - {"scenario"})
    if extra:
        raise WorkbenchError(f"unknown scenario column(s): {', '.join(extra)}")
    ctrl = make_controller(controller, base)
    engine, engine_note = _choose_engine(engine, ctrl, controller)
    n_workers = 1 if executor == "local" else _count(workers if workers is not None else _default_workers(), "workers")
    base = retuned_build() if base is None else base

    t0 = time.perf_counter()
    table = table.reset_index(drop=True)
    ids = table["scenario"].to_numpy(dtype=int) if "scenario" in table else np.arange(len(table))
    if len(table) == 0:
        raise WorkbenchError("no scenarios to run")
    if len(np.unique(ids)) != len(ids):
        raise WorkbenchError("scenario ids must be unique (each seeds its own noise)")
    try:
        params = [scenario_params(row, base=base) for row in table[list(PARAMETERS)].to_dict(orient="records")]
    except ValueError as exc:  # a parameter KneeParams rejects (negative noise, ...)
        raise WorkbenchError(f"invalid scenario: {exc}") from None
    n_steps = int(round(duration_s / DT_S))
    window = min(1.0, n_steps * DT_S) if window_s is None else float(window_s)

    with contextlib.ExitStack() as stack:
        client = None
        if executor == "dask":
            client = stack.enter_context(dask_client(scheduler, n_workers))
            n_workers = max(1, sum(client.nthreads().values()))
        # the kernel keeps no traces: its memory per scenario is one noise block's, whatever the duration
        from .kernel import NOISE_BLOCK, warm_up

        plan = chunk_plan(len(table), n_steps=min(n_steps, NOISE_BLOCK) if engine == "kernel" else n_steps,
                          chunk_scenarios=chunk_scenarios, min_chunks=n_workers)
        shipped = ctrl if executor != "processes" or _pickles(ctrl) else None  # dask ships with cloudpickle
        if engine == "kernel" and executor != "local":
            warm_up()  # compiled (or loaded) here once, so the workers find numba's cache and do not all compile
        # local: numba's threads over the chunk's scenarios; workers: one thread each (they are the parallelism)
        threads = None if executor == "local" else 1
        chunks = [_Chunk(ids=ids[sel], params=tuple(params[i] for i in sel), controller=shipped,
                         controller_name=controller, base=base, n_steps=n_steps, seed=seed, window_s=window,
                         engine=engine, threads=threads)
                  for sel in plan]
        bar = stack.enter_context(tqdm(total=len(table) * n_steps, unit="step", unit_scale=True, file=sys.stderr,
                                       desc=f"sweep {controller}", disable=not progress, leave=False))
        if executor == "local":
            parts = run_local(_run_chunk, chunks, bar)
        elif executor == "processes":
            parts = run_processes(_run_chunk, chunks, bar, workers=n_workers)
        else:
            parts = run_dask(_run_chunk, chunks, bar, client=client)
    wall = time.perf_counter() - t0

    metrics = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    rows = pd.DataFrame({"scenario": ids})
    for name in PARAMETERS:
        rows[name] = table[name].to_numpy(dtype=float)
    rows["coulomb_nm"] = [p.coulomb_nm for p in params]
    rows["stiction_nm"] = [p.stiction_nm for p in params]
    rows["viscous_motor_nms_per_rad"] = [p.motor_viscous_nms_per_rad for p in params]
    for k in (*_METRICS, "peak_lvdt_m", "controller_fault", "stable"):
        rows[k] = metrics[k]
    rows = rows.sort_values("scenario", kind="stable").reset_index(drop=True)
    return SweepResult(rows=rows, controller=controller, duration_s=n_steps * DT_S, window_s=window, seed=seed,
                       executor=executor, n_chunks=len(chunks), n_workers=n_workers, wall_time_s=wall, space=space,
                       engine=engine, engine_note=engine_note)


def run_sweep(space: ScenarioSpace | None = None, *, n_scenarios: int = 1000, duration_s: float = 10.0,
              controller: str = "lqg", seed: int = 0, executor: str = "local", scheduler: str | None = None,
              workers: int | None = None, chunk_scenarios: int | None = None, window_s: float | None = None,
              progress: bool = False, engine: str | None = None) -> SweepResult:
    """Draw ``n_scenarios`` from ``space`` (default ranges) and run them (:func:`run_scenarios`).

    The same ``seed`` draws the same parameters and the same noise, so the rows are
    the same whichever ``executor`` runs them.

    Examples
    --------
    Four scenarios drawn from the default ranges, 1 s each, on the numpy reference path:

    >>> from workbench.sweep import run_sweep
    >>> res = run_sweep(n_scenarios=4, duration_s=1.0, seed=0, engine="numpy")
    >>> res.n_scenarios, res.controller, res.rows["stable"].tolist()
    (4, 'lqg', [True, True, True, True])
    >>> [round(v, 2) for v in res.rows["coulomb_factor"]]
    [0.68, 1.72, 0.75, 0.98]
    """
    space = ScenarioSpace() if space is None else space
    make_controller(controller)  # an unknown name fails before the draw, not after
    table = draw_scenarios(space, n_scenarios, seed=seed)
    return run_scenarios(table, controller=controller, duration_s=duration_s, seed=seed, executor=executor,
                         scheduler=scheduler, workers=workers, chunk_scenarios=chunk_scenarios, window_s=window_s,
                         progress=progress, space=space, engine=engine)


def check_sweep_output(path: str | Path, *, force: bool) -> Path:
    """Refuse, before any work, to replace an existing CSV or sidecar without ``force``."""
    p = Path(path)
    if p.suffix.lower() != ".csv":
        raise WorkbenchError("the sweep output must be a .csv file", path=p)
    check_writable(sidecar_path(p), force=force)
    return check_writable(p, force=force)


def write_sweep(result: SweepResult, path: str | Path, *, force: bool = False, command: str | None = None) -> Path:
    """Write the rows to ``path`` (CSV) and the settings and summary to its ``.json`` sidecar, atomically."""
    p = check_sweep_output(path, force=force)
    settings = {
        "generator": "workbench", "kind": "sweep", "command": command, "controller": result.controller,
        "duration_s": result.duration_s, "window_s": result.window_s, "dt_s": DT_S, "seed": result.seed,
        "executor": result.executor, "n_workers": result.n_workers, "n_chunks": result.n_chunks,
        "engine": result.engine, "engine_note": result.engine_note,
        "reference": "1 mm, 4 Hz sine of the LVDT", "ranges": result.space.to_dict() if result.space else None,
        "units": {"spring_stiffness_n_per_m": "N/m", "delay_s": "s", "lvdt_noise_m": "m", "coulomb_nm": "N·m",
                  "stiction_nm": "N·m", "viscous_motor_nms_per_rad": "N·m·s/rad", "rms_error_m": "m",
                  "peak_torque_nm": "N·m", "torque_rate_rms_nm_per_s": "N·m/s", "peak_lvdt_m": "m"},
        "summary": result.summary(),
    }
    # both or neither: rows without their settings (or the reverse) would be a misleading pair
    atomic_write_all([(p, result.rows.to_csv(index=False).encode("utf-8")), (sidecar_path(p), json_bytes(settings))])
    return p

