"""Properties of the NARX fit (workbench.ident.narx), for mutation testing.

Reference: the docstring's candidate set — ``ylag``/``xlag`` are the largest output/input lags of the
candidate terms (term codes 1000 + lag for y, 2000 + lag for u) — on a second-order linear system,
y[k] = 1.5 y[k−1] − 0.7 y[k−2] + 0.1 u[k−1], whose best model would use y[k−2] if it were a candidate.
"""

import numpy as np
import scipy.signal

from workbench.ident.narx import fit_narx


def test_no_term_lags_beyond_ylag_and_xlag():
    rng = np.random.default_rng(0)
    u = rng.standard_normal(3000)
    y = scipy.signal.lfilter([0, 0.1], [1, -1.5, 0.7], u)
    model, summary = fit_narx(u[:2000], y[:2000], dt_s=1e-3, u_val=u[2000:], y_val=y[2000:], ylag=1, xlag=2,
                              degree=1, max_terms=4, friction_spans=(), refine=False)
    codes = [c for term in model.terms for c in term]
    assert codes and all(1000 < c <= 1001 or 2000 < c <= 2002 for c in codes), model.terms
    # with y[k−2] among the candidates the same data give an exact model
    exact, s2 = fit_narx(u[:2000], y[:2000], dt_s=1e-3, u_val=u[2000:], y_val=y[2000:], ylag=2, xlag=2,
                         degree=1, max_terms=4, friction_spans=(), refine=False)
    assert 1002 in [c for term in exact.terms for c in term] and s2["fit_percent"] > 99.0 > summary["fit_percent"]
