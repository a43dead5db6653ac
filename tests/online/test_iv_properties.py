"""BlockIv against batch formulas computed from the raw samples (issue 16).

References, per set, over blocks j = 1..J of the record, age a_j = J − j, block decay
d = λ^block (λ = 1 − 1/memory):

* θ = (Σ_j d^a_j Σ_{i∈j} ζφᵀ + Π)⁻¹ (Σ_j d^a_j Σ_{i∈j} ζ t + Π θ₀)  (weighted IV; LS when ζ = φ)
* score per block g_j = Σ_{i∈j} ζ (t − φᵀθ) at the *final* θ; estimator's
  S = Σ_j d^(2 a_j) (g_j g_jᵀ + g_j g_{j−1}ᵀ + g_{j−1} g_jᵀ), the window's with d^a_j;
  covariance A⁻¹ S A⁻ᵀ, A = Σ_j d^a_j Σ ζφᵀ + Π.
"""

import numpy as np
import pytest

from workbench.online.iv import BlockIv

BLOCK, MEMORY = 10, 200.0
TRUE = np.array([0.8, -0.5])


def record(n, seed, noise=0.3):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    x1 = np.sin(2 * np.pi * t / 37) + 0.5 * np.sin(2 * np.pi * t / 11)
    x2 = rng.standard_normal(n)
    x1n = x1 + noise * rng.standard_normal(n)
    target = TRUE[0] * x1 + TRUE[1] * x2 + 0.1 * rng.standard_normal(n)
    return np.stack([x1, x1n, x2, target], axis=1)  # z = [ζ-only, φ-only, shared, t]


def feed(iv, z_sets, *, update=True):
    n = z_sets.shape[1]
    for k in range(n):
        iv.row()[:] = z_sets[:, k]
        if iv.push():
            iv.fold(update=update(k) if callable(update) else update)


def make(phi_index, zeta_index, *, prior=None, theta0=(0.0, 0.0), sets=2, **kw):
    prior = np.diag([1e-3, 2e-3]) if prior is None else prior
    return BlockIv(sets, phi_index=phi_index, zeta_index=zeta_index, width=4, memory_samples=MEMORY,
                   prior_information=prior, theta0=theta0, block=BLOCK, **kw)


def batch(z, phi_index, zeta_index, prior, theta0, *, weights_power=2, gated=None):
    lam = 1 - 1 / MEMORY
    d = lam**BLOCK
    nb = len(z) // BLOCK
    blocks = [z[j * BLOCK:(j + 1) * BLOCK] for j in range(nb)]
    use = [True] * nb if gated is None else gated
    ages = np.array([sum(use[j + 1:]) for j in range(nb)])  # the estimator decays only when it folds
    a = prior.copy()
    rhs = prior @ theta0
    for j, blk in enumerate(blocks):
        if use[j]:
            zeta, phi, t = blk[:, zeta_index], blk[:, phi_index], blk[:, -1]
            a += d ** ages[j] * zeta.T @ phi
            rhs += d ** ages[j] * zeta.T @ t
    theta = np.linalg.solve(a, rhs)
    s = np.zeros((2, 2))
    prev = None
    for j, blk in enumerate(blocks):
        if not use[j]:
            continue
        g = blk[:, zeta_index].T @ (blk[:, -1] - blk[:, phi_index] @ theta)
        w = d ** (weights_power * ages[j])
        s += w * np.outer(g, g)
        if prev is not None:
            s += w * (np.outer(g, prev) + np.outer(prev, g))
        prev = g
    ai = np.linalg.inv(a)
    return theta, ai @ s @ ai.T


@pytest.mark.parametrize("scale", [1.0, 1e-3])
@pytest.mark.parametrize("kind", ["iv", "ls"])
def test_estimate_and_sandwich_covariance_equal_the_batch_formulas(kind, scale):
    # (scale 1e-3: moments and score far below 1, so no clipping at 1 can hide)
    z = scale * record(600, seed=1)
    z2 = np.stack([z, 2.0 * z], axis=0)  # set 1: the same record scaled (θ equal, S and A scaled)
    phi_i, zeta_i = ([1, 2], [0, 2]) if kind == "iv" else ([1, 2], [1, 2])
    prior, theta0 = np.diag([1e-3, 2e-3]), np.array([0.3, 0.1])
    iv = make(phi_i, zeta_i, prior=prior, theta0=theta0)
    feed(iv, z2)
    for s in range(2):
        th, cov = batch(z2[s], phi_i, zeta_i, prior, theta0)
        np.testing.assert_allclose(iv.theta[s], th, rtol=1e-9)
        np.testing.assert_allclose(iv.covariance(s), cov, rtol=1e-8, atol=1e-14)
        # the always-updated window: the same estimate here (never gated), its score weighted once
        th_w, cov_w = batch(z2[s], phi_i, zeta_i, prior, theta0, weights_power=1)
        np.testing.assert_allclose(iv.window_theta[s], th_w, rtol=1e-9)
        np.testing.assert_allclose(iv.covariance(s, window=True), cov_w, rtol=1e-8, atol=1e-14)
    assert iv.n_updates == 600


def test_iv_is_consistent_where_ls_is_biased():
    # the noisy regressor biases LS towards zero (attenuation: θ₁·var x₁/(var x₁ + σ²)); IV is not
    z = record(6000, seed=2, noise=0.6)[None]
    # a memory far longer than the record: the batch (unweighted) estimators
    iv_l = BlockIv(1, phi_index=[1, 2], zeta_index=[0, 2], width=4, memory_samples=1e7, prior_information=np.eye(2) * 1e-6,
                   theta0=[0.0, 0.0], block=BLOCK)
    ls_l = BlockIv(1, phi_index=[1, 2], zeta_index=[1, 2], width=4, memory_samples=1e7, prior_information=np.eye(2) * 1e-6,
                   theta0=[0.0, 0.0], block=BLOCK)
    feed(iv_l, z)
    feed(ls_l, z)
    var_x1 = np.var(z[0, :, 0])
    attenuation = var_x1 / (var_x1 + 0.36)
    assert iv_l.theta[0, 0] == pytest.approx(TRUE[0], abs=0.03)
    assert ls_l.theta[0, 0] == pytest.approx(TRUE[0] * attenuation, abs=0.03)


def test_frozen_blocks_leave_the_estimator_and_move_the_window():
    # update=False: the estimator's moments, weight, score and θ stay; the window folds on
    z = record(400, seed=3)[None]
    gated = [j % 3 != 1 for j in range(40)]
    iv = make([1, 2], [0, 2], sets=1)
    feed(iv, z, update=lambda k: gated[k // BLOCK])
    prior, theta0 = np.diag([1e-3, 2e-3]), np.zeros(2)
    th, cov = batch(z[0], [1, 2], [0, 2], prior, theta0, gated=gated)
    np.testing.assert_allclose(iv.theta[0], th, rtol=1e-9)
    assert iv.n_updates == BLOCK * sum(gated)
    lam_b = (1 - 1 / MEMORY) ** BLOCK
    expected_weight = sum(BLOCK * lam_b ** sum(gated[j + 1:]) for j in range(40) if gated[j])
    assert iv.weight == pytest.approx(expected_weight, rel=1e-12)
    assert iv.window_weight == pytest.approx(sum(BLOCK * lam_b ** (39 - j) for j in range(40)), rel=1e-12)
    th_w, _ = batch(z[0], [1, 2], [0, 2], prior, theta0)
    np.testing.assert_allclose(iv.window_theta[0], th_w, rtol=1e-9)


def test_partial_block_decays_by_its_own_length():
    # a fold after k < block samples decays by λ^k (the weights stay per sample), in every window
    z = record(35, seed=4)[None]
    iv = make([1, 2], [1, 2], sets=1, extra_windows=(50.0,))
    for k in range(35):
        iv.row()[:] = z[:, k]
        if iv.push():
            iv.fold(update=True)
    iv.fold(update=True)  # 5 samples
    lam = 1 - 1 / MEMORY
    assert iv.weight == pytest.approx(10 * lam**25 + 10 * lam**15 + 10 * lam**5 + 5, rel=1e-12)
    assert iv.window_weight == pytest.approx(iv.weight, rel=1e-12)
    le = 1 - 1 / 50.0
    assert iv.extra_weight[0] == pytest.approx(10 * le**25 + 10 * le**15 + 10 * le**5 + 5, rel=1e-12)


def test_restart_weighs_the_past_and_the_window_is_left_alone():
    z = record(200, seed=5)[None]
    iv = make([1, 2], [0, 2], sets=1)
    feed(iv, z)
    m, w, s, win = iv.moments.copy(), iv.weight, iv.score_moments.copy(), iv.window.copy()
    iv.restart(0.1)
    np.testing.assert_allclose(iv.moments, 0.1 * m, rtol=1e-15)
    assert iv.weight == pytest.approx(0.1 * w, rel=1e-15)
    np.testing.assert_allclose(iv.score_moments, 0.01 * s, rtol=1e-15)
    np.testing.assert_array_equal(iv.window, win)


def test_residuals_and_extra_windows_from_the_moments_equal_direct_sums():
    z = 0.01 * record(300, seed=6)  # residual sums far below 1
    z2 = np.stack([z, z[::-1]], axis=0)
    iv = make([1, 2], [0, 2], extra_windows=(50.0,))
    feed(iv, z2)
    lam_b = (1 - 1 / MEMORY) ** BLOCK
    lam_e = (1 - 1 / 50.0) ** BLOCK
    w_blk = lam_b ** (29 - np.arange(30))
    w_sample = np.repeat(w_blk, BLOCK)
    for s in range(2):
        res = z2[s, :, -1] - z2[s][:, [1, 2]] @ iv.window_theta[s]
        rss = np.sum(w_sample * res**2)
        assert iv.window_residuals()[s] == pytest.approx(rss, rel=1e-9)
        assert iv.residual_mean_square(s) == pytest.approx(rss / np.sum(w_sample), rel=1e-9)
        res_e = z2[s, :, -1] - z2[s][:, [1, 2]] @ iv.theta[s]
        assert iv.residual_mean_square(s, window=False) == pytest.approx(np.sum(w_sample * res_e**2) / iv.weight,
                                                                          rel=1e-9)
        extra = sum(lam_e ** (29 - j) * z2[s, j * BLOCK:(j + 1) * BLOCK].T @ z2[s, j * BLOCK:(j + 1) * BLOCK]
                    for j in range(30))
        np.testing.assert_allclose(iv.extra[0][s], extra, rtol=1e-12)
    assert iv.extra_weight[0] == pytest.approx(sum(BLOCK * lam_e ** (29 - j) for j in range(30)), rel=1e-12)


def test_empty_estimator_has_no_residual_and_rank_needs_every_instrument():
    iv = make([1, 2], [0, 2], sets=1)
    assert np.isnan(iv.residual_mean_square(0, window=False))
    assert not iv.instrument_rank_ok(0)  # nothing folded: zero instruments
    z = record(100, seed=7)[None]
    feed(iv, z)
    assert iv.instrument_rank_ok(0)
    flat = z.copy()
    flat[..., 2] = 3.0 * flat[..., 0]  # the shared column a multiple of the ζ-only one: rank 1
    iv2 = make([1, 2], [0, 2], sets=1)
    feed(iv2, flat)
    assert not iv2.instrument_rank_ok(0)


def test_residual_mean_square_reads_the_window_by_default():
    # with gated blocks the estimator and the window differ; the default is the window's
    z = record(200, seed=8)[None]
    iv = make([1, 2], [0, 2], sets=1)
    feed(iv, z, update=lambda k: k < 100)
    assert iv.residual_mean_square(0) == iv.residual_mean_square(0, window=True)
    assert iv.residual_mean_square(0) != iv.residual_mean_square(0, window=False)


def test_instrument_rank_is_judged_in_correlation_form():
    # instruments of very different scales (1e-4 and 1e4) are still full rank: the test is on the
    # correlation matrix, whose eigenvalues do not depend on the columns' units
    z = record(200, seed=9)
    z[:, 0] *= 1e-4
    z[:, 2] *= 1e4
    iv = make([1, 2], [0, 2], sets=1)
    feed(iv, z[None])
    assert iv.instrument_rank_ok(0)
    zz = iv.window[0][np.ix_([0, 2], [0, 2])]
    assert np.min(np.linalg.eigvalsh(zz)) < 1e-13 * np.max(np.linalg.eigvalsh(zz))  # raw form would fail
