"""What the ``online-estimation`` and ``online-noise`` reports state, computed from the results of their studies.

One function per section of the report, each returning a frozen result with the section's
table (a DataFrame) and the values its prose states: :func:`spring_facts`
(:func:`~.studies.spring_change`), :func:`scheme_facts` (:func:`~.studies.forgetting_schemes`),
:func:`operating_facts` (:func:`~.studies.operating_motion`), :func:`noise_sweep_facts`
(:func:`~.study.noise_sweep`), :func:`noisy_table` (:func:`~.study.noisy_tracking`),
:func:`emps_facts` (:func:`~.studies.emps_online`), :func:`physical_noise_facts`
(:func:`~.study.knee_physical_noise` and the EMPS record's iv run), :func:`bench_table` (the
benchmark's JSON); :func:`online_results` and :func:`noise_results` the two reports' ``results.json`` numbers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .studies import DELAY_TOL_S, EMPS_KEYS, EMPS_PUBLISHED, SETTLE_TOL

__all__ = ["SpringFacts", "spring_facts", "SchemeFacts", "scheme_facts", "OperatingFacts", "operating_facts",
           "NoiseSweepFacts", "noise_sweep_facts", "noisy_table", "EmpsFacts", "emps_facts", "PhysicalNoiseFacts",
           "physical_noise_facts", "bench_table", "online_results", "noise_results"]


def _frame(rows: Sequence[Mapping]) -> pd.DataFrame:
    """Rows as a DataFrame with the first row's columns (a key a later row lacks is blank, as in a report table)."""
    cols = list(rows[0]) if rows else []
    return pd.DataFrame([{c: r.get(c, "") for c in cols} for r in rows], columns=cols)


# --------------------------------------------------------------------------- the spring change


@dataclass(frozen=True, eq=False)
class SpringFacts:
    """The spring change's table (truth, batch and online before and after, per quantity) and claims:
    online against batch after the change (a0, b0 relative; delay in s), the batch a1's excess over the
    viscous truth (relative; friction lumped into damping), and the batch delay after the change
    above the drive's (s; the cable mode)."""

    table: pd.DataFrame
    a0_vs_batch: float
    b0_vs_batch: float
    delay_vs_batch_s: float
    batch_a1_bias: float
    cable_delay_s: float


def spring_facts(sc) -> SpringFacts:
    """The spring-change section's table and claims.

    Parameters
    ----------
    sc : SpringChange
        :func:`~workbench.online.studies.spring_change`'s result.

    Returns
    -------
    SpringFacts
    """
    s = sc.summary
    drive_delay_s = s["true"]["delay_s"]
    rows = []
    for key, label, unit in (("b0", "b0", ""), ("a1", "a1", "1/s"), ("a0", "a0", "1/s²"),
                             ("stiffness", "stiffness k", "N·m/rad"), ("delay", "delay", "ms")):
        scale, k = (1e3, "delay_{}_s") if key == "delay" else (1.0, key + "_{}")
        tb, ta = (drive_delay_s,) * 2 if key == "delay" else (s["true"][f"{key}_before"], s["true"][f"{key}_after"])
        rows.append({"quantity": f"{label} ({unit})" if unit else label, "true before": scale * tb,
                     "batch before": scale * s["batch"][k.format("before")], "online before": scale * s[k.format("before")],
                     "true after": scale * ta, "batch after": scale * s["batch"][k.format("after")],
                     "online after": scale * s[k.format("after")]})
    return SpringFacts(table=_frame(rows), a0_vs_batch=s["a0_after"] / sc.batch_after.a0 - 1,
                       b0_vs_batch=s["b0_after"] / sc.batch_after.b0 - 1,
                       delay_vs_batch_s=s["delay_after_s"] - sc.batch_after.delay_s,
                       batch_a1_bias=sc.batch_after.a1 / sc.true_after.a1 - 1,
                       cable_delay_s=sc.batch_after.delay_s - drive_delay_s)


@dataclass(frozen=True, eq=False)
class SchemeFacts:
    """The forgetting schemes' table; the slowest convergence with the restart (s) and each scheme's
    relative a0 scatter at the end (with the restart)."""

    table: pd.DataFrame
    slowest_with_restart_s: float
    scatter_with_restart: dict[str, float]


def scheme_facts(runs) -> SchemeFacts:
    """The forgetting-scheme section's table and claims.

    Parameters
    ----------
    runs : sequence of SchemeRun
        :func:`~workbench.online.studies.forgetting_schemes`'s result.

    Returns
    -------
    SchemeFacts
    """
    rows = [{"scheme": r.scheme, "restart at detected change": r.restart,
             "convergence after the change (s)": r.convergence_s, "a0 at the end (1/s²)": r.a0_end,
             f"a0 scatter, last {r.last_s:g} s (%)": 100 * r.a0_scatter, "delay at the end (ms)": 1e3 * r.delay_end_s}
            for r in runs]
    return SchemeFacts(table=_frame(rows), slowest_with_restart_s=max(r.convergence_s for r in runs if r.restart),
                       scatter_with_restart={r.scheme: r.a0_scatter for r in runs if r.restart})


@dataclass(frozen=True)
class OperatingFacts:
    """The operating motion's claims: the dithered run's a0 after the change against the batch
    (relative) and how many estimates the pure sine motion gave (finite a0 rows)."""

    a0_vs_batch: float
    n_pure_estimates: int


def operating_facts(op) -> OperatingFacts:
    """The operating-motion section's claims.

    Parameters
    ----------
    op : OperatingMotion
        :func:`~workbench.online.studies.operating_motion`'s result.

    Returns
    -------
    OperatingFacts
    """
    od = op.summary["with_dither"]
    return OperatingFacts(a0_vs_batch=od["a0_after"] / od["batch_a0_after"] - 1,
                          n_pure_estimates=int(np.count_nonzero(np.isfinite(op.pure.estimates["a0"].to_numpy(dtype=float)))))


# --------------------------------------------------------------------------- output noise


@dataclass(frozen=True, eq=False)
class NoiseSweepFacts:
    """The noise sweep's table and claims. ``iv_*``: over iv's points, the largest scatter / CRB (over
    b0, a1, a0, delay), the largest |bias| / scatter (b0, a1, a0), the largest |noise estimate / truth − 1|,
    its bias at the lowest noise (relative, a1 and b0); ``noise_range``: the lowest and highest noise
    fraction; ``frozen_fractions``: the noise levels at which ``rls + its monitor`` never updated;
    ``rls_a1_bias_over_scatter``: the range of rls's |a1 bias| / scatter; ``rls_worst_a1_bias``: its largest
    |a1 bias| (relative) and the noise fraction it occurs at."""

    table: pd.DataFrame
    iv_scatter_over_crb_max: float
    iv_bias_over_scatter_max: float
    iv_noise_estimate_error_max: float
    iv_bias_at_lowest_noise: dict[str, float]
    noise_range: tuple[float, float]
    frozen_fractions: tuple[float, ...]
    rls_a1_bias_over_scatter: tuple[float, float]
    rls_worst_a1_bias: tuple[float, float]


def _noise_rows(sweep) -> list[dict]:
    rows = []
    for p in sweep.points:
        row = {"estimator": p.estimator, "noise (% of std y)": 100 * p.noise_fraction,
               "noise (µm)": 1e6 * p.noise_std, "updated (%)": 100 * p.updated_fraction}
        for k in ("a1", "a0", "b0"):
            row.update({f"{k} bias (%)": 100 * p.bias[k], f"{k} scatter (%)": 100 * p.scatter[k],
                        f"{k} CRB (%)": 100 * p.crb[k]})
        row.update({"delay bias (samples)": p.bias["delay_s"], "delay scatter (samples)": p.scatter["delay_s"],
                    "delay CRB (samples)": p.crb["delay_s"]})
        if p.coverage:
            row.update({"95 % interval coverage a1": p.coverage["a1"], "noise estimate / truth": p.noise_ratio})
        rows.append(row)
    return rows


def noise_sweep_facts(sweep) -> NoiseSweepFacts:
    """The output-noise section's table and claims.

    Parameters
    ----------
    sweep : NoiseSweep
        :func:`~workbench.online.study.noise_sweep`'s result, with the ``iv``, ``rls`` and
        ``rls + its monitor`` variants.

    Returns
    -------
    NoiseSweepFacts
    """
    iv, rls = sweep.of("iv"), sweep.of("rls")
    top = max(rls, key=lambda p: abs(p.bias["a1"]))
    z = [abs(p.bias["a1"]) / p.scatter["a1"] for p in rls]
    return NoiseSweepFacts(
        table=_frame(_noise_rows(sweep)),
        iv_scatter_over_crb_max=max(p.scatter[k] / p.crb[k] for p in iv for k in ("b0", "a1", "a0", "delay_s")),
        iv_bias_over_scatter_max=max(abs(p.bias[k]) / p.scatter[k] for p in iv for k in ("b0", "a1", "a0")),
        iv_noise_estimate_error_max=max(abs(p.noise_ratio - 1) for p in iv),
        iv_bias_at_lowest_noise={k: iv[0].bias[k] for k in ("a1", "b0")},
        noise_range=(iv[0].noise_fraction, iv[-1].noise_fraction),
        frozen_fractions=tuple(p.noise_fraction for p in sweep.of("rls + its monitor") if p.updated_fraction == 0),
        rls_a1_bias_over_scatter=(min(z), max(z)), rls_worst_a1_bias=(abs(top.bias["a1"]), top.noise_fraction))


def noisy_table(noisy) -> pd.DataFrame:
    """The noisy spring change's table: per estimator variant, the updated share, settling times, the
    largest errors after settling and the detected changes.

    Parameters
    ----------
    noisy : NoisyTracking
        :func:`~workbench.online.study.noisy_tracking`'s result.

    Returns
    -------
    pandas.DataFrame
    """
    rows = []
    for name, tr in noisy.runs.items():
        c, w = noisy.convergence_s[name], noisy.max_error_after[name]
        rows.append({"estimator": name, "updated (%)": 100 * tr.excited_fraction,
                     "a0 settles (s)": c["a0"], "a1 settles (s)": c["a1"], "delay settles (s)": c["delay_s"],
                     f"max a0 error after {noisy.settle_s:g} s (%)": 100 * w["a0"],
                     f"max a1 error after {noisy.settle_s:g} s (%)": 100 * w["a1"],
                     f"max delay error after {noisy.settle_s:g} s (ms)": 1e3 * w["delay_s"],
                     "detected changes (s)": ", ".join(f"{t:.2f}" for t in tr.change_times_s) or "none"})
    return _frame(rows)


# --------------------------------------------------------------------------- recursive inverse dynamics


@dataclass(frozen=True, eq=False)
class EmpsFacts:
    """The EMPS record online: the table (online, batch, published per parameter) and the last time an
    estimate of mass, damping or Coulomb friction is further than ``span`` (relative) from the batch
    value (s; None: never)."""

    table: pd.DataFrame
    span: float
    last_outside_s: float | None


def emps_facts(em, *, span: float = 0.3) -> EmpsFacts:
    """The EMPS section's table and claims.

    Parameters
    ----------
    em : EmpsOnline
        :func:`~workbench.online.studies.emps_online`'s result.
    span : float, optional
        The relative distance from the batch value the figure shows.

    Returns
    -------
    EmpsFacts
    """
    s, b, ee = em.summary, em.batch, em.tracking.estimates
    table = _frame([{"parameter": f"{k} ({u})", "online (end of record)": s[k], "batch IDIM-LS": getattr(b, k),
                     "published IDIM-LS": EMPS_PUBLISHED[k], "online − batch (%)": s["difference_from_batch_percent"][k]}
                    for k, u in (("mass", "kg"), ("damping", "N·s/m"), ("coulomb", "N"), ("offset", "N"))])
    outside = np.zeros(len(ee), dtype=bool)
    for k in ("mass", "damping", "coulomb"):
        outside |= np.abs(ee[k].to_numpy(dtype=float) / getattr(b, k) - 1.0) > span
    return EmpsFacts(table=table, span=float(span),
                     last_outside_s=float(ee["time"].to_numpy()[outside].max()) if outside.any() else None)


@dataclass(frozen=True, eq=False)
class PhysicalNoiseFacts:
    """Position noise and the recursive inverse dynamics: the knee sweep's table and the EMPS record's
    (rls and iv against the published IDIM-LS), and the claims. ``iv_noise_range``: iv's lowest nonzero and
    the sweep's highest noise fraction; ``iv_worst_shift``: the largest change of iv's M or K bias from the
    noise-free point (relative); ``iv_noise_free_coulomb_bias``; ``rls_bias_at``: rls's M and K bias at
    ``noise_fraction``; ``top_coulomb_scatter``: the smallest Fc scatter at the highest noise;
    ``rls_mostly_frozen``: the noise levels where rls updated on less than half the samples;
    ``emps_worst_percent``: the largest |difference| (%) of rls or iv from the published M, Fv, Fc."""

    table: pd.DataFrame
    emps_table: pd.DataFrame
    noise_fraction: float
    iv_noise_range: tuple[float, float]
    iv_worst_shift: float
    iv_noise_free_coulomb_bias: float
    rls_bias_at: dict[str, float]
    top_coulomb_scatter: float
    rls_mostly_frozen: tuple[float, ...]
    emps_worst_percent: float


def physical_noise_facts(kp, em, *, noise_fraction: float) -> PhysicalNoiseFacts:
    """The position-noise section's tables and claims.

    Parameters
    ----------
    kp : KneePhysicalNoise
        :func:`~workbench.online.study.knee_physical_noise`'s result (iv and rls, one point at noise 0).
    em : EmpsOnline
        :func:`~workbench.online.studies.emps_online`'s result (its rls summary and iv values).
    noise_fraction : float
        The noise level whose rls biases the prose states (one of the sweep's).

    Returns
    -------
    PhysicalNoiseFacts
    """
    pts = kp.points
    rows = []
    for p in pts:
        row = {"estimator": p.estimator, "noise (% of std q)": 100 * p.noise_fraction,
               "updated (%)": 100 * p.updated_fraction}
        for k, lab in (("mass", "M"), ("damping", "Fv"), ("coulomb", "Fc"), ("stiffness", "K")):
            row[f"{lab} bias (%)"] = 100 * p.bias[k]
            row[f"{lab} scatter (%)"] = 100 * p.scatter[k]
        rows.append(row)
    iv = [p for p in pts if p.estimator == "iv" and p.noise_fraction > 0]
    rls = [p for p in pts if p.estimator == "rls" and p.noise_fraction > 0]
    at = next(p for p in rls if p.noise_fraction == noise_fraction)
    top = max(p.noise_fraction for p in pts)
    rls_e, iv_e = em.summary, em.iv
    emps = [{"EMPS parameter": k, "published IDIM-LS": EMPS_PUBLISHED[k], "rls": rls_e[k],
             "rls − published (%)": 100 * (rls_e[k] / EMPS_PUBLISHED[k] - 1), "iv": iv_e[k],
             "iv − published (%)": 100 * (iv_e[k] / EMPS_PUBLISHED[k] - 1)} for k in EMPS_KEYS]
    return PhysicalNoiseFacts(
        table=_frame(rows), emps_table=_frame(emps), noise_fraction=float(noise_fraction),
        iv_noise_range=(min(p.noise_fraction for p in iv), top),
        iv_worst_shift=max(abs(p.bias[k] - pts[0].bias[k]) for p in iv for k in ("mass", "stiffness")),
        iv_noise_free_coulomb_bias=next(p for p in pts if p.estimator == "iv" and p.noise_fraction == 0).bias["coulomb"],
        rls_bias_at={k: at.bias[k] for k in ("mass", "stiffness")},
        top_coulomb_scatter=min(p.scatter["coulomb"] for p in pts if p.noise_fraction == top),
        rls_mostly_frozen=tuple(p.noise_fraction for p in rls if p.updated_fraction < 0.5),
        emps_worst_percent=max(max(abs(r["rls − published (%)"]), abs(r["iv − published (%)"])) for r in emps[:3]))


# --------------------------------------------------------------------------- cost and results


def bench_table(bench: Mapping) -> pd.DataFrame:
    """The bank-update timings of ``benchmarks/bench_online.py``'s JSON as a table (one row per update).

    Parameters
    ----------
    bench : mapping
        The benchmark's JSON (its ``bank_update`` entries).

    Returns
    -------
    pandas.DataFrame
    """
    return _frame([{"update of one sample": k, "median (µs)": v["median_us_per_sample"],
                    "99th percentile (µs)": v["p99_us_per_sample"], "margin vs sample period": v["realtime_margin"],
                    "× workbench bank": v["ratio_to_workbench_exponential"]}
                   for k, v in bench.get("bank_update", {}).items()])


def online_results(*, sc, schemes, wu, op, dl, em) -> dict:
    """The numbers the ``online-estimation`` report states, for its ``results.json``.

    Parameters
    ----------
    sc, schemes, wu, op, dl : the results of :mod:`workbench.online.studies`
        :func:`~.studies.spring_change`, :func:`~.studies.forgetting_schemes`, :func:`~.studies.windup`,
        :func:`~.studies.operating_motion`, :func:`~.studies.delay_step`.
    em : EmpsOnline
        :func:`~.studies.emps_online`.

    Returns
    -------
    dict
    """
    return {
        "spring_change": sc.summary, "delay_step": dl.summary, "emps": em.summary, "operating_motion": op.summary,
        "schemes": scheme_facts(schemes).table.to_dict(orient="records"),
        "windup_trace_growth": wu.trace_growth, "windup_frozen_at_s": wu.traces["exponential + monitor freeze"].frozen_at_s,
        "settle_tolerance": SETTLE_TOL, "delay_tolerance_s": DELAY_TOL_S}


def noise_results(*, sweep, noisy, kp, em) -> dict:
    """The numbers the ``online-noise`` report states, for its ``results.json``.

    Parameters
    ----------
    sweep, noisy, kp : the results of :mod:`workbench.online.study`
        :func:`~.study.noise_sweep`, :func:`~.study.noisy_tracking`, :func:`~.study.knee_physical_noise`.
    em : EmpsOnline
        :func:`~.studies.emps_online`: the EMPS record's rls and iv final values (its table in the
        position-noise section).

    Returns
    -------
    dict
    """
    return {
        "noise_sweep": [dataclasses.asdict(p) for p in sweep.points],
        "physical_noise_sweep": {"reference": kp.reference, "points": [dataclasses.asdict(p) for p in kp.points],
                                 "emps_rls": {k: em.summary[k] for k in EMPS_KEYS}, "emps_iv": em.iv,
                                 "emps_published": dict(EMPS_PUBLISHED)},
        "noisy_spring_change": {"noise_fraction": noisy.noise_fraction, "noise_std_m": noisy.noise_std,
                                "convergence_s": noisy.convergence_s, "max_error_after_settling": noisy.max_error_after,
                                "excited_fraction": {k: v.excited_fraction for k, v in noisy.runs.items()},
                                "detected_change_times_s": {k: list(v.change_times_s) for k, v in noisy.runs.items()},
                                "output_noise_std_estimate_m": noisy.runs["iv"].output_noise_std}}
