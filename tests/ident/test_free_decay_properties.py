"""Properties of the free-decay pendulum model and fit (workbench.ident.free_decay), for mutation testing.

References (J θ'' = −mgl sin θ − Fv θ' − Fc sign(θ')):
* energy, Coulomb friction only: between two turning points a and b the potential energy lost
  equals the friction work, mgl (cos b − cos a) = Fc |a − b| (exact for the nonlinear pendulum);
  it sticks at a turning point where gravity cannot overcome friction, mgl |sin θ| <= Fc;
* viscous friction only, small angles (sin θ = θ to 2e-7 at 1 mrad): the damped oscillator
  θ(t) = θ0 e^{−σt} (cos ω_d t + σ/ω_d sin ω_d t), σ = Fv/(2J), ω_d² = mgl/J − σ²;
* the start values split the first half swing's loss evenly: Coulomb alone loses 2 Fc/mgl of
  amplitude per half swing (small angles), viscous alone multiplies it by exp(−π ζ/sqrt(1 − ζ²)),
  Fv = 2 ζ sqrt(J mgl) (the module's docstring), so each guess is half its friction;
* the fit of noise-free data from the model (checked above) recovers its parameters and initial state.
"""

import math

import numpy as np
import pytest
from scipy import optimize, signal

from workbench.errors import FitError
from workbench.ident.free_decay import _decay_guess, _pendulum_decay, free_decay_fit

J, MGL, FC, FV = 0.05, 2.94, 0.24, 0.0613  # test_physical.py's pendulum


def _turning_points(theta):
    # the sample grid is fine enough (1e-4 s) that a peak's sample is within ½ω²a·dt² < 2e-7 rad of it
    peaks, _ = signal.find_peaks(np.abs(theta))
    return theta[peaks]


def test_coulomb_decay_conserves_energy_between_turning_points():
    t = np.arange(0.0, 6.0, 1e-4)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=0.0, theta0=0.8, omega0=0.0)
    # the exact turning points: mgl (cos b − cos a) = Fc |a − b|;
    # the last is the rest angle (the swing ends on the same side: |mgl sin b| <= Fc there)
    want, a = [], 0.8
    while MGL * abs(math.sin(a)) > FC:
        m = abs(a)  # by symmetry from +m: b in (−m, m) with mgl (cos b − cos m) = Fc (m − b)
        b = math.copysign(1.0, a) * optimize.brentq(lambda x: MGL * (math.cos(x) - math.cos(m)) - FC * (m - x),
                                                    -m, m * (1 - 1e-9), xtol=1e-14)
        want.append(b)
        a = b
    assert np.sign(want).tolist() == [-1, 1, -1, 1, 1]  # the case under test: four reversals, then it sticks
    got = _turning_points(th)
    np.testing.assert_allclose(got[:4], want[:4], atol=1e-6)
    # it sticks at the last turning point and stays there
    assert th[-1] == pytest.approx(want[-1], abs=1e-9)
    assert np.all(th[-1000:] == th[-1])


def test_small_viscous_decay_is_the_damped_oscillator():
    t = np.arange(0.0, 4.0, 1e-3)
    th0 = 1e-3
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=0.0, viscous=FV, theta0=th0, omega0=0.0)
    sigma = FV / (2 * J)
    wd = math.sqrt(MGL / J - sigma**2)
    want = th0 * np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t))
    np.testing.assert_allclose(th, want, atol=1e-9)  # 1e-6 of the amplitude


def test_initial_velocity_is_the_derivative_at_the_start():
    # from θ = 0 with θ' = ω0 the linearised, undamped swing is (ω0/ω) sin ωt
    t = np.arange(0.0, 0.5, 1e-3)
    w0 = 2e-3
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=0.0, viscous=0.0, theta0=0.0, omega0=w0)
    w = math.sqrt(MGL / J)
    np.testing.assert_allclose(th, w0 / w * np.sin(w * t), atol=1e-9)


@pytest.mark.parametrize("theta0, moves", [(0.0, False), (0.08, False), (-0.08, False), (0.09, True),
                                           (-0.09, True)])
def test_released_at_rest_it_moves_only_if_gravity_beats_friction(theta0, moves):
    # mgl sin θ0 against Fc = 0.24: sin θ0 = 0.0816 is the boundary (0.08 -> 0.235 N·m, 0.09 -> 0.264 N·m)
    t = np.arange(0.0, 1.0, 1e-3)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=theta0, omega0=0.0)
    if not moves:
        assert np.all(th == theta0)
    else:  # it swings towards 0 (gravity's side), and loses amplitude
        assert np.sign(th[1] - theta0) == -np.sign(theta0) and np.max(np.abs(th[1:])) < abs(theta0)


def test_start_values_split_the_first_half_swing_loss_evenly():
    t = 5.0 + np.arange(0.0, 6.0, 1e-3)  # a record that does not start at t = 0
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=0.02, viscous=0.0, theta0=0.05, omega0=0.0)
    fc, fv = _decay_guess(t, th, J, MGL)
    assert fc == pytest.approx(0.01, rel=2e-3)  # half of Fc = 0.02 (small angle: 0.05 rad)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=0.0, viscous=FV, theta0=0.05, omega0=0.0)
    fc, fv = _decay_guess(t, th, J, MGL)
    zeta = FV / (2 * math.sqrt(J * MGL))
    assert fv == pytest.approx(FV / 2 / math.sqrt(1 - zeta**2), rel=2e-3)  # half of Fv, log decrement
    # with 0.1 mrad of noise the peaks are still one per half swing (not the noise's wiggles): within 5 %
    noisy = th + 1e-4 * np.random.default_rng(5).standard_normal(t.size)
    assert _decay_guess(t, noisy, J, MGL)[1] == pytest.approx(fv, rel=0.05)


@pytest.mark.parametrize("theta0, omega0, t0", [(0.8, 0.0, 0.0), (0.2, 2.0, 3.0)])
def test_noise_free_fit_recovers_friction_and_initial_state(theta0, omega0, t0):
    t = t0 + np.arange(0.0, 5.0, 0.01)  # the initial state is at t[0], wherever the record's clock starts
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=theta0, omega0=omega0)
    r = free_decay_fit(t, th, inertia_kgm2=J, gravity_torque_nm=MGL)
    assert r.coulomb_nm == pytest.approx(FC, rel=1e-5)
    assert r.viscous_nms_per_rad == pytest.approx(FV, rel=1e-5)
    assert r.initial_angle_rad == pytest.approx(theta0, abs=1e-6)
    assert r.initial_velocity_rad_per_s == pytest.approx(omega0, abs=1e-4)
    assert r.fit_percent > 99.99 and r.residual_rms_rad < 1e-6
    np.testing.assert_allclose(r.theta_fitted, th, atol=1e-5)
    assert np.array_equal(r.time_s, t) and np.array_equal(r.theta_measured, th)


def test_standard_errors_scale_with_the_noise_and_cover_the_truth():
    # σ²(JᵀJ)⁻¹: the std is proportional to the noise level (same noise shape at two levels)
    t = np.arange(0.0, 5.0, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    e = np.random.default_rng(3).standard_normal(t.size)
    a = free_decay_fit(t, th + 1e-3 * e, inertia_kgm2=J, gravity_torque_nm=MGL)
    b = free_decay_fit(t, th + 2e-3 * e, inertia_kgm2=J, gravity_torque_nm=MGL)
    assert b.coulomb_std_nm / a.coulomb_std_nm == pytest.approx(2.0, rel=0.05)
    assert b.viscous_std_nms_per_rad / a.viscous_std_nms_per_rad == pytest.approx(2.0, rel=0.05)
    for r in (a, b):
        assert abs(r.coulomb_nm - FC) < 3 * r.coulomb_std_nm and abs(r.viscous_nms_per_rad - FV) < 3 * r.viscous_std_nms_per_rad
        assert r.residual_rms_rad == pytest.approx(float(np.sqrt(np.mean((r.theta_fitted - r.theta_measured) ** 2))))
    # the residual rms is the noise's (4 parameters among 500 samples)
    assert a.residual_rms_rad == pytest.approx(1e-3 * np.std(e), rel=0.05)


def test_a_given_initial_guess_is_used_and_checked():
    t = np.arange(0.0, 5.0, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.6, omega0=0.0)
    # from 0.6 rad the default start (0.159, 0.143) ends in a local minimum (84 %); all-Coulomb (2·0.159, 0) does not
    r = free_decay_fit(t, th, inertia_kgm2=J, gravity_torque_nm=MGL,
                       initial_guess={"coulomb_nm": 0.318, "viscous_nms_per_rad": 0.0})
    assert r.coulomb_nm == pytest.approx(FC, rel=1e-5) and r.viscous_nms_per_rad == pytest.approx(FV, rel=1e-5)
    for bad, err in (({"coulomb_nm": 0.1}, ValueError), ({"coulomb_nm": -0.1, "viscous_nms_per_rad": 0.1}, ValueError),
                     ({"coulomb_nm": 0.1, "viscous_nms_per_rad": 0.1, "x": 1.0}, ValueError),
                     ({"coulomb_nm": 0.1, "viscous_nms_per_rad": math.nan}, ValueError), ([0.1, 0.1], TypeError)):
        with pytest.raises(err, match="initial_guess"):  # refused as such, not by the optimiser's bounds
            free_decay_fit(t, th, inertia_kgm2=J, gravity_torque_nm=MGL, initial_guess=bad)


@pytest.mark.parametrize("case, match", [("short", "samples"), ("backwards", "increasing")])
def test_unusable_records_are_fit_errors_naming_the_source(case, match):
    t = np.arange(0.0, 5.0, 0.01)
    th = 0.1 * np.cos(7.7 * t)
    if case == "short":
        t, th = t[:19], th[:19]
    else:
        t = t.copy()
        t[10] = t[9]
    with pytest.raises(FitError, match=match) as exc:
        free_decay_fit(t, th, inertia_kgm2=J, gravity_torque_nm=MGL, source="decay.csv")
    assert str(exc.value).startswith("decay.csv: ")


@pytest.mark.parametrize("kw", [{"inertia_kgm2": 0.0}, {"inertia_kgm2": math.inf}, {"inertia_kgm2": -J},
                                {"gravity_torque_nm": -1.0}, {"gravity_torque_nm": 0.0}, {"gravity_torque_nm": math.inf},
                                {"gravity_torque_nm": math.nan}])
def test_non_positive_pendulum_constants_are_refused(kw):
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(ValueError, match="must be > 0"):
        free_decay_fit(t, np.cos(t), **({"inertia_kgm2": J, "gravity_torque_nm": MGL} | kw))


def test_a_light_pendulum_and_the_shortest_record_are_accepted():
    # m g l = 0.5 N·m (any positive value is a pendulum)
    j, mgl = 0.01, 0.5
    t = np.arange(0.0, 5.0, 0.01)
    th = _pendulum_decay(t, inertia=j, mgl=mgl, coulomb=0.02, viscous=0.01, theta0=0.5, omega0=0.0)
    r = free_decay_fit(t, th, inertia_kgm2=j, gravity_torque_nm=mgl,
                       initial_guess={"coulomb_nm": 0.02, "viscous_nms_per_rad": 0.01})
    assert r.coulomb_nm == pytest.approx(0.02, rel=1e-4) and r.viscous_nms_per_rad == pytest.approx(0.01, rel=1e-4)
    # 20 samples, the documented minimum, are fitted (whatever the fit of so few is worth)
    assert free_decay_fit(t[::25], th[::25], inertia_kgm2=j, gravity_torque_nm=mgl).time_s.size == 20


def test_theta_must_have_the_samples_of_t():
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(FitError, match="theta has 99 samples, t has 100") as exc:
        free_decay_fit(t, np.cos(t)[:-1], inertia_kgm2=J, gravity_torque_nm=MGL, source="decay.csv")
    assert str(exc.value).startswith("decay.csv: ")


def test_poor_fit_in_a_local_minimum_is_said_so():
    # from 0.3 rad the decay sticks after two half swings and the default start ends in a local
    # minimum that explains less than nothing (fit < 0 %): a result the fit cannot stand behind
    t = np.arange(0.0, 5.0, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.3, omega0=0.0)
    r = free_decay_fit(t, th, inertia_kgm2=J, gravity_torque_nm=MGL)
    assert r.fit_percent < 50.0  # the case under test
    assert len(r.warnings) == 1 and r.warnings[0].startswith("poor fit") and "initial_guess" in r.warnings[0]
    good = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    assert free_decay_fit(t, good, inertia_kgm2=J, gravity_torque_nm=MGL).warnings == ()


def test_standard_errors_are_the_gauss_newton_covariance_at_the_optimum():
    # σ² (JᵀJ)⁻¹, σ² = RSS/(n − 4), J the Jacobian of the simulated angle in (Fc, Fv, θ0, ω0), here by
    # central differences of the model (the fit's own Jacobian is least_squares' forward differences)
    t = np.arange(0.0, 5.0, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    meas = th + 1e-3 * np.random.default_rng(3).standard_normal(t.size)
    r = free_decay_fit(t, meas, inertia_kgm2=J, gravity_torque_nm=MGL)
    x = np.array([r.coulomb_nm, r.viscous_nms_per_rad, r.initial_angle_rad, r.initial_velocity_rad_per_s])

    def sim(p):
        return _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=p[0], viscous=p[1], theta0=p[2], omega0=p[3])

    jac = np.empty((t.size, 4))
    for i in range(4):
        h = 1e-6 * max(abs(x[i]), 1e-2)
        e = np.zeros(4)
        e[i] = h
        jac[:, i] = (sim(x + e) - sim(x - e)) / (2 * h)
    resid = sim(x) - meas
    std = np.sqrt(np.diag(float(resid @ resid) / (t.size - 4) * np.linalg.inv(jac.T @ jac)))
    assert r.coulomb_std_nm == pytest.approx(std[0], rel=0.02)
    assert r.viscous_std_nms_per_rad == pytest.approx(std[1], rel=0.02)


@pytest.mark.parametrize("seed", [2, 3])
def test_friction_is_held_at_zero_not_below(seed):
    # no Coulomb friction and noise: the unconstrained optimum has Fc < 0 on these seeds; the fit is
    # bounded at Fc >= 0 (the docstring), so it ends at the bound
    t = np.arange(0.0, 5.0, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=0.0, viscous=FV, theta0=0.8, omega0=0.0)
    meas = th + 3e-3 * np.random.default_rng(seed).standard_normal(t.size)
    r = free_decay_fit(t, meas, inertia_kgm2=J, gravity_torque_nm=MGL,
                       initial_guess={"coulomb_nm": 0.0, "viscous_nms_per_rad": FV})
    assert 0.0 <= r.coulomb_nm < 1e-5 and r.viscous_nms_per_rad == pytest.approx(FV, rel=0.01)


def test_a_record_shorter_than_two_half_swings_still_gets_start_values():
    # 0.3 s from rest: one peak of |θ| at most, so no loss to measure; positive start values all the same
    t = np.arange(0.0, 0.3, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    fc, fv = _decay_guess(t, th, J, MGL)
    assert fc > 0 and fv > 0 and math.isfinite(fc + fv)


# The start-value stage on its own. References: (a) scaling J, mgl, Fc and Fv by the same s leaves
# J θ'' = −mgl sin θ − Fv θ' − Fc sign(θ') and so θ(t) unchanged, so the start values of one record scale
# by s (dimensional consistency: the friction torques' starts are in units of the gravity torque);
# (b) with no loss to measure the start is a lightly damped pendulum that swings: it can leave its
# largest angle (Fc0 < mgl sin |θ|max) and oscillates (ζ0 = Fv0 / (2 sqrt(J mgl)) < 1);
# (c) the start model loses the first half swing's amplitude as the record does (each friction half of
# the loss, small angles: the Coulomb step 2 Fc0/mgl and the viscous factor exp(−π ζ0) together to
# within the product of the two halves' second-order terms, 2 % of the loss at a 10 % loss);
# (d) the initial-state start is the record's own state at t[0]: a quadratic through the first
# max(5, n // 200) samples, whose error on a smooth decay is O(θ''' T²) in the rate and O(θ''' T³) in
# the angle (T the window's length).


class _Stop(Exception):
    pass


def _x0(monkeypatch, t, th):
    """The optimiser's start vector (Fc, Fv, θ0, ω0) for the record, without running the fit."""
    seen = []

    def capture(fun, x0, **kw):
        seen.append(np.array(x0, dtype=float))
        raise _Stop

    monkeypatch.setattr("workbench.ident.free_decay.scipy.optimize.least_squares", capture)
    with pytest.raises(_Stop):
        free_decay_fit(t, th, inertia_kgm2=J, gravity_torque_nm=MGL)
    return seen[0]


@pytest.mark.parametrize("duration_s", [0.3, 6.0])  # one peak only (the fallback), and a whole decay
def test_start_values_scale_with_the_pendulum(duration_s):
    t = np.arange(0.0, duration_s, 0.01)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    base = np.array(_decay_guess(t, th, J, MGL))
    for s in (0.25, 4.0):
        np.testing.assert_allclose(_decay_guess(t, th, s * J, s * MGL), s * base, rtol=1e-12)


def test_with_no_loss_to_measure_the_start_is_a_swinging_lightly_damped_pendulum():
    t = np.arange(0.0, 0.3, 0.01)  # 0.3 s from rest at 0.8 rad: one peak of |θ| (period 0.82 s)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    fc, fv = _decay_guess(t, th, J, MGL)
    assert 0 < fc < MGL * math.sin(np.max(np.abs(th)))
    assert 0 < fv / (2 * math.sqrt(J * MGL)) < 1


@pytest.mark.parametrize("fc, fv", [(0.01, 0.0), (0.0, 0.02), (0.005, 0.01)])
def test_the_start_model_loses_the_first_half_swings_amplitude(fc, fv):
    t = np.arange(0.0, 3.0, 1e-3)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=fc, viscous=fv, theta0=0.05, omega0=0.0)
    fc0, fv0 = _decay_guess(t, th, J, MGL)
    # the start model released from the record's first turning point reaches (about) its second one
    a = _turning_points(th)
    start = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=fc0, viscous=fv0, theta0=a[0], omega0=0.0)
    loss = abs(a[0]) - abs(a[1])
    assert 0.02 * abs(a[0]) < loss < 0.2 * abs(a[0])  # 2-20 % per half swing: a measurable loss
    assert abs(abs(_turning_points(start)[0]) - abs(a[1])) < 0.02 * loss


@pytest.mark.parametrize("theta0, omega0", [(0.2, 2.0), (-0.5, 0.0), (0.0, -3.0)])
def test_the_initial_state_start_is_the_records_state_at_its_first_sample(monkeypatch, theta0, omega0):
    t = 3.0 + np.arange(2000) * 5e-3  # a clock not at 0; n // 200 = 10 samples, T = 0.045 s
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=theta0, omega0=omega0)
    x0 = _x0(monkeypatch, t, th)
    np.testing.assert_allclose(x0[:2], _decay_guess(t, th, J, MGL), rtol=1e-12)
    # |θ'''| <= ω_n² |θ'| + ... ~ 60 ω_n³ |θ|max ~ 1e3 rad/s³ bounds: angle 1e-4 rad, rate 0.05 rad/s; one
    # sample's shift of the origin moves the angle by ω0·dt + θ''dt²/2 (>= 1e-3 rad here)
    assert abs(x0[2] - theta0) < 1e-4
    assert abs(x0[3] - omega0) < 0.05


@pytest.mark.parametrize("n", [20, 500])  # the documented minimum and test_physical's length
def test_standard_errors_use_the_residual_variance_on_n_minus_4_degrees_of_freedom(monkeypatch, n):
    # the docstring's σ²(JᵀJ)⁻¹ with J the fit's own Jacobian at the optimum and σ² = RSS/(n − 4) (four
    # parameters): exact to rounding with the optimiser's own J (the test above checks J itself, to 2 %)
    seen = []
    real = optimize.least_squares

    def keep(*args, **kw):
        seen.append(real(*args, **kw))
        return seen[-1]

    monkeypatch.setattr("workbench.ident.free_decay.scipy.optimize.least_squares", keep)
    t = np.linspace(0.0, 5.0, n)
    th = _pendulum_decay(t, inertia=J, mgl=MGL, coulomb=FC, viscous=FV, theta0=0.8, omega0=0.0)
    meas = th + 1e-3 * np.random.default_rng(7).standard_normal(n)
    r = free_decay_fit(t, meas, inertia_kgm2=J, gravity_torque_nm=MGL,
                       initial_guess={"coulomb_nm": FC, "viscous_nms_per_rad": FV})
    res = seen[-1]
    resid = r.theta_fitted - meas
    std = np.sqrt(np.diag(float(resid @ resid) / (n - 4) * np.linalg.inv(res.jac.T @ res.jac)))
    assert r.coulomb_std_nm == pytest.approx(std[0], rel=1e-9)
    assert r.viscous_std_nms_per_rad == pytest.approx(std[1], rel=1e-9)
