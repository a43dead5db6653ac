"""Retuning (control.retune) against its documented composition, piece by piece, on a built-in record.

Documented: identify the record (SOPDT, mapped to physical parameters with the spring or the
stiffness known, against ``old_params``), redesign the report's LQG on the identified model, and
analyse *both* designs on the identified plant with its delay; the PIDs are SIMC on the old and
the identified SOPDT.
"""

from pathlib import Path

import numpy as np
import pytest

from workbench.control.analysis import analyse_loop
from workbench.control.lqg import report_lqg
from workbench.control.pid import pid_simc
from workbench.control.retune import retune
from workbench.data import read_any
from workbench.ident.identify import identify_sopdt
from workbench.params import first_build, reduce, reflected_stiffness, retuned_build
from workbench.plant import second_order

DATA = Path(__file__).resolve().parents[2] / "datasets" / "knee_multisine_5_30hz.csv"
SPRING = 70.6e3


@pytest.fixture(scope="module")
def record():
    return read_any(DATA)


@pytest.fixture(scope="module")
def result(record):
    return retune(record, spring_n_per_m=SPRING)


def _same_analysis(a, b):
    for k in ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "bandwidth_hz", "ms", "stable"):
        assert getattr(a, k) == pytest.approx(getattr(b, k), rel=1e-12), k
    np.testing.assert_allclose(a.loop_gain, b.loop_gain, rtol=1e-12)


def test_identification_and_model_are_the_sopdt_mapping(record, result):
    ident = identify_sopdt(record, spring_n_per_m=SPRING, params=first_build())
    assert result.identified == ident.values
    assert result.model == ident.fitted[1].reduced()
    assert result.warnings == ident.warnings


def test_designs_and_analyses_on_the_identified_plant(result):
    model = result.model
    old_model = reduce(first_build())  # the default old_params
    for got, ref in ((result.new, report_lqg(model)), (result.old, report_lqg(old_model))):
        np.testing.assert_allclose(got.K, ref.K, rtol=1e-12)
        np.testing.assert_allclose(got.L, ref.L, rtol=1e-12)
    assert not np.allclose(result.new.K, result.old.K, rtol=1e-3)  # the two designs differ
    # both analysed on the identified plant, with the identified delay (not the old plant)
    plant = second_order(model)
    _same_analysis(result.new_analysis, analyse_loop(plant, report_lqg(model).controller_ss(), delay_s=model.delay_s))
    _same_analysis(result.old_analysis,
                   analyse_loop(plant, report_lqg(old_model).controller_ss(), delay_s=model.delay_s))
    # (the report's weights leave a tiny loop gain, PM infinite: the bandwidth is the plant's, and tells them apart)
    assert result.old_analysis.bandwidth_hz != pytest.approx(
        analyse_loop(second_order(old_model), report_lqg(old_model).controller_ss(),
                     delay_s=old_model.delay_s).bandwidth_hz, rel=1e-3)
    assert result.new_pid == pid_simc(model.sopdt())
    assert result.old_pid == pid_simc(old_model.sopdt())
    assert result.new_pid != result.old_pid


def test_the_stiffness_gives_what_the_spring_gives(record, result):
    # k = the first build's reflected stiffness of the spring (params.reflected_stiffness)
    r = retune(record, stiffness_nm_per_rad=reflected_stiffness(SPRING, params=first_build()))
    assert r.model.stiffness_nm_per_rad == pytest.approx(result.model.stiffness_nm_per_rad, rel=1e-9)
    np.testing.assert_allclose(r.new.K, result.new.K, rtol=1e-6)


def test_old_params_are_used_for_the_mapping_and_the_old_design(record):
    old = retuned_build()
    r = retune(record, spring_n_per_m=SPRING, old_params=old)
    np.testing.assert_allclose(r.old.K, report_lqg(reduce(old)).K, rtol=1e-12)
    assert r.old_pid == pid_simc(reduce(old).sopdt())
    assert r.model == identify_sopdt(record, spring_n_per_m=SPRING, params=old).fitted[1].reduced()


def test_the_mapping_uses_the_old_builds_cable(record, result):
    # k = S_c S_m/(S_c + S_m)·T² with the old build's cable S_c (params.reflected_stiffness_nm_per_rad):
    # a cable twice as stiff gives another k for the same spring (identify_sopdt's own default build would not)
    old = first_build().replace(cable_stiffness_n_per_m=2 * first_build().cable_stiffness_n_per_m)
    r = retune(record, spring_n_per_m=SPRING, old_params=old)
    assert r.model.stiffness_nm_per_rad == pytest.approx(reflected_stiffness(SPRING, params=old), rel=1e-9)
    assert r.model.stiffness_nm_per_rad != pytest.approx(result.model.stiffness_nm_per_rad, rel=1e-3)


@pytest.mark.parametrize("kwargs", [{}, {"spring_n_per_m": SPRING, "stiffness_nm_per_rad": 3.0}])
def test_exactly_one_known_value(record, kwargs):
    with pytest.raises(ValueError, match="^give exactly one of spring_n_per_m and stiffness_nm_per_rad$"):
        retune(record, **kwargs)


def test_progress_bar_only_when_asked(record, capsys):
    retune(record, spring_n_per_m=SPRING)
    assert capsys.readouterr().err == ""
    retune(record, spring_n_per_m=SPRING, progress=True)
    err = capsys.readouterr().err
    assert "3/3" in err
    # each stage named as it starts, in stages; the bar cleared at the end (leave=False: no line left)
    for stage in ("retune: SOPDT fit", "retune: LQG design", "retune: loop analysis"):
        assert f"\r{stage}: " in err, stage
    assert "stage/s]" in err or "s/stage]" in err  # the unit: stages (tqdm inverts a rate below 1/s)
    assert "\n" not in err and err.endswith("\r")
