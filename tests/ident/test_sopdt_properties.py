"""SOPDT fit stages on their own, against closed forms (issue 16: start values, intervals).

These use the module's stage functions directly (``_levy``, ``_batch_means_cov``,
``sopdt_discrete``): each stage is checked on data whose answer is known exactly, so a wrong
constant in one stage cannot hide behind the next stage's refinement.
"""

import numpy as np
import pytest
import scipy.signal

from workbench.ident import sopdt as S
from workbench.ident.sopdt import Sopdt, sopdt_frequency_response

TRUE = Sopdt(b0=4000.0, a1=65.0, a0=4072.0, delay_s=7e-3)


@pytest.mark.parametrize("delay_s", [0.0, 3e-3, 7e-3])
def test_levy_start_recovers_the_model_exactly_from_a_noise_free_frf_at_the_true_delay(delay_s):
    # Levy's linearisation a0·H' + a1·jωH' − b0 = ω²H' (H' = H e^{jωτ}) is exact for an exact
    # continuous FRF at the right τ: the linear LS returns the true parameters whatever the weights
    m = Sopdt(TRUE.b0, TRUE.a1, TRUE.a0, delay_s)
    f = np.linspace(1.0, 40.0, 25)
    h = sopdt_frequency_response(m, f, intersample="bl")
    for weight in (np.ones_like(f), 1.0 / np.abs(h)):
        got = S._levy(f, h, weight, delay_s)
        np.testing.assert_allclose([got.b0, got.a1, got.a0], [m.b0, m.a1, m.a0], rtol=1e-9)
        assert got.delay_s == delay_s
    # at a wrong delay it is not exact (the grid search over τ then has something to choose)
    wrong = S._levy(f, h, np.ones_like(f), delay_s + 2e-3)
    assert abs(wrong.a1 - m.a1) > 1e-3 * m.a1


def test_continuous_frf_is_the_transfer_function_with_its_delay():
    # bl: b0/(s² + a1 s + a0)·e^{−sτ} at s = j2πf (scipy.signal.freqs as the reference)
    f = np.array([0.5, 4.0, 10.0, 31.0])
    w, h_ref = scipy.signal.freqs([TRUE.b0], [1.0, TRUE.a1, TRUE.a0], worN=2 * np.pi * f)
    h_ref = h_ref * np.exp(-1j * w * TRUE.delay_s)
    np.testing.assert_allclose(sopdt_frequency_response(TRUE, f, intersample="bl"), h_ref, rtol=1e-12)


@pytest.mark.parametrize("dt_s, delay_s", [(1e-3, 7e-3), (1e-3, 7.4e-3), (2e-3, 0.0)])
def test_zoh_discretisation_equals_scipy_cont2discrete_with_the_delay(dt_s, delay_s):
    # reference: the continuous step response, shifted by τ, sampled at k·dt (exact for a ZOH
    # input): y(t) = b0/a0·(1 − e^{−σt}(cos ω_d t + σ/ω_d sin ω_d t)), σ = a1/2, ω_d² = a0 − σ²
    m = Sopdt(TRUE.b0, TRUE.a1, TRUE.a0, delay_s)
    num, den = S.sopdt_discrete(m, dt_s=dt_s)
    n = 200
    y = scipy.signal.lfilter(num, den, np.ones(n))
    t = np.arange(n) * dt_s - delay_s
    sig, wd = TRUE.a1 / 2, np.sqrt(TRUE.a0 - TRUE.a1**2 / 4)
    tp = np.clip(t, 0, None)
    y_cont = TRUE.b0 / TRUE.a0 * (1 - np.exp(-sig * tp) * (np.cos(wd * tp) + sig / wd * np.sin(wd * tp)))
    np.testing.assert_allclose(y, y_cont, atol=1e-9 * np.max(np.abs(y_cont)))
    np.testing.assert_allclose(den, [1.0, -2 * np.exp(-TRUE.a1 * dt_s / 2) * np.cos(
        np.sqrt(TRUE.a0 - TRUE.a1**2 / 4) * dt_s), np.exp(-TRUE.a1 * dt_s)], rtol=1e-12)


@pytest.mark.parametrize("periods", [3, 5, 12])
def test_batch_means_covariance_equals_its_formula(periods):
    # Ω = P/(P − 1)·Σ (Gᵢ − Ḡ)(Gᵢ − Ḡ)ᵀ over the P per-period scores Gᵢ = Σ_{k∈i} Jₖ rₖ;
    # cov = (JᵀJ)⁻¹ Ω (JᵀJ)⁻¹, with P − 1 degrees of freedom; None below 3 periods
    rng = np.random.default_rng(periods)
    period, p = 16, 3
    jac = rng.standard_normal((periods * period + 5, p))  # a partial period at the end is dropped
    r = rng.standard_normal(periods * period + 5)
    cov, dof = S._batch_means_cov(jac, r, period)
    g = np.array([jac[i * period:(i + 1) * period].T @ r[i * period:(i + 1) * period] for i in range(periods)])
    gc = g - g.mean(axis=0)
    omega = periods / (periods - 1) * gc.T @ gc
    a = np.linalg.inv(jac.T @ jac)
    np.testing.assert_allclose(cov, a @ omega @ a, rtol=1e-10)
    assert dof == periods - 1
    assert S._batch_means_cov(jac[: 2 * period], r[: 2 * period], period) is None


def test_batch_means_covariance_ignores_a_periodic_model_error():
    # a deterministic error repeating every period adds the same to every Gᵢ and drops out
    rng = np.random.default_rng(0)
    period, periods = 20, 6
    jac = np.tile(rng.standard_normal((period, 2)), (periods, 1))
    noise = rng.standard_normal(period * periods)
    periodic = np.tile(rng.standard_normal(period), periods)
    a, _ = S._batch_means_cov(jac, noise, period)
    b, _ = S._batch_means_cov(jac, noise + 5.0 * periodic, period)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
