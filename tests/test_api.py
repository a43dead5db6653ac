"""The public API: each subpackage's entry points, documented (numpydoc), with runnable examples.

The idea of python-control's ``tests/docstrings_test.py``: a test that fails when a public
function gains a parameter its docstring does not describe.
"""

from __future__ import annotations

import ast
import dataclasses
import doctest
import importlib
import inspect
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGES = ["workbench.ident", "workbench.online", "workbench.control", "workbench.adaptive"]


def _exports():
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        for name in mod.__all__:
            yield pkg, name, getattr(mod, name)


def _documented(doc: str) -> set[str]:
    """Parameter names of a numpydoc ``Parameters`` section (``a, b : type`` lines at its indent)."""
    doc = inspect.cleandoc(doc or "")
    m = re.search(r"^Parameters\n-{3,}\n(.*?)(?:\n\n[A-Z][A-Za-z ]+\n-{3,}\n|\Z)", doc, re.S | re.M)
    if not m:
        return set()
    names = set()
    for line in m.group(1).splitlines():
        if line and not line[0].isspace():
            head = line.split(" : ")[0].split(":")[0]
            names.update(n.strip().lstrip("*") for n in head.split(","))
    return names


def _params(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [p.name for p in sig.parameters.values() if p.name not in ("self", "cls")]


def _missing(obj) -> list[str]:
    if inspect.isclass(obj):
        if dataclasses.is_dataclass(obj):
            return []  # a result: its fields are documented as attributes, not parameters
        own = obj.__dict__.get("__init__")
        if own is None:
            return []
        documented = _documented(obj.__doc__) | _documented(own.__doc__)
        return [p for p in _params(own) if p not in documented]
    documented = _documented(obj.__doc__)
    return [p for p in _params(obj) if p not in documented]


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_export_resolves_and_no_name_shadows_a_submodule(pkg):
    mod = importlib.import_module(pkg)
    submodules = {m.name for m in pkgutil.iter_modules(mod.__path__)}
    # a name equal to a submodule's would flip from the function to the module once the
    # submodule is imported (``workbench.ident.validate``), so the API never uses one
    assert not set(mod.__all__) & submodules
    assert mod.__all__ == sorted(mod.__all__)
    for name in mod.__all__:
        obj = getattr(mod, name)
        assert getattr(obj, "__module__", "").startswith(pkg + "."), name
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        getattr(mod, "nonexistent")


@pytest.mark.parametrize(("pkg", "name", "obj"), list(_exports()), ids=lambda v: v if isinstance(v, str) else "")
def test_public_parameters_are_documented(pkg, name, obj):
    assert inspect.getdoc(obj), f"{pkg}.{name} has no docstring"
    missing = _missing(obj)
    assert not missing, f"{pkg}.{name}: parameters not in its numpydoc Parameters section: {missing}"


def test_the_checker_sees_an_undocumented_parameter():
    def f(a, *, b_s=1.0):
        """Do it.

        Parameters
        ----------
        a : float
            A.
        """

    def g(a, b_s):
        """Do it.

        Parameters
        ----------
        a, b_s : float
            Both.

        Returns
        -------
        float
        """

    assert _missing(f) == ["b_s"]
    assert _missing(g) == []


def test_importing_the_packages_is_cheap():
    # the lazy re-export must not pull in the heavy optional parts
    code = ("import sys, workbench.ident, workbench.online, workbench.control, workbench.adaptive; "
            "print(sorted(m for m in ('sysidentpy', 'cvxpy', 'matplotlib', 'workbench.ident.narx') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


ROOT = Path(__file__).resolve().parents[1] / "workbench"


def _example_docstrings():
    """(module, qualified name) of every function, class and method under workbench/ whose docstring
    has a numpydoc Examples section, found in the source (no imports at collection time)."""
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        module = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text(encoding="utf-8"))

        def visit(body, prefix):
            for node in body:
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    if re.search(r"^\s*Examples\n\s*-{3,}$", ast.get_docstring(node) or "", re.M):
                        found.append((module, prefix + node.name))
                    if isinstance(node, ast.ClassDef):
                        visit(node.body, prefix + node.name + ".")

        visit(tree.body, "")
    return found


EXAMPLES = _example_docstrings()

#: The entry points a researcher reaches for first; each must carry a runnable example.
ENTRY_POINTS = [
    "workbench.sim:simulate", "workbench.sim:discrete_plant", "workbench.sim:knee_plant",
    "workbench.ident.frf:frf_from_record", "workbench.ident.frf:frf_periodic", "workbench.ident.frf:frf_welch",
    "workbench.ident.arx:arx", "workbench.ident.arx:arx_select", "workbench.ident.narx:fit_narx",
    "workbench.ident.sopdt:fit_sopdt", "workbench.ident.physical:physical_from_sopdt",
    "workbench.ident.idim:inverse_dynamics", "workbench.ident.validate:validate",
    "workbench.control.lqg:lqg_design", "workbench.control.lqg:LqgController", "workbench.control.pid:pid_simc",
    "workbench.control.lqg_kf:kalman_design", "workbench.control.analysis:analyse_loop",
    "workbench.control.robustness:tracking_metrics", "workbench.control.robustness:loop_stable",
    "workbench.adaptive.mrac:FirstOrderMrac", "workbench.adaptive.mrac:KneeMrac", "workbench.controllers:supervised",
    "workbench.controllers:make_controller", "workbench.online.sopdt:OnlineSopdt", "workbench.online.track:track",
    "workbench.online.physical:OnlinePhysical", "workbench.online.rls:RlsBank", "workbench.sweep:run_sweep",
]


def test_the_main_entry_points_have_examples():
    have = {f"{m}:{n}" for m, n in EXAMPLES}
    missing = [name for name in ENTRY_POINTS if name not in have]
    assert not missing, f"no Examples section: {missing}"


def test_the_collector_finds_examples_in_classes_and_functions():
    # the collector reads the source: a regression in it would silently run no doctest at all
    assert ("workbench.ident.sopdt", "fit_sopdt") in EXAMPLES
    assert ("workbench.control.lqg", "LqgController") in EXAMPLES
    assert len(EXAMPLES) >= len(ENTRY_POINTS)


@pytest.mark.parametrize(("module", "name"), EXAMPLES, ids=[f"{m}:{n}" for m, n in EXAMPLES])
def test_examples_run(module, name):
    obj = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    out = []
    for test in finder.find(obj, name, module=importlib.import_module(module), globs={}):
        runner.run(test, out=out.append)
    res = runner.summarize(verbose=False)
    assert res.attempted > 0 and res.failed == 0, "".join(out)


@pytest.mark.parametrize("cls", ["DataError", "FitError"])
def test_input_errors_are_value_errors(cls):
    from workbench import errors

    err = getattr(errors, cls)("no excitation", path="rec.csv")
    assert isinstance(err, ValueError) and isinstance(err, errors.WorkbenchError)
    assert str(err) == "rec.csv: no excitation"
    with pytest.raises(ValueError, match="rec.csv: no excitation"):
        raise err
