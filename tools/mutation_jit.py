"""Mutation testing of numba-compiled functions (mutmut 3 skips every decorated function).

Usage (from the repository root; slow: each mutant is a recompile)::

    python tools/mutation_jit.py workbench/online/_kernels.py --sample 40 --keep /tmp/mk
    python tools/mutation_jit.py workbench/online/_kernels.py --survivors /tmp/mk   # after adding tests

mutmut 3 makes no mutants of a decorated function (``@nb.njit`` included), and every function
of ``_kernels.py`` is one. This script makes mutmut's own
mutations (``mutmut.mutation.file_mutation.create_mutations``, the same operators) of the
``@njit`` functions' bodies: the decorators are swapped for a stand-in mutmut accepts for the
mutation and put back on each mutant. Each mutant is written over the module in a scratch copy of the working tree
(as ``tools/mutation.py`` makes it) and the module's tests are run on it in a fresh process
with a fresh numba cache (``NUMBA_CACHE_DIR``), ``-x``: a failing test, a compile error or a
crash (numba does not check bounds: an index mutant can write out of them) kills it. The sample is seeded:
``numpy.random.default_rng(SEED).choice(len(mutants), N, replace=False)``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import libcst as cst
import numpy as np
from mutmut.mutation.file_mutation import create_mutations, deep_replace

#: The compiled module's fast tests (the compiled path against the numpy reference).
TESTS = {
    "workbench/online/_kernels.py": ["tests/online/test_rls_kernel.py"],
}
#: ``-k`` expressions leaving out slow tests.
SLOW = {
    "workbench/online/_kernels.py": "not second_process",
}


class _Redecorate(cst.CSTTransformer):
    def __init__(self, decorators: dict[str, tuple]):
        self.decorators = decorators

    def leave_FunctionDef(self, original_node, updated_node):
        name = updated_node.name.value
        return updated_node.with_changes(decorators=self.decorators[name]) if name in self.decorators else updated_node


def mutants(code: str) -> list[tuple[str, str, Callable[[], str]]]:
    """``(name, description, mutated source)`` for every mutation of the module's decorated functions.

    The source is made on call (one ``deep_replace`` of the module each).
    """
    module = cst.parse_module(code)
    decorators = {s.name.value: s.decorators for s in module.body if isinstance(s, cst.FunctionDef) and s.decorators}
    # mutmut mutates a function decorated with a lone @staticmethod: a stand-in that keeps the line numbers
    stand_in = (cst.Decorator(cst.Name("staticmethod")),)
    bare = module.visit(_Redecorate({name: stand_in for name in decorators}))
    plain, found, _, _ = create_mutations("mutant.py", bare.code)
    out, count = [], {}
    for m in found:
        fn = m.contained_by_top_level_function
        if fn is None or fn.name.value not in decorators:
            continue
        name = fn.name.value
        count[name] = count.get(name, 0) + 1
        source = (lambda m=m: deep_replace(plain, m.original_node, m.mutated_node).visit(_Redecorate(decorators)).code)
        before = cst.Module([]).code_for_node(m.original_node)
        after = cst.Module([]).code_for_node(m.mutated_node)
        line = m.source_span.start_line if m.source_span else 0
        out.append((f"{name}__jit_{count[name]}", f"line {line}: {before!r} -> {after!r}", source))
    return out


def _copy_tree(root: Path, dest: Path) -> None:
    spec = importlib.util.spec_from_file_location("_mutation", Path(__file__).with_name("mutation.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod._copy_tree(root, dest)


def _run_tests(work: Path, tests: list[str], select: str | None, timeout_s: float) -> str:
    cache = work / ".numba-cache"
    shutil.rmtree(cache, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(work), NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests] + (["-k", select] if select else [])
    try:
        rc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, timeout=timeout_s).returncode
    except subprocess.TimeoutExpired:
        return "timeout"
    # a crash (a write out of bounds: numba does not check them) or a compile error kills it as a failure does
    return {0: "survived", 1: "killed", 5: "no tests"}.get(rc, "killed" if rc != 4 else f"error {rc}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", help="path of the module, e.g. workbench/online/_kernels.py")
    ap.add_argument("tests", nargs="*", help="test files (default: the module's entry in TESTS)")
    ap.add_argument("-k", dest="select", help="pytest -k expression (default: SLOW's entry for the module)")
    ap.add_argument("--sample", type=int, help="run a seeded random sample of this many mutants only")
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant before it counts as a timeout")
    ap.add_argument("--keep", type=Path, help="scratch directory to use and keep (results.json in it)")
    ap.add_argument("--survivors", type=Path, help="re-test the survivors of an earlier --keep run in this directory")
    a = ap.parse_args(argv)
    root = Path(subprocess.run(["git", "rev-parse", "--show-toplevel"], check=True, capture_output=True,
                               text=True).stdout.strip())
    tests = [t for t in (a.tests or TESTS.get(a.module, [])) if (root / t).exists()]
    if not tests:
        ap.error(f"no tests known for {a.module}; name them")
    select = a.select or SLOW.get(a.module)
    code = (root / a.module).read_text()
    every = mutants(code)
    if a.survivors:
        work = a.keep = a.survivors
        results = json.loads((work / "results.json").read_text())
        for t in tests:  # the tests as they are now; the source stays
            (work / t).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(root / t, work / t)
        todo = [name for name, r in results.items() if r["result"] != "killed"]
    else:
        work = a.keep or Path(tempfile.mkdtemp(prefix="mutation-jit-"))
        if work.exists() and any(work.iterdir()):
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        _copy_tree(root, work)
        pick = range(len(every))
        if a.sample:
            pick = sorted(np.random.default_rng(a.seed).choice(len(every), min(a.sample, len(every)), replace=False))
        results = {every[i][0]: {"mutation": every[i][1], "result": None} for i in pick}
        todo = list(results)
        print(f"{a.module}: {len(every)} mutants of its compiled functions; running {len(todo)} (seed {a.seed})",
              flush=True)
        clean = _run_tests(work, tests, select, a.timeout)
        if clean != "survived":
            print(f"the tests fail on the unmutated module ({clean}); stopping", file=sys.stderr)
            return 1
    by_name = {name: src for name, _, src in every}
    target = work / a.module
    try:
        for name in todo:
            target.write_text(by_name[name]())
            results[name]["result"] = _run_tests(work, tests, select, a.timeout)
            print(f"{name}: {results[name]['result']}  ({results[name]['mutation']})", flush=True)
            (work / "results.json").write_text(json.dumps(results, indent=1, ensure_ascii=False))
    finally:
        target.write_text(code)
    tally = {}
    for r in results.values():
        tally[r["result"]] = tally.get(r["result"], 0) + 1
    decided = tally.get("killed", 0) + tally.get("survived", 0)
    print(f"{a.module}: {tally.get('killed', 0)}/{decided} killed ({100 * tally.get('killed', 0) / max(decided, 1):.0f} %);"
          f" {json.dumps(tally)}")
    for name, r in results.items():
        if r["result"] != "killed":
            print(f"    {name}: {r['result']}  {r['mutation']}")
    if a.keep:
        print(f"scratch copy: {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
