"""Finding and running the experiment scripts in ``experiments/``.

An experiment is a short script ``experiments/NAME.py`` (underscores in the file name,
dashes in the command: ``model_reduction.py`` is ``model-reduction``) defining

* ``TITLE``: one line;
* ``build(report, *, seed)``: compose library calls, fill the
  :class:`workbench.report.Report` and set ``report.results``;

and ending with ``if __name__ == "__main__": run_script(__file__)`` so that
``python experiments/NAME.py [--out DIR] [--seed N] [--force]`` works as well as
``workbench run NAME``. The scripts live beside the package in the repository (an
editable install); ``WORKBENCH_EXPERIMENTS`` points elsewhere.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from .errors import WorkbenchError
from .report import Report, check_index, write_index

__all__ = ["ExperimentInfo", "RunOutcome", "experiments_dir", "canonical", "available", "run", "run_all", "run_script"]


@dataclass(frozen=True)
class ExperimentInfo:
    name: str
    title: str
    path: Path


@dataclass(frozen=True)
class RunOutcome:
    name: str
    title: str
    out_dir: Path
    ok: bool
    error: str | None
    results: dict[str, Any]


def experiments_dir() -> Path:
    env = os.environ.get("WORKBENCH_EXPERIMENTS")
    d = Path(env) if env else Path(__file__).resolve().parent.parent / "experiments"
    if not d.is_dir():
        raise WorkbenchError(
            "no experiments directory (install the repository with 'pip install -e .' or set WORKBENCH_EXPERIMENTS)",
            path=d,
        )
    return d


def canonical(name: str) -> str:
    """Experiment names compare with dashes and underscores interchangeable."""
    return name.strip().lower().replace("_", "-").removesuffix(".py")


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"workbench_experiment_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "build") or not hasattr(module, "TITLE"):
        raise WorkbenchError("is not an experiment (needs TITLE and build(report, *, seed))", path=path)
    return module


def available() -> list[ExperimentInfo]:
    """The experiments, in the order they run (the order of ``ORDER``, then by name)."""
    d = experiments_dir()
    infos = []
    for path in sorted(d.glob("*.py")):
        if path.name.startswith("_"):
            continue
        title = ""
        for line in path.read_text().splitlines():
            if line.startswith("TITLE"):
                title = line.split("=", 1)[1].strip().strip("\"'")
                break
        infos.append(ExperimentInfo(name=canonical(path.stem), title=title, path=path))
    order = {n: i for i, n in enumerate(ORDER)}
    return sorted(infos, key=lambda e: (order.get(e.name, len(order)), e.name))


#: Run order of ``workbench run all``: data flows record -> model -> controller -> report.
ORDER = ["model-reduction", "identification", "emps", "lqg-design", "parameter-variation", "spring-change",
         "online-estimation", "online-noise", "adaptive-vs-lqg", "robustness-map"]


def _find(name: str) -> ExperimentInfo:
    want = canonical(name)
    for e in available():
        if e.name == want:
            return e
    names = ", ".join(e.name for e in available())
    raise WorkbenchError(f"no experiment named '{name}' (available: {names})")


def run(name: str, *, out_dir: str | Path | None = None, seed: int = 0, force: bool = False,
        command: str | None = None) -> RunOutcome:
    """Run one experiment and write its report; errors propagate."""
    info = _find(name)
    module = _load(info.path)
    out = Path(out_dir) if out_dir is not None else Path("reports") / info.name
    cmd = command or f"workbench run {info.name}" + (f" --seed {seed}" if seed else "")
    report = Report(info.name, out, title=module.TITLE, command=cmd, seed=seed, force=force)
    module.build(report, seed=seed)
    report.write()
    return RunOutcome(name=info.name, title=module.TITLE, out_dir=out, ok=True, error=None, results=report.results)


def run_all(*, reports_dir: str | Path = "reports", seed: int = 0, force: bool = False, progress: bool = True) -> list[RunOutcome]:
    """Run every experiment into ``reports_dir/NAME`` and write ``reports_dir/index.md``.

    A failing experiment does not stop the others; its error is kept in the outcome.
    """
    from tqdm import tqdm

    root = Path(reports_dir)
    check_index(root, force=force)  # before hours of work, not after
    infos = available()
    outcomes = []
    bar = tqdm(infos, desc="experiments", unit="exp", disable=not progress, file=sys.stderr)
    for info in bar:
        bar.set_postfix_str(info.name)
        try:
            outcomes.append(run(info.name, out_dir=root / info.name, seed=seed, force=force,
                                command="workbench run all" + (f" --seed {seed}" if seed else "")))
        except WorkbenchError as exc:
            outcomes.append(RunOutcome(info.name, info.title, root / info.name, False, str(exc), {}))
        except Exception as exc:  # a bug in one experiment must not hide the others' results
            traceback.print_exc()
            outcomes.append(RunOutcome(info.name, info.title, root / info.name, False, f"{type(exc).__name__}: {exc}", {}))
    write_index(root, [{"name": o.name, "title": o.title, "dir": o.out_dir,
                        "status": "ok" if o.ok else f"failed: {o.error}"} for o in outcomes], force=force)
    return outcomes


def run_script(script: str) -> None:
    """Entry point of ``python experiments/NAME.py``."""
    name = canonical(Path(script).stem)
    parser = argparse.ArgumentParser(prog=Path(script).name, description=f"Run the {name} experiment.")
    parser.add_argument("--out", type=Path, default=None, help=f"report directory (default reports/{name})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="write into a directory the workbench does not own")
    args = parser.parse_args()
    try:
        outcome = run(name, out_dir=args.out, seed=args.seed, force=args.force,
                      command=f"python experiments/{Path(script).name}" + (f" --seed {args.seed}" if args.seed else ""))
    except WorkbenchError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"wrote {outcome.out_dir / 'report.md'}")
