"""Non-parametric frequency response functions (FRF) from input/output data.

Two estimators:

* :func:`frf_periodic` for periodic excitation (multisine, PRBS): the DFT of each
  steady-state period, averaged over periods; the spread between periods gives the
  noise variance and the standard deviation of the estimate (Pintelon & Schoukens,
  *System Identification: A Frequency Domain Approach*, 2nd ed., 2012, ch. 2).
* :func:`frf_welch` for arbitrary excitation: the H1 estimator ``Pyu / Puu`` from
  Welch-averaged spectra, its coherence, and the Bendat & Piersol random error
  (*Random Data*, 4th ed., 2010, sec. 9.2).

:func:`frf_from_record` picks one from a :class:`~workbench.data.Record`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from ..data import Record
from .._checks import band_pair, finite_pair, readonly, whole_number
from ..errors import DataError, FitError

__all__ = ["Frf", "frf_periodic", "frf_welch", "frf_from_record", "DEFAULT_THRESHOLD"]

#: The report's coherence threshold for trusting an FRF line.
DEFAULT_THRESHOLD = 0.8
# A bin counts as excited when |mean U| exceeds this fraction of its largest value:
# far above DFT round-off (~1e-13) yet far below any designed line amplitude.
_LINE_DETECT_RTOL = 1e-6
# Band edges compared with a small slack so that k * f0 on an edge counts as inside.
_EDGE_TOL_HZ_REL = 1e-9


@dataclass(frozen=True, eq=False)
class Frf:
    """An estimated frequency response ``H = Y / U`` with its quality measures.

    Attributes
    ----------
    f_hz : ndarray
        Frequencies of the estimates (Hz): the excited lines (periodic) or the
        Welch bins in the band (Welch).
    h : ndarray of complex
        FRF estimate (output unit per input unit).
    coherence : ndarray
        Magnitude-squared coherence in [0, 1].
    h_std : ndarray
        Standard deviation of the complex estimate, ``sqrt(E|h - H|**2)``, at each
        frequency; the magnitude and ``|H|`` times the phase each scatter by
        ``h_std / sqrt(2)``.
    n_averages : int
        Periods (periodic) or Welch segments averaged.
    method : str
        ``"periodic"`` or ``"welch"``.
    fs_hz : float
        Sampling frequency (Hz).
    lines : ndarray of int or None
        DFT bins of one period (periodic only).
    noise_var_y, noise_var_u : ndarray or None
        Per-line noise variance of the output and input DFT of one period, with the
        DFT scaled by ``1/sqrt(period_samples)`` so that white noise of variance
        ``s**2`` gives ``s**2`` at every line (periodic only).
    threshold : float
        Coherence at or above which a line is :attr:`reliable`.
    """

    f_hz: np.ndarray
    h: np.ndarray
    coherence: np.ndarray
    h_std: np.ndarray
    n_averages: int
    method: str
    fs_hz: float
    lines: np.ndarray | None = None
    noise_var_y: np.ndarray | None = None
    noise_var_u: np.ndarray | None = None
    threshold: float = DEFAULT_THRESHOLD

    @property
    def reliable(self) -> np.ndarray:
        """Boolean mask: ``coherence >= threshold``."""
        return self.coherence >= self.threshold

    @property
    def magnitude(self) -> np.ndarray:
        """``|h|``."""
        return np.abs(self.h)

    @property
    def phase_rad(self) -> np.ndarray:
        """Unwrapped phase of ``h`` (rad)."""
        return np.unwrap(np.angle(self.h))


# --------------------------------------------------------------------------- checks


def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


def _threshold(value) -> float:
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"threshold must lie in [0, 1], got {value!r}")
    return v


def _band(band_hz, fs_hz: float) -> tuple[float, float] | None:
    if band_hz is None:
        return None
    lo, hi = band_pair(band_hz)
    tol = _EDGE_TOL_HZ_REL * fs_hz
    return lo - tol, hi + tol


# --------------------------------------------------------------------------- periodic


def frf_periodic(
    u,
    y,
    *,
    fs_hz: float,
    period_samples: int,
    transient_periods: int = 1,
    lines=None,
    band_hz: tuple[float, float] | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> Frf:
    """FRF from periodic excitation, averaged over steady-state periods.

    Parameters
    ----------
    u, y : array_like
        Input and output, a whole number of periods long.
    fs_hz : float
        Sampling frequency (Hz).
    period_samples : int
        Samples per excitation period ``N``.
    transient_periods : int, optional
        Leading periods to drop (the plant's transient).
    lines : array_like of int, optional
        DFT bins (of one period) to estimate at; default: every bin except DC where
        the mean input spectrum exceeds 1e-6 of its maximum.
    band_hz : (float, float), optional
        Keep only lines with ``lo <= k * fs_hz / N <= hi`` (Hz).
    threshold : float, optional
        Coherence threshold of :attr:`Frf.reliable`.

    Returns
    -------
    Frf
        ``method="periodic"``; ``h = mean(Y_p) / mean(U_p)`` over the ``P`` periods,
        coherence ``|sum Y_p U_p*|**2 / (sum |U_p|**2 sum |Y_p|**2)``, noise variances
        from the sample (co)variances across periods, and ``h_std`` the first-order
        standard deviation of ``h`` (Pintelon & Schoukens, 2012, ch. 2)::

            var(h) = |h|**2 / P * (s_Y**2/|Y|**2 + s_U**2/|U|**2 - 2 Re(s_YU / (Y U*)))

    Raises
    ------
    FitError
        Non-finite data, a length that is not a whole number of periods, fewer than
        two periods after the transient, or no excited line.

    Examples
    --------
    Four periods of a 5-30 Hz multisine on the simulated knee, the first dropped as transient:

    >>> import numpy as np
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.ident import frf_periodic
    >>> rec = multisine_record(retuned_build(), n_periods=4, seed=0)
    >>> h = frf_periodic(rec.u, rec.y, fs_hz=1000.0, period_samples=rec.period_samples, band_hz=(5.0, 30.0))
    >>> h.method, h.f_hz.size, int(h.reliable.sum()), h.n_averages
    ('periodic', 51, 51, 3)
    >>> round(float(h.f_hz[np.argmax(h.magnitude)]), 1)  # the resonance peak (Hz)
    7.5
    """
    u, y = finite_pair(u, y)
    fs = _positive("fs_hz", fs_hz)
    n_per = whole_number("period_samples", period_samples, 2)
    n_tr = whole_number("transient_periods", transient_periods, 0)
    thr = _threshold(threshold)
    band = _band(band_hz, fs)

    if u.size % n_per:
        raise FitError(f"{u.size} samples are not a whole number of periods of {n_per} samples")
    p = u.size // n_per - n_tr
    if p < 2:
        raise FitError(
            f"{u.size // n_per} periods minus {n_tr} transient leave {max(p, 0)}; "
            "at least 2 are needed to average and estimate the noise"
        )
    start = n_tr * n_per
    scale = 1.0 / math.sqrt(n_per)  # unitary DFT: white noise of variance s^2 -> s^2 per line
    uf = np.fft.rfft(u[start:].reshape(p, n_per), axis=1) * scale
    yf = np.fft.rfft(y[start:].reshape(p, n_per), axis=1) * scale
    u_mean = uf.mean(axis=0)
    n_bins = u_mean.size

    if lines is None:
        mag = np.abs(u_mean)
        excited = mag > _LINE_DETECT_RTOL * mag.max() if mag.max() > 0 else np.zeros(n_bins, bool)
        excited[0] = False  # DC carries offsets and drift, not the dynamics
        k = np.flatnonzero(excited)
    else:
        given = np.asarray(lines)
        if given.size and given.dtype.kind not in "iu":
            raise ValueError(f"lines must be integer DFT bins, got dtype {given.dtype}")
        k = np.unique(given.astype(np.int64).ravel())
        if k.size and (k[0] < 0 or k[-1] >= n_bins):
            raise ValueError(f"lines must lie in 0..{n_bins - 1} for a period of {n_per} samples")
    f = k * fs / n_per
    if band is not None:
        inside = (f >= band[0]) & (f <= band[1])
        k, f = k[inside], f[inside]
    if k.size == 0:
        where = "" if band_hz is None else f" in band {band_hz[0]:g}-{band_hz[1]:g} Hz"
        raise FitError(f"no excited frequency line{where}")
    if np.any(u_mean[k] == 0):
        raise FitError(f"the input has no energy at line {int(k[np.argmax(u_mean[k] == 0)])}")

    up, yp = uf[:, k], yf[:, k]
    um, ym = u_mean[k], yp.mean(axis=0)
    h = ym / um
    du, dy = up - um, yp - ym
    var_u = np.sum(np.abs(du) ** 2, axis=0) / (p - 1)
    var_y = np.sum(np.abs(dy) ** 2, axis=0) / (p - 1)
    cov_yu = np.sum(dy * np.conj(du), axis=0) / (p - 1)

    cross = np.abs(np.sum(yp * np.conj(up), axis=0)) ** 2
    power = np.sum(np.abs(up) ** 2, axis=0) * np.sum(np.abs(yp) ** 2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = np.where(power > 0, cross / power, 0.0)
        rel_var = var_y / np.abs(ym) ** 2 + var_u / np.abs(um) ** 2 - 2 * np.real(cov_yu / (ym * np.conj(um)))
        h_var = np.where(ym != 0, np.abs(h) ** 2 * rel_var, var_y / np.abs(um) ** 2) / p
    # The first-order formula can dip below 0 by round-off when the noise vanishes.
    h_std = np.sqrt(np.maximum(h_var, 0.0))

    return Frf(
        f_hz=readonly(f),
        h=readonly(h),
        coherence=readonly(np.clip(coh, 0.0, 1.0)),
        h_std=readonly(h_std),
        n_averages=p,
        method="periodic",
        fs_hz=fs,
        lines=readonly(k),
        noise_var_y=readonly(var_y),
        noise_var_u=readonly(var_u),
        threshold=thr,
    )


# --------------------------------------------------------------------------- Welch


def frf_welch(
    u,
    y,
    *,
    fs_hz: float,
    nperseg: int | None = None,
    band_hz: tuple[float, float] | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    window="hann",
) -> Frf:
    """H1 FRF estimate ``Pyu / Puu`` from Welch-averaged spectra.

    Parameters
    ----------
    u, y : array_like
        Input and output (any excitation).
    fs_hz : float
        Sampling frequency (Hz).
    nperseg : int, optional
        Segment length; default ``len(u) // 8``, i.e. 15 half-overlapping segments,
        a compromise between resolution and variance.
    band_hz : (float, float), optional
        Keep only bins in ``[lo, hi]`` (Hz); DC is always dropped (detrended away).
    threshold : float, optional
        Coherence threshold of :attr:`Frf.reliable`.
    window : str or tuple, optional
        Any window :func:`scipy.signal.get_window` accepts.

    Returns
    -------
    Frf
        ``method="welch"``, with ``n_averages`` the number of segments (50 % overlap),
        coherence ``g2`` from :func:`scipy.signal.coherence` on the same segments and
        ``h_std = sqrt((1 - g2) / (n_avg g2)) |H|``: Bendat & Piersol's (2010, sec.
        9.2) random error ``sqrt((1 - g2) / (2 n_avg g2))`` of ``|H|``, and the same of
        the phase, combined into the error of the complex ``H`` like the periodic one.

    Raises
    ------
    FitError
        Non-finite data, fewer than two segments, or no bin in the band.

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import random_record
    >>> from workbench.ident import frf_welch
    >>> rec = random_record(retuned_build(), duration_s=8.0, seed=0)
    >>> h = frf_welch(rec.u, rec.y, fs_hz=rec.fs_hz, band_hz=(5.0, 30.0))
    >>> h.method, h.n_averages, round(float(h.f_hz[np.argmax(h.magnitude)]), 1)
    ('welch', 15, 6.0)
    """
    u, y = finite_pair(u, y)
    for role, a in (("input", u), ("output", y)):
        # before scipy's coherence divides by a zero spectrum (and warns on stderr)
        if a.size and np.all(a == a[0]):
            raise FitError(f"the {role} is constant: no {'excitation' if role == 'input' else 'response'} "
                           "to estimate an FRF from")
    fs = _positive("fs_hz", fs_hz)
    thr = _threshold(threshold)
    band = _band(band_hz, fs)
    n = u.size
    seg = n // 8 if nperseg is None else whole_number("nperseg", nperseg, 2)
    if seg < 2:
        raise FitError(f"only {n} samples: too short for a Welch estimate")
    overlap = seg // 2
    if n < seg + (seg - overlap):
        raise FitError(f"{n} samples give fewer than 2 segments of {seg} samples")
    try:
        win = scipy.signal.get_window(window, seg)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"unknown window {window!r} ({exc})") from None
    n_avg = 1 + (n - seg) // (seg - overlap)  # scipy's segment count, trailing partial dropped

    opts = dict(fs=fs, window=win, nperseg=seg, noverlap=overlap)
    f, puu = scipy.signal.welch(u, **opts)
    _, pyu = scipy.signal.csd(u, y, **opts)  # csd(x, y) = E[X* Y]: the H1 numerator
    _, coh = scipy.signal.coherence(u, y, **opts)

    keep = f > 0
    if band is not None:
        keep &= (f >= band[0]) & (f <= band[1])
    keep &= puu > 0
    if not keep.any():
        raise FitError("no frequency bin with input energy" + ("" if band_hz is None else " in the band"))
    f, puu, pyu, coh = f[keep], puu[keep], pyu[keep], np.clip(coh[keep], 0.0, 1.0)
    h = pyu / puu
    with np.errstate(divide="ignore", invalid="ignore"):
        # Magnitude and phase errors are each sqrt((1-g2)/(2 n g2)) (Bendat & Piersol)
        # and uncorrelated, so the complex error has twice that variance.
        h_std = np.where(coh > 0, np.sqrt((1.0 - coh) / (n_avg * coh)) * np.abs(h), np.inf)
    return Frf(
        f_hz=readonly(f),
        h=readonly(h),
        coherence=readonly(coh),
        h_std=readonly(h_std),
        n_averages=int(n_avg),
        method="welch",
        fs_hz=fs,
        threshold=thr,
    )


# --------------------------------------------------------------------------- records


def record_transient_periods(record: Record) -> int:
    """The periods to drop as transient, from ``record.meta["transient_periods"]`` (default 1),
    checked to be a whole number >= 0 (whether enough periods remain is the estimator's check)."""
    v = record.meta.get("transient_periods", 1)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        raise DataError(f"meta.transient_periods must be a whole number >= 0, got {v!r}", path=record.source)
    return int(v)


def frf_from_record(
    record: Record,
    *,
    band_hz: tuple[float, float] | None = None,
    transient_periods: int | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> Frf:
    """FRF of a record: periodic averaging if it has a period, else Welch.

    Parameters
    ----------
    record : Record
        The experiment.
    band_hz : (float, float), optional
        Band to keep (Hz); default ``record.band_hz`` (all lines if that is unset).
    transient_periods : int, optional
        Periods to drop; default ``record.meta.get("transient_periods", 1)``.
    threshold : float, optional
        Coherence threshold of :attr:`Frf.reliable`.

    Returns
    -------
    Frf

    Examples
    --------
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.ident import frf_from_record
    >>> h = frf_from_record(multisine_record(retuned_build(), n_periods=4, seed=0))
    >>> h.method, (float(h.f_hz[0]), float(h.f_hz[-1]))
    ('periodic', (5.0, 30.0))
    """
    if not isinstance(record, Record):
        raise TypeError(f"record must be a Record, got {type(record).__name__}")
    band = record.band_hz if band_hz is None else band_hz
    try:
        if record.period_samples is None:
            return frf_welch(record.u, record.y, fs_hz=record.fs_hz, band_hz=band, threshold=threshold)
        n_tr = record_transient_periods(record) if transient_periods is None else transient_periods
        return frf_periodic(
            record.u, record.y, fs_hz=record.fs_hz, period_samples=record.period_samples,
            transient_periods=n_tr, band_hz=band, threshold=threshold,
        )
    except FitError as exc:
        raise FitError(exc.problem, path=record.source) from None
