"""Polynomial NARX models through sysidentpy: FROLS structure selection, free-run simulation.

Model (sysidentpy's convention, in normalised deviations ``x = (u - u_offset) / u_scale``,
``w = (y - y_offset) / y_scale``)::

    w[k] = sum_i theta_i prod_j r_ij[k]

each regressor ``r_ij`` a constant 1 (code 0), a past output ``w[k - l]`` (code 1000 + l) or a
past input ``x[k - l]`` (code 2000 + l), up to ``degree`` factors per term. sysidentpy's
FROLS (forward regression with orthogonal least squares, Billings 2013, ch. 3) orders the
candidate terms by their error reduction ratio on the training part. How many of them
to keep is chosen here, from that one ordering:

* ``aic``/``bic``: from the ERR sequence, the one-step residual variance of the first ``n``
  terms is ``V_n = V_0 (1 - sum ERR_1..n)``; minimum of ``N ln V_n + 2n`` / ``+ n ln N``;
* ``validation`` (default): each prefix is refitted and simulated free-run on a held-out
  part of the record; the simplest within 0.5 points of the best fit. One-step errors at a
  high sampling rate say little about simulation (the knee at 1 kHz), free-run fit does.

The input lags start at the record's delay (``nk``, from a long FIR fit unless given), so
``xlag`` counts lags ``nk .. nk + xlag - 1``: fewer candidate terms than lags ``1..nk+xlag``.
Only the term codes and coefficients are kept, so the model re-simulates without sysidentpy
(:func:`simulate_narx`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import FitError

__all__ = ["NarxModel", "fit_narx", "simulate_narx", "CRITERIA", "DEFAULTS"]

CRITERIA = ("validation", "aic", "bic")
#: 6 output lags and 10 input lags from the delay (the knee at 1 kHz needs ARX's na = 6 too), degree 2,
#: up to 30 ranked terms (on the knee and EMPS records 8-15 are kept).
DEFAULTS = dict(ylag=6, xlag=10, degree=2, max_terms=30)
#: Points of held-out fit within which the fewest terms are taken.
_TOLERANCE = 0.5
#: Taps of the FIR model whose largest coefficients locate the delay.
_FIR_TAPS = 40
#: ... the first tap at this fraction of the largest is the delay.
_DELAY_LEVEL = 0.05


@dataclass(frozen=True, eq=False)
class NarxModel:
    """A polynomial NARX model (module docstring): term codes, coefficients, lags, normalisation."""

    terms: tuple[tuple[int, ...], ...]
    coefficients: np.ndarray
    ylag: int
    xlag: tuple[int, ...]
    degree: int
    u_offset: float
    y_offset: float
    u_scale: float
    y_scale: float
    dt_s: float

    def to_dict(self) -> dict:
        return dict(terms=[list(t) for t in self.terms], coefficients=np.asarray(self.coefficients).tolist(),
                    ylag=self.ylag, xlag=list(self.xlag), degree=self.degree, u_offset=self.u_offset,
                    y_offset=self.y_offset, u_scale=self.u_scale, y_scale=self.y_scale, dt_s=self.dt_s)


def _compile(terms) -> list[tuple[list[int], list[int]]]:
    """Per term: its output lags and input lags (code 0 is the constant, none)."""
    out = []
    for t in terms:
        ys, xs = [], []
        for c in t:
            c = int(c)
            if c == 0:
                continue
            kind, lag = divmod(c, 1000)
            if kind == 1 and lag >= 1:
                ys.append(lag)
            elif kind == 2 and lag >= 0:
                xs.append(lag)
            else:
                raise FitError(f"NARX term code {c} is not an output (1000 + lag) or input (2000 + lag) regressor")
        out.append((ys, xs))
    return out


def simulate_narx(model, u) -> np.ndarray:
    """Free-run output of a NARX model (a :class:`NarxModel` or its dict) on ``u``, from rest (w = x = 0 before k = 0)."""
    m = model.to_dict() if isinstance(model, NarxModel) else model
    theta = np.asarray(m["coefficients"], dtype=float).ravel()
    compiled = _compile(m["terms"])
    if theta.size != len(compiled):
        raise FitError(f"the NARX model has {len(compiled)} terms and {theta.size} coefficients")
    x = (np.asarray(u, dtype=float) - float(m["u_offset"])) / float(m["u_scale"])
    n = x.size
    # the terms made of inputs only are computed at once; the recursion handles those with outputs
    pad = max([lag for ys, xs in compiled for lag in xs] + [0])
    xp = np.concatenate([np.zeros(pad), x])
    static = np.zeros(n)
    dynamic = []
    for th, (ys, xs) in zip(theta, compiled):
        prod = np.full(n, th)
        for lag in xs:
            prod = prod * xp[pad - lag: pad - lag + n]
        if ys:
            dynamic.append((ys, prod))
        else:
            static += prod
    ymax = max([lag for ys, _ in dynamic for lag in ys] + [0])
    w = np.zeros(n + ymax)
    if not dynamic:
        w[ymax:] = static
    else:
        lags = [ys for ys, _ in dynamic]
        coefs = [c.tolist() for _, c in dynamic]
        st = static.tolist()
        wl = w.tolist()
        for k in range(n):
            i = k + ymax
            acc = st[k]
            for ys, c in zip(lags, coefs):
                v = c[k]
                for lag in ys:
                    v *= wl[i - lag]
                acc += v
            if not math.isfinite(acc) or abs(acc) > 1e12:  # diverging: the rest is meaningless
                wl[i:] = [math.nan] * (n + ymax - i)
                break
            wl[i] = acc
        w = np.asarray(wl)
    return w[ymax:] * float(m["y_scale"]) + float(m["y_offset"])


def _delay(u, y, *, max_lag: int) -> int:
    """The first lag whose FIR coefficient reaches _DELAY_LEVEL of the largest (a long LS FIR fit)."""
    taps = min(max_lag, max(u.size // 20, 2))
    lagged = np.column_stack([u[taps - j: u.size - j] for j in range(taps)])
    g = np.linalg.lstsq(lagged, y[taps:], rcond=None)[0]
    big = np.flatnonzero(np.abs(g) >= _DELAY_LEVEL * np.max(np.abs(g)))
    return int(big[0]) if big.size else 1


def _regressors(terms, w, x, start: int) -> np.ndarray:
    compiled = _compile(terms)
    n = w.size
    cols = []
    for ys, xs in compiled:
        c = np.ones(n - start)
        for lag in ys:
            c = c * w[start - lag: n - lag]
        for lag in xs:
            c = c * x[start - lag: n - lag]
        cols.append(c)
    return np.column_stack(cols)


def fit_narx(u, y, *, dt_s: float, u_val=None, y_val=None, ylag: int = DEFAULTS["ylag"],
             xlag: int = DEFAULTS["xlag"], degree: int = DEFAULTS["degree"], max_terms: int = DEFAULTS["max_terms"],
             nk: int | None = None, criterion: str = "validation") -> tuple[NarxModel, dict]:
    """FROLS polynomial NARX on ``(u, y)``; returns the model and a summary (``nk``, ``n_terms``, ``criterion``,
    the held-out free-run ``fit_percent`` after ``init_window`` samples when validation data are given).

    ``criterion='validation'`` needs ``u_val``, ``y_val`` (the held-out part of the training record).
    """
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    from .arx import fit_percent

    if criterion not in CRITERIA:
        raise FitError(f"unknown NARX criterion {criterion!r} (expected one of {', '.join(CRITERIA)})")
    for name, v, lo in (("ylag", ylag, 1), ("xlag", xlag, 1), ("degree", degree, 1), ("max_terms", max_terms, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise FitError(f"--{name.replace('_', '-')} must be a whole number >= {lo}, got {v!r}")
    u, y = np.asarray(u, dtype=float), np.asarray(y, dtype=float)
    if criterion == "validation" and (u_val is None or y_val is None):
        raise ValueError("criterion='validation' needs u_val and y_val")
    u_off, y_off = float(u.mean()), float(y.mean())
    u_sc, y_sc = float(u.std()) or 1.0, float(y.std()) or 1.0
    x, w = (u - u_off) / u_sc, (y - y_off) / y_sc
    if nk is None:
        nk = _delay(x, w, max_lag=_FIR_TAPS)
    xl = list(range(max(nk, 1), max(nk, 1) + int(xlag)))  # sysidentpy's input lags start at 1
    start = max(int(ylag), xl[-1])
    if w.size - start < 10 * max_terms:
        raise FitError(f"{w.size} samples are too few for a NARX with lags up to {start} and {max_terms} terms")
    frols = FROLS(ylag=int(ylag), xlag=xl, order_selection=False, n_terms=int(max_terms), estimator=LeastSquares(),
                  basis_function=Polynomial(degree=int(degree)), model_type="NARMAX")
    frols.fit(X=x[:, None], y=w[:, None])
    ranked = [tuple(int(c) for c in row if c != 0) or (0,) for row in np.asarray(frols.final_model)]
    err = np.asarray(frols.err, dtype=float).ravel()[: len(ranked)]
    n_eq = w.size - start

    # one QR of the ranked terms' regressors gives every prefix's least squares:
    # theta_k = R[:k, :k]^-1 (Q'w)[:k] (FROLS's own orthogonalisation, redone once on all the data)
    phi_all = _regressors(ranked, w, x, start)
    col = np.linalg.norm(phi_all, axis=0)
    col[col == 0] = 1.0
    q_all, r_all = np.linalg.qr(phi_all / col)
    qtw = q_all.T @ w[start:]
    del q_all, phi_all

    def refit(k):
        terms = ranked[:k]
        theta = scipy.linalg.solve_triangular(r_all[:k, :k], qtw[:k]) / col[:k]
        return NarxModel(terms=tuple(terms), coefficients=theta, ylag=int(ylag), xlag=tuple(xl), degree=int(degree),
                         u_offset=u_off, y_offset=y_off, u_scale=u_sc, y_scale=y_sc, dt_s=float(dt_s))

    summary = dict(nk=int(nk), criterion=criterion)
    # held-out scores after the start-up from rest (what validate's default init window leaves out)
    skip = 0 if u_val is None else min(10 * start, len(u_val) // 4)

    def score(model):
        with np.errstate(all="ignore"):
            y_sim = simulate_narx(model, u_val)
        return fit_percent(y_val[skip:], y_sim[skip:]) if np.all(np.isfinite(y_sim)) else -math.inf

    if criterion in ("aic", "bic"):
        v = np.maximum(1.0 - np.cumsum(err), 1e-300) * float(np.var(w[start:]))
        k_all = np.arange(1, err.size + 1)
        pen = 2 * k_all if criterion == "aic" else k_all * math.log(n_eq)
        k = int(k_all[np.argmin(n_eq * np.log(v) + pen)])
        model = refit(k)
    else:
        scored = []
        for k in range(1, len(ranked) + 1):
            cand = refit(k)
            scored.append((score(cand), k, cand))
        best = max(f for f, _, _ in scored)
        f, k, model = min((s for s in scored if s[0] >= best - _TOLERANCE), key=lambda s: s[1])
    summary["n_terms"] = len(model.terms)
    if u_val is not None and y_val is not None:
        summary["fit_percent"] = score(model)
        summary["init_window"] = skip
    return model, summary


def describe_term(term) -> str:
    """``y(k-1)*u(k-8)``-style name of a term's codes."""
    parts = []
    for c in term:
        kind, lag = divmod(int(c), 1000)
        if c == 0:
            continue
        parts.append(f"{'y' if kind == 1 else 'u'}(k-{lag})")
    return "*".join(parts) or "1"
