"""Running an online estimator over a record "as if online", with change detection.

:func:`run_online` feeds an estimator one sample at a time, exactly as the rig's
1 kHz loop would, and keeps its estimate every ``every`` samples in a DataFrame;
:func:`track` does it for a :class:`~workbench.data.Record` with the model and
mapping chosen as in ``workbench identify`` (what ``workbench track`` prints).

**Change detection** (:class:`CusumDetector`): Page's CUSUM (Basseville & Nikiforov,
*Detection of Abrupt Changes*, 1993, sec. 2.2) on the error the estimator's ``update()``
returns: the rls's a-priori prediction error, the iv's output error of its auxiliary
model (the simulated output of the current model; at several percent of output noise
the equation error is mostly the noise through A(q) and a change hardly shows in it).
When the plant changes, the error of the model fitted so far grows at once,
well before the estimates move. The errors are grouped in blocks (20 ms), and the
test statistic is the block's log mean square against a reference level σ0²:
``z = ln(mean e² / σ0²) − ν`` with drift ``ν = ½ ln κ`` (κ: the smallest variance
ratio worth detecting), ``g = max(0, g + z)``, alarm when ``g > h``. The defaults
(κ = 30, h = 10) are set for changes that matter to a controller (the prediction error's
RMS up some five times), and were chosen on records without a change: neither built-in
knee dataset nor either EMPS record (whose errors swell at every stop and reversal, where
Coulomb's law is poorest) raises an alarm, while the simulated spring change and delay step
are found within 60 ms (``online-estimation`` report). Logs
of block means are used rather than the per-sample Gaussian likelihood ratio because
the errors of a prefiltered regression are correlated over several samples; the log
makes the statistic symmetric enough that one threshold serves for small and large
changes. The change time reported is the CUSUM's own estimate of the onset: the end
of the last block at which g was zero before the alarm. σ0² follows the error in
the logarithm over ``reference_s`` while there is no evidence of a change (g = 0); after
an alarm it is re-learned from the new error level over ``holdoff_s``, during which no
alarm is raised. With ``restart_on_change`` the estimator's covariance is restarted
at the alarm (:meth:`~workbench.online.sopdt.OnlineSopdt.restart`), so data from
before the change stop biasing the new estimate at once instead of over a few
memories of the forgetting.

**Estimator, noise, intervals.** ``track`` runs the SOPDT and the physical model by
recursive instrumental variables (``estimator="iv"``: :class:`~workbench.online.sopdt.OnlineSopdt`,
:class:`~workbench.online.physical.OnlinePhysical`'s IDIM-IV) unless told ``rls``; for
sopdt with iv every row also carries the 95 % half-widths ``<key>_ci95``
(:meth:`~workbench.online.sopdt.OnlineSopdt.intervals`) and the diagnostics the online
output-noise estimate ``noise_std``.

**What** :func:`track` **assumes, from the record's start.** sopdt: the scales of u and
y (:func:`~workbench.online.sopdt.start_scales`: band-passed RMS over the first
:data:`~workbench.online.sopdt.START_WINDOW_S` s, and a nominal b0 from them), so that
the estimates do not depend on the record's units. physical: the input delay, given
(``input_delay_s``), from the sidecar (``meta.delay_s``) or, failing both, found by
:func:`~workbench.ident.identify.identify_physical`'s delay search on the same first
seconds (doubled until they separate the parameters, e.g. after a start at rest);
never a silent zero. :attr:`Tracking.scales`, :attr:`Tracking.input_delay_s`
and :attr:`Tracking.delay_source` say which.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..data import Record, make_record
from ..errors import FitError
from ..params import KneeParams
from .physical import OnlinePhysical
from .sopdt import (ESTIMATORS, NORMALISED_NOISE_STD, START_WINDOW_S, OnlineSopdt, StartScales, start_scales,
                    to_physical)

__all__ = ["CusumDetector", "Tracking", "run_online", "track", "MODELS", "DELAY_SOURCES", "convergence_time"]

MODELS = ("sopdt", "physical")
#: Where the physical model's input delay came from (:attr:`Tracking.delay_source`).
DELAY_SOURCES = ("given", "sidecar", "estimated")
#: Samples between updates of the progress bar (the loop's per-sample cost stays as it is).
PROGRESS_EVERY = 4096
#: Rows per second of the estimate table when not given (the issue asks for >= 100).
ROWS_PER_S = 100.0


class CusumDetector:
    """Page's CUSUM for an increase of the prediction-error level (see the module docstring).

    Parameters
    ----------
    dt_s : float
        Sample period (s).
    block_s : float
        Block length over which the mean square error is taken (s).
    variance_ratio : float
        κ > 1: the smallest increase of the error variance to detect (default 30).
    threshold : float
        h, in units of ln (a change of κ_true > κ is found after about
        h / (ln κ_true − ½ ln κ) blocks).
    reference_s : float
        Time constant of the reference level (s).
    holdoff_s : float
        After an alarm, no alarm for this long while the reference is re-learned (s).
    warmup_s : float
        No alarm during this time after the first error: the reference is learned first (s).
    """

    def __init__(self, *, dt_s: float, block_s: float = 0.02, variance_ratio: float = 30.0, threshold: float = 10.0,
                 reference_s: float = 2.0, holdoff_s: float = 1.0, warmup_s: float = 2.0):
        for name, v in (("dt_s", dt_s), ("block_s", block_s), ("threshold", threshold), ("reference_s", reference_s)):
            if isinstance(v, bool) or not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name, v in (("holdoff_s", holdoff_s), ("warmup_s", warmup_s)):
            if isinstance(v, bool) or not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(variance_ratio, (int, float, np.floating)) and variance_ratio > 1):
            raise ValueError(f"variance_ratio must be > 1, got {variance_ratio!r}")
        self.dt_s = float(dt_s)
        self.block = max(1, int(round(block_s / dt_s)))
        self.block_s = self.block * self.dt_s
        self.drift = 0.5 * math.log(variance_ratio)
        self.threshold = float(threshold)
        self._ref_gain = min(1.0, self.block_s / reference_s)
        self._relearn_gain = min(1.0, 3.0 * self.block_s / max(holdoff_s, self.block_s))
        self.holdoff_s, self.warmup_s = float(holdoff_s), float(warmup_s)
        self._k = 0
        self._sum = 0.0
        self._n = 0
        self._log_ref = math.nan
        self.statistic = 0.0
        self._onset = 0.0
        self._quiet_until = math.inf
        self.change_times_s: list[float] = []

    def update(self, e: float) -> float | None:
        """Add one prediction error (NaN: skipped); returns the estimated change time (s) at an alarm, else None."""
        self._k += 1
        if e == e:  # not NaN
            self._sum += e * e
            self._n += 1
        if self._k % self.block:
            return None
        t = self._k * self.dt_s
        if self._n == 0:
            return None
        ms = self._sum / self._n
        self._sum, self._n = 0.0, 0
        if not ms > 0:
            return None
        log_ms = math.log(ms)
        if self._log_ref != self._log_ref:  # first block with errors: the warm-up starts here
            self._log_ref = log_ms
            self._onset = t
            self._quiet_until = t + self.warmup_s
            return None
        if t < self._quiet_until:  # warm-up or hold-off: learn the level, no test
            gain = self._relearn_gain if self.change_times_s else self._ref_gain
            self._log_ref += gain * (log_ms - self._log_ref)
            self.statistic, self._onset = 0.0, t
            return None
        self.statistic = max(0.0, self.statistic + log_ms - self._log_ref - self.drift)
        if self.statistic == 0.0:
            self._onset = t
            self._log_ref += self._ref_gain * (log_ms - self._log_ref)
            return None
        if self.statistic > self.threshold:
            onset = self._onset
            self.change_times_s.append(onset)
            self.statistic = 0.0
            self._log_ref = log_ms
            self._quiet_until = t + self.holdoff_s
            return onset
        return None


@dataclass(frozen=True, eq=False)
class Tracking:
    """An estimator run over a record as if online.

    ``estimates``: one row per ``every`` samples, column ``time`` (s) and the estimate
    keys (sopdt: ``b0``, ``a1``, ``a0``, ``delay_s`` and, when mapped, ``mass``,
    ``damping``, ``stiffness``; physical: ``mass``, ``damping``, ``coulomb``,
    ``stiffness``, ``offset``). ``diagnostics``: ``time``, ``excited``,
    ``excitation_level``, ``frozen`` (the update was frozen at that sample),
    ``prediction_error_rms`` (over the samples since the previous row) and, for sopdt,
    ``candidate`` and ``delay_samples``. ``final``: the estimates after the last
    sample (same keys). ``change_times_s``: onsets of the detected changes.
    ``excited_fraction``: share of the samples that updated the estimator.
    ``microseconds_per_sample``: wall time of the run divided by the samples
    (estimator, read-outs and detector; machine dependent). :func:`track` only:
    ``scales`` (sopdt) the start scales the estimator normalised by; ``input_delay_s``
    and ``delay_source`` (physical; one of :data:`DELAY_SOURCES`) the delay used,
    ``delay_window_s`` the start-up window it was estimated on (``estimated`` only).
    ``warnings``: one line for each reason a result cannot be stood behind (physical: the
    estimated delay not determined by the start-up window, or at its search bound).
    ``estimator`` (``iv`` or ``rls``); sopdt iv only: ``output_noise_std`` the output
    noise estimated online at the end (white-equivalent, units of y), ``intervals``
    the final 95 % half-widths (``<key>_ci95``, also columns of ``estimates``, from
    :meth:`~workbench.online.sopdt.OnlineSopdt.intervals`) and the diagnostics column
    ``noise_std`` (the noise estimate at each row).
    """

    model: str
    estimates: pd.DataFrame
    diagnostics: pd.DataFrame
    final: Mapping[str, float]
    change_times_s: tuple[float, ...]
    excited_fraction: float
    dt_s: float
    every: int
    microseconds_per_sample: float
    scales: StartScales | None = None
    estimator: str | None = None
    output_noise_std: float | None = None
    intervals: Mapping[str, float] | None = None
    input_delay_s: float | None = None
    delay_source: str | None = None
    delay_window_s: float | None = None
    warnings: tuple[str, ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(c for c in self.estimates.columns if c != "time")


def run_online(estimator, u, y, *, dt_s: float, t0_s: float = 0.0, every: int = 10, model: str | None = None,
               mapping: Callable[[object], Mapping[str, float]] | None = None, detector: CusumDetector | None = None,
               restart_on_change: bool = True, keys: tuple[str, ...] | None = None,
               progress: bool = False) -> Tracking:
    """Feed ``estimator`` the samples ``(u[k], y[k])`` in order; keep its estimate every ``every`` samples.

    Parameters
    ----------
    estimator
        :class:`~workbench.online.sopdt.OnlineSopdt`, :class:`~workbench.online.physical.OnlinePhysical`
        or anything with ``update(u, y) -> error``, ``estimate()`` (with ``values()``,
        ``excited``, ``excitation_level``), ``frozen`` and ``restart()``.
    u, y : array_like
        Input and output samples (same length).
    dt_s, t0_s : float
        Sample period and time of the first sample (s).
    every : int
        Samples per row of the estimate table.
    model : {'sopdt', 'physical'} or None, optional
        The estimator's kind, recorded in the result (if None: inferred from ``estimator``, ``custom`` for others).
    mapping : callable, optional
        Extra columns from an estimate (e.g. mass, damping, stiffness); a failing
        mapping (non-physical estimate) gives NaN for that row.
    detector : CusumDetector, optional
        Change detector fed with the prediction errors; ``None``: no detection.
    restart_on_change : bool
        Restart the estimator's covariance at each alarm.
    keys : tuple of str, optional
        Which of the estimate's ``values()`` to keep (default all).
    progress : bool
        Draw a tqdm bar (samples) on stderr, updated every :data:`PROGRESS_EVERY` samples.
    """
    import time as _time

    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if u.size != y.size or u.size == 0:
        raise ValueError(f"u and y need the same, non-zero length, got {u.size} and {y.size}")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    n = u.size
    rows, diag = [], []
    mapped_keys: list[str] = []
    err_sum, err_n = 0.0, 0
    updated = 0
    ul, yl = u.tolist(), y.tolist()  # plain floats: no numpy scalar per sample
    update = estimator.update
    is_sopdt = isinstance(estimator, OnlineSopdt)
    with_iv = is_sopdt and estimator.estimator == "iv"

    def row(k: int) -> None:
        nonlocal err_sum, err_n
        est = estimator.estimate()
        vals = est.values()
        if keys is not None:
            vals = {kk: vals[kk] for kk in keys}
        if mapping is not None:
            try:
                extra = dict(mapping(est)) if est.n_updates else {}
            except (ValueError, FitError):
                extra = {}
            if not mapped_keys and extra:
                mapped_keys.extend(extra)
            vals.update({kk: extra.get(kk, math.nan) for kk in mapped_keys})
        if with_iv:
            ci = estimator.intervals(est) if est.n_updates else {}
            vals.update({f"{kk}_ci95": ci.get(kk, math.nan) for kk in ("b0", "a1", "a0", "delay_s")
                         if keys is None or kk in keys})
        t = t0_s + k * dt_s
        rows.append({"time": t, **vals})
        d = {"time": t, "excited": bool(est.excited), "excitation_level": float(est.excitation_level),
             "frozen": bool(estimator.frozen),
             "prediction_error_rms": math.sqrt(err_sum / err_n) if err_n else math.nan}
        if is_sopdt:
            d.update(candidate=est.candidate, delay_samples=est.delay_samples)
        if with_iv:
            d["noise_std"] = estimator.output_noise_std
        diag.append(d)
        err_sum, err_n = 0.0, 0

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="sample", unit_scale=True, desc="track", file=sys.stderr, leave=False)
    start = _time.perf_counter()
    try:
        # in chunks, so the bar costs one update per chunk and nothing per sample
        for k0 in range(0, n, PROGRESS_EVERY if bar is not None else max(n, 1)):
            k1 = min(n, k0 + (PROGRESS_EVERY if bar is not None else n))
            for k in range(k0, k1):
                e = update(ul[k], yl[k])
                if e == e:
                    err_sum += e * e
                    err_n += 1
                    if not estimator.frozen:
                        updated += 1
                if detector is not None:
                    # a frozen estimator's errors come from a model the data did not fit: not a reference
                    onset = detector.update(math.nan if estimator.frozen else e)
                    if onset is not None and restart_on_change:
                        estimator.restart()
                if k % every == every - 1 or k == n - 1:
                    row(k)
            if bar is not None:
                bar.update(k1 - k0)
    finally:
        if bar is not None:
            bar.close()
    elapsed = _time.perf_counter() - start
    estimates = pd.DataFrame(rows)
    if mapping is not None:  # rows before the first successful mapping lack the mapped columns
        for kk in mapped_keys:
            if kk not in estimates:
                estimates[kk] = math.nan
    final = {c: float(estimates[c].iloc[-1]) for c in estimates.columns if c != "time" and not c.endswith("_ci95")}
    extra = {}
    if is_sopdt:
        extra["estimator"] = estimator.estimator
    if with_iv:
        extra["output_noise_std"] = estimator.output_noise_std
        extra["intervals"] = types.MappingProxyType({c: float(estimates[c].iloc[-1]) for c in estimates.columns
                                                     if c.endswith("_ci95")})
    name = model or ("sopdt" if is_sopdt else "physical" if isinstance(estimator, OnlinePhysical) else "custom")
    return Tracking(
        model=name, estimates=estimates, diagnostics=pd.DataFrame(diag), final=types.MappingProxyType(final),
        change_times_s=tuple(t0_s + t for t in (detector.change_times_s if detector is not None else [])),
        excited_fraction=updated / n, dt_s=float(dt_s), every=int(every),
        microseconds_per_sample=1e6 * elapsed / n, **extra,
    )


def _prefilter_band(record: Record) -> tuple[float, float]:
    """The SOPDT prefilter band for a record: 1-60 Hz, widened to hold its excitation band, below Nyquist."""
    nyq = 0.5 * record.fs_hz
    lo, hi = 1.0, 60.0
    if record.band_hz:
        lo = min(lo, 0.5 * record.band_hz[0]) if record.band_hz[0] > 0 else lo
        hi = max(hi, 2.0 * record.band_hz[1])
    hi = min(hi, 0.8 * nyq)
    lo = min(lo, 0.1 * hi)
    return lo, hi


def _delay_window(record: Record, u: np.ndarray, window_s: float) -> Record:
    """The first ``window_s`` of ``record`` with input ``u`` (as given to the estimator), for the delay search."""
    n = min(record.n_samples, max(int(round(window_s / record.dt_s)), 32))
    return make_record(record.t[:n], {"u": u[:n], "y": np.asarray(record.y[:n], dtype=float)},
                       band_hz=record.band_hz, intersample=record.intersample, source=record.source)


def _physical_delay(record: Record, u: np.ndarray, *, input_delay_s: float | None, stiffness: bool,
                    window_s: float) -> tuple[float, str, float | None, tuple[str, ...]]:
    """The physical model's input delay, where it came from (``given``, ``sidecar``, ``estimated``), the window (s)
    and the delay search's warnings (the delay not determined, at its bound)."""
    if input_delay_s is not None:
        return float(input_delay_s), "given", None, ()
    side = record.meta.get("delay_s") if isinstance(record.meta, Mapping) else None
    if side is not None:
        if isinstance(side, bool) or not isinstance(side, (int, float)) or not (math.isfinite(side) and side >= 0):
            raise FitError(f"sidecar meta.delay_s must be a number >= 0 (s), got {side!r}", path=record.source)
        return float(side), "sidecar", None, ()
    from ..ident.identify import identify_physical

    # the batch estimator's own search over whole-sample shifts (scored by the simulation fit, which
    # position noise does not bias), on the start-up window; a start
    # that does not yet separate the parameters (the axis at rest) makes the wait longer: the
    # window doubles until the search can be made (at worst the whole record)
    w = float(window_s)
    while True:
        window = _delay_window(record, u, w)
        try:
            ident = identify_physical(window, stiffness=stiffness)
        except FitError as exc:
            if window.n_samples < record.n_samples:
                w *= 2.0
                continue
            raise FitError(f"cannot estimate the input delay ({exc.problem}); give it with input_delay_s",
                           path=record.source) from None
        warns = tuple(f"input delay search on the first {window.n_samples * window.dt_s:g} s: {w}; give it with input_delay_s"
                      for w in ident.values["delay_warnings"])
        return float(ident.values["delay_s"]), "estimated", window.n_samples * window.dt_s, warns


def track(record: Record, *, model: str = "sopdt", forgetting: float | None = None,
          stiffness_nm_per_rad: float | None = None, spring_n_per_m: float | None = None,
          input_gain_nm_per_a: float | None = None, no_stiffness: bool = False, input_delay_s: float | None = None,
          params: KneeParams | None = None, rows_per_s: float = ROWS_PER_S, detect_changes: bool = True,
          restart_on_change: bool = True, start_window_s: float = START_WINDOW_S, progress: bool = False,
          estimator: str | None = None, options: Mapping | None = None) -> Tracking:
    """Run the online estimator over ``record`` as if online (what ``workbench track`` does).

    Parameters
    ----------
    record : Record
        Input ``record.u``, output ``record.y``. sopdt: a zero-order-hold input, any
        units (the estimator normalises by the start's scales); physical: force or
        torque (or a current scaled by ``input_gain_nm_per_a``) → position.
    model : {"sopdt", "physical"}
    forgetting : float, optional
        The estimator's forgetting factor (default: the estimator's).
    stiffness_nm_per_rad, spring_n_per_m, input_gain_nm_per_a : float, optional
        sopdt: at most one, to map every row to mass (inertia, kg·m²), damping and
        stiffness (:func:`~workbench.online.sopdt.to_physical`; needs u in A and y
        in m). physical: only the input gain (scales the input).
    no_stiffness : bool
        physical: leave out the K q term.
    input_delay_s : float, optional
        physical: the known delay from input to motion (s; 0 is a known zero delay).
        None: the sidecar's ``meta.delay_s``, else estimated on the start-up window by
        :func:`~workbench.ident.identify.identify_physical` (the window doubled until it
        determines the model; :attr:`Tracking.delay_window_s`). sopdt: not allowed (it
        estimates the delay).
    rows_per_s : float
        Rows of the estimate table per second of record (at least one per sample
        period; default 100).
    detect_changes, restart_on_change : bool
        Run the CUSUM detector; restart the estimator at each detected change.
    start_window_s : float
        The start-up window (s): sopdt scales, physical delay search.
    estimator : {"iv", "rls"}, optional
        sopdt: the recursive instrumental variables (default: unbiased under output
        noise, with the noise level and intervals) or the equation-error RLS
        (:class:`~workbench.online.sopdt.OnlineSopdt`'s ``estimator``). physical: the
        IDIM-IV (default: instruments from an auxiliary model simulated on the measured
        force, unbiased under position noise) or the equation-error RLS
        (:class:`OnlinePhysical`'s ``estimator``).
    progress : bool
        A tqdm bar on stderr over the samples (:func:`run_online`).
    options : Mapping, optional
        Further keyword options of the estimator (:class:`OnlineSopdt`,
        :class:`OnlinePhysical`); for sopdt, ``u_scale``, ``y_scale``, ``nominal`` and
        ``noise_std`` given here replace the ones from the start's scales.

    Raises
    ------
    FitError
        Options that do not apply to the model, a non-ZOH record for sopdt, a start
        without signal, or estimator options it rejects.

    Examples
    --------
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.online.track import track
    >>> tr = track(multisine_record(retuned_build(), n_periods=4, seed=0))
    >>> f = tr.final
    >>> round(f["b0"], 2), round(f["a1"], 1), round(f["a0"]), round(f["delay_s"] * 1e3, 1)
    (5.96, 70.9, 4086, 7.2)
    >>> tr.change_times_s, tr.warnings
    ((), ())
    """
    if model not in MODELS:
        raise FitError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    if estimator is not None and estimator not in ESTIMATORS:
        raise FitError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {estimator!r}")
    given = [k for k, v in (("stiffness_nm_per_rad", stiffness_nm_per_rad), ("spring_n_per_m", spring_n_per_m),
                            ("input_gain_nm_per_a", input_gain_nm_per_a)) if v is not None]
    if len(given) > 1:
        raise FitError(f"give at most one of stiffness_nm_per_rad, spring_n_per_m and input_gain_nm_per_a (got {', '.join(given)})")
    if not (isinstance(rows_per_s, (int, float)) and math.isfinite(rows_per_s) and rows_per_s > 0):
        raise ValueError(f"rows_per_s must be > 0, got {rows_per_s!r}")
    if input_delay_s is not None and not (isinstance(input_delay_s, (int, float, np.floating))
                                          and not isinstance(input_delay_s, bool)
                                          and math.isfinite(input_delay_s) and input_delay_s >= 0):
        raise FitError(f"the input delay must be a finite number >= 0 (s), got {input_delay_s!r}")
    dt = record.dt_s
    every = max(1, int(math.floor(record.fs_hz / rows_per_s)))
    opts = dict(options or {})
    if forgetting is not None:
        opts["forgetting"] = forgetting
    u = np.asarray(record.u, dtype=float)
    y = np.asarray(record.y, dtype=float)
    extra = {}
    try:
        if model == "sopdt":
            if no_stiffness:
                raise FitError("no_stiffness applies to the physical model only")
            if input_delay_s is not None:
                raise FitError("input_delay_s applies to the physical model; the sopdt model estimates the delay")
            if record.intersample != "zoh":
                raise FitError(f"the online SOPDT estimator assumes a zero-order-hold input (the rig's DAC); this "
                               f"record's intersample behaviour is '{record.intersample}'", path=record.source)
            opts.setdefault("band_hz", _prefilter_band(record))
            scales = start_scales(u, y, dt_s=dt, band_hz=opts["band_hz"], window_s=start_window_s,
                                  **({"nominal": opts["nominal"]} if "nominal" in opts else {}))
            opts.setdefault("u_scale", scales.u_rms)
            opts.setdefault("y_scale", scales.y_rms)
            opts.setdefault("nominal", scales.nominal())
            opts.setdefault("noise_std", NORMALISED_NOISE_STD)
            opts.setdefault("estimator", "iv" if estimator is None else estimator)
            extra["scales"] = scales
            estimator = OnlineSopdt(dt_s=dt, **opts)
            mapping = None
            if given:
                def mapping(est):
                    phys = to_physical(est, stiffness_nm_per_rad=stiffness_nm_per_rad, spring_n_per_m=spring_n_per_m,
                                       input_gain_nm_per_a=input_gain_nm_per_a, params=params)
                    return {"mass": phys.inertia_kgm2, "damping": phys.damping_nms_per_rad,
                            "stiffness": phys.stiffness_nm_per_rad}
            keys = ("b0", "a1", "a0", "delay_s")
        else:
            if stiffness_nm_per_rad is not None or spring_n_per_m is not None:
                raise FitError("stiffness_nm_per_rad/spring_n_per_m fix the stiffness of the SOPDT mapping; the physical model "
                               "estimates it (use no_stiffness to leave it out)")
            if input_gain_nm_per_a is not None:
                u = u * float(input_gain_nm_per_a)
            if record.band_hz and "cutoff_hz" not in opts:
                opts["cutoff_hz"] = min(2.0 * record.band_hz[1], 0.4 * record.fs_hz)
            delay, source, window, delay_warns = _physical_delay(record, u, input_delay_s=input_delay_s,
                                                                 stiffness=not no_stiffness, window_s=start_window_s)
            extra.update(input_delay_s=delay, delay_source=source, delay_window_s=window, warnings=delay_warns)
            opts.setdefault("estimator", "iv" if estimator is None else estimator)
            extra["estimator"] = opts["estimator"]
            estimator = OnlinePhysical(dt_s=dt, stiffness=not no_stiffness, input_delay_s=delay, **opts)
            mapping = None
            keys = ("mass", "damping", "coulomb") + (() if no_stiffness else ("stiffness",)) + ("offset",)
    except (TypeError, ValueError) as exc:
        raise FitError(str(exc), path=record.source) from None
    detector = CusumDetector(dt_s=dt) if detect_changes else None
    tr = run_online(estimator, u, y, dt_s=dt, t0_s=float(record.t[0]), every=every, model=model, mapping=mapping,
                    detector=detector, restart_on_change=restart_on_change, keys=keys, progress=progress)
    return dataclasses.replace(tr, **extra)


def convergence_time(t, x, *, after_s: float, target: float, tolerance: float) -> float:
    """Time from ``after_s`` until ``x`` enters ``target ± tolerance`` for good (s); NaN if it never does.

    ``tolerance`` is absolute. Only samples after ``after_s`` count; the answer is the
    time of the first sample after which every later sample stays inside the band.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    sel = t >= after_s
    ts, xs = t[sel], x[sel]
    if ts.size == 0:
        return math.nan
    outside = ~(np.abs(xs - target) <= tolerance)  # NaN counts as outside
    if not outside.any():
        return float(ts[0] - after_s)
    last = int(np.flatnonzero(outside)[-1])
    if last == ts.size - 1:
        return math.nan
    return float(ts[last + 1] - after_s)
