"""The controller registry: one name per controller, one factory designed on a knee's parameters.

Every study, sweep and CLI command builds its controllers here (``workbench sweep
--controller NAME``, the adaptive-vs-LQG study, the border searches), each from the *design*
parameters only (the plant it runs on is not known to it), at the rig's 1 kHz:

* ``lqg``: the report's LQG (:func:`~workbench.control.lqg.report_lqg`), the delay predicted;
* ``lqg_kf``: the report's LQR with the exact discrete Kalman filter on the LVDT's real noise
  (:mod:`workbench.control.lqg_kf`);
* ``pid``: SIMC PID (Ms 1.4) on the reduced model's SOPDT, anti-windup at the drive's current limit;
* ``lqg_mit``, ``lqg_lyapunov``: the MRAS layer (:class:`~workbench.adaptive.mrac.KneeMrac`,
  normalised MIT or Lyapunov rule) on ``lqg_kf``'s observer, under the
  :class:`~workbench.adaptive.supervisor.Supervisor`, which falls back to ``lqg_kf``;
* ``self_tuning_lqg``: :class:`~workbench.adaptive.self_tuning.SelfTuningLqg`, also supervised;
* ``open_loop``: the inverse DC gain (feedforward only).

The adaptive modules are imported only when an adaptive controller is made, so that a fixed
controller's sweep stays cheap to start.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .control.lqg import LqgController, report_lqg
from .control.pid import PidController, pid_simc
from .errors import WorkbenchError
from .params import DT_S, KneeParams, reduce, retuned_build
from .sim import Controller, Feedforward

__all__ = ["CONTROLLERS", "NAMES", "ADAPTIVE", "DEFAULT_GAMMA", "DEFAULT_SIGMA", "make_controller", "supervised"]

#: The MRAS layers: the names ``gamma`` and ``sigma`` apply to.
ADAPTIVE = ("lqg_mit", "lqg_lyapunov")
#: Adaptation gains: chosen by :func:`workbench.adaptive.study.tune` on the tuning seeds and
#: plants, which the evaluation never scores (``experiments/adaptive_vs_lqg.py`` reruns the
#: tuning and warns if its choice differs from these). Lyapunov: (γ_b, γ_a), fractions of κ*.
DEFAULT_GAMMA = {"lqg_mit": 0.3, "lqg_lyapunov": (0.5, 0.5)}
#: σ-leakage towards the design gains (1/s), chosen with the gains.
DEFAULT_SIGMA = {"lqg_mit": 0.2, "lqg_lyapunov": 0.0}


def _lqg(p: KneeParams) -> Controller:
    return LqgController(report_lqg(p), dt_s=DT_S, delay_s=p.delay_s, torque_per_amp_nm=p.torque_per_amp_nm,
                         torque_limit_nm=p.torque_limit_nm, delay_compensation="predict")


def _lqg_kf(p: KneeParams) -> Controller:
    from .control.lqg_kf import lqg_kf

    return lqg_kf(p, dt_s=DT_S)


def _pid(p: KneeParams) -> Controller:
    return PidController(pid_simc(reduce(p).sopdt()), dt_s=DT_S, u_limit=p.torque_limit_nm / p.torque_per_amp_nm)


def _open_loop(p: KneeParams) -> Controller:
    return Feedforward(1 / reduce(p).sopdt().dc_gain)


def supervised(primary: Controller, design_p: KneeParams, **options) -> Controller:
    """``primary`` under the supervisor, falling back to the fixed ``lqg_kf`` of ``design_p``.

    Parameters
    ----------
    primary : Controller
        The adaptive controller.
    design_p : KneeParams
        The design parameters (the fallback's design, the torque constant and limit).
    **options
        Further :class:`~workbench.adaptive.supervisor.Supervisor` options (``theta_bounds``, ...).

    Returns
    -------
    Controller

    Examples
    --------
    The normalised-MIT layer under the supervisor, on a knee whose spring is softer than designed for:

    >>> from workbench.params import retuned_build
    >>> from workbench.control import report_lqg, tracking_metrics
    >>> from workbench.control.robustness import sine_reference
    >>> from workbench.adaptive import KneeMrac
    >>> from workbench.controllers import supervised
    >>> from workbench.sim import knee_plant, simulate
    >>> p = retuned_build()
    >>> ctrl = supervised(KneeMrac(report_lqg(p), p, rule="mit-normalised"), p)
    >>> res = simulate(knee_plant(p.with_spring(50e3)), ctrl, sine_reference(duration_s=2.0))
    >>> bool(tracking_metrics(res).stable[0]), ctrl.interventions.tolist()
    (True, [0])
    """
    from .adaptive.supervisor import Supervisor

    return Supervisor(primary, _lqg_kf(design_p), dt_s=DT_S, torque_per_amp_nm=design_p.torque_per_amp_nm,
                      torque_limit_nm=design_p.torque_limit_nm, **options)


def _mras(name: str, p: KneeParams, *, gamma=None, sigma: float | None = None) -> Controller:
    from .adaptive.laws import Robustness
    from .adaptive.mrac import KneeMrac

    rule = "mit-normalised" if name == "lqg_mit" else "lyapunov"
    g = DEFAULT_GAMMA[name] if gamma is None else gamma
    sigma = DEFAULT_SIGMA[name] if sigma is None else sigma
    n = 1 if rule != "lyapunov" else 3
    # every adapted gain is relative to its design value: projected into [0.2, 5], and the
    # supervisor falls back when one leaves [0.25, 4]
    rob = Robustness(lower=np.full(n, 0.2), upper=np.full(n, 5.0), sigma=float(sigma))
    mrac = KneeMrac(report_lqg(p), p, rule=rule, gamma=g, robustness=rob)
    return supervised(mrac, p, theta_bounds=(np.full(n, 0.25), np.full(n, 4.0)))


def _self_tuning(p: KneeParams) -> Controller:
    from .adaptive.self_tuning import SelfTuningLqg

    return supervised(SelfTuningLqg(p), p)


#: name -> factory of a controller designed on the given knee, running at :data:`~workbench.params.DT_S`.
#: ``--controller`` accepts exactly these names; adding a controller is one entry here.
CONTROLLERS: dict[str, Callable[[KneeParams], Controller]] = {
    "lqg": _lqg,
    "lqg_kf": _lqg_kf,
    "pid": _pid,
    "lqg_mit": lambda p: _mras("lqg_mit", p),
    "lqg_lyapunov": lambda p: _mras("lqg_lyapunov", p),
    "self_tuning_lqg": _self_tuning,
    "open_loop": _open_loop,
}
#: The registered names, in the registry's order.
NAMES = tuple(CONTROLLERS)


def make_controller(name: str, design_p: KneeParams | None = None, *, gamma=None,
                    sigma: float | None = None) -> Controller:
    """A fresh controller ``name`` designed on ``design_p`` (the plant it runs on is not known to it).

    Parameters
    ----------
    name : str
        A name of :data:`CONTROLLERS`.
    design_p : KneeParams or None, optional
        The design parameters; the retuned build by default.
    gamma : float or tuple of float or None, optional
        Adaptation gain(s) of the MRAS layers (default :data:`DEFAULT_GAMMA`).
    sigma : float or None, optional
        σ-leakage (1/s) of the MRAS layers (default :data:`DEFAULT_SIGMA`).

    Returns
    -------
    Controller

    Raises
    ------
    WorkbenchError
        An unknown name, or ``gamma``/``sigma`` for a controller that does not adapt.

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.controllers import NAMES, make_controller
    >>> NAMES
    ('lqg', 'lqg_kf', 'pid', 'lqg_mit', 'lqg_lyapunov', 'self_tuning_lqg', 'open_loop')
    >>> ctrl = make_controller("pid")
    >>> ctrl.reset(3)
    >>> ctrl.step(np.zeros(3), np.zeros((3, 2))).shape
    (3,)
    >>> make_controller("pid", gamma=1.0)
    Traceback (most recent call last):
        ...
    workbench.errors.WorkbenchError: gamma and sigma apply to the MRAS layers (lqg_mit, lqg_lyapunov), not 'pid'
    """
    if name not in CONTROLLERS:
        raise WorkbenchError(f"unknown controller '{name}' (available: {', '.join(CONTROLLERS)})")
    p = retuned_build() if design_p is None else design_p
    if gamma is None and sigma is None:
        return CONTROLLERS[name](p)
    if name not in ADAPTIVE:
        raise WorkbenchError(f"gamma and sigma apply to the MRAS layers ({', '.join(ADAPTIVE)}), not '{name}'")
    return _mras(name, p, gamma=gamma, sigma=sigma)
