"""LqgController for any delay estimate: through zero, below a sample, and refused below zero."""

import numpy as np
import pytest

from workbench.adaptive.self_tuning import SelfTuningLqg
from workbench.control.lqg import LqgController, report_lqg
from workbench.control.robustness import sine_reference
from workbench.params import reduce, retuned_build
from workbench.sim import knee_plant, simulate

DT = 1e-3


def lqg(delay_s, mode="predict"):
    p = retuned_build()
    return LqgController(report_lqg(p), dt_s=DT, delay_s=delay_s, torque_per_amp_nm=p.torque_per_amp_nm,
                         torque_limit_nm=p.torque_limit_nm, delay_compensation=mode)


def run(ctrl, duration_s=0.2):
    return simulate(knee_plant([retuned_build()]), ctrl, sine_reference(duration_s=duration_s), seed=1)


@pytest.mark.parametrize("mode", ["none", "aligned", "predict"])
def test_delay_swept_through_zero_gives_finite_torques_and_m0_is_the_design_without_delay(mode):
    no_delay = run(lqg(0.0, "none")).torque_nm
    for delay_s in (0.0, 0.3e-3, 0.49e-3, 0.51e-3, 0.8e-3, 1e-3, 1.5e-3, 3.7e-3, 12e-3):
        c = lqg(delay_s, mode)
        assert c.m == int(round(delay_s / DT))
        tau = run(c).torque_nm
        assert np.all(np.isfinite(tau)), delay_s
        if c.m == 0:  # below half a sample the delay rounds away: every mode is the design without delay
            np.testing.assert_array_equal(tau, no_delay)


@pytest.mark.parametrize("delay_s", [-0.6e-3, -2e-3, np.nan, np.inf])
def test_negative_or_non_finite_delay_refused_with_a_message(delay_s):
    with pytest.raises(ValueError, match="delay_s must be a finite number >= 0"):
        lqg(delay_s)


class _Fixed:
    """An online estimator stub: returns the next model of a list at every check."""

    def __init__(self, models):
        self.models, self.i = models, 0

    def update(self, u, y):
        pass


def test_self_tuning_survives_delay_estimates_through_and_below_zero():
    # the SOPDT's fractional delay can come out below zero on a short true delay; before the fix
    # the retune built LqgController(m = -1) and died in np.stack of an empty list
    p = retuned_build()
    nominal = reduce(p).sopdt()
    delays = [3e-3, 1e-3, 0.4e-3, 0.0, -0.4e-3, -1e-3, -3e-3, 2e-3]
    models = [nominal.__class__(b0=nominal.b0 * 1.2 ** (i + 1), a1=nominal.a1, a0=nominal.a0, delay_s=d)
              for i, d in enumerate(delays)]

    def read(est):
        m = est.models[min(est.i, len(est.models) - 1)]
        est.i += 1
        return m, True

    st = SelfTuningLqg(p, check_every_s=0.1, warmup_s=0.1, confirm_checks=1, estimator_factory=lambda: _Fixed(models),
                       read=read)
    res = run(st, duration_s=0.1 * (len(delays) + 1) + 0.05)
    assert np.all(np.isfinite(res.torque_nm))
    # every estimate with a delay >= 0 was designed on (0.4 ms and 0 give m = 0); the negative ones not
    assert [e.delay_s for _, _, e in st.retunes] == [d for d in delays if d >= 0]
    assert st.ctrls[0].m == 2
