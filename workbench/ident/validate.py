"""Validation of a saved model on another record: free-run simulation from rest, scored after an init window.

A model saved by ``workbench identify --json`` (a flat dict: ``{"model": kind, ...}``) is
simulated on a record's input with no measured output fed back (free run, the
literature's simulation error), from rest, with the model's own offset added, and scored
on the samples after ``init_window`` (where the unknown initial state of the record still
shows):

* ``rms``: root mean square of ``y - y_sim`` (output units);
* ``fit_percent``: ``100 (1 - |y - y_sim| / |y - mean y|)`` (MATLAB's ``compare``).

Each kind is simulated as it was fitted:

* ``arx``: the difference equation ``y = y_offset + q^-nk B/A (u - u_offset)``; it is a
  sampled-data model, valid at its own ``dt_s`` and for records with its training
  record's intersample (a warning otherwise);
* ``sopdt``: the continuous model with the record's intersample behaviour
  (:func:`.sopdt.simulate_sopdt`: exact ZOH, or the FOH/band-limited sampling of the
  continuous response), plus ``y_offset``;
* ``physical``: ``M q'' + Fv q' + Fc sign(q') (+ K q) + offset = g u(t - delay)``, integrated
  exactly between samples with sticking friction (:func:`workbench.sim.simulate`, a held
  input), from rest at the model's equilibrium ``q = -offset / K``. A rigid model (no K)
  drifts in open loop: on an EMPS record it is simulated in the benchmark's closed loop
  (:func:`.emps.simulate_emps_closed_loop`, driven by the recorded reference and pulses);
  elsewhere it is refused;
* ``narx``: the polynomial NARX of :mod:`.narx`, free run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import scipy.signal

from ..data import Record
from ..errors import DataError, FitError

__all__ = ["KINDS", "Validation", "validate", "check_model", "simulate_model", "default_init_window",
           "intersample_hint"]

KINDS = ("arx", "sopdt", "physical", "narx")
#: Keys every saved model carries (from :func:`.identify.record_context`), and each kind's own.
_COMMON = ("input", "output", "dt_s", "intersample")
_KEYS = {
    "arx": ("na", "nb", "nk", "a", "b", "u_offset", "y_offset"),
    "sopdt": ("b0", "a1", "a0", "delay_s", "y_offset"),
    "physical": ("mass", "damping", "coulomb", "offset", "delay_s", "input_gain"),
    "narx": ("ylag", "xlag", "terms", "coefficients", "u_offset", "y_offset", "u_scale", "y_scale"),
}
#: The default init window lasts until the slowest mode's free response has fallen to 1 %.
_SETTLE_NEPERS = math.log(100.0)
#: ... but never more than this fraction of the record.
_MAX_INIT_FRACTION = 0.25
#: A record's sampling interval may differ from the model's by this much (relative).
_DT_RTOL = 1e-6


@dataclass(frozen=True, eq=False)
class Validation:
    """A model simulated on a record: scores over the samples after ``init_window``.

    ``t``, ``y``, ``y_sim`` are the whole record's (the scored samples are
    ``[init_window:]``); ``intersample`` is the record's, as simulated; ``driven_by`` says
    how it was simulated (free run on the record's input, or the EMPS loop on its reference).
    """

    kind: str
    rms: float
    fit_percent: float
    n_samples: int
    init_window: int
    intersample: str
    t: np.ndarray
    y: np.ndarray
    y_sim: np.ndarray
    warnings: tuple[str, ...] = ()
    driven_by: str = ""

    def to_dict(self) -> dict:
        """The scores, flat and JSON-ready (no arrays)."""
        return dict(model=self.kind, rms=self.rms, fit_percent=self.fit_percent, n_samples=self.n_samples,
                    init_window=self.init_window, intersample=self.intersample, driven_by=self.driven_by,
                    warnings=list(self.warnings))


def _number(d: Mapping, key: str, where) -> float:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DataError(f"model field {key!r} must be a finite number, got {v!r}", path=where)
    return float(v)


def check_model(model, *, path=None) -> dict:
    """A saved model as a dict, checked: one of ours (``model`` in :data:`KINDS`) with every field it needs.

    Accepts the dict ``identify --json`` writes or an :class:`.identify.Identification`
    (whose ``values`` carry the same fields). DataError naming ``path`` otherwise.
    """
    from .identify import Identification

    if isinstance(model, Identification):
        model = {"model": model.kind, **model.values}
    if not isinstance(model, Mapping) or not isinstance(model.get("model"), str):
        raise DataError("not a workbench model file (no \"model\" field; write one with "
                        "'workbench identify --json')", path=path)
    kind = model["model"]
    if kind not in KINDS:
        raise DataError(f"not a workbench model file: model {kind!r} is not one of {', '.join(KINDS)}", path=path)
    missing = [k for k in _COMMON + _KEYS[kind] if k not in model]
    if missing:
        raise DataError(f"the {kind} model lacks {', '.join(missing)} (written by an older workbench? rerun "
                        "'workbench identify --json')", path=path)
    if not _number(model, "dt_s", path) > 0:
        raise DataError("model field 'dt_s' must be > 0", path=path)
    numbers = {"arx": ("u_offset", "y_offset"), "sopdt": ("b0", "a1", "a0", "delay_s", "y_offset"),
               "physical": ("mass", "damping", "coulomb", "offset", "delay_s", "input_gain"),
               "narx": ("u_offset", "y_offset", "u_scale", "y_scale")}[kind]
    for key in numbers:
        _number(model, key, path)
    if kind == "arx":
        na, nb, nk = (_whole(model, k, path) for k in ("na", "nb", "nk"))
        a, b = _vector(model, "a", path), _vector(model, "b", path)
        if a.size != na + 1 or a[0] != 1.0 or b.size != nb:
            raise DataError(f"the ARX polynomials do not match na = {na}, nb = {nb} (a = [1, a1..a_na], "
                            "b = [b0..b_{nb-1}])", path=path)
    elif kind == "narx":
        terms, coefs = model["terms"], _vector(model, "coefficients", path)
        if (not isinstance(terms, list) or len(terms) != coefs.size
                or not all(isinstance(t, list) and all(isinstance(c, int) and not isinstance(c, bool) for c in t)
                           for t in terms)):
            raise DataError("the NARX 'terms' must be one list of integer codes per coefficient", path=path)
        xlag = model["xlag"]
        if not isinstance(xlag, list) or not xlag or not all(isinstance(v, int) and v >= 0 for v in xlag):
            raise DataError("the NARX 'xlag' must be a list of input lags", path=path)
        _whole(model, "ylag", path)
        friction = model.get("friction", [])  # absent in models saved before the friction channels
        if not isinstance(friction, list) or not all(
                isinstance(ch, dict) and isinstance(ch.get("span"), int) and not isinstance(ch["span"], bool)
                and ch["span"] >= 1 and isinstance(ch.get("eps"), (int, float)) and math.isfinite(ch["eps"])
                and ch["eps"] > 0 for ch in friction):
            raise DataError("the NARX 'friction' must be a list of {span: whole >= 1, eps: > 0}", path=path)
        if any(c // 1000 >= 3 + len(friction) or (c // 1000 >= 3 and c % 1000 < 1) for t in terms for c in t):
            raise DataError(f"a NARX term names a friction channel the model does not have ({len(friction)})",
                            path=path)
    return dict(model)


def _whole(d: Mapping, key: str, where) -> int:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise DataError(f"model field {key!r} must be a whole number >= 0, got {v!r}", path=where)
    return v


def _vector(d: Mapping, key: str, where) -> np.ndarray:
    v = d[key]
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or isinstance(v, (str, bytes)):
        raise DataError(f"model field {key!r} must be a non-empty list of finite numbers", path=where)
    return a


def _poles_arx(m: Mapping) -> np.ndarray:
    return np.roots(np.asarray(m["a"], dtype=float)) if len(m["a"]) > 1 else np.zeros(0)


def default_init_window(model, record: Record) -> int:
    """Samples until the slowest mode of the model has decayed to 1 % (plus its delay), at most a quarter of the record."""
    m = check_model(model)
    dt = record.dt_s
    kind = m["model"]
    if kind == "arx":
        rho = float(np.max(np.abs(_poles_arx(m)), initial=0.0))
        settle = 0.0 if rho == 0 else (_SETTLE_NEPERS / -math.log(rho) if rho < 1 else math.inf)
        n = max(int(m["nk"]) + int(m["nb"]) + settle, int(m["na"]))
    elif kind == "narx":
        n = 10 * max([int(m["ylag"]), *map(int, m["xlag"])])
    else:
        if kind == "sopdt":
            den = [1.0, float(m["a1"]), float(m["a0"])]
        else:
            den = [float(m["mass"]), float(m["damping"]), float(m.get("stiffness") or 0.0)]
        re = -np.real(np.roots(den))
        slow = float(np.min(re)) if re.size else math.inf
        n = (float(m["delay_s"]) + _SETTLE_NEPERS / slow) / dt if slow > 0 else math.inf
    cap = int(_MAX_INIT_FRACTION * record.n_samples)
    return cap if not n < cap else int(math.ceil(n))  # an unstable or undamped model: the cap


def simulate_model(model, record: Record) -> tuple[np.ndarray, tuple[str, ...]]:
    """Free-run output of a saved model on ``record``'s input, from rest, with its offset; and warnings.

    Parameters
    ----------
    model : dict
        A model as saved by ``workbench identify --json``.
    record : Record
        The record whose input drives the simulation.

    Returns
    -------
    tuple
        ``(y_hat, warnings)``.
    """
    m = check_model(model, path=None)
    kind = m["model"]
    u = np.asarray(record.u, dtype=float)
    dt = record.dt_s
    warns = []
    if abs(dt - m["dt_s"]) > _DT_RTOL * m["dt_s"] and kind in ("arx", "narx"):
        raise DataError(f"the record is sampled at {dt:g} s, the {kind} model at {m['dt_s']:g} s: a sampled-data "
                        "model holds at its own sampling interval only", path=record.source)
    if kind in ("arx", "narx") and record.intersample != m["intersample"]:
        warns.append(f"the {kind} model was fitted on a {m['intersample']} record and is validated on a "
                     f"{record.intersample} one: a sampled-data model carries its training record's intersample "
                     "behaviour")
    if kind == "arx":
        a, b = np.asarray(m["a"], dtype=float), np.asarray(m["b"], dtype=float)
        bd = np.concatenate([np.zeros(int(m["nk"])), b])
        with np.errstate(all="ignore"):
            y = scipy.signal.lfilter(bd, a, u - float(m["u_offset"])) + float(m["y_offset"])
    elif kind == "sopdt":
        from ..params import Sopdt
        from .sopdt import simulate_sopdt

        if record.intersample != m["intersample"]:
            warns.append(f"the SOPDT model was fitted on a {m['intersample']} record; it is simulated with this "
                         f"record's {record.intersample} input (the continuous model is the same)")
        sop = Sopdt(b0=_number(m, "b0", None), a1=_number(m, "a1", None), a0=_number(m, "a0", None),
                    delay_s=_number(m, "delay_s", None))
        y = simulate_sopdt(sop, u, dt_s=dt, intersample=record.intersample) + float(m["y_offset"])
    elif kind == "physical":
        y = _simulate_physical(m, record, warns)
    else:
        from .narx import simulate_narx

        y = simulate_narx(m, u)
    return y, tuple(warns)


def _simulate_physical(m: Mapping, record: Record, warns: list) -> np.ndarray:
    from ..sim import discrete_plant

    mass, damping, coulomb, offset = (float(m[k]) for k in ("mass", "damping", "coulomb", "offset"))
    stiffness = m.get("stiffness")
    if not mass > 0:
        raise FitError(f"the physical model's mass {mass:g} is not > 0: it cannot be simulated")
    if record.intersample != "zoh":
        warns.append(f"the physical model is simulated with a held (zoh) input; this record's input is "
                     f"{record.intersample}")
    dt = record.dt_s
    if stiffness is None or stiffness == 0:
        if record.meta.get("format") != "EMPS":
            raise FitError("a rigid physical model (no stiffness) drifts in an open-loop simulation; it is "
                           "validated in the EMPS closed loop only (an EMPS .mat record)", path=record.source)
        from .emps import simulate_emps_closed_loop

        pulses = record.signals.get("pulses")
        sim = simulate_emps_closed_loop(SimpleNamespace(mass=mass, damping=damping, coulomb=coulomb, offset=offset), record.t,
                                        record.column("qg"), kp=record.meta["kp"], kv=record.meta["kv"],
                                        gtau=record.meta["gtau"], input_disturbance_v=pulses, q0_m=0.0)
        if record.output != "qm":
            raise DataError(f"the EMPS closed loop simulates the position qm, not {record.output!r}",
                            path=record.source)
        warns.append("rigid model: simulated in the EMPS closed loop driven by the recorded reference qg (and "
                     "pulses), not by the recorded force")
        return sim.position_m
    k = float(stiffness)
    plant = discrete_plant(np.array([[0.0, 1.0], [-k / mass, -damping / mass]]), np.array([0.0, 1.0 / mass]),
                           np.array([[1.0, 0.0]]), dt_s=dt, delay_s=float(m["delay_s"]),
                           torque_per_amp_nm=float(m["input_gain"]), coulomb_nm=max(coulomb, 0.0),
                           velocity_index=1, output_names=("q",))
    # from rest at the model's own equilibrium K q = -offset (zero input, the spring balancing the offset)
    return _simulate_one(plant, np.asarray(record.u, dtype=float), load=-offset, x0=(-offset / k, 0.0))


def _simulate_one(plant, u: np.ndarray, *, load: float, x0) -> np.ndarray:
    """:func:`workbench.sim.simulate` of one 2-state open-loop plant with a held input and a constant load,
    the same arithmetic (exact ZOH step, fractional delay, implicit Coulomb friction with sticking) on
    Python floats: the batched simulator costs some 25 µs a step, this 2."""
    n = u.size
    m = int(plant.delay_samples[0])
    gain = float(plant.torque_per_amp_nm[0])
    ad = plant.ad[0]
    bn, bo, bt = plant.b_new[0], plant.b_old[0], plant.b_torque[0]
    tau_new = gain * np.concatenate([np.zeros(min(m, n)), u[: max(n - m, 0)]])
    tau_old = gain * np.concatenate([np.zeros(min(m + 1, n)), u[: max(n - m - 1, 0)]])
    # the forcing of every step, vectorised; only the state recursion and the friction are sequential
    force = np.outer(tau_new, bn) + np.outer(tau_old, bo) + load * bt
    f0, f1 = force[:, 0].tolist(), force[:, 1].tolist()
    a00, a01, a10, a11 = (float(v) for v in ad.ravel())
    g0, g1 = float(bt[0]), float(bt[1])
    coulomb, stiction = float(plant.coulomb_nm[0]), float(plant.stiction_nm[0])
    friction = stiction > 0
    x_0, x_1 = float(x0[0]), float(x0[1])
    stuck = x_1 == 0.0
    out = [0.0] * n
    for i in range(n):
        out[i] = x_0
        y0 = a00 * x_0 + a01 * x_1 + f0[i]
        y1 = a10 * x_0 + a11 * x_1 + f1[i]
        if friction:
            f_stick = y1 / g1
            stuck = abs(f_stick) <= (stiction if stuck else coulomb)
            torque = f_stick if stuck else math.copysign(coulomb, f_stick) if f_stick != 0 else 0.0
            y0 -= g0 * torque
            y1 = 0.0 if stuck else y1 - g1 * torque
        x_0, x_1 = y0, y1
    return np.asarray(out)


def validate(model, record: Record, *, init_window: int | None = None, path=None) -> Validation:
    """Simulate ``model`` (a dict from ``identify --json`` or an Identification) on ``record``, free run, and score it.

    Parameters
    ----------
    model : dict or Identification
        The saved model (:func:`check_model`).
    record : Record
        Its input and output columns must be the model's (``input``, ``output``), in the same units.
    init_window : int, optional
        Samples left out of the scores at the start (default :func:`default_init_window`).
    path : optional
        The model file, named in errors.

    Returns
    -------
    Validation

    Examples
    --------
    A SOPDT identified on a multisine record, validated free-run on a white-noise record:

    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record, random_record
    >>> from workbench.ident import identify_record
    >>> from workbench.ident.validate import validate
    >>> p = retuned_build()
    >>> model = identify_record(multisine_record(p, n_periods=4, seed=0))
    >>> v = validate(model, random_record(p, duration_s=4.0, seed=1))
    >>> v.kind, round(v.fit_percent), v.warnings
    ('sopdt', 84, ())
    """
    m = check_model(model, path=path)
    for role in ("input", "output"):
        want, have = m[role], getattr(record, role)
        if want != have:
            raise DataError(f"the model's {role} is {want!r}, the record's {have!r} (columns: "
                            f"{', '.join(record.signals)})", path=record.source)
        unit_key = f"{role}_unit"
        if m.get(unit_key) is not None and record.units.get(have) is not None and m[unit_key] != record.units[have]:
            raise DataError(f"the model's {role} is in {m[unit_key]}, the record's {have!r} in {record.units[have]}",
                            path=record.source)
    n = record.n_samples
    if init_window is None:
        init_window = default_init_window(m, record)
    if isinstance(init_window, bool) or not isinstance(init_window, (int, np.integer)) or init_window < 0:
        raise ValueError(f"init_window must be a whole number >= 0, got {init_window!r}")
    init_window = int(init_window)
    if n - init_window < 2:
        raise DataError(f"the init window ({init_window} samples) leaves {max(n - init_window, 0)} of the record's "
                        f"{n} to score", path=record.source)
    y_sim, warns = simulate_model(m, record)
    y = np.asarray(record.y, dtype=float)
    warns = list(warns)
    ys, yy = y_sim[init_window:], y[init_window:]
    if not np.all(np.isfinite(ys)):
        warns.append("the simulation diverges (non-finite output): the model is unstable on this input")
        rms, fit = float("inf"), float("-inf")
    else:
        e = yy - ys
        rms = float(np.sqrt(np.mean(e**2)))
        ref = float(np.linalg.norm(yy - yy.mean()))
        fit = float(100.0 * (1.0 - np.linalg.norm(e) / ref)) if ref > 0 else float("nan")
        if not ref > 0:
            warns.append("the output is constant after the init window: the fit is undefined")
    rigid = m["model"] == "physical" and not m.get("stiffness")
    driven = ("from rest in the EMPS closed loop driven by 'qg'" + (" and 'pulses'" if "pulses" in record.signals
                                                                       else "") if rigid
              else f"free-run from rest on '{record.input}'")
    return Validation(kind=m["model"], rms=rms, fit_percent=fit, n_samples=int(yy.size), init_window=init_window,
                      intersample=record.intersample, t=np.asarray(record.t), y=y, y_sim=np.asarray(y_sim),
                      warnings=tuple(warns), driven_by=driven)


#: An input whose spectrum ends below this fraction of Nyquist, with (almost) no repeated
#: consecutive samples, looks smooth and band-limited rather than held (:func:`intersample_hint`).
_SMOOTH_BAND_FRACTION = 0.25
_HELD_REPEAT_FRACTION = 0.01


def intersample_hint(record: Record) -> str | None:
    """A one-line hint when the input does not look held (ZOH) but the record says zoh, else None.

    In samples a DAC command updated at the sample clock and a smooth measured signal look
    alike; what hints at the latter is a spectrum that ends well below Nyquist (above
    :data:`_SMOOTH_BAND_FRACTION` of it, more than 20 dB down) with no repeated samples (a
    command held over several samples repeats them). The fit then depends on the truth:
    ``identify`` simulates a held input unless the sidecar says ``"intersample": "bl"``.
    """
    from .arx import excited_band

    if record.intersample != "zoh":
        return None
    u = np.asarray(record.u, dtype=float)
    if u.size < 64 or np.ptp(u) == 0:
        return None
    repeats = float(np.mean(np.diff(u) == 0))
    band = excited_band(u, fs_hz=record.fs_hz)
    nyq = record.fs_hz / 2
    if band is None or repeats > _HELD_REPEAT_FRACTION or band[1] > _SMOOTH_BAND_FRACTION * nyq:
        return None
    return (f"the input '{record.input}' is smooth and band-limited (its spectrum is 20 dB down above {band[1]:.3g} Hz, "
            f"Nyquist {nyq:g} Hz) and never holds a value: if it is not a command held by a DAC at the sample clock, "
            "set \"intersample\": \"bl\" (or \"foh\") in the sidecar; zoh is assumed")
