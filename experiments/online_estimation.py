"""Online estimation while the knee runs: a spring change, a delay step, the 4 Hz motion, and the real EMPS axis.

The computations are library studies (`workbench.online.studies`); this script calls them and writes
the tables, figures and prose (every number in it from their results). Output and position noise are
the `online-noise` experiment's; the spring change and the EMPS run it shares with this one are
computed once per process (`studies.shared`).
"""

import json
import sys
from pathlib import Path

import numpy as np

from workbench.experiments import run_script
from workbench.online.physical import OnlinePhysical
from workbench.online.report_data import bench_table, emps_facts, online_results, operating_facts, scheme_facts, spring_facts
from workbench.online.sopdt import OnlineSopdt
from workbench.online.studies import (BEFORE_S, DELAY_TOL_S, MEMORY_SAMPLES, MU, N_PARAMS, SCHEMES, SETTLE_TOL,
                                      delay_step, emps_online, forgetting_schemes, operating_motion, shared,
                                      spring_change, spring_pair, windup)
from workbench.report import figure, place_legend, shade_where, step_reference, time_panels, tolerance_band

TITLE = "Online estimation: mass, stiffness, damping and delay while the knee runs"


def _times(ts) -> str:
    return ", ".join(f"{t:.2f}" for t in ts) or "no time"


def _pc(x) -> str:
    return f"{100 * x:g}"


def _e3(x) -> str:
    return f"{x / 1e3:.4g}e3"


def _intro(report, sc, sf, p):
    est = OnlineSopdt(dt_s=sc.tracking.dt_s)
    c, lo, hi = est.candidates, *est.band_hz
    report.text(f"""
The report's recommendation: estimate mass, stiffness, damping and delay while the robot
runs, so that the controller can follow the plant of the moment. Here the online estimators
of `workbench.online` run "as if online" (one sample at a time, as the {1e-3 / sc.tracking.dt_s:g} kHz loop would feed
them) over simulated runs of the knee in which the plant changes in mid-run, and over the
real EMPS record. The simulated knee is the workbench's full one: the fourth-order model with
the cable mode, Coulomb friction with stiction, the {1e3 * p.delay_s:g} ms delay, {1e6 * p.lvdt_noise_m:g} µm LVDT noise and
quantisation; so the online SOPDT estimates carry the same biases as a batch fit (friction
lumps into damping, the cable mode adds {1e3 * sf.cable_delay_s:.1f} ms of delay), and every online value is set
against both the truth (the reduced model of the simulated knee) and the batch `fit_sopdt`
on the same data, before and after the change.

**How the mid-run change is simulated.** `sim.simulate_spliced`: the first plant runs until
t = {sc.change_s:g} s, the second starts from its state; the controller carries on (its state is kept,
it is stepped once per sample) and the commands already in the drive's queue are applied in the
second part as its first samples' torque, so the splice is exact for whole-sample delays.

**Estimator** (defaults of `OnlineSopdt`): a bank of {c.size} RLS estimators, one per
whole-sample delay {c[0]}-{c[-1]} samples, each on the exact ZOH difference equation of the SOPDT with three
input taps (exact for any fractional delay), prefiltered {lo:g}-{hi:g} Hz; {est.scheme} forgetting
μ = {est.forgetting:g}; candidates ranked by their windowed least-squares residual; the fraction of a
sample from the taps' centroid; an excitation monitor that freezes the bank; a CUSUM detector
on the prediction error that restarts the covariance at a detected change. Mass (inertia),
damping and stiffness follow from b0, a1, a0 with the **input gain known** (the drive's
{sc.input_gain_nm_per_a:.4g} N·m/A does not change when the spring does), which also gives the spring
(`to_physical`): with the stiffness known instead, a spring change could not show as one.
Convergence time: from the change until the estimate stays within ±{_pc(SETTLE_TOL)} % of the batch fit
of the data after the change (for the delay: ±{DELAY_TOL_S / sc.tracking.dt_s:g} sample).
""")


def _spring(report, sc, sf, p_before, p_after):
    s, e, tr = sc.summary, sc.tracking.estimates, sc.tracking
    report.section(f"Spring change {_e3(p_before.spring_stiffness_n_per_m)} → {_e3(p_after.spring_stiffness_n_per_m)} N/m "
                   "under the multisine")
    report.table(sf.table, digits=5)
    report.text(f"""
"Online before" is the estimate {1e3 * BEFORE_S:g} ms before the change, "online after" the one at the end.
The change is detected at {_times(s['detected_change_times_s'])} s; a0 is then within ±{_pc(SETTLE_TOL)} % of the batch value
after **{s['convergence_time_s']:.2f} s** (of the truth after {s['convergence_time_vs_truth_s']:.2f} s), the mapped stiffness after
{s['convergence_time_stiffness_s']:.2f} s. Without the restart at the detected change the same estimator needs
{s['convergence_time_without_restart_s']:.1f} s: the data from before the change fade only over the forgetting's memory (about
{MEMORY_SAMPLES * sc.tracking.dt_s:.1f} s for μ = {MU:g} and {N_PARAMS} parameters) and bias the new estimate meanwhile. Online against batch
after the change: a0 {100 * sf.a0_vs_batch:+.2f} %, b0 {100 * sf.b0_vs_batch:+.2f} %, delay
{1e3 * sf.delay_vs_batch_s:.3f} ms; both have a1 about {100 * sf.batch_a1_bias:.0f} % above the viscous truth:
Coulomb friction, lumped into damping by any linear fit. The delay, online and batch, is above the
{1e3 * p_after.delay_s:g} ms of the drive (batch {1e3 * sc.batch_after.delay_s:.2f} ms): the cable mode.
""")
    fig, axes = figure(4, 1, sharex=True, height_in=8.5)
    panels = (("a0", "a0 (1/s²)", (sc.true_before.a0, sc.true_after.a0), (sc.batch_before.a0, sc.batch_after.a0)),
              ("b0", "b0 (m/(A·s²))", (sc.true_before.b0, sc.true_after.b0), (sc.batch_before.b0, sc.batch_after.b0)),
              ("stiffness", "k (N·m/rad)", sc.stiffness_true, sc.stiffness_batch),
              ("delay_s", "delay (ms)", (p_after.delay_s,) * 2, (sc.batch_before.delay_s, sc.batch_after.delay_s)))
    lines = dict(change_s=sc.change_s, end_s=sc.duration_s)
    for ax, (key, label, truth, batch) in zip(axes, panels):
        f = 1e3 if key == "delay_s" else 1.0
        ax.plot(e["time"], f * e[key], label="online", lw=1.0)
        step_reference(ax, (f * truth[0], f * truth[1]), label="truth (reduced model)", **lines)
        step_reference(ax, (f * batch[0], f * batch[1]), label="batch fit_sopdt per half", style=":", color="tab:red",
                     **lines)
    time_panels(axes, ylabels=[p[1] for p in panels], marks_s=tr.change_times_s,
                title=f"Spring change at {sc.change_s:g} s under the multisine (grey: detected change)")
    axes[0].legend(loc="center right", ncol=1, fontsize=7)
    axes[2].set_ylim(0.4 * min(sc.stiffness_true), 1.5 * max(sc.stiffness_true))
    axes[3].set_ylim(1e3 * p_after.delay_s - 1.0, 1e3 * p_after.delay_s + 1.0)
    report.figure(fig, "spring_change", "Online estimates of a0, b0, the stiffness (input gain known) and the delay "
                  "through the spring change, against the truth and the batch fit of each half.")

    fig, ax = figure()
    for t_s, label in ((tr, "directional, restart at the detected change"), (sc.no_restart, "directional, no restart")):
        es = t_s.estimates
        s2 = (es["time"] > sc.change_s - 0.5) & (es["time"] < sc.change_s + 3.0)
        ax.plot(es["time"][s2], es["a0"][s2], label=label)
    tolerance_band(ax, sc.batch_after.a0, tol=SETTLE_TOL, label=f"±{_pc(SETTLE_TOL)} % of the batch fit after the change")
    ax.axhline(sc.true_after.a0, color="k", ls="--", lw=1.0, label="truth after the change")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("a0 (1/s²)")
    ax.set_title("Convergence after the spring change")
    ax.legend(loc="upper right")
    report.figure(fig, "convergence", "a0 just after the change, with and without the covariance restart.")


def _schemes(report, runs):
    f = scheme_facts(runs)
    report.section("Forgetting schemes on the same data")
    report.table(f.table, digits=4)
    report.text(f"""
Exponential and bounded forgetting with λ = {1 - 1 / MEMORY_SAMPLES:.5f} (the same nominal memory, {MEMORY_SAMPLES:.0f} samples, as the
directional μ = {MU:g} with {N_PARAMS} parameters), the Kalman random walk with a process noise of
{SCHEMES['kalman']['process_noise']:g} of each parameter's nominal size per sample. With the restart they all settle within
{f.slowest_with_restart_s:.2f} s; without it the memory decides. The scatter over the last {runs[0].last_s:g} s is the price
of the memory: {', '.join(f'{k} {100 * v:.2f} %' for k, v in f.scatter_with_restart.items())} (with the restart).
""")


def _windup(report, wu):
    report.section("Poor excitation: wind-up and freezing")
    g, frozen_at = wu.trace_growth, wu.traces["exponential + monitor freeze"].frozen_at_s
    report.text(f"""
{wu.sine_start_s:g} seconds of multisine, then a pure {wu.sine_hz:g} Hz sine (open loop, same knee): a single sine
determines two of the {N_PARAMS} regression directions. Exponential forgetting (λ = {wu.forgetting:.5f}) without the
freeze winds the covariance up in the others, by λ^−k: its trace grows {g['exponential, no freeze']:.3g}× over the
sine, and nothing holds the estimate in those directions any more. The excitation monitor
freezes the update {'at ' + format(frozen_at, '.2f') + ' s' if frozen_at else 'never'}, once the recent data no longer determine
the parameters; directional forgetting needs no freeze for the covariance (it discounts only
the directions the new data refresh: {g['directional, no freeze']:.3g}×), nor does bounded forgetting (its trace
is capped: {g['bounded (trace ≤ 1), no freeze']:.3g}×). The lower panel follows the RLS of the candidate in use when
the sine starts. Without the freeze the candidates' *ranking* also goes on, on data that no longer
tell the delays apart, and soon reports a wrong delay window: the freeze stops that too.
""")
    fig, (ax1, ax2) = figure(2, 1, sharex=True, height_in=6.0)
    for name, w in wu.traces.items():
        ax1.semilogy(w.t_s, w.trace, label=name)
        ax2.plot(w.t_s, w.a0, label=name)
    time_panels((ax1, ax2), ylabels=("trace P (scaled parameters)", "a0 (1/s²)"), marks_s=(wu.sine_start_s,),
                mark_color="0.5", title=f"Multisine until {wu.sine_start_s:g} s, then a pure {wu.sine_hz:g} Hz sine")
    ax2.axhline(wu.true_a0, color="k", ls="--", lw=1.0, label="truth")
    ax2.set_ylim(0.9 * wu.true_a0, 1.1 * wu.true_a0)
    place_legend(ax1, fontsize=7)  # off the start-up transients, which the fixed corners covered
    place_legend(ax2, fontsize=7)
    report.figure(fig, "windup", "Covariance trace and a0 estimate when the excitation falls to one sine.")


def _operating(report, op, sc, p_before):
    ps, od, of = op.summary["pure_sine"], op.summary["with_dither"], operating_facts(op)
    tb, ta = sc.true_before, sc.true_after
    report.section("The operating motion (closed loop)")
    report.text(f"""
The LQG designed for the {_e3(p_before.spring_stiffness_n_per_m)} N/m knee tracks the report's sine; the spring changes
at {sc.change_s:g} s and the controller carries on. **Without probing** the command is the sine plus the
feedback of the noise (rms {ps['command_rms_a']:.2f} A): excited {100 * ps['excited_fraction']:.0f} % of the time, {ps['n_estimates']} estimates
(the monitor finds the parameters undetermined where it is not excited): one frequency gives one gain
and one phase, not four parameters. **With a {op.dither_rms_a:g} A rms multisine added to the command** (rms
{od['command_rms_a']:.2f} A in all) the estimator runs {100 * od['excited_fraction']:.0f} % of the time: a0 before the change
{od['a0_before']:.5g} (truth {tb.a0:.5g}, batch {od['batch_a0_before']:.5g}), after it {od['a0_after']:.5g} (truth {ta.a0:.5g}, batch
{od['batch_a0_after']:.5g}); within ±{_pc(SETTLE_TOL)} % of the batch value {od['convergence_time_s']:.2f} s after the change (of the truth:
{od['convergence_time_vs_truth_s']:.2f} s). In closed loop the feedback correlates the input with the noise and with the plant's own
transient, so the direct estimate is biased (a0 after the change {100 * of.a0_vs_batch:+.1f} % from the batch) and
the transient right after the change misleads it for a while: the dither must be large enough to
dominate the feedback part of the command.
""")
    fig, (ax1, ax2) = figure(2, 1, sharex=True, height_in=6.0)
    ed, ep = op.dithered.estimates, op.pure.estimates
    lines = dict(change_s=sc.change_s, end_s=sc.duration_s)
    ax1.plot(ed["time"], ed["a0"], color="#1f77b4", label=f"online, with a {op.dither_rms_a:g} A dither")
    if of.n_pure_estimates:  # no estimate at all draws no curve: the caption says so rather than a legend entry for nothing
        ax1.plot(ep["time"], ep["a0"], color="#d62728", label="online, pure sine motion")
    step_reference(ax1, (tb.a0, ta.a0), label="truth", **lines)
    step_reference(ax1, (op.batch_before.a0, op.batch_after.a0), label="batch fit per half (dithered data)", style=":",
                 color="tab:red", **lines)
    ax1.set_ylim(0.5 * ta.a0, 1.3 * tb.a0)
    # the monitor's level is the worst relative standard error (high = poorly excited); drawn as its
    # inverse so that up means well excited; an undetermined window (level ∞) is 0, drawn at the floor
    floor, thr = 1e-3, op.freeze_threshold
    for tr_x, colour, label in ((op.dithered, "#1f77b4", "with dither"), (op.pure, "#d62728", "pure sine motion")):
        level = tr_x.diagnostics["excitation_level"].to_numpy(dtype=float)
        ax2.semilogy(tr_x.diagnostics["time"], np.clip(1.0 / level, floor, None), color=colour, label=label)
    ax2.axhline(1.0 / thr, color="k", ls="--", lw=1.0, label=f"freeze below 1/{thr:g}")
    time_panels((ax1, ax2), ylabels=("a0 (1/s²)", "excitation: 1 / worst relative std (–)"),
                title=f"Sine tracking with the first-build LQG; spring change at {sc.change_s:g} s")
    place_legend(ax1, fontsize=7)
    place_legend(ax2, fontsize=7)
    report.figure(fig, "operating_motion", "The sine motion in closed loop: a0 online (top) and the monitor's "
                  "excitation, the inverse of the worst relative standard error the window's information gives "
                  f"(bottom; higher is better excited; below the dashed line, 1/{thr:g}, the estimator is frozen; "
                  f"an undetermined window is drawn at {floor:g})"
                  + ("." if of.n_pure_estimates else "; the pure sine motion gives no estimate at all, so it has no curve on top."))


def _delay(report, dl, sc):
    d = dl.summary
    b, a = 1e3 * dl.delay_before_s, 1e3 * dl.delay_after_s
    report.section(f"Delay step {b:g} → {a:g} ms under the multisine")
    report.text(f"""
The delay estimate itself (not only a best model): {1e3 * d['delay_before_s']:.3f} ms before the step (batch {1e3 * d['batch_before_s']:.3f} ms,
drive {b:g} ms), {1e3 * d['delay_after_s']:.3f} ms at the end (batch {1e3 * d['batch_after_s']:.3f} ms, drive {a:g} ms): online and batch agree
to {abs(d['error_vs_batch_samples']['before']):.3f} and {abs(d['error_vs_batch_samples']['after']):.3f} of a sample; the batch's
{1e3 * (d['batch_after_s'] - dl.delay_after_s):.2f} ms above the drive's delay is the cable mode, which a second-order model can only
show as delay. The step is detected at {_times(d['detected_change_times_s'])} s and the estimate stays within
±{DELAY_TOL_S / sc.tracking.dt_s:g} sample of the batch value after **{d['convergence_time_s']:.2f} s** (against the drive's {a:g} ms alone
the same test says {d['convergence_time_vs_truth_s']:.1f} s: the cable mode puts the estimate at the edge of that band).
""")
    fig, ax = figure()
    el = dl.tracking.estimates
    ax.plot(el["time"], 1e3 * el["delay_s"], label="online delay estimate")
    ax.plot([0, sc.change_s, sc.change_s, sc.duration_s], [b, b, a, a], "k--", lw=1.0, label="drive delay (truth)")
    step_reference(ax, (1e3 * dl.batch_before.delay_s, 1e3 * dl.batch_after.delay_s), change_s=sc.change_s,
                 end_s=sc.duration_s, label="batch fit per half", style=":", color="tab:red")
    ax.set_ylim(b - 2.0, a + 2.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("delay (ms)")
    ax.set_title(f"Delay step at {sc.change_s:g} s")
    ax.legend(loc="lower right")
    report.figure(fig, "delay_step", f"The online delay estimate through a {b:g} → {a:g} ms step of the drive's delay.")


def _emps(report, em):
    tr, b, ef = em.tracking, em.batch, emps_facts(em)
    report.section("The EMPS record, online")
    report.table(ef.table, digits=5)
    est = OnlinePhysical(dt_s=tr.dt_s, stiffness=False)  # the options emps_online ran with (the defaults)
    report.text(f"""
`OnlinePhysical` (a {est.cutoff_hz:g} Hz state-variable filter gives the filtered position and
its derivatives causally, the force and sign(q̇) pass the same filter; {est.scheme} forgetting
μ = {est.forgetting:g}) over the real `DATA_EMPS.mat`, {1e-3 / tr.dt_s:g} kHz, as if online. Its batch counterpart is
`inverse_dynamics` at the same cutoff (zero-phase filter, central differences, decimation by
{em.decimate}). Mass, damping and Coulomb friction stay within ±{_pc(em.settle_tol)} % of the batch values from
{em.convergence_s:.1f} s on. The record starts at rest: the monitor freezes the estimator until the window holds enough
motion ({100 * (1 - tr.excited_fraction):.0f} % of the samples frozen). The CUSUM detector, on these errors that swell at every stop and
reversal, raises {len(tr.change_times_s)} alarm(s). The difference to the batch values is the causal filter's weighting
(its phase lag at the velocity reversals, where the Coulomb law is poorest) and the forgetting.
""")
    fig, axes = figure(3, 1, sharex=True, height_in=7.0)
    ee, frozen = tr.estimates, tr.diagnostics["frozen"].to_numpy()
    span = ef.span  # each panel shows the batch value ± 30 %
    panels = (("mass", "M (kg)"), ("damping", "Fv (N·s/m)"), ("coulomb", "Fc (N)"))
    for ax, (k, label) in zip(axes, panels):
        # shaded in every panel: the freeze holds all three estimates
        shade_where(ax, tr.diagnostics["time"], frozen, label="frozen (not excited)")
        v = getattr(b, k)
        ax.plot(ee["time"], ee[k], label="online")
        tolerance_band(ax, v, tol=em.settle_tol, label=f"±{_pc(em.settle_tol)} %", line_label="batch IDIM-LS")
        ax.set_ylim(v * (1 - span), v * (1 + span))
    time_panels(axes, ylabels=[p[1] for p in panels], title="EMPS (real data), recursive inverse dynamics")
    place_legend(axes[0], fontsize=7, ncol=2)
    t_out = ef.last_outside_s
    report.figure(fig, "emps", "Online mass, viscous and Coulomb friction of the EMPS axis against the batch estimate "
                  f"(each panel: the batch value ± {100 * span:.0f} %, its ±{_pc(em.settle_tol)} % band grey; shaded "
                  "orange: the estimator frozen, not excited)"
                  + (f"; the estimates leave the range shown only before {t_out:.1f} s." if t_out is not None else "."))


def _cost(report, bench, sc, em):
    report.section("Cost per sample")
    if bench is None:
        report.text("Run `python benchmarks/bench_online.py` for the per-sample cost (it writes `reports/bench/online.json`).")
    else:
        s, nan = bench.get("sopdt", {}), float("nan")
        what = s.get("what", "OnlineSopdt.update")
        report.text(f"""
From `reports/bench/online.json` (`python benchmarks/bench_online.py`): the full SOPDT estimator as
`workbench track` runs it (`{what}`) with its
{s.get('candidates', '?')}-candidate delay bank costs a median **{s.get('median_us_per_sample', nan):.1f} µs** per sample
(99th percentile {s.get('p99_us_per_sample', nan):.0f} µs: the periodic fold), a real-time margin of {s.get('realtime_margin', nan):.0f}× against
the {1e3 * sc.tracking.dt_s:g} ms sample period; with the equation-error RLS {bench.get('sopdt_rls', {}).get('median_us_per_sample', nan):.1f} µs;
the RLS bank's update against peers doing the same updates (exponential forgetting, answers checked
equal to rounding before timing):
""")
        report.table(bench_table(bench), digits=3)
        report.text("The bank is one vectorised square-root update for all candidates; a loop of small numpy "
                    "problems, of padasip filters or of plain-float updates pays the per-call overhead once per "
                    "candidate. Plain floats are used where they win: the scalar prefilter and the bookkeeping.")
    report.text(f"Wall time of these runs, estimator and read-outs included: {sc.tracking.microseconds_per_sample:.0f} µs "
                f"per sample (SOPDT, with the mapping to physical values at every row), "
                f"{em.tracking.microseconds_per_sample:.0f} µs (EMPS).")


def build(report, *, seed):
    p_before, p_after = spring_pair()  # the same robot, only the spring differs
    sc = shared(spring_change, p_before, p_after, seed=seed)
    schemes = forgetting_schemes(sc)
    wu = windup(p_after, seed=seed)
    op = operating_motion(p_before, p_after, seed=seed)
    dl = delay_step(p_after, seed=seed)
    em = shared(emps_online)
    for w in em.warnings:
        print(f"warning: {w}", file=sys.stderr)
    try:  # the benchmark has the careful numbers
        bench = json.loads((Path(report.out_dir).parent / "bench" / "online.json").read_text())
    except (OSError, ValueError):
        bench = None

    sf = spring_facts(sc)
    _intro(report, sc, sf, p_after)
    report.text("What output and position noise do to these estimators (bias and scatter against the Cramér–Rao "
                "bound, this spring change under noise, the recursive inverse dynamics) is the "
                "[online-noise](../online-noise/report.md) report's.")
    if em.warnings:
        report.text("Warnings: " + " ".join(f"warning: {w}." for w in em.warnings))
    _spring(report, sc, sf, p_before, p_after)
    _schemes(report, schemes)
    _windup(report, wu)
    _operating(report, op, sc, p_before)
    _delay(report, dl, sc)
    _emps(report, em)
    _cost(report, bench, sc, em)
    report.results.update(online_results(sc=sc, schemes=schemes, wu=wu, op=op, dl=dl, em=em))


if __name__ == "__main__":
    run_script(__file__)
