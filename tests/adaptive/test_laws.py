"""Adaptation laws as one-sample updates: signs, normalisation, freezing, dead zone, leakage.

References: Åström & Wittenmark, *Adaptive Control*, 2nd ed., sec. 5.2-5.3 (MIT rule
θ' = −γ e φ, its normalised form θ' = −γ e φ/(α + φᵀφ), the Lyapunov rule θ' = −γ s φ);
Ioannou & Sun, *Robust Adaptive Control*, ch. 8 (projection, σ-modification, dead zone).
"""

import numpy as np
import pytest

from workbench.adaptive.laws import Robustness, integrate, lyapunov_rate, mit_rate

E = np.array([0.5, -2.0, 0.0])
PHI = np.array([[1.0, 2.0], [3.0, -1.0], [4.0, 4.0]])


def test_mit_rate_is_minus_gamma_e_phi():
    np.testing.assert_array_equal(mit_rate(E, PHI, gamma=3.0), -3.0 * E[:, None] * PHI)


def test_normalised_mit_divides_by_alpha_plus_phi_squared():
    expected = -3.0 * E[:, None] * PHI / (0.5 + np.array([5.0, 10.0, 32.0]))[:, None]
    np.testing.assert_allclose(mit_rate(E, PHI, gamma=3.0, normalised=True, alpha=0.5), expected, rtol=1e-15)


@pytest.mark.parametrize("gamma", [2.0, np.array([2.0, 0.5])])
def test_lyapunov_rate_is_minus_gamma_s_phi(gamma):
    np.testing.assert_allclose(lyapunov_rate(E, PHI, gamma=gamma), -np.asarray(gamma) * E[:, None] * PHI, rtol=1e-15)


def test_gradient_descent_lowers_the_squared_error_of_a_linear_model():
    # e = θᵀφ − y*, the MIT step −γ e φ is a gradient step on ½e²: it lowers e² for small γ·dt
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(50, 3))
    target = phi @ np.array([1.0, -2.0, 0.5])
    theta = np.zeros((50, 3))
    e0 = np.sum(theta * phi, axis=1) - target
    theta = integrate(theta, mit_rate(e0, phi, gamma=1.0), dt_s=0.05, error=e0, robustness=Robustness(),
                      theta0=np.zeros_like(theta))
    e1 = np.sum(theta * phi, axis=1) - target
    assert np.all(np.abs(e1) < np.abs(e0))  # a flipped sign would raise every one


def test_integrate_is_one_euler_step():
    theta = np.ones((3, 2))
    rate = np.array([[1.0, -1.0], [2.0, 0.0], [0.0, 3.0]])
    out = integrate(theta, rate, dt_s=0.1, error=E + 1.0, robustness=Robustness(), theta0=np.zeros_like(theta))
    np.testing.assert_allclose(out, theta + 0.1 * rate, rtol=1e-15)


def test_frozen_samples_do_not_adapt_and_the_others_do():
    theta = np.ones((3, 2))
    rate = np.full((3, 2), 5.0)
    frozen = np.array([True, False, True])
    out = integrate(theta, rate, dt_s=0.1, error=np.ones(3), robustness=Robustness(), theta0=theta, frozen=frozen)
    np.testing.assert_array_equal(out[frozen], theta[frozen])
    np.testing.assert_allclose(out[~frozen], 1.5)


def test_dead_zone_stops_adaptation_inside_and_only_inside():
    rob = Robustness(dead_zone=0.1)
    theta = np.zeros((4, 1))
    error = np.array([0.05, -0.099, 0.1, -0.3])  # |e| < 0.1 inside; at 0.1 the rule acts
    out = integrate(theta, np.ones((4, 1)), dt_s=1.0, error=error, robustness=rob, theta0=theta)
    np.testing.assert_array_equal(out[:, 0], [0.0, 0.0, 1.0, 1.0])


def test_sigma_leak_pulls_towards_theta0_at_rate_sigma():
    theta = np.array([[3.0], [-1.0]])
    theta0 = np.array([[1.0], [1.0]])
    out = integrate(theta, np.zeros((2, 1)), dt_s=0.01, error=np.ones(2), robustness=Robustness(sigma=2.0),
                    theta0=theta0)
    np.testing.assert_allclose(out, theta - 0.01 * 2.0 * (theta - theta0), rtol=1e-15)


def test_projection_clips_to_per_parameter_bounds():
    rob = Robustness(lower=np.array([0.0, -1.0]), upper=np.array([2.0, 1.0]))
    out = integrate(np.zeros((1, 2)), np.array([[30.0, -30.0]]), dt_s=1.0, error=np.ones(1), robustness=rob,
                    theta0=np.zeros((1, 2)))
    np.testing.assert_array_equal(out, [[2.0, -1.0]])


@pytest.mark.parametrize("kwargs", [dict(sigma=-1.0), dict(dead_zone=-0.1), dict(lower=1.0, upper=0.0)])
def test_bad_robustness_options_are_refused(kwargs):
    with pytest.raises(ValueError):
        Robustness(**kwargs)


def test_normalised_mit_default_alpha_is_one():
    # θ' = −γ e φ / (1 + φᵀφ) with the default α = 1
    np.testing.assert_allclose(mit_rate(E, PHI, gamma=1.0, normalised=True),
                               -E[:, None] * PHI / (1.0 + np.sum(PHI**2, axis=1))[:, None], rtol=1e-15)


def test_freezing_and_the_dead_zone_combine():
    # a sample adapts only when it is outside the dead zone AND not frozen
    rob = Robustness(dead_zone=0.1)
    error = np.array([0.05, 0.05, 0.5, 0.5])
    frozen = np.array([False, True, False, True])
    out = integrate(np.zeros((4, 1)), np.ones((4, 1)), dt_s=1.0, error=error, robustness=rob,
                    theta0=np.zeros((4, 1)), frozen=frozen)
    np.testing.assert_array_equal(out[:, 0], [0.0, 0.0, 1.0, 0.0])
