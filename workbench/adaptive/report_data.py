"""What the ``adaptive-vs-lqg`` report states, computed from a :class:`~.study.StudyResult`.

:func:`protocol_facts` (the protocol's fixed numbers, from the modules' own constants),
:func:`tuning_best`, :func:`stability_summary`, :func:`against_baseline` (verdicts, tallies,
gentleness and fallbacks against one fixed baseline) and :func:`time_course` (one scenario's
runs kept in full, with the adapted gains), each a frozen result.
The report's tables: :func:`study_tables` and :func:`verdict_table` (DataFrames); its figures'
data: :func:`error_bars` and :func:`empirical_cdf`.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..control.lqg import REPORT_WEIGHTS
from ..control.robustness import loop_stable, sine_reference
from ..params import DT_S, reduce, retuned_build
from ..sim import knee_plant
from .scenarios import scenario
from .study import ADAPTIVE, StudyConfig, StudyResult, TuningResult, mean_ci, named_plants, run_group
from .supervisor import Supervisor

__all__ = ["ProtocolFacts", "protocol_facts", "TuningBest", "tuning_best", "Unstable", "Stability",
           "stability_summary", "VsBaseline", "ControllerTally", "AgainstBaseline", "against_baseline", "Course",
           "TimeCourse", "time_course", "StudyTables", "study_tables", "verdict_table", "ErrorBars", "error_bars",
           "empirical_cdf"]


_SUP = inspect.signature(Supervisor.__init__).parameters
_STAB = inspect.signature(loop_stable).parameters


@dataclass(frozen=True)
class ProtocolFacts:
    """The fixed facts of the protocol a report states (from the modules' own constants and defaults)."""

    sample_rate_hz: float
    sine_amplitude_m: float
    sine_frequency_hz: float
    plant_states: int
    design_delay_s: float
    torque_limit_nm: float
    torque_rate_limit_nm_per_s: float
    fallback: str
    level: float
    lqr_q11: float
    lqr_r: float
    stability: dict  # loop_stable's default thresholds: pinned, growth, blowup, windows


def protocol_facts(cfg: StudyConfig) -> ProtocolFacts:
    """The protocol's fixed numbers (sample rate, test motion, supervisor limits, weights, stability test).

    Parameters
    ----------
    cfg : StudyConfig
        The study's configuration (its named scenarios' design parameters give the limits).

    Returns
    -------
    ProtocolFacts
    """
    sine = inspect.signature(sine_reference).parameters
    designs = {scenario(s)[1] for s in cfg.scenarios} or {retuned_build()}
    limits = {d.torque_limit_nm for d in designs}
    if len(limits) != 1:
        raise ValueError(f"the scenarios' designs have different torque limits: {sorted(limits)}")
    delays = {d.delay_s for d in designs}
    if len(delays) != 1:
        raise ValueError(f"the scenarios' designs have different delays: {sorted(delays)}")
    return ProtocolFacts(
        sample_rate_hz=1.0 / DT_S, sine_amplitude_m=sine["amplitude_m"].default,
        sine_frequency_hz=sine["frequency_hz"].default, plant_states=knee_plant([retuned_build()], dt_s=DT_S).n_states,
        design_delay_s=delays.pop(), torque_limit_nm=limits.pop(),
        torque_rate_limit_nm_per_s=_SUP["torque_rate_limit_nm_per_s"].default, fallback="lqg_kf",
        level=inspect.signature(mean_ci).parameters["level"].default,
        lqr_q11=float(REPORT_WEIGHTS["q"][0, 0]), lqr_r=float(REPORT_WEIGHTS["r"]),
        stability={k: _STAB[k].default for k in ("pinned", "growth", "blowup", "windows")})


@dataclass(frozen=True)
class TuningBest:
    """The best candidate of one adaptive controller's tuning; ``beats_baseline``: score below 0."""

    controller: str
    gamma: object
    sigma: float
    score: float
    beats_baseline: bool


def tuning_best(tuning: TuningResult) -> tuple[TuningBest, ...]:
    """Per tuned controller (sorted by name) its best-scoring candidate.

    Parameters
    ----------
    tuning : TuningResult
        The tuning's table.

    Returns
    -------
    tuple of TuningBest
    """
    out = []
    for name in sorted({r["controller"] for r in tuning.table}):
        best = min((r for r in tuning.table if r["controller"] == name), key=lambda r: r["score"])
        out.append(TuningBest(controller=name, gamma=best["gamma"], sigma=best["sigma"], score=best["score"],
                              beats_baseline=bool(best["score"] < 0)))
    return tuple(out)


@dataclass(frozen=True)
class Unstable:
    scenario: str
    controller: str
    n: int
    fallback_in_window: int


@dataclass(frozen=True)
class Stability:
    """Over all evaluation runs: how many, the largest peak torque, the cells with unstable runs."""

    n_runs: int
    peak_torque_nm_max: float
    unstable: tuple[Unstable, ...]

    def to_json(self) -> dict:
        return {"n_runs": self.n_runs, "unstable": [dataclasses.asdict(u) for u in self.unstable],
                "peak_torque_nm_max": self.peak_torque_nm_max}


def stability_summary(res: StudyResult) -> Stability:
    """Runs, the largest peak torque and the unstable runs per cell, over the evaluation.

    Parameters
    ----------
    res : StudyResult

    Returns
    -------
    Stability
    """
    return Stability(n_runs=sum(c.n for c in res.cells), peak_torque_nm_max=max(c.peak_torque_nm_max for c in res.cells),
                     unstable=tuple(Unstable(c.scenario, c.controller, round((1 - c.stable_fraction) * c.n),
                                             c.unstable_with_fallback_in_window)
                                    for c in res.cells if c.stable_fraction < 1))


@dataclass(frozen=True)
class VsBaseline:
    """One adaptive controller on one scenario against the baseline; ``relative`` = Δ / baseline's mean error."""

    scenario: str
    controller: str
    verdict: str
    diff_mm_mean: float
    diff_ci95: tuple[float, float]
    relative: float
    fell_back_fraction: float


@dataclass(frozen=True)
class ControllerTally:
    """One adaptive controller over all scenarios against the baseline."""

    controller: str
    n: int
    pays: int
    hurts: int
    no_difference: int
    pays_big: tuple[str, ...]  # scenarios where it pays by ``big_fraction`` of the baseline's error or more
    torque_rate_ratio: tuple[float, float]  # min, max over the scenarios of its torque-rate RMS / the baseline's
    fell_back_max: float  # the largest fraction of runs (over the scenarios) in which the supervisor fell back


@dataclass(frozen=True)
class AgainstBaseline:
    baseline: str
    big_fraction: float
    scenarios: tuple[str, ...]
    items: tuple[VsBaseline, ...]
    tallies: tuple[ControllerTally, ...]

    def verdicts(self, kind: str) -> tuple[VsBaseline, ...]:
        return tuple(i for i in self.items if i.verdict == kind)

    def item(self, scen: str, ctrl: str) -> VsBaseline:
        return next(i for i in self.items if i.scenario == scen and i.controller == ctrl)


def against_baseline(res: StudyResult, *, baseline: str = "lqg_kf", big_fraction: float = 0.05) -> AgainstBaseline:
    """Where each adaptive controller pays against ``baseline``: verdicts, tallies, gentleness, fallbacks.

    Parameters
    ----------
    res : StudyResult
    baseline : str, optional
        The fixed controller compared against (one of the study's).
    big_fraction : float, optional
        A pay counts as big when the error falls by this fraction of the baseline's mean error or more.

    Returns
    -------
    AgainstBaseline
    """
    scen = tuple(dict.fromkeys(c.scenario for c in res.cells))
    ctrls = [c for c in ADAPTIVE if c in res.config.controllers]
    items = tuple(VsBaseline(scenario=p.scenario, controller=p.controller, verdict=p.verdict,
                             diff_mm_mean=p.diff_mm_mean, diff_ci95=p.diff_ci95,
                             relative=p.diff_mm_mean / res.cell(p.scenario, baseline).rms_error_mm_mean,
                             fell_back_fraction=res.cell(p.scenario, p.controller).fell_back_fraction)
                  for p in res.paired if p.baseline == baseline)
    tallies = []
    for c in ctrls:
        mine = [i for i in items if i.controller == c]
        v = [i.verdict for i in mine]
        ratios = [res.cell(s, c).torque_rate_rms_mean / res.cell(s, baseline).torque_rate_rms_mean for s in scen]
        tallies.append(ControllerTally(
            controller=c, n=len(v), pays=v.count("pays"), hurts=v.count("hurts"), no_difference=v.count("no difference"),
            pays_big=tuple(i.scenario for i in mine if i.verdict == "pays" and -i.relative >= big_fraction),
            torque_rate_ratio=(min(ratios), max(ratios)),
            fell_back_max=max(res.cell(s, c).fell_back_fraction for s in scen)))
    return AgainstBaseline(baseline=baseline, big_fraction=big_fraction, scenarios=scen, items=items,
                           tallies=tuple(tallies))


@dataclass(frozen=True)
class Course:
    """One controller's run: tracking error, torque, first fallback (NaN if none), adapted gains over time."""

    controller: str
    error_mm: np.ndarray
    torque_nm: np.ndarray
    fallback_s: float
    gains: tuple[tuple[str, np.ndarray], ...]  # (label, gain relative to its design value), over the recorded steps


@dataclass(frozen=True)
class TimeCourse:
    scenario: str
    seed: int
    design_spring_n_per_m: float
    plant_spring_n_per_m: float
    t: np.ndarray
    courses: tuple[Course, ...]


_GAIN_LABELS = {"lqg_mit": ("input gain K_b",),
                "lqg_lyapunov": ("feedforward θ_r", "feedback θ_x1 (angle)", "feedback θ_x2 (velocity)")}


def _gains(name: str, ctrl, b0_design: float) -> tuple[tuple[str, np.ndarray], ...]:
    prim = getattr(ctrl, "primary", None)
    hist = prim.history() if prim is not None and hasattr(prim, "history") else np.zeros((0, 1, 1))
    if not hist.size:
        return ()
    if name in _GAIN_LABELS:
        return tuple((lab, hist[:, 0, i]) for i, lab in enumerate(_GAIN_LABELS[name]))
    if name == "self_tuning_lqg":
        return (("b0 / design b0", hist[:, 0, 1] / b0_design),)
    return ()


def time_course(res: StudyResult, *, scenario_name: str = "spring_change",
                controllers: Sequence[str] = ("lqg_kf", *ADAPTIVE)) -> TimeCourse:
    """Re-run ``controllers`` (the study's hyperparameters) on one scenario's first evaluation seed, kept in full.

    Parameters
    ----------
    res : StudyResult
    scenario_name : str, optional
    controllers : sequence of str, optional
        Those not in the study are skipped.

    Returns
    -------
    TimeCourse
    """
    cfg = res.config
    seed = cfg.evaluation_seeds[:1]
    plants, design_p = named_plants(scenario_name, seed, spread=cfg.plant_spread)
    b0 = reduce(design_p).sopdt().b0
    courses = []
    for name in (c for c in controllers if c in cfg.controllers):
        _, sim, c = run_group(name, plants, design_p, seed, duration_s=cfg.duration_s, window_s=cfg.window_s,
                              hyper=res.hyperparameters.get(name), keep=True)
        falls = [e.time_s for e in getattr(c, "log", []) if e.reason.startswith("fallback")]
        courses.append(Course(controller=name, error_mm=1e3 * (sim.output("lvdt", measured=False)[0] - sim.r[0]),
                              torque_nm=sim.torque_nm[0], fallback_s=falls[0] if falls else math.nan,
                              gains=_gains(name, c, b0)))
    t = np.arange(int(round(cfg.duration_s / DT_S))) * DT_S
    return TimeCourse(scenario=scenario_name, seed=seed[0], design_spring_n_per_m=design_p.spring_stiffness_n_per_m,
                      plant_spring_n_per_m=plants[0].spring_stiffness_n_per_m, t=t, courses=tuple(courses))


# --- the report's tables (DataFrames; the script only renders them) ------------------------------------------

def _ci(lo_hi, fmt: str = ".3g") -> str:
    return f"[{lo_hi[0]:{fmt}}, {lo_hi[1]:{fmt}}]"


@dataclass(frozen=True, eq=False)
class StudyTables:
    """The ``adaptive-vs-lqg`` report's tables: the tuning candidates (None without tuning), the cells
    (mean and interval per scenario and controller, intervals as ``[lo, hi]`` text), the paired
    differences against each fixed baseline."""

    tuning: pd.DataFrame | None
    cells: pd.DataFrame
    paired: pd.DataFrame


def study_tables(res: StudyResult, *, level: float) -> StudyTables:
    """The tuning, per-cell and paired-difference tables of a study.

    Parameters
    ----------
    res : StudyResult
    level : float
        The intervals' confidence level (for the column names; :attr:`ProtocolFacts.level`).

    Returns
    -------
    StudyTables
    """
    pct = f"{100 * level:g} %"
    tuning = None if not res.tuning else pd.DataFrame([
        {"controller": r["controller"],
         "γ": str(tuple(r["gamma"])) if isinstance(r["gamma"], (tuple, list)) else r["gamma"],
         "σ (1/s)": r["sigma"], "score": r["score"], "fell back": r["fell_back_fraction"], "runs": r["n_runs"]}
        for r in res.tuning.table])
    cells = pd.DataFrame([{"scenario": c.scenario, "controller": c.controller, "n": c.n,
                           "RMS error (mm)": c.rms_error_mm_mean, f"{pct} CI (mm)": _ci(c.rms_error_mm_ci95),
                           "peak torque max (N·m)": c.peak_torque_nm_max,
                           "torque rate RMS (N·m/s)": c.torque_rate_rms_mean, f"{pct} CI": _ci(c.torque_rate_rms_ci95),
                           "LQR cost": c.lqr_cost_mean, f"LQR {pct} CI": _ci(c.lqr_cost_ci95),
                           "interventions": c.interventions_mean, "fell back": c.fell_back_fraction,
                           "stable": c.stable_fraction} for c in res.cells])
    paired = pd.DataFrame([{"scenario": p.scenario, "controller": p.controller, "baseline": p.baseline,
                            "Δ RMS error (mm)": p.diff_mm_mean, f"{pct} CI (mm)": _ci(p.diff_ci95),
                            "verdict": p.verdict} for p in res.paired])
    return StudyTables(tuning=tuning, cells=cells, paired=paired)


def verdict_table(vs: AgainstBaseline) -> pd.DataFrame:
    """One row per scenario, one column per adaptive controller: its verdict against the baseline.

    Parameters
    ----------
    vs : AgainstBaseline

    Returns
    -------
    pandas.DataFrame
    """
    ctrls = [t.controller for t in vs.tallies]
    return pd.DataFrame([{"scenario": s, **{c: vs.item(s, c).verdict for c in ctrls}} for s in vs.scenarios])


@dataclass(frozen=True)
class ErrorBars:
    """One controller's RMS error (mm) per scenario: mean and the interval's ends."""

    controller: str
    mean_mm: np.ndarray
    lo_mm: np.ndarray
    hi_mm: np.ndarray


def error_bars(res: StudyResult, scenarios: Sequence[str], controllers: Sequence[str]) -> tuple[ErrorBars, ...]:
    """Mean and interval of the RMS error of each controller on each scenario (in that order).

    Parameters
    ----------
    res : StudyResult
    scenarios, controllers : sequence of str

    Returns
    -------
    tuple of ErrorBars
    """
    out = []
    for ctl in controllers:
        cs = [res.cell(s, ctl) for s in scenarios]
        lo, hi = np.array([c.rms_error_mm_ci95 for c in cs]).T
        out.append(ErrorBars(controller=ctl, mean_mm=np.array([c.rms_error_mm_mean for c in cs]), lo_mm=lo, hi_mm=hi))
    return tuple(out)


def empirical_cdf(res: StudyResult, controller: str, *, scenario_name: str = "population") -> tuple[np.ndarray, np.ndarray]:
    """The sorted RMS errors (mm) of one controller's runs on one scenario and the fraction of runs ≤ each.

    Parameters
    ----------
    res : StudyResult
    controller : str
    scenario_name : str, optional

    Returns
    -------
    errors_mm, fraction : ndarray
    """
    e = np.sort(1e3 * res.runs[(scenario_name, controller)].rms_error_m)
    return e, np.arange(1, e.size + 1) / e.size
