"""Arguments checked at parse time: one message each, exit code 2, before any work."""

from pathlib import Path

import pytest

from workbench import __version__
from workbench.cli import main
from workbench.params import reflected_stiffness

DATA = Path(__file__).resolve().parents[1] / "datasets" / "knee_multisine_5_30hz.csv"


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"workbench {__version__}"


@pytest.mark.parametrize("argv, fragment", [
    (["identify", str(DATA), "--spring", "-70e3"], "must be a finite number > 0, got -70e3"),  # was "expected one argument"
    (["identify", str(DATA), "--spring", "-7.06E+4"], "must be a finite number > 0"),
    (["retune", str(DATA), "--spring", "1"], "1 N/m is not physical"),
    (["identify", str(DATA), "--spring", "1e9"], "is not physical"),
    (["identify", str(DATA), "--stiffness", "50"], "N·m/rad is not physical"),
    (["track", str(DATA), "--input-gain", "1e-6"], "N·m/A is not physical"),
])
def test_non_physical_or_negative_knowns_are_refused(capsys, argv, fragment):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1


def test_the_knees_own_values_are_accepted(capsys):
    # both builds' springs (70.6e3, 180e3 N/m), and their reflections, lie inside the ranges
    from workbench.cli import _input_gain, _spring, _stiffness

    for k in (70.6e3, 180e3):
        assert _spring(f"{k:g}") == k
        assert _stiffness(repr(reflected_stiffness(k))) == pytest.approx(reflected_stiffness(k))
    assert _input_gain("0.3957") == 0.3957 and _input_gain("35") == 35.0  # the knee's and the EMPS's gains


def test_a_library_error_without_a_file_name_gets_the_records(capsys, monkeypatch):
    from workbench.errors import FitError
    from workbench.ident import identify as ident_module

    def fail(*a, **k):
        raise FitError("non-physical model: b0 = -1 <= 0")

    monkeypatch.setattr(ident_module, "identify_record", fail)
    assert main(["identify", str(DATA)]) == 2
    err = capsys.readouterr().err
    assert err == f"workbench: error: {DATA}: non-physical model: b0 = -1 <= 0\n"
