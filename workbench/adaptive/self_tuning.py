"""Indirect adaptation: the self-tuning LQG re-solves the report's design from online estimates.

Every sample the online SOPDT estimator (:mod:`workbench.online`) is fed the current
command and the LVDT. The knee's operating motion, one 4 Hz sine, excites only two of
the five parameters of the estimator's regression, so a small multisine probe
(``probe_rms_a``, 2-40 Hz, 0.1 A rms by default: about a tenth of the motion) is added
to the command: the price of learning, visible in the tracking error. every ``check_every_s`` the controller compares the estimate with
the model its design was made for and re-solves the LQG (same weights) only if

* the estimator says the data excite the parameters, and
* b0 or a0 moved by more than ``hysteresis`` (relative) from the design's, for
  ``confirm_checks`` consecutive checks (so noise does not retune it),
* and the estimate is physical (stable, positive gain, a delay >= 0).

Each design is ``lqg_kf``'s (:mod:`workbench.control.lqg_kf`: the report's LQR, the exact
discrete Kalman filter on the LVDT's real noise, the delay predictor), so against the fixed
``lqg_kf`` the comparison isolates the retuning. The physical model for the design follows from the SOPDT with the *input gain known*
(the drive's torque constant does not change when the spring or the load does) and the
output gain c of the design parameters: J = gain·c/b0, d = a1·J, k = a0·J; the
estimated delay replaces the design's in the predictor. A spring
change also changes c, which this mapping cannot see; it only scales the state the
LQR weights, so the design is still the right one for the current→LVDT dynamics up to
that weighting (documented rather than hidden). The controller state (estimate, delay
buffer, prefiltered reference) carries over to the new design, so a retune is bumpless.

**Batched.** :class:`SelfTuningLqg` (what ``workbench.controllers``' ``self_tuning_lqg``
builds) steps all N scenarios at once: the N designs as one
:class:`~workbench.control.lqg_kf.BatchedKalmanLqg` (per-scenario matrices, per-scenario
delays in a padded buffer; a retune replaces one scenario's slice) and the N default
estimators as one :class:`~workbench.online.sopdt.BatchedOnlineSopdt` (one compiled call a
sample, its per-block work vectorised). Only the checks loop over the scenarios, every
``check_every_s``. :class:`SelfTuningLqgPerScenario` is the reference it is tested equal to
(a controller and an estimator object per scenario, a Python loop over them every sample):
the same commands, retunes and θ history to rounding
(``tests/adaptive/test_self_tuning_batched.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..control.lqg_kf import BatchedKalmanLqg, KalmanLqgController, kalman_design, lqg_kf
from ..params import DT_S, KneeParams, ReducedParams, Sopdt, reduce
from ..signals import multisine

__all__ = ["SelfTuningLqg", "SelfTuningLqgPerScenario"]


def _estimator_options(design_p: KneeParams, dt_s: float) -> dict:
    # the probe makes a relative standard error of ~0.1 on the knee: accept up to 0.15
    return dict(dt_s=dt_s, delay_range_s=(0.0, 0.02), nominal=reduce(design_p).sopdt(), excitation_threshold=0.15)


def _default_estimator(design_p: KneeParams, dt_s: float):
    from ..online.sopdt import OnlineSopdt

    return OnlineSopdt(**_estimator_options(design_p, dt_s))


def _default_read(est) -> tuple[Sopdt | None, bool]:
    e = est.estimate()
    return (e.sopdt() if e.valid else None), bool(e.excited)


class _SelfTuningSettings:
    """Settings, probe and design of both self-tuning LQGs (parameters: :class:`SelfTuningLqgPerScenario`)."""

    def __init__(self, design_p: KneeParams, *, dt_s: float = DT_S, check_every_s: float = 0.5,
                 hysteresis: float = 0.05, confirm_checks: int = 2, warmup_s: float = 1.0,
                 probe_rms_a: float = 0.1, probe_band_hz=(2.0, 40.0), seed: int = 0,
                 estimator_factory: Callable[[], object] | None = None,
                 read: Callable[[object], tuple[Sopdt | None, bool]] | None = None, record: bool = False):
        self.p = design_p
        self.dt_s = float(dt_s)
        self.check_n = max(int(round(check_every_s / dt_s)), 1)
        self.warmup_n = int(round(warmup_s / dt_s))
        self.hysteresis, self.confirm = float(hysteresis), int(confirm_checks)
        self.custom_estimator = estimator_factory is not None or read is not None
        self.factory = estimator_factory or (lambda: _default_estimator(design_p, self.dt_s))
        self.read = read or _default_read
        self.record = record
        # a single 4 Hz sine determines only a gain and a phase, not the five parameters of
        # the SOPDT regression: a small multisine probe on the command keeps them excited
        self.probe = (multisine(fs_hz=1 / dt_s, period_s=2.0, band_hz=probe_band_hz, rms=probe_rms_a, seed=seed).u
                      if probe_rms_a > 0 else np.zeros(1))

    def _controller(self, red: ReducedParams) -> KalmanLqgController:
        # the observer of the fixed baseline lqg_kf (the LVDT's noise from the design
        # parameters), on the re-identified model and delay
        return lqg_kf(self.p, dt_s=self.dt_s, reduced=red)

    def _retune_model(self, i: int, est: Sopdt | None, excited: bool) -> ReducedParams | None:
        """The model scenario ``i`` is to be redesigned on now, or None (counts the confirmations)."""
        # a negative delay is as unphysical as a negative gain (the SOPDT's fractional delay
        # can come out below zero when the true one is short): not a model to design on
        if est is None or not excited or not (est.a0 > 0 and est.a1 > 0 and est.b0 > 0 and est.delay_s >= 0):
            self.pending[i] = 0
            return None
        cur = self.models[i].sopdt()
        moved = max(abs(est.a0 / cur.a0 - 1), abs(est.b0 / cur.b0 - 1)) > self.hysteresis
        self.pending[i] = self.pending[i] + 1 if moved else 0
        if self.pending[i] < self.confirm:
            return None
        j = self.p.torque_per_amp_nm * self.p.output_gain_m_per_rad / est.b0
        return ReducedParams(inertia_kgm2=j, damping_nms_per_rad=est.a1 * j, stiffness_nm_per_rad=est.a0 * j,
                             output_gain_m_per_rad=self.p.output_gain_m_per_rad,
                             torque_per_amp_nm=self.p.torque_per_amp_nm, delay_s=est.delay_s)

    def history(self) -> np.ndarray:
        return np.array(self.theta_history)


class SelfTuningLqgPerScenario(_SelfTuningSettings):
    """Self-tuning LQG, one controller and one estimator per scenario (the reference). Output: current command (A).

    ``estimator_factory()`` makes one online estimator with ``update(u, y)``, and
    ``read(estimator)`` returns ``(Sopdt | None, excited: bool)``.

    Parameters
    ----------
    design_p : KneeParams
        The design parameters (the first design, the torque constant, the noise).
    dt_s : float, optional
        Sample period (s).
    check_every_s : float, optional
        Seconds between checks of the estimate.
    hysteresis : float, optional
        Relative change of b0 or a0 that calls for a retune.
    confirm_checks : int, optional
        Consecutive checks the change must persist.
    warmup_s : float, optional
        No retune before this time (s).
    probe_rms_a : float, optional
        RMS (A) of the multisine probe added to the command.
    probe_band_hz : tuple of float, optional
        The probe's band (Hz).
    seed : int, optional
        The probe's phases.
    estimator_factory : callable or None, optional
        Makes one online estimator; :class:`~workbench.online.sopdt.OnlineSopdt` by default.
    read : callable or None, optional
        ``read(estimator) -> (Sopdt | None, excited)``.
    record : bool, optional
        Keep the history of θ (``theta_history``).
    """

    def reset(self, n_scenarios: int) -> None:
        self.n = n_scenarios
        red = reduce(self.p)
        self.models = [red] * n_scenarios
        self.ctrls = [self._controller(red) for _ in range(n_scenarios)]
        for c in self.ctrls:
            c.reset(1)
        self.ests = [self.factory() for _ in range(n_scenarios)]
        self.pending = np.zeros(n_scenarios, dtype=int)
        self.retunes: list[tuple[float, int, Sopdt]] = []
        self.k = 0
        self.theta = np.array([[m.sopdt().a0, m.sopdt().b0] for m in self.models])
        self.theta_history = []

    def _maybe_retune(self, i: int) -> None:
        est, excited = self.read(self.ests[i])
        red = self._retune_model(i, est, excited)
        if red is None:
            return
        new = self._controller(red)
        new.reset(1)
        old = self.ctrls[i]
        new.x_hat, new.r_f = old.x_hat.copy(), np.array(old.r_f, copy=True)
        # carry the applied-torque history over; a longer predicted delay reads zeros before it
        k = min(old.buf.shape[1], new.buf.shape[1])
        new.buf[:, -k:] = old.buf[:, -k:]
        self.ctrls[i], self.models[i] = new, red
        self.pending[i] = 0
        self.retunes.append((self.k * self.dt_s, i, est))
        self.theta[i] = [red.sopdt().a0, red.sopdt().b0]

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        u = np.empty(self.n)
        probe = self.probe[self.k % self.probe.size]
        for i in range(self.n):
            u[i] = self.ctrls[i].step(r[i:i + 1], y[i:i + 1])[0] + probe
            self.ests[i].update(u[i], float(y[i, 0]))
        self.k += 1
        if self.k >= self.warmup_n and self.k % self.check_n == 0:
            for i in range(self.n):
                self._maybe_retune(i)
        if self.record:
            self.theta_history.append(self.theta.copy())
        return u


class SelfTuningLqg(_SelfTuningSettings):
    """Self-tuning LQG over N scenarios in one step (module docstring, "Batched"). Output: current command (A).

    The parameters are :class:`SelfTuningLqgPerScenario`'s, and so are the results
    (``models``, ``retunes``, ``theta``, ``theta_history``, ``pending``). The default
    estimator is batched; a custom ``estimator_factory`` or ``read`` works on estimator
    objects of the caller's, so those are made and updated one per scenario (a Python
    loop a sample, as in the reference) while the controllers stay batched. ``ctrl`` is
    the :class:`~workbench.control.lqg_kf.BatchedKalmanLqg`; ``ctrls`` gives each
    scenario's controller as a :class:`~workbench.control.lqg_kf.KalmanLqgController`
    (a copy, for inspection); ``estimator`` the
    :class:`~workbench.online.sopdt.BatchedOnlineSopdt` (None with a custom estimator).

    Parameters
    ----------
    design_p : KneeParams
        As :class:`SelfTuningLqgPerScenario`; so are the keyword options.
    """

    def reset(self, n_scenarios: int) -> None:
        from ..online.sopdt import BatchedOnlineSopdt

        self.n = n_scenarios
        red = reduce(self.p)
        self.models = [red] * n_scenarios
        kd = kalman_design(self.p, dt_s=self.dt_s, reduced=red)
        self.ctrl = BatchedKalmanLqg([kd] * n_scenarios, torque_per_amp_nm=self.p.torque_per_amp_nm,
                                     torque_limit_nm=self.p.torque_limit_nm)
        if self.custom_estimator:
            self.ests = [self.factory() for _ in range(n_scenarios)]
            self.estimator = None
        else:
            self.ests = None
            self.estimator = BatchedOnlineSopdt(n_scenarios, **_estimator_options(self.p, self.dt_s))
        self.pending = np.zeros(n_scenarios, dtype=int)
        self.retunes: list[tuple[float, int, Sopdt]] = []
        self.k = 0
        self.theta = np.array([[m.sopdt().a0, m.sopdt().b0] for m in self.models])
        self.theta_history = []

    @property
    def ctrls(self) -> list[KalmanLqgController]:
        """Each scenario's controller with a copy of its state (not the ones that run)."""
        return [self.ctrl.scenario(i) for i in range(self.n)]

    def _check(self) -> None:
        """Every check: read each scenario's estimate and retune the scenarios whose model moved (confirmed)."""
        if self.estimator is not None:
            excited = self.estimator.excited
            for i in range(self.n):
                if not excited[i]:  # read would say so: no estimate to compute
                    self.pending[i] = 0
                    continue
                e = self.estimator.estimate(i)
                self._maybe_retune(i, e.sopdt() if e.valid else None, bool(e.excited))
        else:
            for i in range(self.n):
                self._maybe_retune(i, *self.read(self.ests[i]))

    def _maybe_retune(self, i: int, est: Sopdt | None, excited: bool) -> None:
        # the per-scenario class's decision; the new design replaces scenario i's slice
        red = self._retune_model(i, est, excited)
        if red is None:
            return
        # bumpless: the state estimate, the filtered reference and the torques in flight carry over
        self.ctrl.replace(i, kalman_design(self.p, dt_s=self.dt_s, reduced=red))
        self.models[i] = red
        self.pending[i] = 0
        self.retunes.append((self.k * self.dt_s, i, est))
        self.theta[i] = [red.sopdt().a0, red.sopdt().b0]

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        probe = self.probe[self.k % self.probe.size]
        u = self.ctrl.step(r, y) + probe
        y_lvdt = np.asarray(y, dtype=float)[:, 0]
        if self.estimator is not None:
            self.estimator.update(u, y_lvdt)
        else:
            for i in range(self.n):
                self.ests[i].update(u[i], float(y_lvdt[i]))
        self.k += 1
        if self.k >= self.warmup_n and self.k % self.check_n == 0:
            self._check()
        if self.record:
            self.theta_history.append(self.theta.copy())
        return u
