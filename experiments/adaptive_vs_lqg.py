"""When does adapting beat the fixed LQG, and at what cost in gentleness and safety?

The computation is :mod:`workbench.adaptive.study` (protocol, runs, statistics) and
:mod:`workbench.adaptive.report_data` (what the prose states); this script composes them,
makes the tables and figures, and writes prose in which every stated number is computed.
``WORKBENCH_STUDY_WORKERS`` sets the worker processes (default 2).
"""

import os

import numpy as np

from workbench.adaptive.report_data import (against_baseline, empirical_cdf, error_bars, protocol_facts,
                                            stability_summary, study_tables, time_course, tuning_best, verdict_table)
from workbench.adaptive.study import ADAPTIVE, FIXED, StudyConfig, run_study
from workbench.experiments import run_script
from workbench.report import figure

TITLE = "Adaptive (MIT and Lyapunov MRAS, self-tuning) against fixed LQGs and PID: a tuned-apart, paired study"

COLORS = {"pid": "#9467bd", "lqg": "#1f77b4", "lqg_kf": "#17becf", "lqg_mit": "#d62728", "lqg_lyapunov": "#2ca02c",
          "self_tuning_lqg": "#ff7f0e"}
MARKERS = {"pid": "v", "lqg": "s", "lqg_kf": "D", "lqg_mit": "o", "lqg_lyapunov": "^", "self_tuning_lqg": "P"}
LEGEND = dict(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _ci(lo_hi, fmt=".3g"):
    return f"[{lo_hi[0]:{fmt}}, {lo_hi[1]:{fmt}}]"


def _fmt_h(h):
    if h is None:
        return "module defaults"
    g = h["gamma"]
    g = f"({g[0]:g}, {g[1]:g})" if isinstance(g, (tuple, list)) else f"{g:g}"
    return f"γ = {g}, σ = {h['sigma']:g} 1/s"


def _protocol(report, cfg, f):
    pct = f"{100 * f.level:g} %"
    st = f.stability
    report.text(f"""
**Protocol.** Hyperparameters were chosen on tuning runs only: the {len(cfg.scenarios)} named scenarios on
tuning seeds {', '.join(map(str, cfg.tuning_seeds))} and {cfg.n_tuning_population} plants drawn from the sweep's space
(draw seed {cfg.tuning_population_seed}); the score is the mean over those runs of log(RMS error / `{f.fallback}`'s RMS
error on the same run). Evaluation: each named scenario on {len(cfg.evaluation_seeds)} evaluation seeds
({cfg.evaluation_seeds[0]}–{cfg.evaluation_seeds[-1]}, disjoint from the tuning seeds), each seed drawing the noise and the plant
(friction, damping and spring scattered log-uniformly by up to ×{1 + cfg.plant_spread:g}), {cfg.duration_s:g} s each,
judged on the last {cfg.window_s:g} s; and {cfg.n_population} held-out plants from the sweep's space (draw seed
{cfg.population_seed}), {cfg.population_duration_s:g} s each, judged on the last {cfg.population_window_s:g} s. The nonlinear
{f.plant_states}-state knee (Coulomb friction with stiction, delay, sensor noise), {f.sample_rate_hz / 1e3:g} kHz, the report's
{1e3 * f.sine_amplitude_m:g} mm {f.sine_frequency_hz:g} Hz sine; controllers designed from the scenario's design parameters
only; the adaptive ones under the supervisor (torque ≤ {f.torque_limit_nm:g} N·m, rate ≤ {f.torque_rate_limit_nm_per_s:g}
N·m/s, fallback to `{f.fallback}`). Intervals are {pct} Student-t intervals of the mean; paired differences are over
the same seeds and plants (controller minus baseline: negative is better). LQR cost: Σ ({f.lqr_q11:g}·e_θ² +
{f.lqr_r:g}·τ²)·dt over the judged window, e_θ the LVDT error expressed as motor angle (rad), τ in N·m.
Interventions: the supervisor's torque/rate clips and fallbacks per run. A run fails the stability test if its
output or torque is not finite, or in the second half of the run the LVDT exceeds {st['blowup']:g}× the reference's
amplitude, or the torque sits at its limit more than {100 * st['pinned']:g} % of the time, or the deviation from the
periodic steady state grows from each of {st['windows']} windows to the next by more than {st['growth']:g}× overall.

Controllers: `lqg` (the report's LQG, delay predicted), `lqg_kf` (the same LQR with an exact discrete Kalman
filter on the LVDT's real noise, the delay predicted; see `workbench/control/lqg_kf.py` for its process noise),
`pid` (SIMC), `lqg_mit` (normalised MIT rule on the input gain, on `lqg_kf`), `lqg_lyapunov` (discrete Lyapunov
MRAS on `lqg_kf`'s predicted state: feedforward and both state-feedback gains adapt), `self_tuning_lqg`
(re-identifies the plant online and redesigns `lqg_kf`).
""")


def _tables(report, cfg, res, f, stab):
    tables = study_tables(res, level=f.level)
    report.section("Tuning (tuning seeds and plants only)")
    if res.tuning:
        report.table(tables.tuning, digits=3)
        report.text(f"Score: mean log(RMS error / {f.fallback}'s), negative is better. " + "; ".join(
            f"`{b.controller}`: best score {b.score:+.3f} "
            + (f"(below 0: better than `{f.fallback}` on the tuning runs)" if b.beats_baseline else
               f"(above 0: no candidate beat `{f.fallback}` on the tuning runs; the best is kept, since the law must "
               "adapt)") for b in tuning_best(res.tuning)) + ".")
    report.text("Chosen: " + "; ".join(f"`{n}` {_fmt_h(res.hyperparameters.get(n))}" for n in ADAPTIVE
                                          if n in cfg.controllers) + ".")
    report.section("Results per scenario and controller (evaluation runs)")
    report.table(tables.cells, digits=3)
    report.text(
        f"Largest peak torque in all {stab.n_runs} runs: {stab.peak_torque_nm_max:.2f} N·m (limit {f.torque_limit_nm:g}). "
        + ("Runs failing the stability test: " + "; ".join(
            f"{u.controller} on {u.scenario}: {u.n}" + (
                f" ({u.fallback_in_window} with the supervisor falling back inside the judged window, where the error "
                f"steps up to {f.fallback}'s level)" if u.fallback_in_window else "") for u in stab.unstable) + "."
           if stab.unstable else "Every run passed the stability test."))
    report.section("Paired differences against each fixed baseline")
    report.table(tables.paired, digits=3)


def _figures(report, cfg, res, f):
    ctrls, scen_all, pct = list(cfg.controllers), [*cfg.scenarios, "population"], f"{100 * f.level:g} %"
    fig, ax = figure(width_in=9.0, height_in=4.2)
    x = np.arange(len(scen_all))
    width = 0.8 / len(ctrls)
    for j, (ctl, b) in enumerate(zip(ctrls, error_bars(res, scen_all, ctrls))):
        ax.errorbar(x - 0.4 + width * (j + 0.5), b.mean_mm, yerr=[b.mean_mm - b.lo_mm, b.hi_mm - b.mean_mm],
                    fmt=MARKERS[ctl], ms=4, capsize=2, color=COLORS[ctl], label=ctl, lw=1)
    ax.set_xticks(x, [s.replace("_", " ") for s in scen_all], fontsize=8)
    ax.set(xlabel="scenario (named: evaluation seeds; population: held-out plants)", ylim=(0, None),
           ylabel=f"RMS tracking error (mm), mean and {pct} CI")
    ax.legend(**LEGEND)
    ax.grid(axis="y", alpha=0.3)
    report.figure(fig, "errors_ci", "RMS tracking error per scenario and controller: mean over the evaluation runs "
                  f"with its {pct} interval (population: the held-out plants).")

    fig, ax = figure(width_in=8.0, height_in=4.2)
    for ctl in ctrls:
        wide = ctl in FIXED  # the fixed baselines broad and pale underneath: an adaptive curve on top stays visible
        ax.step(*empirical_cdf(res, ctl), where="post", color=COLORS[ctl], label=ctl,
                lw=3.0 if wide else 1.1, alpha=0.45 if wide else 1.0, zorder=1 if wide else 2)
    ax.set(xlabel="RMS tracking error on a held-out plant (mm)", ylabel="fraction of plants with error ≤ x")
    ax.legend(**LEGEND)
    ax.grid(alpha=0.3)
    report.figure(fig, "population_cdf", f"Distribution (empirical CDF) of the RMS error over the {cfg.n_population} "
                  "held-out plants, per controller.")

    tc = time_course(res, scenario_name="spring_change")
    fig, (a1, a2, a3) = figure(3, 1, sharex=True, height_in=7.5, width_in=9.0)
    for c in tc.courses:
        wide = c.controller == "lqg_kf"  # broad and pale underneath: a controller that fell back to it lies on it
        style = dict(lw=2.4 if wide else 0.7, alpha=0.45 if wide else 1.0, color=COLORS[c.controller])
        a1.plot(tc.t, c.error_mm, label=c.controller, **style)
        a2.plot(tc.t, c.torque_nm, label=c.controller, **style)
        if np.isfinite(c.fallback_s):
            for ax_ in (a1, a2, a3):
                ax_.axvline(c.fallback_s, color=COLORS[c.controller], ls="--", lw=0.8,
                            label=f"{c.controller} falls back ({c.fallback_s:.2f} s)" if ax_ is a3 else None)
        for (lab, g), ls in zip(c.gains, ("-", "--", ":")):
            a3.plot(tc.t[:g.size], g, color=COLORS[c.controller], ls=ls, label=f"{c.controller}: {lab}")
    a3.axhline(1.0, color="0.6", lw=0.6)
    a1.set_ylabel("tracking error (mm)")
    a2.set_ylabel("motor torque (N·m)")
    a3.set(ylabel="gain / design value (–)", xlabel="time (s)")
    for ax_ in (a1, a3):
        ax_.legend(**LEGEND)
    a1.set_title(f"spring change, evaluation seed {tc.seed}: designed for {tc.design_spring_n_per_m / 1e3:.4g} kN/m, "
                 f"run on this seed's {tc.plant_spring_n_per_m / 1e3:.4g} kN/m knee", fontsize=9)
    report.figure(fig, "spring_change", "Spring change: tracking error, torque and the adapted gains (relative to "
                  "their design values) over time; dashed verticals: the supervisor falls back to lqg_kf (the "
                  "adaptive law keeps running beside it, so its gains are still drawn).")


def _certificate(report, cert, f):
    report.section("The Lyapunov MRAS's certificate")
    report.text(f"""
For the loop as implemented the predicted-state error obeys e[k+1] = A_m e[k] + Γ θ̃ᵀφ[k] with A_m = Φ − ΓK the
discrete nominal loop (|eigenvalues| {', '.join(f'{v:.4f}' for v in cert.loop_eigenvalue_moduli)}), exactly on a plant
equal to the design model (the predictor removes the {1e3 * f.design_delay_s:g} ms delay; tested). P solves
A_mᵀPA_m − P = −Q; the largest eigenvalue of A_mᵀPA_m − P is {cert.max_eig:.3g}
({'negative definite' if cert.discrete else 'NOT negative definite'}). V = eᵀPe + θ̃ᵀΓ_θ⁻¹θ̃ is non-increasing while
κ = φᵀΓ_θφ < κ* = {cert.kappa_max:.4g} (tested along a matched noise-free run). On the spring change the adapted state
feedback moved by ‖ΔK‖ = {cert.feedback_gain_change:.3g} (in N·m per rad and per rad/s; relative gains moved by
{cert.feedback_gain_change_relative:.3g}). On the real knee the plant is not the design model (friction, the cable
mode, other springs), so there the law is a Lyapunov-derived gradient law on the predicted-state error, guarded by
the supervisor, not a proof.
""")


def _closing(report, vs, f):
    b = vs.baseline
    report.section(f"Where adaptation pays against {b}, and where it does not")
    report.table(verdict_table(vs))

    def listing(kind):
        return "; ".join(f"`{i.controller}` on {i.scenario} ({i.diff_mm_mean:+.3f} mm = {100 * i.relative:+.1f} %, "
                         f"CI {_ci(i.diff_ci95, '+.3f')}"
                         + (f"; fell back in {100 * i.fell_back_fraction:.0f} % of the runs" if i.fell_back_fraction > 0
                            else "") + ")" for i in vs.verdicts(kind)) or "nowhere"

    big = f"{100 * vs.big_fraction:g} %"
    counts = [f"`{t.controller}` pays in {t.pays}, hurts in {t.hurts}, makes no difference in {t.no_difference} of {t.n}"
              + (f" (by {big} or more of `{b}`'s error on {', '.join(t.pays_big)})" if t.pays_big
                 else f" (nowhere by {big} or more of `{b}`'s error)") for t in vs.tallies]
    report.text(f"""
Against `{b}` over the {len(vs.scenarios)} evaluation sets: {'; '.join(counts)}.

**Pays** ({100 * f.level:g} % interval of the paired difference below 0): {listing('pays')}.

**Hurts** (interval above 0): {listing('hurts')}.

**No difference** (interval spans 0): {listing('no difference')}. A controller that fell back in every run is
`{b}` itself over the judged window: its difference is exactly 0.

Gentleness, torque-rate RMS relative to `{b}` across the scenarios:
{'; '.join(f'`{t.controller}` {t.torque_rate_ratio[0]:.2f}–{t.torque_rate_ratio[1]:.2f}×' for t in vs.tallies)}.
Largest share of runs in which the supervisor fell back to `{f.fallback}`:
{'; '.join(f'`{t.controller}` {100 * t.fell_back_max:.0f} %' for t in vs.tallies)}.
""")


def build(report, *, seed):
    cfg = StudyConfig(workers=int(os.environ.get("WORKBENCH_STUDY_WORKERS", "2")))
    res = run_study(cfg)
    facts, stab = protocol_facts(cfg), stability_summary(res)
    _protocol(report, cfg, facts)
    _tables(report, cfg, res, facts, stab)
    _figures(report, cfg, res, facts)
    _certificate(report, res.certificate, facts)
    _closing(report, against_baseline(res, baseline=facts.fallback), facts)
    if res.warnings:
        report.text("Warnings: " + " ".join(f"warning: {w}." for w in res.warnings))
    report.results.update({**res.to_json(), "stability": stab.to_json()})


if __name__ == "__main__":
    run_script(__file__)
