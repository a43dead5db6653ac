"""``workbench bench``: run the ``benchmarks/bench_*.py`` files into one report, ``reports/bench/``.

A benchmark is a file ``benchmarks/bench_NAME.py`` defining

* ``TITLE``: one line;
* ``build(report, *, quick, context)``: measure, add a section to the
  :class:`workbench.report.Report`, and put its figures in ``report.results`` under
  plain names. ``context`` is a dict the benchmarks share in run order (the
  physical-limit benchmark reads the throughput benchmark's numbers from it).

Rules every benchmark follows: speed is a *ratio* against a peer measured side by side
in the same process (or the same machine, minutes apart, for subprocess runs); the
answers are checked equal before anything is timed; each timing is the best of a few
repeats after a warm-up run (the first touch of fresh memory is expensive on a VM).

``results.json`` is merged, not replaced: keys an earlier run wrote and this run did not
(another benchmark, or another developer's) are kept. Files beside it, such as
``online.json`` of the online estimator's benchmark, are left alone and read.

``--only`` reruns some benchmarks: the others' sections and figures of the earlier report are
kept (marked so) and their numbers stay in ``results.json``.

A quick or partial run is not the report's: by default it writes ``reports/bench-quick/`` or
``reports/bench-partial/``, and into a directory holding a full run's report only with
``--force``. Every section says the machine and the date it was measured on
(``results.json``: ``sections``), so a merged report never credits one machine with another's
numbers.
``python benchmarks/bench.py [--quick] [--only NAMES] [--out DIR]`` is the same as
``workbench bench``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import re
import sys
import time
from pathlib import Path
from types import ModuleType

# Before numpy loads, as `workbench sweep` does: the simulator's batched products are tiny and
# BLAS threads only slow them down, so the benchmarks measure the setting the sweeps run with.
# (The all-cores matmul of the physical limit runs in a subprocess with the threads it needs.)
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402

from workbench.errors import WorkbenchError  # noqa: E402
from workbench.files import atomic_write_json  # noqa: E402
from workbench.report import MARKER, Report  # noqa: E402

HERE = Path(__file__).resolve().parent
#: Run order; files not listed run after these, by name.
ORDER = ["sim_vs_python_control", "throughput", "physical_limit", "kernel", "executors", "ident", "big_record", "online",
         "validate"]
#: Keys Report.write sets itself; never carried over from an earlier results.json.
_OWN_KEYS = {"generator", "experiment", "command", "seed", "figures"}
#: Files another benchmark may write into the report directory before this driver claims it.
_NEIGHBOURS = {"online.json"}


def available() -> dict[str, Path]:
    """name -> path of every ``bench_*.py``, in run order."""
    found = {p.stem.removeprefix("bench_"): p for p in sorted(HERE.glob("bench_*.py"))}
    order = {n: i for i, n in enumerate(ORDER)}
    return dict(sorted(found.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"workbench_benchmark_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and pickling look modules up by name
    spec.loader.exec_module(module)
    return module


def machine() -> dict:
    """What the numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    import control

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"cpu": cpu, "cores": cores, "python": platform.python_version(), "numpy": np.__version__,
            "python_control": control.__version__, "platform": platform.platform(), "load_average_1min": load}


def _previous(out: Path) -> dict:
    try:
        old = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        return {}
    return {k: v for k, v in old.items() if k not in _OWN_KEYS} if isinstance(old, dict) else {}


ONLINE_TITLE = "Online estimator: per-sample cost"
_KEPT_TITLE = "Kept from an earlier run"
_FIGURE_LINK = re.compile(r"!\[[^\]]*\]\(([^)/]+\.png)\)")


def default_out(*, quick: bool, only: str | None) -> Path:
    """Where a run writes by default: a full run ``reports/bench``, a quick or partial one beside it."""
    return Path("reports") / ("bench-quick" if quick else "bench-partial" if only else "bench")


def _holds_full_run(out: Path) -> bool:
    try:
        old = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(old, dict) and old.get("quick") is False


def _old_sections(out: Path) -> dict[str, str]:
    """Section title -> Markdown body, from an earlier report.md (for benchmarks not rerun)."""
    try:
        md = (out / "report.md").read_text(encoding="utf-8")
    except OSError:
        return {}
    sections = {}
    for part in md.split("\n## ")[1:]:
        title, _, body = part.partition("\n")
        sections[title.strip()] = body
    return sections


def run(*, out_dir: str | Path | None = None, quick: bool = False, only: str | None = None, force: bool = False,
        progress: bool = True) -> Path:
    """Run the benchmarks (``only``: comma-separated names) and write the report; returns report.md's path.

    With ``only``, the other benchmarks' sections and figures of an earlier report are kept
    (marked as such) and their numbers stay in ``results.json``.
    """
    from tqdm import tqdm

    out = Path(out_dir) if out_dir is not None else default_out(quick=quick, only=only)
    benches = available()
    names = list(benches)
    if only:
        names = [n.strip() for n in only.split(",") if n.strip()]
        unknown = [n for n in names if n not in benches]
        if unknown:
            raise WorkbenchError(f"no benchmark named '{unknown[0]}' (available: {', '.join(benches)})")
    if (quick or only) and not force and _holds_full_run(out):
        raise WorkbenchError(f"holds a full benchmark run; a {'quick' if quick else 'partial'} run would replace "
                             "its numbers (pass --force, or write elsewhere)", path=out)
    # a directory holding only a neighbour's file (online.json) is the bench report's to claim
    if out.is_dir() and not (out / MARKER).exists() and not (out / "results.json").exists():
        if {p.name for p in out.iterdir()} <= _NEIGHBOURS and any(out.iterdir()):
            (out / MARKER).write_text("written by the workbench; a rerun may replace this directory's files\n")
    command = "workbench bench" + (" --quick" if quick else "") + (f" --only {only}" if only else "")
    modules = {name: _load(path) for name, path in benches.items()}
    titles = {name: getattr(m, "TITLE", name) for name, m in modules.items()}
    earlier = _previous(out) if out.is_dir() else {}
    old = _old_sections(out) if only and out.is_dir() else {}
    keep = [t for n, t in titles.items() if n not in names and t in old]
    if only and "online" not in names and ONLINE_TITLE in old:
        keep.append(ONLINE_TITLE)
    kept_figures = {f for t in keep for f in _FIGURE_LINK.findall(old[t])}
    if kept_figures:
        # Report.write removes the figures an earlier results.json listed and this run does not
        # make; the kept sections still show theirs, so take them off that list first
        try:
            listed = json.loads((out / "results.json").read_text())
        except (OSError, ValueError):
            listed = None
        if isinstance(listed, dict) and isinstance(listed.get("figures"), list):
            listed["figures"] = [f for f in listed["figures"] if f not in kept_figures]
            atomic_write_json(out / "results.json", listed)
    report = Report("bench", out, title="Benchmarks: simulator speed, throughput, executors, identification",
                    command=command, force=force)
    info = machine()
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    report.text(f"""
{"Every section" if not only else "The sections this command ran (" + ", ".join(names) + ") were"} measured on
{info['cpu']} ({info['cores']} usable cores), Python {info['python']}, numpy {info['numpy']},
python-control {info['python_control']}, on {date}; 1-minute load average {info['load_average_1min']:.2f} at the
start (other work on the machine slows absolute numbers; the ratios are measured side by side). Each section
ends with the machine and date it ran on.
{"**Quick run: small sizes, a smoke test; these are not the report's numbers.**" if quick else ""}
Every timing is the best of several repeats after a warm-up run, and every comparison checks
that the answers agree before it times anything.
""")
    context: dict = {"quick": quick, "out_dir": out, "load": f"{info['load_average_1min']:.2f}"}
    results: dict = {}
    sections: dict = {}
    ran = set()
    bar = tqdm(list(benches), desc="benchmarks", unit="bench", disable=not progress, file=sys.stderr)
    t_all = time.perf_counter()
    for name in bar:
        module, title = modules[name], titles[name]
        if name not in names:
            if title in keep:
                report.section(title)
                report.text(old[title].rstrip() + "\n\n*(kept from an earlier run; not rerun by this command)*")
            continue
        bar.set_postfix_str(name)
        report.section(title)
        if not hasattr(module, "build"):
            report.text(f"`benchmarks/{benches[name].name}` has no `build(report, *, quick, context)`; "
                        "its numbers are not part of this run.")
            continue
        t0 = time.perf_counter()
        report.results = {}
        module.build(report, quick=quick, context=context)
        ran.add(name)
        results.update(report.results)
        results.setdefault("bench_wall_time_s", {})[name] = time.perf_counter() - t0
        sections[name] = {"cpu": info["cpu"], "cores": info["cores"], "date": date, "quick": quick}
        report.text(f"*({name}: {time.perf_counter() - t0:.1f} s on {info['cpu']}, {info['cores']} cores, "
                    f"{date}{', quick sizes' if quick else ''})*")
    if "online" not in ran and not only:
        _online_hook(report, out, results)
    elif ONLINE_TITLE in keep:
        report.section(ONLINE_TITLE)
        report.text(old[ONLINE_TITLE].rstrip() + "\n\n*(kept from an earlier run; not rerun by this command)*")
    carried = {k: v for k, v in earlier.items() if k not in results}
    if isinstance(earlier.get("bench_wall_time_s"), dict):
        results["bench_wall_time_s"] = {**earlier["bench_wall_time_s"], **results.get("bench_wall_time_s", {})}
    if carried and only:
        report.section(_KEPT_TITLE)
        report.text("Not measured by this command, carried over from the previous `results.json`: "
                    + ", ".join(f"`{k}`" for k in sorted(carried)) + ".")
    old_sections = earlier.get("sections") if isinstance(earlier.get("sections"), dict) else {}
    results["sections"] = {**{k: v for k, v in old_sections.items() if k not in sections}, **sections}
    carried.pop("sections", None)
    report.results = {**carried, **results, "machine": info, "quick": quick, "partial": bool(only),
                      "total_wall_time_s": time.perf_counter() - t_all}
    return report.write()


# --- ONLINE ESTIMATOR HOOK ---------------------------------------------------------------------
# The online estimator (workbench/online/, its own issue) is benchmarked by its developer in
# benchmarks/bench_online.py, which writes reports/bench/online.json. If that file defines
# build(report, *, quick, context) it runs above like every benchmark; otherwise this hook
# reports what online.json holds (flat numbers; a per-sample cost under any key containing
# "per_sample"), or says that there is nothing yet.

def _online_hook(report: Report, out: Path, results: dict) -> None:
    path = out / "online.json"
    report.section(ONLINE_TITLE)
    if not path.is_file():
        exists = (HERE / "bench_online.py").is_file()
        report.text(f"""
**Not measured yet.** The online estimator's benchmark {"(`benchmarks/bench_online.py`) exists but has not written"
if exists else "(`benchmarks/bench_online.py`, from the online-estimation issue) does not exist yet, and there is no"}
`reports/bench/online.json`. When it does, this section (the hook `_online_hook` in `benchmarks/bench.py`)
shows its numbers and `results.json` carries them under `online`.
""")
        results["online"] = None
        return
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        report.text(f"`online.json` could not be read ({type(exc).__name__}); no numbers.")
        results["online"] = None
        return
    flat = {}

    def walk(prefix, v):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            flat[prefix] = v

    walk("", data)
    per_sample = {k: v for k, v in flat.items() if "per_sample" in k}
    report.text("From `reports/bench/online.json` (written by the online estimator's own benchmark):")
    report.table([{"quantity": k, "value": v} for k, v in (per_sample or flat).items()])
    results["online"] = data


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="bench.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", default=None)
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args(argv)
    try:
        print(f"wrote {run(out_dir=args.out, quick=args.quick, only=args.only, force=args.force)}")
    except WorkbenchError as exc:
        print(f"bench.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
