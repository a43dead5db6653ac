"""The identification quality gate: meaningless fits warn, good ones do not, and
intervals that cannot describe the estimate are widened or marked untrusted.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from workbench.cli import main
from workbench.control.retune import retune
from workbench.data import make_record, read_any, write_record
from workbench.ident.arx import ArxModel
from workbench.ident.identify import arx_warnings, identify_physical, identify_record
from workbench.ident.sopdt import fit_sopdt
from workbench.params import reduce, retuned_build
from workbench.signals import multisine
from workbench.sim import Replay, knee_plant, simulate

REPO = Path(__file__).resolve().parents[2]
KNEE = REPO / "datasets" / "knee_multisine_5_30hz.csv"
PRBS = REPO / "datasets" / "knee_prbs.csv"
EMPS = REPO / "datasets" / "emps" / "DATA_EMPS.mat"
TRUE = reduce(retuned_build()).sopdt()
NAMES = ("b0", "a1", "a0", "delay_s")


def identify(capsys, tmp_path, *args):
    out = tmp_path / "id.json"
    code = main(["identify", *map(str, args), "--json", str(out), "--force"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(out.read_text()), captured.out, captured.err


# --------------------------------------------------------------------------- EMPS, the cases


@pytest.fixture(scope="module")
def emps_short(tmp_path_factory):
    """The first 8 s of DATA_EMPS.mat as a CSV: the same meaningless SOPDT in a fraction of the time
    (the whole record: fit 1.5 %, b0 = -5419, f_n 720 Hz; swapped 24 %, delay at its bound)."""
    rec = read_any(EMPS)
    n = 8000
    short = make_record(np.asarray(rec.t)[:n], {k: np.asarray(v)[:n] for k, v in rec.signals.items()},
                        input="force", output="qm", units=dict(rec.units), intersample=rec.intersample)
    return write_record(tmp_path_factory.mktemp("emps") / "emps8s.csv", short)


def test_emps_sopdt_warns_and_marks_its_intervals(capsys, tmp_path, emps_short):
    # issue 10, 2.4: a rigid axle with friction is no SOPDT; the fit is meaningless
    v, out, err = identify(capsys, tmp_path, emps_short)
    assert v["fit_percent"] < 50
    assert v["intervals_trusted"] is False
    assert any("poor fit" in w for w in v["warnings"])
    assert any("b0 = " in w and "<= 0" in w for w in v["warnings"])  # force pushes the axle forward: b0 > 0
    assert any("above the Nyquist frequency 500 Hz" in w for w in v["warnings"])
    assert any("far from white" in w for w in v["warnings"])
    lines = err.strip().splitlines()
    assert len(lines) == len(v["warnings"]) and all(ln.startswith("warning: ") for ln in lines)
    assert "NOT TRUSTED" in out


def test_swapped_emps_warns(capsys, tmp_path, emps_short):
    v, _, err = identify(capsys, tmp_path, emps_short, "--input", "qm", "--output", "force")
    assert v["warnings"] and v["intervals_trusted"] is False
    assert err.startswith("warning: ")


# --------------------------------------------------------------------------- the built-in records stay quiet


@pytest.mark.parametrize("args", [
    [KNEE],
    [KNEE, "--spring", "70.6e3"],
    [PRBS, "--model", "arx"],
    [KNEE, "--model", "physical", "--output", "theta", "--input-gain", "0.3957"],
    [EMPS, "--model", "physical", "--no-stiffness"],
])
def test_built_in_records_give_no_warning(capsys, tmp_path, args):
    v, _, err = identify(capsys, tmp_path, *args)
    assert v["warnings"] == [] and err == ""


def test_knee_sopdt_intervals_are_the_frequency_domain_ones():
    # no widening on the knee: its output noise (LVDT, 1 um) is white once the periodic
    # friction distortion is taken out, and the model error is unstructured across lines
    fit = fit_sopdt(read_any(KNEE))
    assert fit.intervals_trusted and fit.robust_ci95 == {}
    assert fit.whiteness_p > 0.01 and fit.frf_whiteness_p > 0.01


# --------------------------------------------------------------------------- coloured noise


def _linear_output(n_periods=11):
    """Noise-free multisine record of the linear 2nd-order knee (the SOPDT is the true model)."""
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=n_periods, rms=1.0, seed=0)
    p = dataclasses.replace(retuned_build(), lvdt_noise_m=0.0, lvdt_resolution_m=0.0)
    res = simulate(knee_plant([p], order=2, friction=False), Replay(ms.u), np.zeros(ms.u.size), seed=0)
    return res.t, ms, res.output("lvdt")[0]


def _noisy(t, ms, y, *, seed, pole, rel_rms=0.1):
    # AR(1) output noise e[k] = pole e[k-1] + w[k]; pole 0.995 puts most of its power below 1 Hz
    w = np.random.default_rng(seed).standard_normal(y.size)
    e = scipy.signal.lfilter([1.0], [1.0, -pole], w)
    e *= rel_rms * y.std() / e.std()
    return make_record(t, {"u": ms.u, "y": y + e}, band_hz=(5, 30), period_samples=ms.period_samples,
                       n_periods=ms.u.size // ms.period_samples)


@pytest.fixture(scope="module")
def linear():
    return _linear_output()


@pytest.mark.parametrize("pole, warns", [(0.995, True), (0.0, False)])
def test_coloured_output_noise_widens_the_intervals(linear, pole, warns):
    fit = fit_sopdt(_noisy(*linear, seed=3, pole=pole))
    coloured = [w for w in fit.warnings if "coloured" in w]
    assert bool(coloured) is warns
    if warns:
        assert fit.whiteness_p < 1e-6
        # widened, and at least to the robust interval wherever that was the larger
        assert all(fit.ci95[k] >= fit.robust_ci95[k] * (1 - 1e-12) for k in NAMES)
        assert max(fit.robust_ci95[k] / fit.ci95[k] for k in NAMES) == pytest.approx(1.0)
        assert fit.intervals_trusted  # widened by a covariance that holds for coloured noise
    else:
        assert fit.warnings == () and fit.robust_ci95 == {}


def test_widened_intervals_match_the_monte_carlo_scatter():
    # 16 realisations of the coloured noise on a 6-period record: the refined
    # (output-error) estimate scatters up to twice as far as the frequency-domain
    # covariance says (b0: interval/scatter 0.5 before); the batch-means sandwich
    # interval matches the scatter (1.96 sample std; measured 1.02-1.14) to within the
    # Monte-Carlo error of a 16-sample std (about ±18 %, one sigma)
    linear6 = _linear_output(n_periods=6)
    fits = [fit_sopdt(_noisy(*linear6, seed=s, pole=0.995)) for s in range(16)]
    err = np.array([[getattr(f.model, k) - getattr(TRUE, k) for k in NAMES] for f in fits])
    scatter = 1.96 * err.std(axis=0, ddof=1)
    ci = np.array([[f.ci95[k] for k in NAMES] for f in fits])
    assert np.all(ci.mean(axis=0) > 0.8 * scatter) and np.all(ci.mean(axis=0) < 1.5 * scatter), ci.mean(axis=0) / scatter
    coverage = np.mean(np.abs(err) <= ci, axis=0)
    assert np.all(coverage >= 0.85), coverage


def test_retune_carries_and_prints_the_warnings(capsys, tmp_path, linear):
    rec = _noisy(*linear, seed=3, pole=0.995)
    r = retune(rec, spring_n_per_m=70.6e3)
    assert any("coloured" in w for w in r.warnings)
    path = write_record(tmp_path / "coloured.csv", rec)
    out = tmp_path / "r.json"
    assert main(["retune", str(path), "--spring", "70.6e3", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("warning: ")]
    # the identification's own warnings, each naming the record, after the record checks' (here: no units)
    assert lines[-len(r.warnings):] == [f"warning: {path}: {w}" for w in r.warnings]
    assert json.loads(out.read_text())["warnings"] == list(r.warnings)


# --------------------------------------------------------------------------- ARX and inverse dynamics


def test_unstable_arx_warns():
    m = ArxModel(na=1, nb=1, nk=0, a=np.array([1.0, -1.05]), b=np.array([1.0]), dt_s=1e-3,
                 noise_var=1.0, cov=np.eye(2), n_samples=100)
    (w,) = arx_warnings(m, fit=90.0)
    assert "unstable" in w and "1.05" in w
    assert arx_warnings(dataclasses.replace(m, a=np.array([1.0, -0.95])), fit=90.0) == ()


def test_arx_on_noise_buried_output_warns_poor_fit():
    rec = read_any(PRBS)
    y = np.asarray(rec.y)
    noisy = dataclasses.replace(rec, signals={**rec.signals, "y": y + 3 * y.std() * np.random.default_rng(0)
                                              .standard_normal(y.size)})
    ident = identify_record(noisy, model="arx")
    assert ident.values["fit_percent"] < 50
    assert any("poor fit" in w for w in ident.warnings) and ident.values["intervals_trusted"] is False


def test_inverse_dynamics_with_inverted_input_warns():
    # the torque sign flipped: the data want a negative mass, held at the constraint 0
    rec = read_any(KNEE, output="theta")
    flipped = dataclasses.replace(rec, signals={**rec.signals, "u": -np.asarray(rec.u)})
    ident = identify_physical(flipped, input_gain_nm_per_a=0.3957)
    assert ident.warnings and ident.values["intervals_trusted"] is False
    assert any("positivity constraint" in w for w in ident.warnings) or any("poor fit" in w for w in ident.warnings)
