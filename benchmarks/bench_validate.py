"""NARX structure selection on a 65 000-sample record, and validation of every model kind on 20 000 samples.

Records: ``workbench.synth.random_record(retuned_build())``, the nonlinear knee (Coulomb
friction, stiction, 7 ms delay, LVDT noise) driven by a white current at 1 kHz: 65 s for the
NARX selection, 20 s for the validations (also as a ``bl`` record, the FFT path of the SOPDT
simulation). Timed, best of a few repeats after a warm-up (sysidentpy imported before):

* ``identify_narx``: sysidentpy's FROLS ranking of the candidate terms, the prefix refits and
  their free-run simulations on the held-out quarter; its peer in the same process is
  ``identify_arx`` on the same record (the same held-out protocol, linear). Target: <= 15 s.
* ``validate`` of each saved model kind (identified on a PRBS record); its peer is one
  ``scipy.signal.lfilter`` of a second-order filter over the same input, the cheapest
  simulation a record can have. Target: <= 0.5 s each.

Checked before timing: the ARX validation's simulation equals ``lfilter`` of the saved
polynomials plus the offsets (to round-off), and the NARX model's held-out fit is what
``validate`` gives on the same samples.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.signal

from workbench.data import make_record
from workbench.ident.identify import _with_context, held_out_split, identify_arx, identify_narx, identify_record
from workbench.ident.narx import simulate_narx
from workbench.ident.validate import validate
from workbench.params import retuned_build
from workbench.synth import prbs_record, random_record

TITLE = "NARX structure selection (65 000 samples) and validation of every model kind (20 000 samples)"

NARX_TARGET_S = 15.0
VALIDATE_TARGET_S = 0.5


def _best(f, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def build(report, *, quick, context):
    import sysidentpy.model_structure_selection  # noqa: F401  (its import, ~2 s, is not the selection's time)

    repeats = 1 if quick else 3
    params = retuned_build()
    n_narx = 8000 if quick else 65000
    n_val = 5000 if quick else 20000
    big = random_record(params, duration_s=n_narx / 1000.0)

    narx = identify_narx(big)  # warm-up, and the check
    a, b, _ = held_out_split(big)
    held = make_record(np.asarray(big.t[b:]) - big.t[b], {"u": big.u[b:], "y": big.y[b:]})
    skip = 10 * max([narx.values["ylag"], *narx.values["xlag"]])
    y_sim = simulate_narx(narx.values, held.u)
    check_fit = 100 * (1 - np.linalg.norm(held.y[skip:] - y_sim[skip:])
                       / np.linalg.norm(held.y[skip:] - held.y[skip:].mean()))
    v_held = validate(_with_context(narx, big), held, init_window=skip)
    assert abs(check_fit - v_held.fit_percent) < 1e-9, (check_fit, v_held.fit_percent)
    assert abs(check_fit - narx.values["fit_percent"]) < 1e-6, (check_fit, narx.values["fit_percent"])
    t_narx, narx = _best(lambda: identify_narx(big), repeats)
    t_arx, arx_big = _best(lambda: identify_arx(big), repeats)

    train = prbs_record(params)
    models = {kind: _with_context(identify_record(train, model=kind), train)
              for kind in ("arx", "sopdt", "physical", "narx")}
    rec = random_record(params, duration_s=n_val / 1000.0, seed=1)
    rec_bl = make_record(rec.t, {"u": rec.u, "y": rec.y}, intersample="bl")
    u = np.asarray(rec.u)
    # the check: the ARX validation is lfilter of the saved polynomials plus the offsets
    m = models["arx"].values
    ref = scipy.signal.lfilter(np.r_[np.zeros(m["nk"]), m["b"]], m["a"], u - m["u_offset"]) + m["y_offset"]
    v = validate(models["arx"], rec)
    assert np.max(np.abs(v.y_sim - ref)) <= 1e-12 * np.max(np.abs(ref))
    peer_b, peer_a = scipy.signal.butter(2, 0.1)
    t_peer, _ = _best(lambda: scipy.signal.lfilter(peer_b, peer_a, u), 5)
    rows, times = [], {}
    for label, model, r in [("arx", models["arx"], rec), ("sopdt (zoh)", models["sopdt"], rec),
                            ("sopdt (bl, FFT)", models["sopdt"], rec_bl), ("physical", models["physical"], rec),
                            ("narx", models["narx"], rec)]:
        validate(model, r)  # warm-up
        t, v = _best(lambda: validate(model, r), 5)
        times[label] = t
        rows.append({"model": label, "validate (ms)": 1e3 * t, "× lfilter": t / t_peer, "test fit %": v.fit_percent,
                     f"≤ {VALIDATE_TARGET_S:g} s": t <= VALIDATE_TARGET_S})
    report.text(f"""
**NARX structure selection** on {big.n_samples} samples ({n_narx / 1000:g} s at 1 kHz, white current on the
nonlinear knee): `identify_narx` takes **{t_narx:.2f} s** (best of {repeats}; target ≤ {NARX_TARGET_S:g} s on 65 000
samples), {t_narx / t_arx:.2f}× `identify_arx` on the same record ({t_arx:.2f} s). It kept {narx.values['n_terms']} of
{narx.values['max_terms']} ranked terms, held-out fit {narx.values['fit_percent']:.2f} % (ARX: {arx_big.values['fit_percent']:.2f} %).

**Validation** of each model kind (identified on the PRBS record) on {rec.n_samples} samples, against one
`lfilter` of a second-order filter over the same input ({1e6 * t_peer:.0f} µs):
""")
    report.table(rows, digits=4)
    report.results.update({
        "narx_selection_time_s": t_narx, "narx_selection_samples": big.n_samples,
        "narx_vs_arx_identify_time_ratio": t_narx / t_arx, "narx_target_s": NARX_TARGET_S,
        "validate_time_s": times, "validate_samples": rec.n_samples,
        "validate_vs_lfilter_ratio": {k: t / t_peer for k, t in times.items()},
        "validate_target_s": VALIDATE_TARGET_S,
    })
