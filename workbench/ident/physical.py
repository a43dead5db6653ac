"""Physical parameters from an identified SOPDT model.

:func:`physical_from_sopdt` maps ``b0 / (s² + a1 s + a0) · e^{-sτ}`` (current -> LVDT) to the
knee's motor-domain model ``J θ'' + d θ' + k θ = gain·i``, ``X = c·θ``, given one of stiffness,
measure spring or input gain, with first-order (delta-method) intervals. The other two
physical estimators live beside it: :mod:`.idim` (inverse dynamics) and :mod:`.free_decay`.
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import FitError
from ..params import Z95, KneeParams, ReducedParams, Sopdt, reflected_stiffness, retuned_build, spring_from_reflected_stiffness

__all__ = [
    "PhysicalModel",
    "physical_from_sopdt",
]


_SOPDT_PARAMS = ("b0", "a1", "a0")
_CI_KEYS = _SOPDT_PARAMS + ("delay_s",)


@dataclass(frozen=True)
class PhysicalModel:
    """The knee's 2nd-order model in physical units, from an identified SOPDT.

    Motor domain (at the motor shaft): ``inertia_kgm2`` J, ``damping_nms_per_rad`` d,
    ``stiffness_nm_per_rad`` k, ``gain_nm_per_a`` (torque per ampere of command),
    ``delay_s``. The same reflected into cable translation at disc 1 (n = T1·T2 m/rad):
    ``mass_kg`` = J/n², ``damping_ns_per_m`` = d/n², ``series_stiffness_n_per_m`` = k/n²
    (cable and measure spring in series), ``spring_n_per_m`` (the measure spring that
    series stiffness implies with the cable's), ``gain_n_per_a`` = gain/n.
    ``output_gain_m_per_rad`` is the c used; ``known`` which quantity was given
    (``"stiffness"``, ``"spring"`` or ``"gain"``); ``ci95`` the 95 % half-widths of the
    fields above (same names), or None.
    """

    inertia_kgm2: float
    damping_nms_per_rad: float
    stiffness_nm_per_rad: float
    gain_nm_per_a: float
    delay_s: float
    mass_kg: float
    damping_ns_per_m: float
    series_stiffness_n_per_m: float
    spring_n_per_m: float
    gain_n_per_a: float
    output_gain_m_per_rad: float
    known: str
    ci95: Mapping[str, float] | None = None

    @property
    def natural_frequency_hz(self) -> float:
        """Undamped natural frequency √(k/J)/2π (Hz)."""
        return math.sqrt(self.stiffness_nm_per_rad / self.inertia_kgm2) / (2 * math.pi)

    def reduced(self) -> ReducedParams:
        """As :class:`~workbench.params.ReducedParams`, for :mod:`workbench.plant` and the simulator."""
        return ReducedParams(
            inertia_kgm2=self.inertia_kgm2,
            damping_nms_per_rad=self.damping_nms_per_rad,
            stiffness_nm_per_rad=self.stiffness_nm_per_rad,
            output_gain_m_per_rad=self.output_gain_m_per_rad,
            torque_per_amp_nm=self.gain_nm_per_a,
            delay_s=self.delay_s,
        )


def _check_sopdt(model) -> tuple[float, float, float, float]:
    try:
        b0, a1, a0, delay = (float(getattr(model, f)) for f in ("b0", "a1", "a0", "delay_s"))
    except (AttributeError, TypeError, ValueError):
        raise TypeError(f"model must be a Sopdt (b0, a1, a0, delay_s), got {type(model).__name__}") from None
    if not all(math.isfinite(v) for v in (b0, a1, a0, delay)):
        raise FitError(f"non-physical model: non-finite coefficient (b0={b0}, a1={a1}, a0={a0}, delay={delay})")
    if a0 <= 0:
        raise FitError(f"non-physical model: a0 = {a0:g} <= 0 (stiffness/inertia must be positive)")
    if b0 <= 0:
        raise FitError(f"non-physical model: b0 = {b0:g} <= 0 (input gain/inertia must be positive)")
    if a1 < 0:
        raise FitError(f"non-physical model: a1 = {a1:g} < 0 (negative damping)")
    if delay < 0:
        raise FitError(f"non-physical model: delay {delay:g} s < 0")
    return b0, a1, a0, delay


def _check_ci95(ci95) -> dict[str, float]:
    if not isinstance(ci95, Mapping):
        raise TypeError(f"ci95 must be a mapping of b0/a1/a0/delay_s to half-widths, got {type(ci95).__name__}")
    unknown = sorted(set(ci95) - set(_CI_KEYS))
    if unknown:
        raise ValueError(f"unknown ci95 key(s) {', '.join(map(repr, unknown))} (allowed: {', '.join(_CI_KEYS)})")
    out = {}
    for name in _CI_KEYS:
        h = float(ci95.get(name, 0.0))  # a coefficient not listed is taken as exact
        if not (math.isfinite(h) and h >= 0):
            raise ValueError(f"ci95[{name!r}] must be a finite half-width >= 0, got {ci95.get(name)!r}")
        out[name] = h
    return out


def physical_from_sopdt(
    model: Sopdt,
    *,
    stiffness_nm_per_rad: float | None = None,
    spring_n_per_m: float | None = None,
    input_gain_nm_per_a: float | None = None,
    params: KneeParams | None = None,
    ci95: Mapping[str, float] | None = None,
    cov: np.ndarray | None = None,
) -> PhysicalModel:
    """Physical parameters of ``J θ'' + d θ' + k θ = gain·i``, ``X = c θ`` from a SOPDT model.

    ``b0 = gain·c/J``, ``a1 = d/J``, ``a0 = k/J``: three equations in four unknowns, so
    one of k, the measure spring or the gain must be known. Stiffness known: ``J = k/a0``,
    ``d = a1 J``, ``gain = b0 J / c``; gain known: ``J = gain·c/b0``, ``d = a1 J``,
    ``k = a0 J``. The output gain c = (S_total/S_m)·n depends on the measure spring: it is
    taken for the given spring, for the spring the given stiffness implies, or (gain
    known) for ``params``' spring.

    Parameters
    ----------
    model : Sopdt
        Identified current (A) -> LVDT (m) model.
    stiffness_nm_per_rad, spring_n_per_m, input_gain_nm_per_a : float, optional
        Exactly one: the motor-domain stiffness (N·m/rad), the measure spring (N/m,
        converted with :func:`~workbench.params.reflected_stiffness`), or the current
        to torque gain (N·m/A).
    params : KneeParams, optional
        Transmissions and cable stiffness; default :func:`~workbench.params.retuned_build`.
    ci95 : Mapping[str, float], optional
        95 % half-widths of ``b0``, ``a1``, ``a0`` and optionally ``delay_s`` (a missing
        key counts as exact). Propagated to the derived quantities by the delta method (first order, the
        coefficients taken as independent: no covariance is given).
    cov : numpy.ndarray, optional
        3×3 or 4×4 covariance of (b0, a1, a0[, delay_s]); when given, the intervals come from it
        instead of ``ci95``.

    Returns
    -------
    PhysicalModel

    Raises
    ------
    ValueError
        Not exactly one known quantity, or it is not positive and finite.
    FitError
        Non-physical model (a0 <= 0, b0 <= 0, a1 < 0, negative delay), or a stiffness
        the cable cannot give in series with any spring.

    Examples
    --------
    The SOPDT fit of a simulated record mapped back with the known measure spring, against the
    knee's reduced parameters:

    >>> from workbench.params import reduce, retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.ident import fit_sopdt, physical_from_sopdt
    >>> p = retuned_build()
    >>> fit = fit_sopdt(multisine_record(p, n_periods=4, seed=0))
    >>> phys = physical_from_sopdt(fit.model, spring_n_per_m=p.spring_stiffness_n_per_m, params=p)
    >>> round(phys.inertia_kgm2 * 1e4, 3), round(reduce(p).inertia_kgm2 * 1e4, 3)  # 1e-4 kg·m²
    (1.78, 1.784)
    >>> round(phys.stiffness_nm_per_rad, 3), round(phys.gain_nm_per_a, 3)
    (0.726, 0.397)
    """
    given = [(name, v) for name, v in (("stiffness", stiffness_nm_per_rad), ("spring", spring_n_per_m),
                                       ("gain", input_gain_nm_per_a)) if v is not None]
    if len(given) != 1:
        raise ValueError(
            "give exactly one of stiffness_nm_per_rad, spring_n_per_m, input_gain_nm_per_a "
            f"(got {', '.join(n for n, _ in given) or 'none'})"
        )
    known, value = given[0][0], float(given[0][1])
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"the known {known} must be positive and finite, got {given[0][1]!r}")
    p = retuned_build() if params is None else params
    if not isinstance(p, KneeParams):
        raise TypeError(f"params must be KneeParams, got {type(p).__name__}")
    b0, a1, a0, delay = _check_sopdt(model)
    sigma_rel = None
    if cov is not None:
        # full covariance of (b0, a1, a0[, delay]): the fit's coefficients are strongly
        # correlated (b0-a1 ~0.9 on the knee), which independent half-widths would ignore
        cov = np.asarray(cov, dtype=float)
        if cov.shape not in ((3, 3), (4, 4)) or not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
            raise ValueError("cov must be a finite 3x3 or 4x4 covariance of (b0, a1, a0[, delay]) with variances "
                             f">= 0, got shape {cov.shape}")
        theta = np.array([b0, a1, a0])
        sigma_rel = cov[:3, :3] / np.outer(theta, theta)
        # the coefficients' intervals come from sigma_rel below; only the delay's is taken as it is
        ci95 = {"delay_s": Z95 * math.sqrt(cov[3, 3]) if cov.shape == (4, 4) else 0.0}
    half = None if ci95 is None else _check_ci95(ci95)
    n = p.motor_to_cable_m_per_rad

    if known in ("stiffness", "spring"):
        if known == "spring":
            spring, k = value, reflected_stiffness(value, params=p)
        else:
            k = value
            spring = spring_from_reflected_stiffness(k, params=p)  # ValueError if the cable cannot give k
        c = p.with_spring(spring).output_gain_m_per_rad
        inertia = k / a0
        gain = b0 * inertia / c
        # exponents of (b0, a1, a0) in each product-of-powers quantity
        powers = {"inertia": (0, 0, -1), "damping": (0, 1, -1), "stiffness": (0, 0, 0), "gain": (1, 0, -1)}
    else:
        gain = value
        c = p.output_gain_m_per_rad
        inertia = gain * c / b0
        k = a0 * inertia
        try:
            spring = spring_from_reflected_stiffness(k, params=p)
        except ValueError:
            raise FitError(
                f"non-physical stiffness {k:.4g} N·m/rad: in series with the {p.cable_stiffness_n_per_m:g} N/m cable "
                "no measure spring gives it"
            ) from None
        powers = {"inertia": (-1, 0, 0), "damping": (-1, 1, 0), "stiffness": (-1, 0, 1), "gain": (0, 0, 0)}
    damping = a1 * inertia

    values = {"inertia": inertia, "damping": damping, "stiffness": k, "gain": gain}
    intervals = None
    if half is not None:
        coeffs = (b0, a1, a0)
        if sigma_rel is not None:  # delta method with the full covariance: 1.96·sqrt(gᵀ Σ_rel g)
            rel = {q: Z95 * math.sqrt(max(float(np.asarray(pw) @ sigma_rel @ np.asarray(pw)), 0.0))
                   for q, pw in powers.items()}
        else:
            rel = {q: math.sqrt(sum((e * half[name] / v) ** 2 for e, name, v in zip(pw, _SOPDT_PARAMS, coeffs)))
                   for q, pw in powers.items()}
        hw = {q: abs(values[q]) * rel[q] for q in values}
        # S_m = S_c s / (S_c - s), s = k/n²: dS_m/dk = S_c² / (S_c - s)² / n²
        sc, s_tot = p.cable_stiffness_n_per_m, k / n**2
        hw_spring = sc**2 / (sc - s_tot) ** 2 / n**2 * hw["stiffness"]
        intervals = types.MappingProxyType({
            "inertia_kgm2": hw["inertia"],
            "damping_nms_per_rad": hw["damping"],
            "stiffness_nm_per_rad": hw["stiffness"],
            "gain_nm_per_a": hw["gain"],
            "delay_s": half["delay_s"],
            "mass_kg": hw["inertia"] / n**2,
            "damping_ns_per_m": hw["damping"] / n**2,
            "series_stiffness_n_per_m": hw["stiffness"] / n**2,
            "spring_n_per_m": hw_spring,
            "gain_n_per_a": hw["gain"] / n,
        })
    return PhysicalModel(
        inertia_kgm2=inertia,
        damping_nms_per_rad=damping,
        stiffness_nm_per_rad=k,
        gain_nm_per_a=gain,
        delay_s=delay,
        mass_kg=inertia / n**2,
        damping_ns_per_m=damping / n**2,
        series_stiffness_n_per_m=k / n**2,
        spring_n_per_m=spring,
        gain_n_per_a=gain / n,
        output_gain_m_per_rad=c,
        known=known,
        ci95=intervals,
    )
