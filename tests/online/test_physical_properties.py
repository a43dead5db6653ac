"""The recursive inverse dynamics' set-up against its stated rules (issue 16's mutation tests).

References: the Butterworth poles from ``scipy.signal.butter(..., output="zpk")`` (the exact
ZOH discretisation maps a pole p to e^(p·dt)); the warm-up, memory and window rules of the
``OnlinePhysical`` docstring; a noise-free spring-mass whose force is written from the model.
"""

import math

import numpy as np
import pytest
import scipy.signal

from workbench.online.physical import SVF_ORDER, OnlinePhysical, PhysicalEstimate, state_variable_filter

DT = 1e-3


@pytest.mark.parametrize("fc, order", [(20.0, 4), (50.0, 4), (80.0, 2)])
def test_state_variable_filter_poles_and_unit_dc_gain(fc, order):
    phi, gam = state_variable_filter(fc, dt_s=DT, order=order)
    _, p, _ = scipy.signal.butter(order, 2 * math.pi * fc, analog=True, output="zpk")
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(phi)), np.sort_complex(np.exp(p * DT)), rtol=1e-9)
    # a constant input held: the steady state is [v, 0, 0, …] (unit DC gain, derivatives zero)
    x = np.linalg.solve(np.eye(order) - phi, gam)
    np.testing.assert_allclose(x, np.r_[1.0, np.zeros(order - 1)], atol=1e-9)


@pytest.mark.parametrize("fc", [0.0, 500.0, math.nan])
def test_state_variable_filter_needs_a_cutoff_below_nyquist(fc):
    with pytest.raises(ValueError, match="cutoff_hz"):
        state_variable_filter(fc, dt_s=DT)


@pytest.mark.parametrize("estimator", ["rls", "iv"])
@pytest.mark.parametrize("cutoff, delay_s", [(None, 0.0), (50.0, 7e-3), (10.0, 2e-3), (400.0, 0.0)])
def test_errors_start_after_the_warm_up(cutoff, delay_s, estimator):
    # warm-up: max(3, ⌈2 periods of the cutoff / dt⌉) + the delay in samples; NaN errors before it
    est = OnlinePhysical(dt_s=DT, cutoff_hz=cutoff, input_delay_s=delay_s, estimator=estimator)
    fc = 0.05 / DT if cutoff is None else cutoff
    assert est.cutoff_hz == fc
    d = round(delay_s / DT)
    assert est.delay_samples == d
    warm = max(3, math.ceil(2.0 / (fc * DT))) + d
    t = np.arange(warm + 5) * DT
    errs = [est.update(math.sin(40 * tk), 0.01 * math.cos(30 * tk)) for tk in t]
    assert all(math.isnan(e) for e in errs[:warm]) and all(math.isfinite(e) for e in errs[warm:])


@pytest.mark.parametrize("stiffness", [True, False])
@pytest.mark.parametrize("scheme, forgetting, memory", [("directional", 0.999, None), ("exponential", 0.999, 1000.0),
                                                        ("directional", 0.99999, None)])
def test_excitation_window_is_the_rls_memory_within_its_bounds(stiffness, scheme, forgetting, memory):
    # memory n/(1 − μ) (directional) or 1/(1 − λ) (exponential); the monitor's window is that memory,
    # at most 30 s and at least 10 (n + 1) samples
    est = OnlinePhysical(dt_s=DT, stiffness=stiffness, scheme=scheme, forgetting=forgetting)
    n = 5 if stiffness else 4
    assert est.names == ("mass", "damping", "coulomb") + (("stiffness",) if stiffness else ()) + ("offset",)
    mem = n / (1 - forgetting) if memory is None else memory
    assert est.monitor.window_samples == pytest.approx(max(min(mem, 30.0 / DT), 10.0 * (n + 1)))
    assert est.forgetting == forgetting
    given = OnlinePhysical(dt_s=DT, stiffness=stiffness, excitation_window_s=2.5)
    assert given.monitor.window_samples == pytest.approx(2500.0)
    assert OnlinePhysical(dt_s=DT, scheme=scheme).forgetting == 0.9999


def test_iv_memory_is_the_rls_memory():
    est = OnlinePhysical(dt_s=DT, estimator="iv", forgetting=0.999)
    assert est.memory_samples == pytest.approx(5 / (1 - 0.999))
    est = OnlinePhysical(dt_s=DT, estimator="iv", forgetting=0.999, scheme="exponential")
    assert est.memory_samples == pytest.approx(1 / (1 - 0.999))
    assert OnlinePhysical(dt_s=DT, estimator="iv", forgetting=0.9).memory_samples == pytest.approx(60.0)  # 10 (n + 1)


@pytest.mark.parametrize("kw, match", [
    (dict(scheme="kalman", process_noise=1e-6, forgetting=0.99), "forgetting does not apply"),
    (dict(scheme="none", forgetting=0.99), "forgetting does not apply"),
    (dict(forgetting=True), "forgetting"),
    (dict(forgetting=0.0), "forgetting"),
    (dict(scheme="fast"), "scheme"),
    (dict(velocity_deadband=-1.0), "velocity_deadband"),
    (dict(cutoff_hz="50"), "cutoff_hz"),
    (dict(dt_s=0.0), "dt_s"),
    (dict(input_delay_s=math.inf), "input_delay_s"),
    (dict(prior_std=[1.0, 1.0, 1.0, 1.0, math.nan]), "prior_std"),
])
def test_bad_options_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        OnlinePhysical(**{"dt_s": DT, **kw})


def test_kalman_and_none_schemes_run_without_forgetting():
    for est in (OnlinePhysical(dt_s=DT, scheme="kalman", process_noise=1e-8), OnlinePhysical(dt_s=DT, scheme="none")):
        assert est.forgetting is None
        assert est.monitor.window_samples == pytest.approx(30.0 / DT)  # an infinite memory: the 30 s cap


def spring_mass_data(n=6000, delay=0, seed=0, k=40.0):
    """A rigid mass on a spring with viscous and Coulomb friction: the force written from the model,
    f[k − d] = M q'' + Fv q' + Fc sign(q') + K q + off, for a smooth multi-frequency q (analytic derivatives)."""
    m, fv, fc, off = 2.0, 3.0, 0.5, -0.2
    t = np.arange(n) * DT
    w = 2 * np.pi * np.array([0.7, 1.9, 4.3])
    a = np.array([0.05, 0.02, 0.01])
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 3)
    q = np.sum(a * np.sin(np.outer(t, w) + ph), axis=1)
    v = np.sum(a * w * np.cos(np.outer(t, w) + ph), axis=1)
    acc = -np.sum(a * w**2 * np.sin(np.outer(t, w) + ph), axis=1)
    f = m * acc + fv * v + fc * np.sign(v) + k * q + off
    force = np.r_[f[delay:], np.zeros(delay)]  # force[k] acts at k + d
    return force, q, dict(mass=m, damping=fv, coulomb=fc, stiffness=k, offset=off)


@pytest.mark.parametrize("delay", [0, 5])
def test_noise_free_spring_mass_is_recovered_with_its_delay(delay):
    # the force is exact in continuous time; the filtered regression holds to the discretisation (the
    # velocity's sign from a central difference one sample late): a few per cent
    force, q, truth = spring_mass_data(delay=delay)
    est = OnlinePhysical(dt_s=DT, input_delay_s=delay * DT, prior_std=100.0, cutoff_hz=20.0)
    for f, x in zip(force.tolist(), q.tolist()):
        est.update(f, x)
    e = est.estimate()
    for name in ("mass", "damping", "stiffness"):
        assert getattr(e, name) == pytest.approx(truth[name], rel=0.05), name
    assert e.coulomb == pytest.approx(truth["coulomb"], rel=0.2)
    assert e.offset == pytest.approx(truth["offset"], abs=0.05)
    assert e.n_updates > 0 and e.excited


def test_estimate_values_and_the_missing_stiffness():
    e = PhysicalEstimate(mass=1.0, damping=2.0, coulomb=3.0, stiffness=4.0, offset=5.0, excited=True,
                         excitation_level=0.1, n_updates=7)
    assert e.values() == {"mass": 1.0, "damping": 2.0, "coulomb": 3.0, "stiffness": 4.0, "offset": 5.0}
    assert list(e.values(stiffness=False)) == ["mass", "damping", "coulomb", "offset"]
    force, q, _ = spring_mass_data(n=1500)
    est = OnlinePhysical(dt_s=DT, stiffness=False)
    for f, x in zip(force.tolist(), q.tolist()):
        est.update(f, x)
    assert math.isnan(est.estimate().stiffness)


def test_restart_puts_the_covariance_back_to_the_prior_and_keeps_theta():
    force, q, _ = spring_mass_data(n=3000)
    est = OnlinePhysical(dt_s=DT, prior_std=7.0)
    for f, x in zip(force.tolist(), q.tolist()):
        est.update(f, x)
    theta = est._rls.theta.copy()
    est.restart()
    np.testing.assert_array_equal(est._rls.theta, theta)
    np.testing.assert_allclose(est._rls.covariance, 49.0 * np.eye(5), rtol=1e-12)
    given = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    est.restart(given)
    np.testing.assert_allclose(est._rls.covariance, given, rtol=1e-12)
    iv = OnlinePhysical(dt_s=DT, estimator="iv")
    with pytest.raises(ValueError, match="covariance does not apply"):
        iv.restart(np.eye(5))


@pytest.mark.parametrize("force, v_next", [(0.3, 0.0), (-0.45, 0.0), (0.8, 0.3), (-0.8, -0.3), (0.5, 0.0)])
def test_auxiliary_model_sticks_inside_the_coulomb_force(force, v_next):
    # the iv's auxiliary model M v' + Fv v + Fc sign(v) + K q + off = f, implicit Euler with set-valued
    # friction: from rest it stays at rest while |f − K q − off| <= Fc, else it moves off with
    # v = h (f − sign·Fc)/M (M = 1, Fc = 0.5, h = 1 ms; before the warm-up, so no fold moves the model)
    est = OnlinePhysical(dt_s=DT, estimator="iv")
    est._aux = (1.0, 0.0, 0.5, 0.0, 0.0)
    est._vs = est._qs = 0.0
    est.update(force, 0.0)
    assert est._vs == pytest.approx(v_next * DT, abs=1e-15)
    assert est._qs == pytest.approx(v_next * DT * DT, abs=1e-18)


def test_auxiliary_model_of_a_moving_spring_mass_is_implicit_euler():
    # moving (|v_free| > the friction impulse): v⁺ = (M v + h (f − K q − off − Fc sign))/(M + h Fv), q⁺ = q + h v⁺
    est = OnlinePhysical(dt_s=DT, estimator="iv")
    m, fv, fc, k, off = 2.0, 30.0, 0.1, 400.0, 0.2
    est._aux = (m, fv, fc, k, off)
    est._vs, est._qs = 0.5, 0.01
    est._qs1 = est._qs2 = 0.01
    est.update(1.0, 0.0)
    v = (m * 0.5 + DT * (1.0 - k * 0.01 - off - fc)) / (m + DT * fv)
    assert est._vs == pytest.approx(v, rel=1e-12)
    assert est._qs == pytest.approx(0.01 + DT * v, rel=1e-12)


@pytest.mark.parametrize("coulomb_from", ["model", "measured"])
def test_iv_recovers_the_noise_free_spring_mass_whatever_the_coulomb_column(coulomb_from):
    # noise-free data: both Coulomb columns are consistent (the measured sign is exact here)
    force, q, truth = spring_mass_data(n=12000)
    est = OnlinePhysical(dt_s=DT, prior_std=100.0, cutoff_hz=20.0, estimator="iv", coulomb_from=coulomb_from)
    for f, x in zip(force.tolist(), q.tolist()):
        est.update(f, x)
    e = est.estimate()
    assert e.n_updates > 0
    for name in ("mass", "damping", "stiffness"):
        assert getattr(e, name) == pytest.approx(truth[name], rel=0.05), name
    assert e.coulomb == pytest.approx(truth["coulomb"], rel=0.3)


def test_the_estimate_reports_the_monitor():
    force, q, _ = spring_mass_data(n=3000)
    est = OnlinePhysical(dt_s=DT)
    for f, x in zip(force.tolist(), q.tolist()):
        est.update(f, x)
    e = est.estimate()
    assert e.excited == est.monitor.excited and e.excitation_level == est.monitor.level
    assert e.n_updates == est.n_updates == est._rls.n_updates
    assert SVF_ORDER == 4


def test_iv_with_a_stiffness_term_on_a_free_mass_still_learns():
    # K = 0 in truth: the monitor judges K at its floor (the size that explains 1 % of the force's
    # variation), not at |K̂| ≈ 0, so the estimator is not frozen for a parameter that is known to be ~0
    force, q, truth = spring_mass_data(n=12000, k=0.0)
    est = OnlinePhysical(dt_s=DT, prior_std=100.0, cutoff_hz=20.0, estimator="iv")
    for f, x in zip(force.tolist(), q.tolist()):
        est.update(f, x)
    e = est.estimate()
    assert e.n_updates > 0.5 * q.size
    assert e.mass == pytest.approx(truth["mass"], rel=0.05) and e.damping == pytest.approx(truth["damping"], rel=0.05)
    assert abs(e.stiffness) < 0.5
