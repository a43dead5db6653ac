"""Model-reference adaptive controllers (MRAS): the textbook cases and the knee's adaptive layer.

All are :class:`workbench.sim.Controller` objects (``reset(n)``, one-sample ``step(r, y)``,
batched over scenarios) and expose their adapted parameters as ``theta`` (N, p) and a
history when ``record=True``.

Textbook cases (Åström & Wittenmark, *Adaptive Control*, 2nd ed., ch. 5), used as tests:

* :class:`MitFeedforwardGain`: plant k·G(s), model k0·G(s), u = θ·u_c, MIT rule
  θ' = −γ e y_m. For G = 1/(s² + a1 s + a2) and a constant u_c0 the linearised loop
  is s³ + a1 s² + a2 s + γ k k0 u_c0²/a2 = 0: stable iff γ k k0 u_c0² < a1 a2².
* :class:`FirstOrderMrac`: plant b/(s + a), model b_m/(s + a_m), u = θ1 u_c − θ2 y, by
  the MIT rule (sensitivities filtered by a_m/(p + a_m)) or the Lyapunov rule
  (θ1' = −γ u_c e, θ2' = γ y e); both converge to θ1 = b_m/b, θ2 = (a_m − a)/b.

The knee (:class:`KneeMrac`). Both laws sit on the observer of the fixed baseline
``lqg_kf`` (:mod:`workbench.control.lqg_kf`: the report's LQR K, Kdc; the exact discrete
Kalman filter on the 1 kHz ZOH model, weighted by the LVDT's real noise; the m-sample
predictor), so that against ``lqg_kf`` the comparison isolates the adaptation. The filter is
fed the torque actually sent (after the adaptive gains and the limit).

``mit`` / ``mit-normalised``: adapt the input gain, u = K_b·u_kf, u_kf the ``lqg_kf`` torque
(the report's idea: "adapt the input gain so the joint keeps following the reference model");
K_b' = −γ e_y y_m (/(α + y_m²)), e_y = y − y_m(k−m) the LVDT's error against the nominal loop's
output delayed by the plant's delay. A gradient (MIT) rule: no stability claim.

``lyapunov``: a discrete Lyapunov MRAS on the predicted state. Notation: Φ, Γ the ZOH model,
m the whole-sample delay, z[k] = x̂_p[k] the filter's prediction of x[k+m] (the state when u[k]
starts to act), r_f the (rate-limited) reference. Control, a state feedback and a feedforward
whose every gain adapts::

    u[k] = θ[k]ᵀ φ[k],   φ[k] = (Kdc r_f[k], −K₁ z₁[k], −K₂ z₂[k]),   θ₀ = (1, 1, 1)

so θ are the gains relative to the design's (θ = θ₀ is ``lqg_kf``). Reference model, the
nominal loop as implemented (discrete): x_m[k+1] = A_m x_m[k] + Γ Kdc r_f[k], A_m = Φ − ΓK.

*Error model, with the delay.* On a plant equal to the design model the predictor removes
the delay exactly: z[k] = x[k+m] (x̂ = x with a noise-free exact filter started at the true
state; the commands in flight are known), so z[k+1] = Φ z[k] + Γ u[k], delay-free. The
matching gains are θ* = θ₀ (more generally any plant Φ_p = Φ + Γ ℓᵀ, Γ_p = Γ, for which
u = θ*ᵀφ recovers the model; an input-gain change Γ_p = βΓ, β > 0, scales the W term
below by β). With e = z − x_m and θ̃ = θ − θ*::

    e[k+1] = A_m e[k] + Γ θ̃[k]ᵀ φ[k]                       (the error the loop obeys)

*Law* (evaluated at k+1, once e[k+1] is known, with the regressor of step k)::

    θ[k+1] = θ[k] − Γ_θ φ[k] s[k+1],   s = Γᵀ P e,   A_mᵀ P A_m − P = −Q

*Lyapunov function* V = eᵀPe + θ̃ᵀΓ_θ⁻¹θ̃. Its increment along the loop, exactly (v = θ̃ᵀφ,
g = ΓᵀPA_m e, p = ΓᵀPΓ, κ = φᵀΓ_θφ, all at step k)::

    ΔV = −eᵀQe − p v² + κ (g + p v)² = −ξᵀ M(κ) ξ,   ξ = (e, v),
    M(κ) = diag(Q, p) − κ h hᵀ,   h = (A_mᵀPΓ, p)

M(κ) ≻ 0 iff κ < κ* = 1 / (ΓᵀPA_m Q⁻¹ A_mᵀPΓ + p). So V is non-increasing, e → 0 and θ
bounded, as long as κ[k] < κ* (the regressor, scaled by the gain, is bounded). The gain is
Γ_θ = κ* diag(γ_b/s_r², γ_a/s₁², γ_a/s₂²)/3, with s the amplitudes of φ's components on the
nominal loop for the report's 1 mm, 4 Hz motion, so κ ≤ κ*·max(γ) while the motion stays within
those amplitudes; every step's κ/κ* is kept (``kappa_ratio``) and counted when ≥ 1
(``certificate_violations``).

*Assumptions*: plant = design model up to matching gains (no friction, no cable mode, no
noise); integer delay known exactly; filter at the true state (else an exponentially
decaying term is added); no torque saturation; projection (``Robustness`` bounds, a box in
θ, which is the Γ_θ⁻¹-orthogonal projection for a diagonal Γ_θ) does not increase V;
σ-modification, the dead zone and the freezes (torque at the limit, still reference) are
robustness additions outside the certificate. On the real knee none of these hold exactly
(friction, the cable mode, a mismatched plant make z differ from x[k+m]): there the law is a
Lyapunov-*derived* gradient law on the predicted-state error, and the supervisor guards it.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import control
import numpy as np
import scipy.linalg

from ..control.lqg import LqgDesign
from ..sim import zoh
from ..control.lqg_kf import DEFAULT_PROCESS_TORQUE_NM, KalmanLqgController, kalman_design
from ..params import DT_S, KneeParams
from .laws import Robustness, integrate, mit_rate

__all__ = ["MitFeedforwardGain", "FirstOrderMrac", "KneeMrac"]


class _History:
    def __init__(self, record: bool):
        self.record = record
        self.theta_history: list[np.ndarray] = []

    def _log(self, theta):
        if self.record:
            self.theta_history.append(theta.copy())

    def history(self) -> np.ndarray:
        """Adapted parameters over time, (T, N, p)."""
        return np.array(self.theta_history)


class MitFeedforwardGain(_History):
    """Adjust a feedforward gain with the MIT rule (plain or normalised): u = θ·u_c.

    ``model_num``/``model_den``: the reference model k0·G(s); ``theta0`` the initial gain.

    Parameters
    ----------
    model_num, model_den : array_like
        Numerator and denominator of the reference model k0·G(s).
    dt_s : float
        Sample period (s).
    gamma : float
        Adaptation gain.
    theta0 : float, optional
        Initial gain.
    normalised : bool, optional
        The normalised MIT rule.
    alpha : float, optional
        The normalisation's floor.
    robustness : Robustness, optional
        Dead zone, leakage and projection (off by default).
    record : bool, optional
        Keep the history of θ (``theta_history``).
    """

    def __init__(self, model_num, model_den, *, dt_s: float, gamma: float, theta0: float = 0.0,
                 normalised: bool = False, alpha: float = 1e-3, robustness: Robustness = Robustness(),
                 record: bool = False):
        super().__init__(record)
        m = control.ss(control.tf(model_num, model_den))
        self.phi, gam = zoh(np.asarray(m.A, dtype=float), np.asarray(m.B, dtype=float), dt_s=dt_s)
        self.gam = gam[:, 0]
        self.c = np.asarray(m.C, dtype=float)[0]
        self.dt_s, self.gamma, self.theta0 = dt_s, gamma, theta0
        self.normalised, self.alpha, self.rob = normalised, alpha, robustness

    def reset(self, n_scenarios: int) -> None:
        self.xm = np.zeros((n_scenarios, self.phi.shape[0]))
        self.theta = np.full((n_scenarios, 1), float(self.theta0))
        self.theta_history = []

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        ym = self.xm @ self.c
        e = y[:, 0] - ym
        rate = mit_rate(e, ym[:, None], gamma=self.gamma, normalised=self.normalised, alpha=self.alpha)
        u = self.theta[:, 0] * r
        self.theta = integrate(self.theta, rate, dt_s=self.dt_s, error=e, robustness=self.rob,
                               theta0=np.full_like(self.theta, self.theta0))
        self.xm = self.xm @ self.phi.T + r[:, None] * self.gam[None, :]
        self._log(self.theta)
        return u


class FirstOrderMrac(_History):
    """MRAS for b/(s + a) following b_m/(s + a_m): u = θ1 u_c − θ2 y (MIT or Lyapunov rule).

    Parameters
    ----------
    a_m, b_m : float
        The reference model b_m/(s + a_m).
    dt_s : float
        Sample period (s).
    gamma : float
        Adaptation gain.
    rule : {'lyapunov', 'mit'}, optional
        The adaptation law.
    theta0 : tuple of float, optional
        Initial (θ1, θ2).
    robustness : Robustness, optional
        Dead zone, leakage and projection (off by default).
    record : bool, optional
        Keep the history of θ (``theta_history``).

    Examples
    --------
    Åström & Wittenmark's example 5.2 (plant 0.5/(s + 1), model 2/(s + 2)) with the Lyapunov rule
    and a square-wave command: θ converges to the matching gains (b_m/b, (a_m − a)/b) = (4, 2).

    >>> import numpy as np
    >>> from workbench.sim import discrete_plant, simulate
    >>> from workbench.adaptive import FirstOrderMrac
    >>> plant = discrete_plant([[-1.0]], [0.5], [[1.0]], dt_s=0.01, velocity_index=0)
    >>> mrac = FirstOrderMrac(a_m=2.0, b_m=2.0, dt_s=0.01, gamma=10.0)
    >>> r = np.sign(np.sin(2 * np.pi * np.arange(4000) * 0.01 / 10))
    >>> _ = simulate(plant, mrac, r)
    >>> [round(float(v), 1) for v in mrac.theta[0]]
    [4.0, 2.0]
    """

    def __init__(self, *, a_m: float, b_m: float, dt_s: float, gamma: float,
                 rule: Literal["mit", "lyapunov"] = "lyapunov", theta0=(0.0, 0.0),
                 robustness: Robustness = Robustness(), record: bool = False):
        super().__init__(record)
        if rule not in ("mit", "lyapunov"):
            raise ValueError(f"rule must be 'mit' or 'lyapunov', got {rule!r}")
        self.a_m, self.b_m, self.dt_s, self.gamma, self.rule = a_m, b_m, dt_s, gamma, rule
        self.theta0 = np.asarray(theta0, dtype=float)
        self.rob = robustness
        self.fm = np.exp(-a_m * dt_s)  # ZOH of the model and of the a_m/(p + a_m) filters

    def reset(self, n_scenarios: int) -> None:
        self.ym = np.zeros(n_scenarios)
        self.fu = np.zeros(n_scenarios)
        self.fy = np.zeros(n_scenarios)
        self.theta = np.tile(self.theta0, (n_scenarios, 1))
        self.theta_history = []

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        yp = y[:, 0]
        e = yp - self.ym
        if self.rule == "mit":
            phi = np.stack([self.fu, -self.fy], axis=1)  # ∂e/∂θ ∝ a_m/(p+a_m)·(u_c, −y)
        else:
            phi = np.stack([r, -yp], axis=1)
        rate = mit_rate(e, phi, gamma=self.gamma)
        u = self.theta[:, 0] * r - self.theta[:, 1] * yp
        self.theta = integrate(self.theta, rate, dt_s=self.dt_s, error=e, robustness=self.rob,
                               theta0=np.tile(self.theta0, (len(r), 1)))
        g = 1 - self.fm
        self.ym = self.fm * self.ym + g * (self.b_m / self.a_m) * r
        self.fu = self.fm * self.fu + g * r
        self.fy = self.fm * self.fy + g * yp
        self._log(self.theta)
        return u


def _amplitudes(a_m: np.ndarray, b_m: np.ndarray, *, dt_s: float, frequency_hz: float = 4.0,
                amplitude_m: float = 1e-3) -> np.ndarray:
    """|x_m| of the discrete model x_m[k+1] = A_m x_m + b_m r for a sine r of the given amplitude."""
    z = np.exp(1j * 2 * np.pi * frequency_hz * dt_s)
    return amplitude_m * np.abs(np.linalg.solve(z * np.eye(a_m.shape[0]) - a_m, b_m))


class KneeMrac(_History):
    """An MRAS layer on the ``lqg_kf`` observer and LQR (see the module docstring).

    ``design``: the LQR (K, Kdc) of the design parameters; ``params``: the design parameters
    (delay, LVDT noise, torque limit). ``rule``: ``mit``, ``mit-normalised`` or ``lyapunov``;
    ``gamma``: the adaptation gain, for ``lyapunov`` a pair (γ_b, γ_a) of fractions of the
    certificate's κ* (feedforward, state feedback; both > 0 by default); ``q`` the weight
    of the discrete Lyapunov equation (per state of the design model). Adaptation freezes
    while the torque is at its limit and while the reference is still (RMS over
    ``excitation_window_s`` below ``min_reference_m``). Adapted parameters ``theta``:
    ``mit``: (K_b,); ``lyapunov``: the gains relative to the design's, (feedforward Kdc,
    feedback K₁, feedback K₂), all 1 at the start.

    Parameters
    ----------
    design : LqgDesign
        The LQR (K, Kdc) of the design parameters.
    params : KneeParams
        The design parameters (delay, LVDT noise, torque limit).
    dt_s : float, optional
        Sample period (s).
    rule : {'lyapunov', 'mit', 'mit-normalised'}, optional
        The adaptation law.
    gamma : float or tuple of float or None, optional
        Adaptation gain (a pair for ``lyapunov``, fractions of κ*).
    q : array_like or None, optional
        Weight of the discrete Lyapunov equation, per state of the design model.
    alpha_m2 : float, optional
        Floor (m²) of the normalised MIT rule's denominator.
    robustness : Robustness or None, optional
        Dead zone, leakage and projection.
    min_reference_m : float, optional
        Reference RMS (m) below which adaptation freezes.
    excitation_window_s : float, optional
        Window (s) of that RMS.
    process_torque_nm : float, optional
        Torque disturbance std (N·m) of the observer (as :func:`~workbench.control.lqg_kf.kalman_design`).
    record : bool, optional
        Keep the history of θ (``theta_history``).

    Examples
    --------
    Construction on the report's LQR and one step at rest: the adapted gains start at 1 (the design's).

    >>> import numpy as np
    >>> from workbench.params import retuned_build
    >>> from workbench.control import report_lqg
    >>> from workbench.adaptive import KneeMrac
    >>> p = retuned_build()
    >>> mrac = KneeMrac(report_lqg(p), p, rule="lyapunov")
    >>> mrac.reset(1)
    >>> mrac.step(np.zeros(1), np.zeros((1, 2))).tolist(), mrac.theta.tolist()
    ([0.0], [[1.0, 1.0, 1.0]])
    """

    def __init__(self, design: LqgDesign, params: KneeParams, *, dt_s: float = DT_S,
                 rule: Literal["mit", "mit-normalised", "lyapunov"] = "lyapunov", gamma=None,
                 q=None, alpha_m2: float = (0.2e-3) ** 2, robustness: Robustness | None = None,
                 min_reference_m: float = 0.05e-3, excitation_window_s: float = 0.25,
                 process_torque_nm: float = DEFAULT_PROCESS_TORQUE_NM, record: bool = False):
        super().__init__(record)
        if rule not in ("mit", "mit-normalised", "lyapunov"):
            raise ValueError(f"rule must be 'mit', 'mit-normalised' or 'lyapunov', got {rule!r}")
        self.rule, self.dt_s, self.design = rule, float(dt_s), design
        self.gain = params.torque_per_amp_nm
        self.limit = params.torque_limit_nm
        kd = kalman_design(params, dt_s=dt_s, process_torque_nm=process_torque_nm)
        kd = dataclasses.replace(kd, regulator=design)
        self.kf = KalmanLqgController(kd, torque_per_amp_nm=1.0)
        self.m = kd.m
        self.K = np.asarray(design.K, dtype=float)[0]
        self.Kdc = float(design.Kdc)
        phi, gam = kd.phi, kd.gam[:, 0]
        self.a_m = phi - np.outer(gam, self.K)  # the nominal loop as implemented (discrete)
        self.b_m = gam * self.Kdc
        self.c = kd.c[0]
        self.gam = gam
        # angle and velocity errors weighted alike at the 4 Hz of the motion (rad and rad/s)
        q = np.diag([1.0, (2 * np.pi * 4.0) ** -2]) if q is None else np.asarray(q, dtype=float)
        self.q = q
        # discrete Lyapunov equation A_mᵀ P A_m − P = −Q (scipy solves A X Aᵀ − X + Q = 0)
        self.p = scipy.linalg.solve_discrete_lyapunov(self.a_m.T, q)
        self.pg = self.p @ gam  # PΓ: s = Γᵀ P e = e · PΓ
        h = np.concatenate([self.a_m.T @ self.pg, [gam @ self.pg]])
        d_inv = np.zeros((3, 3))
        d_inv[:2, :2] = np.linalg.inv(q)
        d_inv[2, 2] = 1.0 / (gam @ self.pg)
        self.kappa_max = float(1.0 / (h @ d_inv @ h))
        if gamma is None:
            gamma = {"mit": 2e5, "mit-normalised": 20.0, "lyapunov": (0.5, 0.5)}[rule]
        self.gamma = gamma
        self.alpha = alpha_m2
        n_theta = 1 if rule != "lyapunov" else 3
        if rule == "lyapunov":
            g_b, g_a = (float(g) for g in gamma)
            if g_b < 0 or g_a < 0:
                raise ValueError("the Lyapunov gains (γ_b, γ_a) must be >= 0")
            amp = _amplitudes(self.a_m, self.b_m, dt_s=dt_s)
            scale = np.array([self.Kdc * 1e-3, abs(self.K[0]) * amp[0], abs(self.K[1]) * amp[1]])
            self.gamma_theta = self.kappa_max * np.array([g_b, g_a, g_a]) / scale**2 / 3
        if robustness is None:
            robustness = Robustness(lower=np.full(n_theta, 0.2), upper=np.full(n_theta, 5.0), sigma=0.0, dead_zone=0.0)
        self.rob = robustness
        self.theta0 = np.ones(n_theta)
        self.min_ref = min_reference_m
        self.win = max(int(round(excitation_window_s / dt_s)), 1)

    def reset(self, n_scenarios: int) -> None:
        n = n_scenarios
        self.kf.reset(n)
        self.xm = np.zeros((n, 2))
        self.xm_buf = np.zeros((n, self.m + 1, 2))  # model states of the last m samples (MIT)
        self.phi_prev = np.zeros((n, 3))
        self.frozen_prev = np.ones(n, dtype=bool)
        self.e = np.zeros((n, 2))
        self.kappa_ratio = np.zeros(n)
        self.certificate_violations = np.zeros(n, dtype=int)
        self.r2 = np.zeros(n)  # running mean of r² for the excitation check
        self.theta = np.tile(self.theta0, (n, 1))
        self.theta_history = []
        self.k = 0

    @property
    def adapted_gain(self) -> np.ndarray:
        return self.theta[:, 0]

    @property
    def feedback_gain(self) -> np.ndarray:
        """The state feedback in use, K ⊙ θ_x (N, 2) in N·m/rad, N·m·s/rad (lyapunov; else K·K_b)."""
        if self.rule == "lyapunov":
            return self.K[None, :] * self.theta[:, 1:]
        return self.K[None, :] * self.theta[:, :1]

    def lyapunov_value(self, theta_star=None) -> np.ndarray:
        """V = eᵀPe + θ̃ᵀΓ_θ⁻¹θ̃ now (lyapunov rule), θ̃ = θ − θ* (default θ* = θ₀, the matched case)."""
        ts = self.theta0 if theta_star is None else np.asarray(theta_star, dtype=float)
        tt = self.theta - ts
        return np.einsum("ni,ij,nj->n", self.e, self.p, self.e) + np.sum(tt**2 / self.gamma_theta, axis=1)

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        n = len(r)
        kf = self.kf
        r_f = kf.reference(r)
        kf.estimate(np.asarray(y, dtype=float)[:, 0])
        z = kf.predict()
        lam = 1.0 / self.win
        self.r2 = (1 - lam) * self.r2 + lam * np.asarray(r, dtype=float) ** 2
        quiet = self.r2 < self.min_ref**2
        theta0 = np.tile(self.theta0, (n, 1))
        if self.rule == "lyapunov":
            phi = np.stack([self.Kdc * r_f, -self.K[0] * z[:, 0], -self.K[1] * z[:, 1]], axis=1)
            self.e = z - self.xm
            s = self.e @ self.pg
            if self.k > 0:  # θ[k] from θ[k−1], the regressor of step k−1 and the error it caused
                rate = -(self.gamma_theta[None, :] * self.phi_prev * s[:, None]) / self.dt_s
                self.theta = integrate(self.theta, rate, dt_s=self.dt_s, error=s, robustness=self.rob,
                                       theta0=theta0, frozen=self.frozen_prev)
            self.kappa_ratio = np.sum(self.gamma_theta * phi**2, axis=1) / self.kappa_max
            self.certificate_violations += self.kappa_ratio >= 1
            tau = np.sum(self.theta * phi, axis=1)
            self.phi_prev = phi
        else:
            u_kf = -(z @ self.K) + self.Kdc * r_f
            ym = self.xm_buf[:, 0] @ self.c  # the nominal loop's output, m samples ago (the delay)
            e_y = y[:, 0] - ym
            rate = mit_rate(e_y, ym[:, None], gamma=self.gamma, normalised=self.rule == "mit-normalised",
                            alpha=self.alpha)
            tau = self.theta[:, 0] * u_kf
            frozen = quiet | ((np.abs(tau) >= self.limit) & self.rob.freeze_when_saturated)
            self.theta = integrate(self.theta, rate, dt_s=self.dt_s, error=e_y, robustness=self.rob,
                                   theta0=theta0, frozen=frozen)
        tau_c = np.clip(tau, -self.limit, self.limit)
        self.frozen_prev = quiet | ((np.abs(tau) >= self.limit) & self.rob.freeze_when_saturated)
        kf.push(tau_c)  # the filter sees the torque sent
        self.xm = self.xm @ self.a_m.T + r_f[:, None] * self.b_m
        self.xm_buf = np.concatenate([self.xm_buf[:, 1:], self.xm[:, None]], axis=1)
        self.k += 1
        self._log(self.theta)
        return tau_c / self.gain
