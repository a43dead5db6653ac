"""ARX residual tests against direct sums (issue 16: the whiteness statistic's exponent).

Reference (Ljung, *System Identification*, 2nd ed., sec. 16.6; Ljung & Box 1978), with
e, v the mean-removed residual and input, N samples, lags 1..M:
  r_e(k) = Σ e_t e_{t+k} / Σ e²,   Q = N(N + 2) Σ_k r_e(k)² / (N − k),  p = χ²_M survival of Q;
  r_eu(k) = Σ e_{t+k} v_t / √(Σe² Σv²), k = −M..M,  Q_x = N r_euᵀ R_u⁻¹ r_eu (R_u Toeplitz of r_u).
"""

import numpy as np
import pytest
import scipy.linalg
import scipy.stats

from workbench.ident import arx as A
from workbench.ident.arx import arx, residual_tests


def direct(e, v, m):
    e, v = e - e.mean(), v - v.mean()
    n = e.size
    r_e = np.array([e[:n - k] @ e[k:] for k in range(1, m + 1)]) / (e @ e)
    q = n * (n + 2) * np.sum(r_e**2 / (n - np.arange(1, m + 1)))
    r_eu = np.array([e[k:] @ v[:n - k] if k >= 0 else e[:n + k] @ v[-k:] for k in range(-m, m + 1)])
    r_eu = r_eu / np.sqrt((e @ e) * (v @ v))
    r_u = np.array([v[:n - k] @ v[k:] for k in range(2 * m + 1)]) / (v @ v)
    qx = n * r_eu @ np.linalg.pinv(scipy.linalg.toeplitz(r_u)) @ r_eu
    return r_e, r_eu, scipy.stats.chi2.sf(q, m), scipy.stats.chi2.sf(qx, 2 * m + 1)


@pytest.mark.parametrize("colour", [0.0, 0.3])
def test_residual_statistics_equal_their_definitions(colour):
    # an ARX(2,2,1) fitted on data whose noise is white (colour 0) or MA(1) (colour 0.3, so the
    # whiteness p-value is small): both p-values and both correlation vectors by direct sums
    rng = np.random.default_rng(3)
    n = 3000
    u = rng.standard_normal(n)
    w = rng.standard_normal(n)
    noise = 0.1 * (w + colour * np.concatenate([[0.0], w[:-1]]))
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.5 * y[k - 1] - 0.7 * y[k - 2] + 0.5 * u[k - 1] + 0.2 * u[k - 2] + noise[k]
    model = arx(u, y, na=2, nb=2, nk=1, dt_s=1e-3)
    m = 20
    t = residual_tests(model, u, y, max_lag=m)
    start = model.max_lag
    e = (y - model.predict(u, y))[start:]
    r_e, r_eu, p_white, p_indep = direct(e, u[start:], m)
    np.testing.assert_allclose(t.autocorr, r_e, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(t.crosscorr, r_eu, rtol=1e-9, atol=1e-12)
    assert t.whiteness_p == pytest.approx(p_white, rel=1e-6, abs=1e-300)
    assert t.independence_p == pytest.approx(p_indep, rel=1e-6)
    assert t.white == (p_white >= 0.01)
    assert t.bound == pytest.approx(scipy.stats.norm.ppf(0.995) / np.sqrt(e.size), rel=1e-12)
    if colour:
        assert not t.white
    assert t.independent  # the residual does not depend on the input either way


def test_blocked_correlations_equal_the_fft_path(monkeypatch):
    # the direct-sum path used above 2^17 samples must give the same statistics as the FFT path
    rng = np.random.default_rng(4)
    n = 4000
    u = rng.standard_normal(n)
    y = np.convolve(u, [0.0, 0.5, 0.25], mode="full")[:n] + 0.1 * rng.standard_normal(n)
    model = arx(u, y, na=1, nb=2, nk=1, dt_s=1e-3)
    fft = residual_tests(model, u, y, max_lag=15)
    monkeypatch.setattr(A, "_BLOCKED_ABOVE", 100)
    blocked = residual_tests(model, u, y, max_lag=15)
    np.testing.assert_allclose(blocked.autocorr, fft.autocorr, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(blocked.crosscorr, fft.crosscorr, rtol=1e-9, atol=1e-13)
    assert blocked.whiteness_p == pytest.approx(fft.whiteness_p, rel=1e-8)
    assert blocked.independence_p == pytest.approx(fft.independence_p, rel=1e-8)


def test_whiteness_p_is_calibrated_on_white_residuals():
    # under H0 (white e) the p-value is uniform: over 300 independent records about 1 % fall
    # below 0.01 and the median is near 0.5 (a Q with r_e³ or a wrong N(N+2) factor is not)
    rng = np.random.default_rng(5)
    ps = []
    for _ in range(300):
        u = rng.standard_normal(400)
        y = 0.5 * np.concatenate([[0.0], u[:-1]]) + rng.standard_normal(400)
        model = arx(u, y, na=0, nb=1, nk=1, dt_s=1e-3)
        ps.append(residual_tests(model, u, y, max_lag=10).whiteness_p)
    ps = np.array(ps)
    assert np.mean(ps < 0.01) < 0.04
    assert 0.4 < np.median(ps) < 0.6
    assert np.mean(ps < 0.2) == pytest.approx(0.2, abs=0.07)
