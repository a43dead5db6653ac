"""Where a fixed controller stops working: tracking metrics and border search on the nonlinear knee.

A *border* is the largest change of one plant parameter (Coulomb friction, viscous
friction, both, stiffness, delay) for which the loop, with its controller fixed, is
still stable and still tracks. It is found by bisection on the nonlinear simulation,
all parameters of one search run side by side in one batched simulation per step.

Criteria (per scenario, on the last ``window_s`` of the run, the reference a sine):

* **stable** (:func:`loop_stable`, judged on the second half of the *run*, not on the
  window): finite, |LVDT| below 10× the reference amplitude, the torque at its limit
  less than half the time, and no sustained growth of the LVDT's deviation from the
  reference's periodic steady state (its RMS over four successive windows rising in
  each, by more than 1.5× in all, to more than the reference's RMS); a transient that
  settles or a change of level (an adaptive controller retuning) is not instability;
* **tracks**: the motion is there, RMS(y)/RMS(r) between 0.5 and 2, and the RMS
  tracking error is at most ``tolerance`` × the controller's own nominal RMS error
  (default 1.5: each controller is judged against what it does on the nominal plant,
  so a PID with a large nominal phase lag is not failed by definition; the amplitude
  condition stops "no motion at all" from passing as a small error).

Engines: the searches (and :func:`simulate_loop`) run on the compiled kernel
(:mod:`workbench.kernel`) when it runs the controller, else on the numpy path
(:func:`workbench.sim.simulate`, the reference); ``engine="numpy"`` forces the reference,
``engine="kernel"`` refuses a controller the kernel does not run. The two agree to rounding
(``tests/control/test_robustness.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..params import DT_S, KneeParams
from ..sim import Controller, SimResult, knee_plant, simulate

__all__ = ["TrackingMetrics", "tracking_metrics", "loop_stable", "reference_period", "VARIATIONS", "vary", "Border",
           "find_borders", "sine_reference", "ENGINES", "use_kernel", "simulate_loop", "kernel_threads"]

#: ``engine=`` of the searches and :func:`simulate_loop`: the compiled loop or the numpy reference path.
ENGINES = ("kernel", "numpy")


def use_kernel(engine: str | None, controller, *, n_outputs: int = 2) -> bool:
    """Whether ``controller`` runs on the kernel: ``engine`` None (the kernel when it runs the
    controller), ``"kernel"`` (a ValueError saying why if it cannot) or ``"numpy"``."""
    if engine is not None and engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")
    if engine == "numpy":
        return False
    from .. import kernel

    why = kernel.unsupported_reason(controller, n_outputs=n_outputs)
    if why is None and not kernel.available():
        why = "numba does not import"
    if why is not None and engine == "kernel":
        raise ValueError(f"the kernel cannot run this controller: {why}")
    return why is None


def simulate_loop(plant, controller: Controller, reference, *, engine: str | None = None, **options) -> SimResult:
    """:func:`workbench.sim.simulate` (same ``options``), on the kernel when it runs ``controller``.

    Unlike ``simulate``, the kernel reads the controller and does not step it: use a fresh one
    per call (as the experiments do) and do not read its state afterwards.
    """
    if use_kernel(engine, controller, n_outputs=plant.n_outputs):
        from ..kernel import simulate_compiled

        options.setdefault("threads", kernel_threads(plant.n_scenarios))
        return simulate_compiled(plant, controller, reference, **options)
    return simulate(plant, controller, reference, **options)


def kernel_threads(n_scenarios: int) -> int | None:
    """Threads for a kernel run of ``n_scenarios``: one when they fit in one group of
    :data:`workbench.kernel.LANES` (the kernel's ``prange`` runs over such groups, so a second
    thread has nothing to do and only costs its wake-up: 20 ms per noise block measured on a
    loaded two-core machine, against 0.1 ms of work for one scenario-second), else numba's default."""
    from ..kernel import LANES

    return 1 if n_scenarios <= LANES else None


def sine_reference(*, duration_s: float, dt_s: float = DT_S, amplitude_m: float = 1e-3,
                   frequency_hz: float = 4.0) -> np.ndarray:
    """The report's test motion: a 1 mm, 4 Hz sine of the spring length."""
    t = np.arange(int(round(duration_s / dt_s))) * dt_s
    return amplitude_m * np.sin(2 * np.pi * frequency_hz * t)


@dataclass(frozen=True)
class TrackingMetrics:
    """Per-scenario arrays (N,): ``rms_error_m``, ``amplitude_ratio`` (RMS(y)/RMS(r)),
    ``peak_torque_nm``, ``torque_rate_rms_nm_per_s``, ``saturated_fraction``, ``stable``."""

    rms_error_m: np.ndarray
    amplitude_ratio: np.ndarray
    peak_torque_nm: np.ndarray
    torque_rate_rms_nm_per_s: np.ndarray
    saturated_fraction: np.ndarray
    stable: np.ndarray


def reference_period(r: np.ndarray, *, rtol: float = 1e-9) -> int:
    """Samples after which the reference ``r`` (T,) repeats over its second half.

    1 for a constant reference, 0 if it is not periodic (to ``rtol`` of its amplitude)
    within a quarter of its length.
    """
    r = np.asarray(r, dtype=float)
    n = r.shape[0]
    tail = r[n // 2:]
    tol = rtol * max(float(np.max(np.abs(r))) if n else 0.0, 1e-300)
    if tail.size < 2 or np.max(np.abs(tail - tail[0])) <= tol:
        return 1
    # every shift's squared difference d(p) = Σ (r[h+j] − r[h+j−p])² at once, from the energies and one
    # FFT cross-correlation (a spectral peak alone misses a period the tail does not hold a whole
    # number of times: 2000 samples of a 400-sample sine); the shifts near zero are then checked
    # sample by sample, the shortest first (numpy's FFT: scipy.signal stays out of a kernel sweep)
    h, m = n // 2, tail.size
    r = r - float(tail.mean())  # d(p) is the same for r + c; centred, the FFT's rounding is relative to the ripple
    tail = r[h:]
    size = 1 << int(n + m).bit_length()
    cross = np.fft.irfft(np.fft.rfft(r, size) * np.conj(np.fft.rfft(tail, size)), size)
    ps = np.arange(1, n // 4 + 1)
    energy = np.concatenate(([0.0], np.cumsum(r * r)))
    seg = energy[h - ps + m] - energy[h - ps]
    e_tail = float(energy[n] - energy[h])
    d = e_tail + seg - 2.0 * cross[h - ps]
    near = ps[d <= m * tol * tol + 1e-9 * (e_tail + seg)]  # the FFT's rounding, relative to the energies
    for p in near[:32]:
        if np.max(np.abs(tail - r[h - p:n - p])) <= tol:
            return int(p)
    return 0


def _shared(r: np.ndarray) -> bool:
    """All scenarios run on the same reference (a broadcast row, or equal rows)."""
    return r.shape[0] <= 1 or r.strides[0] == 0 or bool(np.all(r == r[:1]))


def deviation_rms(res: SimResult, *, windows: int = 4) -> np.ndarray | None:
    """RMS (N, windows) of the true LVDT's deviation from the reference's periodic steady
    state, ``y(t) − y(t − P)`` (P from :func:`reference_period`; y itself if the reference
    is not periodic), over ``windows`` successive windows ending the run and together
    covering its second half (None if a window would be shorter than 4 samples)."""
    y = res.output("lvdt", measured=False)
    n, t_len = y.shape
    out = np.empty((n, windows))
    # one period for a reference shared by all scenarios (a sweep's, a border search's), else one each
    for rows in ([np.arange(n)] if _shared(res.r) else [np.array([i]) for i in range(n)]):
        p = reference_period(res.r[rows[0]])
        w = (t_len - max(t_len // 2, p)) // windows
        if w < 4:
            return None
        edges = t_len - w * np.arange(windows, -1, -1)
        for i in range(windows):  # window by window: no full-length temporaries
            z = y[rows, edges[i]:edges[i + 1]]
            d = z - y[rows, edges[i] - p:edges[i + 1] - p] if p else z
            with np.errstate(invalid="ignore", over="ignore"):
                out[rows, i] = np.sqrt(np.mean(d * d, axis=1))
    return out


def loop_stable(res: SimResult, *, windows: int = 4, growth: float = 1.5, visible: float = 1.0,
                blowup: float = 10.0, pinned: float = 0.5) -> np.ndarray:
    """Per scenario (N,): the loop stayed stable, judged on the second half of the run.

    The one stability criterion of the workbench (the sweeps' ``stable``, the border
    searches, the tracking metrics). Unstable is any of:

    * a non-finite output or torque anywhere in the run;
    * blown up: |LVDT| above ``blowup`` × the reference's amplitude in the second half;
    * pinned: the torque at its limit more than ``pinned`` of the second half;
    * sustained growth of the LVDT's deviation from the reference's periodic steady
      state (:func:`deviation_rms`, the second half cut into ``windows`` windows): its
      RMS rises from every window to the next, by more than ``growth`` × from the first
      to the last, and ends above ``visible`` × the reference's RMS.

    Why the deviation and not the envelope of y: in a stable loop it decays to the noise
    floor whatever the forced motion, while an unstable mode grows in it exponentially;
    in max |y| the forced 1 mm sine masks a slowly growing mode and beats with it. A
    settling transient falls; a change of level (an adaptive controller retuning, the
    motion arriving after a long delay) rises once and stops; noise and stick-slip bursts
    stay a small fraction of the motion (µm against the millimetres of a growing mode):
    none of these is instability.

    Parameters
    ----------
    res : SimResult
        A batched run with its reference.
    windows : int, optional
        Windows the second half is cut into for the growth test.
    growth : float, optional
        Growth factor of the deviation RMS, first to last window, that counts as unstable.
    visible : float, optional
        The last window's deviation RMS must exceed ``visible`` × the reference's RMS.
    blowup : float, optional
        |LVDT| above ``blowup`` × the reference's amplitude is unstable.
    pinned : float, optional
        Fraction of the second half at the torque limit that counts as unstable.

    Returns
    -------
    numpy.ndarray
        Boolean (N,).

    Examples
    --------
    The SIMC PID on the nominal knee and on a knee with 40 ms more delay:

    >>> import dataclasses
    >>> from workbench.params import retuned_build
    >>> from workbench.sim import knee_plant, simulate
    >>> from workbench.controllers import make_controller
    >>> from workbench.control import loop_stable
    >>> from workbench.control.robustness import sine_reference
    >>> p = retuned_build()
    >>> plants = knee_plant([p, dataclasses.replace(p, delay_s=p.delay_s + 0.04)])
    >>> res = simulate(plants, make_controller("pid", p), sine_reference(duration_s=2.0), seed=0)
    >>> loop_stable(res).tolist()
    [True, False]
    """
    n, t_len = res.r.shape
    start = t_len // 2
    lvdt = res.output("lvdt", measured=False)
    finite = np.all(np.isfinite(res.y_true), axis=(1, 2)) & np.all(np.isfinite(res.torque_nm), axis=1)
    ref = res.r[:1] if _shared(res.r) else res.r  # no (N, T) temporaries for a shared reference
    amp = np.broadcast_to(np.max(np.abs(ref), axis=1), (n,))
    r_rms = np.broadcast_to(np.sqrt(np.mean(ref[:, start:] ** 2, axis=1)), (n,))
    with np.errstate(invalid="ignore", over="ignore"):
        blown = (amp > 0) & ~(np.max(np.abs(lvdt[:, start:]), axis=1) <= blowup * amp)
        at_limit = np.mean(res.saturated[:, start:], axis=1) > pinned
        rms = deviation_rms(res, windows=windows)
        grows = np.zeros(n, dtype=bool) if rms is None else (
            np.all(rms[:, 1:] > rms[:, :-1], axis=1) & (rms[:, -1] > growth * rms[:, 0]) & (rms[:, -1] > visible * r_rms))
    return finite & ~blown & ~at_limit & ~grows


def tracking_metrics(res: SimResult, *, window_s: float = 1.0, dt_s: float = DT_S) -> TrackingMetrics:
    """Metrics over the last ``window_s`` of a run (the LVDT against the reference);
    ``stable`` from :func:`loop_stable` (the second half of the run).

    Parameters
    ----------
    res : SimResult
        A batched run with its reference.
    window_s : float, optional
        The final window the metrics are taken over (s).
    dt_s : float, optional
        Sample period (s).

    Returns
    -------
    TrackingMetrics

    Examples
    --------
    >>> from workbench.params import retuned_build
    >>> from workbench.sim import knee_plant, simulate
    >>> from workbench.controllers import make_controller
    >>> from workbench.control import tracking_metrics
    >>> from workbench.control.robustness import sine_reference
    >>> p = retuned_build()
    >>> res = simulate(knee_plant(p), make_controller("lqg", p), sine_reference(duration_s=2.0), seed=0)
    >>> m = tracking_metrics(res)
    >>> round(float(m.rms_error_m[0]) * 1e3, 2), round(float(m.amplitude_ratio[0]), 2), bool(m.stable[0])
    (0.31, 0.96, True)
    """
    n = max(int(round(window_s / dt_s)), 4)
    y = res.output("lvdt", measured=False)[:, -n:]
    r = res.r[:, -n:]
    tau = res.torque_nm[:, -n:]
    e = y - r
    sat = np.mean(res.saturated[:, -n:], axis=1)
    return TrackingMetrics(
        rms_error_m=np.sqrt(np.mean(e**2, axis=1)),
        amplitude_ratio=np.sqrt(np.mean(y**2, axis=1)) / np.maximum(np.sqrt(np.mean(r**2, axis=1)), 1e-300),
        peak_torque_nm=np.max(np.abs(res.torque_nm), axis=1),
        torque_rate_rms_nm_per_s=np.sqrt(np.mean((np.diff(tau, axis=1) / dt_s) ** 2, axis=1)),
        saturated_fraction=sat,
        stable=loop_stable(res),
    )


def _scale_coulomb(p: KneeParams, f: float) -> KneeParams:
    return dataclasses.replace(p, coulomb_nm=p.coulomb_nm * (1 + f), stiction_nm=p.stiction_nm * (1 + f))


def _scale_viscous(p: KneeParams, f: float) -> KneeParams:
    return dataclasses.replace(p, motor_viscous_nms_per_rad=p.motor_viscous_nms_per_rad * (1 + f),
                               cable_damping_motor_side_ns_per_m=p.cable_damping_motor_side_ns_per_m * (1 + f),
                               cable_damping_knee_side_ns_per_m=p.cable_damping_knee_side_ns_per_m * (1 + f))


#: name -> (change p by x, where x is a fraction (+2.2 = +220 %) or seconds for the delay;
#: search interval; unit of x for reporting)
VARIATIONS: dict[str, tuple[Callable[[KneeParams, float], KneeParams], tuple[float, float], str]] = {
    "coulomb": (_scale_coulomb, (0.0, 100.0), "fraction"),
    "viscous": (_scale_viscous, (0.0, 200.0), "fraction"),
    "both": (lambda p, f: _scale_viscous(_scale_coulomb(p, f), f), (0.0, 100.0), "fraction"),
    "stiffness": (lambda p, f: p.with_spring(p.spring_stiffness_n_per_m * (1 - f)), (0.0, 0.98), "fraction"),
    "delay": (lambda p, d: dataclasses.replace(p, delay_s=p.delay_s + d), (0.0, 0.1), "s"),
}


def vary(p: KneeParams, name: str, x: float) -> KneeParams:
    """Apply one of :data:`VARIATIONS` (``stiffness``: the spring *softened* by the fraction x)."""
    if name not in VARIATIONS:
        raise ValueError(f"unknown variation {name!r}; known: {', '.join(VARIATIONS)}")
    return VARIATIONS[name][0](p, x)


@dataclass(frozen=True)
class Border:
    """Result of one search: ``value`` the largest change that passed, ``failed_at`` the
    smallest that failed (inf if none did up to the interval's end), ``reason`` why it failed."""

    name: str
    value: float
    failed_at: float
    reason: str
    unit: str


def find_borders(base: KneeParams, make_controller: Callable[[], Controller], *, names=tuple(VARIATIONS),
                 duration_s: float = 3.0, window_s: float = 1.0, tolerance: float = 1.5, iterations: int = 12,
                 seed: int = 0, dt_s: float = DT_S, order: int = 4, criterion: str = "tracks",
                 engine: str | None = None) -> dict[str, Border]:
    """Bisect every variation in ``names`` at once; returns name -> :class:`Border`.

    ``criterion``: ``"tracks"`` (stable and tracking, see the module docstring) or
    ``"stable"`` (stability alone). ``engine``: see the module docstring (default the kernel
    when it runs the controller; its metrics come out of the loop, no traces kept).

    The nominal run sets the tracking reference (its RMS error); each step simulates the
    midpoints of all open intervals as one batch (nominal included, as scenario 0).

    Parameters
    ----------
    base : KneeParams
        The nominal plant the variations scale.
    make_controller : callable
        Returns a fresh controller (designed on the nominal plant) for each batch.
    names : sequence of str, optional
        The variations (:data:`VARIATIONS`) to bisect.
    duration_s, window_s : float, optional
        Each run's length and the final window the metrics are taken over (s).
    tolerance : float, optional
        A run "tracks" while its RMS error stays below ``tolerance`` × the nominal one.
    iterations : int, optional
        Bisection steps (the border is known to a factor 2**-iterations of its bracket).
    seed : int, optional
        Noise seed (the same for every batch).
    dt_s : float, optional
        Sample period (s).
    order : int, optional
        Plant model order simulated (4 or 2).
    criterion : {'tracks', 'stable'}, optional
        What a border separates.
    engine : {None, 'kernel', 'numpy'}, optional
        The compiled loop (default, where it runs the controller) or the numpy reference.

    Returns
    -------
    dict of str to Border
    """
    if criterion not in ("tracks", "stable"):
        raise ValueError(f"criterion must be 'tracks' or 'stable', got {criterion!r}")
    ref = sine_reference(duration_s=duration_s, dt_s=dt_s)
    names = list(names)
    on_kernel = use_kernel(engine, make_controller())

    def evaluate(points: dict[str, float]):
        plist = [base] + [vary(base, n, x) for n, x in points.items()]
        plant = knee_plant(plist, dt_s=dt_s, order=order)
        if on_kernel:
            from ..kernel import sweep_metrics

            return sweep_metrics(plant, make_controller(), ref, window_s=window_s, seed=seed,
                                 threads=kernel_threads(plant.n_scenarios))
        return tracking_metrics(simulate(plant, make_controller(), ref, seed=seed), window_s=window_s, dt_s=dt_s)

    # first look at the ends: a variation that passes at its far end has no border inside
    lo = {n: VARIATIONS[n][1][0] for n in names}
    hi = {n: VARIATIONS[n][1][1] for n in names}
    m = evaluate(hi)
    nominal = m.rms_error_m[0]
    limit = tolerance * nominal

    def verdict(metrics, i):
        if not metrics.stable[i]:
            return "unstable"
        if criterion == "stable":
            return ""
        if not 0.5 <= metrics.amplitude_ratio[i] <= 2.0:
            return "does not move with the reference"
        if metrics.rms_error_m[i] > limit:
            return "does not track"
        return ""

    reason = {n: verdict(m, i + 1) for i, n in enumerate(names)}
    open_ = [n for n in names if reason[n]]
    failed = {n: (hi[n] if reason[n] else np.inf) for n in names}
    for _ in range(iterations):
        if not open_:
            break
        mids = {n: 0.5 * (lo[n] + hi[n]) for n in open_}
        m = evaluate(mids)
        for i, n in enumerate(open_):
            why = verdict(m, i + 1)
            if why:
                hi[n], failed[n], reason[n] = mids[n], mids[n], why
            else:
                lo[n] = mids[n]
    return {n: Border(name=n, value=lo[n] if np.isfinite(failed[n]) else hi[n], failed_at=failed[n],
                      reason=reason[n] or "passed the whole interval", unit=VARIATIONS[n][2]) for n in names}
