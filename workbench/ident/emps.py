"""The EMPS benchmark's closed loop, for validating identified rigid-body models by simulation.

The EMPS (Janot, Gautier & Brunot, "Data set and reference models of EMPS", 2019) was
measured in closed loop, so an identified model is validated by simulating it in the
same loop, driven by the measured reference. A module of its own because the loop
(gains, velocity estimate, units) is the benchmark's, not the knee's; the generic
estimators stay in :mod:`workbench.ident.physical`.

The controller, as the benchmark's Simulink model ``Simulink_EMPS_Rigide`` implements
it (read from a public CasADi re-implementation, ``nlid_emps_models.m``, and checked
here against the measured data): a position P loop inside a velocity P loop with a
two-sample velocity estimate and a ±10 V limit,

    vir[k] = sat(kv·(kp·(qg[k] − qm[k]) − (qm[k] − qm[k−2]) / (2·dt))),

held over the next sample. On DATA_EMPS.mat this law reproduces the recorded vir to
0.24 % (relative 2-norm); no integral term is needed although the data set's notes
call the velocity loop PI. In DATA_EMPS_PULSES.mat the recorded vir is that law plus
1.014·``pulses_N`` (to 0.28 %, 0.005 V rms, the same as without pulses): the pulses
(nominally 5) are added to the drive command as a 5.07 V step.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..sim import discrete_plant, simulate

__all__ = ["EMPS_ENV", "SATURATION_V", "emps_data_dir", "emps_command", "EmpsController", "EmpsSimulation",
           "simulate_emps_closed_loop"]

#: Environment variable overriding the EMPS data directory.
EMPS_ENV = "WORKBENCH_EMPS"
#: Voltage limit of the EMPS drive command (``viradm`` in the benchmark's scripts).
SATURATION_V = 10.0


def emps_data_dir() -> Path:
    """The EMPS data directory: ``$WORKBENCH_EMPS``, else the repository's own ``datasets/emps``.

    The two measured records ship with the repository (with their citation in
    ``datasets/emps/README.md``), so a fresh clone needs nothing beside it.

    Raises
    ------
    DataError
        The directory does not exist.
    """
    import workbench

    env = os.environ.get(EMPS_ENV)
    d = Path(env) if env else Path(workbench.__file__).resolve().parents[1] / "datasets" / "emps"
    if not d.is_dir():
        raise DataError(f"EMPS data set not found (set {EMPS_ENV} to the directory holding DATA_EMPS.mat)", path=d)
    return d


def emps_command(qm, qg, *, kp: float, kv: float, dt_s: float, disturbance_v=None,
                 saturation_v: float = SATURATION_V) -> np.ndarray:
    """The EMPS drive command (V) for given position and reference records (m).

    ``sat(kv·(kp·(qg − qm) − (qm[k] − qm[k−2])/(2·dt)) + disturbance)``, the position
    history before the record taken as at rest at ``qm[0]``: what
    :class:`EmpsController` returns when fed the measured position.
    """
    qm = np.asarray(qm, dtype=float).ravel()
    qg = np.asarray(qg, dtype=float).ravel()
    if qm.size != qg.size or qm.size < 1:
        raise ValueError(f"qm and qg need the same, non-zero length ({qm.size} and {qg.size})")
    past = np.r_[qm[0], qm[0], qm[:-2]][: qm.size]
    u = kv * (kp * (qg - qm) - (qm - past) / (2 * dt_s))
    if disturbance_v is not None:
        u = u + np.asarray(disturbance_v, dtype=float).ravel()
    return np.clip(u, -saturation_v, saturation_v)


class EmpsController:
    """The EMPS cascade (see the module docstring) as a :class:`~workbench.sim.Controller`.

    Receives the reference ``qg`` (m) and the position (m), returns the drive voltage
    (V): ``sat(kv·(kp·(qg − q) − v̂) + disturbance[k])``, ``v̂ = (q[k] − q[k−2])/(2·dt)``.
    The disturbance (V, one value per sample, e.g. the EMPS pulses) is added before the
    limit: the recorded EMPS vir reaches −7.9 V while a 5 V pulse is on, so the
    controller's own output was −12.9 V, beyond the limit, and the limit (never reached
    in the records) can only act on the sum. The position history before the first sample is
    ``q[0] − v0·dt`` and ``q[0] − 2·v0·dt`` (at rest for ``v0_m_per_s = 0``).
    """

    def __init__(self, *, kp: float, kv: float, dt_s: float, saturation_v: float = SATURATION_V,
                 disturbance_v=None, v0_m_per_s: float = 0.0):
        for name, v in (("kp", kp), ("kv", kv), ("dt_s", dt_s), ("saturation_v", saturation_v)):
            if not (isinstance(v, (int, float, np.floating, np.integer)) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        self.kp, self.kv, self.dt_s, self.saturation_v = float(kp), float(kv), float(dt_s), float(saturation_v)
        self.disturbance_v = None if disturbance_v is None else np.asarray(disturbance_v, dtype=float).ravel()
        self.v0_m_per_s = float(v0_m_per_s)
        self._k = 0
        self._q1 = self._q2 = None

    def reset(self, n_scenarios: int) -> None:
        self._k = 0
        self._q1 = self._q2 = None

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        q = np.asarray(y, dtype=float)[:, 0]
        if self._q1 is None:
            self._q1 = q - self.v0_m_per_s * self.dt_s
            self._q2 = q - 2 * self.v0_m_per_s * self.dt_s
        v_hat = (q - self._q2) / (2 * self.dt_s)
        u = self.kv * (self.kp * (r - q) - v_hat)
        if self.disturbance_v is not None:
            u = u + self.disturbance_v[self._k]
        u = np.clip(u, -self.saturation_v, self.saturation_v)
        self._q2, self._q1 = self._q1, q.copy()
        self._k += 1
        return u


@dataclass(frozen=True, eq=False)
class EmpsSimulation:
    """A closed-loop run of a rigid-body model: ``t_s`` (s), ``position_m``,
    ``velocity_m_per_s``, ``command_v`` (drive voltage including any disturbance, as
    the EMPS records vir), ``force_n`` = gtau·command (N, as the EMPS "force"),
    ``friction_n`` (Coulomb force held over each step, N)."""

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_m_per_s: np.ndarray
    command_v: np.ndarray
    force_n: np.ndarray
    friction_n: np.ndarray


def _param(model, name: str) -> float:
    try:
        v = float(getattr(model, name))
    except (AttributeError, TypeError, ValueError):
        raise TypeError(f"model needs a numeric {name!r} (an InverseDynamics result has mass, damping, "
                        f"coulomb, offset)") from None
    if not math.isfinite(v):
        raise ValueError(f"model.{name} must be finite, got {v}")
    return v


def simulate_emps_closed_loop(
    model,
    t,
    qg,
    *,
    kp: float,
    kv: float,
    gtau: float,
    external_force=None,
    input_disturbance_v=None,
    saturation_v: float = SATURATION_V,
    q0_m: float | None = None,
    v0_m_per_s: float = 0.0,
    dt_s: float | None = None,
) -> EmpsSimulation:
    """Simulate ``M q'' = gtau·vir − Fv q' − Fc sign(q') − offset + F_ext`` in the EMPS loop.

    The linear part (mass and viscous damping) is discretised exactly for inputs held
    over a sample, and Coulomb friction is resolved implicitly once per sample with
    sticking (:mod:`workbench.friction`, break-away level = Coulomb level): the
    package's simulator :func:`workbench.sim.simulate`, one scenario. No chattering and
    no smoothing of sign(q').

    Parameters
    ----------
    model : InverseDynamics or any object with ``mass`` (kg), ``damping`` (N·s/m),
        ``coulomb`` (N) and ``offset`` (N).
    t : array_like
        Sample times (s), uniform; one controller step per sample.
    qg : array_like
        Reference position (m), one value per sample.
    kp, kv : float
        Position (1/s) and velocity (V·s/m) loop gains.
    gtau : float
        Drive gain (N/V): motor force = gtau·vir.
    external_force : array_like, optional
        Force on the mass (N) per sample, not part of vir.
    input_disturbance_v : array_like, optional
        Voltage added to the controller output per sample (before the limit), part of the
        recorded vir: how the EMPS pulses enter (about 1.014·``pulses_N``).
    saturation_v : float, optional
        Limit of the drive command (V).
    q0_m : float, optional
        Initial position (m); default ``qg[0]``.
    v0_m_per_s : float, optional
        Initial velocity (m/s), also the controller's velocity estimate before the start.
    dt_s : float, optional
        Step (s); default the mean step of ``t``. Must agree with ``t`` to 1 %.

    Returns
    -------
    EmpsSimulation
    """
    t = np.asarray(t, dtype=float).ravel()
    qg = np.asarray(qg, dtype=float).ravel()
    n = t.size
    if n < 3 or qg.size != n:
        raise ValueError(f"t and qg need the same length >= 3, got {t.size} and {qg.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(qg))):
        raise ValueError("t and qg must be finite")
    step = float(t[-1] - t[0]) / (n - 1)
    if not step > 0 or np.max(np.abs(np.diff(t) - step)) > 1e-3 * step:
        raise ValueError("t must be increasing and uniformly sampled")
    if dt_s is None:
        dt_s = step
    elif not (dt_s > 0 and abs(dt_s - step) <= 0.01 * step):
        raise ValueError(f"dt_s = {dt_s!r} s disagrees with the step of t ({step:.6g} s)")
    if not (gtau > 0 and math.isfinite(gtau)):
        raise ValueError(f"gtau must be > 0, got {gtau!r}")
    mass, damping, coulomb, offset = (_param(model, k) for k in ("mass", "damping", "coulomb", "offset"))
    if mass <= 0 or damping < 0 or coulomb < 0:
        raise ValueError(f"need mass > 0, damping >= 0, coulomb >= 0; got {mass:g}, {damping:g}, {coulomb:g}")

    def per_sample(name, x):
        if x is None:
            return np.zeros(n)
        a = np.asarray(x, dtype=float).ravel()
        if a.size != n or not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite with one value per sample ({n}), got {a.size}")
        return a

    ext = per_sample("external_force", external_force)
    dist = per_sample("input_disturbance_v", input_disturbance_v)
    plant = discrete_plant(
        np.array([[0.0, 1.0], [0.0, -damping / mass]]), np.array([0.0, 1.0 / mass]), np.array([[1.0, 0.0]]),
        dt_s=float(dt_s), torque_per_amp_nm=float(gtau), coulomb_nm=coulomb, stiction_nm=coulomb,
        velocity_index=1, output_names=("position",),
    )
    ctrl = EmpsController(kp=kp, kv=kv, dt_s=float(dt_s), saturation_v=saturation_v, disturbance_v=dist,
                          v0_m_per_s=v0_m_per_s)
    q0 = float(qg[0]) if q0_m is None else float(q0_m)
    res = simulate(plant, ctrl, qg, load_torque_nm=ext - offset, x0=[q0, float(v0_m_per_s)], keep_states=True)
    command = res.u[0]
    return EmpsSimulation(
        t_s=t.copy(), position_m=res.x[0, :, 0], velocity_m_per_s=res.x[0, :, 1], command_v=command,
        force_n=gtau * command, friction_n=res.friction_nm[0],
    )
