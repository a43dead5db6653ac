"""The computations of the ``online-noise`` study (output and position noise, issue 13), as library functions.

:func:`crb_sopdt` the Cramér–Rao bound of a batch output-error fit of b0, a1, a0 and the
delay over a window; :func:`noise_sweep` bias and scatter of each online estimator
against it, over noise levels and seeds; :func:`noisy_tracking` the estimators over one
record with output noise added (e.g. a spring change), with convergence times;
:func:`physical_noise_sweep` the recursive inverse dynamics' (rls and IDIM-IV) bias and
scatter against position noise.
Results are frozen dataclasses; the experiment script only composes and draws them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from ..data import make_record
from ..params import DT_S, Sopdt
from .sopdt import IV_MEMORY_SAMPLES
from .track import Tracking, convergence_time, track

__all__ = ["KEYS", "crb_sopdt", "NoisePoint", "NoiseSweep", "noise_sweep", "NoisyTracking", "noisy_tracking",
           "PhysicalNoisePoint", "physical_noise_sweep", "KneePhysicalNoise", "knee_physical_noise"]

KEYS = ("b0", "a1", "a0", "delay_s")
#: Estimator variants of the sweep: name -> (track's estimator, estimator options).
VARIANTS = {"iv": ("iv", {}), "rls": ("rls", {"freeze": False}), "rls + its monitor": ("rls", {})}


def _response(model: Sopdt, u: np.ndarray, dt_s: float) -> np.ndarray:
    from ..ident.sopdt import sopdt_discrete

    num, den = sopdt_discrete(model, dt_s=dt_s)
    return scipy.signal.lfilter(num, den, u)


def crb_sopdt(model: Sopdt, u, *, noise_std: float, dt_s: float, window_samples: int) -> dict[str, float]:
    """Cramér–Rao standard deviations of a batch output-error fit over the last ``window_samples``.

    Model ``y = G(θ) u + v``, v white with ``noise_std``, θ = (b0, a1, a0, τ), G the exact
    ZOH SOPDT: the Fisher information is ``ΨᵀΨ/σ²`` with Ψ the output's sensitivities
    (central differences of the exact response to the whole input, of which the last
    window is used, so the window starts from the plant's state, not from rest).
    Returns relative standard deviations for b0, a1, a0 and the delay's in samples.
    """
    u = np.asarray(u, dtype=float)
    theta = np.array([model.b0, model.a1, model.a0, model.delay_s])
    cols = []
    for i in range(4):
        h = 1e-5 * abs(theta[i]) if i < 3 else 1e-3 * dt_s
        lo, hi = theta.copy(), theta.copy()
        lo[i] -= h
        hi[i] += h
        d = _response(Sopdt(*hi), u, dt_s) - _response(Sopdt(*lo), u, dt_s)
        cols.append(d[-window_samples:] / (2 * h))
    psi = np.column_stack(cols)
    cov = noise_std**2 * np.linalg.inv(psi.T @ psi)
    std = np.sqrt(np.diag(cov))
    return {"b0": std[0] / model.b0, "a1": std[1] / model.a1, "a0": std[2] / model.a0, "delay_s": std[3] / dt_s}


@dataclass(frozen=True)
class NoisePoint:
    """One estimator at one noise level, over the seeds.

    ``bias``/``scatter``: mean and standard deviation over the seeds of the final
    estimate's error, relative for b0, a1, a0, in samples for the delay (NaN where the
    estimator never updated); ``crb``: :func:`crb_sopdt` over the estimator's memory,
    same units; ``coverage``: share of the seeds whose 95 % interval holds the truth (iv);
    ``updated_fraction``: mean share of the samples that updated the estimator;
    ``noise_ratio``: mean online noise estimate / true noise (iv).
    """

    estimator: str
    noise_fraction: float
    noise_std: float
    bias: dict[str, float]
    scatter: dict[str, float]
    crb: dict[str, float]
    coverage: dict[str, float]
    updated_fraction: float
    noise_ratio: float
    n_runs: int


@dataclass(frozen=True)
class NoiseSweep:
    """:func:`noise_sweep`'s result; ``points`` in the order estimator, noise level."""

    model: Sopdt
    seconds: float
    memory_samples: float
    points: tuple[NoisePoint, ...]
    warnings: tuple[str, ...] = field(default=())

    def of(self, estimator: str) -> tuple[NoisePoint, ...]:
        return tuple(p for p in self.points if p.estimator == estimator)


def noise_sweep(model: Sopdt, *, dt_s: float = DT_S, fractions=(0.01, 0.02, 0.05, 0.1, 0.2), seeds=range(8),
                seconds: float = 8.0, band_hz=(5.0, 30.0), variants=tuple(VARIANTS)) -> NoiseSweep:
    """Bias and scatter of the final estimates on the linear plant, white output noise of ``fraction`` × std(y).

    Each seed is its own multisine (``band_hz``, 2 s periods) and noise; every variant runs
    :func:`~workbench.online.track.track` (the CLI's estimator, scales from the start,
    no change detection) over the same records. The CRB is that of a batch fit over
    the last memory (2500 samples) of the record.

    Parameters
    ----------
    model : Sopdt
        The linear plant simulated.
    dt_s : float, optional
        Sample period (s).
    fractions : sequence of float, optional
        Output noise std as fractions of std(y).
    seeds : iterable of int, optional
        One record (multisine phases and noise) per seed.
    seconds : float, optional
        Record length (s).
    band_hz : tuple of float, optional
        The multisine's band (Hz).
    variants : sequence of str, optional
        The estimators compared (``iv``, ``rls``, ``rls + its monitor``).

    Returns
    -------
    NoiseSweep
    """
    from ..signals import multisine

    pts, warns = [], []
    records = []
    for seed in seeds:
        ms = multisine(fs_hz=1.0 / dt_s, period_s=2.0, band_hz=band_hz, n_periods=int(seconds // 2), rms=1.0,
                       seed=int(seed))
        y0 = _response(model, ms.u, dt_s)
        records.append((ms.u, y0, np.random.default_rng(1000 + int(seed)).standard_normal(ms.u.size)))
    memory = float(IV_MEMORY_SAMPLES)
    for name in variants:
        estimator, opts = VARIANTS[name]
        for frac in fractions:
            errs, cover, upd, ratios, crbs = [], [], [], [], []
            for u, y0, w in records:
                sd = float(frac * np.std(y0))
                y = y0 + sd * w
                rec = make_record(np.arange(u.size) * dt_s, {"u": u, "y": y}, band_hz=band_hz)
                tr = track(rec, estimator=estimator, detect_changes=False, options=opts)
                f = tr.final
                truth = {"b0": model.b0, "a1": model.a1, "a0": model.a0}
                err = {k: f[k] / truth[k] - 1 for k in truth}
                err["delay_s"] = (f["delay_s"] - model.delay_s) / dt_s
                errs.append(err)
                upd.append(tr.excited_fraction)
                if tr.intervals:
                    cover.append({k: abs(f[k] - (truth[k] if k != "delay_s" else model.delay_s))
                                  <= tr.intervals[f"{k}_ci95"] for k in KEYS})
                    ratios.append(tr.output_noise_std / sd if sd > 0 else math.nan)
                crbs.append(crb_sopdt(model, u, noise_std=sd, dt_s=dt_s, window_samples=int(memory)))
            e = {k: np.array([r[k] for r in errs]) for k in KEYS}
            bias = {k: float(np.nanmean(v)) if np.isfinite(v).any() else math.nan for k, v in e.items()}
            scatter = {k: float(np.nanstd(v, ddof=1)) if np.isfinite(v).sum() > 1 else math.nan for k, v in e.items()}
            crb = {k: float(np.mean([c[k] for c in crbs])) for k in KEYS}
            coverage = {k: float(np.mean([c[k] for c in cover])) for k in KEYS} if cover else {}
            pts.append(NoisePoint(estimator=name, noise_fraction=float(frac),
                                  noise_std=float(frac * np.mean([np.std(r[1]) for r in records])), bias=bias,
                                  scatter=scatter, crb=crb, coverage=coverage, updated_fraction=float(np.mean(upd)),
                                  noise_ratio=float(np.mean(ratios)) if ratios else math.nan, n_runs=len(errs)))
            if name == "iv" and not np.all(np.isfinite(e["a1"])):
                warns.append(f"iv did not estimate at {100 * frac:g} % noise for every seed")
    return NoiseSweep(model=model, seconds=float(seconds), memory_samples=memory, points=tuple(pts),
                      warnings=tuple(warns))


@dataclass(frozen=True)
class NoisyTracking:
    """:func:`noisy_tracking`'s result: one :class:`~workbench.online.track.Tracking` per estimator variant.

    ``convergence_s[variant][key]``: from ``change_s`` until the estimate stays within
    its tolerance of ``after`` (a0 5 %, a1 10 %, delay 0.5 ms; NaN: never);
    ``max_error_after[variant][key]``: the largest error from ``change_s + settle_s`` on
    (relative; the delay's in s).
    """

    noise_fraction: float
    noise_std: float
    change_s: float
    settle_s: float
    runs: dict[str, Tracking]
    convergence_s: dict[str, dict[str, float]]
    max_error_after: dict[str, dict[str, float]]


TOLERANCES = {"a0": 0.05, "a1": 0.10, "delay_s": 0.5e-3}


def noisy_tracking(u, y, *, dt_s: float, after: Sopdt, change_s: float, fraction: float, seed: int = 0,
                   settle_s: float = 5.0, band_hz=(5.0, 30.0), variants=("iv", "rls + its monitor")) -> NoisyTracking:
    """The estimators over ``(u, y + noise)``, white noise of ``fraction`` × std(y), as ``workbench track`` runs them.

    ``after``: the model after the change (the reference of the convergence times).

    Parameters
    ----------
    u, y : array_like
        The noise-free record (input A, output m).
    dt_s : float
        Sample period (s).
    after : Sopdt
        The plant after the change.
    change_s : float
        Time of the change (s).
    fraction : float
        Output noise std as a fraction of std(y).
    seed : int, optional
        Noise seed.
    settle_s : float, optional
        Seconds after the change the final errors are taken from.
    band_hz : tuple of float, optional
        The estimators' band-pass (Hz).
    variants : sequence of str, optional
        The estimators compared.

    Returns
    -------
    NoisyTracking
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    sd = float(fraction * np.std(y))
    yn = y + sd * np.random.default_rng(seed).standard_normal(y.size)
    rec = make_record(np.arange(u.size) * dt_s, {"u": u, "y": yn}, band_hz=band_hz)
    runs, conv, worst = {}, {}, {}
    for name in variants:
        estimator, opts = VARIANTS[name]
        tr = track(rec, estimator=estimator, options=opts)
        runs[name] = tr
        e = tr.estimates
        conv[name], worst[name] = {}, {}
        late = e[e["time"] >= change_s + settle_s]
        for k, tol in TOLERANCES.items():
            target = getattr(after, k)
            absolute = tol if k == "delay_s" else tol * abs(target)
            conv[name][k] = convergence_time(e["time"], e[k], after_s=change_s, target=target, tolerance=absolute)
            d = np.abs(late[k].to_numpy() - target)
            worst[name][k] = float(np.max(d if k == "delay_s" else d / abs(target))) if d.size else math.nan
    return NoisyTracking(noise_fraction=float(fraction), noise_std=sd, change_s=float(change_s),
                         settle_s=float(settle_s), runs=runs, convergence_s=conv, max_error_after=worst)


@dataclass(frozen=True)
class PhysicalNoisePoint:
    """One estimator of the recursive inverse dynamics at one position-noise level, over the seeds.

    ``bias``/``scatter``: mean and standard deviation (ddof 1) over the seeds of the final
    estimate's relative error against the reference, per parameter (NaN where it never
    updated); ``updated_fraction``: mean share of the samples that updated the estimator.
    """

    estimator: str
    noise_fraction: float
    noise_std: float
    bias: dict[str, float]
    scatter: dict[str, float]
    updated_fraction: float
    n_runs: int


def physical_noise_sweep(force, q, *, dt_s: float, reference: dict[str, float], input_delay_s: float = 0.0,
                         stiffness: bool = True, fractions=(0.0, 0.01, 0.05, 0.1, 0.2), seeds=range(5),
                         estimators=("iv", "rls"), options=None) -> tuple[PhysicalNoisePoint, ...]:
    """Bias and scatter of :class:`~workbench.online.physical.OnlinePhysical`'s final estimates under position noise.

    White Gaussian noise of ``fraction`` × std(q) is added to ``q`` (seed ``s``: stream
    ``default_rng(2000 + s)``, the same for every estimator); the force is left as it is
    (an open-loop record: the force does not see the noise). Each estimator runs over
    the whole record with the given input delay; errors are relative to ``reference``
    (keys among mass, damping, coulomb, stiffness).
    """
    from .physical import OnlinePhysical

    force = np.asarray(force, dtype=float).tolist()
    q = np.asarray(q, dtype=float)
    sd0 = float(np.std(q))
    noise = [np.random.default_rng(2000 + int(s)).standard_normal(q.size) for s in seeds]
    keys = tuple(reference)
    pts = []
    for name in estimators:
        for frac in fractions:
            errs, upd = [], []
            for w in noise:
                qn = (q + frac * sd0 * w).tolist()
                est = OnlinePhysical(dt_s=dt_s, stiffness=stiffness, input_delay_s=input_delay_s, estimator=name,
                                     **dict(options or {}))
                updated = 0
                for fk, qk in zip(force, qn):
                    est.update(fk, qk)
                    updated += not est.frozen
                e = est.estimate()
                errs.append({k: getattr(e, k) / reference[k] - 1 for k in keys})
                upd.append(updated / len(qn))
            arr = {k: np.array([r[k] for r in errs]) for k in keys}
            bias = {k: float(np.nanmean(v)) if np.isfinite(v).any() else math.nan for k, v in arr.items()}
            scatter = {k: float(np.nanstd(v, ddof=1)) if np.isfinite(v).sum() > 1 else math.nan
                       for k, v in arr.items()}
            pts.append(PhysicalNoisePoint(estimator=name, noise_fraction=float(frac), noise_std=float(frac * sd0),
                                          bias=bias, scatter=scatter, updated_fraction=float(np.mean(upd)),
                                          n_runs=len(errs)))
    return tuple(pts)


#: The built-in knee record's input gain as the CLI's ``--input-gain`` takes it (N·m/A, rounded).
KNEE_GAIN_NM_PER_A = 0.3957
PHYSICAL_KEYS = ("mass", "damping", "coulomb", "stiffness")


@dataclass(frozen=True)
class KneePhysicalNoise:
    """:func:`knee_physical_noise`'s result: the batch IDIM-LS reference of the noise-free record, the
    sweep's points, the input gain and the drive's delay given to the estimators."""

    reference: dict[str, float]
    points: tuple[PhysicalNoisePoint, ...]
    input_gain_nm_per_a: float
    input_delay_s: float


def knee_physical_noise(*, fractions=(0.0, 0.01, 0.05, 0.1, 0.2), seeds=range(5), cutoff_hz: float = 50.0,
                        decimate: int = 2) -> KneePhysicalNoise:
    """:func:`physical_noise_sweep` on the built-in knee record (``datasets/knee_multisine_5_30hz``'s recipe).

    The force is :data:`KNEE_GAIN_NM_PER_A` × the current, the position the encoder angle;
    the reference is the batch ``inverse_dynamics`` (``cutoff_hz``, ``decimate``, the
    drive's whole-sample delay removed) of the record as it is.

    Parameters
    ----------
    fractions : sequence of float, optional
        Position noise std as fractions of std(q).
    seeds : iterable of int, optional
        One noise record per seed.
    cutoff_hz : float, optional
        The batch fit's filter cutoff (Hz).
    decimate : int, optional
        Its decimation.

    Returns
    -------
    KneePhysicalNoise
    """
    from ..ident.idim import inverse_dynamics
    from ..params import retuned_build
    from ..synth import multisine_record

    knee = multisine_record(retuned_build(), seed=0)  # the built-in dataset's recipe
    dt_s = knee.dt_s
    f, q = knee.u * KNEE_GAIN_NM_PER_A, knee.column("theta")
    d = int(round(retuned_build().delay_s / dt_s))
    b = inverse_dynamics(knee.t[:-d], q[d:], f[:-d], cutoff_hz=cutoff_hz, decimate=decimate, stiffness=True)
    ref = {k: getattr(b, k) for k in PHYSICAL_KEYS}
    pts = physical_noise_sweep(f, q, dt_s=dt_s, reference=ref, input_delay_s=d * dt_s, fractions=fractions,
                               seeds=seeds)
    return KneePhysicalNoise(reference=ref, points=pts, input_gain_nm_per_a=KNEE_GAIN_NM_PER_A, input_delay_s=d * dt_s)
