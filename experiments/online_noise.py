"""Online estimation under noise: output noise against the Cramér–Rao bound, a spring change at 10 %, position noise.

The computations are library studies (`workbench.online.study`, and the spring change and EMPS run of
`workbench.online.studies` that the `online-estimation` experiment shares, computed once per process by
`studies.shared`); this script calls them and writes the tables, figures and prose (every number in it
from their results).
"""

import sys

from workbench.experiments import run_script
from workbench.online.report_data import noise_results, noise_sweep_facts, noisy_table, physical_noise_facts
from workbench.online.studies import emps_online, shared, spring_change, spring_pair
from workbench.online.study import TOLERANCES, knee_physical_noise, noise_sweep, noisy_tracking
from workbench.report import figure, step_reference, time_panels

TITLE = "Online estimation under noise: bias and scatter against the Cramér–Rao bound, output and position noise"

NOISE_FRACTION = 0.1  # the spring change with output noise of 10 % of the output's std


def _times(ts) -> str:
    return ", ".join(f"{t:.2f}" for t in ts) or "no time"


def _pc(x) -> str:
    return f"{100 * x:g}"


def _noise_sweep(report, sweep):
    """Issue 13's study: bias and scatter against the CRB."""
    report.section("Output noise: bias and scatter against the Cramér–Rao bound")
    f = noise_sweep_facts(sweep)
    report.table(f.table, digits=3)
    iv, (lo, hi), floor = sweep.of("iv"), f.noise_range, f.iv_bias_at_lowest_noise
    report.text(f"""
The linear plant (the SOPDT is then the true model), {iv[0].n_runs} seeds (each its own multisine and noise),
{sweep.seconds:g} s each, white output noise of {_pc(lo)}-{_pc(hi)} % of the output's standard deviation, the final
estimates of `workbench track`'s estimators: `iv` (the default), `rls` (the equation-error RLS with its
monitor off, to show its bias) and `rls + its monitor` (as it runs by default: NaN where it never
updated). The bound is that of a batch output-error fit over a window as long as the estimators'
memory ({sweep.memory_samples:.0f} samples; `crb_sopdt`); an exponentially weighted estimator averages over about twice
that, so it can sit a little below. **iv**: scatter at most {f.iv_scatter_over_crb_max:.2f}× the bound over every parameter and
noise level, the bias at most {f.iv_bias_over_scatter_max:.2f} scatters, its 95 % intervals cover the truth at the rate shown, and
its online noise estimate is the true noise to {100 * f.iv_noise_estimate_error_max:.1f} % or better; it never freezes on these
well-excited records (the updated share is the start-up: the monitor waits for its first blocks and for the
memory's information). The bias does not grow with the noise: at {_pc(lo)} % it is {100 * floor['a1']:.2f} % on a1 and
{100 * floor['b0']:.2f} % on b0, a floor of the prior on the taps' curvature and the finite memory (as for the
noise-free test of `OnlineSopdt`), so where the scatter is as small it counts for a few scatters, and at
higher noise it is within the scatter. The online-estimation report runs `OnlineSopdt`'s default, the
equation-error `rls` (kept for the self-tuning controller), on the knee's LVDT noise; `workbench track`
runs `iv`. **rls**: a1's bias is {f.rls_a1_bias_over_scatter[0]:.1f}-{f.rls_a1_bias_over_scatter[1]:.1f} scatters, up to {100 * f.rls_worst_a1_bias[0]:.0f} % (at
{_pc(f.rls_worst_a1_bias[1])} % noise); with its monitor it
freezes for the whole record at {', '.join(f'{_pc(x)} %' for x in f.frozen_fractions) or 'no level'} noise (the "never excited" of the issue).
""")
    fig, axes = figure(1, 3, width_in=11.0, height_in=3.6)
    for ax, (k, lab, unit) in zip(axes, (("a1", "a1", "%"), ("a0", "a0", "%"), ("delay_s", "delay", "samples"))):
        sc = 1.0 if k == "delay_s" else 100.0
        x = [100 * p.noise_fraction for p in iv]
        ax.loglog(x, [sc * p.crb[k] for p in iv], "k--", label="CRB, batch over the memory")
        for name, color in (("iv", "tab:blue"), ("rls", "tab:red")):
            pts = sweep.of(name)
            ax.loglog(x, [sc * p.scatter[k] for p in pts], "o-", color=color, label=f"{name}: scatter")
            ax.loglog(x, [max(sc * abs(p.bias[k]), 1e-4) for p in pts], "s:", color=color, label=f"{name}: |bias|")
        ax.set_xlabel("output noise (% of std y)")
        ax.set_ylabel(f"{lab} error ({unit})")
        ax.set_title(lab)
    axes[2].legend(loc="upper left", fontsize=7)  # the empty corner: rls's delay points are low at low noise
    report.figure(fig, "noise_bias", "Bias and scatter of the final estimates against the output noise, for the "
                  "instrumental-variable (iv) and equation-error (rls, monitor off) estimators, with the Cramér–Rao "
                  "bound of a batch fit over the estimators' memory.")


def _noisy_spring(report, noisy, sc):
    """The spring change at 10 % output noise."""
    report.section(f"Spring change at {_pc(noisy.noise_fraction)} % output noise")
    report.table(noisy_table(noisy), digits=3)
    iv_tr = noisy.runs["iv"]
    report.text(f"""
The spring-change run of the online-estimation report (the full knee: cable mode, friction) with white noise of
{1e6 * noisy.noise_std:.0f} µm ({_pc(noisy.noise_fraction)} % of the output's standard deviation) added to the LVDT, through `track` (scales
from the start, CUSUM on). "Settles": from the change until the estimate stays within a0 ±{_pc(TOLERANCES['a0'])} %, a1
±{_pc(TOLERANCES['a1'])} %, delay ±{1e3 * TOLERANCES['delay_s']:g} ms of the batch fit of the data after the change (low noise), for good. The
online noise estimate at the end: {1e6 * iv_tr.output_noise_std:.0f} µm (white-equivalent; it holds the knee's unmodelled dynamics
too). The CUSUM watches iv's output error (the auxiliary model's simulated output against the
measured one; on the equation error, at this noise mostly the noise through A(q), a change goes unseen
and only the forgetting's memory brings the estimate back): it finds the change at {_times(iv_tr.change_times_s)} s and
the restart lets a0 settle within {noisy.convergence_s['iv']['a0']:.2f} s.
""")
    fig, axes = figure(3, 1, sharex=True, height_in=8.0)
    e, ev = iv_tr.estimates, noisy.runs.get("rls + its monitor")
    lines = dict(change_s=sc.change_s, end_s=sc.duration_s)
    panels = (("a0", "a0 (1/s²)", 1.0), ("a1", "a1 (1/s)", 1.0), ("delay_s", "delay (ms)", 1e3))
    for ax, (k, lab, f) in zip(axes, panels):
        ax.fill_between(e["time"], f * (e[k] - e[f"{k}_ci95"]), f * (e[k] + e[f"{k}_ci95"]), color="tab:blue",
                        alpha=0.2, lw=0, label="iv ± 95 % interval")
        ax.plot(e["time"], f * e[k], color="tab:blue", lw=1.0, label="iv (default)")
        if ev is not None and ev.estimates[k].notna().any():
            ax.plot(ev.estimates["time"], f * ev.estimates[k], color="tab:red", lw=1.0, label="rls + its monitor")
        elif ev is not None:
            ax.plot([], [], color="tab:red", lw=1.0, label="rls + its monitor: never updated (frozen throughout)")
        vb, va = f * getattr(sc.batch_before, k), f * getattr(sc.batch_after, k)
        step_reference(ax, (vb, va), label="batch fit per half (low noise)", style=":", color="k", **lines)
        mid, half = 0.5 * (vb + va), max(1.5 * abs(vb - va), 0.4 * abs(0.5 * (vb + va)))
        ax.set_ylim(*((mid - half, mid + half) if k != "delay_s" else (mid - 1.5, mid + 1.5)))
    time_panels(axes, ylabels=[p[1] for p in panels],
                title=f"Spring change at {sc.change_s:g} s, output noise {_pc(noisy.noise_fraction)} % of std y")
    axes[0].legend(loc="upper right", fontsize=7)
    report.figure(fig, "noisy_spring_change", f"a0, a1 and the delay through the spring change with "
                  f"{_pc(noisy.noise_fraction)} % output noise: the iv estimator with its 95 % intervals, the rls with "
                  "its monitor, the batch fits.")


def _physical_noise(report, kp, em):
    """Issue 13 for the recursive inverse dynamics: rls against IDIM-IV under position noise, and the EMPS check."""
    report.section("Position noise: the recursive inverse dynamics, rls against IDIM-IV")
    f, pts, ref = physical_noise_facts(kp, em, noise_fraction=NOISE_FRACTION), kp.points, kp.reference
    report.table(f.table, digits=2)
    (lo, top), r10 = f.iv_noise_range, f.rls_bias_at
    report.text(f"""
The built-in knee record (`datasets/knee_multisine_5_30hz`: the full plant, cable mode and stiction; the
physical model is its motor-side reduction), force = {kp.input_gain_nm_per_a:g} N·m/A × current, the encoder angle with white
noise of {_pc(lo)}-{_pc(top)} % of its standard deviation added, {pts[0].n_runs} seeds (the same noise for both
estimators), the drive's {1e3 * kp.input_delay_s:g} ms delay given; the final estimates of `OnlinePhysical` (`physical_noise_sweep`)
against the batch IDIM-LS of the record as it is (M {ref['mass']:.5g} kg·m², Fv {ref['damping']:.4g} N·m·s/rad,
Fc {ref['coulomb']:.4g} N·m, K {ref['stiffness']:.4g} N·m/rad). **rls** (the equation-error fit): M and K
shrink with the noise's variance (errors in variables: the filtered q'' and q carry the noise), by
{-100 * r10['mass']:.0f} % and {-100 * r10['stiffness']:.0f} % at {_pc(f.noise_fraction)} %; its monitor freezes it for most of the record at
{', '.join(f'{_pc(x)} %' for x in f.rls_mostly_frozen) or 'no level'}; its Fc is a noisy sign's (an attenuated sign on average). **iv** (IDIM-IV,
what `workbench track --model physical` runs: the instruments are the regressors of the current model
simulated on the measured force, so they carry none of the noise; the Coulomb column is the simulated
velocity's sign in both): M and K move by at most {100 * f.iv_worst_shift:.2f} % from their noise-free values at any
level, their scatter grows linearly with the noise. Its noise-free offset from the batch values (Fc
{100 * f.iv_noise_free_coulomb_bias:.1f} %) is the auxiliary model's: its velocity reversals are not exactly the plant's. At {_pc(top)} %
Fc scatters by at least {100 * f.top_coulomb_scatter:.0f} % for both, and iv's monitor
holds the estimator until its memory's information determines M, Fv and K (the updated share). Chosen
over bias-compensated least squares: the dominant error is the sign(q') column's, a nonlinear function
of the noise that no variance correction removes (the attenuation of E[sign(v + n)]).
""")
    report.table(f.emps_table, digits=5)
    report.text(f"""
The EMPS record (closed loop, encoder noise small): rls and iv both within {f.emps_worst_percent:.1f} % of the published
IDIM-LS for mass, damping and Coulomb friction. The auxiliary model runs open loop on the measured force
(the controller is not known to `track`); for a free axis its velocity is stable and the model without K
does not use the drifting position. A closed-loop record with large position noise would need the loop
simulated too (the force then carries the noise), as in Janot et al.'s closed-loop IDIM-IV.
""")


def build(report, *, seed):
    sc = shared(spring_change, *spring_pair(), seed=seed)  # the online-estimation report's run
    sweep = noise_sweep(sc.true_after, seeds=range(8))
    noisy = noisy_tracking(sc.u, sc.y, dt_s=sc.tracking.dt_s, after=sc.batch_after, change_s=sc.change_s,
                           fraction=NOISE_FRACTION, seed=seed + 50)
    em = shared(emps_online)
    kp = knee_physical_noise()
    for w in sweep.warnings:
        print(f"warning: {w}", file=sys.stderr)

    report.text(f"""
The [online-estimation](../online-estimation/report.md) report follows the online estimators of
`workbench.online` through changes of the knee; this one measures what noise does to them: bias and
scatter against the Cramér–Rao bound under output noise, its spring change at {_pc(NOISE_FRACTION)} % output noise,
and position noise for the recursive inverse dynamics (rls against IDIM-IV).
""")
    if sweep.warnings:
        report.text("Warnings: " + " ".join(f"warning: {w}." for w in sweep.warnings))
    _noise_sweep(report, sweep)
    _noisy_spring(report, noisy, sc)
    _physical_noise(report, kp, em)
    report.results.update(noise_results(sweep=sweep, noisy=noisy, kp=kp, em=em))


if __name__ == "__main__":
    run_script(__file__)
