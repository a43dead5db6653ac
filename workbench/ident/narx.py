"""Polynomial NARX models through sysidentpy: FROLS structure selection, free-run simulation.

Model (sysidentpy's convention, in normalised deviations ``x = (u - u_offset) / u_scale``,
``w = (y - y_offset) / y_scale``)::

    w[k] = sum_i theta_i prod_j r_ij[k]

each regressor ``r_ij`` a constant 1 (code 0), a past output ``w[k - l]`` (code 1000 + l), a
past input ``x[k - l]`` (code 2000 + l) or a past friction regressor ``s_c[k - l]`` (code
(3 + c) 1000 + l, l >= 1), up to ``degree`` factors per term, where::

    s_c[k] = tanh((w[k] - w[k - m_c]) / eps_c)

is the smoothed sign of the output's velocity over ``m_c`` samples. Coulomb friction (and the
stick-slip it causes) depends on the sign of the velocity, which no low-degree polynomial in
the lagged outputs represents: on the friction-dominated knee (0.15 A) the polynomial NARX
stays at ARX's test fit, with these regressors 9 points above it, 13 with the refinement
(below; the validation experiment has the table).
They are functions of past outputs only, so the model still simulates free-run; they enter
sysidentpy's FROLS as extra input channels (computed from the measured output), so FROLS
ranks them, their lags and their products with the rest like any other candidate.
``eps_c`` is :data:`FRICTION_EPS_RATIO` of the standard deviation of ``w[k] - w[k - m_c]`` on
the training data: smooth enough that the output noise does not flip the sign, sharp next to
the velocities of the motion. sysidentpy's
FROLS (forward regression with orthogonal least squares, Billings 2013, ch. 3) orders the
candidate terms by their error reduction ratio on the training part. How many of them
to keep is chosen here, from that one ordering:

* ``aic``/``bic``: from the ERR sequence, the one-step residual variance of the first ``n``
  terms is ``V_n = V_0 (1 - sum ERR_1..n)``; minimum of ``N ln V_n + 2n`` / ``+ n ln N``;
* ``validation`` (default): each prefix is refitted and simulated free-run on a held-out
  part of the record; the simplest within 0.5 points of the best fit. One-step errors at a
  high sampling rate say little about simulation (the knee at 1 kHz), free-run fit does.

The input lags start at the record's delay (``nk``, from a long ARX fit unless given), so
``xlag`` counts lags ``nk .. nk + xlag - 1``: fewer candidate terms than lags ``1..nk+xlag``.
Only the term codes, coefficients and friction channels ``(m_c, eps_c)`` are kept, so the
model re-simulates without sysidentpy (:func:`simulate_narx`).

Tried on the knee at 0.15 A (trained on the PRBS record, tested on a white current, seed 0;
ARX 61.0 %): the polynomial NARX with the FIR delay estimate (0 samples, the true response
starts at 9) 50.4 %, with the delay from the ARX fit 59-60 %; degree 1 or 3, fewer lags: the
same within 1 point. Friction regressors with m = 1, 2, 4, 8: 63, 64, 70, 57 %; m = 2, 4, 8
offered at once (FROLS picks m = 4, or 4 and 2): 69.6 %, degree 1 the same model. Then the
output-error refinement (``refine``, on by default): the chosen coefficients minimise the
free-run error of the estimation part (scipy ``least_squares`` from the FROLS values, on a
compiled simulator), kept only when the held-out free run is better by :data:`_TOLERANCE`
points (which is also the stability check). It raised the held-out PRBS fit from 80 to
91-93 % on seeds 0, 1, 2 and moved the white-current test fit by +4.0, -4.2, +9.1 points
(69.6, 72.6, 70.1 % -> 73.6, 68.4, 79.1 %; ARX 61.0, 61.1, 59.6 %): it fits the training
excitation's motion better, which carries over to another excitation on average only.

Not tried (time): sysidentpy's (0.9) other selectors. FROLS's own ``order_selection`` (AIC,
BIC, ...) counts one-step error, as the ``aic``/``bic`` criteria here; ``MetaMSS`` scores
structures by simulation error through a metaheuristic search over term subsets; ``AOLS`` and
``ER`` are other one-step selections. Here one FROLS ranking is cut by the held-out free run
(one triangular solve and one simulation per prefix).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import FitError

__all__ = ["NarxModel", "fit_narx", "simulate_narx", "friction_signals", "CRITERIA", "DEFAULTS", "FRICTION_EPS_RATIO"]

CRITERIA = ("validation", "aic", "bic")
#: 6 output lags and 10 input lags from the delay (the knee at 1 kHz needs ARX's na = 6 too), degree 2,
#: up to 30 ranked terms (on the knee and EMPS records 8-15 are kept); friction regressors over
#: 2, 4 and 8 samples, each at lag 1 (FROLS picks among them; () for none).
DEFAULTS = dict(ylag=6, xlag=10, degree=2, max_terms=30, friction_spans=(2, 4, 8), refine=True)
#: Smoothing of the friction regressors: eps_c = this x std(w[k] - w[k - m_c]) (module docstring).
FRICTION_EPS_RATIO = 0.2
#: Points of held-out fit within which the fewest terms are taken (and by which a refinement must win).
_TOLERANCE = 0.5
#: The output-error refinement fits the free run on at most this many estimation samples ...
_REFINE_SAMPLES = 10000
#: ... with at most this many evaluations of the residual (each Jacobian one per coefficient more).
_REFINE_NFEV = 20
#: Input taps of the ARX model whose largest coefficients locate the delay.
_FIR_TAPS = 40
#: ... the first tap at this fraction of the largest is the delay (on the knee at 0.15 A the noise
#: taps reach 0.05 of the largest and the first real one 0.3).
_DELAY_LEVEL = 0.1


@dataclass(frozen=True, eq=False)
class NarxModel:
    """A polynomial NARX model (module docstring): term codes, coefficients, lags, normalisation,
    friction channels ``((m_c, eps_c), ...)``."""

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
    friction: tuple[tuple[int, float], ...] = ()

    def to_dict(self) -> dict:
        return dict(terms=[list(t) for t in self.terms], coefficients=np.asarray(self.coefficients).tolist(),
                    ylag=self.ylag, xlag=list(self.xlag), degree=self.degree, u_offset=self.u_offset,
                    y_offset=self.y_offset, u_scale=self.u_scale, y_scale=self.y_scale, dt_s=self.dt_s,
                    friction=[dict(span=int(m), eps=float(e)) for m, e in self.friction])


def _channels(model: dict) -> list[tuple[int, float]]:
    """The friction channels ``(m_c, eps_c)`` of a model dict (none in a model saved before them)."""
    out = []
    for ch in model.get("friction") or []:
        m, e = ch["span"], float(ch["eps"])
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1 or not (e > 0 and math.isfinite(e)):
            raise FitError(f"a NARX friction channel needs a whole span >= 1 and eps > 0, got {ch!r}")
        out.append((int(m), e))
    return out


def _compile(terms, n_channels: int = 0) -> list[tuple[list[tuple[int, int]], list[int]]]:
    """Per term: its ``(signal, lag)`` factors on the simulated signals (0 the output, 1 + c friction
    channel c) and its input lags (code 0 is the constant, none)."""
    out = []
    for t in terms:
        ys, xs = [], []
        for c in t:
            c = int(c)
            if c == 0:
                continue
            kind, lag = divmod(c, 1000)
            if kind == 1 and lag >= 1:
                ys.append((0, lag))
            elif kind == 2 and lag >= 0:
                xs.append(lag)
            elif 3 <= kind < 3 + n_channels and lag >= 1:
                ys.append((kind - 2, lag))
            else:
                raise FitError(f"NARX term code {c} is not an output (1000 + lag), input (2000 + lag) or friction "
                               f"channel ((3 + c) 1000 + lag, c < {n_channels}) regressor")
        out.append((ys, xs))
    return out


def simulate_narx(model, u) -> np.ndarray:
    """Free-run output of a NARX model (a :class:`NarxModel` or its dict) on ``u``, from rest (w = x = 0 before k = 0).

    Parameters
    ----------
    model : NarxModel or dict
        The model, or its JSON form.
    u : array_like
        Input samples.

    Returns
    -------
    numpy.ndarray
        The free-run output, the shape of ``u``.
    """
    m = model.to_dict() if isinstance(model, NarxModel) else model
    theta = np.asarray(m["coefficients"], dtype=float).ravel()
    channels = _channels(m)
    compiled = _compile(m["terms"], len(channels))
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
    # history before k = 0 at rest: w and every friction channel (tanh(0) = 0) zero
    ymax = max([lag for ys, _ in dynamic for _, lag in ys] + [m_c for m_c, _ in channels] + [0])
    w = np.zeros(n + ymax)
    if not dynamic:
        w[ymax:] = static
    else:
        lags = [ys for ys, _ in dynamic]
        coefs = [c.tolist() for _, c in dynamic]
        st = static.tolist()
        sig = [[0.0] * (n + ymax) for _ in range(1 + len(channels))]  # w, then each friction channel
        wl = sig[0]
        for k in range(n):
            i = k + ymax
            acc = st[k]
            for ys, c in zip(lags, coefs):
                v = c[k]
                for s, lag in ys:
                    v *= sig[s][i - lag]
                acc += v
            if not math.isfinite(acc) or abs(acc) > 1e12:  # diverging: the rest is meaningless
                wl[i:] = [math.nan] * (n + ymax - i)
                break
            wl[i] = acc
            for s, (m_c, eps) in enumerate(channels, start=1):
                sig[s][i] = math.tanh((acc - wl[i - m_c]) / eps)
        w = np.asarray(wl)
    return w[ymax:] * float(m["y_scale"]) + float(m["y_offset"])


def friction_signals(w, channels) -> list[np.ndarray]:
    """The friction channels ``tanh((w[k] - w[k - m]) / eps)`` of a normalised output ``w`` (at rest before k = 0)."""
    w = np.asarray(w, dtype=float)
    out = []
    for m, eps in channels:
        dw = w.copy()
        dw[m:] -= w[:-m]
        out.append(np.tanh(dw / eps))
    return out


def _delay(u, y, *, max_lag: int, na: int) -> int:
    """The first lag whose input coefficient reaches _DELAY_LEVEL of the largest, in a LS ARX fit with
    ``na`` output lags and input lags 0..max_lag-1.

    The output lags take up the slow (integrating) dynamics, so the input taps are a short
    response; a plain FIR fit of a position output puts its spread over every tap (it found 0
    on the knee at 0.15 A, where this finds the 9 samples of the delay and the drive's lag).
    """
    taps = min(max_lag, max(u.size // 20, 2))
    s = max(taps, na)
    n = u.size
    lagged = np.column_stack([y[s - i: n - i] for i in range(1, na + 1)] + [u[s - j: n - j] for j in range(taps)])
    g = np.abs(np.linalg.lstsq(lagged, y[s:], rcond=None)[0][na:])
    big = np.flatnonzero(g >= _DELAY_LEVEL * np.max(g))
    return int(big[0]) if big.size else 1


def _regressors(terms, w, x, start: int, fric=()) -> np.ndarray:
    sig = [w, *fric]
    compiled = _compile(terms, len(fric))
    n = w.size
    cols = []
    for ys, xs in compiled:
        c = np.ones(n - start)
        for s, lag in ys:
            c = c * sig[s][start - lag: n - lag]
        for lag in xs:
            c = c * x[start - lag: n - lag]
        cols.append(c)
    return np.column_stack(cols)


def fit_narx(u, y, *, dt_s: float, u_val=None, y_val=None, ylag: int = DEFAULTS["ylag"],
             xlag: int = DEFAULTS["xlag"], degree: int = DEFAULTS["degree"], max_terms: int = DEFAULTS["max_terms"],
             friction_spans=DEFAULTS["friction_spans"], refine: bool = DEFAULTS["refine"], nk: int | None = None,
             criterion: str = "validation") -> tuple[NarxModel, dict]:
    """FROLS polynomial NARX on ``(u, y)``; returns the model and a summary (``nk``, ``n_terms``, ``criterion``,
    the held-out free-run ``fit_percent`` after ``init_window`` samples when validation data are given).

    ``criterion='validation'`` needs ``u_val``, ``y_val`` (the held-out part of the training record).
    ``friction_spans``: the spans ``m_c`` of the friction candidates (module docstring), ``()`` for a
    purely polynomial NARX. ``refine``: the selected coefficients refined on the free-run error of the
    estimation data (:func:`_refine`), kept when the held-out fit gains over :data:`_TOLERANCE` points
    (``summary['refined']``; needs the held-out data).

    Parameters
    ----------
    u, y : array_like
        Estimation input and output.
    dt_s : float
        Sample period (s).
    u_val, y_val : array_like, optional
        The held-out part of the training record (needed by ``criterion='validation'`` and ``refine``).
    ylag, xlag : int, optional
        Largest output and input lags of the candidate terms.
    degree : int, optional
        Polynomial degree of the candidates.
    max_terms : int, optional
        Most terms FROLS may keep.
    friction_spans : tuple of int, optional
        Spans of the friction candidates ``tanh((w(k) − w(k−m))/ε)``; ``()`` for none.
    refine : bool, optional
        Refine the coefficients on the free-run error (kept only if the held-out fit gains).
    nk : int or None, optional
        Input delay (samples); found from a long ARX fit if None.
    criterion : str, optional
        How the number of terms is chosen (:data:`CRITERIA`): ``validation`` (the held-out
        free-run fit), ``aic`` or ``bic``.

    Returns
    -------
    tuple
        ``(NarxModel, summary dict)``.

    Examples
    --------
    A purely polynomial NARX (no friction terms) on half of a multisine record, the terms chosen on
    the other half:

    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.ident import fit_narx
    >>> rec = multisine_record(retuned_build(), n_periods=4, seed=0)
    >>> u, y = rec.u[2000:], rec.y[2000:]
    >>> model, summary = fit_narx(u[:3000], y[:3000], dt_s=rec.dt_s, u_val=u[3000:], y_val=y[3000:], ylag=2, xlag=3,
    ...                           degree=1, max_terms=4, friction_spans=(), refine=False, nk=7)
    >>> summary["n_terms"], round(summary["fit_percent"])
    (3, 96)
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
    spans = tuple(friction_spans)
    if any(isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1 for m in spans) \
            or len(set(spans)) != len(spans):
        raise FitError(f"the NARX friction spans must be distinct whole numbers >= 1, got {spans!r}")
    u, y = np.asarray(u, dtype=float), np.asarray(y, dtype=float)
    if criterion == "validation" and (u_val is None or y_val is None):
        raise ValueError("criterion='validation' needs u_val and y_val")
    for name, v in (("input", u), ("output", y)):
        # a constant signal excites nothing: its regressors are zero after the offset, and FROLS's
        # least squares then fails on a zero pivot (a LinAlgError, not an answer)
        if v.size and float(np.ptp(v)) == 0.0:
            raise FitError(f"no excitation: the estimation {name} is constant ({v[0]:g}) over all {v.size} samples")
    u_off, y_off = float(u.mean()), float(y.mean())
    u_sc, y_sc = float(u.std()), float(y.std())
    x, w = (u - u_off) / u_sc, (y - y_off) / y_sc
    if nk is None:
        nk = _delay(x, w, max_lag=_FIR_TAPS, na=int(ylag))
    xl = list(range(max(nk, 1), max(nk, 1) + int(xlag)))  # sysidentpy's input lags start at 1
    channels = tuple((int(m), FRICTION_EPS_RATIO * float(np.std(w[m:] - w[:-m])) or 1.0) for m in spans)
    fric = friction_signals(w, channels)
    start = max(int(ylag), xl[-1], *(m + 1 for m in spans))
    if w.size - start < 10 * max_terms:
        raise FitError(f"{w.size} samples are too few for a NARX with lags up to {start} and {max_terms} terms")
    frols = FROLS(ylag=int(ylag), xlag=[xl] + [[1]] * len(spans) if spans else xl, order_selection=False,
                  n_terms=int(max_terms), estimator=LeastSquares(), basis_function=Polynomial(degree=int(degree)),
                  model_type="NARMAX")
    # the friction channels, computed from the measured output, are further inputs to FROLS
    frols.fit(X=np.column_stack([x, *fric]), y=w[:, None])
    ranked = [tuple(int(c) for c in row if c != 0) or (0,) for row in np.asarray(frols.final_model)]
    err = np.asarray(frols.err, dtype=float).ravel()[: len(ranked)]
    n_eq = w.size - start

    # one QR of the ranked terms' regressors gives every prefix's least squares:
    # theta_k = R[:k, :k]^-1 (Q'w)[:k] (FROLS's own orthogonalisation, redone once on all the data)
    phi_all = _regressors(ranked, w, x, start, fric)
    col = np.linalg.norm(phi_all, axis=0)
    col[col == 0] = 1.0
    q_all, r_all = np.linalg.qr(phi_all / col)
    qtw = q_all.T @ w[start:]
    del q_all, phi_all

    def refit(k):
        terms = ranked[:k]
        theta = scipy.linalg.solve_triangular(r_all[:k, :k], qtw[:k]) / col[:k]
        return NarxModel(terms=tuple(terms), coefficients=theta, ylag=int(ylag), xlag=tuple(xl), degree=int(degree),
                         u_offset=u_off, y_offset=y_off, u_scale=u_sc, y_scale=y_sc, dt_s=float(dt_s),
                         friction=channels)

    summary = dict(nk=int(nk), criterion=criterion)
    # held-out scores after the start-up from rest (what validate's default init window leaves out)
    skip = 0 if u_val is None else min(10 * start, len(u_val) // 4)

    x_val = None if u_val is None else np.ascontiguousarray((np.asarray(u_val, dtype=float) - u_off) / u_sc)

    def score(model):
        # simulate_narx's free run, compiled (tests/ident/test_narx_friction.py: equal to 1e-12)
        with np.errstate(all="ignore"):
            y_sim = _fast_simulator(model)(model.coefficients, x_val) * y_sc + y_off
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
    summary["refined"] = False
    if refine and u_val is not None and y_val is not None:
        before = score(model)
        tuned = _refine(model, x, w, skip=min(10 * start, w.size // 4))
        after = score(tuned) if tuned is not None else -math.inf
        summary["fit_percent_before_refinement"] = before
        # kept only when the held-out free run (the stability check too) says it is better
        if after > before + _TOLERANCE:
            model, summary["refined"] = tuned, True
    model = _prune(model)
    if u_val is not None and y_val is not None:
        summary["fit_percent"] = score(model)
        summary["init_window"] = skip
    return model, summary


def _prune(model: NarxModel) -> NarxModel:
    """The model without the friction channels none of its terms uses (their codes renumbered)."""
    used = sorted({c // 1000 - 3 for t in model.terms for c in t if c // 1000 >= 3})
    new = {3 + old: 3 + i for i, old in enumerate(used)}
    terms = tuple(tuple(new[c // 1000] * 1000 + c % 1000 if c // 1000 >= 3 else c for c in t) for t in model.terms)
    return dataclasses.replace(model, terms=terms, friction=tuple(model.friction[i] for i in used))


def _refine(model: NarxModel, x, w, *, skip: int) -> NarxModel | None:
    """Output-error refinement: the coefficients that minimise the free-run error on (the first
    :data:`_REFINE_SAMPLES` of) the estimation data, from the least-squares ones (scipy
    ``least_squares``, finite-difference Jacobian, at most :data:`_REFINE_NFEV` evaluations).
    None when it fails."""
    import scipy.optimize

    n = min(w.size, _REFINE_SAMPLES)
    x, w = np.ascontiguousarray(x[:n]), w[:n]
    sim = _fast_simulator(model)
    bad = 10.0 * float(np.max(np.abs(w)))  # a diverging simulation: a large error the solver backs off from

    def residual(theta):
        r = sim(theta, x)[skip:] - w[skip:]
        return np.where(np.isfinite(r), r, bad)

    try:
        sol = scipy.optimize.least_squares(residual, np.asarray(model.coefficients, dtype=float), method="trf",
                                           x_scale="jac", max_nfev=_REFINE_NFEV)
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(sol.x)):
        return None
    return dataclasses.replace(model, coefficients=sol.x)


_KERNEL = None


def _kernel():
    """The free-run recursion compiled with numba (the refinement runs it a few hundred times)."""
    global _KERNEL
    if _KERNEL is None:
        import numba

        @numba.njit(cache=True)
        def run(theta, kinds, lags, nfac, xp, spans, epss, pad):  # pragma: no cover - compiled
            n = xp.size - pad
            w = np.zeros((1 + spans.size, n + pad))  # row 0 the output, 1 + c friction channel c
            for k in range(pad, n + pad):
                acc = 0.0
                for i in range(theta.size):
                    v = theta[i]
                    for j in range(nfac[i]):
                        if kinds[i, j] < 0:
                            v *= xp[k - lags[i, j]]
                        else:
                            v *= w[kinds[i, j], k - lags[i, j]]
                    acc += v
                if not np.isfinite(acc) or abs(acc) > 1e12:
                    w[0, k:] = np.nan
                    break
                w[0, k] = acc
                for c in range(spans.size):
                    w[1 + c, k] = math.tanh((acc - w[0, k - spans[c]]) / epss[c])
            return w[0, pad:]

        _KERNEL = run
    return _KERNEL


def _fast_simulator(model: NarxModel):
    """``sim(theta, x)``: :func:`simulate_narx`'s free run in normalised units (w from x), compiled."""
    compiled = _compile(model.terms, len(model.friction))
    width = max([len(ys) + len(xs) for ys, xs in compiled] + [1])
    kinds = np.zeros((len(compiled), width), dtype=np.int64)
    lags = np.zeros((len(compiled), width), dtype=np.int64)
    nfac = np.zeros(len(compiled), dtype=np.int64)
    for i, (ys, xs) in enumerate(compiled):
        facs = list(ys) + [(-1, lag) for lag in xs]  # -1: the input
        nfac[i] = len(facs)
        for j, (sig, lag) in enumerate(facs):
            kinds[i, j], lags[i, j] = sig, lag
    spans = np.array([m for m, _ in model.friction], dtype=np.int64)
    epss = np.array([e for _, e in model.friction], dtype=float)
    pad = int(max([int(lags.max(initial=0))] + [int(m) for m in spans] + [0])) + 1
    run = _kernel()

    def sim(theta, x):
        xp = np.concatenate([np.zeros(pad), np.asarray(x, dtype=float)])
        return run(np.asarray(theta, dtype=float), kinds, lags, nfac, xp, spans, epss, pad)

    return sim


def describe_term(term, spans=()) -> str:
    """``y(k-1)*u(k-8)``-style name of a term's codes; friction channel c is ``sgn4(k-1)`` for its span
    ``spans[c]`` = 4 (the smoothed sign of y(k-1) - y(k-5))."""
    parts = []
    for c in term:
        kind, lag = divmod(int(c), 1000)
        if c == 0:
            continue
        if kind >= 3:
            name = f"sgn{spans[kind - 3]}" if kind - 3 < len(spans) else f"s{kind - 3}"
        else:
            name = "y" if kind == 1 else "u"
        parts.append(f"{name}(k-{lag})")
    return "*".join(parts) or "1"
