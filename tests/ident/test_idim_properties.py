"""Properties of inverse dynamics (workbench.ident.idim), for mutation testing.

References: synthetic motion with analytic derivatives (test_physical.py's), the force
M q'' + Fv q' + Fc sign(q') + K q + offset computed from them; ordinary least squares by its
definition (θ = argmin ‖f − Xθ‖, standard errors sqrt(diag(σ²(XᵀX)⁻¹)), σ² = RSS/(n − p));
the EMPS benchmark's relative error 100‖f − f̂‖/‖f‖; MATLAB compare's fit 100(1 − ‖f − f̂‖/‖f − mean f‖);
the whole-sample delay of a noise-free simulated record.
"""

import math

import numpy as np
import pytest

from workbench.errors import FitError
from workbench.ident.arx import fit_percent
from workbench.ident.idim import (
    DelaySearch,
    _dm_statistic,
    delay_search,
    inverse_dynamics,
    inverse_dynamics_warnings,
    validate_inverse_dynamics,
)

M, FV, FC, K, OFF = 95.0, 200.0, 20.0, 500.0, -3.0
T = np.arange(0.0, 10.0, 1e-3)
W1, W2 = 2 * np.pi * 0.5, 2 * np.pi * 1.7


def _motion(t=T):
    q = 0.1 * np.sin(W1 * t) + 0.03 * np.sin(W2 * t + 0.4)
    v = 0.1 * W1 * np.cos(W1 * t) + 0.03 * W2 * np.cos(W2 * t + 0.4)
    a = -0.1 * W1**2 * np.sin(W1 * t) - 0.03 * W2**2 * np.sin(W2 * t + 0.4)
    return q, v, a


def _force(coulomb=FC, stiffness=K, t=T):
    q, v, a = _motion(t)
    return q, M * a + FV * v + coulomb * np.sign(v) + stiffness * q + OFF


def test_smooth_force_is_recovered_to_the_differences_accuracy():
    # without Coulomb friction every column is a linear filter of q: only the central differences
    # differ from the exact derivatives, by (ω dt)²/6 ≈ 2e-5 at 1.7 Hz and 1 ms
    q, f = _force(coulomb=0.0)
    r = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=10, stiffness=True)
    for name, want in {"mass": M, "damping": FV, "stiffness": K}.items():
        assert r.parameters[name] == pytest.approx(want, rel=2e-4), name
    # the offset and the (zero) Coulomb column are nearly collinear here (sign(q') has a mean): 1e-3 N·s
    assert r.offset == pytest.approx(OFF, abs=1e-2) and abs(r.coulomb) < 1e-3 * FC
    assert r.fit_percent > 99.5


@pytest.mark.parametrize("stiff", [False, True])
def test_coulomb_force_is_recovered_within_a_thousandth(stiff):
    # the filtered sign column is the parallel-filtered regressor of the filtered force: ~1e-3 relative
    q, f = _force(stiffness=K if stiff else 0.0)
    r = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=10, stiffness=stiff)
    for name, want in {"mass": M, "damping": FV, "coulomb": FC, "offset": OFF}.items():
        assert r.parameters[name] == pytest.approx(want, rel=3e-3), name


def test_estimates_and_standard_errors_are_ordinary_least_squares_on_the_returned_columns():
    rng = np.random.default_rng(0)
    q, f = _force()
    r = inverse_dynamics(T, q, f + 5.0 * rng.standard_normal(T.size), cutoff_hz=20.0, decimate=25, stiffness=True)
    x = np.column_stack([r.acceleration, r.velocity, r.sign_column, r.position, np.ones(r.n_samples_used)])
    theta, rss, *_ = np.linalg.lstsq(x, r.force, rcond=None)
    names = ("mass", "damping", "coulomb", "stiffness", "offset")
    np.testing.assert_allclose([r.parameters[n] for n in names], theta, rtol=1e-9)
    sigma2 = float(rss[0]) / (r.n_samples_used - 5)
    std = np.sqrt(np.diag(sigma2 * np.linalg.inv(x.T @ x)))
    np.testing.assert_allclose([getattr(r, f"{n}_std") for n in names], std, rtol=1e-6)
    np.testing.assert_allclose(r.force_predicted, x @ theta, rtol=1e-9, atol=1e-9 * np.max(np.abs(r.force)))
    assert r.residual_rms == pytest.approx(math.sqrt(float(rss[0]) / r.n_samples_used), rel=1e-9)
    assert r.fit_percent == pytest.approx(fit_percent(r.force, x @ theta), rel=1e-9)
    # the columns are the filtered motion's: q_f ≈ q, q' and q'' within the filter's passband error
    q_true, v_true, a_true = _motion(r.time_s)
    np.testing.assert_allclose(r.position, q_true, atol=1e-5)
    # (inside: the first and last kept samples still carry a little of the filter's edge transient)
    inner = slice(10, -10)
    np.testing.assert_allclose(r.velocity[inner], v_true[inner], atol=1e-3 * np.max(np.abs(v_true)))
    np.testing.assert_allclose(r.acceleration[inner], a_true[inner], atol=1e-3 * np.max(np.abs(a_true)))
    # condition number of the column-scaled regressor
    xs = x / np.linalg.norm(x, axis=0)
    sv = np.linalg.svd(xs, compute_uv=False)
    assert r.condition_number == pytest.approx(sv[0] / sv[-1], rel=1e-9)


def test_samples_kept_are_every_decimate_th_inside_the_trimmed_edges():
    q, f = _force()
    r = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=7, stiffness=False)
    edge = math.ceil(2.0 * 1000.0 / 20.0)  # two periods of the cutoff (the module's docstring)
    np.testing.assert_allclose(r.time_s, T[edge:T.size - edge:7], rtol=0, atol=1e-12)
    assert r.decimate == 7 and r.cutoff_hz == 20.0 and r.velocity_deadband is None and r.stiffness is None


def test_validation_on_other_data_is_the_fit_applied_to_it():
    # estimation on the first 10 s, validation on a different motion: the model's error there
    q, f = _force()
    r = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=10, stiffness=True)
    t2 = np.arange(0.0, 8.0, 1e-3)
    q2 = 0.05 * np.sin(2 * np.pi * 0.8 * t2 + 1.0)
    v2 = 0.05 * 2 * np.pi * 0.8 * np.cos(2 * np.pi * 0.8 * t2 + 1.0)
    a2 = -0.05 * (2 * np.pi * 0.8) ** 2 * np.sin(2 * np.pi * 0.8 * t2 + 1.0)
    f2 = 2 * M * a2 + FV * v2 + FC * np.sign(v2) + K * q2 + OFF  # twice the mass: a model error
    c = validate_inverse_dynamics(r, t2, q2, f2)
    resid = c.force - c.force_predicted
    assert c.relative_error_percent == pytest.approx(100 * np.linalg.norm(resid) / np.linalg.norm(c.force), rel=1e-12)
    assert c.fit_percent == pytest.approx(fit_percent(c.force, c.force_predicted), rel=1e-12)
    assert c.residual_rms == pytest.approx(float(np.sqrt(np.mean(resid**2))), rel=1e-12)
    assert c.n_samples_used == c.force.size == c.time_s.size
    # the missing M a2 is the residual: its rms is M·rms(a2) to the model's accuracy
    a_kept = -0.05 * (2 * np.pi * 0.8) ** 2 * np.sin(2 * np.pi * 0.8 * c.time_s + 1.0)
    assert c.residual_rms == pytest.approx(M * np.sqrt(np.mean(a_kept**2)), rel=0.02)
    with pytest.raises(TypeError):
        validate_inverse_dynamics({"mass": M}, t2, q2, f2)


def test_warnings_name_a_poor_fit_a_constraint_and_a_negative_parameter():
    q, f = _force()
    good = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=10, stiffness=True)
    assert inverse_dynamics_warnings(good) == ()
    # noise 20× the force: the model explains little
    rng = np.random.default_rng(1)
    noisy = inverse_dynamics(T, q, f + 20 * np.std(f) * rng.standard_normal(T.size), cutoff_hz=20.0, decimate=10,
                             stiffness=True, positive=False)
    assert noisy.fit_percent < 50.0
    assert any(w.startswith("poor fit") for w in inverse_dynamics_warnings(noisy))
    # Coulomb friction that pushes the wrong way: unconstrained it is negative, constrained held at 0
    q, f = _force(coulomb=-FC)
    free = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=10, stiffness=True, positive=False)
    held = inverse_dynamics(T, q, f, cutoff_hz=20.0, decimate=10, stiffness=True, positive=True)
    assert free.coulomb < 0 and held.active_constraints == ("coulomb",)
    w_free, w_held = inverse_dynamics_warnings(free), inverse_dynamics_warnings(held)
    assert len(w_free) == 1 and w_free[0].startswith("non-physical") and "coulomb" in w_free[0]
    assert len(w_held) == 1 and "positivity constraint" in w_held[0] and "coulomb" in w_held[0]


def test_non_uniform_or_backward_time_is_a_fit_error():
    q, f = _force()
    t = T.copy()
    t[100:] += 0.5e-3  # one step of 1.5 ms
    with pytest.raises(FitError, match="uniformly"):
        inverse_dynamics(t, q, f, cutoff_hz=20.0, stiffness=False, source="r.csv")
    t = T.copy()
    t[100] = t[99]
    with pytest.raises(FitError, match="increasing"):
        inverse_dynamics(t, q, f, cutoff_hz=20.0, stiffness=False, source="r.csv")


@pytest.mark.parametrize("kw", [{"decimate": 0}, {"decimate": 2.0}, {"decimate": True}, {"velocity_deadband": -1.0},
                                {"velocity_deadband": math.inf}, {"velocity_deadband": math.nan},
                                {"cutoff_hz": 500.0}, {"cutoff_hz": 0.0}])
def test_bad_options_are_refused(kw):
    q, f = _force()
    with pytest.raises(ValueError):
        inverse_dynamics(T, q, f, **({"cutoff_hz": 20.0} | kw))


def _early(f, shift):
    # the force recorded `shift` samples before it acts: rec[k] = f[k + shift] (q[k + shift] responds to rec[k])
    return np.r_[f[shift:], np.full(shift, f[-1])]


@pytest.mark.parametrize("shift, intersample", [(0, "zoh"), (3, "zoh"), (3, "foh"), (2, "bl")])
def test_delay_search_finds_a_noise_free_whole_sample_delay(shift, intersample):
    # the motion is smooth at 1 kHz: every discretisation of the model simulates it, each finds the shift
    t = np.arange(4000) * 1e-3
    q, f = _force(coulomb=FC, t=t)
    r = delay_search(t, q, _early(f, shift), cutoff_hz=20.0, max_shift=8, intersample=intersample)
    assert isinstance(r, DelaySearch) and r.shift == shift and r.delay_s == pytest.approx(shift * 1e-3)
    assert len(r.criterion) == 9 and int(np.argmin(r.criterion)) == shift
    lo, hi = r.consistent_s
    assert lo <= r.delay_s <= hi and r.fit_percent > 99.0 and r.warnings == ()


def test_a_delay_at_the_search_bound_is_said_so():
    t = np.arange(4000) * 1e-3
    q, f = _force(coulomb=FC, t=t)
    r = delay_search(t, q, _early(f, 6), cutoff_hz=20.0, max_shift=3)
    assert r.shift == 3 and any("search bound" in w for w in r.warnings)


@pytest.mark.parametrize("lag", [0, 3, 40])
def test_diebold_mariano_is_the_mean_over_its_newey_west_standard_error(lag):
    # Newey & West (1987): var = γ0 + 2 Σ_{j=1..L} (1 − j/(L + 1)) γj, γj = (1/n) Σ_k (d_k − d̄)(d_{k+j} − d̄)
    # (linear, not circular, autocovariances); a slow oscillation makes the wrap-around of a circular
    # estimate large
    rng = np.random.default_rng(3)
    n = 300
    d = 0.3 + np.sin(2 * np.pi * 1.5 * np.arange(n) / n) + 0.2 * rng.standard_normal(n)
    dc = d - d.mean()
    g = np.array([dc[:n - j] @ dc[j:] / n for j in range(lag + 1)])
    var = g[0] + 2 * sum((1 - j / (lag + 1)) * g[j] for j in range(1, lag + 1))
    assert _dm_statistic(d, lag) == pytest.approx(d.mean() / math.sqrt(var / n), rel=1e-9)


def test_diebold_mariano_of_a_constant_positive_difference_is_infinite_and_of_noise_small():
    rng = np.random.default_rng(2)
    assert _dm_statistic(np.full(100, 1.0), 4) == math.inf  # zero variance, positive mean
    z = [_dm_statistic(rng.standard_normal(400), 4) for _ in range(200)]
    assert abs(np.mean(z)) < 0.25 and 0.8 < np.std(z) < 1.25  # ~N(0, 1) for a zero-mean difference
    # a mean of 0.5 over unit-variance white differences: z ≈ 0.5 sqrt(n) = 10
    assert _dm_statistic(0.5 + rng.standard_normal(400), 4) == pytest.approx(10.0, rel=0.2)


@pytest.mark.parametrize("kw", [{"intersample": "linear"}, {"max_shift": -1}, {"max_shift": 1.0}])
def test_delay_search_refuses_bad_options(kw):
    t = np.arange(3000) * 1e-3
    q, f = _force(t=t)
    with pytest.raises(ValueError):
        delay_search(t, q, f, **({"cutoff_hz": 20.0, "max_shift": 3} | kw))


def test_the_documented_minimum_of_usable_samples_is_enough():
    # 10 samples per parameter (4 here) after trimming 2 cutoff periods (100 samples) at each end and
    # decimating by 10: 600 samples leave exactly 40, 590 leave 39
    q, f = _force(stiffness=0.0)
    r = inverse_dynamics(T[:600], q[:600], f[:600], cutoff_hz=20.0, decimate=10, stiffness=False)
    assert r.n_samples_used == 40
    with pytest.raises(FitError, match="at least"):
        inverse_dynamics(T[:590], q[:590], f[:590], cutoff_hz=20.0, decimate=10, stiffness=False)


def test_too_few_samples_name_the_record():
    with pytest.raises(FitError, match="only 2 samples") as exc:
        inverse_dynamics(T[:2], np.array([0.0, 1.0]), np.array([0.0, 1.0]), cutoff_hz=20.0, source="r.csv")
    assert str(exc.value).startswith("r.csv: ")
