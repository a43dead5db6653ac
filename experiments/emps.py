"""EMPS: physical parameters of a real positioning axis by inverse dynamics, validated in its closed loop."""

from workbench.experiments import run_script
from workbench.ident.emps import SATURATION_V, emps_data_dir
from workbench.ident.idim import FILTER_ORDER
from workbench.ident.report_data import emps_results, emps_tables, friction_characteristic
from workbench.ident.study import (EMPS_REFERENCE_CUTOFF_HZ, EMPS_REFERENCE_DECIMATE, EMPS_REFERENCE_FILTER_ORDER,
                                   EMPS_REFERENCE_SOURCE, emps_study)
from workbench.matfile import read_mat_record
from workbench.report import figure, place_legend

TITLE = "EMPS: inverse-dynamics identification of a real drive, validated in its closed loop"

# Zero-phase low-pass before differentiating: the EMPS position loop has a bandwidth of
# some 20 Hz (its scripts filter at 5 x 20 Hz); 50 Hz keeps the motion, drops the noise.
CUTOFF_HZ = 50.0
DECIMATE = 10  # 100 Hz after filtering, as the benchmark's decimation by 10
SENSITIVITY_CUTOFFS_HZ = (20.0, 30.0, 50.0, 100.0)
ZOOM_S = (12.2, 14.6)
STOPPED_M_PER_S = 5e-3  # "at rest" for locating where the force error sits
NEAR_S = 0.03  # window around each start and stop


def build(report, *, seed):
    # seed unused: nothing here is random (measured data, deterministic estimators)
    d = emps_data_dir()
    est = read_mat_record(d / "DATA_EMPS.mat")
    val = read_mat_record(d / "DATA_EMPS_PULSES.mat")
    st = emps_study(est, val, cutoff_hz=CUTOFF_HZ, decimate=DECIMATE, sensitivity_cutoffs_hz=SENSITIVITY_CUTOFFS_HZ,
                    stopped_m_per_s=STOPPED_M_PER_S, near_s=NEAR_S)
    tables = emps_tables(st)
    _estimation(report, st, tables, fs_hz=est.fs_hz)
    _validation(report, st, tables, fs_hz=val.fs_hz)
    _figures(report, st, val)
    report.results.update(emps_results(st, cutoff_hz=CUTOFF_HZ, decimate=DECIMATE))


def _estimation(report, st, tables, *, fs_hz):
    idm, spread = st.inverse, st.sensitivity_spread_percent
    positivity = ("The unconstrained least squares is already physical (M, Fv, Fc all positive), so the positivity "
                  "constraint is inactive." if not idm.active_constraints else
                  "The positivity constraint is active on " + ", ".join(idm.active_constraints) + ".")
    report.text(f"""
The EMPS is a real electro-mechanical positioning system (a DC motor driving a load
through a ball screw: one rigid prismatic joint with strong friction), published with
two records measured at {fs_hz / 1e3:g} kHz in closed loop: `DATA_EMPS.mat` for estimation and
`DATA_EMPS_PULSES.mat`, the same trajectory with force pulses, for validation. The
workbench reads them as shipped (`read_mat_record`), estimates the inverse dynamic model
force = M q̈ + Fv q̇ + Fc sign(q̇) + offset by least squares (IDIM-LS, `inverse_dynamics`,
no stiffness term: the joint is rigid and free), and validates it twice: against the
measured force of the pulses record (the benchmark's cross-test), and by simulating the
identified model in the EMPS's own closed loop, driven by the measured reference.

**Estimation.** Position and force go through the same zero-phase Butterworth low-pass
(order {FILTER_ORDER}, {CUTOFF_HZ:g} Hz), velocity and acceleration are central differences, the sign(q̇)
column is filtered as well (parallel filtering), and every {DECIMATE}th sample is kept:
{idm.n_samples_used} samples. {positivity} The fit of the predicted
to the measured force is {idm.fit_percent:.1f} %, the regressor's condition number
{idm.condition_number:.1f}.

**Reference.** The data set's authors publish IDIM-LS estimates (their scripts: order-{EMPS_REFERENCE_FILTER_ORDER}
Butterworth at {EMPS_REFERENCE_CUTOFF_HZ:g} Hz on the position only, then MATLAB `decimate` by {EMPS_REFERENCE_DECIMATE} of every column).
The estimates here agree with them to {tables.max_reference_difference_percent:.2f} % or better although the filtering
differs in detail (table below). Across cutoffs of {SENSITIVITY_CUTOFFS_HZ[0]:g}-{SENSITIVITY_CUTOFFS_HZ[-1]:g} Hz they move by at
most {spread['mass']:.1f} % (M), {spread['damping']:.1f} % (Fv), {spread['coulomb']:.1f} % (Fc) and {spread['offset']:.1f} % (offset): the cutoff hardly
matters for this record. The residual (figure) is not white: spikes at the changes of
velocity (starts, stops, reversals), where real friction is no clean Coulomb step and the
filtered derivatives are least accurate, and a slow part of a few newtons
that repeats with the trajectory (possibly position-dependent friction along the screw,
which the model does not have).
""")
    report.table(tables.parameters, digits=6)
    report.text(f"Reference: {EMPS_REFERENCE_SOURCE}. Standard errors assume white residuals.")

    report.section("Sensitivity to the low-pass cutoff")
    report.table(tables.sensitivity)


def _validation(report, st, tables, *, fs_hz):
    law, kp, kv, gtau, pulse_v = st.law_error_percent, st.kp_per_s, st.kv_v_s_per_m, st.gtau_n_per_v, st.pulse_height_v
    vs, ns, rs = st.validation.scores, st.nominal_pulses, st.reference_validation
    report.section("Validation")
    report.text(f"""
**Controller.** The data were taken in closed loop, so a model is validated in that loop.
The benchmark's Simulink model (read from a public CasADi re-implementation of it and
checked here on the data) is a position P loop inside a velocity P loop, with the
velocity estimated over two samples and the command limited to ±{SATURATION_V:g} V (a limit the records
never reach): vir[k] = kv·(kp·(qg[k] − qm[k]) − (qm[k] − qm[k−2])/(2 dt)), kp = {kp:g} 1/s,
kv = {kv:g} V·s/m. This law reproduces the recorded vir of the estimation record to
{law['estimation_percent']:.2f} % (relative Euclidean norm), without any integral term although the data set's
notes call the velocity loop PI.

**The pulses are volts.** On the validation record the same law misses the recorded vir
by {law['validation_without_pulses_percent']:.0f} %; adding `pulses_N` (0 or {st.pulse_nominal_v:g}: on for {st.pulse_on_s:.2g} s every {st.pulse_period_s:.2g} s) brings that to
{law['validation_nominal_pulses_percent']:.2f} %, and adding {st.pulse_scale:.4f}·`pulses_N` (the least-squares height) to {law['validation_percent']:.2f} %, close to
the {law['estimation_percent']:.2f} % of the record without pulses. The recorded vir jumps by the pulse height at each edge and the
position settles {1e3 * st.pulse_shift_m:.3f} mm = {pulse_v:.2f} V/(kp·kv) off the reference while a pulse is on. So
`pulses_N`, despite its name, is a step of {pulse_v:.2f} V added to the drive command
(gtau·{pulse_v:.2f} V = {gtau * pulse_v:.0f} N), part of the recorded force gtau·vir. The simulation adds it the same
way, at that height (at the nominal {st.pulse_nominal_v:g} V the force fit is {ns.force_fit_percent:.1f} % instead). The height
comes from the controller law alone, not from the model under test.

**Closed-loop simulation** (`simulate_emps_closed_loop`: exact discretisation of mass and
viscous damping, Coulomb friction resolved implicitly once per sample with sticking, no
smoothing; {fs_hz / 1e3:g} kHz, the loop above, driven by the measured qg and pulses). The position fit
is {vs.position_fit_percent:.3f} %, but that says little: any stable model follows the reference in
closed loop. The tracking error qg − qm (rms {1e3 * st.tracking_error_rms_m:.2f} mm) is the part the model has to explain,
and the simulation reproduces it with a fit of {vs.tracking_error_fit_percent:.1f} %; the simulated force fits the
measured one to {vs.force_fit_percent:.1f} %. {st.near_start_stop_error_share_percent:.0f} % of the squared force error falls within
{1e3 * st.near_s:.0f} ms of the joint starting or stopping ({st.near_start_stop_time_percent:.0f} % of the time), where real friction (stiction,
Stribeck curve, pre-sliding) is no clean Coulomb step; the rest is spread over the motion,
like the slow part of the estimation residual. The published
reference parameters give practically the same numbers (force fit {rs.force_fit_percent:.1f} %).
""")
    report.table(tables.tests, digits=5)
    report.text("Fit as MATLAB's `compare`, 100(1 − ‖y − ŷ‖/‖y − mean y‖); relative error 100‖y − ŷ‖/‖y‖, "
                "the benchmark's measure.")


def _figures(report, st, val):
    idm, val_sim, pulse_v = st.inverse, st.validation.simulation, st.pulse_height_v
    vs = st.validation.scores
    fig, (ax1, ax2) = figure(2, 1, sharex=True, width_in=9.0)  # room for the legends beside
    ax1.plot(idm.time_s, idm.force, label="measured gtau·vir (filtered)")
    ax1.plot(idm.time_s, idm.force_predicted, "--", label="IDIM-LS model")
    ax1.set_ylabel("force (N)")
    ax1.set_title(f"Estimation record: measured and predicted force (fit {idm.fit_percent:.1f} %)")
    ax2.plot(idm.time_s, idm.force - idm.force_predicted, color="k", lw=0.8, label="measured − model")
    ax2.set_ylabel("residual (N)")
    ax2.set_xlabel("time (s)")
    place_legend(ax1)
    place_legend(ax2)
    report.figure(fig, "estimation_force", "Estimation record (decimated samples): motor force against the "
                  "inverse dynamic model, and the residual.")

    fig, ax = figure()
    fc = friction_characteristic(idm)
    ax.plot(fc.velocity_m_per_s, fc.friction_n, ".", ms=2, alpha=0.5, label="measured force − M q̈ − offset")
    ax.plot(fc.model_velocity_m_per_s, fc.model_friction_n, "r", label="model Fv q̇ + Fc sign(q̇)")
    ax.set_xlabel("velocity q̇ (m/s)")
    ax.set_ylabel("friction force (N)")
    ax.set_title("Friction characteristic identified on the estimation record")
    ax.legend(loc="upper left")
    report.figure(fig, "friction", "Friction force against velocity: the data points are what the model "
                  "leaves for friction; near zero velocity the filtered sign column smears the step.")

    qm, qg, force, sim_q = val.column("qm"), val.column("qg"), val.column("force"), val_sim.position_m
    panels = [("position (m)", qm, sim_q, "measured qm", {}, 0.3),
              ("tracking error qg − q (mm)", 1e3 * (qg - qm), 1e3 * (qg - sim_q), "measured", {"lw": 0.8}, 0.3),
              ("force (N)", force, val_sim.force_n, "measured gtau·vir", {"lw": 0.8}, 0.25)]
    fig, axes = figure(3, 1, sharex=True, height_in=7.5)
    for i, (ax, (y_label, y, y_sim, label, style, margin)) in enumerate(zip(axes, panels)):
        ax.plot(val.t, y, label=label, **style)
        ax.plot(val.t, y_sim, "--", label="simulated", **style)
        if i == 0:
            ax.plot(val.t, qg, ":", color="0.4", label="reference qg")
        ax.set_ylabel(y_label)
        ax.margins(y=margin)
        ax.legend(loc="upper center", ncol=3 if i == 0 else 2)
    axes[0].set_title("Validation record (with pulses): identified model simulated in the EMPS loop")
    axes[-1].set_xlabel("time (s)")
    report.figure(fig, "validation", f"Validation record: position, tracking error and force, measured and "
                  f"simulated (force fit {vs.force_fit_percent:.1f} %).")

    sel = (val.t >= ZOOM_S[0]) & (val.t <= ZOOM_S[1])
    fig, (b1, b2) = figure(2, 1, sharex=True)
    for lo, hi in st.pulse_spans_s:
        if hi >= ZOOM_S[0] and lo <= ZOOM_S[1]:
            for ax in (b1, b2):
                ax.axvspan(max(lo, ZOOM_S[0]), min(hi, ZOOM_S[1]), color="0.92", zorder=0)
    b1.plot(val.t[sel], 1e3 * (qg - qm)[sel], label="measured")
    b1.plot(val.t[sel], 1e3 * (qg - sim_q)[sel], "--", label="simulated")
    b1.set_ylabel("tracking error (mm)")
    b1.set_title(f"Zoom: response to the {pulse_v:.2f} V pulses (shaded: pulse on)")
    b2.plot(val.t[sel], force[sel], label="measured gtau·vir")
    b2.plot(val.t[sel], val_sim.force_n[sel], "--", label="simulated")
    b2.set_ylabel("force (N)")
    b2.set_xlabel("time (s)")
    place_legend(b1)
    place_legend(b2)
    report.figure(fig, "validation_zoom", f"Validation record, {ZOOM_S[0]:g}-{ZOOM_S[1]:g} s: tracking error and "
                  "force around the pulse edges.")


if __name__ == "__main__":
    run_script(__file__)
