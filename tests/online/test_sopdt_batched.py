"""BatchedOnlineSopdt: N OnlineSopdt advanced in one compiled call a sample, equal to N separate ones."""

import functools

import numpy as np
import pytest

from workbench.online.sopdt import BatchedOnlineSopdt, OnlineSopdt
from workbench.params import reduce, retuned_build
from workbench.synth import multisine_record

P = retuned_build()
# the self-tuning LQG's settings, and the defaults
OPTIONS = [dict(dt_s=1e-3, delay_range_s=(0.0, 0.02), nominal=reduce(P).sopdt(), excitation_threshold=0.15),
           dict(dt_s=1e-3, scheme="exponential", check_every=16)]


@functools.lru_cache(maxsize=None)
def _data(n_samples=2500, late=800):
    """Four scenarios: two multisine records (excited), the knee at rest (u = 0, y the LVDT's noise:
    never excited), and a record that starts after ``late`` samples at rest (the excitation starts late)."""
    recs = [multisine_record(P, n_periods=2, seed=s) for s in range(2)]
    u = np.stack([r.u[:n_samples] for r in recs + recs])
    y = np.stack([r.y[:n_samples] for r in recs + recs])
    u[2], y[2] = 0.0, 1e-6 * np.random.default_rng(0).standard_normal(n_samples)
    u[3], y[3] = 0.0, 0.0
    u[3, late:], y[3, late:] = recs[1].u[:n_samples - late], recs[1].y[:n_samples - late]
    return u, y


@pytest.mark.parametrize("opts", OPTIONS, ids=["self_tuning", "exponential"])
def test_batched_estimator_equals_one_estimator_per_scenario(opts):
    u, y = _data()
    n = u.shape[0]
    refs = [OnlineSopdt(**opts) for _ in range(n)]
    bat = BatchedOnlineSopdt(n, **opts)
    fields = ("b0", "a1", "a0", "delay_s", "excitation_level")
    for k in range(u.shape[1]):
        e = bat.update(u[:, k], y[:, k])
        e_ref = np.array([est.update(u[i, k], y[i, k]) for i, est in enumerate(refs)])
        np.testing.assert_allclose(e, e_ref, rtol=1e-12, atol=0.0)  # NaN where the reference has NaN
        if k % 100 == 99:
            assert list(bat.best) == [est._best for est in refs]
            for i, est in enumerate(refs):
                a, b = est.estimate(), bat.estimate(i)
                assert (a.excited, a.candidate, a.n_updates, a.valid) == (b.excited, b.candidate, b.n_updates, b.valid)
                np.testing.assert_allclose([getattr(b, f) for f in fields], [getattr(a, f) for f in fields],
                                           rtol=1e-12, atol=0.0)
    # the cases are what they claim
    assert bat.excited[0] and bat.excited[1] and bat.excited[3]
    assert bat.n_updates[2] == 0 and not bat.excited[2]
    assert 0 < bat.n_updates[3] < bat.n_updates[0]


@pytest.mark.parametrize("opts, match", [
    (dict(estimator="iv"), "estimator 'rls' on the compiled engine"),
    (dict(engine="numpy"), "estimator 'rls' on the compiled engine"),
    (dict(excitation_window_s=1.0), "excitation_window_s must equal selection_window_s"),
])
def test_unsupported_settings_refused(opts, match):
    with pytest.raises(ValueError, match=match):
        BatchedOnlineSopdt(2, dt_s=1e-3, **opts)


def test_bad_samples_refused():
    bat = BatchedOnlineSopdt(2, dt_s=1e-3)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        bat.update(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        bat.update(np.array([0.0, np.nan]), np.zeros(2))
    with pytest.raises(ValueError, match="integer >= 1"):
        BatchedOnlineSopdt(0, dt_s=1e-3)
