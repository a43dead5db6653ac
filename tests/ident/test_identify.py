"""`workbench identify` end to end: keys, values against the truth, clean errors."""

import json
from pathlib import Path

import pytest

from workbench.cli import main
from workbench.params import reduce, retuned_build

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "datasets" / "knee_multisine_5_30hz.csv"
EMPS = REPO / "datasets" / "emps" / "DATA_EMPS.mat"


def identify(capsys, tmp_path, *args):
    out = tmp_path / "id.json"
    code = main(["identify", *map(str, args), "--json", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(out.read_text()), captured.out


def test_sopdt_with_spring_gives_physical_parameters(capsys, tmp_path):
    v, text = identify(capsys, tmp_path, DATA, "--spring", "70.6e3")
    for k in ("b0", "a1", "a0", "delay_s", "b0_ci95", "a1_ci95", "a0_ci95", "delay_s_ci95", "fit_percent",
              "natural_frequency_hz", "damping_ratio", "mass", "damping", "stiffness", "gain"):
        assert k in v
    red = reduce(retuned_build())
    assert v["stiffness"] == pytest.approx(red.stiffness_nm_per_rad, rel=1e-12)  # given, not estimated
    assert v["mass"] == pytest.approx(red.inertia_kgm2, rel=0.01)
    assert v["gain"] == pytest.approx(red.torque_per_amp_nm, rel=0.01)
    assert v["delay_s"] == pytest.approx(7e-3, abs=0.3e-3)
    assert "physical (motor domain" in text


def test_stiffness_and_spring_are_the_same_knowledge(capsys, tmp_path):
    a, _ = identify(capsys, tmp_path, DATA, "--spring", "70.6e3")
    b, _ = identify(capsys, tmp_path, DATA, "--stiffness", reduce(retuned_build()).stiffness_nm_per_rad, "--force")
    assert a["mass"] == pytest.approx(b["mass"], rel=1e-12)


def test_arx_keys(capsys, tmp_path):
    v, _ = identify(capsys, tmp_path, DATA, "--model", "arx")
    assert {"na", "nb", "nk", "a", "b", "fit_percent"} <= set(v)
    assert len(v["a"]) == v["na"] + 1 and len(v["b"]) == v["nb"] and v["a"][0] == 1.0
    assert v["fit_percent"] > 90


def test_physical_on_knee_encoder_finds_delay_and_stiffness(capsys, tmp_path):
    p = retuned_build()
    v, _ = identify(capsys, tmp_path, DATA, "--model", "physical", "--output", "theta", "--input-gain",
                    p.torque_per_amp_nm)
    assert v["delay_s"] == pytest.approx(7e-3, abs=1e-9)
    # K and Fc from the motor-side data: the spring seen from the motor is the reflected stiffness
    assert v["stiffness"] == pytest.approx(p.reflected_stiffness_nm_per_rad, rel=0.03)
    assert v["coulomb"] == pytest.approx(p.coulomb_nm, rel=0.25)
    assert v["fit_percent"] > 90


def test_physical_on_emps_mat_file(capsys, tmp_path):
    v, _ = identify(capsys, tmp_path, EMPS, "--model", "physical", "--no-stiffness")
    assert "stiffness" not in v
    # reference values of the EMPS authors' IDIM-LS script (see tests/test_emps.py): M 95.1 kg, Fc 20.4 N
    assert v["mass"] == pytest.approx(95.1, rel=0.02)
    assert v["coulomb"] == pytest.approx(20.39, rel=0.05)
    assert v["delay_s"] == 0.0


@pytest.mark.parametrize("args, fragment", [
    (["--stiffness", "1", "--spring", "7e4"], "not allowed with"),
    (["--model", "arx", "--band", "5", "30"], "--band applies to the sopdt"),
    (["--band", "100", "200"], "no excited frequency line"),
])
def test_bad_requests_are_one_line_exit_2(capsys, args, fragment):
    code = main(["identify", str(DATA), *args])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1


def test_json_not_overwritten_without_force(capsys, tmp_path):
    out = tmp_path / "keep.json"
    out.write_text("{}")
    code = main(["identify", str(DATA), "--json", str(out)])
    assert code == 2 and out.read_text() == "{}"


def test_physical_intervals_use_the_full_covariance():
    # delta method with the fit's covariance against a Monte Carlo of the mapping itself
    import numpy as np

    from workbench.data import read_record
    from workbench.ident.physical import physical_from_sopdt
    from workbench.ident.sopdt import fit_sopdt
    from workbench.params import Sopdt

    fit = fit_sopdt(read_record(DATA))
    phys = physical_from_sopdt(fit.model, spring_n_per_m=70.6e3, cov=fit.cov)
    rng = np.random.default_rng(0)
    draws = rng.multivariate_normal([fit.model.b0, fit.model.a1, fit.model.a0], fit.cov[:3, :3], size=4000)
    d = [physical_from_sopdt(Sopdt(b0, a1, a0, fit.model.delay_s), spring_n_per_m=70.6e3).damping_nms_per_rad
         for b0, a1, a0 in draws]
    g = [physical_from_sopdt(Sopdt(b0, a1, a0, fit.model.delay_s), spring_n_per_m=70.6e3).gain_nm_per_a
         for b0, a1, a0 in draws]
    assert phys.ci95["damping_nms_per_rad"] == pytest.approx(1.96 * np.std(d), rel=0.08)
    assert phys.ci95["gain_nm_per_a"] == pytest.approx(1.96 * np.std(g), rel=0.08)
