"""Parameters and presets against the brief's numbers (docs/knee-model.md)."""

import dataclasses
import math

import pytest

from workbench.params import (
    REPORT_SOPDT,
    KneeParams,
    first_build,
    reduce,
    reflected_stiffness,
    retuned_build,
    spring_from_reflected_stiffness,
)


def test_motor_side_inertia_is_the_reports_163_6e_6():
    # brief: J_mtotal = J_m + (M_c T2^2 + J_as + J_d1) T1^2 ≈ 163.6e-6 kg m^2
    assert first_build().motor_side_inertia_kgm2 == pytest.approx(163.6e-6, rel=5e-4)


def test_factor_1_1_between_physical_and_identified_inertia():
    # brief: 163.6e-6 is 1/1.09 of the identified 1.7839e-4
    ratio = reduce(retuned_build()).inertia_kgm2 / first_build().motor_side_inertia_kgm2
    assert ratio == pytest.approx(1.09, abs=0.005)


@pytest.mark.parametrize(
    "reflection, mass_kg",
    [("physical", (361.555e-6 + 47e-6) / 47e-3**2), ("report", (361.555e-6 + 47e-6) * 47e-3**2)],
)
def test_knee_side_mass_both_conventions(reflection, mass_kg):
    p = dataclasses.replace(first_build(), knee_reflection=reflection)
    assert p.knee_side_mass_kg == pytest.approx(mass_kg, rel=1e-12)


def test_knee_side_mass_values_from_brief():
    assert first_build().knee_side_mass_kg == pytest.approx(0.185, rel=2e-3)
    assert dataclasses.replace(first_build(), knee_reflection="report").knee_side_mass_kg == pytest.approx(9.0e-7, rel=5e-3)


def test_retuned_build_reproduces_reports_identified_model():
    r = reduce(retuned_build())
    assert r.inertia_kgm2 == pytest.approx(1.7839e-4, rel=1e-12)
    assert r.damping_nms_per_rad == pytest.approx(11.6e-3, rel=1e-12)
    h = r.sopdt()
    assert h.b0 == pytest.approx(REPORT_SOPDT.b0, rel=1e-12)
    # brief: "Check: k/J = 4072"; a1 = d/J = 65.01 (J and d are rounded in the report)
    assert h.a0 == pytest.approx(4072.0, rel=1e-4)
    assert h.a1 == pytest.approx(65.01, rel=5e-4)
    assert h.delay_s == 7e-3


def test_reflected_stiffness_formula():
    # k = S_c S_m/(S_c+S_m) * (T1 T2)^2
    sc, sm, n = 150e3, 70.6e3, 31.12e-3 / 8
    assert reflected_stiffness(70.6e3) == pytest.approx(sc * sm / (sc + sm) * n**2, rel=1e-14)
    assert reflected_stiffness(70.6e3) == pytest.approx(0.72642, rel=1e-4)


@pytest.mark.parametrize("spring", [20e3, 70.6e3, 180e3, 1e6])
def test_spring_round_trip(spring):
    assert spring_from_reflected_stiffness(reflected_stiffness(spring)) == pytest.approx(spring, rel=1e-12)


def test_spring_from_impossible_stiffness_is_rejected():
    too_stiff = 150e3 * (31.12e-3 / 8) ** 2 * 1.01  # beyond the cable's own stiffness
    with pytest.raises(ValueError, match="cable stiffness"):
        spring_from_reflected_stiffness(too_stiff)


def test_with_spring_is_one_call_and_changes_only_the_spring():
    a, b = first_build(), first_build().with_spring(70.6e3)
    diff = {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)}
    assert diff == {"spring_stiffness_n_per_m"}


def test_lower_mode_near_10_6_hz_for_physical_inertia():
    # brief: lower mode ≈ 10.6 Hz = sqrt(k/J_mtotal)/2π with the 70.6e3 spring
    p = first_build().with_spring(70.6e3)
    f = math.sqrt(p.reflected_stiffness_nm_per_rad / p.motor_side_inertia_kgm2) / (2 * math.pi)
    assert f == pytest.approx(10.6, abs=0.05)


@pytest.mark.parametrize(
    "field, value", [("spring_stiffness_n_per_m", -1.0), ("coulomb_nm", float("nan")), ("stiction_nm", 0.0)]
)
def test_invalid_parameters_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(first_build(), **{field: value})


def test_replace_rejects_unknown_names():
    with pytest.raises(TypeError, match="unknown KneeParams field"):
        KneeParams().replace(sprng=1.0)


def test_rigid_reduction_is_the_reports_formula():
    p = retuned_build()
    n = p.motor_to_cable_m_per_rad
    r = reduce(p, method="rigid")
    assert r.inertia_kgm2 == pytest.approx(p.motor_side_inertia_kgm2 + p.knee_side_mass_kg * n**2, rel=1e-14)
