"""Mutation testing of one numerical core module against its own tests (mutmut 3).

Usage (from the repository root; slow, not in CI: run before a change to a core module lands)::

    python tools/mutation.py workbench/control/lqg.py            # its own tests, from TESTS below
    python tools/mutation.py workbench/online/rls.py tests/online/test_rls.py --max-children 2

The working tree (tracked and untracked, not ignored files) is copied to a scratch directory,
whose ``[tool.mutmut]`` section is narrowed to the one module and its tests; mutmut runs there,
so the checkout is never touched. Prints the kill rate and the surviving mutants
(``--keep DIR`` keeps the scratch copy: ``cd DIR && mutmut show NAME``).

After adding tests, ``--survivors DIR`` re-tests only the survivors of an earlier ``--keep DIR`` run
against the current tests (copied in afresh): mutants killed before stay killed, so this gives the
new kill rate in a fraction of the time.

``--sample N`` runs a seeded random sample of N of the module's mutants
(``numpy.random.default_rng(SEED).choice(sorted(names), N, replace=False)``, ``--seed``, default 16)
for modules with too many mutants to run whole on shared cores; ``--survivors`` then re-tests
the sample's survivors only.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: Each core module's own fast tests (the mutants are run against these only).
TESTS = {
    "workbench/control/lqg.py": ["tests/control/test_lqg.py", "tests/control/test_lqg_delay.py",
                                 "tests/control/test_lqg_kf.py", "tests/control/test_lqg_properties.py"],
    "workbench/control/lqg_kf.py": ["tests/control/test_lqg_kf.py", "tests/control/test_lqg_properties.py",
                                    "tests/control/test_lqg_kf_properties.py", "tests/adaptive/test_self_tuning_batched.py"],
    "workbench/sim.py": ["tests/test_sim.py", "tests/test_sim_properties.py"],
    "workbench/adaptive/supervisor.py": ["tests/adaptive/test_supervisor.py", "tests/adaptive/test_supervisor_properties.py"],
    "workbench/control/pid.py": ["tests/control/test_pid.py", "tests/control/test_pid_properties.py"],
    "workbench/adaptive/laws.py": ["tests/adaptive/test_laws.py", "tests/adaptive/test_mrac.py",
                                   "tests/adaptive/test_mrac_properties.py"],
    "workbench/adaptive/mrac.py": ["tests/adaptive/test_mrac.py", "tests/adaptive/test_lyapunov.py",
                                   "tests/adaptive/test_mrac_properties.py"],
    "workbench/online/rls.py": ["tests/online/test_rls.py", "tests/online/test_rls_properties.py"],
    "workbench/online/iv.py": ["tests/online/test_iv.py", "tests/online/test_iv_properties.py"],
    "workbench/ident/sopdt.py": ["tests/ident/test_sopdt.py", "tests/ident/test_sopdt_properties.py"],
    "workbench/ident/arx.py": ["tests/ident/test_arx.py", "tests/ident/test_arx_properties.py"],
    "workbench/online/monitor.py": ["tests/online/test_monitor.py", "tests/online/test_monitor_properties.py"],
    "workbench/online/track.py": ["tests/online/test_track.py", "tests/online/test_track_properties.py"],
    "workbench/online/physical.py": ["tests/online/test_physical.py", "tests/online/test_physical_iv.py",
                                     "tests/online/test_physical_properties.py"],
    "workbench/ident/free_decay.py": ["tests/ident/test_physical.py", "tests/ident/test_free_decay_properties.py"],
    "workbench/ident/physical.py": ["tests/ident/test_physical.py", "tests/ident/test_physical_properties.py"],
    "workbench/ident/idim.py": ["tests/ident/test_physical.py", "tests/ident/test_idim_properties.py"],
    "workbench/ident/frf.py": ["tests/ident/test_frf.py", "tests/ident/test_frf_properties.py"],
    "workbench/online/sopdt.py": ["tests/online/test_sopdt.py", "tests/online/test_rls_kernel.py",
                                  "tests/online/test_iv.py", "tests/online/test_sopdt_properties.py",
                                  "tests/online/test_sopdt_batched.py"],
    "workbench/ident/narx.py": ["tests/ident/test_narx.py", "tests/ident/test_narx_friction.py",
                                "tests/ident/test_narx_properties.py"],
    "workbench/control/retune.py": ["tests/control/test_robustness.py", "tests/ident/test_quality.py",
                                    "tests/control/test_retune_properties.py"],
    "workbench/control/analysis.py": ["tests/control/test_stability.py", "tests/control/test_robustness.py",
                                      "tests/control/test_pid.py", "tests/control/test_analysis_properties.py"],
    "workbench/control/robustness.py": ["tests/control/test_robustness.py", "tests/control/test_stability.py",
                                        "tests/control/test_robustness_properties.py"],
}

#: Tests left out of the mutation runs for their time (seconds each); ``-k`` expressions.
SLOW = {
    "workbench/online/rls.py": "not long_poorly_excited",
    "workbench/online/iv.py": "not cli_tracks and not candidate_walks",
    "workbench/ident/sopdt.py": "not (cover_the_truth and 11)",
    "workbench/online/track.py": "not issue_columns_and_rows and not progress_bar",
    "workbench/online/physical.py": "not simulated_emps_like_axis and not over_seeds",
    "workbench/online/sopdt.py": "not (second_process or bank_over_a_long_record or cli_tracks or candidate_walks)",
    "workbench/ident/narx.py": "not weakly_driven",
    "workbench/control/retune.py": "not (simulated_delay_border or widened_intervals)",
    "workbench/control/analysis.py": "not (simulated_delay_border or half_a_second_of_delay_is_stable or self_tuning_rows_that_track)",
    "workbench/control/robustness.py": "not (simulated_delay_border or half_a_second_of_delay_is_stable or self_tuning_rows_that_track)",
}


def _copy_tree(root: Path, dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=root, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for f in filter(None, files):
        src = root / f
        if src.is_file():
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f)


def _narrow_config(pyproject: Path, module: str, tests: list[str], select: str | None) -> None:
    text = pyproject.read_text()
    text = re.sub(r"\n\[tool\.mutmut\]\n(?:(?!\n\[).)*", "", text, flags=re.S)
    copy = ["workbench", "datasets", "docs", "experiments", "benchmarks"]
    text += ("\n[tool.mutmut]\n"
             f"source_paths = {json.dumps([module])}\n"
             f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n"
             f"pytest_add_cli_args = {json.dumps(['-p', 'no:cacheprovider'] + (['-k', select] if select else []))}\n"
             f"also_copy = {json.dumps(copy)}\n")
    pyproject.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", help="path of the module to mutate, e.g. workbench/online/rls.py")
    ap.add_argument("tests", nargs="*", help="test files (default: the module's entry in TESTS)")
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("-k", dest="select", help="pytest -k expression (default: SLOW's entry for the module)")
    ap.add_argument("--keep", type=Path, help="scratch directory to use and keep (default: a temporary one)")
    ap.add_argument("--survivors", type=Path, help="re-test the survivors of an earlier --keep run in this directory")
    ap.add_argument("--sample", type=int, help="run a seeded random sample of this many mutants only")
    ap.add_argument("--seed", type=int, default=16, help="seed of --sample (default 16)")
    a = ap.parse_args(argv)
    root = Path(subprocess.run(["git", "rev-parse", "--show-toplevel"], check=True, capture_output=True,
                               text=True).stdout.strip())
    tests = a.tests or TESTS.get(a.module)
    if not tests:
        ap.error(f"no tests known for {a.module}; name them")
    tests = [t for t in tests if (root / t).exists()]
    if a.survivors:
        work = a.keep = a.survivors
        for t in tests:  # the tests as they are now; the mutated tree stays
            (work / t).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(root / t, work / t)
        _narrow_config(work / "pyproject.toml", a.module, tests, a.select or SLOW.get(a.module))
        names = [ln.split(":")[0].strip() for ln in subprocess.run(["mutmut", "results"], cwd=work, capture_output=True,
                                                                    text=True).stdout.splitlines()
                 if ln.strip().endswith((": survived", ": no tests"))]
        (work / "mutants" / "mutmut-stats.json").unlink(missing_ok=True)  # re-collect which tests cover what
        if names:
            subprocess.run(["mutmut", "run", "--max-children", str(a.max_children), *names], cwd=work, check=False,
                           stdout=subprocess.DEVNULL)
    else:
        work = a.keep or Path(tempfile.mkdtemp(prefix="mutation-"))
        if work.exists() and any(work.iterdir()):
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        _copy_tree(root, work)
        _narrow_config(work / "pyproject.toml", a.module, tests, a.select or SLOW.get(a.module))
        names = []
        if a.sample:  # generate the mutants (a filter matching none stops mutmut after that), then sample them
            subprocess.run(["mutmut", "run", "--max-children", str(a.max_children), "no.mutant.matches.this"],
                           cwd=work, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            meta = json.loads((work / "mutants" / f"{a.module}.meta").read_text())
            keys = sorted(meta["exit_code_by_key"])
            names = list(np.random.default_rng(a.seed).choice(keys, min(a.sample, len(keys)), replace=False))
            print(f"{a.module}: a sample of {len(names)} of {len(keys)} mutants (seed {a.seed})")
        subprocess.run(["mutmut", "run", "--max-children", str(a.max_children), *names], cwd=work, check=False,
                       stdout=subprocess.DEVNULL)
    subprocess.run(["mutmut", "export-cicd-stats"], cwd=work, check=True, stdout=subprocess.DEVNULL)
    stats = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text())
    survivors = "".join(ln for ln in subprocess.run(["mutmut", "results"], cwd=work, capture_output=True,
                                                    text=True).stdout.splitlines(keepends=True)
                        if not ln.rstrip().endswith(": not checked"))  # a --sample run leaves the rest unchecked
    checked = stats["killed"] + stats["survived"] + stats["no_tests"]  # a mutant no test runs is not killed
    print(f"{a.module}: {stats['killed']}/{checked} killed ({100 * stats['killed'] / max(checked, 1):.0f} %); "
          f"{json.dumps({k: v for k, v in stats.items() if k not in ('killed', 'survived')})}")
    print("".join(ln for ln in survivors.splitlines(keepends=True) if not ln.rstrip().endswith(": not checked")), end="")
    print(f"scratch copy: {work}" if a.keep else "", end="\n" if a.keep else "")
    if not a.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
