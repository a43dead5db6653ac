"""`workbench validate`: identify --json, then validate on another record; refusals are one line, exit 2."""

import json
from pathlib import Path

import pytest

from workbench.cli import main

REPO = Path(__file__).resolve().parents[1]
PRBS = REPO / "datasets" / "knee_prbs.csv"
MULTISINE = REPO / "datasets" / "knee_multisine_5_30hz.csv"
EMPS = REPO / "datasets" / "emps" / "DATA_EMPS.mat"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    out = {}
    for kind in ("sopdt", "arx", "physical"):
        out[kind] = d / f"{kind}.json"
        assert main(["identify", str(PRBS), "--model", kind, "--json", str(out[kind]), "--quiet"]) == 0
    return out


@pytest.mark.parametrize("kind", ["sopdt", "arx", "physical"])
def test_saved_models_carry_what_validation_needs(models, kind):
    m = json.loads(models[kind].read_text())
    assert m["model"] == kind
    assert (m["input"], m["output"], m["input_unit"], m["output_unit"]) == ("u", "y", "A", "m")
    assert m["dt_s"] == pytest.approx(1e-3) and m["intersample"] == "zoh"


@pytest.mark.parametrize("kind, min_fit", [("sopdt", 85.0), ("arx", 85.0), ("physical", 85.0)])
def test_validate_on_another_record(models, kind, min_fit, tmp_path, capsys):
    # trained on the PRBS record, validated on the multisine one (same knee, other excitation)
    out = tmp_path / "v.json"
    code = main(["validate", str(models[kind]), str(MULTISINE), "--json", str(out), "--plot", str(tmp_path / "v.png")])
    text = capsys.readouterr()
    assert code == 0, text.err
    v = json.loads(out.read_text())
    assert v["model"] == kind and v["fit_percent"] > min_fit
    assert v["n_samples"] + v["init_window"] == 22000
    assert v["rms"] > 0 and f"fit = {v['fit_percent']:.2f} %" in text.out
    assert (tmp_path / "v.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_init_window_is_honoured(models, tmp_path, capsys):
    out = tmp_path / "v.json"
    assert main(["validate", str(models["arx"]), str(MULTISINE), "--init-window", "1000", "--json", str(out)]) == 0
    v = json.loads(out.read_text())
    assert (v["init_window"], v["n_samples"]) == (1000, 21000)


def _refused(capsys, *argv):
    code = main(list(map(str, argv)))
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("workbench: error:"), err
    return err


def test_a_file_that_is_not_a_model_is_refused(capsys, tmp_path):
    assert "not a workbench model file" in _refused(capsys, "validate", REPO / "datasets" / "knee_prbs.json", PRBS)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert "not JSON" in _refused(capsys, "validate", bad, PRBS)
    bad.write_text(json.dumps({"model": "lqg", "K": [1, 2]}))
    assert "not one of" in _refused(capsys, "validate", bad, PRBS)


def test_a_record_without_the_model_columns_is_refused(models, capsys):
    assert "column 'u' is missing" in _refused(capsys, "validate", models["arx"], EMPS)


def test_outputs_are_not_overwritten_without_force(models, tmp_path, capsys):
    out = tmp_path / "v.json"
    out.write_text("mine")
    _refused(capsys, "validate", models["sopdt"], MULTISINE, "--json", out)
    assert out.read_text() == "mine"
    assert main(["validate", str(models["sopdt"]), str(MULTISINE), "--json", str(out), "--force"]) == 0


def test_info_suggests_the_intersample_for_a_smooth_input(tmp_path, capsys):
    import numpy as np

    t = np.arange(4000) * 1e-3
    u = np.sin(2 * np.pi * 3 * t) + 0.5 * np.sin(2 * np.pi * 11 * t + 1)  # smooth, band-limited
    path = tmp_path / "smooth.csv"
    path.write_text("time,u,y\n" + "".join(f"{float(a)!r},{float(b)!r},{0.5 * float(b)!r}\n" for a, b in zip(t, u)))
    assert main(["info", str(path)]) == 0
    assert '"intersample": "bl"' in capsys.readouterr().out
    (tmp_path / "smooth.json").write_text(json.dumps({"intersample": "bl"}))
    assert main(["info", str(path)]) == 0
    assert "note:" not in capsys.readouterr().out
    assert main(["info", str(PRBS)]) == 0  # a held PRBS: no note
    assert "note:" not in capsys.readouterr().out


def test_quick_validation_benchmark(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--only", "validate", "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    res = json.loads((out / "results.json").read_text())
    assert set(res["validate_time_s"]) == {"arx", "sopdt (zoh)", "sopdt (bl, FFT)", "physical", "narx"}
    assert all(t < res["validate_target_s"] for t in res["validate_time_s"].values())
    assert res["narx_selection_time_s"] > 0 and res["narx_vs_arx_identify_time_ratio"] > 0


def test_the_model_file_is_never_an_output(models, tmp_path, capsys):
    copy = tmp_path / "m.json"
    copy.write_text(models["arx"].read_text())
    _refused(capsys, "validate", copy, MULTISINE, "--json", copy, "--force")
    assert json.loads(copy.read_text())["model"] == "arx"
