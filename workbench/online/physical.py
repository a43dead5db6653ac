"""Recursive inverse dynamics: mass, damping, Coulomb friction, stiffness and offset online.

The recursive counterpart of :func:`workbench.ident.idim.inverse_dynamics`:

    force = M q'' + Fv q' + Fc sign(q') (+ K q) + offset

from measured position q and force (or torque) samples, one at a time. The batch
estimator filters with a zero-phase Butterworth and differentiates by central
differences; online neither is possible (both look ahead). Here a **state-variable
filter** does both causally: q drives the continuous Butterworth low-pass
``F(s) = ω⁴/(s⁴ + c1 s³ + c2 s² + c3 s + ω⁴)`` in controllable canonical form,
whose states *are* the filtered position and its first three derivatives, exactly
(no numerical differentiation); it is discretised exactly for inputs held over a
sample (ZOH). The force, the sign(q') column and the constant go through the same
filter (parallel filtering): the regression holds for the filtered signals because
every column saw the same filter, so its phase lag costs nothing. Velocity for the
sign is the two-sample central difference ``(q[k] − q[k−2])/(2 dt)`` (one sample late,
as the EMPS controller's own estimate), zero inside ``velocity_deadband``.

A commanded force acts after the drive's delay (7 ms on the knee): ``input_delay_s``
pairs ``force[k − d]`` with ``q[k]`` (whole samples).

**rls** (``estimator="rls"``). The regression goes to an RLS (:mod:`workbench.online.rls`,
directional forgetting by default) gated by an :class:`~workbench.online.monitor.ExcitationMonitor`:
while the axis stands still, or moves at constant speed, the window does not separate the
parameters and the estimator freezes. Under position noise it is biased: the filtered
q'', q' and q carry the noise in the regressor (M and K shrink: −15 % and −17 % at 10 % of
the position's std on the built-in knee), and sign(q') of a noisy velocity is, on average,
a smoothed sign, so Fc scatters and drifts (``online-estimation`` report).

**iv** (``estimator="iv"``, what ``workbench track`` runs). IDIM-IV (Janot, Gautier, Jubien &
Brunot, "A generic instrumental variable approach for industrial robot identification", IEEE
TCST 22(1), 2014): the instruments are the same regressors computed from the output of an
*auxiliary model*, the current estimate simulated on the measured (delayed) force, so they
carry none of the position noise. Recursively, the auxiliary model runs alongside
(``M v' + Fv v + Fc sign(v) + K q + offset = f``, implicit in v with set-valued Coulomb
friction, so it sticks as the axis does) and follows the estimate block by block (every
``check_every`` samples, while it is physical: M > 0; Fv, Fc, K clipped at 0); its position
goes through the same state-variable filter. It starts from the window's least squares once
the data determine the dynamics, and the least-squares start-up is then dropped from the
moments. The estimate is the IV solve of :class:`~workbench.online.iv.BlockIv` (exponential
memory as long as the rls's, n/(1 − μ) samples). **The Coulomb column** is the auxiliary
model's filtered sign(v) in the regressor as well as in the instrument
(``coulomb_from="model"``): a noisy sign(q') in the regressor is not a zero-mean error but an
attenuated sign (E[sign(v + n)] = erf(v/(√2 σ))), which no instrument undoes (measured on the
knee at 5 % noise: Fc +69 % with ``coulomb_from="measured"``, −8 % with the model's). The
price is the auxiliary model's own error at the velocity reversals: Fc about 5 % lower than
the least squares' on the noise-free knee record. Excitation: an
:class:`~workbench.online.monitor.InformationMonitor` on the IV's sandwich covariance over
its memory (the noise is in it): M, Fv, K within :data:`IV_EXCITATION_THRESHOLD` of their size
and instruments that span every direction (at rest, at constant speed or moving one way only
the rank goes and the estimator freezes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from ..sim import zoh
from .iv import BlockIv
from .monitor import ExcitationMonitor, InformationMonitor
from .rls import SCHEMES, Rls

__all__ = ["PhysicalEstimate", "OnlinePhysical", "state_variable_filter", "ESTIMATORS"]

#: ``rls``: the equation-error recursive least squares; ``iv``: IDIM-IV, instruments from an auxiliary model.
ESTIMATORS = ("rls", "iv")
#: iv: weight of the data before a detected change after :meth:`OnlinePhysical.restart` (as the sopdt's).
IV_RESTART_KEEP = 0.05
#: iv: the largest relative standard error (worst direction, over the memory) still called excited (as the sopdt's).
IV_EXCITATION_THRESHOLD = 0.3
# iv: blocks in the window before the monitor judges it (the batch-means score of fewer is no covariance).
_MIN_BLOCKS = 20
# iv: a parameter near zero is judged at the size that explains this fraction of the target's rms.
_FLOOR_FRACTION = 0.01

#: Filter order of the state-variable filter (the batch estimator's Butterworth order).
SVF_ORDER = 4
# Filter start-up: samples skipped, in periods of the cutoff (as the batch trims its edges).
_WARMUP_PERIODS = 2.0


def state_variable_filter(cutoff_hz: float, *, dt_s: float, order: int = SVF_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation ``(Φ, Γ)`` of a Butterworth low-pass in derivative coordinates.

    State ``x = [y, y', …, y^(order−1)]`` of ``y = F(s)·v`` with unit DC gain: for an
    input held over each sample, ``x[k+1] = Φ x[k] + Γ v[k]`` exactly.
    """
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < 0.5 / dt_s):
        raise ValueError(f"cutoff_hz must lie in (0, {0.5 / dt_s:g}) Hz (Nyquist), got {cutoff_hz!r}")
    _, a = scipy.signal.butter(order, 2 * math.pi * cutoff_hz, analog=True)
    a = np.asarray(a, dtype=float) / a[0]
    n = order
    am = np.zeros((n, n))
    am[:n - 1, 1:n] = np.eye(n - 1)
    am[n - 1, :] = -a[1:][::-1]
    bm = np.zeros(n)
    bm[n - 1] = a[-1]  # unit DC gain
    return zoh(am, bm, dt_s=dt_s)


@dataclass(frozen=True)
class PhysicalEstimate:
    """The recursive inverse-dynamics estimate at one instant.

    Units follow q and force (m and N: kg, N·s/m, N, N/m, N; rad and N·m: kg·m²,
    N·m·s/rad, N·m, N·m/rad, N·m). ``stiffness`` is NaN when not estimated; all are
    NaN before the first update. ``excited``, ``excitation_level`` from the monitor.
    """

    mass: float
    damping: float
    coulomb: float
    stiffness: float
    offset: float
    excited: bool
    excitation_level: float
    n_updates: int

    def values(self, *, stiffness: bool = True) -> dict[str, float]:
        """``mass``, ``damping``, ``coulomb`` (``stiffness``), ``offset``."""
        out = {"mass": self.mass, "damping": self.damping, "coulomb": self.coulomb}
        if stiffness:
            out["stiffness"] = self.stiffness
        out["offset"] = self.offset
        return out


class OnlinePhysical:
    """Recursive M, Fv, Fc (K) and offset from force and position, one sample per :meth:`update`.

    Parameters
    ----------
    dt_s : float
        Sample period (s).
    cutoff_hz : float, optional
        State-variable filter cutoff (Hz); default fs/20 (50 Hz at 1 kHz), as
        ``workbench identify --model physical`` without a band and the ``emps``
        experiment's batch fit.
    stiffness : bool
        Estimate the spring term K q (False for a free, rigid axis such as the EMPS).
    forgetting : float, optional
        μ/λ of the RLS (default 0.9999; with directional forgetting the memory is about
        n_params/(1 − μ) samples, 40-50 s at 1 kHz: mass and friction of an axis change
        slowly, and a short memory follows the trajectory instead, since the model's
        friction law is only an approximation).
    scheme : str
        RLS scheme (:mod:`workbench.online.rls`).
    input_delay_s : float
        Delay between the force (command) and its effect, rounded to whole samples.
    prior_std : float or array_like
        Prior standard deviation of each parameter around zero, in its own unit.
    velocity_deadband : float
        |q'| at or below this gives sign(q') = 0.
    excitation_window_s, freeze, check_every
        As :class:`~workbench.online.sopdt.OnlineSopdt` (window default: the RLS memory; iv
        judges its own memory, the window does not apply; ``check_every`` is its block).
    process_noise : float or array_like, optional
        Q per sample (``kalman`` only).
    estimator : {"rls", "iv"}
        The equation-error RLS or IDIM-IV (see the module docstring); iv takes
        ``scheme`` "directional" (memory n/(1 − μ)) or "exponential" (1/(1 − λ)).
    coulomb_from : {"model", "measured"}
        iv: the regressor's sign(q') from the auxiliary model (default) or the measured
        velocity (kept for the comparison; biased under noise).
    excitation_threshold : float, optional
        rls: 0.1 (worst relative standard error of the window's fit); iv:
        :data:`IV_EXCITATION_THRESHOLD` (M, Fv, K over the memory).

    Examples
    --------
    The mass of :func:`~workbench.ident.idim.inverse_dynamics`' example, one sample at a time:

    >>> import numpy as np
    >>> from workbench.online import OnlinePhysical
    >>> t = np.arange(0.0, 10.0, 1e-3)
    >>> w1, w2 = 2 * np.pi * 0.5, 2 * np.pi * 1.7
    >>> q = 0.1 * np.sin(w1 * t) + 0.03 * np.sin(w2 * t + 0.4)
    >>> v = 0.1 * w1 * np.cos(w1 * t) + 0.03 * w2 * np.cos(w2 * t + 0.4)
    >>> a = -0.1 * w1**2 * np.sin(w1 * t) - 0.03 * w2**2 * np.sin(w2 * t + 0.4)
    >>> force = 95.0 * a + 200.0 * v + 20.0 * np.sign(v) - 3.0
    >>> est = OnlinePhysical(dt_s=1e-3, stiffness=False)
    >>> for f_k, q_k in zip(force, q):
    ...     _ = est.update(f_k, q_k)
    >>> e = est.estimate()
    >>> {k: round(x) for k, x in e.values(stiffness=False).items()}, e.excited
    ({'mass': 95, 'damping': 201, 'coulomb': 20, 'offset': -3}, True)
    """

    def __init__(self, *, dt_s: float, cutoff_hz: float | None = None, stiffness: bool = True,
                 forgetting: float | None = None, scheme: str = "directional", input_delay_s: float = 0.0,
                 prior_std=1e3, velocity_deadband: float = 0.0, excitation_window_s: float | None = None,
                 excitation_threshold: float | None = None, freeze: bool = True,
                 check_every: int = 20, process_noise=None, estimator: str = "rls", coulomb_from: str = "model"):
        if not (isinstance(dt_s, (int, float, np.floating)) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        self.dt_s = float(dt_s)
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {', '.join(map(repr, ESTIMATORS))}, got {estimator!r}")
        self.estimator = estimator
        if coulomb_from not in ("model", "measured"):
            raise ValueError(f"coulomb_from must be 'model' or 'measured', got {coulomb_from!r}")
        self.coulomb_from = coulomb_from
        fc = 0.05 / self.dt_s if cutoff_hz is None else cutoff_hz
        if isinstance(fc, bool) or not isinstance(fc, (int, float, np.floating)):
            raise ValueError(f"cutoff_hz must be a number, got {cutoff_hz!r}")
        self.cutoff_hz = float(fc)
        self._phi_f, self._gam_f = state_variable_filter(self.cutoff_hz, dt_s=self.dt_s)
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(map(repr, SCHEMES))}, got {scheme!r}")
        self.stiffness = bool(stiffness)
        self.names = ("mass", "damping", "coulomb") + (("stiffness",) if self.stiffness else ()) + ("offset",)
        n = len(self.names)
        if not (isinstance(input_delay_s, (int, float, np.floating)) and math.isfinite(input_delay_s)
                and input_delay_s >= 0):
            raise ValueError(f"input_delay_s must be finite and >= 0, got {input_delay_s!r}")
        self.delay_samples = int(round(input_delay_s / self.dt_s))
        if not (isinstance(velocity_deadband, (int, float, np.floating)) and velocity_deadband >= 0):
            raise ValueError(f"velocity_deadband must be >= 0, got {velocity_deadband!r}")
        self.velocity_deadband = float(velocity_deadband)
        prior = np.broadcast_to(np.asarray(prior_std, dtype=float), (n,))
        if not (np.all(np.isfinite(prior)) and np.all(prior > 0)):
            raise ValueError(f"prior_std must be finite and > 0, got {prior_std!r}")
        opts = {}
        if scheme == "kalman":
            if process_noise is None:
                raise ValueError("scheme 'kalman' needs process_noise")
            if forgetting is not None:
                raise ValueError("forgetting does not apply to scheme 'kalman'")
            opts["process_noise"] = process_noise
            memory = math.inf
        elif scheme == "none":
            if forgetting is not None:
                raise ValueError("forgetting does not apply to scheme 'none'")
            memory = math.inf
        else:
            lam = 0.9999 if forgetting is None else forgetting
            if isinstance(lam, bool) or not (isinstance(lam, (int, float, np.floating)) and 0 < lam < 1):
                raise ValueError(f"forgetting must be a number in (0, 1), got {forgetting!r}")
            opts["forgetting"] = float(lam)
            memory = (n if scheme == "directional" else 1) / (1.0 - float(lam))
        self.forgetting = opts.get("forgetting")
        self.scheme = scheme
        self._rls = Rls(n, scheme=scheme, initial_covariance=prior**2, **opts)
        win = (min(memory, 30.0 / self.dt_s) if excitation_window_s is None else excitation_window_s / self.dt_s)
        self.monitor = ExcitationMonitor(n, window_samples=max(win, 10.0 * (n + 1)),
                                         threshold=0.1 if excitation_threshold is None else excitation_threshold,
                                         check_every=int(check_every),
                                         reference_theta=lambda: self._bank.theta_of(0))
        self.freeze = bool(freeze)
        self._x = np.zeros((SVF_ORDER, 4))  # columns: q, force, sign(q'), 1
        self._v = np.empty(4)
        self._forces = np.zeros(self.delay_samples + 1)
        self._q1 = self._q2 = 0.0
        self._n_seen = 0
        self._warmup = max(3, int(math.ceil(_WARMUP_PERIODS / (self.cutoff_hz * self.dt_s)))) + self.delay_samples
        self._phi2 = np.empty((1, n))
        self._phi = self._phi2[0]
        self._bank = self._rls.bank  # its batched step: the checked update costs more than the update itself
        self.frozen = True
        self.last_error = math.nan
        self._iv = None
        self._iv_threshold = IV_EXCITATION_THRESHOLD if excitation_threshold is None else excitation_threshold
        if estimator == "iv":
            self._setup_iv(memory, prior)

    def _setup_iv(self, memory: float, prior: np.ndarray) -> None:
        """The IV moments, its monitor, the auxiliary model's state (estimator ``iv``)."""
        if self.scheme not in ("directional", "exponential"):
            raise ValueError(f"scheme {self.scheme!r} does not apply to estimator 'iv' (an exponential memory)")
        # z = [ζ-only columns, φ-only columns, shared columns, target]; ζ replaces the measured
        # position by the auxiliary model's simulated one. The Coulomb column is shared (the
        # simulated velocity's sign in both, see the module docstring) unless coulomb_from="measured".
        own = ["mass", "damping"] + (["coulomb"] if self.coulomb_from == "measured" else []) + \
            (["stiffness"] if self.stiffness else [])
        shared = (["coulomb"] if self.coulomb_from == "model" else []) + ["offset"]
        m = len(own)
        col_z = {nm: i for i, nm in enumerate(own)}
        col_p = {nm: m + i for i, nm in enumerate(own)}
        for i, nm in enumerate(shared):
            col_z[nm] = col_p[nm] = 2 * m + i
        width = 2 * m + len(shared) + 1
        self._iv = BlockIv(1, phi_index=[col_p[nm] for nm in self.names], zeta_index=[col_z[nm] for nm in self.names],
                           width=width, memory_samples=max(memory, 10.0 * (len(self.names) + 1)),
                           prior_information=np.diag(1.0 / prior**2), theta0=np.zeros(len(self.names)),
                           block=self.monitor.check_every)
        self.memory_samples = self._iv.memory_samples
        # the filters' states, one column per filtered signal: q, force, sign(q'), 1, and the
        # auxiliary model's q and sign(v); z's entries are taken from them by flat index
        self._x = np.zeros((SVF_ORDER, 6))
        self._v = np.empty(6)
        ncol = 6
        meas = {"mass": 2 * ncol + 0, "damping": ncol + 0, "coulomb": 2, "stiffness": 0, "offset": 3, "target": 1}
        sim = dict(meas, mass=2 * ncol + 4, damping=ncol + 4, coulomb=5, stiffness=4)
        layout = own + own + shared
        self._z_index = np.array([sim[nm] for nm in own] + [meas[nm] for nm in own]
                                 + [sim[nm] for nm in shared] + [meas["target"]])
        self._z_index_ls = np.array([meas[nm] for nm in layout] + [meas["target"]])  # before the model runs
        self._z_take = self._z_index_ls
        self._phi_take = self._z_index_ls[self._iv.phi_index]
        # on the dynamics (M, Fv, K) relative to their size, and instruments spanning every direction:
        # at rest, at constant speed, or moving one way only (sign(q') and the constant collinear),
        # the rank goes and the estimator freezes; Fc and the offset are not required to be known
        # to the threshold (under 20 % position noise the knee's Fc is known to 30 % only after ~20 s)
        self._dyn = [self.names.index(nm) for nm in ("mass", "damping", "stiffness") if nm in self.names]
        self.monitor = InformationMonitor(combinations=np.eye(len(self.names))[self._dyn],
                                          scale_combinations=np.eye(len(self.names))[self._dyn],
                                          reference_theta=np.zeros(len(self.names)),
                                          threshold=self._iv_threshold, check_every=self._iv.block,
                                          window_samples=self._iv.memory_samples)
        self._aux = None  # (M, Fv, Fc, K, offset) of the auxiliary model; None until it is started
        self._qs = self._vs = self._qs1 = self._qs2 = 0.0
        self._gate = False
        self._theta_list = [0.0] * len(self.names)

    def _start_aux(self, theta: np.ndarray) -> bool:
        """Start (or update) the auxiliary model from ``theta`` if it is a physical model; True if it was used.

        Fc is capped at half the window's force rms: an auxiliary model that sticks through
        a record in which the axis moves gives no instruments, and then no estimate that
        could mend it (a noisy least-squares start can give a Fc that large). The first
        one has no Coulomb friction at all, for the same reason.
        """
        vals = dict(zip(self.names, (float(v) for v in theta)))
        if not (all(map(math.isfinite, vals.values())) and vals["mass"] > 0):
            return False
        iv = self._iv
        cap = 0.5 * math.sqrt(iv.window[0, -1, -1] / iv.window_weight) if iv.window_weight > 0 else 0.0
        fc = 0.0 if self._aux is None else min(max(vals["coulomb"], 0.0), cap)
        aux = (vals["mass"], max(vals["damping"], 0.0), fc, max(vals.get("stiffness", 0.0), 0.0), vals["offset"])
        if self._aux is None:
            # from the filtered (not the raw) position and velocity: the noise of one sample would
            # otherwise stay in the simulation's start-up transient
            x = self._x
            self._qs = self._qs1 = self._qs2 = float(x[0, 0])
            self._vs = float(x[1, 0])
            x[:, 4:] = 0.0
            x[0, 4] = self._qs
            self._z_take = self._z_index
            self._phi_take = self._z_index[self._iv.phi_index]
            # the least-squares start-up data are not instrumental: drop them, and judge the
            # excitation afresh on the instruments' data
            iv.clear()
            self.monitor._set(math.inf)
        self._aux = aux
        return True

    def _update_iv(self, force: float, q: float) -> float:
        k, d, f_delayed, sgn = self._delay_and_sign(force, q)
        dt2, band = 2.0 * self.dt_s, self.velocity_deadband
        # the auxiliary model's position and its velocity's sign, by the same central difference
        qs = self._qs
        v_hat = (qs - self._qs2) / dt2
        sgn_s = 0.0 if abs(v_hat) <= band else math.copysign(1.0, v_hat)
        self._qs2, self._qs1 = self._qs1, qs
        v = self._v
        v[0], v[1], v[2], v[3], v[4], v[5] = q, f_delayed, sgn, 1.0, qs, sgn_s
        x = self._start_filters(k, d)
        err = math.nan
        if k >= self._warmup:
            iv = self._iv
            flat = x.ravel()
            np.take(flat, self._z_take, out=iv.row()[0])
            phi = flat[self._phi_take].tolist()
            th = self._theta_list
            err = float(x[0, 1]) - sum(a * b for a, b in zip(th, phi))
            if iv.push():
                self._fold_iv()
                qs = v[4] = self._qs  # the auxiliary model may have just started (on the filtered position)
            self.frozen = not self._gate
        # advance the filters over [k, k+1) with this sample's inputs held, and the auxiliary model
        np.matmul(self._phi_f, x, out=x)
        x += np.multiply.outer(self._gam_f, v)
        if self._aux is not None:
            # M v' + Fv v + Fc sign(v) + K q + offset = f, implicit in v (stable for M > 0, Fv, K >= 0),
            # the Coulomb force set-valued: it sticks while the other forces stay within ±Fc
            mass, fv, fc, k_s, off = self._aux
            h = self.dt_s
            den = mass + h * fv
            v_free = (mass * self._vs + h * (f_delayed - k_s * qs - off)) / den
            imp = h * fc / den
            vs = v_free - imp if v_free > imp else (v_free + imp if v_free < -imp else 0.0)
            self._vs = vs
            self._qs = qs + h * vs
        self.last_error = err
        return err

    def _fold_iv(self) -> None:
        iv = self._iv
        iv.fold(update=self._gate)
        if iv.window_weight >= _MIN_BLOCKS * iv.block:
            w = iv.window[0]
            p, t, o = iv.phi_index, iv.width - 1, iv.phi_index[-1]  # o: the constant (offset) column
            # the yardstick: the window's own fit over the memory (the frozen estimate would keep a
            # parameter that was near zero at the start judged at its floor, and the estimator frozen);
            # the floor from the force's and the regressors' variation about their means (a constant
            # force explained by the offset would otherwise make a noise-only position look informative)
            theta = iv.window_theta[0]
            cols = np.r_[p, t]
            var = np.clip(np.diag(w)[cols] / w[o, o] - (w[cols, o] / w[o, o]) ** 2, 0.0, None)
            floor = _FLOOR_FRACTION * np.sqrt(var[-1] / np.where(var[:-1] > 0, var[:-1], np.inf))
            self.monitor.reference_theta = np.maximum(np.abs(theta), floor)
            self.monitor.assess(iv.covariance(0, window=True), iv.residual_mean_square(0, window=True),
                                spans=iv.instrument_rank_ok(0))
        if self._aux is None:
            # start the auxiliary model from the window's least squares once the data determine its
            # dynamics (the instruments need only be noise-free, not exact)
            if self.monitor.excited:
                self._start_aux(iv.window_theta[0])
        elif iv.window_weight > 0:
            # the auxiliary model follows the estimate block by block, or the window's fit while frozen
            # (else a poor first model would keep the monitor from ever seeing the information)
            self._start_aux(iv.theta[0] if self._gate and iv.n_updates else iv.window_theta[0])
        self._theta_list = iv.theta[0].tolist()
        self._gate = not (self.freeze and not self.monitor.excited)

    def _delay_and_sign(self, force: float, q: float) -> tuple[int, int, float, float]:
        """This sample's index k, the delay d (samples), force[k − d] and the measured velocity's sign.

        The velocity is the central difference ``(q[k] − q[k−2])/(2 dt)``, zero inside the dead band.
        """
        k = self._n_seen
        d = self.delay_samples
        self._forces[k % (d + 1)] = force
        f_delayed = self._forces[(k - d) % (d + 1)] if k >= d else 0.0
        if k == 0:
            self._q1 = self._q2 = q
        v_hat = (q - self._q2) / (2.0 * self.dt_s)
        sgn = 0.0 if abs(v_hat) <= self.velocity_deadband else math.copysign(1.0, v_hat)
        self._q2, self._q1 = self._q1, q
        return k, d, f_delayed, sgn

    def _start_filters(self, k: int, d: int) -> np.ndarray:
        """The filters' state, started in steady state on this sample's columns at k = 0 and k = d (no start-up step)."""
        x = self._x
        if k == 0 or k == d:
            x[:] = 0.0
            x[0] = self._v
        self._n_seen = k + 1
        return x

    def update(self, force: float, q: float) -> float:
        """One sample; returns the a-priori error of the (filtered) force, or NaN during start-up."""
        force, q = float(force), float(q)
        if not (math.isfinite(force) and math.isfinite(q)):
            raise ValueError(f"non-finite sample (force = {force}, q = {q})")
        if self._iv is not None:
            return self._update_iv(force, q)
        k, d, f_delayed, sgn = self._delay_and_sign(force, q)
        v = self._v
        v[0], v[1], v[2], v[3] = q, f_delayed, sgn, 1.0
        x = self._start_filters(k, d)
        err = math.nan
        if k >= self._warmup:
            phi = self._phi
            phi[0], phi[1], phi[2] = x[2, 0], x[1, 0], x[0, 2]
            if self.stiffness:
                phi[3] = x[0, 0]
            phi[-1] = x[0, 3]
            target = float(x[0, 1])
            frozen = self.freeze and not self.monitor.excited
            err = float(self._bank.step(self._phi2, target, freeze=frozen)[0])  # phi2 is a (1, n) view of phi
            self.frozen = frozen
            self.monitor.update(phi, target)
        # advance the filters over [k, k+1) with this sample's inputs held
        np.matmul(self._phi_f, x, out=x)
        x += np.multiply.outer(self._gam_f, v)
        self.last_error = err
        return err

    def restart(self, covariance=None) -> None:
        """Covariance back to the prior (θ kept), e.g. after a detected change.

        iv: the data before the change keep the weight :data:`IV_RESTART_KEEP` (``covariance``
        does not apply).
        """
        if self._iv is not None:
            if covariance is not None:
                raise ValueError("covariance does not apply to estimator 'iv'")
            self._iv.restart(IV_RESTART_KEEP)
            return
        self._rls.restart(covariance)

    @property
    def n_updates(self) -> int:
        return self._iv.n_updates if self._iv is not None else self._rls.n_updates

    def estimate(self) -> PhysicalEstimate:
        """The current estimate (NaN before the first update)."""
        if not self.n_updates:
            th = np.full(len(self.names), math.nan)
        else:
            th = self._iv.theta[0] if self._iv is not None else self._rls.theta
        vals = dict(zip(self.names, (float(v) for v in th)))
        return PhysicalEstimate(mass=vals["mass"], damping=vals["damping"], coulomb=vals["coulomb"],
                                stiffness=vals.get("stiffness", math.nan), offset=vals["offset"],
                                excited=self.monitor.excited, excitation_level=self.monitor.level,
                                n_updates=self.n_updates)
