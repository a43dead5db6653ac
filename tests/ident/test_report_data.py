"""What the emps report states (workbench.ident.report_data), on a hand-made EMPS study.

The study is a stand-in with round numbers (the functions only read attributes), so every
table cell and stated number has a known answer.
"""

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from workbench.ident.emps import SATURATION_V
from workbench.ident.report_data import EMPS_PARAMETERS, emps_results, emps_tables, friction_characteristic
from workbench.ident.study import EMPS_REFERENCE_SOURCE, EMPS_UNITS


def _fit(mass, damping, coulomb, offset, fit):
    return NS(mass=mass, damping=damping, coulomb=coulomb, offset=offset, fit_percent=fit)


def _study():
    params = {"mass": 96.0, "damping": 200.0, "coulomb": 20.0, "offset": -3.0}
    inverse = NS(parameters=params, mass_std=0.1, damping_std=0.2, coulomb_std=0.3, offset_std=0.4, fit_percent=95.0,
                 active_constraints=(), n_samples_used=2480, **params)
    reference = {"mass": 95.0, "damping": 205.0, "coulomb": 20.0, "offset": -3.2}
    rel = {k: 100 * (params[k] - reference[k]) / abs(reference[k]) for k in reference}
    scores = NS(force_fit_percent=80.0, force_relative_error_percent=20.0, position_fit_percent=99.9,
                position_relative_error_percent=0.1, tracking_error_fit_percent=60.0)
    return NS(inverse=inverse, reference=reference, difference_from_reference_percent=rel,
              sensitivity_cutoffs_hz=(30.0, 50.0), sensitivity=(_fit(95.5, 201.0, 19.9, -3.1, 94.0),
                                                                _fit(96.0, 200.0, 20.0, -3.0, 95.0)),
              cross=NS(fit_percent=90.0, relative_error_percent=15.0), estimation=NS(scores=NS(
                  force_fit_percent=85.0, force_relative_error_percent=18.0)),
              validation=NS(scores=scores), reference_validation=NS(force_fit_percent=79.0,
                                                                     force_relative_error_percent=21.0),
              nominal_pulses=NS(force_fit_percent=70.0), law_error_percent={"estimation_percent": 0.5},
              kp_per_s=160.0, kv_v_s_per_m=243.0, gtau_n_per_v=35.0, pulse_height_v=4.9, pulse_scale=0.98,
              near_start_stop_error_share_percent=40.0)


def test_emps_tables():
    t = emps_tables(_study())
    p = t.parameters.set_index("parameter")
    assert list(p.index) == ["mass (kg)", "damping (N·s/m)", "coulomb (N)", "offset (N)"]
    assert p.loc["mass (kg)"].tolist() == pytest.approx([96.0, 0.1, 95.0, 100 / 95])  # +1/95 = 1.05 %
    assert p.loc["offset (N)", "difference (%)"] == pytest.approx(6.25)  # (−3 + 3.2) / 3.2
    assert t.max_reference_difference_percent == pytest.approx(6.25)  # the offset's, larger than mass's and Fv's
    assert t.sensitivity["cutoff (Hz)"].tolist() == [30.0, 50.0]
    assert t.sensitivity["Fv (N·s/m)"].tolist() == [201.0, 200.0]
    tests = t.tests.set_index("test")
    assert len(tests) == 6
    assert tests.loc["closed loop, pulses record: tracking error", "relative error (%)"] == ""  # not defined there
    assert tests.loc["same, reference parameters: force"].tolist() == [79.0, 21.0]
    assert tests.loc["IDIM cross-test on the pulses record (force)"].tolist() == [90.0, 15.0]


def test_friction_characteristic_is_what_the_model_leaves():
    # a force that is exactly M q̈ + Fv q̇ + Fc sign(q̇) + offset leaves exactly the friction law
    v = np.linspace(-0.2, 0.3, 11)
    acc = np.cos(np.arange(11.0))
    idm = NS(mass=96.0, damping=200.0, coulomb=20.0, offset=-3.0, velocity=v, acceleration=acc,
             force=96.0 * acc + 200.0 * v + 20.0 * np.sign(v) - 3.0)
    fc = friction_characteristic(idm, n=5)
    np.testing.assert_allclose(fc.friction_n, 200.0 * v + 20.0 * np.sign(v), atol=1e-12)
    np.testing.assert_array_equal(fc.velocity_m_per_s, v)
    np.testing.assert_allclose(fc.model_velocity_m_per_s, [-0.2, -0.075, 0.05, 0.175, 0.3])
    np.testing.assert_allclose(fc.model_friction_n, [-60.0, -35.0, 30.0, 55.0, 80.0])


def test_emps_results_numbers():
    st = _study()
    r = emps_results(st, cutoff_hz=50.0, decimate=10)
    assert {k: r[k] for k in EMPS_PARAMETERS} == st.inverse.parameters
    assert r["units"] == EMPS_UNITS and r["std_errors"] == {"mass": 0.1, "damping": 0.2, "coulomb": 0.3, "offset": 0.4}
    assert (r["cutoff_hz"], r["decimate"], r["n_samples_used"]) == (50.0, 10, 2480)
    assert r["validation_fit_percent"] == r["validation_force_fit_percent"] == 80.0  # the headline: simulated force
    assert r["estimation_closed_loop_force_fit_percent"] == 85.0
    assert r["reference"] == {**st.reference, "source": EMPS_REFERENCE_SOURCE}
    assert r["controller"]["saturation_v"] == SATURATION_V and r["controller"]["kp_per_s"] == 160.0
    assert r["validation_force_fit_percent_nominal_pulses"] == 70.0
    assert r["sensitivity"][0] == {"cutoff (Hz)": 30.0, "M (kg)": 95.5, "Fv (N·s/m)": 201.0, "Fc (N)": 19.9,
                                   "offset (N)": -3.1, "force fit (%)": 94.0}
    assert not any(isinstance(v, float) and math.isnan(v) for v in r.values())
