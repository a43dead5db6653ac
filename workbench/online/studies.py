"""The ``online-estimation`` study's runs of the knee through a mid-run change, and over the EMPS record.

:func:`spring_change` the SOPDT estimator through a spring change under a multisine
(with and without the covariance restart); :func:`forgetting_schemes` the forgetting
schemes on the same record; :func:`operating_motion` the 4 Hz closed-loop motion through
the same change, with and without a probing dither; :func:`delay_step` a step of the
drive's delay; :func:`windup` the covariance when the excitation falls to one sine;
:func:`emps_online` the recursive inverse dynamics over the real EMPS record. The runs
are simulated with :func:`~workbench.sim.simulate_spliced`; every estimate is set against
the truth (the reduced model) and the batch fit of each half. Results are frozen
dataclasses; the experiment script only composes and draws them. :func:`shared` runs a
study once per process for the two reports that use it (``online-estimation`` and
``online-noise`` both take :func:`spring_change` of :func:`spring_pair` and :func:`emps_online`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache, partial

import numpy as np

from ..data import make_record
from ..params import DT_S, KneeParams, Sopdt, reduce, retuned_build
from ..signals import multisine
from ..sim import Replay, knee_plant, simulate, simulate_spliced
from .sopdt import OnlineSopdt, discrete_to_sopdt, to_physical
from .track import CusumDetector, Tracking, convergence_time, run_online

__all__ = ["SETTLE_TOL", "BEFORE_S", "MU", "N_PARAMS", "MEMORY_SAMPLES", "SCHEMES", "DELAY_TOL_S", "online_sopdt", "batch_halves", "SpringChange", "spring_change",
           "SchemeRun", "forgetting_schemes", "OperatingMotion", "operating_motion", "DelayStep", "delay_step",
           "WindupTrace", "Windup", "windup", "EMPS_PUBLISHED", "EmpsOnline", "emps_online", "SPRING_BEFORE_N_PER_M",
           "spring_pair", "shared"]

SETTLE_TOL = 0.05  # convergence: within ±5 % of the reference value for good
DELAY_TOL_S = 0.25e-3  # convergence of the delay: within ±¼ sample
BAND_HZ = (5.0, 30.0)  # the probing multisine's band
PERIOD_S = 2.0  # and its period
BEFORE_S = 0.01  # the "before the change" values are the estimates this long before it
MU = 0.998  # the default directional forgetting
N_PARAMS = 5  # the regression's parameters (two outputs, three input taps)
#: directional μ has a memory of about n/(1 − μ) samples; exponential λ = 1 − 1/memory matches it
MEMORY_SAMPLES = 1.0 / (1.0 - MU) * N_PARAMS
SPRING_BEFORE_N_PER_M = 180e3  # the first build's spring; the retuned build's after the change


def spring_pair() -> tuple[KneeParams, KneeParams]:
    """The knee before and after the reports' spring change: the same robot (the retuned build), only
    the spring differs (the first build's :data:`SPRING_BEFORE_N_PER_M` before, its own after).

    Returns
    -------
    tuple of KneeParams
        (before, after).
    """
    after = retuned_build()
    return after.with_spring(SPRING_BEFORE_N_PER_M), after


@lru_cache(maxsize=4)
def _shared(study, args, options):
    return study(*args, **dict(options))


def shared(study, /, *args, **options):
    """``study(*args, **options)``, computed once per process and then returned as it is.

    The ``online-estimation`` and ``online-noise`` reports of one ``workbench run all`` draw on
    the same spring change and EMPS run; the studies are seeded, so the second report's result
    is the first's. The arguments must be hashable; the result is shared, not copied (do not
    modify it).

    Parameters
    ----------
    study : callable
        A study of this module or of :mod:`workbench.online.study`.
    *args, **options
        Its arguments.

    Returns
    -------
    object
        The study's result.
    """
    return _shared(study, args, tuple(sorted(options.items())))


def _physical(est, *, input_gain_nm_per_a: float) -> dict[str, float]:
    phys = to_physical(est, input_gain_nm_per_a=input_gain_nm_per_a)
    return {"mass": phys.inertia_kgm2, "damping": phys.damping_nms_per_rad, "stiffness": phys.stiffness_nm_per_rad}


def online_sopdt(u, y, *, dt_s: float = DT_S, mapping=None, restart: bool = True, **options) -> Tracking:
    """:class:`OnlineSopdt` (``options``) over ``(u, y)`` as if online, with the CUSUM detector, a row per 10 samples.

    Parameters
    ----------
    u, y : array_like
        Input (A) and output (m) samples.
    dt_s : float, optional
        Sample period (s).
    mapping : callable, optional
        Extra columns from each estimate (see :func:`~workbench.online.track.run_online`).
    restart : bool, optional
        Restart the covariance at each detected change.
    **options
        :class:`OnlineSopdt`'s options (scheme, forgetting, freeze, ...).

    Returns
    -------
    Tracking
    """
    est = OnlineSopdt(dt_s=dt_s, **options)
    return run_online(est, u, y, dt_s=dt_s, every=10, mapping=mapping, detector=CusumDetector(dt_s=dt_s),
                      restart_on_change=restart)


def batch_halves(u, y, *, change_s: float, period_samples: int, dt_s: float = DT_S) -> tuple[Sopdt, Sopdt]:
    """``fit_sopdt`` on whole periods of the data before and after ``change_s`` (its first period dropped).

    Parameters
    ----------
    u, y : array_like
        Input (A) and output (m) samples.
    change_s : float
        Time of the change (s).
    period_samples : int
        The multisine's period (samples); each half needs three.
    dt_s : float, optional
        Sample period (s).

    Returns
    -------
    (Sopdt, Sopdt)
        The fits before and after the change.
    """
    from ..ident.sopdt import fit_sopdt

    k0 = int(round(change_s / dt_s))
    out = []
    for a, b in ((0, k0), (k0, len(u))):
        n = (b - a) // period_samples * period_samples
        rec = make_record(np.arange(n) * dt_s, {"u": u[a:a + n], "y": y[a:a + n]}, band_hz=BAND_HZ,
                          period_samples=period_samples, n_periods=n // period_samples)
        out.append(fit_sopdt(rec).model)
    return out[0], out[1]


def _value_at(tr: Tracking, key: str, t: float) -> float:
    e = tr.estimates
    return float(e[key].iloc[int(np.searchsorted(e["time"].to_numpy(), t)) - 1])


def _settle(tr: Tracking, key: str, target: float, *, after_s: float, tol: float) -> float:
    return convergence_time(tr.estimates["time"], tr.estimates[key], after_s=after_s, target=target, tolerance=tol)


def _spliced(before: KneeParams, after: KneeParams, controller, reference, *, change_s, dt_s, seed):
    r = simulate_spliced(knee_plant(before, dt_s=dt_s), knee_plant(after, dt_s=dt_s), controller, reference,
                         change_step=int(round(change_s / dt_s)), seed=seed)
    return r.u[0], r.output("lvdt")[0]


def _multisine(*, duration_s, dt_s, seed, rms=1.0):
    return multisine(fs_hz=1 / dt_s, period_s=PERIOD_S, band_hz=BAND_HZ, n_periods=int(duration_s / PERIOD_S),
                     rms=rms, seed=seed)


@dataclass(frozen=True)
class SpringChange:
    """:func:`spring_change`'s result.

    ``u``, ``y``: the record (A, m); ``tracking``/``no_restart``: the estimator with and
    without the restart at a detected change (``tracking`` with mass, damping and
    stiffness mapped, input gain known); ``true_*``/``batch_*``: the reduced models and the
    batch fits of each half; ``stiffness_true``/``stiffness_batch``: (before, after)
    (N·m/rad); ``summary``: the numbers the report states (convergence times in s, NaN:
    never; values 10 ms before the change and at the end).
    """

    u: np.ndarray
    y: np.ndarray
    period_samples: int
    change_s: float
    duration_s: float
    input_gain_nm_per_a: float
    true_before: Sopdt
    true_after: Sopdt
    batch_before: Sopdt
    batch_after: Sopdt
    stiffness_true: tuple[float, float]
    stiffness_batch: tuple[float, float]
    tracking: Tracking
    no_restart: Tracking
    summary: dict


def spring_change(before: KneeParams, after: KneeParams, *, seed: int = 0, duration_s: float = 20.0,
                  change_s: float = 10.0, dt_s: float = DT_S, settle_tol: float = SETTLE_TOL) -> SpringChange:
    """The SOPDT estimator through a plant change at ``change_s`` under a 5-30 Hz multisine (open loop).

    Parameters
    ----------
    before, after : KneeParams
        The knee before and after the change (same drive: the input gain maps the estimates).
    seed : int, optional
        Multisine phases and sensor noise.
    duration_s, change_s : float, optional
        Record length and time of the change (s).
    dt_s : float, optional
        Sample period (s).
    settle_tol : float, optional
        Convergence band, relative to the batch fit after the change.

    Returns
    -------
    SpringChange
    """
    n = int(round(duration_s / dt_s))
    ms = _multisine(duration_s=duration_s, dt_s=dt_s, seed=seed)
    u, y = _spliced(before, after, Replay(ms.u), np.zeros(n), change_s=change_s, dt_s=dt_s, seed=seed)
    batch_b, batch_a = batch_halves(u, y, change_s=change_s, period_samples=ms.period_samples, dt_s=dt_s)
    gain = after.torque_per_amp_nm
    mapping = partial(_physical, input_gain_nm_per_a=gain)
    tr = online_sopdt(u, y, dt_s=dt_s, mapping=mapping)
    no_restart = online_sopdt(u, y, dt_s=dt_s, restart=False)
    true_b, true_a = reduce(before).sopdt(), reduce(after).sopdt()
    k_true = (reduce(before).stiffness_nm_per_rad, reduce(after).stiffness_nm_per_rad)
    k_batch = tuple(mapping(m)["stiffness"] for m in (batch_b, batch_a))
    tol = settle_tol * abs(batch_a.a0)
    t_before = change_s - BEFORE_S
    summary = {
        "convergence_time_s": _settle(tr, "a0", batch_a.a0, after_s=change_s, tol=tol),
        "convergence_time_stiffness_s": _settle(tr, "stiffness", k_batch[1], after_s=change_s,
                                                tol=settle_tol * abs(k_batch[1])),
        "convergence_time_vs_truth_s": _settle(tr, "a0", true_a.a0, after_s=change_s,
                                               tol=settle_tol * abs(true_a.a0)),
        "convergence_time_without_restart_s": _settle(no_restart, "a0", batch_a.a0, after_s=change_s, tol=tol),
        "a0_before": _value_at(tr, "a0", t_before), "a0_after": tr.final["a0"],
        "stiffness_before": _value_at(tr, "stiffness", t_before), "stiffness_after": tr.final["stiffness"],
        "b0_before": _value_at(tr, "b0", t_before), "b0_after": tr.final["b0"],
        "a1_before": _value_at(tr, "a1", t_before), "a1_after": tr.final["a1"],
        "delay_before_s": _value_at(tr, "delay_s", t_before), "delay_after_s": tr.final["delay_s"],
        "true": {"a0_before": true_b.a0, "a0_after": true_a.a0, "b0_before": true_b.b0, "b0_after": true_a.b0,
                 "a1_before": true_b.a1, "a1_after": true_a.a1, "stiffness_before": k_true[0],
                 "stiffness_after": k_true[1], "delay_s": after.delay_s},
        "batch": {"a0_before": batch_b.a0, "a0_after": batch_a.a0, "b0_before": batch_b.b0, "b0_after": batch_a.b0,
                  "a1_before": batch_b.a1, "a1_after": batch_a.a1, "stiffness_before": k_batch[0],
                  "stiffness_after": k_batch[1], "delay_before_s": batch_b.delay_s, "delay_after_s": batch_a.delay_s},
        "detected_change_times_s": list(tr.change_times_s),
        "excited_fraction": tr.excited_fraction,
    }
    return SpringChange(u=u, y=y, period_samples=int(ms.period_samples), change_s=float(change_s),
                        duration_s=float(duration_s), input_gain_nm_per_a=gain, true_before=true_b, true_after=true_a,
                        batch_before=batch_b, batch_after=batch_a, stiffness_true=k_true, stiffness_batch=k_batch,
                        tracking=tr, no_restart=no_restart, summary=summary)


#: The forgetting schemes compared, at equal nominal memory (:data:`MEMORY_SAMPLES`).
SCHEMES = {
    "directional (default)": dict(scheme="directional", forgetting=MU),
    "exponential": dict(scheme="exponential", forgetting=1.0 - 1.0 / MEMORY_SAMPLES),
    "bounded": dict(scheme="bounded", forgetting=1.0 - 1.0 / MEMORY_SAMPLES),
    "kalman": dict(scheme="kalman", process_noise=2e-3),
}


@dataclass(frozen=True)
class SchemeRun:
    """One forgetting scheme over :func:`spring_change`'s record: a0's convergence (s, NaN: never), a0 at
    the end (1/s²), its relative scatter over the last ``last_s`` seconds, the delay at the end (s)."""

    scheme: str
    restart: bool
    convergence_s: float
    a0_end: float
    a0_scatter: float
    delay_end_s: float
    last_s: float


def forgetting_schemes(sc: SpringChange, *, last_s: float = 5.0, settle_tol: float = SETTLE_TOL,
                       schemes=tuple(SCHEMES)) -> tuple[SchemeRun, ...]:
    """Each of :data:`SCHEMES` with and without the restart over ``sc``'s record (the default's runs reused).

    Parameters
    ----------
    sc : SpringChange
        The record and its reference values.
    last_s : float, optional
        The window at the end the scatter is taken over (s).
    settle_tol : float, optional
        Convergence band, relative to the batch fit after the change.
    schemes : sequence of str, optional
        Keys of :data:`SCHEMES`.

    Returns
    -------
    tuple of SchemeRun
    """
    dt_s = sc.tracking.dt_s
    out = []
    for name in schemes:
        for restart in (True, False):
            if name.startswith("directional"):
                tr = sc.tracking if restart else sc.no_restart
            else:
                tr = online_sopdt(sc.u, sc.y, dt_s=dt_s, restart=restart, **SCHEMES[name])
            late = tr.estimates[tr.estimates["time"] >= sc.duration_s - last_s]
            out.append(SchemeRun(scheme=name, restart=restart,
                                 convergence_s=_settle(tr, "a0", sc.batch_after.a0, after_s=sc.change_s,
                                                       tol=settle_tol * abs(sc.batch_after.a0)),
                                 a0_end=tr.final["a0"], a0_scatter=float(late["a0"].std() / late["a0"].mean()),
                                 delay_end_s=tr.final["delay_s"], last_s=float(last_s)))
    return tuple(out)


class _Dithered:
    """A controller's command plus a probing signal (the estimator sees the sum: what the drive gets)."""

    def __init__(self, inner, dither):
        self.inner, self.dither, self.k = inner, np.asarray(dither), 0

    def reset(self, n_scenarios):
        self.inner.reset(n_scenarios)
        self.k = 0

    def step(self, r, y):
        u = self.inner.step(r, y) + self.dither[self.k % self.dither.size]
        self.k += 1
        return u


@dataclass(frozen=True)
class OperatingMotion:
    """:func:`operating_motion`'s result: the estimator on the pure motion and on the dithered one
    (``dithered`` with the physical mapping), the batch fits of the dithered halves, the monitor's
    freeze threshold (of the default estimator) and ``summary``, the numbers the report states."""

    pure: Tracking
    dithered: Tracking
    batch_before: Sopdt
    batch_after: Sopdt
    dither_rms_a: float
    freeze_threshold: float
    summary: dict


def operating_motion(before: KneeParams, after: KneeParams, *, seed: int = 0, dither_rms_a: float = 0.3,
                     duration_s: float = 20.0, change_s: float = 10.0, dt_s: float = DT_S,
                     settle_tol: float = SETTLE_TOL) -> OperatingMotion:
    """The report's 4 Hz sine tracked by its LQG designed for ``before``, the plant changing to ``after``.

    Run twice: the pure motion (seed ``seed + 10``) and with a 5-30 Hz multisine of
    ``dither_rms_a`` added to the command (seed ``seed + 20``; its phases ``seed + 3``).

    Parameters
    ----------
    before, after : KneeParams
        The knee before and after the change; the controller is designed for ``before``.
    seed : int, optional
        Base seed.
    dither_rms_a : float, optional
        The probing multisine's rms (A).
    duration_s, change_s : float, optional
        Record length and time of the change (s).
    dt_s : float, optional
        Sample period (s).
    settle_tol : float, optional
        Convergence band, relative to the reference.

    Returns
    -------
    OperatingMotion
    """
    from ..control.lqg import LqgController, report_lqg
    from ..control.robustness import sine_reference

    ref = sine_reference(duration_s=duration_s, dt_s=dt_s)
    design = report_lqg(before)

    def lqg():
        return LqgController(design, dt_s=dt_s, delay_s=before.delay_s, torque_per_amp_nm=before.torque_per_amp_nm,
                             torque_limit_nm=before.torque_limit_nm, delay_compensation="predict")

    splice = partial(_spliced, before, after, change_s=change_s, dt_s=dt_s)
    u_op, y_op = splice(lqg(), ref, seed=seed + 10)
    tr_op = online_sopdt(u_op, y_op, dt_s=dt_s)
    dither = multisine(fs_hz=1 / dt_s, period_s=PERIOD_S, band_hz=BAND_HZ, rms=dither_rms_a, seed=seed + 3).u
    u_d, y_d = splice(_Dithered(lqg(), dither), ref, seed=seed + 20)
    tr_d = online_sopdt(u_d, y_d, dt_s=dt_s, mapping=partial(_physical, input_gain_nm_per_a=after.torque_per_amp_nm))
    period = int(round(PERIOD_S / dt_s))
    batch_b, batch_a = batch_halves(u_d, y_d, change_s=change_s, period_samples=period, dt_s=dt_s)
    t_before = change_s - BEFORE_S
    true_a0 = reduce(after).sopdt().a0
    summary = {
        "pure_sine": {"excited_fraction": tr_op.excited_fraction,
                      "n_estimates": int(tr_op.estimates["a0"].notna().sum()),
                      "detected_change_times_s": list(tr_op.change_times_s), "command_rms_a": float(np.std(u_op))},
        "with_dither": {"dither_rms_a": dither_rms_a, "excited_fraction": tr_d.excited_fraction,
                        "a0_before": _value_at(tr_d, "a0", t_before), "a0_after": tr_d.final["a0"],
                        "stiffness_before": _value_at(tr_d, "stiffness", t_before),
                        "stiffness_after": tr_d.final["stiffness"],
                        "delay_before_s": _value_at(tr_d, "delay_s", t_before), "delay_after_s": tr_d.final["delay_s"],
                        "convergence_time_s": _settle(tr_d, "a0", batch_a.a0, after_s=change_s,
                                                      tol=settle_tol * abs(batch_a.a0)),
                        "convergence_time_vs_truth_s": _settle(tr_d, "a0", true_a0, after_s=change_s,
                                                               tol=settle_tol * abs(true_a0)),
                        "batch_a0_before": batch_b.a0, "batch_a0_after": batch_a.a0,
                        "detected_change_times_s": list(tr_d.change_times_s), "command_rms_a": float(np.std(u_d))},
    }
    return OperatingMotion(pure=tr_op, dithered=tr_d, batch_before=batch_b, batch_after=batch_a,
                           dither_rms_a=float(dither_rms_a),
                           freeze_threshold=float(OnlineSopdt(dt_s=dt_s).monitor.threshold), summary=summary)


@dataclass(frozen=True)
class DelayStep:
    """:func:`delay_step`'s result: the estimator's run, the batch fits of each half, ``summary``."""

    tracking: Tracking
    batch_before: Sopdt
    batch_after: Sopdt
    delay_before_s: float
    delay_after_s: float
    summary: dict


def delay_step(params: KneeParams, *, delay_after_s: float = 12e-3, seed: int = 0, duration_s: float = 20.0,
               change_s: float = 10.0, dt_s: float = DT_S, tol_s: float = DELAY_TOL_S) -> DelayStep:
    """The delay estimate through a step of the drive's delay from ``params.delay_s`` to ``delay_after_s``.

    The multisine of :func:`spring_change` (phases ``seed``), noise seed ``seed + 30``.

    Parameters
    ----------
    params : KneeParams
        The knee (its delay before the step).
    delay_after_s : float, optional
        The delay after the step (s).
    seed : int, optional
        Base seed.
    duration_s, change_s : float, optional
        Record length and time of the step (s).
    dt_s : float, optional
        Sample period (s).
    tol_s : float, optional
        Convergence band of the delay (s).

    Returns
    -------
    DelayStep
    """
    n = int(round(duration_s / dt_s))
    ms = _multisine(duration_s=duration_s, dt_s=dt_s, seed=seed)
    late = params.replace(delay_s=delay_after_s)
    u, y = _spliced(params, late, Replay(ms.u), np.zeros(n), change_s=change_s, dt_s=dt_s, seed=seed + 30)
    batch_b, batch_a = batch_halves(u, y, change_s=change_s, period_samples=ms.period_samples, dt_s=dt_s)
    tr = online_sopdt(u, y, dt_s=dt_s)
    before = _value_at(tr, "delay_s", change_s - BEFORE_S)
    summary = {
        "delay_before_s": before, "delay_after_s": tr.final["delay_s"],
        "convergence_time_s": _settle(tr, "delay_s", batch_a.delay_s, after_s=change_s, tol=tol_s),
        "convergence_time_vs_truth_s": _settle(tr, "delay_s", delay_after_s, after_s=change_s, tol=tol_s),
        "true_before_s": params.delay_s, "true_after_s": delay_after_s,
        "batch_before_s": batch_b.delay_s, "batch_after_s": batch_a.delay_s,
        "error_vs_batch_samples": {"before": (before - batch_b.delay_s) / dt_s,
                                   "after": (tr.final["delay_s"] - batch_a.delay_s) / dt_s},
        "detected_change_times_s": list(tr.change_times_s),
        "a0_after": tr.final["a0"], "batch_a0_after": batch_a.a0,
    }
    return DelayStep(tracking=tr, batch_before=batch_b, batch_after=batch_a, delay_before_s=float(params.delay_s),
                     delay_after_s=float(delay_after_s), summary=summary)


@dataclass(frozen=True)
class WindupTrace:
    """One scheme of :func:`windup`: every 50 samples the time (s), the covariance trace (scaled
    parameters) and a0 (1/s²) of the RLS of the candidate in use when the sine starts; the time the
    monitor froze the update after the sine started (s; None: never)."""

    t_s: np.ndarray
    trace: np.ndarray
    a0: np.ndarray
    frozen_at_s: float | None


@dataclass(frozen=True)
class Windup:
    """:func:`windup`'s result: one :class:`WindupTrace` per scheme; ``trace_growth`` the trace at the
    end over that at the sine's start; the exponential forgetting factor and its memory (samples)."""

    traces: dict[str, WindupTrace]
    trace_growth: dict[str, float]
    sine_start_s: float
    sine_hz: float
    forgetting: float
    memory_samples: float
    true_a0: float


def windup(params: KneeParams, *, seed: int = 0, multisine_s: float = 5.0, sine_s: float = 10.0,
           sine_hz: float = 4.0, dt_s: float = DT_S) -> Windup:
    """The covariance and a0 when the excitation falls from a multisine to one sine (open loop).

    Parameters
    ----------
    params : KneeParams
        The knee.
    seed : int, optional
        Multisine phases (as :func:`spring_change`'s) and sensor noise (``seed + 40``).
    multisine_s, sine_s : float, optional
        Seconds of multisine, then of the 1 A sine.
    sine_hz : float, optional
        The sine's frequency (Hz).
    dt_s : float, optional
        Sample period (s).

    Returns
    -------
    Windup
    """
    k_sine = int(round(multisine_s / dt_s))
    ms = _multisine(duration_s=20.0, dt_s=dt_s, seed=seed)
    u = np.r_[ms.u[:k_sine], 1.0 * np.sin(2 * np.pi * sine_hz * np.arange(int(round(sine_s / dt_s))) * dt_s)]
    y = simulate(knee_plant(params, dt_s=dt_s), Replay(u), np.zeros(u.size), seed=seed + 40).output("lvdt")[0]
    lam = 1 - 1 / MEMORY_SAMPLES
    variants = (("exponential, no freeze", dict(scheme="exponential", forgetting=lam, freeze=False)),
                ("exponential + monitor freeze", dict(scheme="exponential", forgetting=lam)),
                ("directional, no freeze", dict(scheme="directional", forgetting=MU, freeze=False)),
                ("bounded (trace ≤ 1), no freeze", dict(scheme="bounded", forgetting=lam, freeze=False,
                                                        max_trace=1.0)))
    traces = {}
    for name, opts in variants:
        est = OnlineSopdt(dt_s=dt_s, **opts)
        tr, a0s, ts, frozen_at = [], [], [], None
        for k in range(u.size):
            est.update(u[k], y[k])
            if k == k_sine - 1:  # the candidate reported when the sine starts: its own RLS, not the ranking
                fixed = int(est.estimate().candidate - est.candidates[0])
            if frozen_at is None and k > k_sine and est.frozen:
                frozen_at = (k + 1) * dt_s
            if k % 50 == 49:
                i = int(est.estimate().candidate - est.candidates[0]) if k < k_sine else fixed
                ts.append((k + 1) * dt_s)
                tr.append(float(est.bank.covariance_trace[i]))
                a0s.append(discrete_to_sopdt(est.candidate_theta(i), int(est.candidates[i]), dt_s=dt_s)[2])
        traces[name] = WindupTrace(t_s=np.array(ts), trace=np.array(tr), a0=np.array(a0s), frozen_at_s=frozen_at)
    i0 = k_sine // 50 - 5  # the row 0.25 s before the sine starts
    growth = {k: float(v.trace[-1] / v.trace[i0]) for k, v in traces.items()}
    return Windup(traces=traces, trace_growth=growth, sine_start_s=float(multisine_s), sine_hz=float(sine_hz),
                  forgetting=lam, memory_samples=MEMORY_SAMPLES, true_a0=reduce(params).sopdt().a0)


@dataclass(frozen=True)
class EmpsOnline:
    """:func:`emps_online`'s result: the rls run (with the CUSUM), the batch IDIM-LS, the iv estimator's
    final values, the time from the record's start until mass, damping and Coulomb stay within
    ``settle_tol`` of the batch (s), and ``summary`` (the rls's final values and their differences)."""

    tracking: Tracking
    batch: object
    iv: dict[str, float]
    convergence_s: float
    cutoff_hz: float
    decimate: int
    settle_tol: float
    summary: dict
    warnings: tuple[str, ...] = field(default=())


EMPS_KEYS = ("mass", "damping", "coulomb", "offset")
#: The published IDIM-LS of the EMPS record (the record's README; Janot et al.).
EMPS_PUBLISHED = {"mass": 95.1089, "damping": 203.5034, "coulomb": 20.3935, "offset": -3.1648}


def emps_online(*, cutoff_hz: float = 50.0, decimate: int = 10, settle_tol: float = SETTLE_TOL) -> EmpsOnline:
    """:class:`~workbench.online.physical.OnlinePhysical` (rls and iv) over ``DATA_EMPS.mat`` against the batch.

    Parameters
    ----------
    cutoff_hz : float, optional
        The batch ``inverse_dynamics``' filter cutoff (Hz).
    decimate : int, optional
        Its decimation.
    settle_tol : float, optional
        Convergence band, relative to the batch values.

    Returns
    -------
    EmpsOnline
    """
    from ..ident.emps import emps_data_dir
    from ..ident.idim import inverse_dynamics
    from ..matfile import read_mat_record
    from .physical import OnlinePhysical

    rec = read_mat_record(emps_data_dir() / "DATA_EMPS.mat")
    force, q = rec.column("force"), rec.column("qm")
    batch = inverse_dynamics(rec.t, q, force, cutoff_hz=cutoff_hz, decimate=decimate, stiffness=False)
    tr = run_online(OnlinePhysical(dt_s=rec.dt_s, stiffness=False), force, q, dt_s=rec.dt_s, t0_s=float(rec.t[0]),
                    every=10, detector=CusumDetector(dt_s=rec.dt_s))
    conv = max(convergence_time(tr.estimates["time"], tr.estimates[k], after_s=float(rec.t[0]),
                                target=getattr(batch, k), tolerance=settle_tol * abs(getattr(batch, k)))
               for k in ("mass", "damping", "coulomb"))
    est_iv = OnlinePhysical(dt_s=rec.dt_s, stiffness=False, estimator="iv")
    for fk, qk in zip(force.tolist(), q.tolist()):
        est_iv.update(fk, qk)
    summary = {k: tr.final[k] for k in EMPS_KEYS}
    summary.update(batch={k: getattr(batch, k) for k in EMPS_KEYS}, reference=dict(EMPS_PUBLISHED),
                   convergence_time_s=conv,
                   excited_fraction=tr.excited_fraction, detected_change_times_s=list(tr.change_times_s),
                   difference_from_batch_percent={k: 100 * (tr.final[k] / getattr(batch, k) - 1) for k in EMPS_KEYS})
    warns = () if math.isfinite(conv) else ("the online EMPS estimates never settled within the band of the batch",)
    return EmpsOnline(tracking=tr, batch=batch, iv=est_iv.estimate().values(stiffness=False), convergence_s=conv,
                      cutoff_hz=float(cutoff_hz), decimate=int(decimate), settle_tol=float(settle_tol),
                      summary=summary, warnings=warns)
