"""Coulomb and viscous friction of a pendulum from a measured free decay.

:func:`free_decay_fit` is the report's pendulum test (brief table 2.2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.optimize
from scipy import signal

from .._checks import readonly, series
from ..errors import FitError
from .arx import fit_percent

__all__ = [
    "FreeDecayFit",
    "free_decay_fit",
]


_DECAY_GUESS_KEYS = ("coulomb_nm", "viscous_nms_per_rad")


@dataclass(frozen=True, eq=False)
class FreeDecayFit:
    """Coulomb and viscous friction of a pendulum from its free decay.

    ``coulomb_nm`` (N·m), ``viscous_nms_per_rad`` (N·m·s/rad) with standard errors
    (from the Jacobian at the optimum, σ²(JᵀJ)⁻¹); the nuisance initial state
    ``initial_angle_rad``, ``initial_velocity_rad_per_s``; ``fit_percent`` of the
    simulated to the measured angle, ``residual_rms_rad``; ``time_s``,
    ``theta_measured``, ``theta_fitted`` (rad); ``warnings``: a poor fit (below
    :data:`workbench.ident.sopdt.MIN_FIT_PERCENT`), which on this multimodal output-error cost is
    usually a local minimum (another ``initial_guess`` may find the global one).
    """

    coulomb_nm: float
    viscous_nms_per_rad: float
    coulomb_std_nm: float
    viscous_std_nms_per_rad: float
    initial_angle_rad: float
    initial_velocity_rad_per_s: float
    fit_percent: float
    residual_rms_rad: float
    time_s: np.ndarray
    theta_measured: np.ndarray
    theta_fitted: np.ndarray
    warnings: tuple[str, ...] = ()


def _pendulum_decay(t: np.ndarray, *, inertia: float, mgl: float, coulomb: float, viscous: float,
                    theta0: float, omega0: float) -> np.ndarray:
    """J θ'' = −mgl sin θ − Fv θ' − Fc sign(θ'), at the times ``t``.

    Between velocity reversals sign(θ') is constant and the ODE smooth, so each half
    swing is integrated on its own up to the event θ' = 0; there the pendulum sticks for
    good if gravity cannot overcome Coulomb friction (|mgl sin θ| <= Fc), else the next
    half swing starts with the sign of the gravity torque. A smoothed sign (tanh) would
    instead creep near rest and make the ODE stiff exactly where the decay ends.
    """
    out = np.empty(t.size)
    t_cur, th, om = float(t[0]), float(theta0), float(omega0)
    i = 0
    for _ in range(100000):
        if om == 0.0:
            drive = -mgl * math.sin(th)
            if abs(drive) <= coulomb:
                out[i:] = th
                return out
            direction = math.copysign(1.0, drive)
        else:
            direction = math.copysign(1.0, om)

        def rhs(_t, y, direction=direction):
            return [y[1], (-mgl * math.sin(y[0]) - viscous * y[1] - coulomb * direction) / inertia]

        def reversal(_t, y):
            return y[1]

        reversal.terminal = True
        reversal.direction = -direction  # only the crossing that ends this half swing
        sol = scipy.integrate.solve_ivp(rhs, (t_cur, float(t[-1])), [th, om], method="DOP853", events=reversal,
                                        dense_output=True, rtol=1e-10, atol=1e-12)
        if sol.t_events[0].size:
            t_end = float(sol.t_events[0][0])
            j = int(np.searchsorted(t, t_end, side="right"))
            out[i:j] = sol.sol(t[i:j])[0]
            i = j
            t_cur, th, om = t_end, float(sol.y_events[0][0][0]), 0.0
            if i >= t.size:
                return out
        else:
            out[i:] = sol.sol(t[i:])[0]
            return out
    raise FitError("free-decay simulation did not settle (too many velocity reversals)")


def _decay_guess(t, theta, inertia, mgl) -> tuple[float, float]:
    """Start values: the loss between the first two half swings, split evenly between the frictions.

    Small angles: Coulomb alone loses 2 Fc/mgl of amplitude per half swing, viscous alone
    multiplies it by exp(−π ζ), with Fv = 2 ζ √(J mgl).
    """
    period = 2 * math.pi * math.sqrt(inertia / mgl)
    dt = float(t[-1] - t[0]) / (t.size - 1)
    peaks, _ = signal.find_peaks(np.abs(theta), distance=max(1, int(0.4 * period / dt)))
    if peaks.size >= 2 and 0 < abs(theta[peaks[1]]) < abs(theta[peaks[0]]):
        a0, a1 = abs(theta[peaks[0]]), abs(theta[peaks[1]])
        coulomb = 0.5 * (a0 - a1) * mgl / 2
        zeta = 0.5 * math.log(a0 / a1) / math.pi
    else:
        coulomb, zeta = 0.01 * mgl, 0.01
    return coulomb, 2 * zeta * math.sqrt(inertia * mgl)


def free_decay_fit(
    t,
    theta,
    *,
    inertia_kgm2: float,
    gravity_torque_nm: float,
    initial_guess: Mapping[str, float] | None = None,
    source: str | None = None,
) -> FreeDecayFit:
    """Fit Coulomb and viscous friction to a pendulum's free decay by simulation.

    Model: ``J θ'' = −m g l sin θ − Fv θ' − Fc sign(θ')`` with θ = 0 hanging down.
    ``scipy.optimize.least_squares`` (bounded: Fc, Fv >= 0) minimises the difference of
    the simulated and the measured angle over Fc, Fv and the initial angle and velocity
    (nuisance parameters, so the record may start anywhere in a swing).

    Parameters
    ----------
    t, theta : array_like
        Times (s, increasing) and angle (rad) of the decay.
    inertia_kgm2 : float
        Moment of inertia J about the pivot (kg·m²).
    gravity_torque_nm : float
        m·g·l (N·m), the gravity torque per unit sin θ.
    initial_guess : Mapping, optional
        ``{"coulomb_nm": ..., "viscous_nms_per_rad": ...}``; default from the decay of
        the first swings.
    source : str, optional
        Named in error messages.

    Returns
    -------
    FreeDecayFit

    Raises
    ------
    FitError
        Too few samples, non-finite values, no motion, or the optimiser failing.
    """
    if not (math.isfinite(inertia_kgm2) and inertia_kgm2 > 0):
        raise ValueError(f"inertia_kgm2 must be > 0, got {inertia_kgm2!r}")
    if not (math.isfinite(gravity_torque_nm) and gravity_torque_nm > 0):
        raise ValueError(f"gravity_torque_nm must be > 0, got {gravity_torque_nm!r}")
    t = series("t", t, None, source)
    theta = series("theta", theta, t.size, source)
    if t.size < 20:
        raise FitError(f"only {t.size} samples, at least 20 needed", path=source)
    if np.any(np.diff(t) <= 0):
        raise FitError("t is not strictly increasing", path=source)
    if np.ptp(theta) == 0:
        raise FitError("theta is constant: no decay to fit", path=source)
    j, mgl = float(inertia_kgm2), float(gravity_torque_nm)
    if initial_guess is None:
        fc0, fv0 = _decay_guess(t, theta, j, mgl)
    else:
        if not isinstance(initial_guess, Mapping):
            raise TypeError("initial_guess must be a mapping with coulomb_nm and viscous_nms_per_rad")
        unknown = sorted(set(initial_guess) - set(_DECAY_GUESS_KEYS))
        missing = [k for k in _DECAY_GUESS_KEYS if k not in initial_guess]
        if unknown or missing:
            raise ValueError(f"initial_guess needs exactly the keys {', '.join(_DECAY_GUESS_KEYS)} "
                             f"(unknown: {unknown or 'none'}, missing: {missing or 'none'})")
        fc0, fv0 = (float(initial_guess[k]) for k in _DECAY_GUESS_KEYS)
        if not (fc0 >= 0 and fv0 >= 0 and math.isfinite(fc0 + fv0)):
            raise ValueError("initial_guess values must be finite and >= 0")
    m = max(5, t.size // 200)  # initial velocity from a local quadratic: differences of noisy samples are poor
    c2, c1, c0 = np.polyfit(t[:m] - t[0], theta[:m], 2)
    x0 = np.array([fc0, fv0, c0, c1])
    # parameter scales, so that finite differences and the trust region see comparable steps
    scale = np.array([max(fc0, 1e-3 * mgl), max(fv0, 1e-3 * math.sqrt(j * mgl)),
                      max(float(np.ptp(theta)), 1e-6), max(abs(c1), float(np.ptp(theta)) * math.sqrt(mgl / j))])

    def simulate(x):
        return _pendulum_decay(t, inertia=j, mgl=mgl, coulomb=x[0], viscous=x[1], theta0=x[2], omega0=x[3])

    def residual(x):
        return simulate(x) - theta

    res = scipy.optimize.least_squares(residual, x0, bounds=([0, 0, -np.inf, -np.inf], np.inf), x_scale=scale,
                                       diff_step=1e-6, xtol=1e-10, ftol=1e-10)
    if not res.success:
        raise FitError(f"free-decay fit did not converge ({res.message})", path=source)
    fitted = simulate(res.x)
    resid = fitted - theta
    dof = max(t.size - 4, 1)
    sigma2 = float(resid @ resid) / dof
    jac = res.jac
    try:
        cov = sigma2 * np.linalg.inv(jac.T @ jac)
        std = np.sqrt(np.abs(np.diag(cov)))
    except np.linalg.LinAlgError:
        raise FitError("free-decay fit is singular: the decay does not separate Coulomb and viscous friction",
                       path=source) from None
    from .sopdt import MIN_FIT_PERCENT  # here: sopdt is a heavier import than this module needs otherwise

    fit = fit_percent(theta, fitted)
    warns = () if fit >= MIN_FIT_PERCENT else (
        f"poor fit: the free-decay model explains {fit:.1f} % of the angle (below {MIN_FIT_PERCENT:g} %); "
        "the optimiser may have stopped in a local minimum: give initial_guess",)
    return FreeDecayFit(
        coulomb_nm=float(res.x[0]),
        viscous_nms_per_rad=float(res.x[1]),
        coulomb_std_nm=float(std[0]),
        viscous_std_nms_per_rad=float(std[1]),
        initial_angle_rad=float(res.x[2]),
        initial_velocity_rad_per_s=float(res.x[3]),
        fit_percent=fit,
        residual_rms_rad=float(np.sqrt(np.mean(resid**2))),
        time_s=readonly(t, dtype=float),
        theta_measured=readonly(theta, dtype=float),
        theta_fitted=readonly(fitted, dtype=float),
        warnings=warns,
    )
