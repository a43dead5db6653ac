"""KneeMrac's freezes, signs and gains as properties on the linear knee (issue 16's survivors).

The plant is the design model (2nd order, exact ZOH, whole-sample delay, no friction, no
noise) with its current-to-torque gain scaled by β: an input-gain change, which every rule
must answer by moving its gains the right way (θ* = θ₀/β for the Lyapunov law).
"""

import numpy as np
import pytest

from workbench.adaptive.laws import Robustness
from workbench.adaptive.mrac import KneeMrac
from workbench.control.lqg import report_lqg
from workbench.params import retuned_build
from workbench.sim import knee_plant, simulate

P = retuned_build()
DT = 1e-3


class Probe:
    """Runs ``mrac`` as the simulator's controller and records ``read(mrac)`` after every step."""

    def __init__(self, mrac, read):
        self.mrac, self.read, self.seen = mrac, read, []

    def reset(self, n):
        self.mrac.reset(n)

    def step(self, r, y):
        u = self.mrac.step(r, y)
        self.seen.append(self.read(self.mrac))
        return u


def reference(n, amp=1e-3):
    t = np.arange(n) * DT
    return amp * np.sin(2 * np.pi * 4 * t) + 0.3 * amp * np.sin(2 * np.pi * 9 * t)


def plant(betas, **kw):
    ps = [P.replace(torque_per_amp_nm=P.torque_per_amp_nm * b, **kw) for b in betas]
    return knee_plant(ps, order=2, friction=False, sensors=False, saturation=False)


class Rec:
    """Records θ before and after each step and the torque the step sent."""

    def __init__(self, c):
        self.c = c

    def reset(self, n):
        self.c.reset(n)
        self.before, self.after, self.tau = [], [], []

    def step(self, r, y):
        self.before.append(self.c.theta.copy())
        u = self.c.step(r, y)
        self.after.append(self.c.theta.copy())
        self.tau.append(u * self.c.gain)
        return u


def run(rule, betas, r, **kw):
    c = Rec(KneeMrac(report_lqg(P), P, rule=rule, **kw))
    simulate(plant(betas), c, r)
    return c


RULES = ["mit", "mit-normalised", "lyapunov"]


@pytest.mark.parametrize("rule", ["mit", "mit-normalised"])
def test_input_gain_moves_against_an_input_gain_change(rule):
    # β = 1.5: the plant answers 1.5× too strongly, so K_b must come down; β = 0.6: up.
    # Kills a sign flip of the rate (−γ e φ), of the error (y − y_m) and `rule == ...` swaps
    # that select the wrong law.
    c = run(rule, [1.5, 0.6], reference(2500))
    theta = c.after[-1][:, 0]
    assert theta[0] < 1.0 - 1e-3 and theta[1] > 1.0 + 1e-3, theta


@pytest.mark.parametrize("rule", RULES)
def test_still_reference_freezes_adaptation(rule):
    # a reference whose RMS over the 0.25 s window stays below min_reference_m = 0.05 mm:
    # no adaptation at all, even on a mismatched plant; ten times larger, it adapts
    quiet = run(rule, [1.5], reference(800, amp=0.02e-3))
    np.testing.assert_array_equal(np.array(quiet.after), 1.0)
    moving = run(rule, [1.5], reference(800, amp=1e-3))
    assert np.max(np.abs(np.array(moving.after) - 1.0)) > 1e-4


@pytest.mark.parametrize("rule", ["mit", "lyapunov"])
@pytest.mark.parametrize("freeze", [True, False])
def test_saturated_torque_freezes_adaptation_only_when_asked(rule, freeze):
    # the design's torque limit lowered to 0.2 N·m (the motion's peaks need ~0.4 N·m; ~45 % saturated): while the
    # command is at the limit the gains must not move (MIT: in that sample; Lyapunov: the update
    # made once that sample's error is known, one step later), unless freezing is switched off
    p = P.replace(torque_limit_nm=0.2)
    rob = Robustness(lower=0.2, upper=5.0, freeze_when_saturated=freeze)
    c = Rec(KneeMrac(report_lqg(p), p, rule=rule, robustness=rob, gamma=None))
    simulate(plant([1.5]), c, reference(1200))
    before, after = np.array(c.before)[:, 0], np.array(c.after)[:, 0]
    moved = np.any(after != before, axis=1)
    # the torque sent is clipped to the limit; the unclipped command is at or beyond it
    saturated = np.abs(np.array(c.tau)[:, 0]) >= p.torque_limit_nm * (1 - 1e-12)
    if rule == "lyapunov":
        saturated, moved = saturated[:-1], moved[1:]
    assert saturated[300:].mean() > 0.1 and (~saturated[300:]).mean() > 0.1  # both kinds of samples
    if freeze:
        assert not np.any(moved[300:] & saturated[300:])
        assert np.any(moved[300:] & ~saturated[300:])
    else:
        assert np.any(moved[300:] & saturated[300:])


def test_normalised_mit_speed_stops_growing_with_the_amplitude_squared():
    # plain MIT: e and y_m both scale with the amplitude A, so θ' ∝ A² (a 10× larger motion
    # adapts 100× faster, the rule's instability); normalised θ' ∝ A²/(α + y_m²): at
    # y_m ≫ √α = 0.2 mm it grows far less (Åström & Wittenmark sec. 5.3)
    def step_size(rule, amp):
        c = run(rule, [1.5], reference(400, amp=amp), min_reference_m=0.0, robustness=Robustness())
        return abs(c.after[-1][0, 0] - 1.0)

    plain = step_size("mit", 2e-3) / step_size("mit", 0.2e-3)
    normalised = step_size("mit-normalised", 2e-3) / step_size("mit-normalised", 0.2e-3)
    assert plain == pytest.approx(100.0, rel=0.05)
    assert normalised < 0.2 * plain


def test_kappa_ratio_is_within_the_gain_on_the_design_motion_and_counted_beyond():
    # Γ_θ is scaled so that κ/κ* ≤ max(γ) while the motion stays within the design's 1 mm, 4 Hz
    # amplitudes; at 4 mm a gain of 0.5 passes κ* and every such step is counted
    for amp, expect_violations in ((1e-3 / 1.3, False), (4e-3, True)):
        mrac = KneeMrac(report_lqg(P), P, rule="lyapunov", gamma=(0.5, 0.5), min_reference_m=0.0)
        probe = Probe(mrac, lambda m: m.kappa_ratio[0])
        t = np.arange(1500) * DT
        simulate(plant([1.0]), probe, amp * np.sin(2 * np.pi * 4 * t))
        ratios = np.array(probe.seen)
        assert mrac.certificate_violations[0] == np.sum(ratios >= 1)
        if expect_violations:
            assert mrac.certificate_violations[0] > 0
        else:
            assert np.max(ratios) <= 0.5 * 1.05 and np.max(ratios) > 0.05


def test_feedback_gain_is_the_design_gain_times_the_adapted_factor():
    lyap = KneeMrac(report_lqg(P), P, rule="lyapunov")
    lyap.reset(2)
    lyap.theta[:] = [[1.0, 0.5, 2.0], [0.8, 1.0, 1.0]]
    k = report_lqg(P).K[0]
    np.testing.assert_allclose(lyap.feedback_gain, [[0.5 * k[0], 2.0 * k[1]], [k[0], k[1]]], rtol=1e-15)
    np.testing.assert_array_equal(lyap.adapted_gain, [1.0, 0.8])
    mit = KneeMrac(report_lqg(P), P, rule="mit")
    mit.reset(1)
    mit.theta[:] = 0.7
    np.testing.assert_allclose(mit.feedback_gain, [0.7 * k], rtol=1e-15)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("dt_s, sigma_w", [(1e-3, None), (2e-3, 2e-3)])
def test_matched_plant_at_theta0_is_lqg_kf(rule, dt_s, sigma_w):
    # β = 1 and θ = θ₀: nothing to adapt (the error is zero up to rounding), and the torque is
    # lqg_kf's on the same plant, at the same sample time and process noise (so both reach
    # the filter design)
    from workbench.control.lqg_kf import DEFAULT_PROCESS_TORQUE_NM, lqg_kf

    sigma_w = DEFAULT_PROCESS_TORQUE_NM if sigma_w is None else sigma_w
    p = P.replace(delay_s=8e-3)  # a whole number of samples at both sample times
    r = reference(int(0.6 / dt_s))
    c = Rec(KneeMrac(report_lqg(p), p, rule=rule, dt_s=dt_s, process_torque_nm=sigma_w))
    lin = dict(order=2, friction=False, sensors=False, saturation=False, dt_s=dt_s)
    res = simulate(knee_plant([p], **lin), c, r)
    ref = simulate(knee_plant([p], **lin), lqg_kf(p, dt_s=dt_s, process_torque_nm=sigma_w), r)
    np.testing.assert_allclose(res.torque_nm, ref.torque_nm, atol=1e-9 * np.max(np.abs(ref.torque_nm)))
    assert np.max(np.abs(np.array(c.after) - 1.0)) < 1e-6


@pytest.mark.parametrize("rule, lag", [("mit", 0), ("lyapunov", 1)])
def test_adaptation_starts_when_the_reference_rms_passes_the_threshold(rule, lag):
    # excitation check: running mean of r² with weight 1/W, W = 0.25 s / 1 ms = 250 samples.
    # A step to 0.1 mm gives r̄²[k] = A²(1 − (1 − 1/W)^(k+1)), which passes (0.05 mm)² = A²/4
    # once (1 − 1/W)^(k+1) < 3/4: k + 1 = ⌈ln 0.75 / ln(1 − 1/250)⌉ = 72. The MIT rule adapts
    # from that step on, the Lyapunov law one step later (its update uses the previous freeze).
    c = run(rule, [1.5], np.full(300, 0.1e-3))
    moved = np.any(np.array(c.after)[:, 0] != np.array(c.before)[:, 0], axis=1)
    first = int(np.ceil(np.log(0.75) / np.log(1 - 1 / 250))) - 1 + lag
    assert not moved[:first].any()
    assert moved[first]


def test_lyapunov_value_against_its_definition():
    # V = eᵀPe + Σ (θ − θ*)²/Γ_θ; right after reset e = 0, so V is the parameter term alone
    mrac = KneeMrac(report_lqg(P), P, rule="lyapunov")
    mrac.reset(2)
    mrac.theta[:] = [[1.2, 0.9, 1.0], [1.0, 1.0, 1.0]]
    g = mrac.gamma_theta
    np.testing.assert_allclose(mrac.lyapunov_value(), [0.04 / g[0] + 0.01 / g[1], 0.0], rtol=1e-12)
    star = np.array([1.1, 1.0, 0.5])
    np.testing.assert_allclose(mrac.lyapunov_value(star),
                               [(0.01 / g[0] + 0.01 / g[1] + 0.25 / g[2]), (0.01 / g[0] + 0.25 / g[2])], rtol=1e-12)
    mrac.e = np.array([[1e-3, 0.0], [0.0, 2e-2]])  # the error term: eᵀPe
    np.testing.assert_allclose(mrac.lyapunov_value(np.ones(3)) - np.sum((mrac.theta - 1) ** 2 / g, axis=1),
                               [1e-6 * mrac.p[0, 0], 4e-4 * mrac.p[1, 1]], rtol=1e-12)


@pytest.mark.parametrize("rule", RULES)
def test_adapted_gains_scale_the_command(rule):
    # from rest (x̂ = 0, nothing in flight) the lqg_kf command is Kdc·r; the MIT rules send
    # K_b·Kdc·r, the Lyapunov law θ_b·Kdc·r (its feedforward gain); limited to the torque limit
    mrac = KneeMrac(report_lqg(P), P, rule=rule)
    mrac.reset(4)
    mrac.theta[:, 0] = [0.5, 2.0, 1.0, 1.0]
    r = np.array([1e-4, 1e-4, 1.0, -1.0])
    u = mrac.step(r, np.zeros((4, 2)))
    kdc = report_lqg(P).Kdc
    lim = P.torque_limit_nm
    np.testing.assert_allclose(u * P.torque_per_amp_nm, [0.5 * kdc * 1e-4, 2.0 * kdc * 1e-4, lim, -lim], rtol=1e-12)


@pytest.mark.parametrize("rule", ["mit", "lyapunov"])
def test_first_order_mras_first_step_is_its_law(rule):
    # Åström & Wittenmark sec. 5.3: the Lyapunov rule θ1' = −γ u_c e, θ2' = γ y e acts from the
    # first sample; the MIT rule's sensitivities are u_c and y filtered by a_m/(p + a_m), which
    # start at 0, so its first step does not move θ (kills a swapped `rule == "mit"`)
    from workbench.adaptive.mrac import FirstOrderMrac

    gamma, dt = 2.0, 0.01
    c = FirstOrderMrac(a_m=2.0, b_m=2.0, dt_s=dt, gamma=gamma, rule=rule, theta0=(0.3, 0.1))
    c.reset(1)
    u = c.step(np.array([1.0]), np.array([[0.5]]))
    assert u[0] == pytest.approx(0.3 * 1.0 - 0.1 * 0.5)  # u = θ1 u_c − θ2 y
    e = 0.5  # y − y_m, y_m = 0 at rest
    expected = [0.3 - dt * gamma * e * 1.0, 0.1 + dt * gamma * e * 0.5] if rule == "lyapunov" else [0.3, 0.1]
    np.testing.assert_allclose(c.theta[0], expected, rtol=1e-12)
    # the reference model b_m/(s + a_m), ZOH: after one sample of r = 1, y_m = (1 − e^{−a_m dt})·b_m/a_m
    c3 = FirstOrderMrac(a_m=2.0, b_m=3.0, dt_s=dt, gamma=gamma, rule=rule)
    c3.reset(1)
    c3.step(np.array([1.0]), np.array([[0.0]]))
    assert c3.ym[0] == pytest.approx((1 - np.exp(-2.0 * dt)) * 1.5, rel=1e-12)


def test_certificate_bound_kappa_star_makes_m_singular():
    # ΔV = −ξᵀM(κ)ξ, M(κ) = diag(Q, p) − κ h hᵀ, h = (A_mᵀPΓ, p), p = ΓᵀPΓ: M ≻ 0 below κ*,
    # singular at κ* (the module docstring's derivation); checked by eigenvalues, not the formula
    mrac = KneeMrac(report_lqg(P), P)
    assert mrac.rule == "lyapunov"  # the default rule
    pg = mrac.p @ mrac.gam
    h = np.concatenate([mrac.a_m.T @ pg, [mrac.gam @ pg]])
    d = np.zeros((3, 3))
    d[:2, :2], d[2, 2] = mrac.q, mrac.gam @ pg

    def min_eig(kappa):
        return np.min(np.linalg.eigvalsh(d - kappa * np.outer(h, h)))

    k = mrac.kappa_max
    assert min_eig(0.999 * k) > 0 > min_eig(1.001 * k)
    assert abs(min_eig(k)) < 1e-9 * np.max(np.abs(d))


@pytest.mark.parametrize("gamma, expected", [((0.6, 0.0), 0.2), ((0.0, 0.6), 0.4)])
def test_kappa_ratio_is_calibrated_on_the_design_motion(gamma, expected):
    # Γ_θ = κ*·diag(γ_b, γ_a, γ_a)/s²/3 with s the amplitudes of φ on the nominal loop for a
    # 1 mm, 4 Hz reference. Feedforward alone: κ/κ* = γ_b r²/(1 mm)²/3, peak γ_b/3 = 0.2. State
    # feedback alone: γ_a (z₁²/s₁² + z₂²/s₂²)/3 with z₁, z₂ in quadrature, ≈ γ_a·1/3 throughout,
    # and it peaks at 2γ_a/3 only if both peaked together: between 0.2 and 0.4 (tolerance 5 %)
    mrac = KneeMrac(report_lqg(P), P, rule="lyapunov", gamma=gamma, min_reference_m=0.0)
    probe = Probe(mrac, lambda m: m.kappa_ratio[0])
    t = np.arange(2000) * DT
    simulate(plant([1.0]), probe, 1e-3 * np.sin(2 * np.pi * 4 * t))
    peak = np.max(probe.seen[1000:])
    if gamma[1] == 0.0:
        assert peak == pytest.approx(expected, rel=1e-3)
    else:
        assert 0.2 * 0.95 < peak < expected * 1.05
        assert np.min(probe.seen[1000:]) > 0.2 * 0.5  # quadrature: never near zero


def test_normalised_feedforward_mit_is_plain_mit_with_gamma_over_alpha_at_small_signals():
    # θ' = −γ e y_m/(α + y_m²) → −(γ/α) e y_m while y_m² ≪ α: the normalised rule with α = 1e-2
    # must follow the plain rule with γ/α (within 1 % at y_m ≈ 1e-3 ≪ 0.1)
    from workbench.adaptive.mrac import MitFeedforwardGain
    from workbench.sim import discrete_plant

    # k/(s² + s + 1), k = 1, sampled at 10 ms (as tests/adaptive/test_mrac.py)
    ff_plant = discrete_plant(np.array([[0.0, 1.0], [-1.0, -1.0]]), np.array([0.0, 1.0]), np.array([[1.0, 0.0]]),
                              dt_s=0.01, output_names=("y",), velocity_index=1)

    def run_ff(**kw):
        c = MitFeedforwardGain([2.0], [1, 1, 1], dt_s=0.01, record=True, **kw)
        simulate(ff_plant, c, np.full(2000, 1e-3))
        return c.history()[:, 0, 0]

    norm = run_ff(gamma=0.5, normalised=True, alpha=1e-2)
    plain = run_ff(gamma=0.5 / 1e-2, normalised=False)
    assert np.max(np.abs(plain)) > 1e-3  # it adapted
    np.testing.assert_allclose(norm, plain, rtol=0.01, atol=1e-3 * np.max(np.abs(plain)))
    # documented defaults: θ₀ = 0, the plain rule
    c = MitFeedforwardGain([2.0], [1, 1, 1], dt_s=0.01, gamma=0.5)
    c.reset(1)
    assert c.step(np.array([1.0]), np.array([[0.0]]))[0] == 0.0 and not c.normalised


def test_knee_mrac_records_its_history_when_asked():
    mrac = KneeMrac(report_lqg(P), P, rule="lyapunov", record=True, min_reference_m=0.0)
    probe = Probe(mrac, lambda m: m.theta.copy())
    simulate(plant([1.5, 1.0]), probe, reference(300))
    np.testing.assert_array_equal(mrac.history(), np.array(probe.seen))
    assert mrac.history().shape == (300, 2, 3)


def test_equal_projection_bounds_pin_a_parameter():
    # lower <= upper (documented): lower == upper is allowed and pins θ there
    from workbench.adaptive.laws import integrate

    rob = Robustness(lower=np.array([0.5, 1.0]), upper=np.array([0.5, 2.0]))
    th = integrate(np.array([[0.5, 1.5]]), np.array([[10.0, 10.0]]), dt_s=0.01, error=np.ones(1), robustness=rob,
                   theta0=np.zeros((1, 2)))
    np.testing.assert_allclose(th, [[0.5, 1.6]])
