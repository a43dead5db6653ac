"""The excitation monitors against the weighted least squares written out (issue 16's mutation tests).

Reference for every level below: the exponentially weighted least squares of y on φ,
solved by ``numpy.linalg.lstsq`` on √w-scaled rows (w_i = ρ^(k−i)), its residual variance
σ² = RSS / (Σw − n), the covariance σ²·T (ΦᵀWΦ)⁻¹Tᵀ of ψ = Tθ, each combination divided by
its scale |Sθ|, and the level √λ_max of that (module docstring of workbench/online/monitor.py).
"""

import math

import numpy as np
import pytest

from workbench.online.monitor import ExcitationMonitor, InformationMonitor, WindowedInformation


def wls(phi, y, window):
    """θ, σ², (ΦᵀWΦ)⁻¹ and Σw of the exponentially weighted least squares (newest sample weight 1)."""
    k, n = phi.shape
    w = (1 - 1 / window) ** (k - 1 - np.arange(k))
    sw = np.sqrt(w)
    theta, *_ = np.linalg.lstsq(phi * sw[:, None], y * sw, rcond=None)
    rss = float(np.sum(w * (y - phi @ theta) ** 2))
    inv = np.linalg.inv((phi * w[:, None]).T @ phi)
    return theta, rss / (w.sum() - n), inv, float(w.sum())


def level_of(cov_rel):
    return math.sqrt(max(np.linalg.eigvalsh(cov_rel)[-1], 0.0))


def data(k=600, n=3, seed=0, theta=(2.0, -1.0, 0.5), sigma=0.3):
    rng = np.random.default_rng(seed)
    phi = rng.standard_normal((k, n)) * np.array([1.0, 3.0, 0.2])[:n]
    y = phi @ np.asarray(theta)[:n] + sigma * rng.standard_normal(k)
    return phi, y


def fed(monitor, phi, y):
    for i in range(y.size):
        monitor.update(phi[i], y[i])
    return monitor


@pytest.mark.parametrize("window", [80.0, 300.0])
def test_level_equals_the_weighted_least_squares_formula(window):
    phi, y = data()
    m = fed(ExcitationMonitor(3, window_samples=window, check_every=10**6, threshold=1.0), phi, y)
    level = m.evaluate()  # one evaluation: the noise floor is the window's own σ²
    theta, s2, inv, wsum = wls(phi, y, window)
    cov_rel = s2 * inv / np.outer(np.abs(theta), np.abs(theta))
    assert level == pytest.approx(level_of(cov_rel), rel=1e-7)
    np.testing.assert_allclose(m.relative_std, np.sqrt(np.diag(cov_rel)), rtol=1e-7)
    np.testing.assert_allclose(m.window_theta, theta, rtol=1e-9)
    assert m.noise_variance == pytest.approx(s2, rel=1e-9)


def test_combinations_are_judged_against_their_scale_combinations():
    # ψ = θ0 − θ1 relative to |θ0 + θ1|, and θ2 relative to itself
    phi, y = data(theta=(2.0, 1.5, 0.5))
    t = np.array([[1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    s = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    m = fed(ExcitationMonitor(3, window_samples=200.0, check_every=10**6, combinations=t, scale_combinations=s),
            phi, y)
    level = m.evaluate()
    theta, s2, inv, _ = wls(phi, y, 200.0)
    scale = np.abs(s @ theta)
    cov_rel = s2 * (t @ inv @ t.T) / np.outer(scale, scale)
    assert level == pytest.approx(level_of(cov_rel), rel=1e-7)
    np.testing.assert_allclose(m.relative_std, np.sqrt(np.diag(cov_rel)), rtol=1e-7)


def test_reference_theta_sets_the_scale():
    phi, y = data()
    ref = np.array([4.0, -2.0, 1.0])
    m = fed(ExcitationMonitor(3, window_samples=200.0, check_every=10**6, reference_theta=lambda: ref), phi, y)
    level = m.evaluate()
    _, s2, inv, _ = wls(phi, y, 200.0)
    assert level == pytest.approx(level_of(s2 * inv / np.outer(np.abs(ref), np.abs(ref))), rel=1e-7)


def test_a_parameter_near_zero_is_judged_at_the_floor():
    # θ1 = 0: its scale is floor_fraction·rms(y)/rms(φ1) (the size that would explain that share of y)
    phi, y = data(theta=(2.0, 0.0, 0.5))
    frac = 0.05
    m = fed(ExcitationMonitor(3, window_samples=200.0, check_every=10**6, floor_fraction=frac), phi, y)
    m.evaluate()
    theta, s2, inv, wsum = wls(phi, y, 200.0)
    w = (1 - 1 / 200.0) ** (y.size - 1 - np.arange(y.size))
    rms_y = math.sqrt(np.sum(w * y**2) / wsum)
    rms_phi = np.sqrt(np.sum(w[:, None] * phi**2, axis=0) / wsum)
    scale = np.maximum(np.abs(theta), frac * rms_y / rms_phi)
    assert scale[1] > abs(theta[1])  # the floor binds for θ1 only
    assert scale[0] == abs(theta[0]) and scale[2] == abs(theta[2])
    np.testing.assert_allclose(m.relative_std, np.sqrt(np.diag(s2 * inv) / scale**2), rtol=1e-7)


def test_excited_is_level_at_or_below_the_threshold():
    phi, y = data()
    probe = fed(ExcitationMonitor(3, window_samples=200.0, check_every=10**6), phi, y)
    level = probe.evaluate()
    for threshold, excited in ((level * 1.001, True), (level * 0.999, False)):
        m = fed(ExcitationMonitor(3, window_samples=200.0, check_every=10**6, threshold=threshold), phi, y)
        m.evaluate()
        assert m.excited is excited


def test_the_decision_is_taken_every_check_every_samples_and_held_between():
    phi, y = data(k=100)
    m = ExcitationMonitor(3, window_samples=50.0, check_every=20, threshold=10.0)
    levels = [m.level]
    for i in range(100):
        m.update(phi[i], y[i])
        levels.append(m.level)
    changes = [i for i in range(1, 101) if levels[i] != levels[i - 1]]
    assert changes == [20, 40, 60, 80, 100]
    assert m.excited  # level ≤ 10 on this well-excited window


def test_noise_floor_follows_a_fall_at_once_and_a_rise_geometrically():
    # σ²_w falling: the floor takes it; rising by a factor r: the floor moves by r^g, g = check/(factor·window)
    phi, y = data(k=400, sigma=0.3)
    window, check, factor = 100.0, 10, 4.0
    # explicit combinations: no floor on the scales (ryy is changed below)
    m = ExcitationMonitor(3, window_samples=window, check_every=check, noise_window_factor=factor,
                          combinations=np.eye(3))
    info = WindowedInformation(1, 3, window_samples=window)
    for i in range(400):
        info.update(phi[i], y[i])
    r1, wt = info.matrix[0].copy(), info.weight
    m.assess(r1, wt)
    s1 = m.noise_variance
    r2 = r1.copy()
    r2[3, 3] += 50.0 * r1[3, 3]  # ryy up: a larger residual, the same regressors
    level2 = m.assess(r2, wt)
    theta, *_ = np.linalg.lstsq(r1[:3, :3], r1[:3, 3], rcond=None)
    s2w = (r2[3, 3] - r2[:3, 3] @ theta) / (wt - 3)
    g = check / (factor * window)
    assert m.noise_variance == pytest.approx(s1 * (s2w / s1) ** g, rel=1e-9)
    # the level uses the smaller of the two: the floor
    inv = np.linalg.inv(r1[:3, :3])
    assert level2 == pytest.approx(level_of(m.noise_variance * inv / np.outer(theta, theta)), rel=1e-6)
    m.assess(r1, wt)  # back down: at once
    assert m.noise_variance == pytest.approx(s1, rel=1e-9)


def test_noise_free_data_keep_a_relative_floor():
    # σ² = max(RSS/(W − n), 1e-24·ryy/W): exact data give a tiny but finite level
    phi, _ = data(k=300)
    y = phi @ np.array([2.0, -1.0, 0.5])
    m = fed(ExcitationMonitor(3, window_samples=100.0, check_every=10**6), phi, y)
    level = m.evaluate()
    _, _, inv, wsum = wls(phi, y, 100.0)
    w = (1 - 1 / 100.0) ** (299 - np.arange(300))
    s2 = 1e-24 * np.sum(w * y**2) / wsum
    assert 0 < level
    assert level == pytest.approx(level_of(s2 * inv / np.outer([2.0, 1.0, 0.5], [2.0, 1.0, 0.5])), rel=1e-3)


@pytest.mark.parametrize("case", ["few", "zero_y", "zero_column", "collinear"])
def test_windows_that_cannot_determine_the_parameters_are_infinite(case):
    phi, y = data(k=300)
    k = 300
    if case == "few":
        k = 4  # weight ≤ n + 1
    elif case == "zero_y":
        y = 0 * y
    elif case == "zero_column":
        phi[:, 1] = 0.0
    else:
        phi[:, 2] = 2.0 * phi[:, 0]
    m = fed(ExcitationMonitor(3, window_samples=100.0, check_every=10**6, threshold=1e9), phi[:k], y[:k])
    assert m.evaluate() == math.inf
    assert not m.excited and np.all(m.relative_std == math.inf)


def test_a_window_of_n_plus_one_and_a_half_samples_is_assessed():
    # the guard is weight <= n + 1: just above it the window's fit is made
    phi, y = data(k=300)
    m = ExcitationMonitor(3, window_samples=100.0, check_every=10**6)
    info = WindowedInformation(1, 3, window_samples=100.0)
    for i in range(300):
        info.update(phi[i], y[i])
    level = m.assess(info.matrix[0], 4.5)
    assert math.isfinite(level)
    assert m.assess(info.matrix[0], 4.0) == math.inf
    # σ² = RSS/(W − n): W − n = 1.5 here, 2 at W = 5 (the floor's W cancels in the relative error)
    at5 = ExcitationMonitor(3, window_samples=100.0, check_every=10**6).assess(info.matrix[0], 5.0)
    assert level / at5 == pytest.approx(math.sqrt(2.0 / 1.5), rel=1e-9)


def test_a_zero_reference_parameter_is_not_excited():
    # explicit combinations (no floor): a combination whose reference size is 0 cannot be judged relative to it
    phi, y = data()
    m = fed(ExcitationMonitor(3, window_samples=100.0, check_every=10**6, combinations=np.eye(3), threshold=1e9,
                              reference_theta=lambda: np.array([1.0, 0.0, 1.0])), phi, y)
    assert m.evaluate() == math.inf and not m.excited


def test_before_any_evaluation_nothing_is_known():
    m = ExcitationMonitor(3, window_samples=100.0)
    assert m.level == math.inf and m.excited is False and np.isnan(m.noise_variance)
    assert np.all(np.isnan(m.window_theta)) and np.all(m.relative_std == math.inf)
    i = InformationMonitor(combinations=np.eye(2), scale_combinations=np.eye(2), reference_theta=[1.0, 1.0],
                           threshold=0.1, check_every=10, window_samples=100.0)
    assert i.level == math.inf and i.excited is False and np.isnan(i.noise_variance)


def test_row_and_push_are_update_in_two_steps_and_folded_is_the_last_fold():
    rng = np.random.default_rng(4)
    phi, y = rng.standard_normal((45, 2, 3)), rng.standard_normal((45, 2))
    a = WindowedInformation(2, 3, window_samples=30.0, block=7)
    b = WindowedInformation(2, 3, window_samples=30.0, block=7)
    for i in range(45):
        a.update(phi[i], y[i])
        row = b.row()
        row[:, :-1], row[:, -1] = phi[i], y[i]
        b.push()
    r_last, w_last = b.folded()  # 45 = 6·7 + 3: the last 3 samples are still pending
    rho = 1 - 1 / 30.0
    assert w_last == pytest.approx(sum(rho**j for j in range(42)), rel=1e-12)
    np.testing.assert_allclose(b.matrix, a.matrix, rtol=1e-13)
    assert b.weight == pytest.approx(sum(rho**j for j in range(45)), rel=1e-12)


def test_information_monitor_level_is_the_scaled_covariance():
    rng = np.random.default_rng(5)
    a = rng.standard_normal((4, 4))
    cov = a @ a.T * 1e-4
    theta = np.array([1.0, -2.0, 0.5, 3.0])
    t = np.eye(4)[[0, 1, 3]]
    m = InformationMonitor(combinations=t, scale_combinations=t, reference_theta=theta, threshold=0.05,
                           check_every=10, window_samples=1000.0, noise_window_factor=5.0)
    level = m.assess(cov, 0.2, spans=True)
    scale = np.abs(t @ theta)
    cov_rel = t @ cov @ t.T / np.outer(scale, scale)
    assert level == pytest.approx(level_of(cov_rel), rel=1e-12)
    np.testing.assert_allclose(m.relative_std, np.sqrt(np.diag(cov_rel)), rtol=1e-12)
    assert m.excited == (level <= 0.05)
    # a residual 8 times larger: the floor rises by 8^g (g = 10/(5·1000)), the covariance is scaled by floor/residual
    level = m.assess(cov, 1.6, spans=True)
    floor = 0.2 * 8.0 ** (10 / 5000)
    assert m.noise_variance == pytest.approx(floor, rel=1e-12)
    assert level == pytest.approx(math.sqrt(floor / 1.6) * level_of(cov_rel), rel=1e-12)
    m.assess(cov, 0.1, spans=True)
    assert m.noise_variance == 0.1


@pytest.mark.parametrize("spans, rms, cov_scale", [(False, 0.2, 1.0), (True, 0.0, 1.0), (True, math.nan, 1.0),
                                                   (True, 0.2, math.nan)])
def test_information_monitor_refuses_what_does_not_determine_theta(spans, rms, cov_scale):
    m = InformationMonitor(combinations=np.eye(2), scale_combinations=np.eye(2), reference_theta=[1.0, 1.0],
                           threshold=1e9, check_every=10, window_samples=100.0)
    assert m.assess(np.eye(2) * cov_scale, rms, spans=spans) == math.inf
    assert not m.excited and np.all(m.relative_std == math.inf)


def test_information_monitor_threshold_is_inclusive():
    m = InformationMonitor(combinations=np.eye(1), scale_combinations=np.eye(1), reference_theta=[2.0],
                           threshold=0.25, check_every=10, window_samples=100.0)
    assert m.assess(np.array([[0.25]]), 1.0, spans=True) == pytest.approx(0.25)  # √0.25 / 2
    assert m.excited


def test_noise_floor_gain_is_at_most_one():
    # g = check_every/(factor·window) capped at 1: a rise is then followed at once, never overshot
    phi, y = data(k=400)
    m = ExcitationMonitor(3, window_samples=100.0, check_every=5000, noise_window_factor=1.0, combinations=np.eye(3))
    info = WindowedInformation(1, 3, window_samples=100.0)
    for i in range(400):
        info.update(phi[i], y[i])
    r1, wt = info.matrix[0].copy(), info.weight
    m.assess(r1, wt)
    r2 = r1.copy()
    r2[3, 3] *= 20.0
    m.assess(r2, wt)
    theta = np.linalg.solve(r1[:3, :3], r1[:3, 3])
    assert m.noise_variance == pytest.approx((r2[3, 3] - r2[:3, 3] @ theta) / (wt - 3), rel=1e-9)


def test_options_accepted_at_their_limits():
    m = ExcitationMonitor(1, window_samples=2.5, noise_window_factor=1.0, check_every=1)  # n = 1, window > n + 1
    rng = np.random.default_rng(6)
    x = rng.standard_normal(50)
    for i in range(50):
        m.update([x[i]], 3.0 * x[i] + 0.01 * rng.standard_normal())
    assert math.isfinite(m.level)
    ExcitationMonitor(np.int64(2), window_samples=10.0)


@pytest.mark.parametrize("kw, match", [
    (dict(n_params=True), "n_params"), (dict(n_params=0), "n_params"), (dict(n_params=2.0), "n_params"),
    (dict(window_samples=math.inf), "window_samples"), (dict(window_samples="100"), "window_samples"),
    (dict(threshold=-1.0), "threshold"), (dict(check_every=True), "check_every"), (dict(check_every=2.0), "check_every"),
    (dict(floor_fraction=0.0), "floor_fraction"), (dict(floor_fraction="0.1"), "floor_fraction"),
    (dict(noise_window_factor=0.5), "noise_window_factor"), (dict(noise_window_factor="10"), "noise_window_factor"),
    (dict(combinations=[[1.0, 0.0, math.nan]]), "combinations"), (dict(combinations=np.ones(3)), "combinations"),
    (dict(scale_combinations=np.ones((2, 3))), "scale_combinations"),
    (dict(scale_combinations=[[1.0, 0.0, math.inf], [0, 1, 0], [0, 0, 1]]), "scale_combinations"),
])
def test_bad_options_are_refused_with_their_name(kw, match):
    args = dict(n_params=3, window_samples=100.0)
    args.update(kw)
    n = args.pop("n_params")
    with pytest.raises(ValueError, match=match):
        ExcitationMonitor(n, **args)


def test_information_monitor_needs_a_positive_threshold():
    with pytest.raises(ValueError, match="threshold"):
        InformationMonitor(combinations=np.eye(1), scale_combinations=np.eye(1), reference_theta=[1.0], threshold=0.0,
                           check_every=1, window_samples=10.0)
