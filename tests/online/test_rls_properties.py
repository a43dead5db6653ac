"""RlsBank against a plain covariance-form reference, branch by branch (issue 16's survivors).

The reference below is the textbook covariance-form RLS (no square root, no folding of the
time update into Potter's step): time update P̃ by the scheme's rule from the module
docstring, then K = P̃φ/(φᵀP̃φ + σ²), θ += K e, P = P̃ − K φᵀP̃.
"""

import numpy as np
import pytest

from workbench.online.rls import KalmanRandomWalk, Rls, RlsBank

N = 3
THETA = np.array([0.7, -1.3, 2.0])


def reference(scheme, phis, ys, *, lam, s2, p0, theta0, max_trace=np.inf, floor=0.0, q=None):
    p, th = np.array(p0, dtype=float), np.array(theta0, dtype=float)
    for phi, y in zip(phis, ys):
        r = phi @ p @ phi
        if scheme == "exponential":
            pt = p / lam
        elif scheme == "bounded":
            pt = p / np.clip(np.trace(p) / max_trace, lam, 1.0)
        elif scheme == "directional":
            discount = r / s2 > floor and np.trace(p) < max_trace
            pt = p + (1 - lam) / lam * np.outer(p @ phi, p @ phi) / r if discount else p
        elif scheme == "kalman":
            pt = p + q
        else:
            pt = p
        k = pt @ phi / (phi @ pt @ phi + s2)
        th = th + k * (y - phi @ th)
        p = pt - np.outer(k, phi @ pt)
    return th, p


def data(n, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    x = scale * rng.standard_normal((n, N))
    return x, x @ THETA + 0.05 * scale * rng.standard_normal(n)


@pytest.mark.parametrize("s2", [1.0, 0.04])
def test_mixed_bank_above_and_below_the_directional_floor(s2):
    # one bank, three estimators taking different branches in the same samples: a regressor
    # well above the floor (discounted), one far below it (r/σ² ~ 1e-8: not discounted), and
    # φ = 0 (no information: nothing changes, no division by zero). Each must equal the
    # reference run alone. Kills the per-estimator discount β·a/r → β·a·r, g = 1 + β·a → 1 − β·a,
    # the apply mask's comparison, and the σ² ≠ 1 root.
    mu, p0, floor = 0.9, 2.0, 1e-4
    x, y = data(60, seed=4)
    scales = np.array([1.0, 1e-4 * np.sqrt(s2), 0.0])
    bank = RlsBank(3, N, scheme="directional", forgetting=mu, initial_covariance=p0, noise_variance=s2,
                   max_trace=1e9, directional_floor=floor, theta0=np.array([0.1, 0.2, 0.3]))
    for k in range(len(y)):
        bank.update(x[k][None, :] * scales[:, None], y[k] * scales)
    for i, sc in enumerate(scales):
        th, p = reference("directional", x * sc, y * sc, lam=mu, s2=s2, p0=p0 * np.eye(N),
                          theta0=[0.1, 0.2, 0.3], max_trace=1e9, floor=floor)
        np.testing.assert_allclose(bank.theta[i], th, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(bank.covariance[i], p, rtol=1e-8, atol=1e-14)
    np.testing.assert_array_equal(bank.theta[2], [0.1, 0.2, 0.3])  # φ = 0 moved nothing
    np.testing.assert_allclose(bank.covariance[2], p0 * np.eye(N), rtol=1e-15)


def test_default_directional_floor_is_a_hundredth_of_one_minus_mu():
    # documented default: floor = 0.01·(1 − μ). A sample at twice the floor is discounted
    # (φᵀP̃φ = r/μ after the time update), one at half of it is not (a floor 200× too large
    # or too small fails one of the two)
    mu, p0 = 0.99, 1.0
    floor = 0.01 * (1 - mu)
    for factor, discounted in ((2.0, True), (0.5, False)):
        b = RlsBank(1, 1, scheme="directional", forgetting=mu, initial_covariance=p0, max_trace=10.0)
        assert b.directional_floor == pytest.approx(floor, rel=1e-12)
        phi = np.sqrt(factor * floor / p0)
        b.update(np.array([[phi]]), np.array([0.0]))
        pt = p0 / mu if discounted else p0
        assert b.covariance[0, 0, 0] == pytest.approx(pt - pt**2 * phi**2 / (pt * phi**2 + 1.0), rel=1e-12)


@pytest.mark.parametrize("scheme, options", [
    ("exponential", dict(forgetting=0.95)), ("none", {}), ("bounded", dict(forgetting=0.95, max_trace=10.0)),
    ("directional", dict(forgetting=0.95, max_trace=1e9)), ("kalman", dict(process_noise=1e-3)),
])
def test_zero_regressor_changes_no_estimate_and_stays_finite(scheme, options):
    # φ = 0 carries no information: θ stays, the error is y, the covariance takes only its time
    # update (exponential P/λ, kalman P + Q, the others P); nothing divides by zero
    b = RlsBank(2, N, scheme=scheme, initial_covariance=1.0, theta0=THETA, **options)
    e = b.update(np.zeros((2, N)), np.array([1.5, -0.5]))
    np.testing.assert_array_equal(e, [1.5, -0.5])
    np.testing.assert_array_equal(b.theta, np.tile(THETA, (2, 1)))
    # (bounded: trace P = 3 < max_trace = 10, so λₖ = clip(0.3, λ, 1) = λ: exponential)
    grow = {"exponential": 1 / 0.95, "bounded": 1 / 0.95, "kalman": 1.0 + 1e-3}.get(scheme, 1.0)
    np.testing.assert_allclose(b.covariance, np.tile(grow * np.eye(N), (2, 1, 1)), rtol=1e-12)


@pytest.mark.parametrize("s2", [0.25, 2.0])
@pytest.mark.parametrize("scheme", ["exponential", "none", "kalman", "directional", "bounded"])
def test_bank_with_noise_variance_and_prior_equals_reference(scheme, s2):
    # σ² ≠ 1 and a prior θ₀ per estimator; for exponential/none the reference is also the batch
    # weighted least squares argmin Σ λ^(N−k) e²/σ² + λ^N (θ−θ₀)ᵀP₀⁻¹(θ−θ₀)
    lam, p0 = 0.97, 5.0
    x, y = data(120, seed=7)
    theta0 = np.array([[1.0, 0.0, -1.0], [0.0, 0.5, 0.0]])
    opts = dict(noise_variance=s2, initial_covariance=p0, theta0=theta0)
    if scheme in ("exponential", "directional", "bounded"):
        opts["forgetting"] = lam
    if scheme == "bounded":
        opts["max_trace"] = 16.0  # trace P₀ = 15: the bound binds within a few samples
    if scheme == "directional":
        opts.update(max_trace=1e9, directional_floor=0.0)
    if scheme == "kalman":
        opts["process_noise"] = np.diag([1e-3, 0.0, 1e-4])
    bank = RlsBank(2, N, scheme=scheme, **opts)
    x2 = np.stack([x, 2 * x[::-1]], axis=1)
    y2 = np.stack([y, 2 * (x[::-1] @ THETA)], axis=1)
    for k in range(len(y)):
        bank.update(x2[k], y2[k])
    lam_ref = lam if scheme in ("exponential", "directional", "bounded") else 1.0
    for i in range(2):
        th, p = reference(scheme, x2[:, i], y2[:, i], lam=lam_ref, s2=s2, p0=p0 * np.eye(N), theta0=theta0[i],
                          q=opts.get("process_noise"), max_trace=opts.get("max_trace", np.inf))
        np.testing.assert_allclose(bank.theta[i], th, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(bank.covariance[i], p, rtol=1e-8, atol=1e-14)
        if scheme in ("exponential", "none"):
            w = lam_ref ** (len(y) - 1 - np.arange(len(y))) / s2
            info = (x2[:, i] * w[:, None]).T @ x2[:, i] + lam_ref ** len(y) / p0 * np.eye(N)
            rhs = (x2[:, i] * w[:, None]).T @ y2[:, i] + lam_ref ** len(y) / p0 * theta0[i]
            np.testing.assert_allclose(bank.theta[i], np.linalg.solve(info, rhs), rtol=1e-9, atol=1e-11)


def test_bounded_trace_update_equals_reference_at_the_bound():
    # excitation that fades: the trace climbs to the bound and stays there, where λₖ =
    # trace P / max_trace is set by the carried-along trace; the run is shorter than the
    # 256-sample refresh, so a wrong carried trace (g²·g²/d → g²/g²/d) shows in P and θ
    lam, max_trace = 0.9, 6.0
    x, y = data(200, seed=9)
    fade = np.where(np.arange(200) < 40, 1.0, 0.02)
    x, y = x * fade[:, None], y * fade
    b = Rls(N, scheme="bounded", forgetting=lam, initial_covariance=1.0, max_trace=max_trace)
    traces = []
    for k in range(len(y)):
        b.update(x[k], y[k])
        traces.append(b.covariance_trace)
    th, p = reference("bounded", x, y, lam=lam, s2=1.0, p0=np.eye(N), theta0=np.zeros(N), max_trace=max_trace)
    np.testing.assert_allclose(b.theta, th, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.covariance, p, rtol=1e-8)
    assert max(traces) <= max_trace * (1 + 1e-9)
    assert max(traces) > 0.9 * max_trace  # the bound was reached: the λₖ branch ran


def test_directional_stops_discounting_at_max_trace():
    # a regressor that shrinks slowly keeps r/σ² above the floor, so only the trace guard stops P
    # from growing: it stays within the bound plus the 16 discounts allowed between checks
    # (P₀ = 0.1 I, trace 0.2, below the bound 2: the guard must switch the discount off on the way)
    mu, p0 = 0.95, 1.0
    b = Rls(2, scheme="directional", forgetting=mu, initial_covariance=0.1, directional_floor=0.0, max_trace=2 * p0)
    free = Rls(2, scheme="directional", forgetting=mu, initial_covariance=0.1, directional_floor=0.0, max_trace=1e12)
    rng = np.random.default_rng(3)
    for k in range(600):
        phi = 0.995**k * np.array([1.0, 0.3 * rng.standard_normal()])
        b.update(phi, 0.0)
        free.update(phi, 0.0)
    assert b.covariance_trace <= 2 * p0 * (1 / mu) ** 16
    assert free.covariance_trace > 4 * b.covariance_trace  # without the guard it winds up


def test_predict_is_phi_dot_theta():
    b = RlsBank(2, N, scheme="none", theta0=np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]]))
    phi = np.array([[1.0, 0.0, 2.0], [2.0, 4.0, 1.0]])
    np.testing.assert_allclose(b.predict(phi), [7.0, 0.0], rtol=1e-15)
    r = Rls(N, scheme="none", theta0=[1.0, 2.0, 3.0])
    assert r.predict([1.0, 1.0, 1.0]) == pytest.approx(6.0, rel=1e-15)


@pytest.mark.parametrize("add", [False, True])
def test_restart_sets_or_adds_the_covariance_and_keeps_theta(add):
    # add=False: P = the given covariance (default P₀); add=True: P = P + C (C PSD, singular here)
    x, y = data(50, seed=11)
    b = Rls(N, scheme="none", initial_covariance=np.diag([1.0, 2.0, 3.0]))
    for k in range(len(y)):
        b.update(x[k], y[k])
    theta, p = b.theta.copy(), b.covariance.copy()
    c = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    b.restart(c if add else None, add=add)
    np.testing.assert_array_equal(b.theta, theta)
    np.testing.assert_allclose(b.covariance, p + c if add else np.diag([1.0, 2.0, 3.0]), rtol=1e-10, atol=1e-14)
    assert b.covariance_trace == pytest.approx(np.trace(b.covariance), rel=1e-12)
    if not add:
        b.restart(2.0)
        np.testing.assert_allclose(b.covariance, 2.0 * np.eye(N), rtol=1e-12)
    # after a restart the update is again the textbook one from the new P
    th_ref, p_ref = reference("none", x[:5], y[:5], lam=1.0, s2=1.0, p0=b.covariance, theta0=b.theta)
    for k in range(5):
        b.update(x[k], y[k])
    np.testing.assert_allclose(b.theta, th_ref, rtol=1e-9)
    np.testing.assert_allclose(b.covariance, p_ref, rtol=1e-8, atol=1e-14)


def test_restart_lets_directional_discount_again():
    # directional stops discounting once trace P reaches max_trace; restart(add=False) brings P back
    # below it, so the very next sample is discounted again (the guard is re-armed)
    mu = 0.9
    b = Rls(2, scheme="directional", forgetting=mu, initial_covariance=1.0, max_trace=2.5, directional_floor=0.0)
    for _ in range(200):
        b.update([1.0, 0.0], 0.0)
        b.update([0.0, 0.0], 0.0)
    b.restart(0.5)  # trace 1 < 2.5
    b.update([1.0, 0.0], 0.0)
    pt = 0.5 / mu  # discounted
    assert b.covariance[0, 0] == pytest.approx(pt - pt**2 / (pt + 1.0), rel=1e-12)


def test_kalman_max_trace_caps_the_random_walk():
    # with no data the random walk adds Q every sample until the next addition would pass max_trace
    # (trace Q = 0.2: from 2, four additions reach 2.8; a fifth would pass 2.9)
    kf = KalmanRandomWalk(2, process_noise=0.1, noise_variance=1.0, initial_covariance=1.0, max_trace=2.9,
                          theta0=[1.0, -1.0])
    for _ in range(20):
        kf.update([0.0, 0.0], 0.0)
    assert kf.covariance_trace == pytest.approx(2.8, rel=1e-12)
    np.testing.assert_array_equal(kf.theta, [1.0, -1.0])
    assert kf.scheme == "kalman" and kf.n_updates == 20
    free = Rls(2, scheme="kalman", process_noise=0.1, initial_covariance=1.0)
    for _ in range(20):
        free.update([0.0, 0.0], 0.0)
    assert free.covariance_trace == pytest.approx(2.0 + 20 * 0.2, rel=1e-12)


@pytest.mark.parametrize("scheme, options", [
    ("exponential", dict(forgetting=0.9)), ("none", {}), ("bounded", dict(forgetting=0.9, max_trace=4.0)),
    ("directional", dict(forgetting=0.9, max_trace=1e9)),
])  # (not kalman: its time update re-triangularises by QR, whose signs are arbitrary)
def test_square_root_stays_nonsingular_with_the_same_orientation(scheme, options):
    # module docstring: each Potter update multiplies S by I − γα f fᵀ with γα|f|² < 1, so
    # det S keeps the sign of the Cholesky start (> 0). The other root of Potter's quadratic,
    # γ = 1/(1 − √(ασ²)), gives the same P but γα|f|² > 1: det S flips sign every update.
    x, y = data(40, seed=13)
    b = Rls(N, scheme=scheme, initial_covariance=1.0, noise_variance=0.5, **options)
    for k in range(len(y)):
        b.update(x[k], y[k])
        assert np.linalg.det(b._bank.sqrt_covariance[0]) > 0, k


@pytest.mark.parametrize("scheme", ["bounded", "directional", "exponential"])
def test_default_restart_returns_to_the_prior_and_counts_updates(scheme):
    # restart() with no argument: P back to P₀ (not added); n_updates counts updates, not freezes;
    # bounded keeps using the right trace afterwards (the reference from P₀ again)
    x, y = data(30, seed=17)
    b = Rls(N, scheme=scheme, forgetting=0.9, initial_covariance=2.0, max_trace=7.0 if scheme != "exponential" else None)
    for k in range(20):
        b.update(x[k], y[k])
    b.update(x[20], y[20], freeze=True)
    assert b.n_updates == 20
    b.restart()
    np.testing.assert_allclose(b.covariance, 2.0 * np.eye(N), rtol=1e-12)
    theta = b.theta.copy()
    for k in range(21, 30):
        b.update(x[k], y[k])
    th, p = reference(scheme, x[21:], y[21:], lam=0.9, s2=1.0, p0=2.0 * np.eye(N), theta0=theta,
                      max_trace=7.0 if scheme != "exponential" else np.inf)
    np.testing.assert_allclose(b.theta, th, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.covariance, p, rtol=1e-8, atol=1e-14)
    assert b.n_updates == 29 and b.scheme == scheme


def test_bank_default_restart_is_a_reset_not_an_addition():
    b = RlsBank(2, N, scheme="none", initial_covariance=3.0)
    x, y = data(10, seed=19)
    for k in range(10):
        b.update(np.stack([x[k], -x[k]]), np.array([y[k], -y[k]]))
    b.restart()
    np.testing.assert_allclose(b.covariance, np.tile(3.0 * np.eye(N), (2, 1, 1)), rtol=1e-12)
