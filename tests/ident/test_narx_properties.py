"""Properties of the NARX fit (workbench.ident.narx), for mutation testing.

References, one per test (the module's docstrings unless said):

* the candidate set: ``ylag``/``xlag`` are the largest output/input lags of the candidate terms (term codes
  1000 + lag for y, 2000 + lag for u), on a second-order linear system,
  y[k] = 1.5 y[k−1] − 0.7 y[k−2] + 0.1 u[k−1], whose best model would use y[k−2] if it were a candidate;
* code 0 is the constant factor 1 (sysidentpy pads a term's codes with 0), so a term with a 0 among its
  codes is the product of the others;
* a diverging free run: once |w| passes 1e12 "the rest is meaningless" and is NaN; before it the recursion
  written out (w[k] = 2 w[k−1] + x[k−1] from rest on x = 1: w[k] = 2^k − 1, exact in floats);
* the summary's ``fit_percent`` is the held-out free run scored after ``init_window`` samples, "what
  validate's default init window leaves out": :func:`workbench.ident.validate.default_init_window`
  (10 × the largest lag, at most a quarter of the record) and :func:`~workbench.ident.validate.validate`'s fit;
* the refinement is kept only when the held-out fit gains by more than _TOLERANCE points, so from an exact
  least-squares model (noise-free data of a model in the candidate set) it is not kept;
* ``_prune`` drops the friction channels no term uses and renumbers the codes: the free run is unchanged;
* friction spans are whole numbers >= 1 (m = 1 was tried on the knee); a saved model's channel needs a whole
  span >= 1 and a finite eps > 0, else a one-line FitError; an unknown term code is named in its refusal.
"""

import math

import numpy as np
import pytest
import scipy.signal

from workbench.data import make_record
from workbench.errors import FitError
from workbench.ident.narx import NarxModel, _fast_simulator, _prune, fit_narx, simulate_narx
from workbench.ident.validate import default_init_window, validate


def _second_order(n, seed=0):
    u = np.random.default_rng(seed).standard_normal(n)
    return u, scipy.signal.lfilter([0, 0.1], [1, -1.5, 0.7], u)


def test_no_term_lags_beyond_ylag_and_xlag():
    u, y = _second_order(3000)
    model, summary = fit_narx(u[:2000], y[:2000], dt_s=1e-3, u_val=u[2000:], y_val=y[2000:], ylag=1, xlag=2,
                              degree=1, max_terms=4, friction_spans=(), refine=False)
    codes = [c for term in model.terms for c in term]
    assert codes and all(1000 < c <= 1001 or 2000 < c <= 2002 for c in codes), model.terms
    # with y[k−2] among the candidates the same data give an exact model
    exact, s2 = fit_narx(u[:2000], y[:2000], dt_s=1e-3, u_val=u[2000:], y_val=y[2000:], ylag=2, xlag=2,
                         degree=1, max_terms=4, friction_spans=(), refine=False)
    assert 1002 in [c for term in exact.terms for c in term] and s2["fit_percent"] > 99.0 > summary["fit_percent"]


def _dict(terms, coefficients, friction=()):
    return dict(terms=terms, coefficients=coefficients, u_offset=0.0, y_offset=0.0, u_scale=1.0, y_scale=1.0,
                friction=[dict(span=m, eps=e) for m, e in friction])


def test_code_zero_is_the_factor_one_wherever_it_stands():
    x = np.random.default_rng(1).standard_normal(200)
    padded = simulate_narx(_dict([[0, 2001], [1001, 0], [0]], [0.3, 0.8, 0.1]), x)
    plain = simulate_narx(_dict([[2001], [1001], [0]], [0.3, 0.8, 0.1]), x)
    assert np.array_equal(padded, plain) and np.ptp(plain) > 0


def test_a_diverging_free_run_is_nan_from_where_it_passes_1e12():
    model = _dict([[1001], [2001]], [2.0, 1.0])
    w = simulate_narx(model, np.ones(60))
    k = np.arange(40)
    assert np.array_equal(w[:40], 2.0 ** k - 1)  # 2^39 − 1 < 1e12 < 2^40 − 1
    assert np.all(np.isnan(w[40:]))
    nm = NarxModel(terms=((1001,), (2001,)), coefficients=np.array([2.0, 1.0]), ylag=1, xlag=(1,), degree=1,
                   u_offset=0.0, y_offset=0.0, u_scale=1.0, y_scale=1.0, dt_s=1e-3)
    fast = _fast_simulator(nm)(nm.coefficients, np.ones(60))  # the refinement's compiled run: the same
    assert np.array_equal(fast[:40], w[:40]) and np.all(np.isnan(fast[40:]))


@pytest.mark.parametrize("n_val", [60, 1000])  # 60 // 4 = 15 < 10 × 2 (the cap), and 1000 // 4 > 20
def test_summary_fit_is_validates_after_its_default_init_window(n_val):
    u, y = _second_order(1000 + n_val, seed=2)
    y = y + 0.02 * np.std(y) * np.random.default_rng(3).standard_normal(y.size)
    model, s = fit_narx(u[:1000], y[:1000], dt_s=1e-3, u_val=u[1000:], y_val=y[1000:], ylag=2, xlag=1, nk=1,
                        degree=1, max_terms=3, friction_spans=(), refine=False)
    rec = make_record(np.arange(n_val) * 1e-3, {"u": u[1000:], "y": y[1000:]})
    saved = dict(model="narx", input="u", output="y", intersample="zoh", **model.to_dict())
    assert s["init_window"] == default_init_window(saved, rec) == min(20, n_val // 4)
    assert s["fit_percent"] == pytest.approx(validate(saved, rec).fit_percent, abs=1e-9)


def test_refinement_of_an_exact_model_on_a_short_record_is_not_kept():
    # 80 samples at lags up to 3: the refinement's start-up skip is a quarter of them (20 < 10 × 3)
    u = np.random.default_rng(4).standard_normal(160)
    y = scipy.signal.lfilter([0, 0, 0, 0.2], [1, -1.2, 0.5, -0.1], u)
    opts = dict(dt_s=1e-3, u_val=u[80:], y_val=y[80:], ylag=3, xlag=1, nk=3, degree=1, max_terms=5,
                friction_spans=())
    ls, s_ls = fit_narx(u[:80], y[:80], refine=False, **opts)
    oe, s_oe = fit_narx(u[:80], y[:80], refine=True, **opts)
    assert s_ls["fit_percent"] > 99.9 and not s_oe["refined"]
    assert s_oe["fit_percent_before_refinement"] == pytest.approx(s_ls["fit_percent"], abs=1e-9)
    assert oe.terms == ls.terms and np.array_equal(oe.coefficients, ls.coefficients)


def test_pruning_drops_unused_channels_and_keeps_the_free_run():
    fr = ((2, 0.3), (4, 0.5), (8, 0.7))
    m = NarxModel(terms=((1001,), (1002,), (2003,), (4001,), (4002, 2003), (5003,)),
                  coefficients=np.array([1.4, -0.55, 0.3, -0.1, 0.05, 0.02]), ylag=2, xlag=(3,), degree=2,
                  u_offset=0.1, y_offset=-0.2, u_scale=2.0, y_scale=3.0, dt_s=1e-3, friction=fr)
    p = _prune(m)
    assert p.friction == fr[1:]
    assert p.terms == ((1001,), (1002,), (2003,), (3001,), (3002, 2003), (4003,))
    x = np.random.default_rng(5).standard_normal(1500)
    ref = simulate_narx(m, x)
    assert np.max(np.abs(simulate_narx(p, x) - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_a_friction_span_of_one_sample_is_accepted():
    u, y = _second_order(1200, seed=6)
    model, s = fit_narx(u, y, dt_s=1e-3, ylag=2, xlag=1, nk=1, degree=1, max_terms=4, friction_spans=(1,),
                        refine=False, criterion="aic")
    w = (y - y.mean()) / y.std()
    assert all(m == 1 and e == pytest.approx(0.2 * np.std(w[1:] - w[:-1]), rel=1e-12) for m, e in model.friction)


@pytest.mark.parametrize("channel", [dict(span=2.5, eps=0.3), dict(span=0, eps=0.3), dict(span=True, eps=0.3),
                                     dict(span=2, eps=0.0), dict(span=2, eps=-0.1), dict(span=2, eps=math.nan),
                                     dict(span=2, eps=math.inf)])
def test_a_bad_saved_friction_channel_is_refused(channel):
    model = _dict([[1001], [3001]], [0.5, 0.1])
    model["friction"] = [channel]
    with pytest.raises(FitError, match="friction channel needs a whole span"):
        simulate_narx(model, np.ones(10))


def test_good_saved_friction_channels_simulate():
    model = _dict([[1001], [3001], [2001]], [0.5, 0.1, 1.0])
    for span in (1, np.int64(3)):
        model["friction"] = [dict(span=span, eps=0.3)]
        assert np.all(np.isfinite(simulate_narx(model, np.ones(10))))


def test_an_unknown_term_code_is_named_in_its_refusal():
    with pytest.raises(FitError, match="term code 3001 is not an output"):
        simulate_narx(_dict([[1001], [3001]], [0.5, 0.1]), np.ones(10))  # no friction channel to name


def test_a_bad_degree_is_refused_by_its_option_name():
    u, y = _second_order(500)
    with pytest.raises(FitError, match="--degree must be a whole number >= 1"):
        fit_narx(u, y, dt_s=1e-3, degree=0, criterion="aic")


@pytest.mark.parametrize("which", ["input", "output"])
def test_a_constant_signal_is_refused_as_no_excitation(which):
    # u ≡ 0 made every input regressor zero: FROLS ranked them at max_terms = 40 and its least
    # squares died on a zero pivot (LinAlgError, a traceback in the CLI); now a one-line FitError
    rng = np.random.default_rng(0)
    n = 3000
    y, e = np.zeros(n), rng.standard_normal(n)
    for k in range(2, n):
        y[k] = 1.5 * y[k - 1] - 0.7 * y[k - 2] + e[k]
    u = rng.standard_normal(n)
    if which == "input":
        u = np.zeros(n)
    else:
        y = np.full(n, 0.25)
    with pytest.raises(FitError, match=f"no excitation: the estimation {which} is constant"):
        fit_narx(u, y, dt_s=1e-3, max_terms=40, criterion="aic", friction_spans=())
