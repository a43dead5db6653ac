"""The study's library functions: the Cramér–Rao bound and the noise sweep."""

import math

import numpy as np
import pytest

from workbench.online.study import crb_sopdt, noise_sweep
from workbench.params import reduce, retuned_build
from workbench.signals import multisine

DT = 1e-3
TRUE = reduce(retuned_build()).sopdt()


def test_crb_scales_with_the_noise_and_with_the_square_root_of_the_window():
    # Fisher information ΨᵀΨ/σ²: the bound is linear in σ, and for a periodic input in steady state
    # two periods carry exactly twice one period's information (bound / √2; the plant's transient
    # from rest has died out after the first of four 2 s periods: e^{−a1/2·2 s} ≈ 1e-28)
    ms = multisine(fs_hz=1000, period_s=2.0, band_hz=(5, 30), n_periods=4, rms=1.0, seed=0)
    one = crb_sopdt(TRUE, ms.u, noise_std=1e-5, dt_s=DT, window_samples=2000)
    two = crb_sopdt(TRUE, ms.u, noise_std=1e-5, dt_s=DT, window_samples=4000)
    ten = crb_sopdt(TRUE, ms.u, noise_std=1e-4, dt_s=DT, window_samples=2000)
    for k in one:
        assert ten[k] == pytest.approx(10 * one[k], rel=1e-9), k
        assert two[k] == pytest.approx(one[k] / math.sqrt(2), rel=1e-3), k


def test_noise_sweep_reports_bias_scatter_bound_and_coverage():
    sw = noise_sweep(TRUE, fractions=(0.1,), seeds=range(3), seconds=8, variants=("iv",))
    (p,) = sw.points
    assert p.estimator == "iv" and p.n_runs == 3 and sw.memory_samples == 2500
    # 8 s (three memories, the start-up forgotten), 10 % noise: |bias| within three scatters,
    # scatter within 3× the bound
    # (the study measures at most 1.04× over 8 seeds; 3 seeds give a rough scatter)
    for k in ("b0", "a1", "a0", "delay_s"):
        assert np.isfinite(p.bias[k]) and 0 < p.scatter[k] < 3 * p.crb[k], k
        assert abs(p.bias[k]) < 3 * p.scatter[k] + p.crb[k], k
    assert set(p.coverage) == {"b0", "a1", "a0", "delay_s"}
    assert p.noise_ratio == pytest.approx(1.0, rel=0.15)
