"""Loop analysis with the exact delay: closed-loop response, bandwidth, margins, sensitivities.

A controller is any LTI with inputs ``(r, y₁, …)`` and one output, the motor torque
(N·m): ``u = C_r r + C_y y``. The plant is a torque-input model with the same outputs,
and the delay ``τ`` acts on the torque. With ``P`` the plant's column and ``D = e^{−jωτ}``:

* loop broken at the plant input: ``L = −C_y P D`` (negative-feedback convention, so
  that ``1 + L`` is the return difference);
* sensitivity ``S = 1/(1 + L)``, complementary ``T = L/(1 + L)``;
* reference to LVDT: ``H_r = P₁ D C_r / (1 + L)``.

The delay is applied exactly in the frequency domain; margins come from python-control's
``stability_margins`` on the sampled loop (an FRD), and closed-loop stability from the
poles with a high-order Padé approximant of the delay (order 12, its phase is exact to
well beyond the 500 Hz Nyquist rate of the rig for 7-12 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

__all__ = ["LoopAnalysis", "analyse_loop", "bandwidth_hz", "closed_loop_stable"]

PADE_ORDER = 12


@dataclass(frozen=True)
class LoopAnalysis:
    """Frequency-domain figures of one loop (frequencies in Hz, phases in degrees).

    ``bandwidth_hz``: −3 dB bandwidth of reference → LVDT with the delay,
    ``bandwidth_no_delay_hz`` without it; ``gain_margin_db``, ``phase_margin_deg``,
    ``delay_margin_s`` (extra delay the loop tolerates: PM/ω_c), ``ms``, ``mt``: peaks of
    |S| and |T|; ``stable``: closed loop stable with the delay.
    """

    f_hz: np.ndarray
    closed_loop: np.ndarray
    closed_loop_no_delay: np.ndarray
    loop_gain: np.ndarray
    sensitivity: np.ndarray
    complementary: np.ndarray
    bandwidth_hz: float
    bandwidth_no_delay_hz: float
    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_s: float
    crossover_hz: float
    ms: float
    mt: float
    stable: bool

    def phase_deg_at(self, f_hz: float, *, delay: bool = True) -> float:
        """Unwrapped phase of reference → LVDT at ``f_hz`` (interpolated), degrees."""
        h = self.closed_loop if delay else self.closed_loop_no_delay
        ph = np.degrees(np.unwrap(np.angle(h)))
        return float(np.interp(f_hz, self.f_hz, ph))

    def magnitude_db_at(self, f_hz: float, *, delay: bool = True) -> float:
        h = self.closed_loop if delay else self.closed_loop_no_delay
        return float(np.interp(f_hz, self.f_hz, 20 * np.log10(np.abs(h))))


def _fr(sys: control.LTI, w: np.ndarray) -> np.ndarray:
    return control.frequency_response(sys, w, squeeze=False).complex  # (ny, nu, nw)


def bandwidth_hz(f_hz: np.ndarray, h: np.ndarray) -> float:
    """First frequency where |h| falls 3 dB below its value at the lowest frequency (interpolated in log f).

    Parameters
    ----------
    f_hz : numpy.ndarray
        Increasing frequencies (Hz).
    h : numpy.ndarray
        The complex (or magnitude) response on ``f_hz``.

    Returns
    -------
    float
        The −3 dB frequency (Hz); ``inf`` if |h| never falls that far on the grid.
    """
    mag = np.abs(h) / np.abs(h[0])
    below = np.nonzero(mag < 10 ** (-3 / 20))[0]
    if below.size == 0:
        return float("inf")
    i = below[0]  # >= 1: mag[0] is exactly 1
    # interpolate log f against dB between the bracketing points
    db = 20 * np.log10(mag[i - 1:i + 1])
    lf = np.log10(f_hz[i - 1:i + 1])
    return float(10 ** np.interp(-3.0, db[::-1], lf[::-1]))


def closed_loop_stable(plant: control.StateSpace, controller: control.StateSpace, *, delay_s: float,
                       outputs: tuple[str, ...]) -> bool:
    """Poles of the loop with the delay replaced by an order-12 Padé approximant.

    Parameters
    ----------
    plant : control.StateSpace
        The torque-input plant.
    controller : control.StateSpace
        Inputs (r, then the measured ``outputs``), output torque (N·m).
    delay_s : float
        The loop's input delay (s).
    outputs : tuple of str
        The plant outputs the controller measures.

    Returns
    -------
    bool
        All closed-loop poles in the open left half-plane.
    """
    if delay_s > 0:
        num, den = control.pade(delay_s, PADE_ORDER)
        d = control.ss(control.tf(num, den))
    else:
        d = control.ss([], [], [], [[1.0]])
    p = plant[[plant.output_index[o] for o in outputs], 0] * d
    c_y = controller[0, list(range(1, 1 + len(outputs)))]
    # u = C_y y, y = P D u: positive feedback of C_y around P D (C_y carries the minus sign)
    loop = control.feedback(p, c_y, sign=+1)
    return bool(np.all(np.real(loop.poles()) < 0))


def analyse_loop(plant: control.StateSpace, controller: control.StateSpace, *, delay_s: float,
                 outputs: tuple[str, ...] = ("lvdt",), f_hz=None) -> LoopAnalysis:
    """Analyse ``controller`` (inputs r and ``outputs``; output torque) on the torque-input ``plant``.

    Parameters
    ----------
    plant : control.StateSpace
        The torque-input plant (4th or 2nd order), outputs named as ``outputs``.
    controller : control.StateSpace
        Inputs (r, then the measured ``outputs``), one output: the torque (N·m).
    delay_s : float
        The loop's input delay (s), exact in the frequency responses.
    outputs : tuple of str, optional
        The plant outputs the controller measures (``lvdt``, ``encoder``).
    f_hz : array_like or None, optional
        Frequency grid (Hz); a log grid from 0.1 Hz to 500 Hz by default.

    Returns
    -------
    LoopAnalysis

    Examples
    --------
    The SIMC PID (Ms ≤ 1.4) on the knee's 2nd-order model, with the exact 7 ms delay:

    >>> from workbench import plant
    >>> from workbench.params import reduce, retuned_build
    >>> from workbench.control import analyse_loop, pid_simc, pid_ss
    >>> p = retuned_build()
    >>> gains = pid_simc(reduce(p).sopdt())
    >>> la = analyse_loop(plant.second_order(p), pid_ss(gains, output_scale=p.torque_per_amp_nm), delay_s=p.delay_s)
    >>> la.stable, round(la.gain_margin_db, 1), round(la.phase_margin_deg), round(la.ms, 2)
    (True, 12.7, 74, 1.4)
    """
    f = np.logspace(-1, np.log10(500), 2000) if f_hz is None else np.asarray(f_hz, dtype=float)
    w = 2 * np.pi * f
    idx = [plant.output_index[o] for o in outputs]
    p = _fr(plant, w)[idx, 0, :]  # (ny, nw)
    c = _fr(controller, w)[0]  # (1 + ny, nw)
    c_r, c_y = c[0], c[1:]
    dly = np.exp(-1j * w * delay_s)
    loop = -np.sum(c_y * p, axis=0) * dly
    s = 1 / (1 + loop)
    t = loop / (1 + loop)
    h = p[0] * dly * c_r * s
    loop0 = -np.sum(c_y * p, axis=0)
    h0 = p[0] * c_r / (1 + loop0)
    gm, pm, _, _, wgc, _ = control.stability_margins(control.frd(loop, w))
    wgc = float(wgc)
    delay_margin = float(np.radians(pm) / wgc) if np.isfinite(pm) and wgc > 0 else float("inf")
    return LoopAnalysis(
        f_hz=f, closed_loop=h, closed_loop_no_delay=h0, loop_gain=loop, sensitivity=s, complementary=t,
        bandwidth_hz=bandwidth_hz(f, h), bandwidth_no_delay_hz=bandwidth_hz(f, h0),
        gain_margin_db=float(20 * np.log10(gm)) if np.isfinite(gm) else float("inf"),
        phase_margin_deg=float(pm), delay_margin_s=delay_margin,
        crossover_hz=wgc / (2 * np.pi) if np.isfinite(wgc) else float("nan"),
        ms=float(np.max(np.abs(s))), mt=float(np.max(np.abs(t))),
        stable=closed_loop_stable(plant, controller, delay_s=delay_s, outputs=outputs),
    )
