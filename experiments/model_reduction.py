"""4th-order two-domain model against the reduced 2nd-order model, for both springs."""

import numpy as np

from workbench import params as wp
from workbench import plant
from workbench.control.study import knee_side_damped, model_reduction, reduction_error_db
from workbench.experiments import run_script
from workbench.report import bode, figure

TITLE = "Model reduction: 4th-order two-domain model vs the 2nd-order control model"

BAND_HZ = (5.0, 30.0)
NYQUIST_HZ = 0.5 / wp.DT_S
MAIN = "retuned build, S_m = 70.6e3 N/m"


def _bode_figures(report, mr):
    f = np.logspace(0, np.log10(400), 600)
    band = f"{BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz"
    for label, p in mr.builds.items():
        gain = p.torque_per_amp_nm
        s4, s4r = mr.cases[(label, "physical")].s4, mr.cases[(label, "report")].s4
        curves = [
            {"f_hz": f, "h": gain * plant.freqresp(s4, f), "label": "4th order, M = J/r² (physical)"},
            {"f_hz": f, "h": gain * plant.freqresp(s4r, f), "label": "4th order, M = J·r² (report)", "style": {"ls": ":"}},
            {"f_hz": f, "h": gain * plant.freqresp(plant.second_order(p), f), "label": "2nd order, static reduction", "style": {"ls": "--"}},
            {"f_hz": f, "h": gain * plant.freqresp(plant.second_order(p, method="rigid"), f), "label": "2nd order, rigid (report's)", "style": {"ls": "-."}},
        ]
        if label == MAIN:
            curves.append({"f_hz": f, "h": plant.freqresp(plant.sopdt_tf(wp.REPORT_SOPDT), f),
                           "label": "report's identified H(s) (delay removed)", "style": {"color": "k", "lw": 0.8}})
        fig, _ = bode(curves, title=f"Current → LVDT, {label} (delay not shown)", band_hz=BAND_HZ, magnitude_unit="m/A")
        slug = "180k" if p.spring_stiffness_n_per_m == 180e3 else "70k6"
        report.figure(fig, f"bode_{slug}", f"Current to LVDT, {label}: both 4th-order models and both reductions; {band} band shaded.")

    fig, ax = figure()
    fe = np.logspace(0, 2, 400)
    for label, p in mr.builds.items():
        for method, ls in (("static", "-"), ("rigid", "--")):
            ax.semilogx(fe, reduction_error_db(p, fe, method=method), ls=ls, label=f"{label}, {method} reduction")
    ax.axvspan(*BAND_HZ, color="0.9", zorder=0)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|H₄| / |H₂| (dB)")
    ax.set_title("Magnitude error of the 2nd-order model against the physical 4th-order model")
    ax.legend()
    report.figure(fig, "reduction_error", f"Magnitude error of each reduction against the physical 4th-order model; {band} band shaded.")

    p = mr.builds[MAIN]
    fd = np.logspace(0, np.log10(400), 600)
    h2 = plant.freqresp(plant.second_order(p), fd)
    fig, (ax_m, ax_p) = figure(nrows=2, sharex=True)
    for name, c in mr.cable_damping.items():
        ratio = plant.freqresp(plant.fourth_order(knee_side_damped(p, c.zeta)), fd) / h2
        label = f"{name.replace('_', ' ')}, ζ = {c.zeta:.2f}"
        ax_m.semilogx(fd, 20 * np.log10(np.abs(ratio)), label=label)
        ax_p.semilogx(fd, -np.degrees(np.unwrap(np.angle(ratio))), label=label)
    for ax in (ax_m, ax_p):
        ax.axvspan(*BAND_HZ, color="0.9", zorder=0)
    ax_m.set_ylabel("|H₄| / |H₂| (dB)")
    ax_p.set_ylabel("lag of H₄ behind H₂ (°)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_m.set_title("Cable-side damping moved to the knee side, the 2nd-order model kept")
    ax_m.legend()
    report.figure(fig, "cable_damping", "The physical 4th-order model against the unchanged static reduction for the assumed "
                  "cable-side damping, the smallest damping with real cable-side poles, and all cable damping on the knee "
                  f"side; {band} band shaded.")


def build(report, *, seed):
    builds = {"first build, S_m = 180e3 N/m": wp.first_build(), MAIN: wp.retuned_build()}
    mr = model_reduction(builds, main_build=MAIN, band_hz=BAND_HZ)
    main_case, p_ret = mr.main, builds[MAIN]
    red = wp.reduce(p_ret)
    rep_modes = np.unique(np.round(mr.cases[(MAIN, "report")].c4.mode_frequencies_hz, 1))
    band = f"{BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz"
    report.text(f"""
The 4th-order model has two domains: the motor rotation (motor, gearbox, disc 1 and the
cable mass, one inertia J = {p_ret.motor_side_inertia_kgm2 - p_ret.extra_motor_inertia_kgm2:.4e} kg·m² from the table,
plus {p_ret.extra_motor_inertia_kgm2:.3e} kg·m² unmodelled inertia that the retuned build carries to match the
report's identified model, the "factor 1.1") and the cable translation at
disc 2 (disc 2 plus shin reflected to a mass M), coupled by the cable spring S_c and
held by the measure spring S_m. The 2nd-order control model moves the knee side into the
motor domain. Two questions from the brief are settled here: how M is reflected, and
what the reduction neglects.

**Reflection.** A rotational inertia J on a disc of radius r moving a cable at v = r·ω
has kinetic energy ½Jω² = ½(J/r²)v², so M = J/r² = {p_ret.knee_side_mass_kg:.4f} kg is the physical
value. The report's J·r² gives M = {mr.cases[(MAIN, 'report')].params.knee_side_mass_kg:.3e} kg: a fictitious cable-side
mode far above any frequency the rig can see, and the badly scaled A matrix the report
found "numerically unusable". The problem is the model, not the numerics; balancing
(a diagonal similarity, LAPACK gebal) shrinks the condition number but cannot make a
{mr.cases[(MAIN, 'report')].cable_mode_hz / 1e3:.0f} kHz mode physical. With the knee-side damper on that tiny mass the mode splits into
two real poles, near {rep_modes[-1] / 1e6:.1f} MHz and {rep_modes[-2]:.0f} Hz, a first-order lag the physical model
does not have.

**Reduction.** The default reduction condenses the knee side statically (below the
cable mode it travels S_c/(S_c+S_m) times the cable at disc 1); the report's own
reduction treats the cable as rigid. With the same physical parameters the static
reduction stays within {main_case.max_mag_error_db:.2f} dB and {main_case.max_phase_error_deg:.1f}° of the 4th-order model in {band}
(the phase error grows towards {BAND_HZ[1]:g} Hz: the neglected cable mode's lag), the
rigid one within {main_case.max_mag_error_db_rigid:.2f} dB (it over-counts the knee-side mass and damper).
The retuned build's reduced parameters are the report's identified ones,
J = {red.inertia_kgm2:.5e} kg·m², d = {red.damping_nms_per_rad:.4e} N·m·s/rad,
k = {red.stiffness_nm_per_rad:.5f} N·m/rad (k/J = {red.stiffness_nm_per_rad / red.inertia_kgm2:.1f} s⁻², the report's {wp.REPORT_SOPDT.a0:g}).
""")

    report.section("Poles and conditioning")
    report.table([{
        "build": label, "knee-side mass": refl,
        "4th-order mode freqs (Hz)": ", ".join(f"{f:.1f}" for f in np.unique(np.round(c.c4.mode_frequencies_hz, 1))),
        "cond(A) 4th": c.c4.cond_a, "cond(A) 4th balanced": c.c4_balanced.cond_a,
        "eig spread 4th": c.c4.eig_spread, "cond(A) 2nd": c.c2.cond_a,
        "undamped cable mode (Hz)": c.cable_mode_hz,
        f"max dB error {band}, static": c.max_mag_error_db, "same, rigid": c.max_mag_error_db_rigid,
    } for (label, refl), c in mr.cases.items()], digits=3)
    cable_hz = mr.main.cable_mode_hz
    damping = mr.cable_damping
    nom, crit, full = damping["assumed"], damping["critical"], damping["knee_side_only"]
    report.text(f"""
Mode frequencies are |λ|/2π of the poles; the undamped cable mode is √((S_c+S_m)/M)/2π.
With the physical mass the cable-side mode lies near {cable_hz:.0f} Hz ({p_ret.spring_stiffness_n_per_m / 1e3:g}e3 N/m spring): {"above" if cable_hz > BAND_HZ[1] else "inside"}
the {band} band the models are fitted in and {"below" if cable_hz < NYQUIST_HZ else "above"} the {NYQUIST_HZ:.0f} Hz Nyquist rate of the {1e-3 / wp.DT_S:g} kHz controller, so the
simulator keeps it. Its damping is an assumption (ζ = {nom.zeta:g}, `workbench/params.py`), not
identified: the 2nd-order model fixes only the total damping d. Moving damping from the motor side
to the knee side with d kept (the 2nd-order model unchanged), the mode turns into two real poles from
ζ = {crit.zeta:.3f} on (there both near {crit.poles_hz[1]:.0f} Hz), and the 4th-order model then lags the 2nd-order
one by {crit.phase_lag_deg:.1f}° at {BAND_HZ[1]:g} Hz instead of {nom.phase_lag_deg:.1f}°, its magnitude within {crit.max_mag_error_db:.2f} dB in {band}.
With all of the cable damping on the knee side (ζ = {full.zeta:.2f}, dc1 = 0) the slower real pole
falls to {full.poles_hz[0]:.1f} Hz, {"inside" if BAND_HZ[0] <= full.poles_hz[0] <= BAND_HZ[1] else "outside"} the band; the lag at {BAND_HZ[1]:g} Hz is then {full.phase_lag_deg:.0f}° and the magnitude
error {full.max_mag_error_db:.1f} dB, against {nom.max_mag_error_db:.2f} dB with the assumed damping.
""")
    _bode_figures(report, mr)

    report.results.update({
        "case": "retuned build (70.6e3 N/m), physical reflection M = J/r², static reduction",
        "poles_4th": main_case.c4.poles,
        "poles_2nd": main_case.c2.poles,
        "cond_A_4th": main_case.c4.cond_a,
        "cond_A_4th_balanced": main_case.c4_balanced.cond_a,
        "cond_A_2nd": main_case.c2.cond_a,
        "max_mag_error_db_5_30hz": main_case.max_mag_error_db,
        "max_mag_error_db_5_30hz_rigid": main_case.max_mag_error_db_rigid,
        "max_phase_error_deg_5_30hz": main_case.max_phase_error_deg,
        "stiffness_reflected_nm_per_rad": p_ret.reflected_stiffness_nm_per_rad,
        "cable_mode_hz": cable_hz,
        # the cable-side damping moved to the knee side, the 2nd-order model kept
        "cable_damping": [{"case": name, "zeta": c.zeta, "dc1_ns_per_m": c.dc1_ns_per_m, "dc2_ns_per_m": c.dc2_ns_per_m,
                           "cable_poles_hz": list(c.poles_hz), "real_poles": c.real,
                           f"phase_lag_deg_at_{BAND_HZ[1]:g}hz": c.phase_lag_deg, "max_mag_error_db_5_30hz": c.max_mag_error_db}
                          for name, c in damping.items()],
        "cases": [{"build": lab, "reflection": refl, "cond_A_4th": c.c4.cond_a, "cond_A_4th_balanced": c.c4_balanced.cond_a,
                   "eig_spread_4th": c.c4.eig_spread, "mode_frequencies_hz_4th": c.c4.mode_frequencies_hz,
                   "max_mag_error_db_5_30hz": c.max_mag_error_db, "max_mag_error_db_5_30hz_rigid": c.max_mag_error_db_rigid}
                  for (lab, refl), c in mr.cases.items()],
    })


if __name__ == "__main__":
    run_script(__file__)
