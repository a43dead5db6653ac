"""Output files: checked before any work, all or none, never over an input or its sidecar."""

import json
import os
import shutil
from pathlib import Path

import pytest

from workbench import files
from workbench.cli import main
from workbench.errors import ExistsError, WorkbenchError
from workbench.files import atomic_write_all, check_outputs

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "datasets" / "knee_multisine_5_30hz.csv"


def _record(tmp_path):
    """A copy of a built-in record with its sidecar, so a test may try to overwrite both."""
    shutil.copy(DATA, tmp_path / "rec.csv")
    shutil.copy(DATA.with_suffix(".json"), tmp_path / "rec.json")
    return tmp_path / "rec.csv"


def test_write_all_leaves_nothing_when_a_later_file_fails(tmp_path, monkeypatch):
    real = os.fdopen
    calls = []

    def failing_fdopen(fd, *a, **k):
        calls.append(fd)
        if len(calls) == 2:  # the second file's write fails (a full disk, say)
            os.close(fd)
            raise OSError(28, "No space left on device")
        return real(fd, *a, **k)

    monkeypatch.setattr(files.os, "fdopen", failing_fdopen)
    with pytest.raises(WorkbenchError, match="No space left"):
        atomic_write_all([(tmp_path / "a.csv", b"1"), (tmp_path / "b.json", b"2")])
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # neither the first file nor a temp


def test_write_all_writes_every_file(tmp_path):
    out = atomic_write_all([(tmp_path / "a.csv", b"x,y\n"), (tmp_path / "sub" / "b.json", b"{}")])
    assert [p.read_bytes() for p in out] == [b"x,y\n", b"{}"]


@pytest.mark.parametrize("target", ["rec.csv", "rec.json", "./rec.json"])
def test_an_output_may_not_be_an_input_or_its_sidecar(tmp_path, target):
    rec = _record(tmp_path)
    with pytest.raises(WorkbenchError, match="would overwrite the input"):
        check_outputs([("--json", tmp_path / target)], force=True, protected=(rec, rec.with_suffix(".json")))


def test_two_outputs_naming_one_file_are_refused(tmp_path):
    with pytest.raises(WorkbenchError, match="--json and --csv name the same file"):
        check_outputs([("--csv", tmp_path / "x"), ("--json", tmp_path / "sub" / ".." / "x")], force=False)


def test_existing_output_needs_force(tmp_path):
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ExistsError):
        check_outputs([("--json", tmp_path / "x.json")], force=False)
    assert check_outputs([("--json", tmp_path / "x.json"), ("--csv", None)], force=True) == [tmp_path / "x.json"]


@pytest.mark.parametrize("argv", [
    ["identify", "{rec}", "--json", "{side}"],
    ["identify", "{rec}", "--json", "{side}", "--force"],
    ["retune", "{rec}", "--spring", "70.6e3", "--json", "{side}", "--force"],
    ["track", "{rec}", "--json", "{side}", "--force"],
    ["track", "{rec}", "--csv", "{rec}", "--force"],
])
def test_cli_refuses_to_write_over_the_record_or_its_sidecar(capsys, tmp_path, argv):
    rec = _record(tmp_path)
    before = {p: p.read_bytes() for p in (rec, rec.with_suffix(".json"))}
    code = main([a.format(rec=rec, side=rec.with_suffix(".json")) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and "would overwrite the input" in err and err.count("\n") == 1
    assert {p: p.read_bytes() for p in before} == before  # untouched
    json.loads(rec.with_suffix(".json").read_text())  # still the record's sidecar


def test_track_writes_neither_file_when_one_cannot_be_written(capsys, tmp_path, monkeypatch):
    real = files.tempfile.mkstemp

    def mkstemp(*, prefix, suffix, dir):  # the JSON cannot be created (its directory is read-only, say)
        if ".json" in prefix:
            raise PermissionError(13, "Permission denied")
        return real(prefix=prefix, suffix=suffix, dir=dir)

    monkeypatch.setattr(files.tempfile, "mkstemp", mkstemp)
    code = main(["track", str(DATA), "--csv", str(tmp_path / "est.csv"), "--json", str(tmp_path / "est.json")])
    err = capsys.readouterr().err
    assert code == 2 and "Permission denied" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []  # today's code leaves est.csv behind
