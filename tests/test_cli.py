"""The command line: one-line errors with exit code 2, no overwrite without --force."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from workbench.cli import main
from workbench.data import read_record
from workbench.synth import make_dataset

REPO = Path(__file__).resolve().parent.parent


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_list_shows_model_reduction(capsys):
    code, out, _ = run_cli(capsys, "list")
    assert code == 0 and "model-reduction" in out


@pytest.mark.parametrize("argv, fragment", [
    (["info", "missing.csv"], "missing.csv: file not found"),
    (["run", "no-such-experiment"], "no experiment named"),
    (["dataset", "nope"], "no dataset named"),
])
def test_user_errors_are_one_line_exit_2(capsys, tmp_path, monkeypatch, argv, fragment):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    assert fragment in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_bad_csv_from_cli(capsys, tmp_path):
    bad = tmp_path / "rec.csv"
    bad.write_text("time,u,y\n0,1,2\n0.001,nan,2\n")
    code, _, err = run_cli(capsys, "info", str(bad))
    assert code == 2 and "rec.csv" in err and err.count("\n") == 1


def test_argparse_errors_are_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "workbench", "run"], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_dataset_refuses_overwrite_then_forces(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "dataset", "knee-prbs", "--out", str(tmp_path))
    assert code == 0 and "knee_prbs.csv" in out
    first = (tmp_path / "knee_prbs.csv").read_bytes()
    code, _, err = run_cli(capsys, "dataset", "knee-prbs", "--out", str(tmp_path), "--seed", "1")
    assert code == 2 and "--force" in err
    assert (tmp_path / "knee_prbs.csv").read_bytes() == first
    code, _, _ = run_cli(capsys, "dataset", "knee-prbs", "--out", str(tmp_path), "--seed", "1", "--force")
    assert code == 0 and (tmp_path / "knee_prbs.csv").read_bytes() != first


def test_dataset_is_reproducible(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    make_dataset("knee_prbs", a, seed=3)
    make_dataset("knee_prbs", b, seed=3)
    assert (a / "knee_prbs.csv").read_bytes() == (b / "knee_prbs.csv").read_bytes()
    rec = read_record(a / "knee_prbs.csv")
    assert rec.units["y"] == "m" and rec.intersample == "zoh" and rec.meta["seed"] == 3


def test_run_writes_report_and_refuses_foreign_dir(capsys, tmp_path):
    out = tmp_path / "mr"
    code, _, _ = run_cli(capsys, "run", "model_reduction", "--out", str(out))
    assert code == 0
    res = json.loads((out / "results.json").read_text())
    for key in ("poles_4th", "poles_2nd", "cond_A_4th", "cond_A_2nd", "max_mag_error_db_5_30hz",
                "stiffness_reflected_nm_per_rad"):
        assert key in res
    assert res["stiffness_reflected_nm_per_rad"] == pytest.approx(0.72642, rel=1e-4)
    assert len(res["poles_4th"]) == 4 and len(res["poles_2nd"]) == 2
    for fig in res["figures"]:
        assert (out / fig).stat().st_size > 10_000
    # rerun into its own directory is fine; a directory of the user's is not
    assert run_cli(capsys, "run", "model-reduction", "--out", str(out))[0] == 0
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code, _, err = run_cli(capsys, "run", "model-reduction", "--out", str(mine))
    assert code == 2 and "--force" in err and (mine / "notes.txt").read_text() == "keep me"


def test_experiment_script_runs_directly(tmp_path):
    out = tmp_path / "direct"
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "model_reduction.py"), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (out / "report.md").is_file()


def test_same_command_same_numbers(capsys, tmp_path):
    run_cli(capsys, "run", "model-reduction", "--out", str(tmp_path / "a"))
    run_cli(capsys, "run", "model-reduction", "--out", str(tmp_path / "b"))
    a = json.loads((tmp_path / "a" / "results.json").read_text())
    b = json.loads((tmp_path / "b" / "results.json").read_text())
    assert a == b
    assert np.isfinite(a["cond_A_4th"])


DATA = REPO / "datasets" / "knee_multisine_5_30hz.csv"


@pytest.mark.parametrize("argv, fragment", [
    (["identify", "{junk}"], "not a MATLAB .mat file"),
    (["identify", str(DATA), "--band", "30", "5"], "LO < HI"),
    (["identify", str(DATA), "--band", "nan", "30"], "finite number"),
    (["identify", str(DATA), "--stiffness", "100"], "in series with the cable stiffness"),
    (["identify", str(DATA), "--spring", "0"], "finite number > 0"),
    (["identify", str(DATA), "--input-gain", "nan"], "finite number > 0"),
    (["identify", str(DATA), "--json", "{file}/x.json"], "not a directory"),
    (["identify", str(DATA), "--json", "{dir}", "--force"], "is a directory"),
    (["identify", str(DATA), "--model", "arx", "--spring", "7e4"], "ARX has no physical mapping"),
    (["identify", str(DATA), "--no-stiffness"], "physical model only"),
    (["dataset", "knee_prbs", "--out", "{file}"], "not a directory"),
    (["dataset", "knee_prbs", "--seed", "-1"], ">= 0"),
    (["run", "model-reduction", "--out", "{file}/mr"], "cannot create"),
    (["identify", "{meta_bad}"], "transient_periods"),
])
def test_bad_input_never_tracebacks(capsys, tmp_path, argv, fragment):
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"\x00\x01 not a mat file" * 7)
    afile = tmp_path / "afile.csv"
    afile.write_text("x")
    adir = tmp_path / "adir"
    adir.mkdir()
    meta_bad = tmp_path / "bad.csv"
    from workbench.data import read_record, write_record
    import dataclasses
    rec = read_record(DATA)
    write_record(meta_bad, dataclasses.replace(rec, meta={**rec.meta, "transient_periods": "x"}))
    argv = [a.format(junk=junk, file=afile, dir=adir, meta_bad=meta_bad) for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert fragment in err and err.count("\n") == 1 and "Traceback" not in err


def test_run_all_keeps_a_users_index(capsys, tmp_path):
    (tmp_path / "index.md").write_text("my notes")
    code = main(["run", "all", "--out", str(tmp_path), "--quiet"])
    assert code == 2 and (tmp_path / "index.md").read_text() == "my notes"


def test_stale_figures_are_removed_but_user_files_kept(capsys, tmp_path):
    out = tmp_path / "mr"
    assert main(["run", "model-reduction", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    res["figures"].append("old_figure.png")
    (out / "results.json").write_text(json.dumps(res))
    (out / "old_figure.png").write_bytes(b"png")
    (out / "mine.png").write_bytes(b"png")
    assert main(["run", "model-reduction", "--out", str(out)]) == 0
    assert not (out / "old_figure.png").exists() and (out / "mine.png").exists()
    assert "\n\n" in (out / "report.md").read_text().split("Produced by", 1)[1][:200]


def test_committed_datasets_are_what_the_command_makes(tmp_path):
    # datasets/README.md promises: `workbench dataset all --force` remakes them bit for bit
    make_dataset("all", tmp_path, seed=0)
    for f in sorted((REPO / "datasets").glob("*.csv")) + sorted((REPO / "datasets").glob("*.json")):
        assert (tmp_path / f.name).read_bytes() == f.read_bytes(), f.name


# --------------------------------------------------------------------------- issue 10: one-line messages, early checks

EMPS = REPO / "datasets" / "emps" / "DATA_EMPS.mat"


def _constant_input(tmp_path, value):
    import pandas as pd

    frame = pd.read_csv(DATA, dtype=float)
    frame["u"] = value
    path = tmp_path / "flat.csv"
    frame.to_csv(path, index=False)
    return path


def test_constant_input_is_one_line_not_a_scipy_warning(tmp_path):
    # a subprocess: pytest would swallow the RuntimeWarning that scipy's coherence printed before
    path = _constant_input(tmp_path, 0.5)
    proc = subprocess.run([sys.executable, "-m", "workbench", "identify", str(path)], capture_output=True, text=True,
                          cwd=REPO)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "RuntimeWarning" not in proc.stderr
    assert proc.stderr == f"workbench: error: {path}: input 'u' is constant (0.5 everywhere): no excitation\n"


def test_constant_input_frf_raises_before_scipy_divides():
    import warnings

    from workbench.errors import FitError
    from workbench.ident.frf import frf_welch

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the old code's RuntimeWarning becomes a failure here
        with pytest.raises(FitError, match="the input is constant"):
            frf_welch(np.zeros(4096), np.random.default_rng(0).standard_normal(4096), fs_hz=1000.0)


@pytest.mark.parametrize("model", ["sopdt", "physical"])
def test_constant_input_refused_by_identify(capsys, tmp_path, model):
    # the physical model fitted it with exit 0 (fit -4e13 %)
    code, _, err = run_cli(capsys, "identify", str(_constant_input(tmp_path, 0.0)), "--model", model)
    assert code == 2 and err.count("\n") == 1 and "no excitation" in err


@pytest.mark.parametrize("value, shown", [(0.0, "0"), (0.5, "0.5")])
def test_info_warns_on_a_constant_input(capsys, tmp_path, value, shown):
    code, out, err = run_cli(capsys, "info", str(_constant_input(tmp_path, value)))
    assert code == 0 and "samples at 1000 Hz" in out
    assert err == f"warning: {tmp_path / 'flat.csv'}: input 'u' is constant ({shown} everywhere): no excitation\n"


def test_band_above_nyquist_refused_on_the_command_line(capsys):
    code, out, err = run_cli(capsys, "identify", str(DATA), "--band", "5", "600")
    assert code == 2 and out == ""
    assert err == f"workbench: error: {DATA}: --band upper edge 600 Hz is above Nyquist (500 Hz)\n"


def test_same_column_message_names_the_columns_not_the_sidecar(capsys):
    code, _, err = run_cli(capsys, "info", str(DATA), "--input", "y", "--output", "y")
    assert code == 2
    assert err == f"workbench: error: {DATA}: input and output are the same column 'y'\n"


def test_time_as_input_says_it_is_the_time_axis(capsys):
    code, _, err = run_cli(capsys, "info", str(DATA), "--input", "time")
    assert code == 2 and err.count("\n") == 1 and "missing" not in err
    assert f"{DATA}: 'time' is the time axis, not a signal: choose the input among u, y, theta" in err


def test_retune_on_emps_fails_fast_naming_the_file(capsys):
    import time

    start = time.perf_counter()
    code, _, err = run_cli(capsys, "retune", str(EMPS), "--spring", "70e3")
    elapsed = time.perf_counter() - start
    assert code == 2 and err.count("\n") == 1
    assert err.startswith(f"workbench: error: {EMPS}: not an open-loop knee record (a closed-loop EMPS record)")
    assert "input 'force' is in N" in err
    assert elapsed < 15.0  # the refusal comes before the fit (which took 46-65 s)


def test_mat_variables_said_in_info_and_identify(capsys, tmp_path):
    import scipy.io

    rec = read_record(DATA)
    path = tmp_path / "knee.mat"
    scipy.io.savemat(path, {"t": rec.t[:, None], "u": rec.u[:, None], "y": rec.y[:, None], "notes": "rig 2"})
    code, out, _ = run_cli(capsys, "info", str(path))
    assert code == 0
    assert "  read t, u, y from the .mat file (input 'u', output 'y'); ignored: notes" in out.splitlines()
    code, out, _ = run_cli(capsys, "identify", str(path))
    assert code == 0
    assert out.splitlines()[0] == f"{path}: read t, u, y from the .mat file (input 'u', output 'y'); ignored: notes"


# --------------------------------------------------------------------------- progress on long records


class _Tty:
    """A stderr that says it is a terminal."""

    def __init__(self, stream):
        self.stream = stream

    def isatty(self):
        return True

    def write(self, text):
        return self.stream.write(text)

    def flush(self):
        self.stream.flush()


@pytest.mark.parametrize("command", ["identify", "retune"])
def test_progress_only_on_a_terminal_for_long_records_and_never_with_quiet(monkeypatch, command):
    from workbench.cli import LONG_RECORD_SAMPLES, _show_progress, build_parser

    extra = ["--spring", "70600"] if command == "retune" else []
    args = build_parser().parse_args([command, "r.csv", *extra])
    quiet = build_parser().parse_args([command, "r.csv", *extra, "--quiet"])
    long = LONG_RECORD_SAMPLES + 1
    assert not _show_progress(args, long)  # pytest's stderr is not a terminal (a log, a pipe)
    monkeypatch.setattr(sys, "stderr", _Tty(sys.stderr))
    assert _show_progress(args, long)
    assert not _show_progress(quiet, long)
    assert not _show_progress(args, LONG_RECORD_SAMPLES)  # a short record needs no bar


def test_identify_quiet_and_no_bar_when_stderr_is_not_a_terminal(capsys, tmp_path):
    # a 300 000-sample record (above the bar's 200 000): nothing but the result on a non-terminal
    t = np.arange(300_000) * 1e-3
    rng = np.random.default_rng(0)
    u = np.sign(rng.standard_normal(t.size))
    y = np.convolve(u, [0.0, 0.3, 0.2, 0.1])[: t.size] + 1e-3 * rng.standard_normal(t.size)
    path = tmp_path / "long.csv"
    path.write_text("time,u,y\n" + "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(t.tolist(), u.tolist(), y.tolist())))
    for quiet in ([], ["--quiet"]):
        assert main(["identify", str(path), "--model", "arx", *quiet]) == 0
        out, err = capsys.readouterr()
        assert err == "" and "ARX  na=" in out and "300000 samples" in out
