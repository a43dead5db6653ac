"""ARX models: least-squares fit, order and delay selection, simulation fit, residual tests.

Convention (MATLAB's ``arx``)::

    A(q) y[k] = B(q) u[k - nk] + e[k]
    A(q) = 1 + a1 q^-1 + ... + a_na q^-na
    B(q) = b0 + b1 q^-1 + ... + b_{nb-1} q^-(nb-1)

with ``q^-1`` the one-sample delay. Parameters are ordered ``[a1..a_na, b0..b_{nb-1}]``
everywhere (regressors, covariance). Criteria and tests follow Ljung, *System
Identification: Theory for the User*, 2nd ed., 1999 (sec. 16.4 and 16.6).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

import control
import numpy as np
import pandas as pd
import scipy.linalg
import scipy.signal
import scipy.stats

from ..data import Record
from .._checks import finite_pair, readonly, whole_number
from ..errors import DataError, FitError

__all__ = [
    "ArxModel",
    "arx",
    "arx_iv",
    "excited_band",
    "prefilter_sos",
    "fit_percent",
    "ResidualTests",
    "residual_tests",
    "ArxSelection",
    "arx_select",
    "Split",
    "split_periods",
    "CRITERIA",
]

CRITERIA = ("aic", "bic", "fpe", "validation")
# Smallest/largest singular value of the column-normalised regression matrix below
# which the fit is called rank-deficient: the parameters would keep fewer than ~7
# significant digits and are set by round-off, not by the data.
_RANK_RTOL = 1e-9
# Significance level of the residual tests (the 99 % bounds of MATLAB's resid).
_ALPHA = 0.01


def _dt(dt_s) -> float:
    v = float(dt_s)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
    return v


def _data(u, y, *, excitation: bool = True) -> tuple[np.ndarray, np.ndarray]:
    u, y = finite_pair(u, y)
    if excitation and u.size and np.all(u == u[0]):
        raise FitError("the input is constant: no excitation to fit an ARX model")
    return u, y


def _max_lag(na: int, nb: int, nk: int) -> int:
    """First sample at which every regressor exists."""
    return max(na, nk + nb - 1)


def _lagged(x: np.ndarray, lags: Iterable[int], start: int) -> np.ndarray:
    """Columns ``x[k - lag]`` for rows ``k = start .. len(x) - 1``."""
    n = x.size
    return np.column_stack([x[start - lag : n - lag] for lag in lags]) if lags else np.empty((n - start, 0))


#: Equations above which a regression is factored block by block (TSQR: the QR of each
#: block of rows stacked under the R so far) instead of as one matrix. R is the same up to
#: round-off and memory stays O(block x columns) rather than O(N x columns); smaller
#: problems (every built-in record) keep the one-matrix path and its exact results.
_BLOCKED_ABOVE = 1 << 17
#: Rows per block: a block of a few MB stays in cache, where the Householder sweeps of a
#: tall-skinny QR run (2.3 M x 33: 1.3 s in blocks of 4096 rows, 1.7 s in blocks of 65536).
_BLOCK_ROWS = 1 << 14


def _lag_block(u, y, ylags, ulags, k0: int, k1: int, out=None) -> np.ndarray:
    """``[-y[k - ylags] | u[k - ulags] | y[k]]`` for rows ``k = k0 .. k1 - 1`` (into ``out`` if given)."""
    if out is None:
        out = np.empty((k1 - k0, len(ylags) + len(ulags) + 1), order="F")
    for j, lag in enumerate(ylags):
        np.negative(y[k0 - lag : k1 - lag], out=out[:, j])
    for j, lag in enumerate(ulags, start=len(ylags)):
        out[:, j] = u[k0 - lag : k1 - lag]
    out[:, -1] = y[k0:k1]
    return out


def _factor(u, y, ylags, ulags, start: int, *, progress: bool = False) -> np.ndarray:
    """R of the QR of ``[-y lags | u lags | y]`` over rows ``start .. N - 1``, by row blocks.

    With ``p`` columns, ``R[:p-1, :p-1]`` is the R of the regression matrix ``Phi``,
    ``R[:p-1, -1] = Q'y`` and ``R[-1, -1]**2 = |y - Q Q'y|^2``, the least-squares residual.
    """
    from tqdm import tqdm

    n = y.size
    p = len(ylags) + len(ulags) + 1
    r = np.empty((0, p))
    # Fortran order: LAPACK's layout, so the QR works in place without a copy
    buf = np.empty((_BLOCK_ROWS + p, p), order="F")
    with tqdm(total=n - start, desc="ARX regression", unit="rows", unit_scale=True, disable=not progress,
              leave=False) as bar:
        for k0 in range(start, n, _BLOCK_ROWS):
            k1 = min(k0 + _BLOCK_ROWS, n)
            m = r.shape[0]
            a = buf[: m + k1 - k0]
            a[:m] = r
            _lag_block(u, y, ylags, ulags, k0, k1, out=a[m:])
            r = scipy.linalg.qr(a, mode="raw", overwrite_a=True, check_finite=False)[1]  # the economic R
            bar.update(k1 - k0)
    return r


def _fit_from_r(r: np.ndarray, n_eq: int, *, na: int, nb: int, nk: int, dt: float) -> ArxModel | None:
    """The ARX fit from the augmented R of :func:`_factor` (columns ``[-y lags | u lags | y]``); None if rank-deficient.

    The same estimate, rank test and covariance as the one-matrix path: the singular values
    of ``R diag(1/scale)`` are those of the column-normalised regression matrix.
    """
    d = na + nb
    scale = np.linalg.norm(r[:, :d], axis=0)  # |Phi e_j| = |R e_j|, Q being orthonormal
    if np.any(scale == 0):
        return None
    r_n = np.triu(r[:d, :d]) / scale
    qty = r[:d, d]
    theta_n, _, rank, sv = np.linalg.lstsq(r_n, qty, rcond=None)
    if rank < d or sv[-1] < _RANK_RTOL * sv[0]:
        return None
    theta = theta_n / scale
    resid_perp = float(r[d, d]) ** 2 if r.shape[0] > d else 0.0
    ssr = resid_perp + float(np.sum((qty - r_n @ theta_n) ** 2))
    return _model(theta, r_n, scale, ssr / (n_eq - d), n_eq, na=na, nb=nb, nk=nk, dt=dt)


def _model(theta, r_n, scale, noise_var: float, n_eq: int, *, na: int, nb: int, nk: int, dt: float) -> ArxModel:
    """The ARX model of ``theta``, its covariance from R of the normalised regression:
    (Φ'Φ)⁻¹ = R⁻¹R⁻ᵀ, without squaring the condition number."""
    r_inv = scipy.linalg.solve_triangular(r_n, np.eye(theta.size))
    cov = noise_var * (r_inv @ r_inv.T) / np.outer(scale, scale)
    return ArxModel(
        na=na, nb=nb, nk=nk,
        a=readonly(np.concatenate([[1.0], theta[:na]]), dtype=float),
        b=readonly(theta[na:], dtype=float),
        dt_s=dt, noise_var=noise_var, cov=readonly(cov, dtype=float), n_samples=int(n_eq),
    )


def _rank_error(na: int, nb: int, nk: int) -> FitError:
    return FitError(
        f"the regression matrix of ARX(na={na}, nb={nb}, nk={nk}) is rank-deficient: "
        "the input does not excite the model enough (or the orders are too high)"
    )


class _GridFactor(NamedTuple):
    """The augmented R of a selection grid's largest regression (columns ``[-y 1..n_y | u 0..n_u-1 | y]``)."""

    r: np.ndarray
    start: int
    n_y: int
    n_u: int


def _fit_from_grid(g: _GridFactor, u: np.ndarray, y: np.ndarray, *, na: int, nb: int, nk: int,
                   dt: float) -> ArxModel:
    """``arx(u, y, na=, nb=, nk=)`` from the grid's factor: the candidate's columns of R, with
    the few rows before the grid's common start (where this candidate's regressors already
    exist) stacked under them. Equal to :func:`arx` up to round-off, at the cost of a QR of
    ``n_y + n_u + 1`` rows instead of one over all samples."""
    start = _max_lag(na, nb, nk)
    cols = np.r_[0:na, g.n_y + nk : g.n_y + nk + nb, g.r.shape[1] - 1]
    extra = _lag_block(u, y, range(1, na + 1), range(nk, nk + nb), start, g.start)
    r = np.linalg.qr(np.vstack([g.r[:, cols], extra]), mode="r")
    m = _fit_from_r(r, y.size - start, na=na, nb=nb, nk=nk, dt=dt)
    if m is None:
        raise _rank_error(na, nb, nk)
    return m


# --------------------------------------------------------------------------- model


@dataclass(frozen=True, eq=False)
class ArxModel:
    """A discrete ARX model ``A(q) y[k] = B(q) u[k - nk] + e[k]``.

    Attributes
    ----------
    na, nb, nk : int
        Orders of A and B and the input delay (samples).
    a : ndarray
        ``[1, a1, ..., a_na]``.
    b : ndarray
        ``[b0, ..., b_{nb-1}]``.
    dt_s : float
        Sampling interval (s).
    noise_var : float
        Variance of ``e``: residual sum of squares over ``n_samples - na - nb``.
    cov : ndarray
        Parameter covariance ``noise_var (Phi' Phi)^-1``, order ``[a1..a_na, b0..]``.
    n_samples : int
        Equations (rows of the regression matrix) used in the fit.
    """

    na: int
    nb: int
    nk: int
    a: np.ndarray
    b: np.ndarray
    dt_s: float
    noise_var: float
    cov: np.ndarray
    n_samples: int

    @property
    def n_params(self) -> int:
        """``na + nb``."""
        return self.na + self.nb

    @property
    def params(self) -> np.ndarray:
        """``[a1..a_na, b0..b_{nb-1}]``, the order of :attr:`cov`."""
        return np.concatenate([self.a[1:], self.b])

    @property
    def std(self) -> np.ndarray:
        """Standard deviations of :attr:`params`."""
        return np.sqrt(np.diag(self.cov))

    @property
    def max_lag(self) -> int:
        """``max(na, nk + nb - 1)``: samples of history one prediction needs."""
        return _max_lag(self.na, self.nb, self.nk)

    @property
    def b_delayed(self) -> np.ndarray:
        """``q^-nk B(q)`` as ``[0]*nk + b``, coefficients of ``q^0, q^-1, ...``."""
        return np.concatenate([np.zeros(self.nk), self.b])

    def predict(self, u, y) -> np.ndarray:
        """One-step-ahead prediction ``y_hat[k] = (1 - A(q)) y[k] + B(q) u[k - nk]``.

        Parameters
        ----------
        u, y : array_like
            Measured input and output.

        Returns
        -------
        ndarray
            Same length as ``y``; the first :attr:`max_lag` samples take the signals
            before sample 0 as zero.
        """
        u, y = _data(u, y, excitation=False)
        return scipy.signal.lfilter(np.concatenate([[0.0], -self.a[1:]]), [1.0], y) + scipy.signal.lfilter(
            self.b_delayed, [1.0], u
        )

    def simulate(self, u, *, y0=None, fit_initial_to=None) -> np.ndarray:
        """Pure simulation ``y = q^-nk B(q) / A(q) u`` (no measured outputs fed back).

        Parameters
        ----------
        u : array_like
            Input.
        y0 : array_like, optional
            The first ``na`` outputs (e.g. measured ones) to continue from, with the
            input before sample 0 taken as zero.
        fit_initial_to : array_like, optional
            Measured output over the first samples of ``u`` (at least
            ``max_lag + 1``): the initial state is the least-squares fit of the free
            response to it, as MATLAB's ``compare`` does by default, so data that
            start in steady state are not judged on a start-up transient.

        Returns
        -------
        ndarray
            Simulated output, same length as ``u``; with neither option the system
            is at rest before sample 0.
        """
        u = np.asarray(u, dtype=float)
        if u.ndim != 1:
            raise ValueError(f"u must be 1-D, got shape {u.shape}")
        if y0 is not None and fit_initial_to is not None:
            raise ValueError("give y0 or fit_initial_to, not both")
        bd = self.b_delayed
        if fit_initial_to is not None:
            return _simulate_fitted_state(bd, self.a, u, np.asarray(fit_initial_to, dtype=float))
        if y0 is None or self.na == 0:
            return scipy.signal.lfilter(bd, self.a, u)
        y0 = np.asarray(y0, dtype=float).ravel()
        if y0.size != self.na:
            raise ValueError(f"y0 must hold na = {self.na} outputs, got {y0.size}")
        m = self.na
        if u.size <= m:
            return y0[: u.size].copy()
        # lfiltic turns past outputs/inputs (newest first) into the filter state.
        zi = scipy.signal.lfiltic(bd, self.a, y=y0[::-1], x=u[m - 1 :: -1])
        rest, _ = scipy.signal.lfilter(bd, self.a, u[m:], zi=zi)
        return np.concatenate([y0, rest])

    def to_tf(self) -> control.TransferFunction:
        """The model ``q^-nk B / A`` as a python-control discrete transfer function."""
        bd = self.b_delayed
        n = max(bd.size, self.a.size)
        # Coefficients of z^0, z^-1, ... equal those of z^(n-1), ..., z^0 after
        # multiplying numerator and denominator by z^(n-1).
        num = np.pad(bd, (0, n - bd.size))
        den = np.pad(self.a, (0, n - self.a.size))
        return control.tf(num, den, self.dt_s)

    def frequency_response(self, f_hz) -> np.ndarray:
        """Complex response ``q^-nk B / A`` at ``q = exp(j 2 pi f dt_s)``."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        _, h = scipy.signal.freqz(self.b_delayed, self.a, worN=f, fs=1.0 / self.dt_s)
        return h


def arx_iv(u, y, *, na: int, nb: int, nk: int, dt_s: float, iterations: int = 2) -> ArxModel:
    """Instrumental-variable ARX estimate, in the spirit of MATLAB's ``iv4`` (Ljung 1999, sec. 15.3).

    Equation-error least squares is biased when the noise is not ``e/A`` (output noise,
    a coloured disturbance); instruments correlated with the input but not with the noise
    remove the bias:

    1. basic IV: instruments the delayed inputs ``u[k-nk .. k-nk-nb-na+1]`` (uncorrelated with
       any noise, no model needed; an equation-error LS start can be so biased by output
       noise that its simulated output is a poor instrument); ``theta = (Z'Phi)^-1 Z'y``;
    2. instruments ``z = [-x[k-1..k-na], u[k-nk..]]`` with ``x = q^-nk B/A u`` the noise-free
       simulated output of the current estimate;
    3. an AR model ``L`` of order ``na + nb`` of the equation error ``A y - B u`` is fitted
       and ``u``, ``y`` and ``x`` are filtered by ``L`` (it whitens the error, the optimal
       prefilter of the IV estimate), and step 2 is repeated;

    steps 2-3 ``iterations`` times after step 1. A step whose A(q) is unstable is not taken (the
    instruments would diverge). ``noise_var`` is the equation error's variance and ``cov``
    the IV covariance ``s^2 (Z'Phi)^-1 Z'Z (Phi'Z)^-1`` of the last step.

    Parameters
    ----------
    u, y : array_like
        Input and output samples (1-D, the same length).
    na, nb, nk : int
        Orders of A(q) and B(q) and the input delay (samples).
    dt_s : float
        Sample period (s), stored with the model.
    iterations : int, optional
        Passes of steps 2-3.

    Returns
    -------
    ArxModel
    """
    na, nb, nk = whole_number("na", na, 0), whole_number("nb", nb, 1), whole_number("nk", nk, 0)
    it = whole_number("iterations", iterations, 1)
    m = arx(u, y, na=na, nb=nb, nk=nk, dt_s=dt_s)
    if na == 0:  # no output regressor: LS is already consistent
        return m
    u, y = _data(u, y)
    start = _max_lag(na, nb, nk)
    d = na + nb
    ylags, ulags = range(1, na + 1), range(nk, nk + nb)
    filt = np.ones(1)
    x = None  # the first instruments: delayed inputs (basic IV), no model needed
    for _ in range(it + 1):
        uf, yf = (scipy.signal.lfilter(filt, [1.0], v) for v in (u, y))
        s0 = start + na + filt.size - 1  # rows where the filtered (and extra-delayed) lags are defined
        phi = np.hstack([-_lagged(yf, ylags, s0), _lagged(uf, ulags, s0)])
        if x is None:
            z = _lagged(uf, range(nk, nk + nb + na), s0)
        else:
            xf = scipy.signal.lfilter(filt, [1.0], x)
            z = np.hstack([-_lagged(xf, ylags, s0), _lagged(uf, ulags, s0)])
        zphi = z.T @ phi
        try:
            theta = np.linalg.solve(zphi, z.T @ yf[s0:])
        except np.linalg.LinAlgError:
            break
        a_new = np.concatenate([[1.0], theta[:na]])
        if np.max(np.abs(np.roots(a_new))) >= 1.0:
            break
        e = yf[s0:] - phi @ theta
        noise_var = float(e @ e) / (e.size - d)
        zi = np.linalg.inv(zphi)
        cov = noise_var * zi @ (z.T @ z) @ zi.T
        m = ArxModel(na=na, nb=nb, nk=nk, a=readonly(a_new, dtype=float), b=readonly(theta[na:], dtype=float), dt_s=m.dt_s,
                     noise_var=noise_var, cov=readonly(cov, dtype=float), n_samples=int(e.size))
        x = scipy.signal.lfilter(m.b_delayed, m.a, u)
        # the equation error of the new model on the unfiltered data, and its AR whitening filter
        w = scipy.signal.lfilter(m.a, [1.0], y) - scipy.signal.lfilter(m.b_delayed, [1.0], u)
        w = w[start:]
        p = d
        if w.size > 10 * p:
            lag = np.column_stack([w[p - j : w.size - j] for j in range(1, p + 1)])
            c = np.linalg.lstsq(lag, w[p:], rcond=None)[0]
            cand = np.concatenate([[1.0], -c])
            filt = cand if np.max(np.abs(np.roots(cand))) < 1.0 else np.ones(1)
    return m


def excited_band(u, *, fs_hz: float, band_hz=None) -> tuple[float, float] | None:
    """The input's excited band (Hz): ``band_hz`` if given (the sidecar's), else where the
    input's Welch spectrum lies within :data:`EXCITED_DB` dB of its peak.

    None when that is (nearly) the whole band from DC to 0.8 Nyquist: nothing to prefilter.

    Parameters
    ----------
    u : array_like
        The input samples.
    fs_hz : float
        Sampling rate (Hz).
    band_hz : tuple of float or None, optional
        A known band (Hz), returned as it is.

    Returns
    -------
    tuple of float or None
        ``(lo, hi)`` in Hz.
    """
    if band_hz is not None:
        lo, hi = (float(v) for v in band_hz)
        return (lo, hi)
    u = np.asarray(u, dtype=float)
    f, p = scipy.signal.welch(u - u.mean(), fs=fs_hz, nperseg=min(u.size, 2048))
    if not np.any(p > 0):
        return None
    on = p >= 10 ** (-EXCITED_DB / 10) * p.max()
    lo, hi = float(f[on].min()), float(f[on].max())
    if lo <= 2 * f[1] and hi >= 0.8 * fs_hz / 2:
        return None
    return (lo, hi)


#: Spectrum level (dB below the peak) that still counts as excited (:func:`excited_band`).
EXCITED_DB = 20.0
#: The prefilter passes the excited band widened by this factor at each end (its edges
#: then sit in the flat part of the Butterworth response).
PREFILTER_MARGIN = 1.5


def prefilter_sos(band_hz, *, fs_hz: float, order: int = 4) -> tuple[np.ndarray, tuple[float, float]]:
    """Butterworth band-pass (second-order sections) over the excited band widened by
    :data:`PREFILTER_MARGIN`, a low-pass if it reaches 0, a high-pass if it reaches 0.45 fs;
    returns ``(sos, (lo, hi))`` with the band edges used (0 or Nyquist where open).

    Applied (causally, from the same state) to input and output alike, it leaves ``y = G u``
    unchanged and removes the unexcited band, where equation-error LS would otherwise fit
    the noise (Ljung 1999, sec. 14.4).

    Parameters
    ----------
    band_hz : tuple of float
        The excited band ``(lo, hi)`` (Hz).
    fs_hz : float
        Sampling rate (Hz).
    order : int, optional
        Butterworth order of each edge.

    Returns
    -------
    tuple
        ``(sos, (lo, hi))``.
    """
    lo, hi = band_hz[0] / PREFILTER_MARGIN, band_hz[1] * PREFILTER_MARGIN
    nyq = fs_hz / 2
    if hi >= 0.9 * nyq and lo <= 0:
        raise ValueError("the band covers everything: no prefilter")
    if hi >= 0.9 * nyq:
        return scipy.signal.butter(order, lo, btype="highpass", fs=fs_hz, output="sos"), (lo, nyq)
    if lo <= 0:
        return scipy.signal.butter(order, hi, btype="lowpass", fs=fs_hz, output="sos"), (0.0, hi)
    return scipy.signal.butter(order, [lo, hi], btype="bandpass", fs=fs_hz, output="sos"), (lo, hi)


def _simulate_fitted_state(b: np.ndarray, a: np.ndarray, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Simulate ``b/a`` on ``u`` from the initial filter state that best fits ``y``.

    The output is linear in lfilter's state ``zi``: zero-state response plus
    ``F zi``, with ``F``'s columns the free responses to unit states, so the state
    is a linear least-squares fit (scipy has no routine for this).
    """
    if y.ndim != 1:
        raise ValueError(f"fit_initial_to must be 1-D, got shape {y.shape}")
    n_state = max(a.size, b.size) - 1
    n = min(y.size, u.size)
    if n < n_state + 1:
        raise ValueError(f"fit_initial_to needs at least {n_state + 1} samples, got {y.size}")
    if not np.all(np.isfinite(y[:n])):
        raise FitError("fit_initial_to has non-finite values")
    with np.errstate(all="ignore"):  # unstable candidates in a grid search may overflow
        forced = scipy.signal.lfilter(b, a, u)
        if n_state == 0:
            return forced
        if u.size > _FREE_CUT_ABOVE:
            free = _decaying_free_response(b, a, n_state, u.size)
        else:
            # One lfilter call: row i is the free response from the unit state e_i.
            free = scipy.signal.lfilter(b, a, np.zeros((n_state, u.size)), axis=-1, zi=np.eye(n_state))[0].T
        if not (np.all(np.isfinite(forced)) and np.all(np.isfinite(free))):
            return np.full(u.size, np.nan)
        m = min(n, free.shape[0])  # past the free response's end it is zero: those rows do not move zi
        zi = np.linalg.lstsq(free[:m], y[:m] - forced[:m], rcond=None)[0]
    out = forced.copy()
    out[: free.shape[0]] += free @ zi
    return out


#: The free response is cut where its state has fallen this far below the unit start:
#: what is left is 1e-200 of the output, far below round-off, and computing it would run
#: into subnormal numbers (below 1e-308), each costing about a hundred normal multiplies
#: (a filter's recursion can stay subnormal forever instead of reaching zero).
_FREE_DECAY = 1e-200
#: Samples above which the free response is cut: the subnormal tail starts after about
#: 20 000 samples for the knee's slowest poles (radius 0.96); below this size (every
#: built-in record) the one-call path and its exact results are kept.
_FREE_CUT_ABOVE = 1 << 15
#: Samples per chunk: the most that can overshoot into subnormals (pole radius 0.5 falls
#: 108 decades, 1e-200 to 1e-308, in 360 samples; 0.96 in 6300).
_FREE_CHUNK = 2048


def _decaying_free_response(b: np.ndarray, a: np.ndarray, n_state: int, n: int) -> np.ndarray:
    """Free responses of ``b/a`` from the unit states (``(m, n_state)``, ``m <= n``), cut where decayed.

    Chunk by chunk, carrying the filter state; stops once the state (which fixes all that
    follows) is below :data:`_FREE_DECAY` (the rest is taken as zero). A filter that does
    not decay (unstable or marginal) is computed over all ``n`` samples, as before.
    """
    parts, zi, done = [], np.eye(n_state), 0
    while done < n:
        k = min(_FREE_CHUNK, n - done)
        out, zi = scipy.signal.lfilter(b, a, np.zeros((n_state, k)), axis=-1, zi=zi)
        parts.append(out)
        done += k
        if not (np.all(np.isfinite(out)) and np.all(np.isfinite(zi))):
            break  # diverged: the caller returns NaN
        if float(np.max(np.abs(zi))) < _FREE_DECAY:
            break
    return np.concatenate(parts, axis=1).T


# --------------------------------------------------------------------------- fitting


def _solve(phi: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Least squares on column-normalised ``phi``; None if rank-deficient.

    Returns ``(theta, residual, scale)`` with ``phi[:, j] = phi_n[:, j] * scale[j]``.
    """
    scale = np.linalg.norm(phi, axis=0)
    if np.any(scale == 0):
        return None
    # Normalised columns make the rank test independent of units (m vs A).
    theta_n, _, rank, sv = np.linalg.lstsq(phi / scale, target, rcond=None)
    if rank < phi.shape[1] or sv[-1] < _RANK_RTOL * sv[0]:
        return None
    theta = theta_n / scale
    return theta, target - phi @ theta, scale


def arx(u, y, *, na: int, nb: int, nk: int, dt_s: float) -> ArxModel:
    """Least-squares ARX fit.

    Parameters
    ----------
    u, y : array_like
        Input and output, equally long, finite.
    na : int
        Order of A (``>= 0``).
    nb : int
        Number of B coefficients (``>= 1``).
    nk : int
        Input delay (samples, ``>= 0``).
    dt_s : float
        Sampling interval (s).

    Returns
    -------
    ArxModel
        Fitted on rows ``k = max(na, nk + nb - 1) .. N - 1``, where all regressors
        exist.

    Raises
    ------
    FitError
        Non-finite data, a constant input, fewer equations than parameters + 1, or a
        rank-deficient regression matrix.

    Examples
    --------
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.ident.arx import arx, fit_percent
    >>> rec = multisine_record(retuned_build(), n_periods=4, seed=0)
    >>> m = arx(rec.u, rec.y, na=2, nb=3, nk=7, dt_s=rec.dt_s)
    >>> [round(float(a), 2) for a in m.a]
    [1.0, -1.92, 0.93]
    >>> round(fit_percent(rec.y[2000:], m.simulate(rec.u)[2000:]), 1)  # free run, after the transient period
    96.0
    """
    na, nb, nk = whole_number("na", na, 0), whole_number("nb", nb, 1), whole_number("nk", nk, 0)
    dt = _dt(dt_s)
    u, y = _data(u, y)
    start = _max_lag(na, nb, nk)
    d = na + nb
    n_eq = y.size - start
    if n_eq <= d:
        raise FitError(
            f"{y.size} samples give {max(n_eq, 0)} equations for {d} parameters "
            f"(na={na}, nb={nb}, nk={nk}); need at least {start + d + 1} samples"
        )
    if n_eq > _BLOCKED_ABOVE:
        m = _fit_from_r(_factor(u, y, range(1, na + 1), range(nk, nk + nb), start), n_eq, na=na, nb=nb, nk=nk, dt=dt)
        if m is None:
            raise _rank_error(na, nb, nk)
        return m
    phi = np.hstack([-_lagged(y, range(1, na + 1), start), _lagged(u, range(nk, nk + nb), start)])
    solved = _solve(phi, y[start:])
    if solved is None:
        raise _rank_error(na, nb, nk)
    theta, resid, scale = solved
    r = np.linalg.qr(phi / scale, mode="r")
    return _model(theta, r, scale, float(resid @ resid) / (n_eq - d), n_eq, na=na, nb=nb, nk=nk, dt=dt)


def fit_percent(y, y_hat) -> float:
    """NRMSE fit ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)`` (MATLAB ``compare``).

    100 is a perfect match, 0 no better than the mean of ``y``; it can be negative.

    Parameters
    ----------
    y : array_like
        Measured output.
    y_hat : array_like
        Model output, the same shape.

    Returns
    -------
    float
        The fit (%).

    Raises
    ------
    FitError
        ``y`` is constant (the fit is undefined) or either array is non-finite.
    """
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    if y.shape != y_hat.shape:
        raise ValueError(f"y and y_hat differ in shape ({y.shape} and {y_hat.shape})")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(y_hat))):
        raise FitError("non-finite values in y or y_hat: the fit is undefined")
    ref = np.linalg.norm(y - y.mean())
    if ref == 0:
        raise FitError("the output is constant: the fit is undefined")
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / ref))


# --------------------------------------------------------------------------- residuals


def _correlation_lags(x: np.ndarray, z: np.ndarray, lags) -> np.ndarray:
    """``sum_k x[k + lag] z[k]`` for each lag: ``scipy.signal.correlate(x, z)`` at those lags only."""
    n = x.size
    return np.array([x[lag:] @ z[: n - lag] if lag >= 0 else x[: n + lag] @ z[-lag:] for lag in lags])


@dataclass(frozen=True, eq=False)
class ResidualTests:
    """Whiteness and input-independence of the one-step prediction errors.

    Attributes
    ----------
    max_lag : int
        Largest lag ``M`` tested.
    n_samples : int
        Residuals used (rows where every regressor exists).
    autocorr : ndarray
        Normalised residual autocorrelation at lags ``1..M``.
    crosscorr : ndarray
        Normalised correlation of ``e[k]`` with ``u[k - tau]`` for
        ``tau = -M..M`` (positive: the input leads).
    bound : float
        99 % confidence bound ``2.58 / sqrt(n_samples)`` of each correlation.
    whiteness_p : float
        p-value of the Ljung-Box statistic ``N (N+2) sum r(tau)^2 / (N - tau)``
        against chi-square with ``M`` degrees of freedom.
    independence_p : float
        p-value of ``N r_eu' R_u^-1 r_eu`` (``R_u`` the Toeplitz matrix of the
        input's autocorrelation) against chi-square with ``rank(R_u)`` degrees of
        freedom (Ljung 1999, sec. 16.6), valid for any input spectrum.
    white, independent : bool
        The p-values are at least 0.01.
    """

    max_lag: int
    n_samples: int
    autocorr: np.ndarray
    crosscorr: np.ndarray
    bound: float
    whiteness_p: float
    independence_p: float
    white: bool
    independent: bool

    @property
    def crosscorr_lags(self) -> np.ndarray:
        """Lags of :attr:`crosscorr`, ``-max_lag..max_lag``."""
        return np.arange(-self.max_lag, self.max_lag + 1)


def residual_tests(model: ArxModel, u, y, *, max_lag: int = 25) -> ResidualTests:
    """Residual analysis of ``model`` on data ``(u, y)`` (MATLAB ``resid``).

    Parameters
    ----------
    model : ArxModel
        The model to check.
    u, y : array_like
        Data (estimation or validation).
    max_lag : int, optional
        Largest lag ``M`` of the correlations.

    Returns
    -------
    ResidualTests

    Raises
    ------
    FitError
        Non-finite data, or fewer than ``4 M`` residuals.
    """
    m = whole_number("max_lag", max_lag, 1)
    u, y = _data(u, y, excitation=False)
    start = model.max_lag
    e = (y - model.predict(u, y))[start:]
    n = e.size
    if n < 4 * m:
        raise FitError(f"{n} residuals are too few for correlations up to lag {m} (need {4 * m})")
    e = e - e.mean()
    v = u[start:] - u[start:].mean()
    ee, vv = float(e @ e), float(v @ v)
    if ee == 0 or vv == 0:
        raise FitError("residuals or input are identically constant: correlations undefined")
    if n > _BLOCKED_ABOVE:
        # only 4M + 2 lags are needed: direct sums, O(N M), instead of the full FFT correlation
        # (O(N log N) time and several N-point complex arrays of memory)
        r_e = _correlation_lags(e, e, range(1, m + 1)) / ee
        r_eu = _correlation_lags(e, v, range(-m, m + 1)) / math.sqrt(ee * vv)
        r_u = _correlation_lags(v, v, range(0, 2 * m + 1)) / vv
    else:
        mid = n - 1  # index of lag 0 in a 'full' correlation
        r_e = scipy.signal.correlate(e, e, mode="full")[mid + 1 : mid + m + 1] / ee
        r_eu = scipy.signal.correlate(e, v, mode="full")[mid - m : mid + m + 1] / math.sqrt(ee * vv)
        r_u = scipy.signal.correlate(v, v, mode="full")[mid : mid + 2 * m + 1] / vv

    q_lb = n * (n + 2) * float(np.sum(r_e**2 / (n - np.arange(1, m + 1))))
    p_white = float(scipy.stats.chi2.sf(q_lb, m))
    # With white e, cov(r_eu) = R_u / N; pinvh and its rank cope with inputs (e.g.
    # band-limited multisines) whose autocorrelation matrix is nearly singular.
    r_u_inv, rank = scipy.linalg.pinvh(scipy.linalg.toeplitz(r_u), return_rank=True)
    q_x = n * float(r_eu @ r_u_inv @ r_eu)
    p_indep = float(scipy.stats.chi2.sf(q_x, rank))
    return ResidualTests(
        max_lag=m, n_samples=int(n), autocorr=readonly(r_e, dtype=float), crosscorr=readonly(r_eu, dtype=float),
        bound=float(scipy.stats.norm.ppf(1 - _ALPHA / 2) / math.sqrt(n)),
        whiteness_p=p_white, independence_p=p_indep,
        white=p_white >= _ALPHA, independent=p_indep >= _ALPHA,
    )


# --------------------------------------------------------------------------- selection


@dataclass(frozen=True, eq=False)
class ArxSelection:
    """Result of an ARX order/delay search.

    Attributes
    ----------
    best : ArxModel
        The selected structure, refitted on all rows where its regressors exist.
    table : pandas.DataFrame
        One row per candidate: ``na, nb, nk, n_params, loss`` (``V``, mean squared
        prediction error on the common rows), ``aic, bic, fpe`` and
        ``val_fit_percent`` (NaN without validation data). Rank-deficient
        candidates have NaN criteria.
    criterion : str
        ``"aic"``, ``"bic"``, ``"fpe"`` or ``"validation"``.
    n_samples : int
        Common number of equations ``N`` behind every candidate's criteria.
    """

    best: ArxModel
    table: pd.DataFrame
    criterion: str
    n_samples: int


def _grid(name: str, values, minimum: int) -> list[int]:
    if isinstance(values, (int, np.integer)) and not isinstance(values, bool):
        values = [values]
    out = sorted({whole_number(name, v, minimum) for v in values})
    if not out:
        raise ValueError(f"{name} grid is empty")
    return out


def arx_select(
    u,
    y,
    *,
    dt_s: float,
    na=range(1, 5),
    nb=range(1, 5),
    nk=range(0, 15),
    criterion: str = "aic",
    u_val=None,
    y_val=None,
    progress: bool = False,
) -> ArxSelection:
    """Fit every ARX structure of a grid and pick one by a criterion.

    Parameters
    ----------
    u, y : array_like
        Estimation data.
    dt_s : float
        Sampling interval (s).
    na, nb, nk : int or iterable of int
        Candidate orders and delays.
    criterion : {"aic", "bic", "fpe", "validation"}, optional
        Minimum ``N ln V + 2 d``, ``N ln V + d ln N`` or ``V (1 + d/N) / (1 - d/N)``
        (Ljung 1999, sec. 16.4; ``V`` the mean squared prediction error, ``d =
        na + nb``), or maximum simulation fit on the validation data.
    u_val, y_val : array_like, optional
        Validation data: each candidate is simulated on ``u_val`` from the initial
        state fitted to ``y_val`` (``simulate(u_val, fit_initial_to=y_val)``) and
        scored with :func:`fit_percent`. Required for ``"validation"``.
    progress : bool, optional
        A progress bar on stderr over the factorisation and the candidates.

    Returns
    -------
    ArxSelection

    Raises
    ------
    FitError
        Bad data (see :func:`arx`), too few samples for the largest lag, or no
        candidate with a full-rank regression.

    Notes
    -----
    All candidates use the same rows ``k >= max(max na, max nk + max nb - 1)`` so
    that their criteria compare like with like; the regression matrix of the
    largest structure is factored once and each candidate takes a column subset.

    Examples
    --------
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.ident import arx_select
    >>> rec = multisine_record(retuned_build(), n_periods=4, seed=0)
    >>> sel = arx_select(rec.u, rec.y, dt_s=1e-3, na=[2], nb=[2, 3], nk=range(5, 10))
    >>> sel.best.na, sel.best.nb, sel.best.nk
    (2, 3, 9)
    """
    return _select(u, y, dt_s=dt_s, na=na, nb=nb, nk=nk, criterion=criterion, u_val=u_val, y_val=y_val,
                   progress=progress)[0]


def _select(u, y, *, dt_s, na, nb, nk, criterion, u_val, y_val, progress) -> tuple[ArxSelection, _GridFactor | None]:
    """:func:`arx_select`, also returning the grid's factor when the blocked path made one."""
    from tqdm import tqdm

    dt = _dt(dt_s)
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {', '.join(map(repr, CRITERIA))}, got {criterion!r}")
    na_grid, nb_grid, nk_grid = _grid("na", na, 0), _grid("nb", nb, 1), _grid("nk", nk, 0)
    u, y = _data(u, y)
    has_val = u_val is not None or y_val is not None
    if has_val:
        if u_val is None or y_val is None:
            raise ValueError("give both u_val and y_val, or neither")
        u_val, y_val = _data(u_val, y_val)
        if np.all(y_val == y_val[0]):
            raise FitError("the validation output is constant: the fit is undefined")
    elif criterion == "validation":
        raise ValueError("criterion='validation' needs u_val and y_val")

    start = max(max(na_grid), max(nk_grid) + max(nb_grid) - 1)
    n_eq = y.size - start
    d_max = max(na_grid) + max(nb_grid)
    if n_eq <= d_max:
        raise FitError(
            f"{y.size} samples give {max(n_eq, 0)} equations at the grid's largest lag {start}; "
            f"need at least {start + d_max + 1}"
        )
    n_y, n_u = max(na_grid), max(nk_grid) + max(nb_grid)
    # One thin QR of the largest regression matrix, Phi = Q R: every candidate's
    # columns are Phi_S = Q R_S, so its least squares reduces to the small problem
    # min |Q'y - R_S theta| plus the fixed |y - Q Q'y|^2, with the same conditioning
    # as the full problem (no normal equations). Columns are normalised for the rank test.
    grid = None
    if n_eq > _BLOCKED_ABOVE:
        # by row blocks: R of [Phi | y] holds Q'y and |y - Q Q'y| too, and no N x columns matrix is formed
        r_aug = _factor(u, y, range(1, n_y + 1), range(0, n_u), start, progress=progress)
        grid = _GridFactor(r=r_aug, start=start, n_y=n_y, n_u=n_u)
        p = n_y + n_u
        scale = np.linalg.norm(r_aug[:, :p], axis=0)
        scale[scale == 0] = 1.0
        r = np.triu(r_aug[:p, :p]) / scale
        qty = r_aug[:p, p]
        ssr_perp = float(r_aug[p, p]) ** 2
    else:
        phi = np.hstack([-_lagged(y, range(1, n_y + 1), start), _lagged(u, range(0, n_u), start)])
        target = y[start:]
        scale = np.linalg.norm(phi, axis=0)
        scale[scale == 0] = 1.0  # an all-zero column leaves R_S singular: caught below
        q, r = np.linalg.qr(phi / scale)
        qty = q.T @ target
        ssr_perp = float(np.sum((target - q @ qty) ** 2))
        del q, phi
    if has_val:
        val_ref = np.linalg.norm(y_val - y_val.mean())

    rows = []
    structures = [(a, b, k) for a in na_grid for b in nb_grid for k in nk_grid]
    for a_order, b_order, delay in tqdm(structures, desc="ARX structures", unit="model", leave=False,
                                        disable=not (progress and has_val)):
        d = a_order + b_order
        cols = np.r_[0:a_order, n_y + delay : n_y + delay + b_order]
        r_s = r[:, cols]
        theta_n, _, rank, sv = np.linalg.lstsq(r_s, qty, rcond=None)
        row = dict(na=a_order, nb=b_order, nk=delay, n_params=d, loss=np.nan,
                   aic=np.nan, bic=np.nan, fpe=np.nan, val_fit_percent=np.nan)
        if rank == d and sv[-1] >= _RANK_RTOL * sv[0]:
            theta = theta_n / scale[cols]
            v = (ssr_perp + float(np.sum((qty - r_s @ theta_n) ** 2))) / n_eq
            log_v = math.log(v) if v > 0 else -math.inf  # V = 0: noise-free data
            row.update(
                loss=v,
                aic=n_eq * log_v + 2 * d,
                bic=n_eq * log_v + d * math.log(n_eq),
                fpe=v * (1 + d / n_eq) / (1 - d / n_eq),
            )
            if has_val:
                a_poly = np.concatenate([[1.0], theta[:a_order]])
                b_poly = np.concatenate([np.zeros(delay), theta[a_order:]])
                y_sim = _simulate_fitted_state(b_poly, a_poly, u_val, y_val)
                with np.errstate(all="ignore"):  # a diverging candidate scores -inf
                    err = np.linalg.norm(y_val - y_sim)
                row["val_fit_percent"] = 100.0 * (1.0 - err / val_ref) if np.isfinite(err) else -np.inf
        rows.append(row)

    table = pd.DataFrame(rows, columns=["na", "nb", "nk", "n_params", "loss", "aic", "bic", "fpe", "val_fit_percent"])
    score = table["val_fit_percent"] if criterion == "validation" else -table[criterion]
    if score.isna().all():
        raise FitError("no ARX candidate could be fitted: every regression matrix is rank-deficient")
    pick = table.loc[score.fillna(-np.inf).idxmax()]
    structure = dict(na=int(pick.na), nb=int(pick.nb), nk=int(pick.nk))
    best = arx(u, y, dt_s=dt, **structure) if grid is None else _fit_from_grid(grid, u, y, dt=dt, **structure)
    return ArxSelection(best=best, table=table, criterion=criterion, n_samples=int(n_eq)), grid


# --------------------------------------------------------------------------- records


class Split(NamedTuple):
    """Estimation and validation parts of a periodic record."""

    u_est: np.ndarray
    y_est: np.ndarray
    u_val: np.ndarray
    y_val: np.ndarray


def split_periods(record: Record, *, estimation_periods: int, transient_periods: int = 1) -> Split:
    """Split a periodic record: drop transient periods, estimate on the next ones,
    validate on the rest.

    Parameters
    ----------
    record : Record
        A record with ``period_samples`` set.
    estimation_periods : int
        Periods for estimation, right after the transient.
    transient_periods : int, optional
        Leading periods to drop.

    Returns
    -------
    Split
        ``(u_est, y_est, u_val, y_val)``; validation is every remaining period.

    Raises
    ------
    DataError
        The record is not periodic or has too few periods for the split.
    """
    if not isinstance(record, Record):
        raise TypeError(f"record must be a Record, got {type(record).__name__}")
    n_est = whole_number("estimation_periods", estimation_periods, 1)
    n_tr = whole_number("transient_periods", transient_periods, 0)
    if record.period_samples is None:
        raise DataError("record has no period_samples: cannot split it into periods", path=record.source)
    n_per, total = record.period_samples, record.n_periods
    if n_tr + n_est >= total:
        raise DataError(
            f"record has {total} periods: {n_tr} transient + {n_est} estimation leave none for validation",
            path=record.source,
        )
    a, b = n_tr * n_per, (n_tr + n_est) * n_per
    u, y = np.asarray(record.u), np.asarray(record.y)
    return Split(u_est=u[a:b], y_est=y[a:b], u_val=u[b:], y_val=y[b:])
