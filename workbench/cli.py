"""The ``workbench`` command line.

Every user error (bad file, bad option, refused overwrite) is one line on stderr and
exit code 2; a failed experiment in ``run all`` is exit code 1.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import sys
from pathlib import Path

from .errors import WorkbenchError

__all__ = ["main", "build_parser"]


def _positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _seed(text: str) -> int:
    """argparse type: a whole number >= 0 (a seed, a sample count)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _band(values) -> tuple[float, float] | None:
    if values is None:
        return None
    lo, hi = values
    if not lo < hi:
        raise WorkbenchError(f"--band needs LO < HI, got {lo:g} {hi:g}")
    return (lo, hi)


def _warn(message: str) -> None:
    """One line on stderr starting ``warning:``: a result the workbench cannot fully stand behind."""
    print("warning: " + " ".join(str(message).split()), file=sys.stderr)


#: The library's keyword -> this command's flag, for the messages of ``identify`` and ``track``
#: (the library names its keywords, never a flag; the command line says it in flags).
_FLAGS = {"stiffness_nm_per_rad": "--stiffness", "spring_n_per_m": "--spring", "input_gain_nm_per_a": "--input-gain",
          "no_stiffness": "--no-stiffness", "band_hz": "--band", "input_delay_s": "--delay"}
_FLAG_WORDS = re.compile(r"(?<![\w.])(" + "|".join(_FLAGS) + r")(?![\w])")


def _in_flags(text: str) -> str:
    """``text`` with the library's keyword names replaced by the command's flags."""
    return _FLAG_WORDS.sub(lambda m: _FLAGS[m.group(1)], text)


@contextlib.contextmanager
def _flag_words():
    """A library error raised inside names the command's flags, not the library's keywords."""
    try:
        yield
    except WorkbenchError as exc:
        raise type(exc)(_in_flags(exc.problem), path=exc.path) from None


# Plausible ranges of the physical knowns (SI), checked at parse time so that a slip of the
# exponent fails at once instead of mapping to a nonsense inertia. Wide on purpose: any drive
# of this class fits (the knee's springs are 70.6e3 and 180e3 N/m, its gain 0.3957 N·m/A; the
# EMPS, read with --input-gain as a force constant, has 35 N/V).
SPRING_RANGE_N_PER_M = (1e3, 1e8)
INPUT_GAIN_RANGE = (1e-4, 1e4)


def _in_range(text: str, lo: float, hi: float, unit: str, why: str = "") -> float:
    v = _positive(text)
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(f"{v:g} {unit} is not physical for this rig (plausible: {lo:.4g} to {hi:.4g} "
                                         f"{unit}{why})")
    return v


def _spring(text: str) -> float:
    """argparse type: a measure-spring stiffness, N/m, in :data:`SPRING_RANGE_N_PER_M`."""
    return _in_range(text, *SPRING_RANGE_N_PER_M, "N/m")


def _stiffness(text: str) -> float:
    """argparse type: a reflected stiffness, N·m/rad: the spring range reflected to the motor domain."""
    from .params import reflected_stiffness

    lo, hi = SPRING_RANGE_N_PER_M
    return _in_range(text, reflected_stiffness(lo), reflected_stiffness(hi), "N·m/rad",
                     f": a spring of {lo:g} to {hi:g} N/m in series with the cable stiffness")


def _input_gain(text: str) -> float:
    """argparse type: a current-to-torque (or volt-to-force) gain in :data:`INPUT_GAIN_RANGE`."""
    return _in_range(text, *INPUT_GAIN_RANGE, "N·m/A")


def _record_warnings(rec, args) -> None:
    """Checks of a record just read, before any work: a ``warning:`` line per finding, refusals as one-line errors.

    ``args.command`` decides: ``info`` only warns; ``identify``, ``track`` and ``retune`` refuse
    a constant input and a ``--band`` above Nyquist; ``retune`` refuses a clipped record
    (unless ``--force``) and one whose units contradict current (A) -> LVDT (m).
    """
    from ._checks import band_pair
    from .data import clipping, excitation_problem, unit_mismatch
    from .matfile import mat_variables_line
    from .errors import DataError

    cmd, path = args.command, args.data
    problem = excitation_problem(rec)
    if problem is not None:
        if cmd == "info":
            _warn(f"{path}: {problem}")
        else:
            raise DataError(problem, path=path)
    if getattr(args, "band", None) is not None:
        try:
            band_pair(_band(args.band), fs_hz=rec.fs_hz, name="--band")
        except ValueError as exc:
            raise DataError(str(exc), path=path) from None
    mapping = cmd == "retune" or any(getattr(args, k, None) is not None for k in ("spring", "stiffness", "input_gain"))
    if mapping:
        # retune and the SOPDT mapping go from current to the LVDT; the physical model to a position
        retune_like = cmd == "retune" or getattr(args, "model", "sopdt") == "sopdt"
        missing, wrong = unit_mismatch(rec, input_units=("A",), output_units=("m",) if retune_like else ("m", "rad"))
        need = "input in A and output in m" + ("" if retune_like else " or rad")
        if wrong and cmd == "retune":
            closed = " (a closed-loop EMPS record)" if rec.meta.get("format") == "EMPS" else ""
            raise DataError(f"not an open-loop knee record{closed}: retune needs the {need}, but "
                            f"{' and '.join(wrong)}", path=path)
        if wrong:
            _warn(f"{path}: the physical mapping assumes the {need}, but {' and '.join(wrong)}")
        if missing:
            hint = "a .mat file carries no units" if Path(path).suffix.lower() == ".mat" else "no 'units' in the sidecar"
            _warn(f"{path}: the physical mapping assumes SI units, the {need}, but {' and '.join(missing)} ({hint})")
    clipped = clipping(rec)
    if clipped and cmd == "retune" and not args.force:
        raise DataError(f"refusing to retune on a clipped record (--force to go on): {clipped[0]}", path=path)
    for w in clipped:
        _warn(f"{path}: {w}")
    if cmd == "identify":
        line = mat_variables_line(rec)
        if line is not None:
            print(f"{path}: {line}")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its default prints the whole usage first)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # argparse takes '-70e3' for an option ("expected one argument"); with exponents a
        # negative number reaches the type check, which says what is wrong with it
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")

    def error(self, message: str):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def _check_outputs(args, *outputs) -> None:
    """Every output of a command checked before any work (see :func:`workbench.files.check_outputs`):
    writable, distinct, and never the record itself or its sidecar."""
    from .data import sidecar_path
    from .files import check_outputs

    data = getattr(args, "data", None)
    protected = () if data is None else (data, sidecar_path(data))
    check_outputs(outputs, force=args.force, protected=protected)


def _cmd_list(args) -> int:
    from .experiments import available

    for e in available():
        print(f"{e.name:22s} {e.title}")
    return 0


def _cmd_run(args) -> int:
    from .experiments import run, run_all

    if args.name == "all":
        if args.out is not None and any(Path(args.out).glob("*.py")):
            raise WorkbenchError("looks like a source directory, not a reports directory", path=args.out)
        outcomes = run_all(reports_dir=args.out or "reports", seed=args.seed, force=args.force,
                           progress=not args.quiet)
        failed = [o for o in outcomes if not o.ok]
        for o in outcomes:
            print(f"{'ok    ' if o.ok else 'FAILED'} {o.name:22s} {o.out_dir / 'report.md' if o.ok else o.error}")
        print(f"wrote {Path(args.out or 'reports') / 'index.md'}")
        return 1 if failed else 0
    outcome = run(args.name, out_dir=args.out, seed=args.seed, force=args.force)
    print(f"wrote {outcome.out_dir / 'report.md'}")
    return 0


def _cmd_dataset(args) -> int:
    from .synth import DATASETS, make_dataset

    if args.list or args.name is None:
        for spec in DATASETS.values():
            print(f"{spec.name:36s} {spec.description}")
        return 0
    for p in make_dataset(args.name, args.out, seed=args.seed, force=args.force):
        print(f"wrote {p}")
    return 0


def _cmd_info(args) -> int:
    from .data import read_any
    from .matfile import mat_variables_line

    rec = read_any(args.data, input=args.input, output=args.output)
    _record_warnings(rec, args)
    print(f"{args.data}: {rec.n_samples} samples at {rec.fs_hz:g} Hz ({rec.n_samples * rec.dt_s:g} s), "
          f"input '{rec.input}', output '{rec.output}', intersample {rec.intersample}")
    def unit(k):  # the SI unit the values are in, and the file's own when it was converted
        si, given = rec.units.get(k, "?"), rec.units_file.get(k)
        return si if given in (None, si) else f"{si}, file: {given}"

    cols = ", ".join(f"{k} [{unit(k)}]" for k in rec.signals)
    print(f"  columns: {cols}")
    if mat_variables_line(rec) is not None:
        print(f"  {mat_variables_line(rec)}")
    if rec.period_samples:
        print(f"  periodic: {rec.n_periods} periods of {rec.period_samples} samples")
    if rec.band_hz:
        print(f"  excitation band: {rec.band_hz[0]:g}-{rec.band_hz[1]:g} Hz")
    if rec.description:
        print(f"  {rec.description}")
    from .data import sidecar_path
    from .ident.validate import intersample_hint

    side = sidecar_path(args.data)
    declared = side.is_file() and '"intersample"' in side.read_text(encoding="utf-8", errors="replace")
    # (a .mat record has no sidecar to declare it in)
    hint = None if declared or Path(args.data).suffix.lower() != ".csv" else intersample_hint(rec)
    if hint is not None:
        print(f"  note: {hint}")
    return 0


def _summary_lines(ident) -> list[str]:
    v = ident.values
    if ident.kind == "sopdt":
        lines = [
            "SOPDT  y/u = b0 / (s^2 + a1 s + a0) * exp(-s*delay)",
            f"  b0      = {v['b0']:.6g} ± {v['b0_ci95']:.2g}",
            f"  a1      = {v['a1']:.6g} ± {v['a1_ci95']:.2g} 1/s",
            f"  a0      = {v['a0']:.6g} ± {v['a0_ci95']:.2g} 1/s^2",
            f"  delay   = {v['delay_s'] * 1e3:.4f} ± {v['delay_s_ci95'] * 1e3:.2g} ms",
            f"  f_n     = {v['natural_frequency_hz']:.4g} Hz, damping ratio {v['damping_ratio']:.4g}",
            f"  fit     = {v['fit_percent']:.2f} % (simulation, after the transient); {v['n_lines']} lines, "
            f"intersample {v['intersample']}; ± are 95 % intervals"
            + ("" if v.get("intervals_trusted", True) else ", NOT TRUSTED (see the warnings)"),
        ]
        if "mass" in v:
            lines += [
                f"physical (motor domain, {v['known']} known):",
                f"  inertia   = {v['mass']:.5g} ± {v.get('mass_ci95', 0):.2g} kg·m^2 (at the cable: {v['mass_cable_kg']:.4g} kg)",
                f"  damping   = {v['damping']:.5g} ± {v.get('damping_ci95', 0):.2g} N·m·s/rad (at the cable: "
                f"{v['damping_cable_ns_per_m']:.4g} N·s/m)",
                f"  stiffness = {v['stiffness']:.5g} ± {v.get('stiffness_ci95', 0):.2g} N·m/rad (measure spring "
                f"{v['spring_n_per_m']:.5g} N/m)",
                f"  gain      = {v['gain']:.5g} ± {v.get('gain_ci95', 0):.2g} N·m/A",
            ]
        return lines
    if ident.kind == "arx":
        return [f"ARX  na={v['na']} nb={v['nb']} nk={v['nk']} (chosen by {v['criterion']})",
                "  a = [" + ", ".join(f"{x:.6g}" for x in v["a"]) + "]",
                "  b = [" + ", ".join(f"{x:.6g}" for x in v["b"]) + "]",
                f"  y = {v['y_offset']:.6g} + q^-nk B/A (u - {v['u_offset']:.6g}); estimator {v['estimator']}, "
                + (f"prefiltered to {v['prefilter_hz'][0]:.3g}-{v['prefilter_hz'][1]:.3g} Hz" if v["prefilter_hz"]
                   else "no prefilter"),
                f"  fit = {v['fit_percent']:.2f} % (simulation, {v['fit_on']}); residual tests on the same data: "
                f"whiteness p = {v['whiteness_p']:.2g}, input independence p = {v['independence_p']:.2g}"]
    if ident.kind == "narx":
        shown = ", ".join(f"{c:+.4g}·{n}" for c, n in zip(v["coefficients"], v["term_names"]))
        return [f"NARX  polynomial degree {v['degree']}, output lags 1..{v['ylag']}, input lags "
                f"{v['xlag'][0]}..{v['xlag'][-1]} (delay {v['nk']} samples estimated); {v['n_terms']} of "
                f"{v['max_terms']} FROLS-ranked terms kept by {v['criterion']}"
                + ("; coefficients refined on the free-run error" if v.get("refined") else ""),
                f"  (normalised: w = (y - {v['y_offset']:.6g}) / {v['y_scale']:.6g}, "
                f"x = (u - {v['u_offset']:.6g}) / {v['u_scale']:.6g}; y/u lags name w/x"
                + "".join(f"; sgn{c['span']}(k) = tanh((w(k) - w(k-{c['span']})) / {c['eps']:.4g})"
                          for c in v.get("friction", [])) + ")",
                f"  w(k) = {shown}",
                f"  fit = {v['fit_percent']:.2f} % (free-run simulation, {v['fit_on']})"]
    lines = ["inverse dynamics  force = M q'' + Fv q' + Fc sign(q')" + (" + K q" if "stiffness" in v else "")
             + " + offset",
             f"  mass     M  = {v['mass']:.6g}", f"  viscous  Fv = {v['damping']:.6g}",
             f"  Coulomb  Fc = {v['coulomb']:.6g}"]
    if "stiffness" in v:
        lines.append(f"  stiffness K = {v['stiffness']:.6g}")
    lines += [f"  offset      = {v['offset']:.6g}", f"  input delay = {v['delay_s'] * 1e3:g} ms (best whole-sample shift)",
              f"  fit = {v['fit_percent']:.2f} % (force, NRMSE)",
              f"  (low-pass {v['cutoff_hz']:g} Hz zero-phase, decimation {v['decimate']})"]
    if v["active_constraints"]:
        lines.append("  positivity constraint active on: " + ", ".join(v["active_constraints"]))
    return lines


#: Records longer than this (samples) get a progress bar on ``identify``, ``retune`` and ``track``.
LONG_RECORD_SAMPLES = 200_000


def _show_progress(args, n_samples: int) -> bool:
    """A progress bar for a long record, unless ``--quiet`` or stderr is not a terminal (a log, a pipe)."""
    return not args.quiet and n_samples > LONG_RECORD_SAMPLES and sys.stderr.isatty()


def _one_blas_thread(func):
    """Run ``func(args)`` with one BLAS thread unless the user set one (before numpy loads, as ``sweep``).

    Identification's linear algebra is tall-skinny QR in cache-sized blocks and small solves,
    which BLAS threads only slow down: on the 2-core test machine, ``identify --model arx`` of
    a 2.6 M-sample record took 2.7 s with one thread and 5.7 s with two (idle), and a
    2.3 M x 33 QR 1.3 s against 5-100 s with two threads under load.
    """
    import functools

    @functools.wraps(func)
    def wrapper(args) -> int:
        from .executors import SINGLE_THREADED_BLAS, environment_defaults

        with environment_defaults(SINGLE_THREADED_BLAS):
            return func(args)
    return wrapper


@_one_blas_thread
def _cmd_identify(args) -> int:
    from .data import read_any
    from .files import atomic_write_json
    from .ident.identify import identify_record

    _check_outputs(args, ("--json", args.json))
    rec = read_any(args.data, input=args.input, output=args.output)
    _record_warnings(rec, args)
    band = _band(args.band)
    if args.model != "arx" and (args.no_prefilter or args.estimator is not None):
        raise WorkbenchError("--no-prefilter and --estimator apply to the arx model")
    narx = dict(ylag=args.ylag, xlag=args.xlag, degree=args.degree, max_terms=args.max_terms)
    if args.model != "narx" and (any(v is not None for v in narx.values()) or args.criterion is not None):
        raise WorkbenchError("--ylag, --xlag, --degree, --max-terms and --criterion apply to the narx model")
    narx["criterion"] = args.criterion or "validation"
    with _flag_words():
        ident = identify_record(rec, model=args.model, band_hz=band,
                                stiffness_nm_per_rad=args.stiffness, spring_n_per_m=args.spring,
                                input_gain_nm_per_a=args.input_gain, no_stiffness=args.no_stiffness,
                                progress=_show_progress(args, rec.n_samples), prefilter=not args.no_prefilter,
                                estimator=args.estimator or "ls", narx=narx if args.model == "narx" else None)
    print(f"{args.data}: {rec.n_samples} samples at {rec.fs_hz:g} Hz, input '{rec.input}', output '{rec.output}'")
    print("\n".join(_summary_lines(ident)))
    for w in ident.warnings:
        _warn(f"{args.data}: {w}")
    if args.json is not None:
        atomic_write_json(args.json, {"model": ident.kind, "data": str(args.data), **ident.values,
                                      "warnings": list(ident.warnings)})
        print(f"wrote {args.json}")
    return 0


def _cmd_validate(args) -> int:
    import json

    from .data import read_any
    from .errors import DataError
    from .files import atomic_write_all, json_bytes
    from .ident.validate import check_model, validate

    from .data import sidecar_path
    from .files import check_outputs

    # the model file is an input too: never written over, even with --force
    check_outputs((("--plot", args.plot), ("--json", args.json)), force=args.force,
                  protected=(args.data, sidecar_path(args.data), args.model))
    try:
        text = Path(args.model).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read the model file ({getattr(exc, 'strerror', None) or exc})", path=args.model) from None
    try:
        saved = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"not a workbench model file (not JSON: {exc.msg} at line {exc.lineno})", path=args.model) from None
    m = check_model(saved, path=args.model)
    rec = read_any(args.data, input=m["input"], output=m["output"])
    _record_warnings(rec, args)
    v = validate(m, rec, init_window=args.init_window, path=args.model)
    unit = rec.units.get(rec.output, "")
    print(f"{args.data}: {m['model']} model from {args.model} simulated {v.driven_by} "
          f"({rec.n_samples} samples at {rec.fs_hz:g} Hz, intersample {rec.intersample})")
    print(f"  fit = {v.fit_percent:.2f} %, rms = {v.rms:.4g} {unit}".rstrip()
          + f" over {v.n_samples} samples after an init window of {v.init_window}")
    for w in v.warnings:
        _warn(f"{args.data}: {w}")
    files = []  # both or neither, atomically
    if args.plot is not None:
        from .report import overlay, png_bytes

        fig, _ = overlay(v.t, v.y, [{"y": v.y_sim, "label": f"{m['model']} (fit {v.fit_percent:.1f} %)"}],
                         init_window=v.init_window, title=f"{Path(args.model).name} on {Path(args.data).name}",
                         y_label=f"{rec.output} ({unit})" if unit else rec.output)
        files.append((args.plot, png_bytes(fig)))
    if args.json is not None:
        files.append((args.json, json_bytes({**v.to_dict(), "model_file": str(args.model), "data": str(args.data)})))
    atomic_write_all(files)
    for flag, path in (("--plot", args.plot), ("--json", args.json)):
        if path is not None:
            print(f"wrote {path}")
    return 0


@_one_blas_thread
def _cmd_retune(args) -> int:
    from .control.retune import retune
    from .data import read_any
    from .files import atomic_write_json

    _check_outputs(args, ("--json", args.json))
    rec = read_any(args.data, input=args.input, output=args.output)
    _record_warnings(rec, args)
    r = retune(rec, spring_n_per_m=args.spring, stiffness_nm_per_rad=args.stiffness,
               progress=_show_progress(args, rec.n_samples))
    v = r.identified
    print(f"{args.data}: identified b0 = {v['b0']:.5g}, a1 = {v['a1']:.5g} 1/s, a0 = {v['a0']:.5g} 1/s^2, "
          f"delay = {v['delay_s'] * 1e3:.3f} ms (fit {v['fit_percent']:.1f} %)")
    print(f"  physical: J = {v['mass']:.5g} kg·m^2, d = {v['damping']:.5g} N·m·s/rad, k = {v['stiffness']:.5g} N·m/rad, "
          f"gain = {v['gain']:.5g} N·m/A")
    print(f"{'':22s}{'old (first build)':>28s}{'retuned':>28s}")
    for name, a, b in (("K", r.old.K[0], r.new.K[0]), ("L", r.old.L[:, 0], r.new.L[:, 0])):
        print(f"  {name:20s}{'[' + ', '.join(f'{x:.5g}' for x in a) + ']':>28s}{'[' + ', '.join(f'{x:.5g}' for x in b) + ']':>28s}")
    print(f"  {'Kdc (N·m/m)':20s}{r.old.Kdc:>28.5g}{r.new.Kdc:>28.5g}")
    print(f"  {'bandwidth (Hz)':20s}{r.old_analysis.bandwidth_hz:>28.4g}{r.new_analysis.bandwidth_hz:>28.4g}")
    print(f"  {'PID kp, ki, kd':20s}{f'{r.old_pid.kp:.4g}, {r.old_pid.ki:.4g}, {r.old_pid.kd:.4g}':>28s}"
          f"{f'{r.new_pid.kp:.4g}, {r.new_pid.ki:.4g}, {r.new_pid.kd:.4g}':>28s}")
    print("  (bandwidths predicted on the identified plant, with its delay)")
    for w in r.warnings:
        _warn(f"{args.data}: {w}")
    if args.json is not None:
        atomic_write_json(args.json, {
            "K": r.new.K[0].tolist(), "L": r.new.L[:, 0].tolist(), "Kdc": r.new.Kdc,
            "bandwidth_hz": r.new_analysis.bandwidth_hz, "identified": v,
            "old": {"K": r.old.K[0].tolist(), "L": r.old.L[:, 0].tolist(), "Kdc": r.old.Kdc,
                    "bandwidth_hz": r.old_analysis.bandwidth_hz},
            "pid": {"kp": r.new_pid.kp, "ki": r.new_pid.ki, "kd": r.new_pid.kd, "ms": r.new_pid.ms},
            "warnings": list(r.warnings),
        })
        print(f"wrote {args.json}")
    return 0


def _count_arg(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


@_one_blas_thread  # the sweep's batched products are tiny: BLAS threads only cost (about 10 % locally)
def _cmd_sweep(args) -> int:
    return _sweep(args)


def _sweep(args) -> int:
    from .controllers import make_controller
    from .sweep import ScenarioSpace, check_sweep_output, load_space, run_sweep, write_sweep

    if args.window is not None and args.window > args.duration:
        raise WorkbenchError(f"--window {args.window:g} s is longer than --duration {args.duration:g} s")
    # flag combinations in flag words (the library says the same in its keywords)
    if args.scheduler is not None and args.executor != "dask":
        raise WorkbenchError("--scheduler needs --executor dask")
    if args.workers is not None and args.executor == "local":
        raise WorkbenchError("--workers applies to the processes and dask executors, not local")
    make_controller(args.controller)  # an unknown name fails at once, before the output checks
    out = check_sweep_output(args.out, force=args.force)  # before the run, not after
    space = load_space(args.scenario_file) if args.scenario_file is not None else ScenarioSpace()
    res = run_sweep(space, n_scenarios=args.scenarios, duration_s=args.duration, controller=args.controller,
                    seed=args.seed, executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                    chunk_scenarios=args.chunk, window_s=args.window, progress=not args.quiet and sys.stderr.isatty(),
                    engine=args.engine)
    given = [("--scheduler", args.scheduler), ("--workers", args.workers), ("--chunk", args.chunk),
             ("--scenario-file", args.scenario_file), ("--window", None if args.window is None else f"{args.window:g}"),
             ("--engine", args.engine)]
    command = (f"workbench sweep --scenarios {args.scenarios} --duration {args.duration:g} --controller {args.controller} "
               f"--seed {args.seed} --executor {args.executor}"
               + "".join(f" {flag} {value}" for flag, value in given if value is not None) + f" --out {args.out}")
    write_sweep(res, out, force=args.force, command=command)
    print("\n".join(res.summary_lines()))
    print(f"wrote {out} ({len(res.rows)} rows) and {out.with_suffix('.json')}")
    return 0


def _cmd_bench(args) -> int:
    import importlib.util
    import os

    # the benchmarks live beside the package in the repository, like experiments/
    env = os.environ.get("WORKBENCH_BENCHMARKS")
    root = Path(env) if env else Path(__file__).resolve().parent.parent / "benchmarks"
    if not (root / "bench.py").is_file():
        raise WorkbenchError("no benchmark driver bench.py here (install the repository with 'pip install -e .' "
                             "or set WORKBENCH_BENCHMARKS)", path=root)
    spec = importlib.util.spec_from_file_location("workbench_benchmarks_driver", root / "bench.py")
    driver = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(driver)
    report = driver.run(out_dir=args.out, quick=args.quick, only=args.only, force=args.force,
                        progress=not args.quiet)
    print(f"wrote {report}")
    return 0


def _cmd_track(args) -> int:
    from .data import read_any
    from .errors import FitError
    from .files import atomic_write_all, json_bytes
    from .online.track import track

    if args.forgetting is not None and not (math.isfinite(args.forgetting) and 0 < args.forgetting < 1):
        raise WorkbenchError(f"--forgetting must lie in (0, 1), got {args.forgetting:g}")
    if args.delay is not None:
        if args.model == "sopdt":
            raise WorkbenchError("--delay applies to the physical model; the sopdt model estimates the delay")
        if not (math.isfinite(args.delay) and args.delay >= 0):
            raise WorkbenchError(f"--delay must be a finite number >= 0 (s), got {args.delay:g}")
    _check_outputs(args, ("--csv", args.csv), ("--json", args.json))  # before the run: a refusal costs nothing
    rec = read_any(args.data, input=args.input, output=args.output)
    _record_warnings(rec, args)
    progress = _show_progress(args, rec.n_samples)
    with _flag_words():
        tr = track(rec, model=args.model, forgetting=args.forgetting, stiffness_nm_per_rad=args.stiffness,
                   spring_n_per_m=args.spring, input_gain_nm_per_a=args.input_gain, no_stiffness=args.no_stiffness,
                   input_delay_s=args.delay, progress=progress, estimator=args.estimator)
    if not tr.excited_fraction > 0:
        raise FitError("the data never excited the parameters (the excitation monitor froze the estimator "
                       "throughout); nothing was estimated", path=args.data)
    print(f"{args.data}: {rec.n_samples} samples at {rec.fs_hz:g} Hz, model {tr.model}, "
          f"{100 * tr.excited_fraction:.1f} % of the samples updated the estimator, "
          f"{tr.microseconds_per_sample:.0f} µs per sample")
    if tr.scales is not None:
        sc, band = tr.scales, tr.scales.band_hz
        print(f"scales: u rms {sc.u_rms:.4g}, y rms {sc.y_rms:.4g}"
              + (f" (band-passed {band[0]:g}-{band[1]:g} Hz)" if band else "")
              + f", nominal b0 {sc.b0:.4g} (built-in knee poles and delay) from the first {sc.window_s:g} s")
    if tr.output_noise_std is not None:
        y_rms = tr.scales.y_rms if tr.scales is not None else float("nan")
        noise = (f"std {tr.output_noise_std:.4g} in the units of y ({100 * tr.output_noise_std / y_rms:.2g} % of the "
                 "band-passed output rms)") if math.isfinite(tr.output_noise_std) else "not estimated"
        print(f"estimator {tr.estimator}; output noise (estimated online, white-equivalent): {noise}")
    elif tr.estimator == "rls":
        _warn("the rls estimator is biased by output noise and gives no intervals (use --estimator iv)")
    elif tr.model == "physical":
        print(f"estimator {tr.estimator} (IDIM-IV: instruments from the current model simulated on the measured input)")
    if tr.input_delay_s is not None:
        if tr.delay_source == "estimated":
            how = f"estimated by identify --model physical's delay search on the first {tr.delay_window_s:g} s"
        else:
            how = "given with --delay" if tr.delay_source == "given" else "from the sidecar's meta.delay_s"
        print(f"input delay: {1e3 * tr.input_delay_s:g} ms ({how})")
    for w in tr.warnings:
        _warn(_in_flags(w))
    units = {"b0": "", "a1": "1/s", "a0": "1/s^2", "delay_s": "s", "mass": "", "damping": "", "coulomb": "",
             "stiffness": "", "offset": ""}
    print("final estimates:")
    ci = tr.intervals or {}
    for k, v in tr.final.items():
        half = ci.get(f"{k}_ci95")
        pm = f" ± {half:.2g}" if half is not None and math.isfinite(half) else ""
        print(f"  {k:10s}= {v:.6g}{pm} {units.get(k, '')}".rstrip())
    if ci:
        print("  (± 95 % intervals from the estimator's covariance over its memory, scaled by the noise)")
    if tr.model == "sopdt" and "mass" in tr.final:
        print("  (mass, damping, stiffness in the motor domain: kg·m^2, N·m·s/rad, N·m/rad)")
    changes = ", ".join(f"{t:.3f}" for t in tr.change_times_s) or "none"
    print(f"detected changes (s): {changes}")
    files = []  # both or neither: a failed second write must not leave the first behind
    if args.csv is not None:
        files.append((args.csv, tr.estimates.to_csv(index=False, float_format="%.10g").encode("utf-8")))
    if args.json is not None:
        assumed = {}
        if tr.scales is not None:
            assumed["scales"] = {"u_rms": tr.scales.u_rms, "y_rms": tr.scales.y_rms, "nominal_b0": tr.scales.b0,
                                 "window_s": tr.scales.window_s}
        if tr.input_delay_s is not None:
            assumed.update(input_delay_s=tr.input_delay_s, delay_source=tr.delay_source)
        if tr.warnings:
            assumed["warnings"] = list(tr.warnings)
        if tr.estimator is not None:
            assumed["estimator"] = tr.estimator
        if tr.output_noise_std is not None:
            assumed.update(output_noise_std=tr.output_noise_std, **dict(tr.intervals or {}))
        files.append((args.json, json_bytes({"model": tr.model, "data": str(args.data), **tr.final,
                                             "change_times_s": list(tr.change_times_s),
                                             "excited_fraction": tr.excited_fraction, **assumed})))
    atomic_write_all(files)
    if args.csv is not None:
        print(f"wrote {args.csv} ({len(tr.estimates)} rows)")
    if args.json is not None:
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="workbench", description="Identification and adaptive control of the LOPES knee joint.")
    p.add_argument("--version", action="version", version=f"workbench {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("list", help="list the experiments")
    s.set_defaults(func=_cmd_list)

    s = sub.add_parser("run", help="run an experiment (or 'all') and write its report")
    s.add_argument("name", help="experiment name (dashes or underscores), or 'all'")
    s.add_argument("--out", type=Path, default=None, help="report directory (default reports/NAME; for 'all', the reports root)")
    s.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    s.add_argument("--force", action="store_true", help="write into a directory the workbench did not create")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("dataset", help="make a built-in synthetic dataset (or 'all') in datasets/")
    s.add_argument("name", nargs="?", default=None, help="dataset name, or 'all'; omit to list them")
    s.add_argument("--out", type=Path, default=Path("datasets"), help="directory (default datasets/)")
    s.add_argument("--seed", type=_seed, default=0)
    s.add_argument("--force", action="store_true", help="overwrite existing files")
    s.add_argument("--list", action="store_true", help="list the datasets")
    s.set_defaults(func=_cmd_dataset)

    s = sub.add_parser("identify", help="identify a model from a record (CSV or .mat, e.g. the EMPS files)")
    s.add_argument("data", type=Path)
    s.add_argument("--model", choices=["sopdt", "arx", "physical", "narx"], default="sopdt")
    s.add_argument("--band", nargs=2, type=_positive, metavar=("LO", "HI"), help="frequency band in Hz (sopdt)")
    s.add_argument("--input", default=None, help="input column (default from the sidecar, else 'u')")
    s.add_argument("--output", default=None, help="output column (default from the sidecar, else 'y')")
    known = s.add_mutually_exclusive_group()
    known.add_argument("--stiffness", type=_stiffness, default=None, metavar="K",
                       help="known reflected stiffness, N·m/rad in the knee's motor domain (sopdt mapping)")
    known.add_argument("--spring", type=_spring, default=None, metavar="N_PER_M",
                       help="known measure spring, N/m; the reflected stiffness follows from the brief's cable and transmissions")
    known.add_argument("--input-gain", type=_input_gain, default=None, metavar="G",
                       help="known current-to-torque gain, N·m/A (sopdt mapping; physical: scales the input)")
    s.add_argument("--no-stiffness", action="store_true", help="physical model without the K q term (rigid joint)")
    s.add_argument("--no-prefilter", action="store_true",
                   help="arx: no prefilter to the excited band (default: band-pass when the band is known or found)")
    s.add_argument("--estimator", choices=["ls", "iv"], default=None,
                   help="arx: least squares (default) or instrumental variables (iv4-like, for output noise)")
    s.add_argument("--ylag", type=_count_arg, default=None, metavar="N", help="narx: output lags 1..N (default 6)")
    s.add_argument("--xlag", type=_count_arg, default=None, metavar="N",
                   help="narx: N input lags from the estimated delay (default 10)")
    s.add_argument("--degree", type=_count_arg, default=None, metavar="D", help="narx: polynomial degree (default 2)")
    s.add_argument("--max-terms", type=_count_arg, default=None, metavar="N",
                   help="narx: terms FROLS ranks (default 30)")
    s.add_argument("--criterion", choices=["validation", "aic", "bic"], default=None,
                   help="narx: how many ranked terms to keep: free-run fit on the held-out part (default), AIC or BIC")
    s.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help="write the estimates as a flat JSON object (what 'workbench validate' reads)")
    s.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    s.add_argument("--quiet", action="store_true", help="no progress bar (shown on a terminal for records over 200 000 samples)")
    s.set_defaults(func=_cmd_identify)

    s = sub.add_parser("validate", help="simulate a saved model (identify --json) free-run on another record and score it")
    s.add_argument("model", type=Path, metavar="MODEL.json")
    s.add_argument("data", type=Path)
    s.add_argument("--init-window", type=_seed, default=None, metavar="N",
                   help="samples not scored at the start (default: until the model's slowest mode decays to 1 %%)")
    s.add_argument("--plot", type=Path, default=None, metavar="PATH.png", help="measured vs simulated output")
    s.add_argument("--json", type=Path, default=None, metavar="PATH", help="write rms, fit_percent, n_samples, ...")
    s.add_argument("--force", action="store_true", help="overwrite existing --plot/--json files")
    s.set_defaults(func=_cmd_validate)

    s = sub.add_parser("retune", help="identify a new open-loop record and redesign LQG and PID with the same weights")
    s.add_argument("data", type=Path)
    known = s.add_mutually_exclusive_group(required=True)
    known.add_argument("--spring", type=_spring, default=None, metavar="N_PER_M", help="the new measure spring, N/m")
    known.add_argument("--stiffness", type=_stiffness, default=None, metavar="K",
                       help="the new reflected stiffness, N·m/rad (motor domain)")
    s.add_argument("--input", default=None, help="input column (default from the sidecar, else 'u')")
    s.add_argument("--output", default=None, help="output column (default from the sidecar, else 'y')")
    s.add_argument("--json", type=Path, default=None, metavar="PATH", help="write K, L, Kdc, bandwidth_hz, identified")
    s.add_argument("--force", action="store_true", help="overwrite an existing --json file; retune a clipped record")
    s.add_argument("--quiet", action="store_true", help="no progress bar (shown on a terminal for records over 200 000 samples)")
    s.set_defaults(func=_cmd_retune)

    s = sub.add_parser("info", help="validate a record (CSV + optional JSON sidecar) and summarise it")
    s.add_argument("data", type=Path)
    s.add_argument("--input", default=None, help="input column (default from the sidecar, else 'u')")
    s.add_argument("--output", default=None, help="output column (default from the sidecar, else 'y')")
    s.set_defaults(func=_cmd_info)

    s = sub.add_parser("sweep", help="Monte-Carlo sweep of the closed-loop knee: one CSV row per scenario")
    s.add_argument("--scenarios", type=_count_arg, default=1000, metavar="N", help="scenarios to draw (default 1000)")
    s.add_argument("--duration", type=_positive, default=10.0, metavar="S", help="simulated seconds each (default 10)")
    s.add_argument("--controller", default="lqg", metavar="NAME",
                   help="a controller of workbench.controllers.CONTROLLERS, designed on the nominal knee (default lqg)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the draw and of the noise (default 0)")
    s.add_argument("--executor", choices=["local", "processes", "dask"], default="local",
                   help="local: one process, batched; processes: the chunks over local cores; dask: a dask cluster")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running dask scheduler (default: start a LocalCluster)")
    s.add_argument("--workers", type=_count_arg, default=None, metavar="N",
                   help="processes or LocalCluster workers (default: the usable cores)")
    s.add_argument("--chunk", type=_count_arg, default=None, metavar="N",
                   help="scenarios per chunk (default: what fits in 512 MiB, at least one chunk per worker)")
    s.add_argument("--scenario-file", type=Path, default=None, metavar="PATH",
                   help="parameter ranges, TOML or JSON (see workbench/sweep.py)")
    s.add_argument("--window", type=_positive, default=None, metavar="S",
                   help="the tracking metrics judge the last S seconds, at most the duration (default 1, or the "
                        "whole run if shorter)")
    s.add_argument("--engine", choices=["kernel", "numpy"], default=None,
                   help="kernel: the compiled loop (an error if it does not run the controller); numpy: the "
                        "reference path (default: the kernel when it runs the controller, else numpy, said in the summary)")
    s.add_argument("--out", type=Path, default=Path("sweep.csv"), metavar="PATH.csv",
                   help="rows as CSV, settings and summary beside it as PATH.json (default sweep.csv)")
    s.add_argument("--force", action="store_true", help="overwrite an existing output")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_sweep)

    s = sub.add_parser("bench", help="run the benchmarks in benchmarks/ and write reports/bench/")
    s.add_argument("--out", type=Path, default=None,
                   help="report directory (default reports/bench; a --quick or --only run: reports/bench-quick or "
                        "reports/bench-partial)")
    s.add_argument("--quick", action="store_true", help="small sizes (a smoke run; the numbers are not the report's)")
    s.add_argument("--only", default=None, metavar="NAMES",
                   help="comma-separated benchmark names (default all; see benchmarks/bench.py)")
    s.add_argument("--force", action="store_true",
                   help="write into a directory the workbench did not create, or a quick/partial run over a full one")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_bench)

    s = sub.add_parser("track", help="run the online estimator over a record as if online (estimates over time)")
    s.add_argument("data", type=Path)
    s.add_argument("--model", choices=["sopdt", "physical"], default="sopdt")
    s.add_argument("--forgetting", type=float, default=None, metavar="F",
                   help="forgetting factor in (0, 1) (default: sopdt 0.998, physical 0.9999)")
    known = s.add_mutually_exclusive_group()
    known.add_argument("--stiffness", type=_stiffness, default=None, metavar="K",
                       help="known reflected stiffness, N·m/rad (sopdt: adds mass, damping, stiffness columns)")
    known.add_argument("--spring", type=_spring, default=None, metavar="N_PER_M", help="known measure spring, N/m (sopdt)")
    known.add_argument("--input-gain", type=_input_gain, default=None, metavar="G",
                       help="known current-to-torque gain, N·m/A (sopdt mapping; physical: scales the input)")
    s.add_argument("--no-stiffness", action="store_true", help="physical model without the K q term (rigid joint)")
    s.add_argument("--estimator", choices=["iv", "rls"], default=None,
                   help="iv (default; instrumental variables, unbiased under output/position noise; sopdt also "
                        "gives the noise level and 95 %% intervals) or rls (equation-error)")
    s.add_argument("--delay", type=float, default=None, metavar="S",
                   help="physical: known delay from the input to the motion, s (default: the sidecar's meta.delay_s, "
                        "else estimated on the first 2 s; sopdt estimates it)")
    s.add_argument("--input", default=None, help="input column (default from the sidecar, else 'u')")
    s.add_argument("--output", default=None, help="output column (default from the sidecar, else 'y')")
    s.add_argument("--csv", type=Path, default=None, metavar="PATH", help="estimates over time, 100 rows per second")
    s.add_argument("--json", type=Path, default=None, metavar="PATH", help="final estimates and detected change times")
    s.add_argument("--force", action="store_true", help="overwrite existing --csv/--json files")
    s.add_argument("--quiet", action="store_true", help="no progress bar (shown on a terminal for records over 200 000 samples)")
    s.set_defaults(func=_cmd_track)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse's usage errors and --help: return the code, don't raise
        return int(exc.code or 0)
    try:
        code = args.func(args)
    except WorkbenchError as exc:
        # an estimator deep in the library knows no file name; the command does, and says it
        data = getattr(args, "data", None)
        where = f"{data}: " if exc.path is None and data is not None else ""
        print(f"workbench: error: {where}{exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("workbench: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


def console() -> None:
    """Console-script entry point: exit with :func:`main`'s code."""
    sys.exit(main())
