"""Polynomial NARX (workbench.ident.narx): sysidentpy's FROLS, our free-run simulator, identify + validate."""

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.data import make_record
from workbench.ident.identify import _with_context, identify_arx, identify_narx
from workbench.ident.narx import fit_narx, simulate_narx
from workbench.ident.validate import validate

DT = 1e-3


def _system(u):
    """y[k] = 1.2 y[k-1] - 0.5 y[k-2] + 0.4 u[k-3] + 0.3 u[k-3]^2 - 0.2 y[k-1] u[k-3] + 0.1 (a quadratic NARX)."""
    y = np.zeros(u.size)
    for k in range(3, u.size):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.4 * u[k - 3] + 0.3 * u[k - 3] ** 2 - 0.2 * y[k - 1] * u[k - 3] + 0.1
    return y


def _record(seed, n=6000):
    u = np.random.default_rng(seed).uniform(-1, 1, n)
    return make_record(np.arange(n) * DT, {"u": u, "y": _system(u)})


def test_free_run_simulation_matches_sysidentpy():
    # reference: sysidentpy's own free-run predict of the FROLS model it fitted
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    rec = _record(0, 3000)
    u, y = np.asarray(rec.u), np.asarray(rec.y)
    m = FROLS(ylag=2, xlag=[3, 4], order_selection=False, n_terms=6, estimator=LeastSquares(),
              basis_function=Polynomial(degree=2), model_type="NARMAX")
    m.fit(X=u[:, None], y=y[:, None])
    u2 = np.random.default_rng(1).uniform(-1, 1, 800)
    ref = m.predict(X=u2[:, None], y=np.zeros((m.max_lag, 1))).ravel()
    ours = simulate_narx(dict(terms=[[int(c) for c in row if c != 0] or [0] for row in m.final_model],
                              coefficients=m.theta.ravel().tolist(), u_offset=0.0, y_offset=0.0, u_scale=1.0,
                              y_scale=1.0), u2)
    # sysidentpy holds the first max_lag outputs at the given initial values, we simulate them from
    # rest: the two free runs start apart and meet once that start has decayed
    assert np.max(np.abs(ours[200:] - ref[200:])) < 1e-9 * np.max(np.abs(ref))


def test_narx_recovers_a_quadratic_system_that_arx_cannot():
    tr, te = _record(2), _record(3)
    narx = _with_context(identify_narx(tr, ylag=2, xlag=2, max_terms=8), tr)
    assert narx.values["nk"] == 3  # the delay, from the FIR fit
    v = validate(narx, te)
    assert v.fit_percent > 99.9  # noise-free: the right terms and coefficients
    lin = validate(_with_context(identify_arx(tr), tr), te)
    assert lin.fit_percent < v.fit_percent - 5


@pytest.mark.parametrize("criterion", ["aic", "bic"])
def test_information_criteria_keep_the_true_terms(criterion):
    rec = _record(4)
    u, y = np.asarray(rec.u), np.asarray(rec.y)
    m, s = fit_narx(u[:4500], y[:4500], dt_s=DT, u_val=u[4500:], y_val=y[4500:], ylag=2, xlag=2, max_terms=10,
                    criterion=criterion)
    # the 6 true terms (constant included) explain everything; the criterion stops at or just after them
    assert 6 <= s["n_terms"] <= 8
    assert s["fit_percent"] > 99.9


def test_cli_identify_then_validate_narx(tmp_path, capsys):
    rec = _record(5)
    path = tmp_path / "nl.csv"
    path.write_text("time,u,y\n" + "".join(f"{float(t)!r},{float(a)!r},{float(b)!r}\n"
                                          for t, a, b in zip(rec.t, rec.u, rec.y)))
    other = tmp_path / "nl2.csv"
    rec2 = _record(6)
    other.write_text("time,u,y\n" + "".join(f"{float(t)!r},{float(a)!r},{float(b)!r}\n"
                                           for t, a, b in zip(rec2.t, rec2.u, rec2.y)))
    model = tmp_path / "narx.json"
    assert main(["identify", str(path), "--model", "narx", "--ylag", "2", "--xlag", "2", "--max-terms", "8",
                 "--json", str(model)]) == 0
    saved = json.loads(model.read_text())
    assert saved["model"] == "narx" and len(saved["terms"]) == len(saved["coefficients"]) == saved["n_terms"]
    out = tmp_path / "v.json"
    assert main(["validate", str(model), str(other), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["fit_percent"] > 99.9
    capsys.readouterr()
    assert main(["identify", str(path), "--model", "arx", "--ylag", "2"]) == 2
    assert "apply to the narx model" in capsys.readouterr().err
