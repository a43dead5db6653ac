"""Recursive least squares with forgetting, and the Kalman random-walk variant.

Model: ``y[k] = φ[k]ᵀ θ + v[k]``. Every estimator here does one sample per
:meth:`RlsBank.update` call: a *time update* (forgetting, or the random walk's
process noise) followed by a *measurement update* with the a-priori error
``e = y − φᵀθ``. Schemes (``scheme=``):

``exponential``
    ``P̃ = P/λ``: every direction forgets at the rate λ, excited or not. When the
    excitation fades, ``P`` grows like ``λ^−k`` in the unexcited directions
    (covariance wind-up) and the next burst of data throws θ about. Kept as the
    textbook reference; use it with the excitation monitor's freeze.
``directional``
    Kulhavý's directional forgetting (Kulhavý 1987, *Automatica* 23(5); the
    information form of Bittanti, Bolzern & Campi 1990): only the information along
    the incoming regressor is discounted, by the factor μ, so directions the data do
    not excite are never forgotten and cannot wind up. In covariance form, with
    ``u = Pφ`` and ``r = φᵀPφ``: ``P̃ = P + ((1 − μ)/μ)·u uᵀ/r`` (which makes
    ``φᵀP̃φ = r/μ``: the information along φ is scaled by μ, every direction
    orthogonal to φ keeps its information). The discount is skipped when the sample
    carries almost no information relative to what is known (``r/σ² <
    directional_floor``), and while ``trace P`` has reached ``max_trace`` (default:
    the initial trace, i.e. never less certain than the prior; checked every
    :data:`_GUARD_EVERY` samples, so it may be passed by at most that many discounts):
    a regressor whose size fades slowly would otherwise still let ``P`` grow.
``bounded``
    Exponential forgetting with a covariance bound: ``P̃ = P/λₖ`` with
    ``λₖ = clip(trace P / max_trace, λ, 1)``, so ``trace P̃ <= max_trace`` always
    (a constant-trace-bound variant in the spirit of Salgado, Goodwin & Middleton
    1988). The memory is λ's while there is excitation and grows to infinity as the
    bound is reached.
``kalman``
    The parameters are a random walk ``θ[k] = θ[k−1] + w``, ``w ~ N(0, Q)``:
    ``P̃ = P + Q`` and ``σ²`` is the measurement noise variance. ``P`` is then a
    covariance in the usual sense; unexcited directions grow linearly by Q (no
    forgetting factor), optionally capped by ``max_trace``.
``none``
    Plain recursive least squares (λ = 1).

Numerics: the covariance is carried as a square root ``P = S Sᵀ`` (Potter's
square-root measurement update, Bierman, *Factorization Methods for Discrete
Sequential Estimation*, 1977, ch. V), so ``P`` is symmetric positive semi-definite by
construction and ``S`` stays nonsingular: each update multiplies ``S`` by
``I − γα f fᵀ`` with ``γα |f|² < 1``. The forgetting time updates above are rank-one
changes of ``S`` that fold into the same rank-one correction, so one sample costs two
small matrix-vector products and one outer product (derivation in
:meth:`RlsBank._step_numpy`; compiled with numba by default,
:mod:`workbench.online._kernels`); the Kalman time update re-triangularises ``[S, Q^½]``
by a QR decomposition. :attr:`RlsBank.covariance` returns ``S Sᵀ`` symmetrised.

Hand-written rather than taken from ``padasip`` (exponential forgetting only, no
covariance guarantee) or ``sysidentpy`` (batch-only RLS over a whole record): the
estimators here run one sample at a time, inside a 1 kHz loop, and a bank of them
updates in one vectorised call (:class:`RlsBank`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SCHEMES", "ENGINES", "RlsBank", "Rls", "KalmanRandomWalk", "compiled"]

SCHEMES = ("exponential", "directional", "bounded", "kalman", "none")
#: ``engine=``: ``compiled`` the per-sample update compiled with numba (:mod:`workbench.online._kernels`,
#: compiled on first use and cached on disk), ``numpy`` the vectorised numpy reference it is tested equal to.
ENGINES = ("compiled", "numpy")

#: Default directional floor, as a fraction of (1 − μ): at steady excitation a sample
#: brings r/σ² ≈ 1 − μ of new information relative to what is known, so the discount
#: stops once the regressor has dropped a hundredfold in size.
_DIRECTIONAL_FLOOR_FRACTION = 0.01
#: Updates between exact recomputations of the carried-along trace P (``bounded``).
_TRACE_REFRESH = 256
#: Updates between checks of ``trace P < max_trace`` for ``directional``: between checks
#: the discount may lift the trace by at most this many times (1 − μ)/μ·λ_max(P).
_GUARD_EVERY = 16

# numpy >= 2.2 has stacked matrix-vector gufuncs, a few microseconds faster per call
# than the einsum equivalents at these sizes; older numpy gets the einsum.
_vecmat = getattr(np, "vecmat", None) or (lambda v, m: np.einsum("bi,bij->bj", v, m))
_matvec = getattr(np, "matvec", None) or (lambda m, v: np.einsum("bij,bj->bi", m, v))
_vecdot = getattr(np, "vecdot", None) or (lambda a, b: np.einsum("bi,bi->b", a, b))


_kernels = None


def compiled():
    """The compiled per-sample kernels (:mod:`workbench.online._kernels`), imported (and numba with it) on first use."""
    global _kernels
    if _kernels is None:
        from . import _kernels as k

        _kernels = k
    return _kernels


def check_engine(engine) -> str:
    """``engine`` if it is one of :data:`ENGINES`, else ValueError."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(map(repr, ENGINES))}, got {engine!r}")
    return engine


def _as_matrix(value, n: int, name: str) -> np.ndarray:
    """A scalar (times I), a diagonal (n,) or an (n, n) symmetric positive definite matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.eye(n) * float(a)
    elif a.shape == (n,):
        a = np.diag(a)
    elif a.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, shape ({n},) or ({n}, {n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(a, a.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{name} must be symmetric")
    return a


def _sqrt_pd(a: np.ndarray, name: str) -> np.ndarray:
    try:
        return np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None


class RlsBank:
    """``n_estimators`` independent RLS estimators of ``n_params`` parameters, updated together.

    All share the scheme and its settings; each has its own θ and covariance. One
    :meth:`update` call advances every estimator by one sample with its own
    regressor, so a bank of candidate models (e.g. one per delay) costs about as much
    numpy overhead as a single estimator.

    Parameters
    ----------
    n_estimators, n_params : int
        Bank size B and parameter count n.
    scheme : {"exponential", "directional", "bounded", "kalman", "none"}
        Forgetting scheme (see the module docstring).
    forgetting : float, optional
        λ (exponential, bounded) or μ (directional), in (0, 1]; default 0.995.
        Effective memory 1/(1 − λ) samples. Not used by ``kalman`` and ``none``.
    initial_covariance : float or array_like
        P₀: scalar (× I), diagonal (n,) or (n, n), the same for every estimator.
    theta0 : array_like, optional
        Initial estimates, (n,) or (B, n); zero by default.
    noise_variance : float
        σ² of the measurement equation. For the forgetting schemes 1 gives the
        textbook RLS (``P`` is then the inverse of the weighted information matrix,
        to be multiplied by the residual variance for a covariance); for ``kalman``
        it is the measurement noise variance in the units of ``y``.
    process_noise : float or array_like, optional
        Q (``kalman`` only, required there): scalar (× I), diagonal or (n, n).
    max_trace : float, optional
        Upper bound on ``trace P`` kept by ``bounded`` (required there; default the
        initial trace), ``directional`` (default the initial trace) and ``kalman``
        (default none). Not allowed for ``exponential`` and ``none``.
    directional_floor : float, optional
        ``directional`` only: smallest relative information ``r/σ²`` of a sample for
        which the discount is applied; default ``0.01·(1 − μ)``.
    engine : {"compiled", "numpy"}
        ``compiled`` (default): the per-sample update as one numba call (a few µs for a
        bank of 20; compiled on the first use, then cached on disk); ``numpy``: the
        vectorised reference, the same equations (equal to rounding, tested).

    Examples
    --------
    Two estimators, each with its own regression, updated together:

    >>> import numpy as np
    >>> from workbench.online import RlsBank
    >>> rng = np.random.default_rng(0)
    >>> bank = RlsBank(2, 2, scheme="exponential", forgetting=0.99, initial_covariance=1e3)
    >>> truth = np.array([[1.0, -2.0], [3.0, 0.5]])
    >>> for _ in range(500):
    ...     phi = rng.standard_normal((2, 2))
    ...     _ = bank.update(phi, np.sum(truth * phi, axis=1) + 0.01 * rng.standard_normal(2))
    >>> np.round(bank.theta, 2).tolist()
    [[1.0, -2.0], [3.0, 0.5]]
    """

    def __init__(self, n_estimators: int, n_params: int, *, scheme: str = "directional",
                 forgetting: float | None = None, initial_covariance=1.0, theta0=None, noise_variance: float = 1.0,
                 process_noise=None, max_trace: float | None = None, directional_floor: float | None = None,
                 engine: str = "compiled"):
        for name, v in (("n_estimators", n_estimators), ("n_params", n_params)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(map(repr, SCHEMES))}, got {scheme!r}")
        b, n = int(n_estimators), int(n_params)
        self.n_estimators, self.n_params, self.scheme = b, n, scheme
        if forgetting is not None and scheme in ("kalman", "none"):
            raise ValueError(f"forgetting does not apply to scheme {scheme!r}")
        lam = 0.995 if forgetting is None else forgetting
        if isinstance(lam, bool) or not (isinstance(lam, (int, float, np.floating)) and 0 < lam <= 1):
            raise ValueError(f"forgetting must be a number in (0, 1], got {forgetting!r}")
        self.forgetting = float(lam) if scheme not in ("kalman", "none") else 1.0
        if not (isinstance(noise_variance, (int, float, np.floating)) and math.isfinite(noise_variance)
                and noise_variance > 0):
            raise ValueError(f"noise_variance must be finite and > 0, got {noise_variance!r}")
        self.noise_variance = float(noise_variance)

        p0 = _as_matrix(initial_covariance, n, "initial_covariance")
        s0 = _sqrt_pd(p0, "initial_covariance")
        self._p0 = p0
        trace0 = float(np.trace(p0))
        if scheme == "kalman":
            if process_noise is None:
                raise ValueError("scheme 'kalman' needs process_noise (Q of the parameter random walk)")
            q = _as_matrix(process_noise, n, "process_noise")
            if np.any(np.linalg.eigvalsh(q) < -1e-15 * max(1.0, float(np.abs(q).max()))):
                raise ValueError("process_noise must be positive semi-definite")
            w, v = np.linalg.eigh(q)
            # a square root Q^½ with Q = Q^½ Q^½ᵀ that also exists for a singular Q
            self._q_sqrt_t = (v * np.sqrt(np.clip(w, 0.0, None))).T.copy()
        elif process_noise is not None:
            raise ValueError(f"process_noise applies to scheme 'kalman' only, not {scheme!r}")
        if max_trace is not None:
            if scheme in ("exponential", "none"):
                raise ValueError(f"max_trace does not apply to scheme {scheme!r} (use 'bounded')")
            if not (isinstance(max_trace, (int, float, np.floating)) and math.isfinite(max_trace) and max_trace > 0):
                raise ValueError(f"max_trace must be finite and > 0, got {max_trace!r}")
        if scheme in ("bounded", "directional") and max_trace is None:
            max_trace = trace0
        self.max_trace = None if max_trace is None else float(max_trace)
        if directional_floor is not None and scheme != "directional":
            raise ValueError("directional_floor applies to scheme 'directional' only")
        if directional_floor is None:
            directional_floor = _DIRECTIONAL_FLOOR_FRACTION * (1.0 - self.forgetting)
        if not (isinstance(directional_floor, (int, float, np.floating)) and directional_floor >= 0):
            raise ValueError(f"directional_floor must be >= 0, got {directional_floor!r}")
        self.directional_floor = float(directional_floor)

        # [S | θ] in one array: one matrix-vector product gives both Sᵀφ and φᵀθ
        self._aug = np.zeros((b, n, n + 1))
        self._aug[:, :, :n] = s0
        if theta0 is not None:
            t0 = np.asarray(theta0, dtype=float)
            if t0.shape not in ((n,), (b, n)) or not np.all(np.isfinite(t0)):
                raise ValueError(f"theta0 must be finite with shape ({n},) or ({b}, {n}), got {t0.shape}")
            self._aug[:, :, n] = t0
        self._s = self._aug[:, :, :n]  # views
        self._theta = self._aug[:, :, n]
        self._w = np.empty((b, n + 1))
        self._outer = np.empty((b, n, n + 1))
        # the int state the compiled step reads: scheme, freeze, samples updated, guard and refresh periods
        self._ist = np.array([SCHEMES.index(scheme), 0, 0, _GUARD_EVERY, _TRACE_REFRESH], dtype=np.int64)
        self._trace = np.full(b, trace0)
        # constants: directional 1 + βr = μ^(−½) (also λ^(−½) for exponential), β·r = μ^(−½) − 1
        self._g_dir = self.forgetting ** -0.5
        self._g_dir3 = self._g_dir**3
        self._beta_num = self._g_dir - 1.0
        self.forgetting_inv = 1.0 / self.forgetting
        self._floor_s2 = self.directional_floor * self.noise_variance
        self._room = np.ones(b, dtype=bool)
        self.engine = check_engine(engine)
        q_sqrt_t = getattr(self, "_q_sqrt_t", None)
        self._consts = np.array([self.noise_variance, self.forgetting, self.forgetting_inv, self._g_dir,
                                 self._g_dir3, self._beta_num, self._floor_s2,
                                 np.inf if self.max_trace is None else self.max_trace,
                                 0.0 if q_sqrt_t is None else float(np.sum(q_sqrt_t**2))])
        self._q_arg = np.zeros((n, n)) if q_sqrt_t is None else np.ascontiguousarray(q_sqrt_t)
        self._y_one = np.empty(1)
        self._work = np.empty((b, 2 * n + 4))
        self._kernel = compiled().rls_step if self.engine == "compiled" else None

    # --- state -------------------------------------------------------------------------
    @property
    def n_updates(self) -> int:
        """Samples that updated the bank (frozen ones not counted)."""
        return int(self._ist[2])

    @n_updates.setter
    def n_updates(self, value: int) -> None:
        self._ist[2] = value

    @property
    def theta(self) -> np.ndarray:
        """Current estimates, (B, n) (a copy)."""
        return self._theta.copy()

    def theta_of(self, index: int) -> np.ndarray:
        """Estimator ``index``'s current estimate, (n,) (a copy; cheaper than ``theta[index]``)."""
        return self._theta[index].copy()

    @property
    def sqrt_covariance(self) -> np.ndarray:
        """S with P = S Sᵀ, (B, n, n) (a copy)."""
        return self._s.copy()

    @property
    def covariance(self) -> np.ndarray:
        """P = S Sᵀ, (B, n, n), symmetrised (a copy)."""
        p = np.matmul(self._s, self._s.transpose(0, 2, 1))
        return 0.5 * (p + p.transpose(0, 2, 1))

    @property
    def covariance_trace(self) -> np.ndarray:
        """trace P = ‖S‖²_F per estimator, (B,), computed afresh."""
        return np.einsum("bij,bij->b", self._s, self._s)

    def compiled_state(self) -> tuple:
        """The arrays the compiled step works on, in place: ``(aug, ist, c, trace, room, q_sqrt_t, work)``.

        For a caller's own compiled per-sample kernel that calls
        :func:`workbench.online._kernels.rls_step_into` (one numba call for its work and the
        bank's); valid for the bank's life (nothing here rebinds them on the compiled engine).

        Raises
        ------
        ValueError
            On the numpy engine (it has no compiled state).
        """
        if self.engine != "compiled":
            raise ValueError("compiled_state: the bank runs on the numpy engine")
        return self._aug, self._ist, self._consts, self._trace, self._room, self._q_arg, self._work

    def predict(self, phi) -> np.ndarray:
        """``φᵀθ`` per estimator for regressors (B, n)."""
        phi = np.asarray(phi, dtype=float)
        return np.einsum("bi,bi->b", phi, self._theta)

    def restart(self, covariance=None, *, add: bool = False) -> None:
        """Covariance resetting, e.g. after a detected change of the plant; θ is kept.

        ``add=False``: ``P`` back to ``covariance`` (default the initial one), i.e.
        everything learnt is forgotten except the current estimate as the prior mean.
        ``add=True``: ``P ← P + covariance``, which never makes any direction more
        certain than it was (a reset to a fixed P would pin directions the data never
        excite to whatever values they had drifted to).
        """
        c = self._p0 if covariance is None else _as_matrix(covariance, self.n_params, "covariance")
        if add:
            w, v = np.linalg.eigh(c)
            if w[0] < -1e-15 * max(1.0, float(np.abs(w).max())):
                raise ValueError("covariance must be positive semi-definite")
            c_sqrt_t = (v * np.sqrt(np.clip(w, 0.0, None))).T
            b, n = self.n_estimators, self.n_params
            stacked = np.concatenate([self._s.transpose(0, 2, 1), np.broadcast_to(c_sqrt_t, (b, n, n))], axis=1)
            self._s[...] = np.linalg.qr(stacked, mode="r").transpose(0, 2, 1)
        else:
            self._s[...] = _sqrt_pd(c, "covariance")
        self._trace[...] = self.covariance_trace  # in place: compiled_state() hands these arrays out
        self._room[...] = True

    # --- the update ----------------------------------------------------------------------
    def update(self, phi, y, *, freeze: bool = False) -> np.ndarray:
        """One sample for every estimator; returns the a-priori errors ``y − φᵀθ``, (B,).

        Parameters
        ----------
        phi : array_like
            Regressors, (B, n) (or (n,): the same for all).
        y : float or array_like
            Targets, scalar or (B,).
        freeze : bool
            Only compute the errors: no forgetting, no update (what the estimators do
            when the excitation monitor says the data carry no information).
        """
        b, n = self.n_estimators, self.n_params
        # writable C-contiguous copies: the compiled step is compiled for those (a broadcast view
        # would be another type, and another compilation)
        phi = np.array(np.broadcast_to(np.asarray(phi, dtype=float), (b, n)), order="C")
        y = np.array(np.broadcast_to(np.asarray(y, dtype=float), (b,)), order="C")
        if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(y))):
            raise ValueError("non-finite regressor or target")
        return self.step(phi, y, freeze=freeze)

    def step(self, phi: np.ndarray, y, *, freeze: bool = False) -> np.ndarray:
        """:meth:`update` without its input checks: the batched step an estimator calls every sample.

        Parameters
        ----------
        phi : ndarray
            Regressors, float (B, n), finite (not checked); C-contiguous and writable, else
            the compiled engine compiles (once, cached) another version for that layout.
        y : float or ndarray
            The target, a float for all or a float (B,) array, finite (not checked).
        freeze : bool
            As :meth:`update`.

        Returns
        -------
        ndarray
            The a-priori errors ``y − φᵀθ``, (B,) (a new array).
        """
        if self._kernel is None:
            return self._step_numpy(phi, y, freeze)
        if type(y) is not np.ndarray or y.ndim == 0:
            self._y_one[0] = y
            y = self._y_one
        ist = self._ist
        ist[1] = freeze
        return self._kernel(self._aug, phi, y, ist, self._consts, self._trace, self._room, self._q_arg, self._work)

    def _step_numpy(self, phi: np.ndarray, y, freeze: bool) -> np.ndarray:
        """The reference update (numpy); :mod:`workbench.online._kernels` compiles the same equations.

        Time update written as ``S̃ = (S + β u fᵀ)/√λ`` with ``f = Sᵀφ``, ``u = S f = Pφ``
        and ``r = fᵀf = φᵀPφ``: exponential/bounded have β = 0 and λ = λₖ; directional
        has λ = 1 and β = (μ^−½ − 1)/r, which gives ``S̃S̃ᵀ = P + ((1 − μ)/μ) u uᵀ/r``.
        Then ``f̃ = S̃ᵀφ = g f`` and ``S̃f̃ = g² u`` with ``g = (1 + βr)/√λ``, so Potter's
        measurement update ``S⁺ = S̃ − γα (S̃f̃) f̃ᵀ``, ``α = 1/(f̃ᵀf̃ + σ²)``,
        ``γ = 1/(1 + √(ασ²))``, collapses to ``S⁺ = S/√λ + κ u fᵀ`` with
        ``κ = β/√λ − γαg³``, and the gain is ``K = α g² u``.

        Written for speed at small sizes (numpy's per-call overhead dominates there):
        the gufuncs ``vecmat``/``matvec``/``vecdot``, one outer product for S and θ
        together, ``trace P`` carried along (bounded) or checked every
        :data:`_GUARD_EVERY` samples (directional) instead of recomputed, and a scalar
        path when every estimator of the bank takes the same branch.
        """
        aug, n = self._aug, self.n_params
        scheme = self.scheme
        if scheme == "kalman" and not freeze:
            self._kalman_time_update()
        fa = _vecmat(phi, aug)  # [Sᵀφ, φᵀθ]
        f = fa[:, :n]
        e = y - fa[:, n]
        if freeze:
            return e
        u = _matvec(self._s, f)
        r = _vecdot(f, f)
        s2 = self.noise_variance
        # α and γα are used as 1/D and 1/(D + √(Dσ²)), D = g²r + σ² (fewer array operations)
        if scheme == "directional":
            if self.n_updates % _GUARD_EVERY == 0:
                self._room = self.covariance_trace < self.max_trace
            r_safe = np.maximum(r, 1e-300)  # φ = 0 gives f = u = 0: any finite κ leaves S alone
            apply = (r > self._floor_s2) & self._room
            if apply.all():
                g2 = self.forgetting_inv
                d = g2 * r + s2
                root = np.sqrt(d) if s2 == 1.0 else np.sqrt(d * s2)
                kappa = self._beta_num / r_safe - self._g_dir3 / (d + root)
            else:
                a = apply.astype(float)
                g = 1.0 + self._beta_num * a
                g2 = g * g
                d = g2 * r + s2
                kappa = self._beta_num * a / r_safe - g2 * g / (d + np.sqrt(d * s2))
        elif scheme == "bounded":
            # exact bound: trace P carried along, λₖ = clip(trace P / max_trace, λ, 1)
            lam = np.clip(self._trace / self.max_trace, self.forgetting, 1.0)
            inv_sqrt = 1.0 / np.sqrt(lam)
            self._s *= inv_sqrt[:, None, None]
            g2 = 1.0 / lam
            d = g2 * r + s2
            kappa = -(g2 * inv_sqrt) / (d + np.sqrt(d * s2))
            # trace P⁺ = trace P̃ − α‖S̃f̃‖² = trace P/λₖ − α g⁴ ‖u‖²
            self._trace = self._trace * g2 - g2 * g2 / d * _vecdot(u, u)
        elif scheme == "exponential":
            self._s *= self._g_dir  # λ^(−½)
            g2 = self.forgetting_inv
            d = g2 * r + s2
            kappa = -(g2 * self._g_dir) / (d + np.sqrt(d * s2))
        else:  # none, kalman (its time update is done)
            g2 = 1.0
            d = r + s2
            kappa = -1.0 / (d + np.sqrt(d * s2))
        # one outer product updates S and θ together: [S | θ] += u ⊗ [κ f, α g² e], α = 1/D
        w = self._w
        np.multiply(kappa[:, None], f, out=w[:, :n])
        np.divide(g2 * e, d, out=w[:, n])
        np.multiply(u[:, :, None], w[:, None, :], out=self._outer)
        aug += self._outer
        self.n_updates += 1
        if scheme == "bounded" and self.n_updates % _TRACE_REFRESH == 0:
            self._trace = self.covariance_trace  # drop the carried-along rounding
        return e

    def _kalman_time_update(self) -> None:
        """S̃ with S̃S̃ᵀ = SSᵀ + Q, from the QR decomposition of [Sᵀ; Q^½ᵀ] (square-root form kept)."""
        b, n = self.n_estimators, self.n_params
        stacked = np.concatenate([self._s.transpose(0, 2, 1), np.broadcast_to(self._q_sqrt_t, (b, n, n))], axis=1)
        if self.max_trace is not None:
            room = self.covariance_trace + float(np.sum(self._q_sqrt_t**2)) <= self.max_trace
            if not room.all():
                stacked[~room, n:, :] = 0.0
        rr = np.linalg.qr(stacked, mode="r")  # RᵀR = SSᵀ + Q
        self._s[...] = rr.transpose(0, 2, 1)
        self._trace = np.einsum("bij,bij->b", self._s, self._s)


class Rls:
    """One recursive least-squares estimator (a :class:`RlsBank` of one); same options.

    ``update(phi, y)`` takes the regressor (n,) and the target, returns the a-priori
    error ``y − φᵀθ`` as a float.

    Parameters
    ----------
    n_params : int
        Length of φ.
    **options
        Those of :class:`RlsBank` (``scheme``, ``forgetting``, ``initial_covariance``, ...);
        unknown ones are rejected.
    """

    def __init__(self, n_params: int, **options):
        self._bank = RlsBank(1, n_params, **options)
        self.n_params = int(n_params)
        self.scheme = self._bank.scheme

    def update(self, phi, y: float, *, freeze: bool = False) -> float:
        """One sample; returns the a-priori error (see :meth:`RlsBank.update`)."""
        phi = np.asarray(phi, dtype=float)
        if phi.shape != (self.n_params,):
            raise ValueError(f"phi must have shape ({self.n_params},), got {phi.shape}")
        return float(self._bank.update(phi[None, :], np.asarray([y], dtype=float), freeze=freeze)[0])

    def predict(self, phi) -> float:
        return float(self._bank.predict(np.asarray(phi, dtype=float)[None, :])[0])

    @property
    def bank(self) -> RlsBank:
        """The underlying bank of one (its :meth:`RlsBank.step` is the unchecked per-sample update)."""
        return self._bank

    def restart(self, covariance=None, *, add: bool = False) -> None:
        """See :meth:`RlsBank.restart`."""
        self._bank.restart(covariance, add=add)

    @property
    def theta(self) -> np.ndarray:
        """Current estimate, (n,)."""
        return self._bank.theta[0]

    @property
    def covariance(self) -> np.ndarray:
        """P = S Sᵀ, (n, n), symmetric."""
        return self._bank.covariance[0]

    @property
    def covariance_trace(self) -> float:
        return float(self._bank.covariance_trace[0])

    @property
    def n_updates(self) -> int:
        return self._bank.n_updates


class KalmanRandomWalk(Rls):
    """Kalman filter for random-walk parameters: ``θ[k] = θ[k−1] + w``, ``y = φᵀθ + v``.

    ``process_noise`` is Q (the covariance of w per sample), ``noise_variance`` the
    variance of v; the tracking memory follows from their ratio instead of a
    forgetting factor. Square-root form as :class:`RlsBank`.

    Parameters
    ----------
    n_params : int
        Length of φ.
    process_noise : float or array_like
        Q, the random walk's covariance per sample (scalar, diagonal (n,) or (n, n)).
    noise_variance : float
        Variance of the measurement noise v.
    initial_covariance : float or array_like, optional
        P at the start.
    theta0 : array_like or None, optional
        θ at the start (zeros by default).
    max_trace : float or None, optional
        Bound on trace P.
    engine : {'compiled', 'numpy'}, optional
        The compiled per-sample update (default) or the numpy reference.
    """

    def __init__(self, n_params: int, *, process_noise, noise_variance: float, initial_covariance=1.0,
                 theta0=None, max_trace: float | None = None, engine: str = "compiled"):
        super().__init__(n_params, scheme="kalman", process_noise=process_noise, noise_variance=noise_variance,
                         initial_covariance=initial_covariance, theta0=theta0, max_trace=max_trace, engine=engine)
