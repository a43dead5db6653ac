"""The baseline-control studies: the computations behind the control experiments.

Each study runs the simulations and analyses of one experiment and returns a frozen result;
the scripts in ``experiments/`` only draw and write them up.

robustness_map       status and RMS error of fixed controllers over friction × stiffness and × delay
lqg_study            the report's LQG (and the PID) analysed, and tracking on the nonlinear knee
parameter_variation  borders of each fixed controller, and the error along each variation
spring_change        the old LQG on the new spring, re-identification and the retuned design
model_reduction      the 4th-order two-domain model against its 2nd-order reductions; the cable-side damping moved to the knee side
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .. import params as wp
from .. import plant
from ..params import DT_S, KneeParams
from ..signals import smooth_step
from ..sim import Controller, Feedforward, SimResult, knee_plant
from .analysis import LoopAnalysis, analyse_loop
from .lqg import LqgController, LqgDesign, fused_lqg, report_lqg
from .pid import PidController, PidGains, max_sensitivity, pid_simc, pid_ss
from .retune import Retune, retune
from .robustness import (VARIATIONS, Border, TrackingMetrics, find_borders, simulate_loop, sine_reference,
                         tracking_metrics, vary)

__all__ = ["SINE_LABEL", "STATUS", "AMPLITUDE_BAND", "MapSlice", "RobustnessMap", "robustness_map", "delay_bracketed",
           "LoopRuns", "LqgStudy", "lqg_study", "fixed_controllers", "ErrorCurve", "ParameterVariation", "parameter_variation",
           "SpringCase", "SpringChange", "spring_change", "ReductionCase", "ModelReduction", "model_reduction",
           "reduction_error_db"]

_SINE = inspect.signature(sine_reference).parameters
#: the test motion every study tracks, as the prose names it (read from sine_reference's defaults, which the studies use)
SINE_LABEL = f"{_SINE['amplitude_m'].default * 1e3:g} mm {_SINE['frequency_hz'].default:g} Hz sine"
#: map cell status, by code 0, 1, 2
STATUS = ("unstable", "stable, does not track", "tracks")
#: RMS(y)/RMS(r) a tracking run must lie in (the criterion of workbench.control.robustness)
AMPLITUDE_BAND = (0.5, 2.0)


def _max_or_none(v):
    return float(v.max()) if v.size else None


# --- robustness map ------------------------------------------------------------------------------

@dataclass(frozen=True)
class MapSlice:
    """One controller over Coulomb factor × one second parameter (``y_name``).

    ``status`` and ``rms_error_m`` are (len(ys), len(coulomb_factors)); status codes index
    :data:`STATUS`. The borders are along the nominal lines of the map (``None``: nowhere).
    """

    controller: str
    axis: str
    y_name: str
    coulomb_factors: np.ndarray
    ys: np.ndarray
    y_nominal: float
    status: np.ndarray
    rms_error_m: np.ndarray
    nominal_rms_error_m: float
    max_tracking_coulomb_factor_at_nominal: float | None
    tracking_range_at_nominal_friction: tuple[float, float] | None
    smallest_unstable_at_nominal_friction: float | None
    n_unstable: int
    n_unstable_bounded: int
    peak_lvdt_m_unstable_max: float | None
    wall_time_s: float

    @property
    def stable_fraction(self) -> float:
        return float(np.mean(self.status.ravel() > 0))

    @property
    def tracking_fraction(self) -> float:
        return float(np.mean(self.status.ravel() == 2))

    def summary(self) -> dict:
        """The slice's numbers as the report's results.json holds them."""
        rng = self.tracking_range_at_nominal_friction
        return {
            "nominal_rms_error_m": self.nominal_rms_error_m,
            "stable_fraction": self.stable_fraction,
            "tracking_fraction": self.tracking_fraction,
            "max_tracking_coulomb_factor_at_nominal": self.max_tracking_coulomb_factor_at_nominal,
            f"tracking_{self.y_name}_range_at_nominal_friction": list(rng) if rng else None,
            f"smallest_unstable_{self.y_name}_at_nominal_friction": self.smallest_unstable_at_nominal_friction,
            "n_unstable": self.n_unstable, "n_unstable_below_2mm": self.n_unstable_bounded,
            "peak_lvdt_m_unstable_max": self.peak_lvdt_m_unstable_max,
            "n_scenarios": int(self.status.size), "wall_time_s": self.wall_time_s,
        }


@dataclass(frozen=True)
class RobustnessMap:
    """Maps keyed ``f"{controller}_{axis}"`` (axis ``stiffness`` or ``delay``).

    ``pid_delay_margin_s``: the analytic delay margin of the PID loop (design model, exact
    delay) on top of ``design_delay_s``; ``pid_delay_bracketed``: whether the delay map's
    grid brackets it (``None`` without a PID delay map or without an unstable cell).
    """

    maps: Mapping[str, MapSlice]
    controllers: tuple[str, ...]
    params: KneeParams
    duration_s: float
    window_s: float
    tolerance: float
    bounded_peak_m: float
    reference_rms_m: float
    pid_delay_margin_s: float
    pid_delay_bracketed: bool | None
    warnings: tuple[str, ...] = ()


def _grid(nom, x_name, xs, y_name, ys):
    rows = [{**nom, x_name: x, y_name: y} for y in ys for x in xs]
    rows.append(nom)  # the last row: the nominal knee, which sets the tracking yardstick
    return pd.DataFrame(rows)


def _status(rows, nominal_error_m, tolerance):
    tracks = (rows["stable"] & rows["amplitude_ratio"].between(*AMPLITUDE_BAND)
              & (rows["rms_error_m"] <= tolerance * nominal_error_m))
    return np.where(~rows["stable"], 0, np.where(tracks, 2, 1))


def delay_bracketed(first_unstable_s: float, predicted_s: float, delays_s: np.ndarray) -> bool:
    """Whether the grid brackets a predicted stability border: no stable-side grid point beyond it
    and the first unstable point not before it."""
    below = delays_s[delays_s < first_unstable_s]
    return bool((below.size == 0 or below.max() < predicted_s) and predicted_s <= first_unstable_s)


def _map_slice(name, axis, y_name, ys, y_nominal, coulomb_factors, *, duration_s, window_s, tolerance,
               bounded_peak_m, seed):
    from ..sweep import nominal_values, run_scenarios  # sweep builds on this package

    table = _grid(nominal_values(), "coulomb_factor", coulomb_factors, y_name, ys)
    res = run_scenarios(table, controller=name, duration_s=duration_s, window_s=window_s, seed=seed)
    rows = res.rows
    nominal_error = float(rows["rms_error_m"].iloc[-1])
    grid_rows = rows.iloc[:-1]
    status = _status(grid_rows, nominal_error, tolerance).reshape(len(ys), coulomb_factors.size)
    unstable = grid_rows[~grid_rows["stable"].to_numpy()]
    # the envelope test also flags irregular stick-slip; how far the flagged runs went tells them apart
    bounded = unstable["peak_lvdt_m"] < bounded_peak_m
    along_coulomb = status[int(np.argmin(np.abs(ys - y_nominal)))]
    along_y = status[:, int(np.argmin(np.abs(coulomb_factors - 1.0)))]
    tracking_ys = ys[along_y == 2]
    return MapSlice(
        controller=name, axis=axis, y_name=y_name, coulomb_factors=coulomb_factors, ys=ys, y_nominal=y_nominal,
        status=status, rms_error_m=grid_rows["rms_error_m"].to_numpy().reshape(status.shape),
        nominal_rms_error_m=nominal_error,
        max_tracking_coulomb_factor_at_nominal=_max_or_none(coulomb_factors[along_coulomb == 2]),
        tracking_range_at_nominal_friction=(float(tracking_ys.min()), float(tracking_ys.max()))
        if tracking_ys.size else None,
        smallest_unstable_at_nominal_friction=float(ys[along_y == 0].min()) if np.any(along_y == 0) else None,
        n_unstable=int(len(unstable)), n_unstable_bounded=int(bounded.sum()),
        peak_lvdt_m_unstable_max=float(unstable["peak_lvdt_m"].max()) if len(unstable) else None,
        wall_time_s=res.wall_time_s)


def robustness_map(*, coulomb_factors: Sequence[float], springs_n_per_m: Sequence[float], delays_s: Sequence[float],
                   controllers: Sequence[str] = ("lqg", "pid"), duration_s: float = 3.0, window_s: float = 1.0,
                   tolerance: float = 1.5, bounded_peak_m: float = 2e-3, seed: int = 0) -> RobustnessMap:
    """Fixed controllers (designed once on the retuned build) over two 2-D grids of the nonlinear knee.

    Parameters
    ----------
    coulomb_factors : Coulomb (and break-away) friction factors, the maps' x axis.
    springs_n_per_m, delays_s : the y axes of the stiffness and the delay map.
    controllers : names in :data:`workbench.controllers.CONTROLLERS`.
    duration_s, window_s : run length and the final window judged (s), on the 1 mm 4 Hz sine.
    tolerance : a cell tracks if stable, RMS(y)/RMS(r) in :data:`AMPLITUDE_BAND` and its RMS error
        at most ``tolerance`` × the same controller's error on the nominal knee.
    bounded_peak_m : an unstable cell whose LVDT stays below this is counted as bounded (stick-slip).
    seed : noise seed.

    Returns
    -------
    RobustnessMap
    """
    from ..controllers import CONTROLLERS
    from ..sweep import nominal_values

    p = wp.retuned_build()
    nom = nominal_values(p)
    xs = np.asarray(coulomb_factors, dtype=float)
    axes = {"stiffness": ("spring_stiffness_n_per_m", np.asarray(springs_n_per_m, dtype=float)),
            "delay": ("delay_s", np.asarray(delays_s, dtype=float))}
    names = tuple(c for c in controllers if c in CONTROLLERS)
    maps = {f"{name}_{axis}": _map_slice(name, axis, y_name, ys, nom[y_name], xs, duration_s=duration_s,
                                         window_s=window_s, tolerance=tolerance, bounded_peak_m=bounded_peak_m,
                                         seed=seed)
            for axis, (y_name, ys) in axes.items() for name in names}
    margin_s = analyse_loop(plant.second_order(p), pid_ss(pid_simc(wp.reduce(p).sopdt()),
                                                          output_scale=p.torque_per_amp_nm),
                            delay_s=p.delay_s).delay_margin_s
    pid_d = maps.get("pid_delay")
    first = pid_d.smallest_unstable_at_nominal_friction if pid_d else None
    bracketed = None if first is None else delay_bracketed(first, margin_s + p.delay_s, axes["delay"][1])
    ref = sine_reference(duration_s=duration_s)
    return RobustnessMap(maps=maps, controllers=names, params=p, duration_s=duration_s, window_s=window_s,
                         tolerance=tolerance, bounded_peak_m=bounded_peak_m,
                         reference_rms_m=float(np.sqrt(np.mean(ref ** 2))),
                         pid_delay_margin_s=margin_s, pid_delay_bracketed=bracketed)


# --- LQG design ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class LoopRuns:
    """One controller on the nonlinear knee: the sine and the step run, the sine's metrics, and
    the step's final error (mean over its last 200 samples minus the step's height, m)."""

    sine: SimResult
    step: SimResult
    metrics: TrackingMetrics
    step_final_error_m: float


@dataclass(frozen=True)
class LqgStudy:
    """The report's LQG (LVDT only and fused with the encoder) and the SIMC PID on the retuned build.

    ``analyses``: ``lqg`` (2nd-order plant), ``lqg_4th`` (4th-order plant), ``fused``, ``pid``, all
    with the exact delay. ``runs``: controller label -> :class:`LoopRuns`. ``windows``: the sine's
    steady-state and the step's sample slices; ``lqg_spread``: per window, the largest difference
    between any two LQG variants, (LVDT m, torque N·m).
    """

    params: KneeParams
    design: LqgDesign
    fused: LqgDesign
    pid: PidGains
    analyses: Mapping[str, LoopAnalysis]
    reference: np.ndarray
    step_reference: np.ndarray
    runs: Mapping[str, LoopRuns]
    windows: Mapping[str, slice]
    lqg_spread: Mapping[str, tuple[float, float]]
    step_amplitude_m: float
    step_rise_s: float

    @property
    def max_loop_gain(self) -> float:
        return float(np.max(np.abs(self.analyses["lqg"].loop_gain)))


def _lqg_controllers(p, design, fused, gains):
    red = wp.reduce(p)
    common = dict(dt_s=DT_S, delay_s=p.delay_s, torque_per_amp_nm=p.torque_per_amp_nm,
                  torque_limit_nm=p.torque_limit_nm)
    return {
        "open loop (inverse DC gain)": lambda: Feedforward(1 / red.sopdt().dc_gain),
        "LQG, delay predicted": lambda: LqgController(design, delay_compensation="predict", **common),
        "LQG, delay ignored (as if none)": lambda: LqgController(design, delay_compensation="none", **common),
        "LQG + encoder, delay predicted": lambda: LqgController(fused, delay_compensation="predict", **common),
        "PID (SIMC, Ms 1.4)": lambda: PidController(gains, dt_s=DT_S, u_limit=p.torque_limit_nm / p.torque_per_amp_nm),
    }


def _window(w_s):
    return slice(int(round(w_s[0] / DT_S)), int(round(w_s[1] / DT_S)))


def lqg_study(*, duration_s: float = 3.0, step_amplitude_m: float = 1e-3, step_start_s: float = 0.5,
              step_rise_s: float = 0.05, sine_window_s: tuple[float, float] = (2.0, 2.6),
              step_window_s: tuple[float, float] = (0.3, 1.5), seed: int = 0) -> LqgStudy:
    """Analyse the report's LQG and the SIMC PID on the retuned build and run each on the nonlinear knee.

    Parameters
    ----------
    duration_s : length of the sine and the step runs (s).
    step_amplitude_m, step_start_s, step_rise_s : the smoothed step reference.
    sine_window_s, step_window_s : (start, end) of the windows the LQG variants are compared over (s).
    seed : noise seed.

    Returns
    -------
    LqgStudy
    """
    p = wp.retuned_build()
    d, fused = report_lqg(p), fused_lqg(p)
    gains = pid_simc(wp.reduce(p).sopdt())
    s2, s4 = plant.second_order(p), plant.fourth_order(p)
    analyses = {
        "lqg": analyse_loop(s2, d.controller_ss(), delay_s=p.delay_s),
        "lqg_4th": analyse_loop(s4, d.controller_ss(), delay_s=p.delay_s),
        "pid": analyse_loop(s2, pid_ss(gains, output_scale=p.torque_per_amp_nm), delay_s=p.delay_s),
        "fused": analyse_loop(s2, fused.controller_ss(), delay_s=p.delay_s, outputs=("lvdt", "encoder")),
    }
    ref = sine_reference(duration_s=duration_s)
    t = np.arange(ref.size) * DT_S
    step = smooth_step(t, amplitude=step_amplitude_m, t_start_s=step_start_s, rise_s=step_rise_s)
    runs = {}
    for name, make in _lqg_controllers(p, d, fused, gains).items():
        res = simulate_loop(knee_plant(p), make(), ref, seed=seed)
        res_step = simulate_loop(knee_plant(p), make(), step, seed=seed)
        final = res_step.output("lvdt", measured=False)[0, -200:].mean() - step_amplitude_m
        runs[name] = LoopRuns(sine=res, step=res_step, metrics=tracking_metrics(res), step_final_error_m=float(final))
    windows = {"sine_tracking": _window(sine_window_s), "step": _window(step_window_s)}
    lqg_names = [n for n in runs if n.startswith("LQG")]
    spread = {}
    for key, sl in windows.items():
        which = [getattr(runs[n], "sine" if key == "sine_tracking" else "step") for n in lqg_names]
        y = np.array([r.output("lvdt", measured=False)[0, sl] for r in which])
        u = np.array([r.torque_nm[0, sl] for r in which])
        spread[key] = (float(np.max(y.max(0) - y.min(0))), float(np.max(u.max(0) - u.min(0))))
    return LqgStudy(params=p, design=d, fused=fused, pid=gains, analyses=analyses, reference=ref, step_reference=step,
                    runs=runs, windows=windows, lqg_spread=spread, step_amplitude_m=step_amplitude_m,
                    step_rise_s=step_rise_s)


# --- parameter variation -------------------------------------------------------------------------

@dataclass(frozen=True)
class ErrorCurve:
    """One controller along one variation: the values ``x`` (as :func:`vary` takes them), the RMS
    error (m) and whether each run was stable."""

    x: np.ndarray
    rms_error_m: np.ndarray
    stable: np.ndarray


@dataclass(frozen=True)
class ParameterVariation:
    """Borders of fixed controllers (``lqg``, ``pid``, ``open_loop``) on the retuned build.

    ``borders``/``stability``: controller -> variation -> :class:`Border` (tracking, stability
    alone); ``curves``: variation -> controller -> :class:`ErrorCurve`; ``friction_runs``:
    (case, controller) -> run, the cases ``nominal`` and ``both`` (friction scaled by
    ``friction_factor``); ``pid_delay_margin_s``: the PID loop's analytic delay margin.
    """

    params: KneeParams
    borders: Mapping[str, Mapping[str, Border]]
    stability: Mapping[str, Mapping[str, Border]]
    curves: Mapping[str, Mapping[str, ErrorCurve]]
    friction_factor: float
    friction_runs: Mapping[tuple[str, str], SimResult]
    reference: np.ndarray
    pid_delay_margin_s: float
    duration_s: float
    window_s: float
    tolerance: float
    iterations: int

    @property
    def lqg_always_stable(self) -> bool:
        """No stability search of the LQG found a failure (every border a lower bound)."""
        return all(not np.isfinite(v.failed_at) for v in self.stability["lqg"].values())

    @property
    def n_unstable(self) -> dict[str, int]:
        """Unstable runs along the curves, keyed ``f"{controller}_{variation}"``."""
        return {f"{c}_{var}": int((~e.stable).sum()) for var, per in self.curves.items() for c, e in per.items()}


def fixed_controllers(p: KneeParams) -> dict[str, Callable[[], Controller]]:
    """Factories of the report's LQG (delay predicted), the SIMC PID and the inverse-DC-gain feedforward on ``p``."""
    red = wp.reduce(p)
    d = report_lqg(p)
    g = pid_simc(red.sopdt())
    return {
        "lqg": lambda: LqgController(d, dt_s=DT_S, delay_s=p.delay_s, torque_per_amp_nm=p.torque_per_amp_nm,
                                     torque_limit_nm=p.torque_limit_nm, delay_compensation="predict"),
        "pid": lambda: PidController(g, dt_s=DT_S, u_limit=p.torque_limit_nm / p.torque_per_amp_nm),
        "open_loop": lambda: Feedforward(1 / red.sopdt().dc_gain),
    }


def parameter_variation(*, grids: Mapping[str, Sequence[float]], names: Sequence[str] = tuple(VARIATIONS),
                        friction_factor: float = 2.2, duration_s: float = 3.0, window_s: float = 1.0,
                        tolerance: float = 1.5, iterations: int = 12, seed: int = 0) -> ParameterVariation:
    """Border searches (tracking, and stability alone) and error curves of the fixed controllers.

    Parameters
    ----------
    grids : variation -> values, for the error curves.
    names : the variations searched (:data:`workbench.control.robustness.VARIATIONS`).
    friction_factor : the "both" friction rise of the friction runs (open loop and LQG).
    duration_s, window_s, tolerance, iterations : as :func:`workbench.control.robustness.find_borders`;
        the curves and friction runs use the same sine of ``duration_s``.
    seed : noise seed.

    Returns
    -------
    ParameterVariation
    """
    p = wp.retuned_build()
    makers = fixed_controllers(p)
    opts = dict(names=tuple(names), duration_s=duration_s, window_s=window_s, tolerance=tolerance,
                iterations=iterations, seed=seed)
    borders = {name: find_borders(p, make, **opts) for name, make in makers.items()}
    stability = {name: find_borders(p, make, criterion="stable", **opts) for name, make in makers.items()}
    pid_dm = analyse_loop(plant.second_order(p), pid_ss(pid_simc(wp.reduce(p).sopdt()),
                                                        output_scale=p.torque_per_amp_nm),
                          delay_s=p.delay_s).delay_margin_s
    ref = sine_reference(duration_s=duration_s)
    both = vary(p, "both", friction_factor)
    runs = {(label, cname): simulate_loop(knee_plant(params), makers[cname](), ref, seed=seed)
            for label, params in (("nominal", p), ("both", both)) for cname in ("open_loop", "lqg")}
    curves = {}
    for var, xs in grids.items():
        xs = np.asarray(xs, dtype=float)
        plist = [vary(p, var, x) for x in xs]
        curves[var] = {}
        for cname, make in makers.items():
            m = tracking_metrics(simulate_loop(knee_plant(plist), make(), ref, seed=seed), window_s=window_s)
            curves[var][cname] = ErrorCurve(x=xs, rms_error_m=m.rms_error_m, stable=m.stable)
    return ParameterVariation(params=p, borders=borders, stability=stability, curves=curves,
                              friction_factor=friction_factor, friction_runs=runs, reference=ref,
                              pid_delay_margin_s=pid_dm, duration_s=duration_s, window_s=window_s,
                              tolerance=tolerance, iterations=iterations)


# --- spring change -------------------------------------------------------------------------------

@dataclass(frozen=True)
class SpringCase:
    """One case of the spring change: the plant the loop runs on, the LQG run and its metrics, the
    LQG loop analysed on the plant's true reduced model (with the delay), and the PID's metrics."""

    params: KneeParams
    design: LqgDesign
    run: SimResult
    metrics: TrackingMetrics
    analysis: LoopAnalysis
    pid_metrics: TrackingMetrics


@dataclass(frozen=True)
class SpringChange:
    """The first build's controllers on the retuned knee, and the retune from a simulated multisine.

    ``cases``: ``before`` (old controller, old knee), ``after_old_controller`` (old controller, new
    knee), ``after_retuned`` (retuned controller, new knee). ``dc_ratio``: the new reduced model's
    DC gain c/k over the old one's. ``pid_ms``: the old PID's maximum sensitivity on the new knee
    and the bound the retuned one was designed to. ``same_motion_m``: the largest LVDT difference
    before / after retuning over ``window``; ``same_torque_nm``: the largest torque difference of the
    old controller on the two knees over ``window``.
    """

    old_params: KneeParams
    new_params: KneeParams
    retune: Retune
    cases: Mapping[str, SpringCase]
    reference: np.ndarray
    dc_ratio: float
    pid_ms: Mapping[str, float]
    window: slice
    same_motion_m: float
    same_torque_nm: float
    band_hz: tuple[float, float]
    warnings: tuple[str, ...] = ()


def _lqg_on(design, p, gain):
    return LqgController(design, dt_s=DT_S, delay_s=p.delay_s, torque_per_amp_nm=gain,
                         torque_limit_nm=p.torque_limit_nm, delay_compensation="predict")


def spring_change(*, duration_s: float = 3.0, window_s: tuple[float, float] = (2.0, 2.6),
                  band_hz: tuple[float, float] = (5.0, 30.0), seed: int = 0,
                  record_options: Mapping | None = None) -> SpringChange:
    """Run the first build's LQG and PID on the retuned knee, retune from a simulated open-loop
    multisine on the new knee (its spring known), and run the retuned ones.

    Parameters
    ----------
    duration_s : length of the 1 mm 4 Hz sine runs (s).
    window_s : (start, end) of the window the coincidences are measured over (s).
    band_hz : the multisine's band (the report's identification experiment).
    seed : seed of the multisine record and of the runs' noise.
    record_options : extra keywords of :func:`workbench.synth.multisine_record` (a shorter record in tests).

    Returns
    -------
    SpringChange
    """
    from .. import synth

    old_p, new_p = wp.first_build(), wp.retuned_build()
    rec = synth.multisine_record(new_p, band_hz=band_hz, seed=seed, **dict(record_options or {}))  # the open-loop experiment
    rt = retune(rec, spring_n_per_m=new_p.spring_stiffness_n_per_m, old_params=old_p)
    ref = sine_reference(duration_s=duration_s)
    gain_old, gain_new = old_p.torque_per_amp_nm, rt.identified["gain"]
    setups = {  # plant, LQG design, the knee it was designed for, torque gain the controllers assume, PID gains
        "before": (old_p, rt.old, old_p, gain_old, rt.old_pid),
        "after_old_controller": (new_p, rt.old, old_p, gain_old, rt.old_pid),
        "after_retuned": (new_p, rt.new, new_p, gain_new, rt.new_pid),
    }
    cases = {}
    for name, (plant_p, design, design_p, gain, pid_gains) in setups.items():
        res = simulate_loop(knee_plant(plant_p), _lqg_on(design, design_p, gain), ref, seed=seed)
        a = analyse_loop(plant.second_order(wp.reduce(plant_p)), design.controller_ss(), delay_s=plant_p.delay_s)
        pid = PidController(pid_gains, dt_s=DT_S, u_limit=plant_p.torque_limit_nm / gain)
        cases[name] = SpringCase(params=plant_p, design=design, run=res, metrics=tracking_metrics(res), analysis=a,
                                 pid_metrics=tracking_metrics(simulate_loop(knee_plant(plant_p), pid, ref, seed=seed)))
    true, old_red = wp.reduce(new_p), wp.reduce(old_p)
    dc_ratio = (true.output_gain_m_per_rad / true.stiffness_nm_per_rad) / (
        old_red.output_gain_m_per_rad / old_red.stiffness_nm_per_rad)
    sl = _window(window_s)

    def lvdt(name):
        return cases[name].run.output("lvdt", measured=False)[0, sl]

    def torque(name):
        return cases[name].run.torque_nm[0, sl]

    return SpringChange(
        old_params=old_p, new_params=new_p, retune=rt, cases=cases, reference=ref, dc_ratio=float(dc_ratio),
        pid_ms={"old_gains_on_new_knee": max_sensitivity(true.sopdt(), rt.old_pid), "retuned_design": rt.new_pid.ms},
        window=sl, same_motion_m=float(np.max(np.abs(lvdt("before") - lvdt("after_retuned")))),
        same_torque_nm=float(np.max(np.abs(torque("before") - torque("after_old_controller")))),
        band_hz=tuple(band_hz), warnings=tuple(rt.warnings))


# --- model reduction -----------------------------------------------------------------------------

@dataclass(frozen=True)
class ReductionCase:
    """One build and knee-side reflection: the 4th-order model, its static and rigid 2nd-order
    reductions, their conditioning, and the largest errors over the band (magnitude dB, phase deg)."""

    params: KneeParams
    s4: object
    s2: object
    s2_rigid: object
    c4: object
    c2: object
    c4_balanced: object
    max_mag_error_db: float
    max_phase_error_deg: float
    max_mag_error_db_rigid: float
    cable_mode_hz: float


@dataclass(frozen=True)
class CableDamping:
    """The 4th-order model with the cable-side mode's damping ratio ``zeta`` against the unchanged 2nd-order one.

    The knee-side damper is dc2 = 2ζ√((S_c+S_m)·M) and the motor-side dc1 is lowered to keep the
    reduced damping d = d_m + dc1·n² + dc2·(s·n)² (s = S_c/(S_c+S_m)): the 2nd-order model, the one
    identified, stays the same. ``dc1_ns_per_m``, ``dc2_ns_per_m`` the dampers; ``poles_hz`` the
    cable-side poles' |λ|/2π (equal for a complex pair); ``real`` both real; ``phase_lag_deg`` the
    lag of the 4th-order model behind the 2nd-order one at the band's upper edge;
    ``max_mag_error_db`` the largest magnitude error over the band.
    """

    zeta: float
    dc1_ns_per_m: float
    dc2_ns_per_m: float
    poles_hz: tuple[float, float]
    real: bool
    phase_lag_deg: float
    max_mag_error_db: float


@dataclass(frozen=True)
class ModelReduction:
    """``cases``: (build label, reflection ``physical``/``report``) -> :class:`ReductionCase`;
    ``main``: the retuned build, physical reflection (the label ``main_build``); ``cable_damping``:
    the main build's cable-side damping moved to the knee side (:func:`cable_damping_cases`): ``assumed``
    (:data:`~workbench.params.CABLE_MODE_DAMPING_RATIO`), ``critical`` (the smallest ζ with real poles,
    absent if none up to the next) and ``knee_side_only`` (dc1 = 0)."""

    builds: Mapping[str, KneeParams]
    cases: Mapping[tuple[str, str], ReductionCase]
    main_build: str
    band_hz: tuple[float, float]
    cable_damping: Mapping[str, CableDamping] = dataclasses.field(default_factory=dict)

    @property
    def main(self) -> ReductionCase:
        return self.cases[(self.main_build, "physical")]


def reduction_error_db(p: KneeParams, f_hz: np.ndarray, *, method: str = "static") -> np.ndarray:
    """20·log10(|H₄|/|H₂|) of the 4th-order model against its 2nd-order reduction ``method``."""
    return 20 * np.log10(np.abs(plant.freqresp(plant.fourth_order(p), f_hz))
                         / np.abs(plant.freqresp(plant.second_order(p, method=method), f_hz)))


def _reduction_case(p, band_hz, n_points):
    s4, s2, s2r = plant.fourth_order(p), plant.second_order(p), plant.second_order(p, method="rigid")
    f = np.linspace(*band_hz, n_points)
    err = 20 * np.log10(np.abs(plant.freqresp(s4, f)) / np.abs(plant.freqresp(s2, f)))
    phase_err = np.degrees(np.abs(np.angle(plant.freqresp(s4, f) / plant.freqresp(s2, f))))
    err_r = 20 * np.log10(np.abs(plant.freqresp(s4, f)) / np.abs(plant.freqresp(s2r, f)))
    cable_mode_hz = np.sqrt((p.cable_stiffness_n_per_m + p.spring_stiffness_n_per_m) / p.knee_side_mass_kg) / (2 * np.pi)
    return ReductionCase(params=p, s4=s4, s2=s2, s2_rigid=s2r, c4=plant.conditioning(s4), c2=plant.conditioning(s2),
                         c4_balanced=plant.conditioning(plant.balanced(s4)), max_mag_error_db=float(np.max(np.abs(err))),
                         max_phase_error_deg=float(phase_err.max()), max_mag_error_db_rigid=float(np.max(np.abs(err_r))),
                         cable_mode_hz=float(cable_mode_hz))


def knee_side_damped(p: KneeParams, zeta: float) -> KneeParams:
    """``p`` with the cable-side mode's damping ratio ``zeta``, the reduced damping d kept (:class:`CableDamping`).

    Parameters
    ----------
    p : KneeParams
        The build.
    zeta : float
        Damping ratio of the cable-side mode, dc2 = 2ζ√((S_c+S_m)·M); dc1 < 0 (ζ above
        :func:`zeta_knee_side_only`) is refused by :class:`~workbench.params.KneeParams`.

    Returns
    -------
    KneeParams
    """
    share = p.cable_stiffness_n_per_m / (p.cable_stiffness_n_per_m + p.spring_stiffness_n_per_m)
    dc2 = 2 * zeta * np.sqrt((p.cable_stiffness_n_per_m + p.spring_stiffness_n_per_m) * p.knee_side_mass_kg)
    dc1 = p.cable_damping_motor_side_ns_per_m + (p.cable_damping_knee_side_ns_per_m - dc2) * share**2
    return dataclasses.replace(p, cable_damping_motor_side_ns_per_m=float(dc1), cable_damping_knee_side_ns_per_m=float(dc2))


def _cable_poles(p: KneeParams) -> np.ndarray:
    """The cable side's two poles of the 4th-order model: the real pair once the mode is overdamped (the
    dominant pair stays complex), else the complex pair farther from the origin."""
    ev = np.linalg.eigvals(plant.fourth_order_matrices(p)[0])
    real = np.abs(ev.imag) <= 1e-9 * np.abs(ev)
    if np.count_nonzero(real) == 2:
        return ev[real].real
    return ev[np.argsort(np.abs(ev))[-2:]]


def zeta_knee_side_only(p: KneeParams) -> float:
    """The cable-side damping ratio at which all of the cable damping sits on the knee side (dc1 = 0)."""
    crit = 2 * np.sqrt((p.cable_stiffness_n_per_m + p.spring_stiffness_n_per_m) * p.knee_side_mass_kg)
    share = p.cable_stiffness_n_per_m / (p.cable_stiffness_n_per_m + p.spring_stiffness_n_per_m)
    return float((p.cable_damping_motor_side_ns_per_m / share**2 + p.cable_damping_knee_side_ns_per_m) / crit)


def zeta_real_poles(p: KneeParams, *, hi: float) -> float | None:
    """The smallest damping ratio (to 1e-6) at which the cable-side poles are real, by bisection up to ``hi``;
    None if they are still complex at ``hi``."""
    def real(z):
        return bool(np.isrealobj(_cable_poles(knee_side_damped(p, z))))

    if not real(hi):
        return None
    lo = 0.0
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if real(mid) else (mid, hi)
    return hi


def cable_damping_cases(p: KneeParams, zetas: Sequence[float], *, band_hz: tuple[float, float] = (5.0, 30.0),
                        n_points: int = 501) -> tuple[CableDamping, ...]:
    """The 4th-order model of ``p`` with each cable-side damping ratio of ``zetas`` (:class:`CableDamping`).

    Parameters
    ----------
    p : KneeParams
        The build (its reduced damping is kept).
    zetas : sequence of float
        Damping ratios of the cable-side mode, at most :func:`zeta_knee_side_only` (dc1 >= 0).
    band_hz : (float, float), optional
        The band of the errors; the phase lag is taken at its upper edge.
    n_points : int, optional
        Frequencies in the band (linear grid).

    Returns
    -------
    tuple of CableDamping
    """
    f = np.linspace(*band_hz, n_points)
    h2 = plant.freqresp(plant.second_order(p), f)
    out = []
    for z in zetas:
        q = knee_side_damped(p, float(z))
        ratio = plant.freqresp(plant.fourth_order(q), f) / h2
        poles = _cable_poles(q)
        out.append(CableDamping(zeta=float(z), dc1_ns_per_m=q.cable_damping_motor_side_ns_per_m,
                                dc2_ns_per_m=q.cable_damping_knee_side_ns_per_m,
                                poles_hz=tuple(sorted(float(v) for v in np.abs(poles) / (2 * np.pi))),
                                real=bool(np.isrealobj(poles)),
                                phase_lag_deg=float(-np.degrees(np.angle(ratio[-1]))),
                                max_mag_error_db=float(np.max(np.abs(20 * np.log10(np.abs(ratio)))))))
    return tuple(out)


def model_reduction(builds: Mapping[str, KneeParams], *, main_build: str, band_hz: tuple[float, float] = (5.0, 30.0),
                    n_points: int = 501) -> ModelReduction:
    """Every build with both knee-side reflections against its 2nd-order reductions over ``band_hz``.

    Parameters
    ----------
    builds : label -> knee parameters.
    main_build : the label of the case the report quotes.
    band_hz : the band the errors are taken over (the report's identification band).
    n_points : frequencies in the band (linear grid).

    Returns
    -------
    ModelReduction
    """
    cases = {(label, refl): _reduction_case(dataclasses.replace(p, knee_reflection=refl), band_hz, n_points)
             for label, p in builds.items() for refl in ("physical", "report")}
    # the assumed cable damping (params.CABLE_MODE_DAMPING_RATIO) moved to the knee side: where the
    # mode turns into real poles, and all of it there (dc1 = 0)
    p = cases[(main_build, "physical")].params
    z_max = zeta_knee_side_only(p)
    z_real = zeta_real_poles(p, hi=z_max)
    zetas = {"assumed": wp.CABLE_MODE_DAMPING_RATIO, "critical": z_real, "knee_side_only": z_max}
    zetas = {k: z for k, z in zetas.items() if z is not None}
    damped = cable_damping_cases(p, list(zetas.values()), band_hz=band_hz, n_points=n_points)
    return ModelReduction(builds=dict(builds), cases=cases, main_build=main_build, band_hz=tuple(band_hz),
                          cable_damping=dict(zip(zetas, damped)))
