"""The hand-kept module maps (workbench/__init__.py, each subpackage's docstring, the README) name
exactly the modules that exist.

A module added without a line in the map, or a line left behind for a module that was moved or
removed, fails here. Private modules (``_x``) may be listed or not; ``__init__``/``__main__`` are not
modules of the map.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "workbench"


def _modules(pkg: Path = PKG) -> tuple[set[str], set[str]]:
    """(public, private) dotted names of the modules and subpackages under ``pkg``, from the files."""
    public, private = set(), set()
    for path in pkg.rglob("*.py"):
        parts = path.relative_to(PKG.parent).with_suffix("").parts
        if parts[-1] in ("__init__", "__main__"):
            parts = parts[:-1] if parts[-1] == "__init__" else None
        if not parts or len(parts) == 1:
            continue  # the package itself, or __main__
        name = ".".join(parts)
        (private if any(p.startswith("_") for p in parts) else public).add(name)
    return public, private


def _docstring(path: Path) -> str:
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""


def top_level_map(doc: str) -> set[str]:
    """Modules named by the ``Module map`` section of workbench/__init__.py.

    A line at the left margin names a module (``sim  batched ...``) or a subpackage (``ident/  identification:
    frf, arx, ...``), whose submodules are the comma-separated names after the first colon.
    """
    m = re.search(r"^Module map\n-{3,}\n(.*?)(?:\n\n|\Z)", doc, re.S | re.M)
    assert m, "workbench/__init__.py has no 'Module map' section"
    names = set()
    lines = m.group(1).splitlines()
    for i, line in enumerate(lines):
        if not line or line[0].isspace():
            continue
        head, _, rest = line.partition(" ")
        if head.endswith("/"):
            pkg = head.rstrip("/")
            names.add(f"workbench.{pkg}")
            # the submodule list may wrap onto indented continuation lines
            text = rest
            for cont in lines[i + 1:]:
                if not cont[:1].isspace():
                    break
                text += " " + cont.strip()
            listed = text.partition(":")[2]
            for item in listed.split(","):
                word = re.match(r"\s*(\w+)", item)
                if word:
                    names.add(f"workbench.{pkg}.{word.group(1)}")
        else:
            names.add(f"workbench.{head}")
    return names


def subpackage_map(pkg: str, doc: str) -> set[str]:
    """Modules named by a subpackage's docstring: its second paragraph, one module per line at the margin."""
    paragraphs = doc.split("\n\n")
    assert len(paragraphs) > 1, f"workbench/{pkg}/__init__.py has no module map"
    return {f"workbench.{pkg}.{line.split()[0]}" for line in paragraphs[1].splitlines() if line and not line[0].isspace()}


def readme_map(text: str) -> set[str]:
    """Modules in the first column of the README's ``## Module map`` table (several per cell allowed)."""
    m = re.search(r"^## Module map\n(.*?)(?:\n## |\Z)", text, re.S | re.M)
    assert m, "README.md has no '## Module map' section"
    names = set()
    for line in m.group(1).splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            first = line.split("|")[1]
            names.update(re.findall(r"`(workbench(?:\.\w+)*)`", first))
    names.discard("workbench")
    return names


def _check(where: str, listed: set[str], public: set[str], private: set[str]):
    missing = sorted(public - listed)
    stale = sorted(listed - public - private)
    assert not missing and not stale, f"{where}: modules missing from the map {missing}, map names no module {stale}"


def test_the_package_docstring_maps_every_module():
    public, private = _modules()
    _check("workbench/__init__.py", top_level_map(_docstring(PKG / "__init__.py")), public, private)


SUBPACKAGES = sorted(p.name for p in PKG.iterdir() if (p / "__init__.py").is_file())


@pytest.mark.parametrize("pkg", SUBPACKAGES)
def test_each_subpackage_docstring_maps_its_modules(pkg):
    public, private = _modules()
    mine = lambda names: {n for n in names if n.startswith(f"workbench.{pkg}.")}  # noqa: E731
    _check(f"workbench/{pkg}/__init__.py", subpackage_map(pkg, _docstring(PKG / pkg / "__init__.py")),
           mine(public), mine(private))


def test_the_readme_maps_every_module():
    public, private = _modules()
    # the README's rows are modules; a row for a whole subpackage may be there, but does not cover its modules
    packages = {f"workbench.{p}" for p in SUBPACKAGES}
    _check("README.md", readme_map((REPO / "README.md").read_text(encoding="utf-8")), public - packages,
           private | packages)


def test_the_parsers_see_what_a_map_names():
    doc = """Title.

Module map
----------
sim          the simulator,
             wrapped (not a module: a continuation)
ident/       identification: frf, arx (``x``), new_one
cli          the command

Conventions
-----------
"""
    assert top_level_map(doc) == {"workbench.sim", "workbench.ident", "workbench.ident.frf", "workbench.ident.arx",
                                  "workbench.ident.new_one", "workbench.cli"}
    assert subpackage_map("online", "Title.\n\nrls   RLS\n      more\nfree_decay one space\n\nOther.") == {
        "workbench.online.rls", "workbench.online.free_decay"}
    readme = "## Module map\n\n| module | what |\n|---|---|\n| `workbench.a`, `workbench.b.c` | x `workbench.z` |\n\n## Next\n"
    assert readme_map(readme) == {"workbench.a", "workbench.b.c"}
    public, private = {"workbench.a", "workbench.b"}, {"workbench._p"}
    with pytest.raises(AssertionError, match=r"missing from the map \['workbench.b'\], map names no module \['workbench.x'\]"):
        _check("m", {"workbench.a", "workbench.x", "workbench._p"}, public, private)
    _check("m", {"workbench.a", "workbench.b"}, public, private)  # a private module may go unlisted
