"""Tests for workbench.ident.arx against exactly known ARX systems and sysidentpy."""

import control
import numpy as np
import pytest
import scipy.signal

import workbench.ident.arx as arx_module
from workbench import synth
from workbench.data import make_record
from workbench.errors import DataError, FitError
from workbench.ident.arx import (
    ArxModel,
    ArxSelection,
    arx,
    arx_select,
    fit_percent,
    residual_tests,
    split_periods,
)
from workbench.params import retuned_build

DT = 1e-3

# Stable test systems A(q) y = q^-nk B(q) u + e: (a, b, nk).
SYSTEMS = {
    "2-2-3": ([1.0, -1.5, 0.7], [0.5, 0.25], 3),  # poles |p| = 0.84
    "1-1-0": ([1.0, -0.8], [2.0], 0),
    "3-2-1": ([1.0, -1.2, 0.5, -0.1], [1.0, -0.4], 1),  # |p| = 0.68, 0.38
    "2-3-7": ([1.0, -1.5, 0.7], [0.3, 0.6, -0.2], 7),
}


def simulate_arx(a, b, nk, n, *, noise_std=0.0, seed=0, input_filter=None):
    """Reference data: y = q^-nk B/A u + 1/A e by lfilter, i.e. A y = q^-nk B u + e exactly."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    if input_filter is not None:
        u = scipy.signal.lfilter(*input_filter, u)
    e = noise_std * rng.standard_normal(n)
    bd = np.r_[np.zeros(nk), b]
    y = scipy.signal.lfilter(bd, a, u) + scipy.signal.lfilter([1.0], a, e)
    return u, y, e


def true_model(a, b, nk):
    na, nb = len(a) - 1, len(b)
    return ArxModel(na=na, nb=nb, nk=nk, a=np.array(a, float), b=np.array(b, float), dt_s=DT,
                    noise_var=0.0, cov=np.zeros((na + nb, na + nb)), n_samples=0)


# --------------------------------------------------------------------------- (a) estimation


@pytest.mark.parametrize("name", SYSTEMS)
def test_noise_free_recovery_is_exact(name):
    a, b, nk = SYSTEMS[name]
    u, y, _ = simulate_arx(a, b, nk, 2000)
    m = arx(u, y, na=len(a) - 1, nb=len(b), nk=nk, dt_s=DT)
    np.testing.assert_allclose(m.a, a, rtol=0, atol=1e-10)
    np.testing.assert_allclose(m.b, b, rtol=0, atol=1e-10)
    assert m.n_samples == 2000 - max(len(a) - 1, nk + len(b) - 1)
    assert m.noise_var < 1e-25


@pytest.mark.parametrize("name", SYSTEMS)
def test_noisy_recovery_within_covariance(name):
    a, b, nk = SYSTEMS[name]
    sigma = 0.3
    u, y, _ = simulate_arx(a, b, nk, 4000, noise_std=sigma, seed=2)
    m = arx(u, y, na=len(a) - 1, nb=len(b), nk=nk, dt_s=DT)
    truth = np.r_[a[1:], b]
    # White equation noise: LS is unbiased with covariance sigma^2 (Phi'Phi)^-1.
    assert np.all(np.abs(m.params - truth) < 3 * m.std)
    # noise_var is chi-square with ~4000 dof: relative sd 2.2 %, so 10 % is > 4 sd.
    assert m.noise_var == pytest.approx(sigma**2, rel=0.1)
    np.testing.assert_allclose(m.cov, m.cov.T, rtol=1e-12)


def test_covariance_matches_monte_carlo():
    a, b, nk = SYSTEMS["2-2-3"]
    u, y0, _ = simulate_arx(a, b, nk, 1000)
    rng = np.random.default_rng(9)
    est, covs = [], []
    for _ in range(200):
        # Same input, fresh equation noise: the spread of the estimates is what cov claims.
        y = y0 + scipy.signal.lfilter([1.0], a, 0.5 * rng.standard_normal(u.size))
        m = arx(u, y, na=2, nb=2, nk=nk, dt_s=DT)
        est.append(m.params)
        covs.append(m.cov)
    # 200 samples: the sample sd is within ~10 % (2 sd of sqrt(1/(2*200))) -> allow 20 %.
    np.testing.assert_allclose(np.std(est, axis=0), np.sqrt(np.diag(np.mean(covs, axis=0))), rtol=0.2)


# --------------------------------------------------------------------------- (b) sysidentpy


@pytest.mark.parametrize("name", ["2-2-3", "3-2-1", "2-3-7"])
def test_matches_sysidentpy_least_squares(name):
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    a, b, nk = SYSTEMS[name]
    na, nb = len(a) - 1, len(b)
    u, y, _ = simulate_arx(a, b, nk, 3000, noise_std=0.2, seed=4)
    ours = arx(u, y, na=na, nb=nb, nk=nk, dt_s=DT)
    # sysidentpy: y(k) = sum theta_i * regressor_i, regressors y(k-1..k-na) (codes
    # 1001..) and x1(k-nk..k-nk-nb+1) (codes 2000+lag), same rows k >= max lag.
    # With n_terms = na + nb, FROLS keeps exactly those and drops its constant term.
    ref = FROLS(ylag=list(range(1, na + 1)), xlag=list(range(nk, nk + nb)), order_selection=False,
                n_terms=na + nb, estimator=LeastSquares(), basis_function=Polynomial(degree=1))
    ref.fit(X=u.reshape(-1, 1), y=y.reshape(-1, 1))
    codes = ref.final_model[:, 0].tolist()
    theta = dict(zip(codes, np.ravel(ref.theta)))
    assert sorted(codes) == [1000 + i for i in range(1, na + 1)] + [2000 + nk + j for j in range(nb)]
    a_ref = [-theta[1000 + i] for i in range(1, na + 1)]  # its y(k-i) coefficient is -a_i
    b_ref = [theta[2000 + nk + j] for j in range(nb)]
    np.testing.assert_allclose(ours.a[1:], a_ref, rtol=1e-8)
    np.testing.assert_allclose(ours.b, b_ref, rtol=1e-8)


# --------------------------------------------------------------------------- model methods


@pytest.mark.parametrize("name", SYSTEMS)
def test_predict_simulate_and_transfer_function(name):
    a, b, nk = SYSTEMS[name]
    na = len(a) - 1
    u, y, e = simulate_arx(a, b, nk, 500, noise_std=0.1, seed=1)
    m = true_model(a, b, nk)
    start = max(na, nk + len(b) - 1)
    # A y = B u + e exactly, so the one-step error of the true model is e itself.
    np.testing.assert_allclose((y - m.predict(u, y))[start:], e[start:], atol=1e-12)
    y_clean = y - scipy.signal.lfilter([1.0], a, e)
    np.testing.assert_allclose(m.simulate(u), y_clean, atol=1e-12)
    # Starting from the first na (noise-free) outputs continues the same trajectory.
    np.testing.assert_allclose(m.simulate(u, y0=y_clean[:na]), y_clean, atol=1e-12)
    # python-control on the transfer function gives the same simulation...
    tf = m.to_tf()
    assert tf.dt == DT
    resp = control.forced_response(tf, np.arange(u.size) * DT, u)
    np.testing.assert_allclose(np.ravel(resp.outputs), y_clean, atol=1e-10)
    # ...and the frequency response is q^-nk B(q)/A(q) at q = exp(j w dt) by polyval.
    f = np.array([0.0, 12.5, 100.0, 499.0])
    zinv = np.exp(-2j * np.pi * f * DT)
    h_ref = zinv**nk * np.polyval(b[::-1], zinv) / np.polyval(a[::-1], zinv)
    np.testing.assert_allclose(m.frequency_response(f), h_ref, rtol=1e-12)
    np.testing.assert_allclose(np.ravel(tf(np.exp(2j * np.pi * f * DT))), h_ref, rtol=1e-9)


def test_simulate_fits_initial_state():
    a, b, nk = SYSTEMS["2-3-7"]
    u, y, _ = simulate_arx(a, b, nk, 1500)
    m = true_model(a, b, nk)
    tail_u, tail_y = u[1000:], y[1000:]  # mid-trajectory: the state at the cut is unknown
    from_rest = m.simulate(tail_u)
    assert fit_percent(tail_y, from_rest) < 99.0  # the start-up transient costs
    np.testing.assert_allclose(m.simulate(tail_u, fit_initial_to=tail_y), tail_y, atol=1e-10)


# --------------------------------------------------------------------------- (c) selection


def test_bic_picks_true_structure_and_criteria_formulas():
    a, b, nk = SYSTEMS["2-2-3"]
    u, y, _ = simulate_arx(a, b, nk, 3000, noise_std=0.3, seed=5)
    u_v, y_v, _ = simulate_arx(a, b, nk, 2000, noise_std=0.3, seed=6)
    sel = arx_select(u, y, dt_s=DT, na=range(1, 5), nb=range(1, 5), nk=range(0, 7), criterion="bic",
                     u_val=u_v, y_val=y_v)
    assert isinstance(sel, ArxSelection) and sel.criterion == "bic"
    assert (sel.best.na, sel.best.nb, sel.best.nk) == (2, 2, 3)
    assert len(sel.table) == 4 * 4 * 7
    assert {"na", "nb", "nk", "aic", "bic", "fpe", "val_fit_percent"} <= set(sel.table.columns)
    # Independent reference for one row: arx() on the common rows k >= 4 + 6 - 1 = 9.
    row = sel.table.query("na == 3 and nb == 2 and nk == 5").iloc[0]
    lag = max(3, 5 + 2 - 1)
    ref = arx(u[9 - lag:], y[9 - lag:], na=3, nb=2, nk=5, dt_s=DT)
    n, d = ref.n_samples, 5
    assert n == sel.n_samples == 3000 - 9
    v = ref.noise_var * (n - d) / n
    # Ljung (1999) sec. 16.4: AIC = N ln V + 2d, BIC = N ln V + d ln N, FPE = V (1+d/N)/(1-d/N).
    assert row.loss == pytest.approx(v, rel=1e-9)
    assert row.aic == pytest.approx(n * np.log(v) + 2 * d, rel=1e-9)
    assert row.bic == pytest.approx(n * np.log(v) + d * np.log(n), rel=1e-9)
    assert row.fpe == pytest.approx(v * (1 + d / n) / (1 - d / n), rel=1e-9)
    # Validation fit: simulation from the fitted initial state, as simulate() does it.
    model = arx(u[9 - lag:], y[9 - lag:], na=3, nb=2, nk=5, dt_s=DT)
    assert row.val_fit_percent == pytest.approx(fit_percent(y_v, model.simulate(u_v, fit_initial_to=y_v)),
                                                abs=1e-8)
    # On validation, over-parametrised structures containing the true one tie with it
    # (within noise); the true structure is within 0.1 point of the best.
    true_fit = sel.table.query("na == 2 and nb == 2 and nk == 3").val_fit_percent.iloc[0]
    assert true_fit > sel.table.val_fit_percent.max() - 0.1


def test_select_requires_validation_data_and_known_criterion():
    u, y, _ = simulate_arx(*SYSTEMS["1-1-0"], 300, noise_std=0.1)
    with pytest.raises(ValueError, match="validation"):
        arx_select(u, y, dt_s=DT, criterion="validation")
    with pytest.raises(ValueError, match="criterion"):
        arx_select(u, y, dt_s=DT, criterion="mdl")
    with pytest.raises(ValueError, match="na"):
        arx_select(u, y, dt_s=DT, na=[-1, 2])


# --------------------------------------------------------------------------- (d) residuals


def test_residual_tests_detect_undermodelling_and_wrong_delay():
    a, b, nk = SYSTEMS["2-2-3"]
    u, y, _ = simulate_arx(a, b, nk, 3000, noise_std=0.3, seed=8)
    good = residual_tests(arx(u, y, na=2, nb=2, nk=3, dt_s=DT), u, y)
    assert good.white and good.independent
    assert good.max_lag == 25 and good.autocorr.shape == (25,) and good.crosscorr.shape == (51,)
    assert good.bound == pytest.approx(2.5758 / np.sqrt(good.n_samples), rel=1e-4)  # 99 % normal
    under = residual_tests(arx(u, y, na=1, nb=2, nk=3, dt_s=DT), u, y)
    assert not under.white and under.whiteness_p < 1e-6
    late = residual_tests(arx(u, y, na=2, nb=2, nk=5, dt_s=DT), u, y)
    assert not late.independent and late.independence_p < 1e-6
    # The missed input terms u[k-3], u[k-4] show at lags 3 and 4 of the cross-correlation.
    peak_lags = late.crosscorr_lags[np.argsort(np.abs(late.crosscorr))[-2:]]
    assert set(peak_lags) == {3, 4}


def test_residual_correlations_against_direct_sums():
    a, b, nk = SYSTEMS["1-1-0"]
    u, y, _ = simulate_arx(a, b, nk, 800, noise_std=0.5, seed=3)
    m = arx(u, y, na=1, nb=1, nk=0, dt_s=DT)
    rt = residual_tests(m, u, y, max_lag=5)
    e = (y - m.predict(u, y))[1:]
    e = e - e.mean()
    v = u[1:] - u[1:].mean()
    # Reference: r_e(2) = sum e[k] e[k+2] / sum e^2; r_eu(3) = sum e[k+3] u[k] / (|e||u|).
    assert rt.autocorr[1] == pytest.approx(np.sum(e[:-2] * e[2:]) / np.sum(e * e), abs=1e-12)
    ref3 = np.sum(e[3:] * v[:-3]) / np.sqrt(np.sum(e * e) * np.sum(v * v))
    assert rt.crosscorr[5 + 3] == pytest.approx(ref3, abs=1e-12)


def test_residual_test_p_values_are_calibrated():
    # Under H0 (true model, white e, coloured input) each p-value is ~uniform, so
    # ~5 % of 100 runs fall below 0.05; binomial sd 2.2 %, so [0, 14 %] is > 4 sd wide.
    a, b, nk = SYSTEMS["2-2-3"]
    m = true_model(a, b, nk)
    low_white = low_indep = 0
    for seed in range(100):
        u, y, _ = simulate_arx(a, b, nk, 1000, noise_std=0.3, seed=100 + seed, input_filter=([1.0], [1.0, -0.7]))
        rt = residual_tests(m, u, y, max_lag=20)
        low_white += rt.whiteness_p < 0.05
        low_indep += rt.independence_p < 0.05
    assert low_white <= 14 and low_indep <= 14
    assert low_white + low_indep >= 2  # not degenerate (all p = 1)


# --------------------------------------------------------------------------- (e) fit


def test_fit_percent_reference_values():
    y = np.sin(np.linspace(0, 10, 200)) + 0.3
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full_like(y, y.mean())) == pytest.approx(0.0, abs=1e-12)
    # Halving the deviation from the mean halves the residual norm: fit = 50 %.
    assert fit_percent(y, y.mean() + 0.5 * (y - y.mean())) == pytest.approx(50.0, abs=1e-12)
    with pytest.raises(FitError, match="constant"):
        fit_percent(np.ones(10), np.zeros(10))


# --------------------------------------------------------------------------- (f) errors


@pytest.mark.parametrize(
    "case, match",
    [
        ("constant", "constant"),
        ("zero", "constant"),
        ("short", "equations"),
        ("nan", "non-finite"),
        ("collinear", "rank-deficient"),
    ],
)
def test_fit_errors_are_one_line(case, match):
    u, y, _ = simulate_arx(*SYSTEMS["2-2-3"], 200, noise_std=0.1)
    kwargs = dict(na=2, nb=2, nk=3, dt_s=DT)
    if case == "constant":
        u = np.full_like(u, 0.7)
    elif case == "zero":
        u = np.zeros_like(u)
    elif case == "short":
        u, y = u[:8], y[:8]  # 8 - 4 = 4 equations for 4 parameters
    elif case == "nan":
        y[50] = np.inf
    elif case == "collinear":
        # Noise-free ARX(1,1,0) data fitted with na=2, nb=2: A and B share any common
        # factor (1 + c q^-1), so the regression has an exact null direction.
        u, y, _ = simulate_arx(*SYSTEMS["1-1-0"], 200)
        kwargs = dict(na=2, nb=2, nk=0, dt_s=DT)
    with pytest.raises(FitError, match=match) as info:
        arx(u, y, **kwargs)
    assert "\n" not in str(info.value)
    if case in ("constant", "short"):
        with pytest.raises(FitError, match=match):
            arx_select(u, y, dt_s=DT, na=[2], nb=[2], nk=[3])


def test_bad_options_are_value_errors():
    u, y, _ = simulate_arx(*SYSTEMS["1-1-0"], 100, noise_std=0.1)
    for kwargs in (dict(na=-1, nb=1, nk=0), dict(na=1, nb=0, nk=0), dict(na=1, nb=1, nk=1.5)):
        with pytest.raises(ValueError):
            arx(u, y, dt_s=DT, **kwargs)
    with pytest.raises(ValueError, match="dt_s"):
        arx(u, y, na=1, nb=1, nk=0, dt_s=0.0)
    with pytest.raises(TypeError):
        arx(u, y, 1, 1, 0, DT)  # keyword-only


# --------------------------------------------------------------------------- records


def test_split_periods():
    n_per, p = 50, 6
    t = np.arange(n_per * p) * DT
    u = np.tile(np.sin(2 * np.pi * np.arange(n_per) / n_per), p)
    rec = make_record(t, {"u": u, "y": np.arange(t.size, dtype=float)}, period_samples=n_per, source="r.csv")
    s = split_periods(rec, estimation_periods=3)
    u_est, y_est, u_val, y_val = s  # unpacks like a 4-tuple
    np.testing.assert_array_equal(y_est, np.arange(50, 200))  # periods 2..4
    np.testing.assert_array_equal(y_val, np.arange(200, 300))
    assert u_est.size == 150 and u_val.size == 100
    with pytest.raises(DataError, match=r"^r\.csv: .*none for validation"):
        split_periods(rec, estimation_periods=5)
    with pytest.raises(DataError, match="period"):
        split_periods(make_record(t, {"u": u, "y": u}), estimation_periods=1)


def test_knee_prbs_record():
    rec = synth.prbs_record(retuned_build(), seed=0)
    s = split_periods(rec, estimation_periods=3, transient_periods=rec.meta["transient_periods"])
    # na, nb up to 6: with at most 4 poles the equation-error fit spends them on the
    # LVDT noise above the 174 Hz cable mode and validates at only ~77 %.
    # a grid around the answer keeps the validation stage fast (each candidate is simulated);
    # it still spans under- and over-modelling and delays from 5 to 11 samples
    sel = arx_select(s.u_est, s.y_est, dt_s=rec.dt_s, na=range(3, 7), nb=range(2, 7), nk=range(5, 12),
                     criterion="validation", u_val=s.u_val, y_val=s.y_val)
    fit = fit_percent(s.y_val, sel.best.simulate(s.u_val, fit_initial_to=s.y_val))
    assert fit > 90.0  # ~95 %, limited by friction, which ARX cannot represent
    # Delay: 7 ms = 7 samples of transport + 1 of the ZOH gives nk = 8 (BIC's pick);
    # the 4th-order plant's first ZOH Markov parameter is only 10 % of the largest,
    # so the validation fit may drop it and choose nk = 9.
    assert sel.best.nk in (8, 9)
    bic_pick = sel.table.loc[sel.table.bic.idxmin()]
    assert bic_pick.nk == 8


# --------------------------------------------------------------------------- long records


def _knee_prbs():
    from pathlib import Path

    from workbench.data import read_record

    return read_record(Path(__file__).resolve().parents[2] / "datasets" / "knee_prbs.csv")


def _blocked(monkeypatch):
    # every regression of the 12 276-sample record in blocks of 700 rows (the last one partial)
    monkeypatch.setattr(arx_module, "_BLOCKED_ABOVE", 500)
    monkeypatch.setattr(arx_module, "_BLOCK_ROWS", 700)
    monkeypatch.setattr(arx_module, "_FREE_CUT_ABOVE", 500)


def test_blocked_factorisation_matches_the_one_matrix_fit(monkeypatch):
    # TSQR gives the R of the stacked matrix up to signs and round-off (Golub & Van Loan,
    # Matrix Computations, 4th ed., sec. 5.2.4 and 5.6), so estimates agree to ~1e-13
    rec = _knee_prbs()
    u, y = np.asarray(rec.u), np.asarray(rec.y)
    ref = arx(u, y, na=4, nb=3, nk=7, dt_s=rec.dt_s)
    ref_sel = arx_select(u[1000:], y[1000:], dt_s=rec.dt_s, na=range(1, 5), nb=range(1, 4), nk=range(0, 10))
    _blocked(monkeypatch)
    m = arx(u, y, na=4, nb=3, nk=7, dt_s=rec.dt_s)
    sel = arx_select(u[1000:], y[1000:], dt_s=rec.dt_s, na=range(1, 5), nb=range(1, 4), nk=range(0, 10))
    assert m.n_samples == ref.n_samples
    np.testing.assert_allclose(m.params, ref.params, rtol=1e-10, atol=0)
    np.testing.assert_allclose(m.cov, ref.cov, rtol=1e-10, atol=1e-30)
    assert m.noise_var == pytest.approx(ref.noise_var, rel=1e-10)
    crit = ["loss", "aic", "bic", "fpe"]
    np.testing.assert_allclose(sel.table[crit].to_numpy(), ref_sel.table[crit].to_numpy(), rtol=1e-10)
    assert (sel.best.na, sel.best.nb, sel.best.nk) == (ref_sel.best.na, ref_sel.best.nb, ref_sel.best.nk)
    np.testing.assert_allclose(sel.best.params, ref_sel.best.params, rtol=1e-10, atol=1e-22)


def test_blocked_identification_matches_and_refits_candidates_from_the_grid(monkeypatch, capsys):
    from workbench.ident.identify import identify_arx

    rec = _knee_prbs()
    u, y = np.asarray(rec.u), np.asarray(rec.y)
    ref = identify_arx(rec).values
    assert capsys.readouterr().err == ""  # no progress bar unless asked
    _blocked(monkeypatch)
    got = identify_arx(rec, progress=True).values
    err = capsys.readouterr().err
    assert "ARX regression" in err and "ARX validation" in err
    assert (got["na"], got["nb"], got["nk"]) == (ref["na"], ref["nb"], ref["nk"])
    np.testing.assert_allclose(got["a"], ref["a"], rtol=1e-10)
    np.testing.assert_allclose(got["b"], ref["b"], rtol=1e-10)
    assert got["fit_percent"] == pytest.approx(ref["fit_percent"], abs=1e-9)
    # a candidate from the grid's factor (its columns plus the rows before the grid's common
    # start) is arx() on its own rows
    _, grid = arx_module._select(u, y, dt_s=rec.dt_s, na=range(1, 7), nb=range(1, 7), nk=range(0, 21),
                                 criterion="aic", u_val=None, y_val=None, progress=False)
    for na, nb, nk in [(6, 4, 9), (2, 1, 0), (1, 6, 20)]:
        a = arx_module._fit_from_grid(grid, u, y, na=na, nb=nb, nk=nk, dt=rec.dt_s)
        b = arx(u, y, na=na, nb=nb, nk=nk, dt_s=rec.dt_s)
        assert a.n_samples == b.n_samples
        np.testing.assert_allclose(a.params, b.params, rtol=1e-9, atol=1e-22)
        np.testing.assert_allclose(a.std, b.std, rtol=1e-9)


def test_blocked_rank_deficiency_is_the_same_error(monkeypatch):
    u = np.tile([1.0, -1.0], 400)  # period 2: u[k] = u[k-2], so nb = 3 is collinear
    y = scipy.signal.lfilter([0.5], [1.0, -0.5], u)
    with pytest.raises(FitError) as ref:
        arx(u, y, na=1, nb=3, nk=0, dt_s=DT)
    _blocked(monkeypatch)
    with pytest.raises(FitError) as got:
        arx(u, y, na=1, nb=3, nk=0, dt_s=DT)
    assert str(got.value) == str(ref.value) and "rank-deficient" in str(got.value)


def test_long_selection_never_forms_the_full_regression_matrix():
    # 300 000 samples and the identify grid: the regression matrix alone is 300 000 x 32
    # float64 = 77 MB (the one-matrix QR held it, its scaled copy and Q at once). In blocks
    # the traced peak is the data and a few blocks.
    import tracemalloc

    a, b, nk = SYSTEMS["2-2-3"]
    u, y, _ = simulate_arx(a, b, nk, 300_000, noise_std=0.1, seed=3)
    tracemalloc.start()
    try:
        sel = arx_select(u, y, dt_s=DT, na=range(1, 7), nb=range(1, 7), nk=range(0, 21), criterion="bic")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 25e6, f"peak {peak / 1e6:.0f} MB"
    assert (sel.best.na, sel.best.nb, sel.best.nk) == (2, 2, 3)
    np.testing.assert_allclose(sel.best.a, a, atol=5e-3)


def test_free_response_is_cut_before_subnormals():
    # the knee's slowest ARX poles (|p| = 0.96) reach 1e-308 after ~18 000 samples, and the
    # recursion then stays subnormal (each multiply ~100x slower); the cut response equals
    # the full one wherever it is kept, and the simulation equals the full computation
    rec = _knee_prbs()
    m = arx(rec.u, rec.y, na=6, nb=4, nk=9, dt_s=rec.dt_s)
    n = 60_000
    n_state = max(m.a.size, m.b_delayed.size) - 1
    full = scipy.signal.lfilter(m.b_delayed, m.a, np.zeros((n_state, n)), axis=-1, zi=np.eye(n_state))[0].T
    cut = arx_module._decaying_free_response(m.b_delayed, m.a, n_state, n)
    assert cut.shape[0] < 30_000
    np.testing.assert_allclose(cut, full[: cut.shape[0]], rtol=1e-12, atol=1e-300)
    assert np.all((cut == 0) | (np.abs(cut) >= np.finfo(float).tiny))  # no subnormal computed
    assert np.max(np.abs(full[cut.shape[0]:])) < 1e-190
    u = np.tile(np.asarray(rec.u), 5)[:n]
    y = np.tile(np.asarray(rec.y), 5)[:n]
    forced = scipy.signal.lfilter(m.b_delayed, m.a, u)
    zi = np.linalg.lstsq(full, y - forced, rcond=None)[0]
    np.testing.assert_allclose(m.simulate(u, fit_initial_to=y), forced + full @ zi, rtol=1e-9, atol=1e-12)



def test_long_residual_tests_sum_only_the_needed_lags(monkeypatch):
    # direct sums at the 4M + 2 lags used equal the full correlation (scipy.signal.correlate)
    rec = _knee_prbs()
    m = arx(rec.u, rec.y, na=6, nb=4, nk=9, dt_s=rec.dt_s)
    ref = residual_tests(m, rec.u, rec.y)
    monkeypatch.setattr(arx_module, "_BLOCKED_ABOVE", 500)
    got = residual_tests(m, rec.u, rec.y)
    for field in ("autocorr", "crosscorr"):
        np.testing.assert_allclose(getattr(got, field), getattr(ref, field), rtol=1e-9, atol=1e-12)
    assert got.whiteness_p == pytest.approx(ref.whiteness_p, rel=1e-6, abs=1e-300)
    assert got.independence_p == pytest.approx(ref.independence_p, rel=1e-6, abs=1e-300)
