"""Excitation monitor: do the recent data determine the parameters?

A recursive estimator with forgetting keeps adapting whatever the data; when the
input stops exciting some parameter combination, exponential forgetting winds the
covariance up and the estimate wanders off with the noise. The monitor answers the
question the estimator cannot: over the last ``window_samples`` (an exponential
window), how well would the data alone pin the parameters down?

It keeps the windowed information matrix of the regression ``y = φᵀθ + v`` together
with its cross terms, ``R = Σ ρ^(k−i) z zᵀ`` with ``z = [φ, y]`` (one outer product a
sample), and every ``check_every`` samples solves the windowed least-squares problem
from it:

* ``θ_w`` and the residual variance ``σ²_w`` of the window's own fit (independent of
  the recursive estimator's state, so a wrong estimate cannot make the monitor freeze
  it for good). The noise level used is the smaller of ``σ²_w`` and a floor that
  follows σ²_w down at once and up only slowly: a plant change inflates the window's
  residual with model error for a window's length, and that must not read as "the
  data carry no information";
* the covariance of the parameter combinations of interest ``ψ = Tθ``,
  ``C = σ² T R_φφ⁻¹ Tᵀ``, each combination divided by its scale (its magnitude
  ``|Sθ|`` in a reference, a nominal model or the recursive estimate, else in the
  window's estimate; for a parameter that is near zero, the value at which it would
  explain ``floor_fraction`` of the target's RMS);
* the **level**: ``√λ_max`` of that normalised covariance, i.e. one over the square
  root of the smallest eigenvalue of the normalised information matrix: the relative
  standard error of the worst-determined combination. ``excited`` is
  ``level <= threshold``.

A regressor confined to a subspace (a single sine exciting a model with more than
two parameters, an input that has stopped) makes ``R_φφ`` singular to rounding and
the level infinite. The estimators in :mod:`workbench.online` freeze (neither forget
nor update) while ``excited`` is false.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["WindowedInformation", "ExcitationMonitor", "InformationMonitor"]

# Eigenvalue ratio below which the (diagonally normalised) information matrix counts
# as singular: the data then span fewer directions than there are parameters.
_SINGULAR_RTOL = 1e-13


class WindowedInformation:
    """Exponentially windowed ``R = Σ ρ^(k−i) z zᵀ``, ``z = [φ, y]``, for a set of regressions at once.

    The samples since the last read are kept in a block and added as one weighted
    product ``Zᵀ W Z`` when :attr:`matrix` is read (one BLAS call per block instead of
    an outer product per sample). Shapes: ``n_sets`` regressions of ``n_params``.

    Parameters
    ----------
    n_sets, n_params : int
        Number of regressions B and parameters n.
    window_samples : float
        Effective window 1/(1 − ρ) (samples).
    block : int
        Samples buffered between folds (the matrix is exact at every read).
    """

    def __init__(self, n_sets: int, n_params: int, *, window_samples: float, block: int = 20):
        self.n_sets, self.n_params = int(n_sets), int(n_params)
        self.window_samples = float(window_samples)
        self.rho = 1.0 - 1.0 / self.window_samples
        self.block = int(block)
        b, n = self.n_sets, self.n_params
        self._r = np.zeros((b, n + 1, n + 1))
        self._z = np.empty((self.block, b, n + 1))
        self._w = self.rho ** np.arange(self.block - 1, -1, -1, dtype=float)
        self._fill = 0
        self._weight = 0.0

    def update(self, phi, y) -> None:
        """Add one sample: ``phi`` (B, n) or (n,), ``y`` (B,) or scalar."""
        if self._fill == self.block:
            self._fold()
        z = self._z[self._fill]
        z[:, :-1] = phi
        z[:, -1] = y
        self._fill += 1

    def row(self) -> np.ndarray:
        """The buffer row ``z = [φ, y]`` (B, n+1) of the next sample, to be filled in place before :meth:`push`.

        :meth:`update` in two steps, for a compiled caller that writes the row itself.
        """
        if self._fill == self.block:
            self._fold()
        return self._z[self._fill]

    def push(self) -> None:
        """Count the row just filled (see :meth:`row`)."""
        self._fill += 1

    def _fold(self) -> None:
        k = self._fill
        if k == 0:
            return
        z = self._z[:k]
        w = self._w[self.block - k:]  # ρ^(k−1−i): the newest sample has weight 1
        decay = self.rho**k
        self._r *= decay
        self._r += np.matmul(z.transpose(1, 2, 0) * w, z.transpose(1, 0, 2))  # Σ_k w_k z_k z_kᵀ per set
        self._weight = decay * self._weight + float(w.sum())
        self._fill = 0

    @property
    def matrix(self) -> np.ndarray:
        """The windowed ``R`` per regression, (B, n+1, n+1) (a view: do not modify)."""
        self._fold()
        return self._r

    @property
    def weight(self) -> float:
        """Σ ρ^i: the effective number of samples in the window so far."""
        self._fold()
        return self._weight

    def folded(self) -> tuple[np.ndarray, float]:
        """``(R, weight)`` as of the last fold, without folding the pending samples (cheap)."""
        return self._r, self._weight

    def residual_sums(self) -> np.ndarray:
        """Weighted residual sum of squares of each regression's windowed least squares, (B,).

        The Schur complement ``R_yy − R_yφ R_φφ⁻¹ R_φy``, read off a Cholesky factor of R
        (its last diagonal element squared); a tiny ridge keeps rank-deficient windows
        factorable (their residual is then that of the regularised fit).
        """
        r = self.matrix
        d = np.einsum("bii->bi", r)
        ridge = 1e-12 * np.maximum(d, 1e-300)
        chol = np.linalg.cholesky(r + ridge[:, :, None] * np.eye(self.n_params + 1))
        return chol[:, -1, -1] ** 2


class ExcitationMonitor:
    """Windowed information of a linear regression and the decision "excited or not".

    Parameters
    ----------
    n_params : int
        Length of φ.
    window_samples : float
        Effective length of the exponential window, 1/(1 − ρ) samples (> n_params).
    threshold : float
        Largest relative standard error (worst direction) still called excited.
    check_every : int
        Samples between evaluations (the decision is held in between); the
        information itself is accumulated every sample.
    combinations : array_like, optional
        T, (m, n): the combinations ψ = Tθ the decision is about (default: every
        parameter). Directions outside them (nuisance) may stay unexcited.
    scale_combinations : array_like, optional
        S, (m, n): each combination is judged relative to ``|S_j θ_w|`` (default T;
        e.g. a tap difference relative to the tap sum).
    floor_fraction : float
        With the default combinations: a parameter near zero is judged relative to
        the value that would explain this fraction of the target's RMS.
    noise_window_factor : float
        The noise level is the window's residual variance, but one that rises only
        over this many windows (it falls at once): see :meth:`evaluate`.
    reference_theta : callable, optional
        Returns the parameters whose size the combinations are judged against (a
        nominal model, or the recursive estimator's estimate); default the window's own
        estimate. That one is erratic exactly when it matters: a window that does not
        determine it gives large values (which would make the relative error look small),
        and one that straddles a change of the plant gives odd ones.
    """

    def __init__(self, n_params: int, *, window_samples: float, threshold: float = 0.05, check_every: int = 10,
                 combinations=None, scale_combinations=None, floor_fraction: float = 0.01,
                 noise_window_factor: float = 10.0, reference_theta: Callable[[], np.ndarray] | None = None):
        if isinstance(n_params, bool) or not isinstance(n_params, (int, np.integer)) or n_params < 1:
            raise ValueError(f"n_params must be an integer >= 1, got {n_params!r}")
        n = int(n_params)
        if not (isinstance(window_samples, (int, float, np.floating)) and math.isfinite(window_samples)
                and window_samples > n + 1):
            raise ValueError(f"window_samples must be finite and > n_params + 1 = {n + 1}, got {window_samples!r}")
        if not (isinstance(threshold, (int, float, np.floating)) and threshold > 0):
            raise ValueError(f"threshold must be > 0, got {threshold!r}")
        if isinstance(check_every, bool) or not isinstance(check_every, (int, np.integer)) or check_every < 1:
            raise ValueError(f"check_every must be an integer >= 1, got {check_every!r}")
        if not (isinstance(floor_fraction, (int, float, np.floating)) and floor_fraction > 0):
            raise ValueError(f"floor_fraction must be > 0, got {floor_fraction!r}")
        if not (isinstance(noise_window_factor, (int, float, np.floating)) and noise_window_factor >= 1):
            raise ValueError(f"noise_window_factor must be >= 1, got {noise_window_factor!r}")
        self.n_params = n
        self.window_samples = float(window_samples)
        self.threshold = float(threshold)
        self.check_every = int(check_every)
        self.floor_fraction = float(floor_fraction)
        self._default_combinations = combinations is None
        t = np.eye(n) if combinations is None else np.asarray(combinations, dtype=float)
        if t.ndim != 2 or t.shape[1] != n or not np.all(np.isfinite(t)):
            raise ValueError(f"combinations must be a finite (m, {n}) matrix, got shape {t.shape}")
        s = t if scale_combinations is None else np.asarray(scale_combinations, dtype=float)
        if s.shape != t.shape or not np.all(np.isfinite(s)):
            raise ValueError(f"scale_combinations must have the shape of combinations {t.shape}, got {s.shape}")
        self.combinations, self.scale_combinations = t, s
        self.reference_theta = reference_theta
        self._info = WindowedInformation(1, n, window_samples=self.window_samples, block=self.check_every)
        self._count = 0
        self.noise_window_factor = float(noise_window_factor)
        self._noise_gain = min(1.0, self.check_every / (self.noise_window_factor * self.window_samples))
        self.noise_variance = math.nan  # the tracked noise floor of the regression (units of y²)
        self.level = math.inf
        self.excited = False
        self.relative_std = np.full(t.shape[0], math.inf)
        self.window_theta = np.full(n, math.nan)

    def update(self, phi, y: float) -> bool:
        """Add one sample; every ``check_every`` samples re-evaluate. Returns :attr:`excited`."""
        self._info.update(phi, y)
        self._count += 1
        if self._count % self.check_every == 0:
            self.evaluate()
        return self.excited

    def evaluate(self) -> float:
        """Solve the window's least squares now; sets and returns :attr:`level`."""
        return self.assess(self._info.matrix[0], self._info.weight)

    def assess(self, r_aug: np.ndarray, weight: float) -> float:
        """The decision for a given windowed information ``r_aug`` ((n+1, n+1), z = [φ, y]) of ``weight`` samples.

        For estimators that keep the windowed information themselves (a delay bank
        keeps one per candidate); sets and returns :attr:`level`.
        """
        n = self.n_params
        rpp, rpy, ryy = r_aug[:n, :n], r_aug[:n, n], float(r_aug[n, n])
        if weight <= n + 1 or not ryy > 0:
            return self._set(math.inf)
        diag = np.diag(rpp).copy()
        if np.any(diag <= 0):  # a regressor that was identically zero over the window
            return self._set(math.inf)
        d = 1.0 / np.sqrt(diag)
        w, v = np.linalg.eigh(rpp * np.outer(d, d))  # correlation form: scale-free conditioning
        if w[0] <= _SINGULAR_RTOL * w[-1]:
            return self._set(math.inf)
        inv = (v / w) @ v.T * np.outer(d, d)  # R_φφ⁻¹
        theta = inv @ rpy
        resid = max(ryy - float(rpy @ theta), 0.0)
        # noise-free data would give σ² = 0; a relative floor keeps 0·∞ out
        sigma2_w = max(resid / max(weight - n, 1.0), 1e-24 * ryy / weight)
        # The window's residual also holds model error: right after the plant changes the
        # window straddles two plants and its residual jumps, which must not read as "no
        # excitation" (that would freeze the estimator exactly when it has to adapt). So
        # the noise level is a floor that follows a falling residual at once and a rising
        # one only over noise_window_factor windows (in the logarithm).
        if not math.isfinite(self.noise_variance) or sigma2_w < self.noise_variance:
            self.noise_variance = sigma2_w
        else:  # geometric: a thousandfold jump moves the floor as little as a twofold one would double it
            self.noise_variance *= (sigma2_w / self.noise_variance) ** self._noise_gain
        sigma2 = min(sigma2_w, self.noise_variance)
        t = self.combinations
        cov = sigma2 * (t @ inv @ t.T)
        # the yardstick: the reference if there is one. The window's own estimate is erratic
        # when the window does not determine it (a near-singular R makes it large, and
        # dividing by a large value would call that "excited") or straddles a plant change.
        ref = theta if self.reference_theta is None else np.asarray(self.reference_theta(), dtype=float)
        scale = np.abs(self.scale_combinations @ ref)
        if self._default_combinations:
            # a parameter near zero: judged at the size that explains floor_fraction of rms(y)
            floor = self.floor_fraction * math.sqrt(ryy / weight) / np.sqrt(diag / weight)
            scale = np.maximum(scale, floor)
        if np.any(scale <= 0):
            return self._set(math.inf)
        cov_rel = cov / np.outer(scale, scale)
        self.window_theta = theta
        self.relative_std = np.sqrt(np.clip(np.diag(cov_rel), 0.0, None))
        return self._set(math.sqrt(max(float(np.linalg.eigvalsh(cov_rel)[-1]), 0.0)))

    def _set(self, level: float) -> float:
        self.level = level
        self.excited = level <= self.threshold
        if not math.isfinite(level):
            self.relative_std = np.full(self.combinations.shape[0], math.inf)
        return level


class InformationMonitor:
    """"Excited or not" from the covariance an estimator's own memory gives its parameters.

    For estimators that keep their information themselves (the instrumental-variable
    bank, :class:`~workbench.online.iv.BlockIv`): each :meth:`assess` takes the
    sandwich covariance of θ over the estimator's memory (the noise is in it, through
    the residuals' score: information is judged *relative to the noise*, not by the
    signals' amplitude), the window fit's residual mean square and whether the
    instruments span every direction. As :class:`ExcitationMonitor`, the noise level
    is a floor that follows a falling residual at once and a rising one only over
    ``noise_window_factor`` memories, so that the model error of a window straddling a
    plant change does not read as lack of information; the covariance is scaled down
    by ``floor / residual``.

    The level is ``√λ_max`` of the covariance of ``ψ = Tθ``, each combination relative
    to ``|S θ_ref|``: the relative standard error of the worst-determined combination;
    ``excited`` is ``level <= threshold``.

    Parameters
    ----------
    combinations : array_like
        T, (m, n): the combinations ψ = Tθ the decision is about.
    scale_combinations : array_like
        S, (m, n): each combination judged relative to ``|S θ_ref|``.
    reference_theta : array_like
        θ_ref (n,), the parameters whose size the combinations are judged against.
    threshold : float
        Largest relative standard error (worst combination) still called excited.
    check_every : int
        Samples between assessments (the noise floor's update rate follows it).
    window_samples : float
        The estimator's memory (samples), 1/(1 − λ).
    noise_window_factor : float, optional
        The noise floor rises only over this many memories (it falls at once).
    """

    def __init__(self, *, combinations, scale_combinations, reference_theta, threshold: float, check_every: int,
                 window_samples: float, noise_window_factor: float = 10.0):
        if not (isinstance(threshold, (int, float, np.floating)) and threshold > 0):
            raise ValueError(f"threshold must be > 0, got {threshold!r}")
        self.combinations = np.asarray(combinations, dtype=float)
        self.scale_combinations = np.asarray(scale_combinations, dtype=float)
        self.reference_theta = np.asarray(reference_theta, dtype=float)
        self.threshold = float(threshold)
        self.window_samples = float(window_samples)
        self._noise_gain = min(1.0, check_every / (noise_window_factor * self.window_samples))
        self.noise_variance = math.nan  # the tracked floor of the residual mean square (units of the target²)
        self.level = math.inf
        self.excited = False
        self.relative_std = np.full(self.combinations.shape[0], math.inf)

    def assess(self, covariance: np.ndarray, residual_ms: float, *, spans: bool) -> float:
        """Set and return :attr:`level` from θ's covariance over the memory (see the class docstring)."""
        if not spans or not (math.isfinite(residual_ms) and residual_ms > 0):
            return self._set(math.inf)
        if not math.isfinite(self.noise_variance) or residual_ms < self.noise_variance:
            self.noise_variance = residual_ms
        else:
            self.noise_variance *= (residual_ms / self.noise_variance) ** self._noise_gain
        factor = min(1.0, self.noise_variance / residual_ms)
        t = self.combinations
        cov = factor * (t @ covariance @ t.T)
        scale = np.abs(self.scale_combinations @ self.reference_theta)
        cov_rel = cov / np.outer(scale, scale)
        if not np.all(np.isfinite(cov_rel)):
            return self._set(math.inf)
        self.relative_std = np.sqrt(np.clip(np.diag(cov_rel), 0.0, None))
        return self._set(math.sqrt(max(float(np.linalg.eigvalsh(cov_rel)[-1]), 0.0)))

    _set = ExcitationMonitor._set  # the same level, threshold and relative_std bookkeeping
