"""Batched discrete-time simulation of the knee (or any LTI plant) with friction and delay.

One call simulates N scenarios at once; every per-scenario quantity is an array with
the scenario on axis 0, and N = 1 runs the same code path. At each sample ``k``:

1. the sensors read ``y[k] = C x[k]`` plus noise, quantised;
2. the controller's one-sample ``step(r[k], y[k])`` returns the current command ``u[k]``;
3. the drive applies ``torque = clip(gain · u(t − delay), ±limit)`` over the sample,
   with the delay split into whole samples (a ring buffer) and a fraction (two ZOH
   input matrices, exact for a piecewise-constant command: the modified z-transform);
4. friction is resolved for the step (:mod:`workbench.friction`) and the state moves
   by the exact ZOH discretisation ``x[k+1] = Φ x[k] + Γ_new τ_new + Γ_old τ_old − Γ f``.

Hand-written rather than python-control's ``input_output_response``: that integrates
one scenario at a time with an adaptive ODE solver, which crawls through the friction
discontinuity and the delay; here the linear part is exact and the loop is vectorised
over scenarios (the benchmarks measure the ratio).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable

import numpy as np

from .friction import friction_step
from .params import DT_S, KneeParams, reduce
from .plant import fourth_order_matrices, second_order_matrices

if TYPE_CHECKING:
    import control

__all__ = [
    "Controller",
    "DiscretePlant",
    "SimResult",
    "Replay",
    "Feedforward",
    "zoh",
    "zoh_delay",
    "expm_stack",
    "plant_from_ss",
    "discrete_plant",
    "knee_plant",
    "simulate",
    "simulate_spliced",
]


@runtime_checkable
class Controller(Protocol):
    """What the simulator needs from a controller: batched, one sample at a time.

    ``reset(n_scenarios)`` is called once before the run; ``step(r, y)`` receives the
    reference ``r`` of shape (N,) (m) and the measurements ``y`` of shape (N, n_outputs)
    (LVDT in m, encoder in rad for the knee) and returns the current command, shape (N,) (A).
    """

    def reset(self, n_scenarios: int) -> None: ...

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray: ...


class Replay:
    """Open loop: play a given command signal ``u`` of shape (T,) or (N, T), ignoring y."""

    def __init__(self, u: np.ndarray):
        self.u = np.atleast_2d(np.asarray(u, dtype=float))
        self._k = 0

    def reset(self, n_scenarios: int) -> None:
        if self.u.shape[0] not in (1, n_scenarios):
            raise ValueError(f"Replay has {self.u.shape[0]} rows of input for {n_scenarios} scenarios")
        self._k = 0

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        if self._k >= self.u.shape[1]:
            raise ValueError(f"Replay input has only {self.u.shape[1]} samples")
        out = np.broadcast_to(self.u[:, self._k], r.shape).copy()
        self._k += 1
        return out


class Feedforward:
    """Open loop with a static gain: ``u = gain_a_per_m · r`` (e.g. the inverse DC gain)."""

    def __init__(self, gain_a_per_m: float | np.ndarray):
        self.gain = np.asarray(gain_a_per_m, dtype=float)

    def reset(self, n_scenarios: int) -> None:
        pass

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.gain * r


@dataclass(frozen=True)
class DiscretePlant:
    """A batch of N exactly discretised plants with a torque input, friction and sensors.

    Shapes: ``ad`` (N, n, n); ``b_new``, ``b_old``, ``b_torque`` (N, n); ``c`` (N, ny, n);
    per-scenario scalars (N,); ``noise_std_by_output``, ``resolution`` (N, ny).
    ``b_new`` carries the delayed command sample ``u[k−m]``, ``b_old`` the sample
    ``u[k−m−1]`` over the fractional part of the delay (zero for a whole-sample delay),
    ``b_torque`` an undelayed torque held over the step (friction, external load).
    """

    dt_s: float
    ad: np.ndarray
    b_new: np.ndarray
    b_old: np.ndarray
    b_torque: np.ndarray
    c: np.ndarray
    delay_samples: np.ndarray
    delay_fraction: np.ndarray
    torque_per_amp_nm: np.ndarray
    torque_limit_nm: np.ndarray
    coulomb_nm: np.ndarray
    stiction_nm: np.ndarray
    noise_std: np.ndarray
    resolution: np.ndarray
    velocity_index: int
    output_names: tuple[str, ...]

    @property
    def n_scenarios(self) -> int:
        return self.ad.shape[0]

    @property
    def n_states(self) -> int:
        return self.ad.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.c.shape[1]


@dataclass(frozen=True)
class SimResult:
    """Time series of a batched run; scenario on axis 0, time on axis 1.

    ``u``: current command (A); ``torque_nm``: motor torque in effect just after each
    sample instant (delayed, saturated); ``friction_nm``: friction torque held over the
    step (opposing motion); ``y``: measured outputs (N, T, ny) with noise and
    quantisation; ``y_true``: the same without; ``x``: states (N, T, n) if kept;
    ``saturated``: the drive limited the torque; ``fault_step``: first sample at which
    the controller returned a non-finite command (the drive then trips to zero torque),
    −1 if never.
    """

    t: np.ndarray
    r: np.ndarray
    u: np.ndarray
    torque_nm: np.ndarray
    friction_nm: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    x: np.ndarray | None
    saturated: np.ndarray
    fault_step: np.ndarray
    output_names: tuple[str, ...]

    def output(self, name: str, *, measured: bool = True) -> np.ndarray:
        """One output by name, shape (N, T)."""
        if name not in self.output_names:
            raise KeyError(f"no output {name!r}; outputs are {', '.join(self.output_names)}")
        i = self.output_names.index(name)
        return (self.y if measured else self.y_true)[:, :, i]


def _as_batch(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {a.shape}")
    return a


#: Padé [13/13] coefficients and the 1-norm up to which it is accurate to double precision
#: (Higham, "The scaling and squaring method for the matrix exponential revisited", SIAM J. Matrix
#: Anal. Appl. 26(4), 2005, table 2.3 and eq. 2.3).
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0, 129060195264000.0,
           10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def expm_stack(m) -> np.ndarray:
    """e^M for a stack (N, n, n), every matrix at once: scaling and squaring with Padé [13/13] (Higham 2005).

    Why not ``scipy.linalg.expm``: on a stack it loops in Python over the matrices (60 µs each),
    which is most of making a sweep's thousand plants; this is a dozen batched products. Agrees
    with scipy's to 1e-12 of each row's scale on the knee's plants (``tests/test_sim.py``). A zero
    matrix gives exact zeros off the diagonal (a whole-sample delay's Γ(0) stays exactly 0).
    """
    m = np.asarray(m, dtype=float)
    if m.ndim != 3 or m.shape[1] != m.shape[2]:
        raise ValueError(f"expm_stack needs a stack of square matrices (N, n, n), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("expm_stack needs finite matrices")
    norm1 = np.max(np.sum(np.abs(m), axis=1), axis=1) if m.size else np.zeros(m.shape[0])
    with np.errstate(divide="ignore"):
        s = np.maximum(0, np.ceil(np.log2(norm1 / _THETA13))).astype(int)
    a = m * (0.5 ** s)[:, None, None]  # powers of two: exact
    b = _PADE13
    ident = np.eye(m.shape[1])
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * ident)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * ident
    r = np.linalg.solve(v - u, v + u)
    for j in range(int(s.max()) if s.size else 0):  # square each back as often as it was halved
        sel = s > j
        if sel.all():
            r = r @ r
        else:
            r[sel] = r[sel] @ r[sel]
    return r


def zoh(a, b, *, dt_s) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation: ``Φ = e^{A h}`` and ``Γ = ∫₀ʰ e^{A s} ds · B``, h = ``dt_s``.

    The one discretisation of the workbench (the plants, the controllers' models, the
    state-variable filter), from one augmented matrix exponential ``exp([[A, B], [0, 0]] h)``
    (Van Loan 1978), as ``scipy.signal.cont2discrete(method='zoh')`` computes it.

    Parameters
    ----------
    a : array_like
        A, (n, n), or a stack (N, n, n).
    b : array_like
        B, (n,) or (n, m); for a stack (N, n) or (N, n, m).
    dt_s : float or array_like
        The hold time h (s); for a stack a scalar or one per matrix (N,).

    Returns
    -------
    tuple of numpy.ndarray
        ``(Φ, Γ)``, Γ with the shape of ``b``. One matrix goes through ``scipy.linalg.expm``,
        a stack through :func:`expm_stack` (all at once).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    stack = a.ndim == 3
    if a.ndim not in (2, 3) or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"A must be (n, n) or (N, n, n), got {a.shape}")
    n = a.shape[-1]
    b2 = b.reshape(a.shape[:-1] + (-1,))
    m = b2.shape[-1]
    h = np.asarray(dt_s, dtype=float)
    if not np.all(np.isfinite(h)) or np.any(h < 0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    big = np.zeros(a.shape[:-2] + (n + m, n + m))
    hh = h[..., None, None] if stack and h.ndim else h
    big[..., :n, :n] = a * hh
    big[..., :n, n:] = b2 * hh
    if stack:
        e = expm_stack(big)
    else:
        import scipy.linalg  # here: the sweep's path (stacks) never needs scipy

        e = scipy.linalg.expm(big)
    return e[..., :n, :n], e[..., :n, n:].reshape(b.shape)


def zoh_delay(a, b, *, dt_s: float, delay_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``x' = A x + b u(t − delay)`` for stacks of (A, b).

    With delay = m·dt + τ (0 <= τ < dt): ``x[k+1] = Φ x[k] + b_new u[k−m] + b_old u[k−m−1]``,
    ``Φ = e^{A dt}``, ``b_new = Γ(dt−τ)``, ``b_old = e^{A(dt−τ)} Γ(τ)`` (Franklin, Powell &
    Workman, Digital Control, sec. 4.3.4). Returns (Φ, b_new, b_old, Γ(dt), m, τ/dt).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 2:
        a = a[None]
    if b.ndim == 1:
        b = b[None]
    n_batch = a.shape[0]
    delay = _as_batch(delay_s, n_batch, "delay_s")
    if np.any(delay < 0) or not np.all(np.isfinite(delay)):
        raise ValueError("delay_s must be finite and >= 0")
    ratio = delay / dt_s
    m = np.floor(ratio + 1e-9).astype(int)  # 7e-3/1e-3 is 6.999...: the tolerance keeps it 7
    frac = np.clip(ratio - m, 0.0, None)
    frac[frac < 1e-9] = 0.0
    ones = np.full(n_batch, dt_s)
    phi, gamma = zoh(a, b, dt_s=ones)
    phi_rest, gamma_rest = zoh(a, b, dt_s=dt_s * (1 - frac))
    _, gamma_tau = zoh(a, b, dt_s=dt_s * frac)
    b_old = np.einsum("nij,nj->ni", phi_rest, gamma_tau)
    return phi, gamma_rest, b_old, gamma, m, frac


def discrete_plant(
    a,
    b,
    c,
    *,
    dt_s: float,
    delay_s=0.0,
    torque_per_amp_nm=1.0,
    torque_limit_nm=np.inf,
    coulomb_nm=0.0,
    stiction_nm=None,
    noise_std=0.0,
    resolution=0.0,
    velocity_index: int = 1,
    output_names: Sequence[str] | None = None,
) -> DiscretePlant:
    """Discretise stacks of continuous plants ``x' = A x + b τ``, ``y = C x``.

    ``a`` (N, n, n) or (n, n); ``b`` (N, n) or (n,) or (n, 1); ``c`` (N, ny, n) or (ny, n).
    ``velocity_index``: the state friction acts against (the motor velocity).
    Noise std and quantisation step are per output: scalar, (ny,) or (N, ny).

    Examples
    --------
    A first-order lag 10/(s + 10) driven by a unit step (a unit feedforward): after 0.5 s it
    is at 1 − e⁻⁵ (the output at sample k sees the inputs up to k − 1).

    >>> import numpy as np
    >>> from workbench.sim import Feedforward, discrete_plant, simulate
    >>> lag = discrete_plant([[-10.0]], [10.0], [[1.0]], dt_s=1e-3, velocity_index=0)
    >>> res = simulate(lag, Feedforward(1.0), np.ones(1000))
    >>> round(float(res.output("y0")[0, 500]), 6), round(1 - float(np.exp(-5.0)), 6)
    (0.993262, 0.993262)
    """
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    a = np.asarray(a, dtype=float)
    a = a[None] if a.ndim == 2 else a
    n_batch, n = a.shape[0], a.shape[1]
    b = np.asarray(b, dtype=float).reshape(-1, n) if np.ndim(b) <= 2 else np.asarray(b, dtype=float)[..., 0]
    b = np.broadcast_to(b, (n_batch, n)).copy()
    c = np.asarray(c, dtype=float)
    c = np.broadcast_to(c[None] if c.ndim == 2 else c, (n_batch,) + c.shape[-2:]).copy()
    ny = c.shape[1]
    phi, b_new, b_old, gamma, m, frac = zoh_delay(a, b, dt_s=dt_s, delay_s=delay_s)
    coul = _as_batch(coulomb_nm, n_batch, "coulomb_nm")
    stic = coul.copy() if stiction_nm is None else _as_batch(stiction_nm, n_batch, "stiction_nm")
    if np.any(coul < 0) or np.any(stic < coul):
        raise ValueError("friction levels need 0 <= coulomb_nm <= stiction_nm")
    if not 0 <= velocity_index < n:
        raise ValueError(f"velocity_index {velocity_index} is not a state index (n = {n})")
    if np.any(gamma[:, velocity_index] <= 0) and np.any(stic > 0):
        raise ValueError("friction needs a torque input that accelerates the velocity state")
    names = tuple(output_names) if output_names is not None else tuple(f"y{i}" for i in range(ny))
    if len(names) != ny:
        raise ValueError(f"{len(names)} output names for {ny} outputs")
    noise = np.broadcast_to(np.asarray(noise_std, dtype=float), (n_batch, ny)).copy()
    res = np.broadcast_to(np.asarray(resolution, dtype=float), (n_batch, ny)).copy()
    if np.any(noise < 0) or np.any(res < 0):
        raise ValueError("noise_std and resolution must be >= 0")
    return DiscretePlant(
        dt_s=float(dt_s), ad=phi, b_new=b_new, b_old=b_old, b_torque=gamma, c=c,
        delay_samples=m, delay_fraction=frac,
        torque_per_amp_nm=_as_batch(torque_per_amp_nm, n_batch, "torque_per_amp_nm"),
        torque_limit_nm=_as_batch(torque_limit_nm, n_batch, "torque_limit_nm"),
        coulomb_nm=coul, stiction_nm=stic, noise_std=noise, resolution=res,
        velocity_index=int(velocity_index), output_names=names,
    )


def knee_plant(
    params: KneeParams | Sequence[KneeParams],
    *,
    dt_s: float = DT_S,
    order: Literal[2, 4] = 4,
    reduction: Literal["static", "rigid"] = "static",
    friction: bool = True,
    sensors: bool = True,
    saturation: bool = True,
) -> DiscretePlant:
    """The nonlinear knee for simulation, one scenario per parameter set.

    ``order=4`` (default) simulates the two-domain model, cable mode included (it lies
    below the 500 Hz Nyquist rate of a 1 kHz loop); ``order=2`` the reduced model.
    ``friction``, ``sensors`` (noise and quantisation) and ``saturation`` can be
    switched off to get the linear plant. Outputs: ``lvdt`` (m) and ``encoder`` (rad).

    Examples
    --------
    >>> from workbench.params import first_build, retuned_build
    >>> from workbench.sim import knee_plant
    >>> plant = knee_plant([retuned_build(), first_build()])
    >>> plant.n_scenarios, plant.n_states, plant.output_names
    (2, 4, ('lvdt', 'encoder'))
    >>> plant.delay_samples.tolist(), knee_plant(retuned_build(), order=2).n_states
    ([7, 7], 2)
    """
    plist = [params] if isinstance(params, KneeParams) else list(params)
    if not plist:
        raise ValueError("no parameter sets given")
    if order not in (2, 4):
        raise ValueError(f"order must be 2 or 4, got {order!r}")
    # the matrices alone: python-control's StateSpace objects would cost 60 µs each and its import a second
    systems = [fourth_order_matrices(p) if order == 4 else second_order_matrices(reduce(p, method=reduction))
               for p in plist]
    a = np.stack([s[0] for s in systems])
    b = np.stack([s[1][:, 0] for s in systems])
    c = np.stack([s[2] for s in systems])
    attr = lambda name: np.array([getattr(p, name) for p in plist], dtype=float)  # noqa: E731
    enc_res = 2 * np.pi / attr("encoder_counts_per_rev")
    return discrete_plant(
        a, b, c, dt_s=dt_s, delay_s=attr("delay_s"),
        torque_per_amp_nm=attr("torque_per_amp_nm"),
        torque_limit_nm=attr("torque_limit_nm") if saturation else np.inf,
        coulomb_nm=attr("coulomb_nm") if friction else 0.0,
        stiction_nm=attr("stiction_nm") if friction else 0.0,
        noise_std=np.stack([attr("lvdt_noise_m"), np.zeros(len(plist))], axis=1) if sensors else 0.0,
        resolution=np.stack([attr("lvdt_resolution_m"), enc_res], axis=1) if sensors else 0.0,
        velocity_index=1, output_names=("lvdt", "encoder"),
    )


def _noise_source(seed: int, scenario_ids: np.ndarray, ny: int, chunk: int):
    """Per-scenario Gaussian streams: scenario i's noise depends on (seed, i) only,
    so a batch split over workers gives the same numbers as one big batch."""
    gens = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(i),))) for i in scenario_ids]
    while True:
        yield np.stack([g.standard_normal((chunk, ny)) for g in gens])


def _scenario_major(a: np.ndarray | None) -> np.ndarray | None:
    """A time-major (T, N, ...) array as the C-contiguous scenario-major (N, T, ...) one."""
    return None if a is None else np.ascontiguousarray(np.swapaxes(a, 0, 1))


def simulate(
    plant: DiscretePlant,
    controller: Controller,
    reference,
    *,
    load_torque_nm=None,
    x0=None,
    seed: int = 0,
    scenario_ids=None,
    keep_states: bool = False,
) -> SimResult:
    """Run the closed loop for ``len(reference)`` samples.

    Parameters
    ----------
    plant : from :func:`knee_plant` or :func:`discrete_plant`.
    controller : anything with ``reset(n)`` and ``step(r, y) -> u`` (see :class:`Controller`).
    reference : (T,) or (N, T) reference (m for the knee), one value per sample.
    load_torque_nm : optional (T,) or (N, T) external torque on the motor shaft, undelayed.
    x0 : optional (N, n) or (n,) initial state; zero by default (at rest, stuck).
    seed, scenario_ids : noise seed, and the global index of each scenario (default
        0..N−1), so that splitting a batch does not change any scenario's noise.
    keep_states : also return the state trajectory (N, T, n).

    Examples
    --------
    The report's LQG on the knee, tracking the report's 1 mm, 4 Hz sine for 2 s:

    >>> import numpy as np
    >>> from workbench.params import retuned_build
    >>> from workbench.sim import knee_plant, simulate
    >>> from workbench.controllers import make_controller
    >>> from workbench.control.robustness import sine_reference
    >>> p = retuned_build()
    >>> res = simulate(knee_plant(p), make_controller("lqg", p), sine_reference(duration_s=2.0), seed=0)
    >>> res.y.shape, res.output("lvdt").shape
    ((1, 2000, 2), (1, 2000))
    >>> y, r = res.output("lvdt", measured=False)[0, 1000:], res.r[0, 1000:]  # the second second
    >>> round(float(abs(y).max()) * 1e3, 1), round(float(np.sqrt(np.mean((y - r) ** 2))) * 1e3, 2)  # mm
    (0.9, 0.31)
    """
    n, nx, ny = plant.n_scenarios, plant.n_states, plant.n_outputs
    ref = np.asarray(reference, dtype=float)
    ref = np.broadcast_to(ref[None] if ref.ndim == 1 else ref, (n, ref.shape[-1]))
    n_steps = ref.shape[1]
    if n_steps < 1:
        raise ValueError("reference has no samples")
    load = None
    if load_torque_nm is not None:
        load = np.asarray(load_torque_nm, dtype=float)
        load = np.broadcast_to(load[None] if load.ndim == 1 else load, (n, n_steps))
    x = np.zeros((n, nx)) if x0 is None else np.broadcast_to(np.asarray(x0, dtype=float), (n, nx)).copy()
    ids = np.arange(n) if scenario_ids is None else np.asarray(scenario_ids, dtype=int)
    if ids.shape != (n,):
        raise ValueError(f"scenario_ids must have shape ({n},)")

    iv = plant.velocity_index
    g = plant.b_torque[:, iv]
    has_friction = bool(np.any(plant.stiction_nm > 0))
    has_fraction = bool(np.any(plant.delay_fraction > 0))
    noisy = bool(np.any(plant.noise_std > 0))
    quant = plant.resolution > 0
    any_quant, all_quant = bool(quant.any()), bool(quant.all())
    res_safe = np.where(quant, plant.resolution, 1.0)
    m = plant.delay_samples
    buf_len = int(m.max()) + 2
    # Time-major ring buffer and outputs: each step then reads and writes one contiguous
    # row instead of N scattered elements (one cache line per scenario). Same arithmetic,
    # same bits; the outputs are put back scenario-major at the end.
    buf = np.zeros((buf_len, n))
    rows = np.arange(n)
    same_delay = bool(np.all(m == m[0]))
    m0 = int(m[0])
    gain, lim = plant.torque_per_amp_nm, plant.torque_limit_nm
    neg_lim = -lim
    fraction_mask = plant.delay_fraction > 0
    stuck = x[:, iv] == 0.0
    tripped = np.zeros(n, dtype=bool)
    any_tripped = False
    fault_step = np.full(n, -1, dtype=int)

    out_y = np.empty((n_steps, n, ny))
    out_yt = np.empty((n_steps, n, ny))
    out_u = np.empty((n_steps, n))
    out_tau = np.empty((n_steps, n))
    out_f = np.zeros((n_steps, n))
    out_sat = np.zeros((n_steps, n), dtype=bool)
    out_x = np.empty((n_steps, n, nx)) if keep_states else None
    ref_rows = ref.T if ref.strides[0] == 0 else np.ascontiguousarray(ref.T)
    load_rows = None if load is None else (load.T if load.strides[0] == 0 else np.ascontiguousarray(load.T))

    chunk = 1024
    noise_iter = _noise_source(seed, ids, ny, chunk) if noisy else None
    noise_block = None

    controller.reset(n)
    for k in range(n_steps):
        if keep_states:
            out_x[k] = x
        yt = np.einsum("nij,nj->ni", plant.c, x)
        if noisy:
            if k % chunk == 0:
                noise_block = np.ascontiguousarray(next(noise_iter).transpose(1, 0, 2))
            ym = yt + plant.noise_std * noise_block[k % chunk]
        else:
            ym = yt.copy()
        if all_quant:
            ym = np.round(ym / res_safe) * res_safe
        elif any_quant:
            ym = np.where(quant, np.round(ym / res_safe) * res_safe, ym)
        out_yt[k] = yt
        out_y[k] = ym

        u = np.asarray(controller.step(ref_rows[k], ym), dtype=float)
        if u.shape != (n,):
            u = np.broadcast_to(u, (n,)).astype(float)
        if any_tripped or not np.isfinite(u).all():  # one test per step in the usual all-finite case
            bad = ~np.isfinite(u) & ~tripped
            if bad.any():
                fault_step[bad] = k
                tripped |= bad
                any_tripped = True
            u = np.where(tripped, 0.0, u)
        out_u[k] = u
        buf[k % buf_len] = u

        applied = buf[(k - m0) % buf_len] if same_delay else buf[(k - m) % buf_len, rows]
        tau_new_raw = gain * applied
        tau_new = np.clip(tau_new_raw, neg_lim, lim)
        xf = np.einsum("nij,nj->ni", plant.ad, x) + plant.b_new * tau_new[:, None]
        sat = tau_new != tau_new_raw
        if has_fraction:
            older = buf[(k - m0 - 1) % buf_len] if same_delay else buf[(k - m - 1) % buf_len, rows]
            tau_old_raw = gain * older
            tau_old = np.clip(tau_old_raw, neg_lim, lim)
            xf += plant.b_old * tau_old[:, None]
            out_tau[k] = np.where(fraction_mask, tau_old, tau_new)
            sat |= tau_old != tau_old_raw
        else:
            out_tau[k] = tau_new
        out_sat[k] = sat
        if load_rows is not None:
            xf += plant.b_torque * load_rows[k][:, None]
        if has_friction:
            fs = friction_step(xf[:, iv], g, stuck, coulomb=plant.coulomb_nm, stiction=plant.stiction_nm)
            xf -= plant.b_torque * fs.torque[:, None]
            stuck = fs.stuck
            xf[stuck, iv] = 0.0  # exactly at rest, so "stuck" is a property of the state
            out_f[k] = fs.torque
        x = xf

    # one array at a time, so the peak is the outputs plus the largest of them, not twice all
    out_u = _scenario_major(out_u)
    out_tau = _scenario_major(out_tau)
    out_f = _scenario_major(out_f)
    out_sat = _scenario_major(out_sat)
    out_y = _scenario_major(out_y)
    out_yt = _scenario_major(out_yt)
    out_x = _scenario_major(out_x)
    return SimResult(
        t=np.arange(n_steps) * plant.dt_s, r=np.array(ref), u=out_u, torque_nm=out_tau, friction_nm=out_f,
        y=out_y, y_true=out_yt, x=out_x, saturated=out_sat, fault_step=fault_step,
        output_names=plant.output_names,
    )


class _Continued:
    """The controller of a spliced run's first part, carried on: ``first`` is returned once, no second reset."""

    def __init__(self, inner: Controller, first: np.ndarray):
        self.inner, self.first = inner, first

    def reset(self, n_scenarios: int) -> None:
        pass

    def step(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        if self.first is not None:
            u, self.first = self.first, None
            return np.broadcast_to(u, np.shape(r)).copy()
        return self.inner.step(r, y)


def simulate_spliced(before: DiscretePlant, after: DiscretePlant, controller: Controller, reference, *,
                     change_step: int, seed: int = 0, keep_states: bool = False) -> SimResult:
    """:func:`simulate` with the plant switched from ``before`` to ``after`` in mid-run.

    The first plant runs samples ``0 .. change_step − 1``; the second starts from the state
    at sample ``change_step − 1`` (so the step from there to ``change_step`` is the first
    with the new plant), that sample played again with the command already given (the
    controller is stepped once per sample, never reset a second time) and its outputs
    measured anew (noise seed ``seed + 1`` from there on). The commands already in the
    drive's queue at the change are applied as the second run's undelayed load torque
    (``after``'s gain, not clipped), exact for whole-sample delays; a delay step thereby
    replays the commands of the lengthened queue, as a drive whose delay jumps would.

    Parameters
    ----------
    before, after : DiscretePlant
        The plants before and after the change (same scenarios, states, outputs, sample period).
    controller : Controller
        Stepped once per sample over the whole run.
    reference : array_like
        (T,) or (N, T) reference, one value per sample.
    change_step : int
        First sample whose step uses ``after`` (1 ≤ change_step < T).
    seed : int, optional
        Noise seed of the first part; the second uses ``seed + 1``.
    keep_states : bool, optional
        Also return the state trajectory.

    Returns
    -------
    SimResult
        The whole run; ``output_names`` are ``after``'s.
    """
    ref = np.asarray(reference, dtype=float)
    n_steps, k0 = ref.shape[-1], int(change_step)
    if not 1 <= k0 < n_steps:
        raise ValueError(f"change_step must be within 1..{n_steps - 1}, got {change_step}")
    if (before.n_scenarios, before.n_states, before.n_outputs, before.dt_s) != \
            (after.n_scenarios, after.n_states, after.n_outputs, after.dt_s):
        raise ValueError("the plants before and after the change differ in scenarios, states, outputs or dt_s")
    if np.any(after.delay_fraction > 0):
        raise ValueError("simulate_spliced carries the drive's queue over for whole-sample delays only")
    r1 = simulate(before, controller, ref[..., :k0], seed=seed, keep_states=True)
    u1 = r1.u
    m2 = after.delay_samples
    n2 = n_steps - (k0 - 1)
    load = np.zeros((after.n_scenarios, n2))
    for i in range(after.n_scenarios):
        for j in range(min(int(m2[i]), n2)):
            if k0 - 1 + j - m2[i] >= 0:
                load[i, j] = after.torque_per_amp_nm[i] * u1[i, k0 - 1 + j - m2[i]]
    r2 = simulate(after, _Continued(controller, u1[:, -1]), ref[..., k0 - 1:], load_torque_nm=load,
                  x0=r1.x[:, -1], seed=seed + 1, keep_states=keep_states)

    def cat(a, b):
        return np.concatenate([a[:, :-1], b], axis=1)

    fault = np.where(r1.fault_step >= 0, r1.fault_step, np.where(r2.fault_step >= 0, r2.fault_step + k0 - 1, -1))
    return SimResult(t=np.arange(n_steps) * after.dt_s, r=cat(r1.r, r2.r), u=cat(r1.u, r2.u),
                     torque_nm=cat(r1.torque_nm, r2.torque_nm), friction_nm=cat(r1.friction_nm, r2.friction_nm),
                     y=cat(r1.y, r2.y), y_true=cat(r1.y_true, r2.y_true),
                     x=cat(r1.x, r2.x) if keep_states else None, saturated=cat(r1.saturated, r2.saturated),
                     fault_step=fault, output_names=after.output_names)


def plant_from_ss(sys: control.StateSpace, *, dt_s: float, delay_s: float = 0.0, **options) -> DiscretePlant:
    """A single-scenario :class:`DiscretePlant` from a continuous python-control model
    with one (torque) input; ``options`` as for :func:`discrete_plant`."""
    import control

    if sys.ninputs != 1:
        raise ValueError("plant_from_ss needs a single-input system")
    if not control.isctime(sys, strict=True):
        raise ValueError("plant_from_ss needs a continuous-time system")
    return discrete_plant(np.asarray(sys.A), np.asarray(sys.B)[:, 0], np.asarray(sys.C), dt_s=dt_s,
                          delay_s=delay_s, output_names=tuple(sys.output_labels), **options)


