"""Inverse dynamics (IDIM): force = M q'' + Fv q' + Fc sign(q') (+ K q) + offset.

* :func:`inverse_dynamics` is the robotics IDIM-LS estimator, by least squares on zero-phase
  filtered, differentiated and decimated data, optionally with M, Fv, Fc, K >= 0 (cvxpy);
  :func:`validate_inverse_dynamics` applies a fit to another record (cross-test);
* :func:`delay_search` finds the drive's input delay by the simulation error of the
  (IDIM-IV refined) model at each whole-sample shift, unbiased by position noise.
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import signal

from .._checks import readonly, series
from ..errors import FitError
from ..params import Sopdt
from ..sim import zoh
from .arx import fit_percent

__all__ = [
    "InverseDynamics",
    "InverseDynamicsCheck",
    "inverse_dynamics",
    "validate_inverse_dynamics",
    "inverse_dynamics_warnings",
    "DelaySearch",
    "delay_search",
]


_ID_NAMES = ("mass", "damping", "coulomb", "stiffness", "offset")
_ID_NONNEG = ("mass", "damping", "coulomb", "stiffness")
#: Butterworth order for the zero-phase low-pass (filtfilt doubles it to 8 in magnitude):
#: flat passband, and steep enough that the differentiated noise above the cutoff is small.
FILTER_ORDER = 4
# Samples trimmed at each end: the zero-phase filter's start/end transient lasts about
# two periods of the cutoff (and central differences are one-sided at the ends).
_EDGE_PERIODS = 2.0
_MIN_SAMPLES_PER_PARAM = 10
# Relative singular value below which the (column-scaled) regressor counts as singular.
_RANK_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class InverseDynamics:
    """IDIM least-squares estimate of force = M q'' + Fv q' + Fc sign(q') (+ K q) + offset.

    Units follow those of ``q`` and ``force``: for q in m and force in N, ``mass`` (kg),
    ``damping`` (N·s/m), ``coulomb`` (N), ``stiffness`` (N/m), ``offset`` (N); for q in
    rad and torque in N·m, kg·m², N·m·s/rad, N·m, N·m/rad, N·m. ``stiffness`` (and its
    std) is None when not estimated.

    ``*_std`` are standard errors from the least-squares covariance σ²(XᵀX)⁻¹ with σ²
    from the final residual (white-residual assumption). ``active_constraints`` names
    the parameters held at 0 by ``positive=True``; ``unconstrained`` is the ordinary LS
    estimate. ``fit_percent`` is the fit of the predicted to the (filtered) measured
    force; ``residual_rms`` in force units. Arrays, on the ``n_samples_used`` samples
    used: ``time_s``, ``force`` (filtered measured), ``force_predicted``, ``position``,
    ``velocity``, ``acceleration`` (from the filtered position), ``sign_column`` (the
    filtered sign(q') regressor).
    """

    mass: float
    damping: float
    coulomb: float
    stiffness: float | None
    offset: float
    mass_std: float
    damping_std: float
    coulomb_std: float
    stiffness_std: float | None
    offset_std: float
    fit_percent: float
    residual_rms: float
    n_samples_used: int
    active_constraints: tuple[str, ...]
    unconstrained: Mapping[str, float]
    condition_number: float
    cutoff_hz: float
    decimate: int
    velocity_deadband: float | None
    time_s: np.ndarray
    force: np.ndarray
    force_predicted: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    sign_column: np.ndarray

    @property
    def parameters(self) -> dict[str, float]:
        """The estimates by name (stiffness only if estimated)."""
        out = {"mass": self.mass, "damping": self.damping, "coulomb": self.coulomb, "offset": self.offset}
        if self.stiffness is not None:
            out["stiffness"] = self.stiffness
        return out


@dataclass(frozen=True, eq=False)
class InverseDynamicsCheck:
    """An :class:`InverseDynamics` model applied to another record (cross-test validation).

    ``fit_percent`` and ``relative_error_percent`` (100‖f − f̂‖/‖f‖, the EMPS benchmark's
    measure) of the predicted force against the filtered measured force on the samples
    used; arrays as in :class:`InverseDynamics`.
    """

    fit_percent: float
    relative_error_percent: float
    residual_rms: float
    n_samples_used: int
    time_s: np.ndarray
    force: np.ndarray
    force_predicted: np.ndarray




def _uniform_dt(t: np.ndarray, where) -> float:
    d = np.diff(t)
    if np.any(d <= 0):
        raise FitError("t is not strictly increasing", path=where)
    dt = float(t[-1] - t[0]) / (t.size - 1)
    if np.max(np.abs(d - dt)) > 1e-3 * dt:  # filtering and differences assume a uniform step
        raise FitError("t is not uniformly sampled", path=where)
    return dt


def _prepare(t, q, force, *, cutoff_hz, decimate, stiffness, velocity_deadband, source):
    """Filtered, differentiated, trimmed, decimated regressor X and target f."""
    if isinstance(decimate, bool) or not isinstance(decimate, (int, np.integer)) or decimate < 1:
        raise ValueError(f"decimate must be an integer >= 1, got {decimate!r}")
    if velocity_deadband is not None and not (math.isfinite(velocity_deadband) and velocity_deadband >= 0):
        raise ValueError(f"velocity_deadband must be None or >= 0, got {velocity_deadband!r}")
    t = series("t", t, None, source)
    n = t.size
    q = series("q", q, n, source)
    f = series("force", force, n, source)
    if n < 3:
        raise FitError(f"only {n} samples", path=source)
    dt = _uniform_dt(t, source)
    fs = 1.0 / dt
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < fs / 2):
        raise ValueError(f"cutoff_hz must lie in (0, {fs / 2:g}) Hz (Nyquist), got {cutoff_hz!r}")
    if np.ptp(q) == 0:
        raise FitError("q is constant: no motion to identify from", path=source)
    n_par = 5 if stiffness else 4
    edge = max(2, math.ceil(_EDGE_PERIODS * fs / cutoff_hz))
    # second-order sections: the (b, a) form loses precision at low normalised cutoffs
    sos = signal.butter(FILTER_ORDER, cutoff_hz, fs=fs, output="sos")
    padlen = 3 * (2 * len(sos) + 1)  # sosfiltfilt's default
    need = max(padlen + 1, 2 * edge + decimate * _MIN_SAMPLES_PER_PARAM * n_par)
    if n < need:
        raise FitError(f"only {n} samples; at least {need} needed at a {cutoff_hz:g} Hz cutoff and decimate={decimate}",
                       path=source)
    q_f = signal.sosfiltfilt(sos, q)
    v = np.gradient(q_f, dt)
    a = np.gradient(v, dt)
    f_f = signal.sosfiltfilt(sos, f)
    # Parallel filtering: the force is the filtered M q'' + Fv q' + Fc sign(q') + ...; the
    # regression holds for the filtered data only if every column went through the same
    # filter, sign(q') included (the EMPS scripts get this by decimating every column).
    s_f = signal.sosfiltfilt(sos, np.sign(v))
    keep = np.zeros(n, dtype=bool)
    keep[edge:n - edge:decimate] = True
    if velocity_deadband is not None:
        keep &= np.abs(v) > velocity_deadband  # sign(q') is ill-defined near rest
    cols = [a, v, s_f] + ([q_f] if stiffness else []) + [np.ones(n)]
    x = np.column_stack([c[keep] for c in cols])
    if x.shape[0] < _MIN_SAMPLES_PER_PARAM * n_par:
        raise FitError(
            f"only {x.shape[0]} usable samples after trimming, decimation and the velocity deadband; "
            f"at least {_MIN_SAMPLES_PER_PARAM * n_par} needed",
            path=source,
        )
    names = ("mass", "damping", "coulomb") + (("stiffness",) if stiffness else ()) + ("offset",)
    return dict(names=names, x=x, f=f_f[keep], t=t[keep], q=q_f[keep], v=v[keep], a=a[keep], s=s_f[keep])


def _constrained(xs: np.ndarray, f: np.ndarray, nonneg: list[int], theta_ls: np.ndarray):
    """Non-negative least squares on the listed (scaled) parameters, with cvxpy."""
    import cvxpy as cp

    scale = float(np.linalg.norm(f)) or 1.0
    th = cp.Variable(xs.shape[1])
    prob = cp.Problem(cp.Minimize(cp.sum_squares(xs @ th - f / scale)), [th[i] >= 0 for i in nonneg])
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        prob.solve()
    if th.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        raise FitError(f"constrained least squares failed ({prob.status})")
    sol = np.asarray(th.value, dtype=float) * scale
    # The solver stops at ~1e-8 of optimality: decide the active set, then polish by exact
    # LS on the free columns (the constrained optimum is the LS optimum of its free set).
    tol = 1e-6 * max(float(np.max(np.abs(theta_ls))), float(np.max(np.abs(sol))))
    active = [i for i in nonneg if sol[i] <= tol]
    free = [i for i in range(xs.shape[1]) if i not in active]
    polished = np.zeros_like(sol)
    polished[free] = np.linalg.lstsq(xs[:, free], f, rcond=None)[0]
    if all(polished[i] >= 0 for i in nonneg if i in free):
        return polished, active
    sol[active] = 0.0
    return sol, active


def inverse_dynamics(
    t,
    q,
    force,
    *,
    cutoff_hz: float,
    decimate: int = 1,
    stiffness: bool = True,
    positive: bool = True,
    velocity_deadband: float | None = None,
    source: str | None = None,
) -> InverseDynamics:
    """Estimate M, Fv, Fc (K) and an offset from measured position and force (IDIM-LS).

    Model: ``force = M q'' + Fv q' + Fc sign(q') (+ K q) + offset``. Position and force
    are low-passed by the same zero-phase Butterworth (order :data:`FILTER_ORDER`,
    ``scipy.signal.sosfiltfilt``), velocity and acceleration are central differences of
    the filtered position, the sign(q') column is filtered likewise (parallel
    filtering), the ends are trimmed (filter transients), every ``decimate``-th sample
    is kept, and samples with ``|q'| <= velocity_deadband`` are dropped. Decimation
    needs no further anti-alias filter: this is a regression, not a reconstruction, and
    aliased noise does not bias it; it makes the residuals closer to white, which the
    standard errors assume.

    Parameters
    ----------
    t : array_like
        Sample times (s), uniform.
    q, force : array_like
        Position (m or rad) and force (N or N·m).
    cutoff_hz : float
        Low-pass cutoff (Hz), below Nyquist; some 5-10 × the closed-loop bandwidth.
    decimate : int, optional
        Keep every ``decimate``-th sample after filtering.
    stiffness : bool, optional
        Estimate a spring term K q (False for a free, rigid joint).
    positive : bool, optional
        Constrain M, Fv, Fc (and K) to >= 0. Unconstrained LS is solved first; only if
        it is infeasible is the constrained problem solved (cvxpy), and the parameters
        held at 0 are reported in ``active_constraints``.
    velocity_deadband : float, optional
        Drop samples with ``|q'|`` at or below this (m/s or rad/s).
    source : str, optional
        Named in error messages.

    Returns
    -------
    InverseDynamics

    Raises
    ------
    FitError
        Too few samples, non-finite values, constant q (no motion), non-uniform t, or
        a singular regressor (the motion does not separate the parameters).

    Examples
    --------
    A mass of 95 kg with 200 N·s/m viscous and 20 N Coulomb friction and a -3 N offset, driven
    through two sines (the force computed from the exact derivatives):

    >>> import numpy as np
    >>> from workbench.ident import inverse_dynamics
    >>> t = np.arange(0.0, 10.0, 1e-3)
    >>> w1, w2 = 2 * np.pi * 0.5, 2 * np.pi * 1.7
    >>> q = 0.1 * np.sin(w1 * t) + 0.03 * np.sin(w2 * t + 0.4)
    >>> v = 0.1 * w1 * np.cos(w1 * t) + 0.03 * w2 * np.cos(w2 * t + 0.4)
    >>> a = -0.1 * w1**2 * np.sin(w1 * t) - 0.03 * w2**2 * np.sin(w2 * t + 0.4)
    >>> force = 95.0 * a + 200.0 * v + 20.0 * np.sign(v) - 3.0
    >>> r = inverse_dynamics(t, q, force, cutoff_hz=20.0, decimate=10, stiffness=False)
    >>> {k: round(x) for k, x in r.parameters.items()}
    {'mass': 95, 'damping': 200, 'coulomb': 20, 'offset': -3}
    """
    d = _prepare(t, q, force, cutoff_hz=cutoff_hz, decimate=decimate, stiffness=stiffness,
                 velocity_deadband=velocity_deadband, source=source)
    names, x, f = d["names"], d["x"], d["f"]
    n_obs, n_par = x.shape
    norms = np.linalg.norm(x, axis=0)
    if np.any(norms == 0):
        zero = [nm for nm, v in zip(names, norms) if v == 0]
        raise FitError(f"singular regressor: the data do not excite {', '.join(zero)}", path=source)
    xs = x / norms  # column scaling: acceleration, velocity and sign differ by orders of magnitude
    sv = np.linalg.svd(xs, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not sv[-1] > _RANK_RTOL * sv[0]:
        raise FitError(f"singular regressor (condition number {cond:.3g}): the motion does not separate "
                       f"{', '.join(names)}", path=source)
    theta_s = np.linalg.lstsq(xs, f, rcond=None)[0]
    theta_ls = theta_s / norms
    active: list[int] = []
    nonneg = [i for i, nm in enumerate(names) if nm in _ID_NONNEG]
    if positive and any(theta_ls[i] < 0 for i in nonneg):
        theta_s, active = _constrained(xs, f, nonneg, theta_s)
    theta = theta_s / norms
    pred = x @ theta
    resid = f - pred
    dof = max(n_obs - (n_par - len(active)), 1)
    sigma2 = float(resid @ resid) / dof
    cov_s = sigma2 * np.linalg.inv(xs.T @ xs)
    std = np.sqrt(np.diag(cov_s)) / norms
    est = dict(zip(names, theta))
    err = dict(zip(names, std))
    return InverseDynamics(
        mass=float(est["mass"]), damping=float(est["damping"]), coulomb=float(est["coulomb"]),
        stiffness=float(est["stiffness"]) if stiffness else None, offset=float(est["offset"]),
        mass_std=float(err["mass"]), damping_std=float(err["damping"]), coulomb_std=float(err["coulomb"]),
        stiffness_std=float(err["stiffness"]) if stiffness else None, offset_std=float(err["offset"]),
        fit_percent=fit_percent(f, pred),
        residual_rms=float(np.sqrt(np.mean(resid**2))),
        n_samples_used=int(n_obs),
        active_constraints=tuple(names[i] for i in active),
        unconstrained=types.MappingProxyType({nm: float(v) for nm, v in zip(names, theta_ls)}),
        condition_number=cond,
        cutoff_hz=float(cutoff_hz),
        decimate=int(decimate),
        velocity_deadband=None if velocity_deadband is None else float(velocity_deadband),
        time_s=readonly(d["t"], dtype=float), force=readonly(f, dtype=float), force_predicted=readonly(pred, dtype=float),
        position=readonly(d["q"], dtype=float), velocity=readonly(d["v"], dtype=float), acceleration=readonly(d["a"], dtype=float),
        sign_column=readonly(d["s"], dtype=float),
    )


# Delay search: the output-error criterion. Equation-error LS over shifts is biased by position
# noise (the filtered q'', q' carry it; on the knee 7 ms → 8 ms at 5 % and 12 ms at 20 % of std(q)).
#: IV refinements of the inverse-dynamics parameters at each shift (the first from LS).
DELAY_IV_STEPS = 4
#: Diebold-Mariano statistic below which a shift's simulation error is indistinguishable from the best's.
DELAY_DM_Z = 2.0
_DISCRETISE = {"zoh": "zoh", "foh": "foh", "bl": "bilinear"}


@dataclass(frozen=True, eq=False)
class DelaySearch:
    """The input delay of the inverse-dynamics model by the simulation fit over whole-sample shifts.

    ``shift`` (samples) and ``delay_s`` the best; ``criterion``: per shift 0..max, the
    sum of squared simulation errors (units of q², or of q'² for a free axis; inf where the
    fitted model is not physical/stable); ``fit_percent`` the best's simulation fit;
    ``consistent_s``: (lowest, highest) delay whose simulation error the data do not
    distinguish from the best's (Diebold-Mariano statistic below :data:`DELAY_DM_Z`);
    ``warnings``: the delay not determined (a shift more than one sample from the best
    that the data do not distinguish from it), or at the search bound.
    """

    shift: int
    delay_s: float
    criterion: tuple[float, ...]
    fit_percent: float
    consistent_s: tuple[float, float]
    warnings: tuple[str, ...] = ()


def _simulate_id(theta, w, *, fs, stiffness, method):
    """Response of ``M s² + Fv s (+ K)`` to ``w`` (position; velocity for a free axis) and its
    free responses (a basis of the initial conditions), or None if the model is not stable."""
    m, fv = theta[0], theta[1]
    if not (m > 0 and fv > 0 and (not stiffness or theta[3] > 0)):
        return None
    if method == "zoh":
        b, a = _zoh_tf(m, fv, theta[3] if stiffness else None, 1.0 / fs)
    else:
        den = [m, fv, theta[3]] if stiffness else [m, fv]
        b, a, _ = signal.cont2discrete(([1.0], den), 1.0 / fs, method=method)
        b, a = np.ravel(b), np.ravel(a)
    y = signal.lfilter(b, a, w)
    basis = np.zeros((w.size, a.size - 1))
    for k in range(a.size - 1):
        basis[k, k] = 1.0
        basis[:, k] = signal.lfilter([1.0], a, basis[:, k])
    return y, basis


def _zoh_tf(m: float, fv: float, k: float | None, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold equivalent (b, a in z⁻¹) of 1/(m s² + fv s + k) (position) or, k None, 1/(m s + fv).

    The workbench's one discretisation (:func:`workbench.sim.zoh`, through
    :func:`~workbench.ident.sopdt.sopdt_discrete` for the second order), on a stack of one so that
    the matrix exponential is batched numpy, not ``scipy.linalg.expm``: a BLAS call on a tiny
    matrix can take milliseconds when its threads compete, and the search needs ~100.
    """
    if k is None:
        phi, gam = zoh(np.array([[[-fv / m]]]), np.array([[1.0 / m]]), dt_s=dt)
        return np.array([0.0, gam[0, 0]]), np.array([1.0, -phi[0, 0, 0]])
    from .sopdt import sopdt_discrete  # here: sopdt imports arx, which this module's callers may not need

    num, den = sopdt_discrete(Sopdt(b0=1.0 / m, a1=fv / m, a0=k / m), dt_s=dt)
    return num[:den.size], den  # no fractional delay: the last tap is exactly zero


def _dm_statistic(d: np.ndarray, lag: int) -> float:
    """Diebold-Mariano: mean of the loss differences over its Bartlett (Newey-West) standard error."""
    n = d.size
    dc = d - d.mean()
    lag = min(lag, n - 1)
    spec = np.fft.rfft(dc, 2 * n)  # the autocovariances by FFT: BLAS dot products stall when its threads compete
    acov = np.fft.irfft(spec.real ** 2 + spec.imag ** 2, 2 * n)[:lag + 1] / n
    var = float(acov[0] + 2.0 * np.sum((1.0 - np.arange(1, lag + 1) / (lag + 1)) * acov[1:]))
    return float(d.mean() / math.sqrt(var / n)) if var > 0 else math.inf


def delay_search(t, q, force, *, cutoff_hz: float, max_shift: int, stiffness: bool = True,
                 intersample: str = "zoh", source: str | None = None) -> DelaySearch:
    """The whole-sample input delay that best simulates the position, from position and force.

    At each shift m (the force acting m samples later) the inverse-dynamics model is fitted
    by LS and refined by :data:`DELAY_IV_STEPS` IDIM-IV steps (instruments: the regressors of
    the model's own simulated motion, free of the position noise), then simulated on the
    measured (filtered) force and compared with the filtered position (velocity for a
    free axis), its initial conditions fitted. Output noise adds the same amount to every
    shift's error, so the minimum is not biased by it, where the equation-error fit's is.
    The model is discretised for the record's ``intersample`` (zero-order hold: exact for a
    held force); every shift is scored on the same samples.

    No shift giving a stable model, the equation-error fit's best shift is returned with a warning.

    Parameters
    ----------
    t : array_like
        Uniform sample times (s).
    q : array_like
        Measured position (m or rad).
    force : array_like
        Force or torque (N or N·m) applied by the drive.
    cutoff_hz : float
        Low-pass cutoff (Hz) of the zero-phase filter before differentiation.
    max_shift : int
        Largest delay searched (samples).
    stiffness : bool, optional
        Include a stiffness term (False for a free axis such as EMPS).
    intersample : {'zoh', 'foh', 'bl'}, optional
        The force between samples, for the model's discretisation.
    source : str or None, optional
        The record's path, named in errors.

    Returns
    -------
    DelaySearch

    Raises
    ------
    FitError
        As :func:`inverse_dynamics`.
    """
    if intersample not in _DISCRETISE:
        raise ValueError(f"intersample must be one of {', '.join(_DISCRETISE)}, got {intersample!r}")
    if isinstance(max_shift, bool) or not isinstance(max_shift, (int, np.integer)) or max_shift < 0:
        raise ValueError(f"max_shift must be an integer >= 0, got {max_shift!r}")
    t = series("t", t, None, source)
    q = series("q", q, t.size, source)
    force = series("force", force, t.size, source)
    n = t.size - max_shift
    # the regression's own checks (samples, motion, uniform t, singular regressor) on the shortest data
    inverse_dynamics(t[:n], q[max_shift:], force[:n], cutoff_hz=cutoff_hz, stiffness=stiffness, positive=False,
                     source=source)
    fs = 1.0 / _uniform_dt(t, source)
    dt = 1.0 / fs
    sos = signal.butter(FILTER_ORDER, cutoff_hz, fs=fs, output="sos")
    edge = max(2, math.ceil(_EDGE_PERIODS * fs / cutoff_hz))
    keep = slice(edge, n - edge)
    f_f = signal.sosfiltfilt(sos, force[:n])
    method = _DISCRETISE[intersample]
    crit, resid, eq_fit = [], [], []
    for m in range(max_shift + 1):
        q_f = signal.sosfiltfilt(sos, q[m:m + n])
        v = np.gradient(q_f, dt)
        a = np.gradient(v, dt)
        s_f = signal.sosfiltfilt(sos, np.sign(v))
        x = np.column_stack([a, v, s_f] + ([q_f] if stiffness else []) + [np.ones(n)])
        target = q_f if stiffness else v
        theta = np.linalg.lstsq(x[keep], f_f[keep], rcond=None)[0]
        eq_fit.append(fit_percent(f_f[keep], x[keep] @ theta))
        r = None
        for step in range(DELAY_IV_STEPS + 1):
            sim = _simulate_id(theta, f_f - theta[2] * s_f - theta[-1], fs=fs, stiffness=stiffness, method=method)
            if sim is None:
                r = None
                break
            y, basis = sim
            e = target - y
            e = e - basis @ np.linalg.lstsq(basis[keep], e[keep], rcond=None)[0]
            r = e[keep]
            if step == DELAY_IV_STEPS:
                break
            ys = target - e  # the simulated motion, initial conditions included
            vs = np.gradient(ys, dt) if stiffness else ys
            z = np.column_stack([np.gradient(vs, dt), vs, signal.sosfiltfilt(sos, np.sign(vs))]
                                + ([ys] if stiffness else []) + [np.ones(n)])
            try:
                theta = np.linalg.solve(z[keep].T @ x[keep], z[keep].T @ f_f[keep])
            except np.linalg.LinAlgError:
                r = None
                break
        crit.append(math.inf if r is None else float(r @ r))
        resid.append(r)
    if not any(math.isfinite(c) for c in crit):
        # nothing to simulate (e.g. an inverted input, or noise that swamps the regressors): the
        # equation-error fit's best shift, said to be what it is
        best = int(np.argmax(eq_fit))
        return DelaySearch(shift=best, delay_s=best * dt, criterion=tuple(crit), fit_percent=math.nan,
                           consistent_s=(0.0, max_shift * dt), warnings=(
                               "the input delay is not determined: no delay up to the search bound gives a stable "
                               "model (M, Fv" + (", K" if stiffness else "") + " > 0) to simulate, so it is the "
                               f"equation-error fit's best ({best * dt * 1e3:g} ms), which position noise biases",))
    best = int(np.argmin(crit))
    r_best = resid[best]
    lag = 4 * math.ceil(fs / cutoff_hz)  # the residual is correlated over the filter's and the motion's time scales
    tied = [m for m in range(max_shift + 1) if m == best or (
        resid[m] is not None and _dm_statistic(resid[m] ** 2 - r_best ** 2, lag) < DELAY_DM_Z)]
    lo, hi = min(tied), max(tied)
    target_best = signal.sosfiltfilt(sos, q[best:best + n])
    if not stiffness:
        target_best = np.gradient(target_best, dt)
    fit = fit_percent(target_best[keep], target_best[keep] - r_best)
    warns = []
    if max(abs(m - best) for m in tied) > 1:
        warns.append(f"the input delay is not determined: delays from {lo * dt * 1e3:g} to {hi * dt * 1e3:g} ms "
                     f"simulate the motion equally well (best {best * dt * 1e3:g} ms)")
    if best == max_shift and best > 0:
        warns.append(f"the input delay {best * dt * 1e3:g} ms is at its search bound {max_shift * dt * 1e3:g} ms: "
                     "no interior optimum")
    return DelaySearch(shift=best, delay_s=best * dt, criterion=tuple(crit), fit_percent=fit,
                       consistent_s=(lo * dt, hi * dt), warnings=tuple(warns))


def inverse_dynamics_warnings(res: InverseDynamics) -> tuple[str, ...]:
    """Quality gate of an inverse-dynamics fit: one line per reason it cannot be stood behind.

    A poor fit (below :data:`workbench.ident.sopdt.MIN_FIT_PERCENT`: the model does not
    explain the force); a parameter held at its positivity constraint (the data want it
    negative, so it is not identified and the others absorb the difference); a negative
    mass, damping, Coulomb or stiffness (possible without the constraint).
    """
    from .sopdt import MIN_FIT_PERCENT

    warns = []
    if not res.fit_percent >= MIN_FIT_PERCENT:
        warns.append(f"poor fit: the inverse-dynamics model explains {res.fit_percent:.1f} % of the force "
                     f"(below {MIN_FIT_PERCENT:g} %); check the input/output columns, the units and the delay")
    for name in res.active_constraints:
        warns.append(f"{name} is held at its positivity constraint 0 (unconstrained estimate "
                     f"{res.unconstrained[name]:.4g}): the data do not identify it, and the other parameters absorb it")
    for name in _ID_NONNEG:
        value = getattr(res, name)
        if value is not None and name not in res.active_constraints and not value >= 0:
            warns.append(f"non-physical inverse dynamics: {name} = {value:.4g} < 0")
    return tuple(warns)


def validate_inverse_dynamics(model: InverseDynamics, t, q, force, *,
                              source: str | None = None) -> InverseDynamicsCheck:
    """Predict the force of another record with a fitted model (the EMPS "cross-test validation").

    The record is filtered, differentiated, trimmed and decimated exactly as in the fit
    (same cutoff, decimation and deadband), so the comparison is like for like.

    Raises
    ------
    FitError
        As :func:`inverse_dynamics` for unusable data.
    """
    if not isinstance(model, InverseDynamics):
        raise TypeError(f"model must be an InverseDynamics result, got {type(model).__name__}")
    stiff = model.stiffness is not None
    d = _prepare(t, q, force, cutoff_hz=model.cutoff_hz, decimate=model.decimate, stiffness=stiff,
                 velocity_deadband=model.velocity_deadband, source=source)
    theta = np.array([model.mass, model.damping, model.coulomb] + ([model.stiffness] if stiff else []) + [model.offset])
    pred = d["x"] @ theta
    f = d["f"]
    resid = f - pred
    return InverseDynamicsCheck(
        fit_percent=fit_percent(f, pred),
        relative_error_percent=100.0 * float(np.linalg.norm(resid) / np.linalg.norm(f)),
        residual_rms=float(np.sqrt(np.mean(resid**2))),
        n_samples_used=int(f.size),
        time_s=readonly(d["t"], dtype=float), force=readonly(f, dtype=float), force_predicted=readonly(pred, dtype=float),
    )
