"""``lqg_kf``: the report's LQR with an exact discrete Kalman filter and a delay predictor.

The report's LQG (:mod:`.lqg`) weights its estimator with Rn = 1e-3 m², a billion times the
LVDT's real noise variance: the filter all but ignores the sensor and the "LQG" runs as a
model-based feedforward. ``lqg_kf`` keeps the report's regulator (K and Kdc from the same
continuous LQR) and replaces the estimator by the steady-state Kalman filter of the exact
1 kHz model, so that the fixed baseline uses what the sensor can tell.

Model (ZOH of the 2nd-order design model at ``dt_s``, whole-sample delay m = round(delay/dt))::

    x[k+1] = Φ x[k] + Γ (u[k−m] + w[k]),    y[k] = C x[k] + v[k]

* ``v``: the LVDT's noise, variance R = σ_lvdt² + q²/12 (its rms noise and its quantisation
  step q, both from the design parameters): the sensor's actual noise, not a tuning value.
* ``w``: a white torque held over each sample, std ``process_torque_nm``, so
  Q_d = σ_w² Γ Γᵀ: what the linear model leaves out acts as a torque at the motor (the
  Coulomb friction and stiction, 0.025/0.032 N·m on the retuned knee, that the 2nd-order
  model lumps into viscous damping; the cable mode; a load). σ_w sets how far the filter
  trusts the LVDT over the model, so it sets the loop's real feedback, and that is bounded by
  robustness, not by accuracy: on the nominal knee a larger σ_w tracks better (0.30 mm RMS at
  3e-4 N·m, 0.28 mm at 1e-3, 0.25 mm at 0.1), but a fixed loop, designed once for the 7 ms
  knee, must stay stable over the plants it may meet. Measured on the nonlinear knee: the
  worst corner of the box spring 35–120 kN/m × friction × 0.3–8 × delay 4–14 ms × LVDT noise
  1–20 µm (soft spring, long delay, little friction) limit-cycles at the torque limit from
  σ_w ≈ 1e-3 N·m (7e-4 passes all 16 corners), and the free knee with a 0.05 kg·m² shin load
  (22 kg reflected to the cable) from ≈ 3e-3. Default σ_w = 5e-4 N·m, a factor 2 below the
  first border: every corner stays stable with bounded torque
  (``tests/adaptive/test_registry_extremes.py``). The price is visible: ``lqg_kf`` then
  feeds back gently and tracks only a little better than the report's LQG on the nominal
  knee. Its observer poles sit at about −57 ± 72j rad/s; the report's filter's sit on the
  plant's own poles (−33 ± 55j rad/s): this filter corrects from the sensor, the report's
  does not.

Filter (steady state of the DARE, "current" form, Franklin, Powell & Workman, *Digital
Control*, sec. 8.3)::

    x̂⁻[k] = Φ x̂[k−1] + Γ u[k−1−m]                  (time update with the torque that acted)
    x̂[k]  = x̂⁻[k] + L (y[k] − C x̂⁻[k]),  L = P Cᵀ (C P Cᵀ + R)⁻¹

and the delay is predicted with the commands already sent but not yet acting::

    x_p[k] = Φ^m x̂[k] + Σ_{i=0}^{m−1} Φ^{m−1−i} Γ u[k−m+i]      (= x[k+m] on an exact plant)
    u[k]   = −K x_p[k] + Kdc r_f[k]

On an exact, noise-free plant started at rest, x̂[k] = x[k] and x_p[k] = x[k+m] to rounding
(tested). For m = 0 the predictor is the identity and the command acts in the same sample.
The filter is always fed the *limited* torque, as in :class:`.lqg.LqgController`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..params import DT_S, KneeParams, ReducedParams, reduce
from ..sim import zoh
from .lqg import REPORT_WEIGHTS, LqgDesign, lqg_design

__all__ = ["KalmanDesign", "kalman_design", "KalmanLqgController", "BatchedKalmanLqg", "lqg_kf",
           "DEFAULT_PROCESS_TORQUE_NM"]

#: Std of the unmodelled torque per sample (N·m); see the module docstring for why.
DEFAULT_PROCESS_TORQUE_NM = 5e-4


@dataclass(frozen=True)
class KalmanDesign:
    """The discrete model and steady-state Kalman gain of ``lqg_kf``.

    ``phi``, ``gam`` (n, 1), ``c`` (1, n): ZOH model at ``dt_s``; ``m``: whole-sample delay;
    ``L`` (n, 1): current-form gain; ``P``: a-priori error covariance; ``r_m2``: LVDT noise
    variance (m²); ``q_torque_nm``: process-noise std (N·m); ``regulator``: the LQR design
    (K, Kdc) from the continuous report weights.
    """

    phi: np.ndarray
    gam: np.ndarray
    c: np.ndarray
    m: int
    L: np.ndarray
    P: np.ndarray
    r_m2: float
    q_torque_nm: float
    dt_s: float
    regulator: LqgDesign

    @property
    def observer_poles(self) -> np.ndarray:
        """Eigenvalues of the error dynamics (I − L C) Φ (z-plane)."""
        n = self.phi.shape[0]
        return np.linalg.eigvals((np.eye(n) - self.L @ self.c) @ self.phi)


def _lvdt_variance(p: KneeParams) -> float:
    return float(p.lvdt_noise_m**2 + p.lvdt_resolution_m**2 / 12)


def kalman_design(params: KneeParams, *, dt_s: float = DT_S, delay_s: float | None = None,
                  process_torque_nm: float = DEFAULT_PROCESS_TORQUE_NM,
                  reduced: ReducedParams | None = None) -> KalmanDesign:
    """The discrete Kalman filter on the ZOH design model, the report's LQR on top.

    ``params`` gives the LVDT noise (and the model unless ``reduced`` is given: the
    self-tuning LQG passes its re-identified model); ``delay_s`` defaults to the model's.

    Parameters
    ----------
    params : KneeParams
        The knee: the LVDT noise (the measurement noise variance) and, unless ``reduced`` is
        given, the design model.
    dt_s : float, optional
        Sample period (s), 1 ms by default.
    delay_s : float or None, optional
        The input delay (s) the filter's augmented state spans; the model's by default.
    process_torque_nm : float, optional
        Standard deviation (N·m) of the torque disturbance assumed by the filter.
    reduced : ReducedParams or None, optional
        A 2nd-order model to design on instead of ``params``' reduction.

    Returns
    -------
    KalmanDesign

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.params import retuned_build
    >>> from workbench.control import kalman_design
    >>> kd = kalman_design(retuned_build())
    >>> kd.m, kd.L.shape, bool(np.all(np.abs(kd.observer_poles) < 1))  # 7 ms delay at 1 kHz; a stable filter
    (7, (2, 1), True)
    """
    if not process_torque_nm > 0:
        raise ValueError(f"process_torque_nm must be > 0, got {process_torque_nm!r}")
    red = reduce(params) if reduced is None else reduced
    reg = lqg_design(red, **REPORT_WEIGHTS)
    a, b, c = reg.a, reg.b, reg.c[:1]
    phi, gam = zoh(a, b, dt_s=dt_s)
    delay = red.delay_s if delay_s is None else delay_s
    if not (np.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay_s must be finite and >= 0, got {delay!r}")
    m = int(round(delay / dt_s))
    r = max(_lvdt_variance(params), 1e-30)
    qd = process_torque_nm**2 * gam @ gam.T
    # filtering DARE: the dual of the control DARE (Φᵀ, Cᵀ)
    p = scipy.linalg.solve_discrete_are(phi.T, c.T, qd, np.array([[r]]))
    l = p @ c.T / (c @ p @ c.T + r)
    return KalmanDesign(phi=phi, gam=gam, c=c, m=m, L=l, P=p, r_m2=r, q_torque_nm=float(process_torque_nm),
                        dt_s=float(dt_s), regulator=reg)


class KalmanLqgController:
    """``lqg_kf`` running at the design's ``dt_s`` (batched, one sample per ``step``); output current (A).

    ``y`` column 0 must be the LVDT. State kept between samples: ``x_hat`` (N, n) the filtered
    estimate of the state now, ``buf`` (N, m+1) the last m+1 limited torques (oldest first),
    ``r_f`` the rate-limited reference.

    Parameters
    ----------
    design : KalmanDesign
        The discrete Kalman filter and LQR gains (:func:`kalman_design`).
    torque_per_amp_nm : float
        Motor torque constant (N·m/A): the design is in torque, the command in current.
    torque_limit_nm : float, optional
        Torque saturation (N·m); the filter is fed the limited torque. Infinite by default.
    reference_rate_limit_m_per_s : float, optional
        Largest rate of the reference (m/s); infinite by default.
    """

    def __init__(self, design: KalmanDesign, *, torque_per_amp_nm: float, torque_limit_nm: float = np.inf,
                 reference_rate_limit_m_per_s: float = np.inf):
        self.kd = design
        self.dt_s = design.dt_s
        self.m = design.m
        self.gain = float(torque_per_amp_nm)
        self.limit = float(torque_limit_nm)
        self.rate = float(reference_rate_limit_m_per_s) * self.dt_s
        phi, gam, m = design.phi, design.gam[:, 0], design.m
        self.phi_m = np.linalg.matrix_power(phi, m)
        # weights of u[k−m+i], i = 0..m−1, in x[k+m]
        self.pred_w = (np.stack([np.linalg.matrix_power(phi, m - 1 - i) @ gam for i in range(m)], axis=1)
                       if m else np.zeros((phi.shape[0], 0)))
        self.K = design.regulator.K
        self.Kdc = design.regulator.Kdc

    def reset(self, n_scenarios: int) -> None:
        self.x_hat = np.zeros((n_scenarios, self.kd.phi.shape[0]))
        self.buf = np.zeros((n_scenarios, self.m + 1))
        self.r_f = np.zeros(n_scenarios)

    def estimate(self, y_lvdt: np.ndarray) -> np.ndarray:
        """Advance the filter to this sample with the LVDT reading ``y_lvdt`` (N,); returns x̂[k]."""
        kd = self.kd
        x_prior = self.x_hat @ kd.phi.T + self.buf[:, :1] * kd.gam[:, 0]
        innov = y_lvdt - x_prior @ kd.c[0]
        self.x_hat = x_prior + innov[:, None] * kd.L[:, 0]
        return self.x_hat

    def predict(self) -> np.ndarray:
        """x_p = the state m samples ahead, from x̂[k] and the commands still in flight (N, n)."""
        return self.x_hat @ self.phi_m.T + self.buf[:, 1:] @ self.pred_w.T

    def reference(self, r: np.ndarray) -> np.ndarray:
        if np.isfinite(self.rate):
            self.r_f = self.r_f + np.clip(r - self.r_f, -self.rate, self.rate)
        else:
            self.r_f = np.asarray(r, dtype=float).copy()
        return self.r_f

    def push(self, tau_applied: np.ndarray) -> None:
        """Record the (limited) torque sent this sample."""
        self.buf = np.concatenate([self.buf[:, 1:], np.asarray(tau_applied, dtype=float)[:, None]], axis=1)

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        r_f = self.reference(r)
        self.estimate(np.asarray(y, dtype=float)[:, 0])
        tau = np.clip(-(self.predict() @ self.K.T)[:, 0] + self.Kdc * r_f, -self.limit, self.limit)
        self.push(tau)
        return tau / self.gain


def lqg_kf(params: KneeParams, *, dt_s: float = DT_S, process_torque_nm: float = DEFAULT_PROCESS_TORQUE_NM,
           reduced: ReducedParams | None = None) -> KalmanLqgController:
    """The ``lqg_kf`` baseline designed on ``params`` (its torque limit and current gain)."""
    kd = kalman_design(params, dt_s=dt_s, process_torque_nm=process_torque_nm, reduced=reduced)
    return KalmanLqgController(kd, torque_per_amp_nm=params.torque_per_amp_nm, torque_limit_nm=params.torque_limit_nm)


class BatchedKalmanLqg:
    """N :class:`KalmanLqgController` with per-scenario designs, stepped together (one ``step`` for all).

    The self-tuning LQG's controllers: every scenario has its own :class:`KalmanDesign`
    (model, Kalman gain, LQR gains, whole-sample delay m), stacked into (N, n, n) and (N, n)
    arrays; the delays differ, so the torque history is one (N, M+1) buffer, M the largest m,
    scenario i reading its last m_i + 1 columns, and the predictor is one product per delay
    present (a handful of groups, not N). The torque constant, the torque limit and the
    reference rate limit are shared. Every product keeps the per-scenario controller's shapes
    and memory layout, so each scenario's output is its own :class:`KalmanLqgController`'s to
    the last bit on the same BLAS (``tests/adaptive/test_self_tuning_batched.py``: 1e-10).

    Parameters
    ----------
    designs : sequence of KalmanDesign
        One per scenario, all with the same ``dt_s`` and state size.
    torque_per_amp_nm, torque_limit_nm, reference_rate_limit_m_per_s : float
        As :class:`KalmanLqgController`.
    """

    def __init__(self, designs, *, torque_per_amp_nm: float, torque_limit_nm: float = np.inf,
                 reference_rate_limit_m_per_s: float = np.inf):
        designs = list(designs)
        if not designs:
            raise ValueError("BatchedKalmanLqg needs at least one design")
        self.dt_s = designs[0].dt_s
        if any(d.dt_s != self.dt_s or d.phi.shape != designs[0].phi.shape for d in designs):
            raise ValueError("BatchedKalmanLqg: every design must have the same dt_s and state size")
        self.n = len(designs)
        self.gain = float(torque_per_amp_nm)
        self.limit = float(torque_limit_nm)
        self.rate = float(reference_rate_limit_m_per_s) * self.dt_s
        nx = designs[0].phi.shape[0]
        n = self.n
        self.designs = designs
        self.phi = np.empty((n, nx, nx))
        self.gam = np.empty((n, nx))
        self.c = np.empty((n, nx))
        self.L = np.empty((n, nx))
        self.phi_m = np.empty((n, nx, nx))
        self.K = np.empty((n, 1, nx))
        self.Kdc = np.empty(n)
        self.m = np.zeros(n, dtype=int)
        self._rows = np.arange(n)
        # transposed views, as the per-scenario controller multiplies by phi.T, phi_m.T, K.T
        self._phi_t = self.phi.transpose(0, 2, 1)
        self._phi_m_t = self.phi_m.transpose(0, 2, 1)
        self._k_t = self.K.transpose(0, 2, 1)
        self._pred = [np.zeros((nx, 0))] * n  # per scenario: the weights (n, m) of u[k-m..k-1]
        self._group_cache = None
        self.x_hat = np.zeros((n, nx))
        self.buf = np.zeros((n, 1))
        for i, d in enumerate(designs):
            self._set(i, d)
        self.reset()

    def reset(self, n_scenarios: int | None = None) -> None:
        """Zero the state (``n_scenarios``, if given, must be the number of designs)."""
        if n_scenarios is not None and n_scenarios != self.n:
            raise ValueError(f"BatchedKalmanLqg holds {self.n} designs, reset for {n_scenarios} scenarios")
        self.x_hat = np.zeros_like(self.x_hat)
        self.buf = np.zeros_like(self.buf)
        self.r_f = np.zeros(self.n)

    def _set(self, i: int, design: KalmanDesign) -> None:
        # the matrices KalmanLqgController.__init__ builds
        ref = KalmanLqgController(design, torque_per_amp_nm=self.gain)
        m = ref.m
        extra = m + 1 - self.buf.shape[1]
        if extra > 0:  # widen the padded buffer: zeros in front, older than any scenario reads
            self.buf = np.concatenate([np.zeros((self.n, extra)), self.buf], axis=1)
        self.designs[i] = design
        self.phi[i], self.gam[i], self.c[i], self.L[i] = design.phi, design.gam[:, 0], design.c[0], design.L[:, 0]
        self.phi_m[i] = ref.phi_m
        self.K[i], self.Kdc[i] = ref.K, ref.Kdc
        self.m[i] = m
        self._pred[i] = ref.pred_w
        self._group_cache = None

    def _groups(self):
        """Per delay m present: (m, its scenarios or None for all, their weights stacked, transposed (n_g, m, n))."""
        if self._group_cache is None:
            ms = np.unique(self.m)
            groups = []
            for m in ms:
                idx = np.flatnonzero(self.m == m)
                w = np.stack([self._pred[i] for i in idx])  # (n_g, n, m), each as the per-scenario (n, m)
                groups.append((int(m), None if idx.size == self.n else idx, w.transpose(0, 2, 1)))
            self._group_cache = groups
        return self._group_cache

    def scenario(self, i: int) -> KalmanLqgController:
        """Scenario i as a :class:`KalmanLqgController` with a copy of its state (for inspection)."""
        c = KalmanLqgController(self.designs[i], torque_per_amp_nm=self.gain, torque_limit_nm=self.limit,
                                reference_rate_limit_m_per_s=self.rate / self.dt_s)
        c.reset(1)
        c.x_hat = self.x_hat[i:i + 1].copy()
        c.buf = self.buf[i:i + 1, self.buf.shape[1] - c.m - 1:].copy()
        c.r_f = self.r_f[i:i + 1].copy()
        return c

    def replace(self, i: int, design: KalmanDesign) -> None:
        """Scenario i runs on ``design`` from the next sample on, bumplessly.

        As the per-scenario self-tuning LQG's retune: the state estimate and the filtered
        reference carry over, and so do the last min(m_old, m_new) + 1 torques; a longer new
        delay reads zeros before them.
        """
        keep = min(int(self.m[i]), design.m) + 1
        self._set(i, design)
        self.buf[i, :self.buf.shape[1] - keep] = 0.0

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One sample for every scenario: r (N,), y (N, ny) with the LVDT in column 0; returns the current (A), (N,)."""
        # Every product has the per-scenario controller's shapes and memory layout, stacked
        # (N, 1, n) @ (N, n, n) and so on: numpy's matmul then makes the same BLAS call per
        # scenario as KalmanLqgController.step does, so the two agree to the last bit.
        if np.isfinite(self.rate):
            self.r_f = self.r_f + np.clip(r - self.r_f, -self.rate, self.rate)
        else:
            self.r_f = np.array(r, dtype=float)
        y_lvdt = np.asarray(y, dtype=float)[:, 0]
        big = self.buf.shape[1] - 1
        # time update with the torque that acted, u[k-1-m_i]: column big - m_i of the padded buffer
        acted = self.buf[self._rows, big - self.m]
        x_prior = np.matmul(self.x_hat[:, None, :], self._phi_t)[:, 0] + acted[:, None] * self.gam
        innov = y_lvdt - np.matmul(x_prior[:, None, :], self.c[:, :, None])[:, 0, 0]
        self.x_hat = x_prior + innov[:, None] * self.L
        x_p = np.matmul(self.x_hat[:, None, :], self._phi_m_t)[:, 0]
        # the commands in flight, u[k-m_i .. k-1], weighted: one product per delay present
        for m, idx, w_t in self._groups():
            if idx is None:
                x_p = x_p + np.matmul(self.buf[:, None, big - m + 1:], w_t)[:, 0]
            else:
                x_p[idx] = x_p[idx] + np.matmul(self.buf[idx][:, None, big - m + 1:], w_t)[:, 0]
        tau = np.clip(-np.matmul(x_p[:, None, :], self._k_t)[:, 0, 0] + self.Kdc * self.r_f, -self.limit, self.limit)
        self.buf[:, :-1] = self.buf[:, 1:]
        self.buf[:, -1] = tau
        return tau / self.gain
