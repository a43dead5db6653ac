"""Properties of the FRF estimators (workbench.ident.frf), for mutation testing.

References:
* a per-period linear relation Y_p = H U_p (here a circular shift by d samples and a gain g,
  H_k = g e^{−j2πkd/N}) gives h = H exactly, coherence 1 (Cauchy-Schwarz equality) and zero
  error (the first-order variance |h|²/P (s_Y²/|Y|² + s_U²/|U|² − 2 Re(s_YU/(Y U*))) vanishes
  when s_Y² = |H|² s_U² and s_YU = H s_U²), even though the input is noisy;
* with input noise n_u and output noise c·n_u + e (a feedback-like correlation) the estimate's
  error E|h − H|² = (|c − H|² σ_u² + σ_e²)/(P |U|²) to first order (Pintelon & Schoukens, 2012,
  ch. 2), checked by Monte Carlo; the unitary DFT gives white noise of variance σ² the variance
  σ² at every line;
* the unwrapped phase of a pure delay is −2π f d/fs.
"""

import math

import numpy as np
import pytest
import scipy.signal

from workbench.data import make_record
from workbench.errors import DataError, FitError
from workbench.ident.frf import frf_from_record, frf_periodic, frf_welch, record_transient_periods

N, P, FS = 64, 8, 64.0
LINES = np.arange(1, 21)


def _periodic_input(rng, sigma_u, periods=P):
    spec = np.zeros(N // 2 + 1, complex)
    spec[LINES] = np.exp(2j * np.pi * rng.random(LINES.size)) * math.sqrt(N)  # |U_k| = 1 (unitary DFT)
    u0 = np.fft.irfft(spec, N)
    return np.tile(u0, periods) + sigma_u * rng.standard_normal(N * periods), u0


@pytest.mark.parametrize("d, g", [(5, 2.0), (13, 0.5)])
def test_a_linear_relation_per_period_is_exact_even_with_a_noisy_input(d, g):
    rng = np.random.default_rng(1)
    u, _ = _periodic_input(rng, 0.3)
    y = g * np.concatenate([np.roll(p, d) for p in u.reshape(P, N)])  # circular per period: Y_p = g e^{−jωd} U_p
    # the noisy input excites every bin a little: the designed lines are named
    frf = frf_periodic(u, y, fs_hz=FS, period_samples=N, transient_periods=0, lines=LINES)
    h = g * np.exp(-2j * np.pi * LINES * d / N)
    np.testing.assert_array_equal(frf.lines, LINES)
    np.testing.assert_allclose(frf.h, h, rtol=1e-12)
    np.testing.assert_allclose(frf.coherence, 1.0, atol=1e-12)
    assert np.max(frf.h_std) < 1e-7 * g  # the noisy input does not make the estimate uncertain
    np.testing.assert_allclose(frf.noise_var_y, g**2 * frf.noise_var_u, rtol=1e-9)
    assert np.mean(frf.noise_var_u) == pytest.approx(0.3**2, rel=0.15)  # unitary DFT: σ² per line
    np.testing.assert_allclose(frf.magnitude, g, rtol=1e-12)
    np.testing.assert_allclose(frf.phase_rad, -2 * np.pi * frf.f_hz * d / FS, atol=1e-9)  # unwrapped
    assert frf.f_hz == pytest.approx(LINES * FS / N, rel=1e-12) and frf.n_averages == P and frf.fs_hz == FS
    assert np.all(frf.coherence <= 1.0) and np.all(frf.reliable)


def test_no_output_at_a_line_is_coherence_zero_and_an_exact_zero():
    # Y_p = 0 at every period: h = 0, coherence 0 (nothing of the output is explained), no scatter
    rng = np.random.default_rng(12)
    u, _ = _periodic_input(rng, 0.1)
    frf = frf_periodic(u, np.zeros(u.size), fs_hz=FS, period_samples=N, transient_periods=0, lines=LINES)
    assert np.all(frf.h == 0) and np.all(frf.coherence == 0) and np.all(frf.h_std == 0) and not np.any(frf.reliable)


def test_h_std_with_correlated_input_and_output_noise_matches_monte_carlo():
    # output noise c·n_u + e with c = H at every line: the correlated part cancels in h, so the
    # error is σ_e²/(P|U|²) only; a sign error in the cross term would give 4|H|²σ_u² more
    rng = np.random.default_rng(2)
    d, g, su, se = 3, 1.5, 0.2, 0.05
    err2, var = [], []
    for _ in range(300):
        u, u0 = _periodic_input(rng, 0.0)
        nu = su * rng.standard_normal(u.size)
        ush = np.concatenate([np.roll(p, d) for p in (u + nu).reshape(P, N)])
        y = g * ush + se * rng.standard_normal(u.size)  # = H (u0 + n_u) + e, per period
        frf = frf_periodic(u + nu, y, fs_hz=FS, period_samples=N, transient_periods=0, lines=LINES)
        h = g * np.exp(-2j * np.pi * frf.lines * d / N)
        err2.append(np.abs(frf.h - h) ** 2)
        var.append(frf.h_std**2)
    mc, pred = np.mean(err2, axis=0), np.mean(var, axis=0)
    # the exact error of h: (mean of the e's DFT)/(mean U): σ_e²/(P |mean U|²) ≈ σ_e²/P for |U| = 1
    assert np.mean(mc) == pytest.approx(se**2 / P, rel=0.1)
    assert np.mean(pred) == pytest.approx(np.mean(mc), rel=0.1)


def test_h_std_with_independent_input_and_output_noise_matches_monte_carlo():
    # c = 0: E|h − H|² = (|H|² σ_u² + σ_e²)/(P|U|²) (first order)
    rng = np.random.default_rng(3)
    g, su, se = 2.0, 0.05, 0.1
    err2, var = [], []
    for _ in range(300):
        u, u0 = _periodic_input(rng, 0.0)
        y = g * u + se * rng.standard_normal(u.size)
        um = u + su * rng.standard_normal(u.size)
        frf = frf_periodic(um, y, fs_hz=FS, period_samples=N, transient_periods=0, lines=LINES)
        err2.append(np.abs(frf.h - g) ** 2)
        var.append(frf.h_std**2)
    want = (g**2 * su**2 + se**2) / P
    assert np.mean(err2) == pytest.approx(want, rel=0.1)
    assert np.mean(var) == pytest.approx(want, rel=0.1)


def test_transient_periods_are_dropped_before_averaging():
    # a first period of garbage must not enter: with it dropped the relation is exact
    rng = np.random.default_rng(4)
    u, _ = _periodic_input(rng, 0.1, periods=P + 2)
    y = 3.0 * u
    y[:2 * N] = rng.standard_normal(2 * N)
    frf = frf_periodic(u, y, fs_hz=FS, period_samples=N, transient_periods=2, lines=LINES)
    assert frf.n_averages == P
    np.testing.assert_allclose(frf.h, 3.0, rtol=1e-12)
    with_garbage = frf_periodic(u, y, fs_hz=FS, period_samples=N, transient_periods=1, lines=LINES)
    assert np.max(np.abs(with_garbage.h - 3.0)) > 1e-3


def test_given_lines_must_be_excited_integer_bins_in_range():
    rng = np.random.default_rng(5)
    u, _ = _periodic_input(rng, 0.0)
    y = 2.0 * u
    kw = dict(fs_hz=FS, period_samples=N, transient_periods=0)
    assert frf_periodic(u, y, lines=[20, 1], **kw).lines.tolist() == [1, 20]
    alternating = np.tile([1.0, -1.0], N * P // 2)  # its DFT is exactly 0 at DC, N/2·scale at bin N/2
    with pytest.raises(FitError, match="no energy at line 0"):
        frf_periodic(alternating, alternating, lines=np.array([32, 0]), **kw)
    with pytest.raises(ValueError, match="integer"):
        frf_periodic(u, y, lines=[1.0, 2.0], **kw)
    with pytest.raises(ValueError, match="0..32"):
        frf_periodic(u, y, lines=[1, 33], **kw)
    with pytest.raises(ValueError, match="0..32"):
        frf_periodic(u, y, lines=[-1, 3], **kw)


def test_band_keeps_the_lines_between_its_edges():
    rng = np.random.default_rng(6)
    u, _ = _periodic_input(rng, 0.0)
    frf = frf_periodic(u, 2.0 * u, fs_hz=FS, period_samples=N, transient_periods=0, band_hz=(3.0, 7.0))
    assert frf.lines.tolist() == [3, 4, 5, 6, 7]  # 1 Hz lines, both edges inside
    with pytest.raises(FitError, match="in band 25-30 Hz"):
        frf_periodic(u, 2.0 * u, fs_hz=FS, period_samples=N, transient_periods=0, band_hz=(25.0, 30.0))


def test_welch_of_a_gain_and_delay_is_that_gain_with_coherence_one():
    # y = g u[k − d] on white noise: Pyu/Puu = g e^{−jωd} up to the leakage of d samples over the segment
    rng = np.random.default_rng(7)
    u = rng.standard_normal(2**14)
    d, g = 2, 1.5
    y = g * np.r_[np.zeros(d), u[:-d]]
    frf = frf_welch(u, y, fs_hz=1000.0, nperseg=512)
    assert frf.n_averages == 1 + (u.size - 512) // 256 and frf.method == "welch"
    assert frf.f_hz[0] > 0 and frf.f_hz[-1] == 500.0
    h = g * np.exp(-2j * np.pi * frf.f_hz * d / 1000.0)
    assert np.max(np.abs(frf.h - h) / g) < 0.02
    assert np.min(frf.coherence) > 0.98 and np.max(frf.coherence) <= 1.0
    # h_std = sqrt((1 − g2)/(n g2))|H| (Bendat & Piersol): small where g2 is near 1
    assert np.max(frf.h_std / g) < 0.01
    # default segment: n // 8
    assert frf_welch(u, y, fs_hz=1000.0).n_averages == 1 + (u.size - 2048) // 1024


def test_welch_band_and_refusals():
    rng = np.random.default_rng(8)
    u = rng.standard_normal(4096)
    df = 1000.0 / 256  # 3.90625 Hz bins: a band from bin 25 to bin 50 keeps both edges
    frf = frf_welch(u, u, fs_hz=1000.0, nperseg=256, band_hz=(25 * df, 50 * df))
    np.testing.assert_allclose(frf.f_hz, np.arange(25, 51) * df, rtol=1e-12)
    # two-sample segments are the shortest: one bin, at Nyquist (DC is dropped)
    assert frf_welch(u, u, fs_hz=1000.0, nperseg=2).f_hz.tolist() == [500.0]
    with pytest.raises(FitError, match="input is constant"):
        frf_welch(np.ones(4096), u, fs_hz=1000.0)
    with pytest.raises(FitError, match="output is constant"):
        frf_welch(u, np.zeros(4096), fs_hz=1000.0)
    with pytest.raises(FitError, match="too short"):
        frf_welch(u[:15], u[:15], fs_hz=1000.0)
    with pytest.raises(FitError, match="in the band"):
        frf_welch(u, u, fs_hz=1000.0, nperseg=256, band_hz=(501.0, 600.0))


@pytest.mark.parametrize("value", [-1, True, 1.5, "2"])
def test_bad_transient_periods_in_the_sidecar_are_a_data_error(value):
    rec = make_record(np.arange(4 * N) / FS, {"u": np.zeros(4 * N), "y": np.zeros(4 * N)}, period_samples=N,
                      meta={"transient_periods": value}, source="rec.csv")
    with pytest.raises(DataError, match="transient_periods") as exc:
        record_transient_periods(rec)
    assert str(exc.value).startswith("rec.csv")


def test_record_transient_periods_default_to_one():
    rng = np.random.default_rng(9)
    u, _ = _periodic_input(rng, 0.0, periods=4)
    rec = make_record(np.arange(u.size) / FS, {"u": u, "y": 2.0 * u}, period_samples=N)
    assert record_transient_periods(rec) == 1
    assert frf_from_record(rec).n_averages == 3
    with pytest.raises(TypeError):
        frf_from_record({"u": u})


def test_a_line_counts_as_excited_above_a_millionth_of_the_largest():
    # the documented rule: excited where |mean U| > 1e-6 max |mean U| (DC never)
    # (|U| = 10 on the lines: 5e-6 at line 25 is 5e-7 of it, 2e-5 at line 26 is 2e-6 of it)
    spec = np.zeros(N // 2 + 1, complex)
    spec[LINES] = 10 * math.sqrt(N)
    spec[25], spec[26], spec[0] = 5e-6 * math.sqrt(N), 2e-5 * math.sqrt(N), 10 * math.sqrt(N)
    u = np.tile(np.fft.irfft(spec, N), P)
    frf = frf_periodic(u, 2.0 * u, fs_hz=FS, period_samples=N, transient_periods=0)
    assert frf.lines.tolist() == LINES.tolist() + [26]


def test_the_shortest_period_and_threshold_edges_are_accepted():
    # period_samples = 2 has the Nyquist line only; threshold 1 is allowed (every line below it unreliable)
    u = np.tile([1.0, -1.0], 10)
    frf = frf_periodic(u, 3.0 * u, fs_hz=FS, period_samples=2, threshold=1.0)
    assert frf.lines.tolist() == [1] and frf.h[0] == pytest.approx(3.0) and frf.threshold == 1.0
    for bad in (math.inf, 0.0, -FS):
        with pytest.raises(ValueError, match="fs_hz"):
            frf_periodic(u, u, fs_hz=bad, period_samples=2)


def test_a_record_passes_its_band_and_threshold_through_unless_overridden():
    rng = np.random.default_rng(11)
    u, _ = _periodic_input(rng, 0.0, periods=4)
    rec = make_record(np.arange(u.size) / FS, {"u": u, "y": 2.0 * u}, period_samples=N, band_hz=(2.0, 5.0))
    assert frf_from_record(rec).lines.tolist() == [2, 3, 4, 5]
    assert frf_from_record(rec, band_hz=(10.0, 12.0)).lines.tolist() == [10, 11, 12]  # the argument wins
    noise = rng.standard_normal(8192)
    aperiodic = make_record(np.arange(8192) / FS, {"u": noise, "y": noise}, band_hz=(2.0, 5.0))
    w = frf_from_record(aperiodic, threshold=0.3)
    assert w.method == "welch" and w.threshold == 0.3 and w.f_hz[0] >= 2.0 and w.f_hz[-1] <= 5.0
    assert frf_from_record(aperiodic, band_hz=(10.0, 12.0)).f_hz[0] >= 10.0


def test_welch_uses_the_window_it_is_given():
    # H1 = Pyu/Puu with scipy's own spectra on the same window and segments (the definition)
    rng = np.random.default_rng(13)
    u = rng.standard_normal(8192)
    y = scipy.signal.lfilter([0.2, 0.3], [1.0, -0.6], u) + 0.1 * rng.standard_normal(u.size)
    win = ("tukey", 0.3)
    frf = frf_welch(u, y, fs_hz=1000.0, nperseg=512, window=win)
    opts = dict(fs=1000.0, window=win, nperseg=512, noverlap=256)
    f, puu = scipy.signal.welch(u, **opts)
    _, pyu = scipy.signal.csd(u, y, **opts)
    np.testing.assert_allclose(frf.h, (pyu / puu)[1:], rtol=1e-12)
    np.testing.assert_allclose(frf.coherence, np.clip(scipy.signal.coherence(u, y, **opts)[1][1:], 0, 1), rtol=1e-12)
