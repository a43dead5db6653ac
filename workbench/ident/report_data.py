"""What the ``emps`` report states, computed from an :class:`~.study.EmpsStudy`.

:func:`emps_tables` (the parameter, cutoff-sensitivity and validation-test tables, as
DataFrames, and the largest difference from the published estimates),
:func:`friction_characteristic` (the friction the model leaves against velocity, and the
model's curve) and :func:`emps_results` (the report's ``results.json`` numbers), each a
frozen result or a plain dict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .emps import SATURATION_V
from .study import EMPS_REFERENCE_SOURCE, EMPS_UNITS

__all__ = ["EMPS_PARAMETERS", "EmpsTables", "emps_tables", "FrictionCharacteristic", "friction_characteristic",
           "emps_results"]

EMPS_PARAMETERS = ("mass", "damping", "coulomb", "offset")


@dataclass(frozen=True, eq=False)
class EmpsTables:
    """The ``emps`` report's tables; ``max_reference_difference_percent``: the largest |difference| (%)
    of the estimates from the published ones."""

    parameters: pd.DataFrame  # estimate, standard error, reference and difference (%) per parameter
    sensitivity: pd.DataFrame  # the estimates and force fit at each sensitivity cutoff
    tests: pd.DataFrame  # fit and relative error (%) of each validation test
    max_reference_difference_percent: float


def _sensitivity(st) -> pd.DataFrame:
    return pd.DataFrame([{"cutoff (Hz)": fc, "M (kg)": r.mass, "Fv (N·s/m)": r.damping, "Fc (N)": r.coulomb,
                          "offset (N)": r.offset, "force fit (%)": r.fit_percent}
                         for fc, r in zip(st.sensitivity_cutoffs_hz, st.sensitivity)])


def emps_tables(st) -> EmpsTables:
    """The parameter, sensitivity and validation tables of an EMPS study.

    Parameters
    ----------
    st : EmpsStudy
        :func:`~workbench.ident.study.emps_study`'s result.

    Returns
    -------
    EmpsTables
    """
    idm, rel = st.inverse, st.difference_from_reference_percent
    params = pd.DataFrame([{"parameter": f"{k} ({EMPS_UNITS[k]})", "estimate": idm.parameters[k],
                            "std error": getattr(idm, f"{k}_std"), "reference": st.reference[k],
                            "difference (%)": rel[k]} for k in EMPS_PARAMETERS])
    es, vs, rs = st.estimation.scores, st.validation.scores, st.reference_validation
    tests = [("IDIM cross-test on the pulses record (force)", st.cross.fit_percent, st.cross.relative_error_percent),
             ("closed loop, estimation record: force", es.force_fit_percent, es.force_relative_error_percent),
             ("closed loop, pulses record: position", vs.position_fit_percent, vs.position_relative_error_percent),
             ("closed loop, pulses record: tracking error", vs.tracking_error_fit_percent, ""),  # no relative error
             ("closed loop, pulses record: force", vs.force_fit_percent, vs.force_relative_error_percent),
             ("same, reference parameters: force", rs.force_fit_percent, rs.force_relative_error_percent)]
    return EmpsTables(parameters=params, sensitivity=_sensitivity(st),
                      tests=pd.DataFrame([{"test": n, "fit (%)": f, "relative error (%)": e} for n, f, e in tests]),
                      max_reference_difference_percent=max(abs(v) for v in rel.values()))


@dataclass(frozen=True, eq=False)
class FrictionCharacteristic:
    """The friction force the model leaves at each sample (measured force − M q̈ − offset, N) against the
    velocity (m/s), and the model's Fv q̇ + Fc sign(q̇) on ``n`` velocities spanning the data's."""

    velocity_m_per_s: np.ndarray
    friction_n: np.ndarray
    model_velocity_m_per_s: np.ndarray
    model_friction_n: np.ndarray


def friction_characteristic(idm, *, n: int = 801) -> FrictionCharacteristic:
    """The friction characteristic of an inverse-dynamics fit, data and model.

    Parameters
    ----------
    idm : InverseDynamics
        The fit (its filtered velocity, acceleration and force, and its parameters).
    n : int, optional
        Number of velocities for the model's curve.

    Returns
    -------
    FrictionCharacteristic
    """
    v = np.linspace(idm.velocity.min(), idm.velocity.max(), n)
    return FrictionCharacteristic(velocity_m_per_s=idm.velocity,
                                  friction_n=idm.force - idm.mass * idm.acceleration - idm.offset,
                                  model_velocity_m_per_s=v, model_friction_n=idm.damping * v + idm.coulomb * np.sign(v))


def emps_results(st, *, cutoff_hz: float, decimate: int) -> dict:
    """The numbers the ``emps`` report states, for its ``results.json``.

    Parameters
    ----------
    st : EmpsStudy
    cutoff_hz : float
        The cutoff the study ran with (Hz).
    decimate : int
        Its decimation.

    Returns
    -------
    dict
    """
    idm, law, vs = st.inverse, st.law_error_percent, st.validation.scores
    return {
        **idm.parameters, "units": EMPS_UNITS, "std_errors": {k: getattr(idm, f"{k}_std") for k in EMPS_PARAMETERS},
        "estimation_fit_percent": idm.fit_percent, "active_constraints": list(idm.active_constraints),
        "cutoff_hz": cutoff_hz, "decimate": decimate, "n_samples_used": idm.n_samples_used,
        # the headline validation number: closed-loop simulated force on the pulses record
        "validation_fit_percent": vs.force_fit_percent, "validation_force_fit_percent": vs.force_fit_percent,
        "validation_position_fit_percent": vs.position_fit_percent,
        "validation_tracking_error_fit_percent": vs.tracking_error_fit_percent,
        "validation_idm_cross_test_fit_percent": st.cross.fit_percent,
        "estimation_closed_loop_force_fit_percent": st.estimation.scores.force_fit_percent,
        "validation_force_error_share_near_start_stop_percent": st.near_start_stop_error_share_percent,
        "reference": {**st.reference, "source": EMPS_REFERENCE_SOURCE},
        "difference_from_reference_percent": st.difference_from_reference_percent,
        "reference_validation_force_fit_percent": st.reference_validation.force_fit_percent,
        "controller": {"law": "vir[k] = sat(kv*(kp*(qg[k]-qm[k]) - (qm[k]-qm[k-2])/(2*dt)) + pulse_scale*pulses_N[k])",
                       "kp_per_s": st.kp_per_s, "kv_v_s_per_m": st.kv_v_s_per_m, "gtau_n_per_v": st.gtau_n_per_v,
                       "saturation_v": SATURATION_V, "vir_reproduction_error_percent": law},
        "pulses_unit": "V (added to the drive command)", "pulse_height_v": st.pulse_height_v,
        "pulse_scale": st.pulse_scale,
        "validation_force_fit_percent_nominal_pulses": st.nominal_pulses.force_fit_percent,
        "sensitivity": _sensitivity(st).to_dict(orient="records"),
    }
