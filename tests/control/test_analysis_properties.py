"""Loop analysis (control.analysis) against loops whose margins, bandwidth and stability are known.

The reference loop: a static controller u = k r − k y on the triple lag P(s) = w0³/(s + w0)³
(w0 = 2π·10 rad/s), so L = k P e^{−sτ}. Its figures in closed form (x = ω/w0):
* phase crossover: −3 atan(x) = −180° at x = √3, where |P| = 1/8, so GM = 8/k;
* gain crossover: k/(1 + x²)^{3/2} = 1, x_c = √(k^{2/3} − 1), PM = 180° − 3 atan(x_c) − ω_c τ;
* closed loop (τ = 0) stable iff k < 8 (Routh on (s + w0)³ + k w0³).
"""

import control
import numpy as np
import pytest

from workbench.control.analysis import analyse_loop, bandwidth_hz, closed_loop_stable

W0 = 2 * np.pi * 10.0
F = np.logspace(-1, np.log10(500), 4000)


def plant(*, second_gain: float | None = None) -> control.StateSpace:
    """The triple lag with output ``lvdt`` (and ``encoder`` = second_gain · lvdt if given)."""
    p = control.ss(control.tf([W0 ** 3], np.poly([-W0] * 3)))
    c = p.C if second_gain is None else np.vstack([p.C, second_gain * p.C])
    names = ["lvdt"] if second_gain is None else ["lvdt", "encoder"]
    return control.ss(p.A, p.B, c, np.zeros((c.shape[0], 1)), inputs=["torque"], outputs=names)


def static(k_r: float, *k_y: float) -> control.StateSpace:
    """u = k_r r − Σ k_y,i y_i (the controller's feedback entries carry the minus sign)."""
    return control.ss([], [], [], [[k_r, *(-k for k in k_y)]])


def analytic(k: float, tau: float) -> dict:
    xc = np.sqrt(k ** (2 / 3) - 1)
    wc = xc * W0
    pm = 180 - 3 * np.degrees(np.arctan(xc)) - np.degrees(wc * tau)
    return {"gm_db": 20 * np.log10(8 / k), "pm": pm, "wc": wc, "dm": np.radians(pm) / wc}


def response(k: float, tau: float, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L, H_r) on w: L = k P e^{−jωτ}, H_r = L/(1 + L) (C_r = k)."""
    p = W0 ** 3 / (1j * w + W0) ** 3
    loop = k * p * np.exp(-1j * w * tau)
    return loop, loop / (1 + loop)


@pytest.mark.parametrize("k, tau", [(2.0, 0.0), (2.0, 0.005), (4.0, 0.002)])
def test_margins_against_their_closed_form(k, tau):
    la = analyse_loop(plant(), static(k, k), delay_s=tau, f_hz=F)
    ref = analytic(k, tau)
    assert la.phase_margin_deg == pytest.approx(ref["pm"], abs=0.05)
    assert la.crossover_hz == pytest.approx(ref["wc"] / (2 * np.pi), rel=1e-3)
    assert la.delay_margin_s == pytest.approx(ref["dm"], rel=2e-3)
    if tau == 0:  # with a delay the phase crossover moves down; python-control checks it below
        assert la.gain_margin_db == pytest.approx(ref["gm_db"], abs=0.01)


@pytest.mark.parametrize("tau", [0.003, 0.008])
def test_margins_against_python_control_on_the_same_loop(tau):
    # python-control's stability_margins of the exact-delay loop, built here independently of analyse_loop
    la = analyse_loop(plant(), static(3.0, 3.0), delay_s=tau, f_hz=F)
    loop, _ = response(3.0, tau, 2 * np.pi * F)
    gm, pm, _, _, wgc, _ = control.stability_margins(control.frd(loop, 2 * np.pi * F))
    assert la.gain_margin_db == pytest.approx(20 * np.log10(gm), abs=1e-9)
    assert la.phase_margin_deg == pytest.approx(pm, abs=1e-9)
    assert la.crossover_hz == pytest.approx(wgc / (2 * np.pi), rel=1e-12)


def test_frequency_responses_against_their_formulas():
    k, tau = 2.0, 0.004
    la = analyse_loop(plant(), static(1.5 * k, k), delay_s=tau, f_hz=F)
    w = 2 * np.pi * F
    loop, _ = response(k, tau, w)
    p = W0 ** 3 / (1j * w + W0) ** 3
    np.testing.assert_allclose(la.loop_gain, loop, rtol=1e-9)
    np.testing.assert_allclose(la.sensitivity, 1 / (1 + loop), rtol=1e-9)
    np.testing.assert_allclose(la.complementary, loop / (1 + loop), rtol=1e-9)
    # H_r = P D C_r S (C_r = 1.5 k: the reference path is not the feedback path)
    np.testing.assert_allclose(la.closed_loop, 1.5 * k * p * np.exp(-1j * w * tau) / (1 + loop), rtol=1e-9)
    np.testing.assert_allclose(la.closed_loop_no_delay, 1.5 * k * p / (1 + k * p), rtol=1e-9)
    assert la.ms == pytest.approx(np.max(np.abs(1 / (1 + loop))), rel=1e-12)
    assert la.mt == pytest.approx(np.max(np.abs(loop / (1 + loop))), rel=1e-12)
    assert la.ms != pytest.approx(la.mt, rel=1e-3)  # the two peaks differ on this loop
    # the interpolating readers, at a grid frequency
    i = 2500
    h = la.closed_loop
    assert la.magnitude_db_at(F[i]) == pytest.approx(20 * np.log10(abs(h[i])), rel=1e-9)
    assert la.magnitude_db_at(F[i], delay=False) == pytest.approx(20 * np.log10(abs(la.closed_loop_no_delay[i])), rel=1e-9)
    assert la.phase_deg_at(F[i]) == pytest.approx(np.degrees(np.unwrap(np.angle(h)))[i], rel=1e-9)
    assert la.phase_deg_at(F[i], delay=False) == pytest.approx(
        np.degrees(np.unwrap(np.angle(la.closed_loop_no_delay)))[i], rel=1e-9)
    assert la.phase_deg_at(F[i]) < la.phase_deg_at(F[i], delay=False) - 10  # the delay's lag, ωτ ≈ 90° there


def test_two_measured_outputs_sum_their_feedback():
    # encoder = 2·lvdt; u = k r − a·lvdt − b·encoder: L = (a + 2b) P, H_r = k P/(1 + L) (from lvdt only)
    a, b = 1.0, 0.5
    la = analyse_loop(plant(second_gain=2.0), static(2.0, a, b), delay_s=0.0, outputs=("lvdt", "encoder"), f_hz=F)
    ref = analytic(a + 2 * b, 0.0)
    assert la.gain_margin_db == pytest.approx(ref["gm_db"], abs=0.01)
    assert la.phase_margin_deg == pytest.approx(ref["pm"], abs=0.05)
    w = 2 * np.pi * F
    p = W0 ** 3 / (1j * w + W0) ** 3
    np.testing.assert_allclose(la.closed_loop, 2.0 * p / (1 + (a + 2 * b) * p), rtol=1e-9)
    assert la.stable
    # (a + 2b) = 10 > 8: unstable, the encoder's feedback counts
    assert not analyse_loop(plant(second_gain=2.0), static(2.0, a, 4.5), delay_s=0.0,
                            outputs=("lvdt", "encoder"), f_hz=F).stable


def test_default_grid_and_a_loop_that_never_crosses():
    # k = 0.5: |L| ≤ 0.5 < 1, no gain crossover: PM, delay margin infinite, crossover undefined; GM = 16
    la = analyse_loop(plant(), static(0.5, 0.5), delay_s=0.0)
    assert la.f_hz[0] == pytest.approx(0.1) and la.f_hz[-1] == pytest.approx(500) and la.f_hz.size == 2000
    assert np.all(np.diff(np.log(la.f_hz)) == pytest.approx(np.log(5000) / 1999))
    assert la.phase_margin_deg == np.inf and la.delay_margin_s == np.inf and np.isnan(la.crossover_hz)
    assert la.gain_margin_db == pytest.approx(20 * np.log10(16), abs=0.01)


def test_a_loop_without_phase_crossover_has_infinite_gain_margin():
    # first-order lag, no delay: phase > −90°, GM infinite; PM = 180 − atan(x_c), x_c = √(k² − 1)
    p = control.ss(control.tf([W0], [1, W0]))
    p = control.ss(p.A, p.B, p.C, p.D, inputs=["torque"], outputs=["lvdt"])
    la = analyse_loop(p, static(3.0, 3.0), delay_s=0.0, f_hz=F)
    assert la.gain_margin_db == np.inf
    assert la.phase_margin_deg == pytest.approx(180 - np.degrees(np.arctan(np.sqrt(8))), abs=0.05)


@pytest.mark.parametrize("k, stable", [(4.0, True), (7.5, True), (8.5, False), (12.0, False)])
def test_closed_loop_stability_at_the_routh_border(k, stable):
    assert closed_loop_stable(plant(), static(k, k), delay_s=0.0, outputs=("lvdt",)) is stable


@pytest.mark.parametrize("factor, stable", [(0.9, True), (1.1, False)])
def test_closed_loop_stability_at_the_delay_margin(factor, stable):
    # the Padé loop is stable below the analytic delay margin PM/ω_c (24.5 ms at k = 2) and unstable above
    dm = analytic(2.0, 0.0)["dm"]
    assert closed_loop_stable(plant(), static(2.0, 2.0), delay_s=factor * dm, outputs=("lvdt",)) is stable
    assert analyse_loop(plant(), static(2.0, 2.0), delay_s=factor * dm, f_hz=F).stable is stable


def test_bandwidth_of_a_first_order_lag():
    # |1/(1 + j f/fc)| = 10^(−3/20) at f = fc·√(10^0.3 − 1)
    fc = 7.0
    f = np.logspace(-1, 3, 801)
    h = 3.0 / (1 + 1j * f / fc)  # the DC value 3 normalises away
    assert bandwidth_hz(f, h) == pytest.approx(fc * np.sqrt(10 ** 0.3 - 1), rel=1e-3)
    assert bandwidth_hz(f, np.abs(h)) == bandwidth_hz(f, h)
    assert bandwidth_hz(f, np.ones_like(f)) == np.inf
    # a closed loop's −3 dB bandwidth, with and without the delay (the delay lowers neither |H| formula here:
    # check each against the bandwidth of its own formula on the same grid)
    la = analyse_loop(plant(), static(2.0, 2.0), delay_s=0.01, f_hz=F)
    _, h_d = response(2.0, 0.01, 2 * np.pi * F)
    _, h_0 = response(2.0, 0.0, 2 * np.pi * F)
    assert la.bandwidth_hz == pytest.approx(bandwidth_hz(F, h_d), rel=1e-12)
    assert la.bandwidth_no_delay_hz == pytest.approx(bandwidth_hz(F, h_0), rel=1e-12)
    assert la.bandwidth_hz != pytest.approx(la.bandwidth_no_delay_hz, rel=1e-2)
