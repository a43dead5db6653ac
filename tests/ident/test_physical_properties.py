"""Properties of the SOPDT -> physical mapping (workbench.ident.physical), for mutation testing.

References: the forward model b0 = gain·c/J, a1 = d/J, a0 = k/J (the module's docstring and
workbench.params.ReducedParams.sopdt), the series springs S_total = S_c S_m/(S_c + S_m) and
k = n² S_total (brief, "Models"), and the delta method as its definition: half-width
1.96·sqrt(gᵀ Σ g) with g the gradient of the quantity by central differences of the mapping
itself (not its closed form).
"""

import dataclasses
import math

import numpy as np
import pytest

from workbench import params as wp
from workbench.errors import FitError
from workbench.ident.physical import physical_from_sopdt

S = wp.REPORT_SOPDT
COEFFS = ("b0", "a1", "a0", "delay_s")
FIELDS = ("inertia_kgm2", "damping_nms_per_rad", "stiffness_nm_per_rad", "gain_nm_per_a", "mass_kg",
          "damping_ns_per_m", "series_stiffness_n_per_m", "spring_n_per_m", "gain_n_per_a")
KNOWN = {"stiffness": {"stiffness_nm_per_rad": 0.7264}, "spring": {"spring_n_per_m": 70.6e3},
         "gain": {"input_gain_nm_per_a": 0.3957}}
# a covariance of (b0, a1, a0, delay) with the strong b0-a1 correlation of the knee's fit (~0.9)
_STD = np.array([0.1, 1.5, 30.0, 2e-4])
_CORR = np.array([[1.0, 0.9, 0.3, -0.2], [0.9, 1.0, 0.4, -0.1], [0.3, 0.4, 1.0, 0.0], [-0.2, -0.1, 0.0, 1.0]])
COV = _CORR * np.outer(_STD, _STD)


def _gradient(field, kw, p):
    g = []
    for name in COEFFS[:3]:
        step = 1e-6 * getattr(S, name)
        hi = physical_from_sopdt(dataclasses.replace(S, **{name: getattr(S, name) + step}), params=p, **kw)
        lo = physical_from_sopdt(dataclasses.replace(S, **{name: getattr(S, name) - step}), params=p, **kw)
        g.append((getattr(hi, field) - getattr(lo, field)) / (2 * step))
    return np.array(g)


@pytest.mark.parametrize("known", sorted(KNOWN))
@pytest.mark.parametrize("size", [3, 4])
def test_full_covariance_intervals_are_the_delta_method(known, size):
    # 1.96 sqrt(gᵀ Σ g) with the correlated Σ: the b0-a1 correlation must enter (it is 0.9 here)
    p = wp.retuned_build()
    kw = KNOWN[known]
    m = physical_from_sopdt(S, params=p, cov=COV[:size, :size], **kw)
    for field in FIELDS:
        g = _gradient(field, kw, p)
        want = wp.Z95 * math.sqrt(g @ COV[:3, :3] @ g)
        assert m.ci95[field] == pytest.approx(want, rel=1e-6, abs=1e-12 * abs(getattr(m, field))), field
    assert m.ci95["delay_s"] == (pytest.approx(wp.Z95 * 2e-4, rel=1e-12) if size == 4 else 0.0)


def test_diagonal_covariance_gives_the_independent_half_widths():
    # Σ = diag((h/1.96)²) is the independent case: the same intervals as ci95 = h
    half = {"b0": 0.2, "a1": 3.0, "a0": 60.0, "delay_s": 1e-4}
    cov = np.diag([(half[c] / wp.Z95) ** 2 for c in COEFFS])
    a = physical_from_sopdt(S, spring_n_per_m=70.6e3, cov=cov)
    b = physical_from_sopdt(S, spring_n_per_m=70.6e3, ci95=half)
    for field in FIELDS + ("delay_s",):
        assert a.ci95[field] == pytest.approx(b.ci95[field], rel=1e-9), field
    assert b.ci95["delay_s"] == 1e-4


def test_a_coefficient_left_out_of_ci95_counts_as_exact():
    # only a0 uncertain, stiffness known: J = k/a0, so hw(J) = J·h/a0 and the gain's, b0 J/c, the same relative
    m = physical_from_sopdt(S, stiffness_nm_per_rad=0.7264, ci95={"a0": 40.0})
    rel = 40.0 / S.a0
    assert m.ci95["inertia_kgm2"] == pytest.approx(m.inertia_kgm2 * rel, rel=1e-12)
    assert m.ci95["gain_nm_per_a"] == pytest.approx(m.gain_nm_per_a * rel, rel=1e-12)
    assert m.ci95["damping_nms_per_rad"] == pytest.approx(m.damping_nms_per_rad * rel, rel=1e-12)
    assert m.ci95["stiffness_nm_per_rad"] == 0.0 and m.ci95["spring_n_per_m"] == 0.0 and m.ci95["delay_s"] == 0.0


@pytest.mark.parametrize("known", sorted(KNOWN))
def test_physical_model_reproduces_the_sopdt_and_its_natural_frequency(known):
    # forward model: b0 = gain·c/J, a1 = d/J, a0 = k/J; f_n = sqrt(a0)/2π
    m = physical_from_sopdt(S, **KNOWN[known])
    j = m.inertia_kgm2
    assert m.gain_nm_per_a * m.output_gain_m_per_rad / j == pytest.approx(S.b0, rel=1e-12)
    assert m.damping_nms_per_rad / j == pytest.approx(S.a1, rel=1e-12)
    assert m.stiffness_nm_per_rad / j == pytest.approx(S.a0, rel=1e-12)
    assert m.natural_frequency_hz == pytest.approx(math.sqrt(S.a0) / (2 * math.pi), rel=1e-12)
    assert m.delay_s == S.delay_s
    # cable units: n = T1·T2, k = n² S_c S_m/(S_c + S_m)
    p = wp.retuned_build()
    n, sc = p.motor_to_cable_m_per_rad, p.cable_stiffness_n_per_m
    assert m.series_stiffness_n_per_m == pytest.approx(sc * m.spring_n_per_m / (sc + m.spring_n_per_m), rel=1e-12)
    assert m.stiffness_nm_per_rad == pytest.approx(n**2 * m.series_stiffness_n_per_m, rel=1e-12)
    red = m.reduced()
    assert (red.inertia_kgm2, red.damping_nms_per_rad, red.stiffness_nm_per_rad, red.torque_per_amp_nm,
            red.output_gain_m_per_rad, red.delay_s) == (j, m.damping_nms_per_rad, m.stiffness_nm_per_rad,
                                                        m.gain_nm_per_a, m.output_gain_m_per_rad, m.delay_s)


def test_gain_known_uses_the_params_output_gain():
    # gain known: the output gain c is params' (its spring), J = gain·c/b0
    p = wp.retuned_build().with_spring(120e3)
    m = physical_from_sopdt(S, input_gain_nm_per_a=0.4, params=p)
    assert m.output_gain_m_per_rad == p.output_gain_m_per_rad
    assert m.inertia_kgm2 == pytest.approx(0.4 * p.output_gain_m_per_rad / S.b0, rel=1e-12)


@pytest.mark.parametrize("known", sorted(KNOWN))
def test_the_given_params_cable_and_transmission_are_used(known):
    # a stiffer cable (250 kN/m) and a larger disc: k = n² S_c S_m/(S_c + S_m) with these n and S_c, not the defaults'
    p = dataclasses.replace(wp.retuned_build(), cable_stiffness_n_per_m=250e3, disc1_radius_m=40e-3)
    m = physical_from_sopdt(S, params=p, **KNOWN[known])
    n, sc = p.motor_to_cable_m_per_rad, p.cable_stiffness_n_per_m
    assert n != wp.retuned_build().motor_to_cable_m_per_rad
    assert m.stiffness_nm_per_rad == pytest.approx(n**2 * sc * m.spring_n_per_m / (sc + m.spring_n_per_m), rel=1e-12)
    assert m.mass_kg == pytest.approx(m.inertia_kgm2 / n**2, rel=1e-12)
    # c for the spring found (stiffness or spring known), or params' own (gain known: the docstring)
    c_of = p if known == "gain" else p.with_spring(m.spring_n_per_m)
    assert m.output_gain_m_per_rad == pytest.approx(c_of.output_gain_m_per_rad, rel=1e-12)
    if known == "spring":
        assert m.spring_n_per_m == 70.6e3


def test_no_intervals_without_ci95_or_cov():
    assert physical_from_sopdt(S, spring_n_per_m=70.6e3).ci95 is None


def test_a_stiffness_no_spring_gives_is_a_fit_error():
    # gain known, so k = a0·gain·c/b0; a tiny b0 makes k/n² exceed the cable's 150 kN/m
    with pytest.raises(FitError, match="non-physical stiffness"):
        physical_from_sopdt(dataclasses.replace(S, b0=1e-3), input_gain_nm_per_a=0.4)


@pytest.mark.parametrize("bad", [{"delay_s": -1e-3}, {"a0": math.inf}, {"b0": math.nan}])
def test_non_physical_delay_or_non_finite_coefficient_is_a_fit_error(bad):
    with pytest.raises(FitError, match="non-physical"):
        physical_from_sopdt(dataclasses.replace(S, **bad), spring_n_per_m=70.6e3)


def test_zero_damping_zero_delay_and_a_soft_model_are_physical():
    m = physical_from_sopdt(wp.Sopdt(b0=5.867, a1=0.0, a0=4072.0), spring_n_per_m=70.6e3)
    assert m.damping_nms_per_rad == 0.0 and m.delay_s == 0.0
    # any a0 > 0 is a spring: a0 = 0.5 1/s² (f_n 0.11 Hz) with the gain known
    soft = physical_from_sopdt(wp.Sopdt(b0=5e-4, a1=1.0, a0=0.5), input_gain_nm_per_a=0.4)
    assert soft.stiffness_nm_per_rad / soft.inertia_kgm2 == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize("kw, err", [
    ({"ci95": {"b0": -0.1}}, ValueError), ({"ci95": {"b0": math.inf}}, ValueError), ({"ci95": [0.1]}, TypeError),
    ({"cov": np.eye(2)}, ValueError), ({"cov": np.full((3, 3), np.nan)}, ValueError),
    ({"cov": np.diag([1e-3, 1.0, -1.0])}, ValueError),
    ({"params": "retuned"}, TypeError), ({"spring_n_per_m": math.inf}, ValueError),
])
def test_bad_intervals_and_params_are_refused(kw, err):
    kw = ({} if any(k in kw for k in KNOWN["stiffness"] | KNOWN["gain"]) else {"spring_n_per_m": 70.6e3}) | kw
    with pytest.raises(err):
        physical_from_sopdt(S, **kw)


def test_a_model_without_sopdt_fields_is_a_type_error():
    with pytest.raises(TypeError, match="Sopdt"):
        physical_from_sopdt(object(), spring_n_per_m=70.6e3)


@pytest.mark.parametrize("kw", [{"stiffness_nm_per_rad": 0.0}, {"input_gain_nm_per_a": 0.0},
                                {"input_gain_nm_per_a": math.inf}, {"spring_n_per_m": math.nan}])
def test_a_known_value_that_is_not_positive_and_finite_is_refused_as_such(kw):
    # refused by the input check (FitError is a ValueError too: the message tells them apart)
    with pytest.raises(ValueError, match="must be positive and finite"):
        physical_from_sopdt(S, **kw)


def test_a_coefficient_with_zero_variance_in_cov_is_exact():
    # a zero variance is a coefficient known exactly (as a key left out of ci95), not a bad covariance
    cov = np.diag([0.1**2, 1.5**2, 0.0, 0.0])
    a = physical_from_sopdt(S, spring_n_per_m=70.6e3, cov=cov)
    b = physical_from_sopdt(S, spring_n_per_m=70.6e3, ci95={"b0": wp.Z95 * 0.1, "a1": wp.Z95 * 1.5})
    for field in FIELDS:
        assert a.ci95[field] == pytest.approx(b.ci95[field], rel=1e-9), field
