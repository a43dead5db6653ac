"""Online estimation of the continuous model ``b0/(s² + a1 s + a0)·e^{−s·τ}`` and its delay.

**Choice: a discrete model mapped back exactly, not state-variable filters.** The rig
holds its current command over each 1 ms sample (ZOH), and for a piecewise-constant
input the sampled SOPDT is *exactly* a second-order difference equation whose
numerator has three taps when the delay is ``τ = (m + f)·dt``, 0 <= f < 1
(:func:`workbench.ident.sopdt.sopdt_discrete`):

    y[k] + a1d y[k−1] + a2d y[k−2] = c1 u[k−m−1] + c2 u[k−m−2] + c3 u[k−m−3].

So a linear regression in (a1d, a2d, c1, c2, c3) has no approximation error at all,
and the continuous parameters come back through the exact ZOH relations: the poles
map by ``z = e^{s·dt}``, the DC gain is preserved (``b0/a0 = Σc/A(1)``), and the
fraction f follows from how the three taps share the input (below). State-variable
filters would estimate b0, a1, a0 directly but approximate the hold and need the
delayed input interpolated between samples.

**Regression, conditioned.** At 1 kHz the poles sit near z = 1 and ``y[k−1]``,
``y[k−2]`` are nearly collinear, so the equation is rewritten with differences and
divided by dt²::

    Δ²y[k]/dt² = −A0·y[k−1] − A1·Δy[k−1]/dt + B1 u[k−m−1] + B2 u[k−m−2] + B3 u[k−m−3]

with ``A0 = (1 + a1d + a2d)/dt²`` (≈ a0), ``A1 = (1 − a2d)/dt`` (≈ a1) and
``Bj = cj/dt²`` (Σ ≈ b0): every parameter is O(its continuous counterpart), and the
RLS works on them divided by a nominal model's magnitudes.

**Prefilter.** An equation-error (ARX) regression is biased by white output noise
(the noise enters the regressors ``y[k−1]``, ``y[k−2]``) and by the dynamics beyond
the model (the knee's ~170 Hz cable mode). Both u and y go through the same causal
band-pass (``band_hz``, default 1-60 Hz, Butterworth): the exact relation between
them is unchanged (LTI filters commute), the noise power outside the band, which is
most of it, is removed, and the fit is weighted to the band where the SOPDT holds
(Ljung, *System Identification*, 2nd ed., sec. 14.4). It only reduces the bias: on
the linear plant with 1 µm LVDT noise the a1 error is −5.5 % without it and −0.2 %
with it, and it grows with the noise (estimator ``rls``, below).

**Estimators** (``estimator=``). ``rls``: the equation-error RLS bank above. ``iv``
(what ``workbench track`` uses): recursive instrumental variables
(:mod:`workbench.online.iv`) on the same regression, the instruments the same
columns with y replaced by an *auxiliary model's* simulated output x̂ (the current
reported model driven by the filtered input: noise-free, so uncorrelated with the
output noise, and as correlated with the regressors as a model can be; Young's
instrument, Söderström & Stoica, *Instrumental Variable Methods*, 1983). Chosen by
measurement on the linear plant (the ``online-estimation`` study: 8 seeds of 8 s of
multisine, white output noise of 1/2/5/10/20 % of the output's std, :mod:`.study`):
the a1 bias of ``rls`` is −2.6/−11/−2.2/+17/+49 % with a scatter of 4/10/11/13/29 %
(with its monitor it freezes for the whole record from 2-5 %), of ``iv`` −0.12/−0.12/
−0.12/−0.10/0.00 % with a scatter of 0.06/0.12/0.30/0.62/1.25 %, which is the
Cramér–Rao bound of a batch fit over the memory (0.06/0.12/0.30/0.60/1.2 %); it
never freezes there. The other two candidates were
not implemented: bias-compensated LS needs the covariance of the noise in the
regressors, here band-passed and differenced (a function of the noise level it would
first have to estimate without bias), and a recursive prediction-error (output-error)
method needs a sensitivity filter per candidate per sample and a stability projection,
and it has local minima; the auxiliary-model IV needs one shared simulation (a few
float operations a sample) and a linear solve, and is consistent for any output noise
uncorrelated with the input. The iv bank forgets exponentially over
:data:`IV_MEMORY_SAMPLES` (2.5 s, the directional RLS's memory); its prior is not
forgotten (the curvature's stays, as with directional forgetting).

**Delay: bank + sub-sample refinement.** One RLS per whole-sample candidate m (all
updated in one vectorised call, :class:`~workbench.online.rls.RlsBank`). The
candidates are ranked by the residual of their own least-squares fit over an
exponential window (``selection_window_s``, kept as windowed information matrices,
:class:`~workbench.online.monitor.WindowedInformation`), not by the recursive
estimators' a-priori errors: after a plant change those rank the candidates by how
fast each re-converges, which is not the delay. The best one picks the window (with
5 % hysteresis). Within it the fraction comes from the taps' centroid
``κ = (B1 + 2B2 + 3B3)/ΣB``: for the exact ZOH model κ = κ₀ + f, where κ₀ (≈ 1.5, the
hold's half sample plus the one-step lag; 1.4946 for the knee) follows in closed form
from the poles, and the relation is linear in f to 3e-5 samples for the knee.
Neighbouring candidates (m ± 1) fit nearly as well with band-limited excitation, but
their centroids give the same delay, so the estimate is continuous across them; the
reported model is the one of the candidate ⌊m + f⌋ whose window holds the estimate
(there the three-tap structure is exact). The estimate *is* the delay, in seconds:
``delay_s = (m + κ − κ₀)·dt``.

**Delay candidate, iv.** Residuals do not rank the candidates under output noise (the
least-squares ones are mostly noise, an IV fit does not minimise its residual): the
reported candidate walks, one per block, to ⌊delay⌋ of its own estimate, the window
whose exact three-tap structure holds it.

**Noise and intervals, iv.** :attr:`OnlineSopdt.output_noise_std` is the output noise
estimated from the memory's residual (white-equivalent); :meth:`OnlineSopdt.intervals`
the 95 % half-widths from the bank's sandwich covariance.

**Excitation, iv.** :class:`~workbench.online.monitor.InformationMonitor` on the
covariance the estimator's own memory gives the reported candidate (normalised by the
noise through the residuals): the relative standard error of a0, a1, ΣB at most
:data:`IV_EXCITATION_THRESHOLD` (30 %), of the delay at most
:data:`IV_DELAY_STD_SAMPLES` (one sample), and instruments that span every direction.

**Excitation, rls.** An :class:`~workbench.online.monitor.ExcitationMonitor` on the best
candidate's regression judges a0, a1, ΣB (∝ b0) relative to the nominal model's size
and the tap asymmetry ``(B3 − B1)/ΣB`` (the delay in samples) in absolute terms; while it says
"not excited" the whole bank freezes (no forgetting, no update), so a run at a single
frequency or at rest leaves the estimates where the last informative data put them.

**Units.** The estimator works on ``u/u_scale`` and ``y/y_scale`` (both 1 by default)
and reports b0 back in the record's units (``b0·y_scale/u_scale``); a1, a0 and the
delay do not depend on the units of u and y. The prior, the RLS's unit noise variance,
the directional floor and the excitation monitor's yardstick are all fixed numbers in
the normalised units, so with scales taken from the data (:func:`start_scales`: the
band-passed RMS of u and y over the first seconds, and a nominal b0 whose response has
the output's RMS) the estimates are the same whatever the units: scaling y by c scales
b0 by c and leaves the rest unchanged to rounding. Without them the built-in knee's b0
sets the scale, and a record in other units looks unexcited or is pulled to the prior.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from ..errors import FitError
from ..params import REPORT_SOPDT, Z95, KneeParams, Sopdt, retuned_build
from .iv import BlockIv
from .monitor import _SINGULAR_RTOL, ExcitationMonitor, InformationMonitor, WindowedInformation
from .rls import SCHEMES, RlsBank, check_engine, compiled

__all__ = ["SopdtEstimate", "StartScales", "OnlineSopdt", "BatchedOnlineSopdt", "ESTIMATORS", "start_scales",
           "discrete_to_sopdt", "sopdt_to_regression", "to_physical"]

#: ``estimator=`` of :class:`OnlineSopdt`: ``rls`` the equation-error RLS bank (biased by output noise),
#: ``iv`` the recursive instrumental variables (:mod:`workbench.online.iv`).
ESTIMATORS = ("rls", "iv")
#: Memory of the iv estimator by default (samples): the directional RLS's n/(1 − μ) at μ = 0.998.
IV_MEMORY_SAMPLES = 2500
#: iv: at a detected change the data before it keep this weight (5 % of a memory, some 125 ms of data).
IV_RESTART_KEEP = 0.05
#: iv: the largest relative standard error of a0, a1 and the tap sum over the memory still called excited.
IV_EXCITATION_THRESHOLD = 0.3
#: iv: the largest standard error of the delay (samples) over the memory still called excited.
IV_DELAY_STD_SAMPLES = 1.0
#: iv: blocks in the window before the monitor judges it (the batch-means score of fewer is no covariance).
_MIN_BLOCKS = 20
_N = 5  # A0, A1, B1, B2, B3
#: A candidate replaces the best one when its averaged squared prediction error is this much smaller.
_SWITCH_MARGIN = 0.05
#: f with 3f(1 − f) = 3/8: tap curvature −0.875·ΣB, the middle of the exact model's range.
_PRIOR_FRACTION = (1.0 - math.sqrt(0.5)) / 2.0
#: Start-up window (s) over which :func:`start_scales` measures the signals' scales.
START_WINDOW_S = 2.0
#: ``noise_std`` for u, y normalised by :func:`start_scales`: the 1 m/s² the estimator's
#: prior was tuned against on the built-in knee record, whose band-passed y RMS is
#: 0.868 mm, i.e. the same weight of the prior against the data, now relative to the
#: output's RMS instead of to metres.
NORMALISED_NOISE_STD = 1.0 / 0.868e-3


@dataclass(frozen=True)
class SopdtEstimate:
    """The online estimate at one instant.

    ``b0``, ``a1`` (1/s), ``a0`` (1/s²), ``delay_s`` (s) of the continuous model;
    ``delay_samples`` the same delay in samples (m + f); ``candidate`` the whole-sample
    candidate m whose model is reported; ``valid`` whether the discrete model maps to a
    continuous one with positive a0 and b0 and a1 >= 0; ``excited`` the monitor's
    current decision, ``excitation_level`` its worst relative standard error;
    ``n_updates`` how many samples have updated the bank (0: nothing estimated yet, the
    fields are NaN).
    """

    b0: float
    a1: float
    a0: float
    delay_s: float
    delay_samples: float
    candidate: int
    valid: bool
    excited: bool
    excitation_level: float
    n_updates: int

    def sopdt(self) -> Sopdt:
        """As a :class:`~workbench.params.Sopdt`."""
        return Sopdt(b0=self.b0, a1=self.a1, a0=self.a0, delay_s=self.delay_s)

    def values(self) -> dict[str, float]:
        """``b0``, ``a1``, ``a0``, ``delay_s``."""
        return {"b0": self.b0, "a1": self.a1, "a0": self.a0, "delay_s": self.delay_s}


@dataclass(frozen=True)
class StartScales:
    """Scales of a record measured over its start (:func:`start_scales`).

    ``u_rms``, ``y_rms``: RMS of the band-passed u and y over the first ``window_s``
    (``n_samples``), in the record's units; ``b0``: the gain, in the record's units,
    that gives the nominal poles and delay the output's RMS for that input;
    ``band_hz`` the band-pass (None: none).
    """

    u_rms: float
    y_rms: float
    b0: float
    window_s: float
    n_samples: int
    band_hz: tuple[float, float] | None

    def nominal(self, model: Sopdt = REPORT_SOPDT) -> Sopdt:
        """``model``'s poles and delay with this gain."""
        return Sopdt(b0=self.b0, a1=model.a1, a0=model.a0, delay_s=model.delay_s)


def _bandpass_sos(band_hz, dt_s: float) -> np.ndarray:
    """The prefilter: order-2 Butterworth band-pass (4 poles), as second-order sections."""
    return scipy.signal.butter(2, list(band_hz), btype="bandpass", fs=1.0 / dt_s, output="sos")


def start_scales(u, y, *, dt_s: float, band_hz=(1.0, 60.0), window_s: float = START_WINDOW_S,
                 nominal: Sopdt = REPORT_SOPDT) -> StartScales:
    """Scales of u and y for :class:`OnlineSopdt` from the first ``window_s`` of a record.

    Online in spirit: only the start-up window is used (what a controller would record
    before switching the estimator on); the run itself then starts from the first
    sample. u and y go through the estimator's band-pass (started in steady state, as
    the estimator's), their RMS are the scales, and ``b0 = rms(y_f)/rms((G₁ u)_f)`` with
    G₁ the nominal poles and delay at unit gain (exact ZOH, from rest) and the same
    band-pass, so the prior is centred on the right order of magnitude (a gain from
    RMS: no sign, and no fit of the poles). Scaling u by c_u and y by c_y scales
    the RMS by c_u and c_y and b0 by c_y/c_u (linear filters), nothing else. While u or
    y has no signal in the window (a start at rest) the window doubles, up to the
    whole record; :attr:`StartScales.window_s` is the one used.

    Raises
    ------
    ValueError
        A window shorter than 10 samples, or u or y without any signal in the band over the whole record.
    """
    from ..ident.sopdt import sopdt_discrete

    dt = _check_positive("dt_s", dt_s)
    win = _check_positive("window_s", window_s)
    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    n_all = min(u.size, y.size)
    n = min(n_all, int(round(win / dt)))
    if n < 10:
        raise ValueError(f"the start-up window of {win:g} s holds {n} samples; at least 10 are needed for the scales")
    num, den = sopdt_discrete(Sopdt(1.0, nominal.a1, nominal.a0, nominal.delay_s), dt_s=dt)
    sos = None if band_hz is None else _bandpass_sos(band_hz, dt)
    band = "" if band_hz is None else f" in the band {band_hz[0]:g}-{band_hz[1]:g} Hz"
    while True:
        uw, yw = u[:n], y[:n]
        g1 = scipy.signal.lfilter(num, den, uw)  # the nominal poles and delay at unit gain, from rest
        if sos is not None:
            zi = scipy.signal.sosfilt_zi(sos)
            uw, yw, g1 = (scipy.signal.sosfilt(sos, x, zi=zi * x[0])[0] for x in (uw, yw, g1))
        u_rms, y_rms = float(np.sqrt(np.mean(uw * uw))), float(np.sqrt(np.mean(yw * yw)))
        # a constant leaves rounding in the band: nothing, relative to the signal's own size
        silent = [name for name, v, raw in (("input", u_rms, u[:n]), ("output", y_rms, y[:n]))
                  if not (math.isfinite(v) and v > 1e-9 * float(np.sqrt(np.mean(raw * raw))))]
        if not silent:
            break
        if n == n_all:
            raise ValueError(f"the {silent[0]} has no signal{band} over the whole record ({n * dt:g} s): no scale "
                             "to normalise it by")
        n = min(n_all, 2 * n)  # a start at rest: wait for the signal
    g1_rms = float(np.sqrt(np.mean(g1 * g1)))
    if not (math.isfinite(g1_rms) and g1_rms > 0):  # the nominal delay longer than the window
        raise ValueError(f"the start-up window of {n * dt:g} s is too short for the nominal delay "
                         f"{nominal.delay_s:g} s")
    return StartScales(u_rms=u_rms, y_rms=y_rms, b0=y_rms / g1_rms, window_s=n * dt, n_samples=n,
                       band_hz=None if band_hz is None else (float(band_hz[0]), float(band_hz[1])))


def sopdt_to_regression(model: Sopdt, *, dt_s: float) -> tuple[np.ndarray, int]:
    """The regression parameters ``[A0, A1, B1, B2, B3]`` of a model, and its whole-sample delay m.

    The inverse of :func:`discrete_to_sopdt`; from the exact ZOH discretisation
    :func:`workbench.ident.sopdt.sopdt_discrete`.
    """
    from ..ident.sopdt import sopdt_discrete

    num, den = sopdt_discrete(model, dt_s=dt_s)
    m = int(np.flatnonzero(num)[0]) - 1 if np.any(num) else 0
    taps = np.zeros(3)
    nz = num[m + 1:m + 4]
    taps[:nz.size] = nz
    theta = np.array([(1.0 + den[1] + den[2]) / dt_s**2, (1.0 - den[2]) / dt_s, *(taps / dt_s**2)])
    return theta, m


def discrete_to_sopdt(theta, m: int, *, dt_s: float) -> tuple[float, float, float, float, bool]:
    """Continuous ``(b0, a1, a0, delay_samples, valid)`` from regression parameters of candidate m.

    Exact ZOH inverse: ``α0 = A0·dt² = 1 + a1d + a2d``, ``α1 = A1·dt = 1 − a2d``; the
    poles z of ``z² + a1d z + a2d`` give ``s = ln z / dt``, ``a1 = −(s1 + s2)``,
    ``a0 = s1·s2``; ``b0 = a0·ΣB/A0`` (DC gain kept by the hold); delay
    ``m + κ − κ₀`` with the tap centroid κ (module docstring) and
    ``κ₀ = 2 − y_step(dt)/α0``, y_step the normalised step response at one sample,
    ``1 + (s2 e^{s1 dt} − s1 e^{s2 dt})/(s1 − s2)``.

    Plain floats and ``cmath``: called at the output rate, a few microseconds.
    Returns NaNs and ``valid = False`` when a pole is not of the form e^{s·dt} (real
    and negative, or zero) or the taps sum to zero.
    """
    a0_reg, a1_reg, b1, b2, b3 = (float(v) for v in theta)
    nan = (math.nan, math.nan, math.nan, math.nan, False)
    alpha0, alpha1 = a0_reg * dt_s * dt_s, a1_reg * dt_s
    a2d = 1.0 - alpha1
    a1d = alpha0 + alpha1 - 2.0
    root = cmath.sqrt(a1d * a1d - 4.0 * a2d)
    z1, z2 = (-a1d + root) / 2.0, (-a1d - root) / 2.0
    for z in (z1, z2):
        if abs(z) == 0.0 or (abs(z.imag) <= 1e-15 * abs(z) and z.real <= 0.0):
            return nan
    s1, s2 = cmath.log(z1) / dt_s, cmath.log(z2) / dt_s
    a1 = -(s1 + s2).real
    a0 = (s1 * s2).real
    tap_sum = b1 + b2 + b3
    if tap_sum == 0.0 or a0_reg == 0.0 or alpha0 == 0.0:
        return nan
    b0 = a0 * tap_sum / a0_reg
    if abs(s1 - s2) > 1e-9 * max(abs(s1), abs(s2), 1.0):
        y1 = 1.0 + ((s2 * z1 - s1 * z2) / (s1 - s2)).real
    else:  # repeated pole s: 1 − e^{s dt}(1 − s dt)
        s = 0.5 * (s1 + s2)
        y1 = (1.0 - cmath.exp(s * dt_s) * (1.0 - s * dt_s)).real
    kappa0 = 2.0 - y1 / alpha0
    kappa = (b1 + 2.0 * b2 + 3.0 * b3) / tap_sum
    delay = m + kappa - kappa0
    valid = bool(a0 > 0 and a1 >= 0 and b0 > 0 and math.isfinite(delay))
    return b0, a1, a0, delay, valid


def _structured_covariance(std_a: float, std_taps: float, std_curvature: float) -> np.ndarray:
    """Covariance of the scaled parameters [A0, A1, B1, B2, B3] (nominal taps ≈ 1 each).

    A0, A1 independent with ``std_a``; the taps through ψ = T·B with T's rows tap sum
    (1, 1, 1), asymmetry (−1, 0, 1) and curvature (1, −2, 1): sum and asymmetry with
    ``std_taps`` relative to the nominal tap sum (2 in scaled units), curvature with
    ``std_curvature`` of it.
    """
    t = np.array([[1.0, 1.0, 1.0], [-1.0, 0.0, 1.0], [1.0, -2.0, 1.0]])
    t_inv = np.linalg.inv(t)
    psi_std = 2.0 * np.array([std_taps, std_taps, std_curvature])
    cov = np.zeros((_N, _N))
    cov[0, 0] = cov[1, 1] = std_a * std_a
    cov[2:, 2:] = t_inv @ np.diag(psi_std**2) @ t_inv.T
    return cov


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


class OnlineSopdt:
    """Recursive SOPDT + delay estimator for current → LVDT at the rig's sample rate.

    Feed one sample at a time with :meth:`update` ``(u, y)`` (u: the command applied
    from this sample on, A; y: the output measured at this sample, m); read
    :meth:`estimate` whenever the controller needs the plant (some 15 µs: the
    mapping back to continuous parameters, not needed at every sample).

    Parameters
    ----------
    dt_s : float
        Sample period (s).
    delay_range_s : (float, float)
        Delays the bank covers (s); one candidate per whole sample.
    forgetting : float
        μ or λ of the RLS (default 0.998). Directional forgetting discounts only the
        direction of each new regressor, so its memory is about n/(1 − μ) samples for n
        = 5 parameters: 2500 samples, 2.5 s at 1 kHz (exponential: 1/(1 − λ)).
    scheme : str, optional
        RLS scheme (:mod:`workbench.online.rls`); default ``directional``. ``rls`` only.
    estimator : {"rls", "iv"}
        ``rls`` (default here, kept for the controllers built on it) the equation-error
        RLS bank, biased by output noise; ``iv`` the recursive instrumental variables
        (module docstring; ``workbench track``'s default), exponential forgetting with
        ``forgetting`` default ``1 − 1/2500``; ``scheme``, ``process_noise``,
        ``max_trace`` and ``excitation_window_s`` do not apply to it.
    band_hz : (float, float) or None
        Causal Butterworth band-pass applied to u and y (order 2, i.e. 4 poles);
        None: no prefilter.
    nominal : Sopdt
        Scale of the parameters and the initial estimate of every candidate (its
        delay moved to the candidate's window), b0 in the units of u and y; default the
        report's model.
    u_scale, y_scale : float
        u and y are divided by these before anything else (default 1: the units of
        the built-in knee, A and m); b0 is reported back in the units of u and y.
        :func:`start_scales` measures them from a record's start.
    noise_std : float
        Standard deviation of the equation error (of Δ²y_f/dt², in units of
        y/y_scale per s²) the RLS assumes: it sets the weight of the prior against the
        data. Default 1 (1 m/s² with the default scales); with scales from
        :func:`start_scales` use :data:`NORMALISED_NOISE_STD`.
    prior_relative_std : float
        Prior standard deviation of A0, A1, the tap sum and the tap asymmetry relative
        to their nominal size.
    curvature_std : float
        Prior standard deviation of the taps' curvature ``B1 − 2B2 + B3``, relative to
        the nominal tap sum (the exact model has −0.5 … −1.25 of it).
    process_noise : float, optional
        ``kalman`` only: standard deviation per sample of the random walk of every
        parameter, relative to the nominal value (default 2e-3).
    max_trace : float, optional
        Bound on the trace of each candidate's covariance of the scaled parameters
        (``bounded``, ``directional``, ``kalman``; see :class:`~workbench.online.rls.RlsBank`;
        default the prior's trace).
    excitation_window_s : float, optional
        Window of the excitation monitor (default ``selection_window_s``).
    excitation_threshold : float, optional
        Largest standard error still called excited: rls (default 0.1) relative for a0,
        a1 and the tap sum, in samples for the delay; iv (default 0.3) relative for a0,
        a1 and the tap sum, the delay's at most one sample.
    freeze : bool
        Freeze the bank while the monitor says "not excited" (default True).
    selection_window_s : float
        Time constant of the prediction-error average that ranks the candidates.
    check_every : int
        Samples between the monitor's evaluations and the candidates' re-ranking.
    engine : {"compiled", "numpy"}
        ``compiled`` (default): the per-sample work (prefilter, regressors and
        instruments, auxiliary model, the RLS bank's update) as numba calls
        (:mod:`workbench.online._kernels`); ``numpy``: the reference in numpy and plain
        floats, the same equations (equal to rounding, tested). The per-block work
        (folds, ranking, monitor) is the same code in both.

    Examples
    --------
    >>> from workbench.params import retuned_build
    >>> from workbench.synth import multisine_record
    >>> from workbench.online import OnlineSopdt
    >>> from workbench.online.sopdt import start_scales
    >>> rec = multisine_record(retuned_build(), n_periods=3, seed=0)
    >>> sc = start_scales(rec.u, rec.y, dt_s=1e-3)
    >>> est = OnlineSopdt(dt_s=1e-3, estimator="iv", u_scale=sc.u_rms, y_scale=sc.y_rms, nominal=sc.nominal())
    >>> for u, y in zip(rec.u, rec.y):
    ...     _ = est.update(u, y)
    >>> e = est.estimate()
    >>> e.excited, round(e.sopdt().natural_frequency_hz, 1), round(e.delay_s * 1e3)
    (True, 10.1, 7)
    """

    def __init__(self, *, dt_s: float, delay_range_s=(0.0, 0.02), forgetting: float | None = None,
                 scheme: str | None = None, estimator: str = "rls", band_hz=(1.0, 60.0), nominal: Sopdt = REPORT_SOPDT,
                 u_scale: float = 1.0, y_scale: float = 1.0, noise_std: float = 1.0,
                 prior_relative_std: float = 10.0, curvature_std: float = 0.5, process_noise: float | None = None,
                 max_trace: float | None = None,
                 excitation_window_s: float | None = None, excitation_threshold: float | None = None,
                 freeze: bool = True,
                 selection_window_s: float = 0.5, check_every: int = 20, engine: str = "compiled"):
        dt = _check_positive("dt_s", dt_s)
        self.dt_s = dt
        self.engine = check_engine(engine)
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {', '.join(map(repr, ESTIMATORS))}, got {estimator!r}")
        self.estimator = estimator
        if estimator == "iv":
            if scheme is not None:
                raise ValueError("scheme applies to estimator 'rls' (iv forgets exponentially over its memory)")
            if process_noise is not None or max_trace is not None:
                raise ValueError("process_noise and max_trace apply to estimator 'rls'")
            if excitation_window_s is not None:
                raise ValueError("excitation_window_s applies to estimator 'rls' (iv judges its own memory)")
            scheme = "exponential"
        scheme = "directional" if scheme is None else scheme
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(map(repr, SCHEMES))}, got {scheme!r}")
        try:
            lo, hi = (float(v) for v in delay_range_s)
        except (TypeError, ValueError):
            raise ValueError(f"delay_range_s must be a pair (lo, hi) in s, got {delay_range_s!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise ValueError(f"delay_range_s must satisfy 0 <= lo < hi, got {delay_range_s!r}")
        m_lo = int(math.floor(lo / dt + 1e-9))
        m_hi = max(int(math.ceil(hi / dt - 1e-9)) - 1, m_lo)
        self.candidates = np.arange(m_lo, m_hi + 1)
        b = self.candidates.size
        if not isinstance(nominal, Sopdt) or not (nominal.b0 > 0 and nominal.a1 > 0 and nominal.a0 > 0):
            raise ValueError("nominal must be a Sopdt with b0, a1, a0 > 0")
        self.u_scale = _check_positive("u_scale", u_scale)
        self.y_scale = _check_positive("y_scale", y_scale)
        self._inv_u, self._inv_y = 1.0 / self.u_scale, 1.0 / self.y_scale
        noise = _check_positive("noise_std", noise_std)
        self._b0_unit = self.y_scale / self.u_scale  # normalised b0 -> record units
        nominal = Sopdt(nominal.b0 / self._b0_unit, nominal.a1, nominal.a0, nominal.delay_s)
        prior = _check_positive("prior_relative_std", prior_relative_std)
        self.scheme = scheme
        if scheme == "kalman":
            if forgetting is not None:
                raise ValueError("forgetting does not apply to scheme 'kalman' (use process_noise)")
            q = 2e-3 if process_noise is None else _check_positive("process_noise", process_noise)
            rls_opts = dict(process_noise=q * q)
        else:
            if process_noise is not None:
                raise ValueError("process_noise applies to scheme 'kalman' only")
            lam = (0.998 if estimator == "rls" else 1.0 - 1.0 / IV_MEMORY_SAMPLES) if forgetting is None else forgetting
            if scheme == "none":
                if forgetting is not None:
                    raise ValueError("forgetting does not apply to scheme 'none'")
                rls_opts = {}
            else:
                if isinstance(lam, bool) or not (isinstance(lam, (int, float, np.floating)) and 0 < lam < 1):
                    raise ValueError(f"forgetting must be a number in (0, 1), got {forgetting!r}")
                rls_opts = dict(forgetting=float(lam))
        self.forgetting = rls_opts.get("forgetting")
        # the nominal model's regression parameters, its delay moved into each candidate's
        # window at the fraction whose tap curvature is mid-way in the exact model's range
        # (−0.5ΣB at f = 0 or 1, −1.25ΣB at f = ½): the prior on the curvature is centred
        theta_nom, _ = sopdt_to_regression(Sopdt(nominal.b0, nominal.a1, nominal.a0, (m_lo + _PRIOR_FRACTION) * dt),
                                           dt_s=dt)
        scale = np.array([nominal.a0, nominal.a1, nominal.b0 / 2, nominal.b0 / 2, nominal.b0 / 2])
        self._scale = scale
        # Prior: wide on A0, A1, the tap sum and the tap asymmetry (what the data determine),
        # narrow on the taps' curvature B1 − 2B2 + B3, which a band-limited input hardly
        # excites and which the exact model confines to −(0.5 … 1.25)·ΣB (f = 0 … ½): left
        # wide it drifts on the noise and, through its correlation with the other
        # directions, biases them.
        curv = _check_positive("curvature_std", curvature_std)
        self._prior_cov = _structured_covariance(prior, prior, curv)
        self._restart_shape = _structured_covariance(1.0, 1.0, 0.0)
        if max_trace is not None:
            rls_opts["max_trace"] = max_trace
        self._bank = RlsBank(b, _N, scheme=scheme, initial_covariance=self._prior_cov, theta0=theta_nom / scale,
                             noise_variance=noise * noise, engine=self.engine,
                             **rls_opts)
        self._theta_nom_scaled = theta_nom / scale

        # the band-pass prefilter, run on plain floats (a few biquads: cheaper than numpy calls)
        if band_hz is None:
            self._sos = ()
            self.band_hz = None
        else:
            try:
                f_lo, f_hi = (float(v) for v in band_hz)
            except (TypeError, ValueError):
                raise ValueError(f"band_hz must be a pair (lo, hi) in Hz or None, got {band_hz!r}") from None
            if not (0 < f_lo < f_hi < 0.5 / dt):
                raise ValueError(f"band_hz must satisfy 0 < lo < hi < Nyquist ({0.5 / dt:g} Hz), got {band_hz!r}")
            sos = _bandpass_sos((f_lo, f_hi), dt)
            self._sos = tuple(tuple(float(c) for c in (s[0], s[1], s[2], s[4], s[5])) for s in sos)
            self._zi_unit = scipy.signal.sosfilt_zi(sos)  # steady state for a unit constant input
            self.band_hz = (f_lo, f_hi)
        self._zu = [[0.0, 0.0] for _ in self._sos]
        self._zy = [[0.0, 0.0] for _ in self._sos]

        # input history, doubled so that every candidate's taps are one fancy index
        self._hist = int(m_hi) + 4
        L = self._hist
        self._ubuf = np.zeros(2 * L)
        rel = L - self.candidates[:, None] - 1 - np.arange(3)[None, :]  # u[k−m−1−j] at p + L − m − 1 − j
        self._tap_index = [rel + p for p in range(L)]
        self._pos = 0
        self._y1 = self._y2 = 0.0
        self._phi = np.empty((b, _N))
        self._tap_scale = scale[2:]
        self._s0, self._s1 = -scale[0], -scale[1] / dt
        self._inv_dt2 = 1.0 / (dt * dt)
        self._n_seen = 0
        self._warmup = L

        check = int(check_every)
        if check < 1:
            raise ValueError(f"check_every must be >= 1, got {check_every!r}")
        self.check_every = check
        # windowed information of every candidate's regression: ranks the candidates by
        # the residual of their windowed least squares, and feeds the monitor. One window
        # for both by default: when the recent data stop telling the delays apart they also
        # stop determining the model, and the bank (ranking included) freezes.
        sel = _check_positive("selection_window_s", selection_window_s) / dt
        win = sel if excitation_window_s is None else _check_positive("excitation_window_s", excitation_window_s) / dt
        if sel <= _N + 1:
            raise ValueError(f"selection_window_s must span more than {_N + 1} samples, got {selection_window_s!r}")
        self._window = WindowedInformation(b, _N, window_samples=sel, block=check)
        self._monitor_window = self._window if abs(sel - win) < 1e-9 * win else \
            WindowedInformation(b, _N, window_samples=win, block=check)
        t = np.zeros((4, _N))
        t[0, 0] = t[1, 1] = 1.0
        t[2, 2:] = 1.0
        t[3, 2], t[3, 4] = -1.0, 1.0
        s = t.copy()
        s[3] = t[2]  # the tap asymmetry judged relative to the tap sum: samples of delay
        # judged against the nominal model's size: a fixed yardstick. The window's own
        # estimate is erratic while it straddles a plant change, and the recursive
        # estimate can be wrong and small, which would freeze it for good.
        theta_ref = theta_nom / scale
        if excitation_threshold is None:
            excitation_threshold = 0.1 if estimator == "rls" else IV_EXCITATION_THRESHOLD
        self.monitor = ExcitationMonitor(_N, window_samples=win, threshold=excitation_threshold, check_every=check,
                                         combinations=t, scale_combinations=s,
                                         reference_theta=lambda: theta_ref)
        self.freeze = bool(freeze)
        self._residuals = np.full(b, math.inf)
        self._count = 0
        self._assess_at = check // 2
        self._best = int(np.argmin(np.abs(self.candidates + 0.5 - nominal.delay_s / dt)))
        self.frozen = True
        self.last_error = math.nan
        self._x1 = self._x2 = 0.0  # the auxiliary model's simulated (noise-free) filtered output
        self._iv = None
        self.last_output_error = math.nan
        self.change_signal = "equation"
        if estimator == "iv":
            self.change_signal = "output"
            self._setup_iv(sel, theta_ref, t, s, excitation_threshold, noise)
        self._kernel = None
        if self.engine == "compiled":
            self._setup_compiled()

    def _setup_compiled(self) -> None:
        """State arrays of the compiled per-sample path (:mod:`workbench.online._kernels`), as the reference's start."""
        k = compiled()
        n_sec = len(self._sos)
        self._k = k
        self._fs = np.zeros(k.F_FILTERS + 4 * n_sec)
        self._ks = np.zeros(5, dtype=np.int64)
        self._ks[k.K_WARMUP] = self._warmup
        self._ks[k.K_BEST] = self._best
        self._sos_arr = np.array(self._sos, dtype=float).reshape(n_sec, 5)
        self._zi_arr = np.asarray(self._zi_unit, dtype=float).reshape(n_sec, 2) if n_sec else np.zeros((0, 2))
        self._cs = np.array([self._inv_u, self._inv_y, self._s0, self._s1, self._inv_dt2])
        self._cand = np.ascontiguousarray(self.candidates, dtype=np.int64)
        if self._iv is not None:
            self._kernel = k.sopdt_iv_sample
            self._row_idle = np.empty((self.candidates.size, self._iv.width))  # written during the start-up only
            self._best_theta_arr = np.array(self._best_theta)
            self._aux_theta_arr = np.array(self._aux_theta)
            self._ks[k.K_AUX] = self._aux_index
        else:
            self._kernel = k.sopdt_rls_sample_step
            self._bank_state = self._bank.compiled_state()
            self._zrow_idle = np.empty((self.candidates.size, _N + 1))

    def _setup_iv(self, sel: float, theta_ref, t, s, threshold: float, noise: float) -> None:
        """The instrumental-variable bank, its monitor and the auxiliary model (estimator ``iv``)."""
        memory = 1.0 / (1.0 - self.forgetting)
        self.memory_samples = memory
        # z = [ζ0, ζ1, φ0, φ1, B1, B2, B3, t]: the instruments replace y by the auxiliary model's x̂
        self._iv = BlockIv(self.candidates.size, phi_index=[2, 3, 4, 5, 6], zeta_index=[0, 1, 4, 5, 6], width=8,
                           memory_samples=memory, prior_information=noise * noise * np.linalg.inv(self._prior_cov),
                           theta0=self._theta_nom_scaled, block=self.check_every, extra_windows=(sel,),
                           engine=self.engine)
        # the delay is judged against IV_DELAY_STD_SAMPLES (the bank's spacing is one sample), the
        # others relative to their size: the delay row's yardstick is scaled to that at the threshold
        s = s.copy()
        s[3] *= IV_DELAY_STD_SAMPLES / threshold
        self.monitor = InformationMonitor(combinations=t, scale_combinations=s, reference_theta=theta_ref,
                                          threshold=threshold, check_every=self.check_every, window_samples=memory)
        self._aux_index = self._best
        self._aux_theta = [float(v) for v in self._theta_nom_scaled]
        self._best_theta = list(self._aux_theta)
        self._gate = False
        # the band-pass's impulse response, for the noise gain of the equation error
        imp = np.zeros(int(round(10.0 / self.band_hz[0] / self.dt_s)) if self._sos else 1)
        imp[0] = 1.0
        self._bp_impulse = scipy.signal.sosfilt(_bandpass_sos(self.band_hz, self.dt_s), imp) if self._sos else imp
        # Σ_k (c ∗ h)[k]² over the impulse's length is cᵀ R c with R[i, j] = Σ_{k ≥ max(i, j)} h[k−i] h[k−j]
        # (c has three taps): the noise gain without filtering 10 s of impulse at every read-out
        h = self._bp_impulse
        n_h = h.size
        self._bp_gram = np.array([[float(h[:n_h - max(i, j)] @ h[abs(i - j):abs(i - j) + n_h - max(i, j)])
                                   if i <= j else 0.0 for j in range(3)] for i in range(3)])
        self._bp_gram = self._bp_gram + np.triu(self._bp_gram, 1).T

    # --- per sample ------------------------------------------------------------------------
    def _filter(self, x: float, states) -> float:
        for (b0, b1, b2, a1, a2), z in zip(self._sos, states):
            out = b0 * x + z[0]
            z[0] = b1 * x - a1 * out + z[1]
            z[1] = b2 * x - a2 * out
            x = out
        return x

    def update(self, u: float, y: float) -> float:
        """One sample; returns the error a change detector should watch (NaN during the start-up).

        rls: the best candidate's a-priori prediction error (of Δ²y_f/dt², in y_scale/s²).
        iv: the auxiliary model's output error ``y_f − x̂`` (units of y): the equation
        error is the output noise through A(q), which amplifies its high frequencies, so
        at some percent of output noise a change of the plant hardly shows in it; in the
        simulated output it does (a CUSUM on it finds the 180e3 → 70.6e3 N/m spring change
        at 10 % output noise, which it misses on the equation error). The equation error
        is :attr:`last_error`.
        """
        u, y = float(u), float(y)
        if not (math.isfinite(u) and math.isfinite(y)):
            raise ValueError(f"non-finite sample (u = {u}, y = {y})")
        if self._kernel is not None:
            return self._update_compiled_iv(u, y) if self._iv is not None else self._update_compiled_rls(u, y)
        u *= self._inv_u
        y *= self._inv_y
        if self._n_seen == 0 and self._sos:
            # start the filters in steady state for the first sample (no start-up step)
            for z, zi in zip(self._zu, self._zi_unit):
                z[0], z[1] = zi[0] * u, zi[1] * u
            for z, zi in zip(self._zy, self._zi_unit):
                z[0], z[1] = zi[0] * y, zi[1] * y
        uf = self._filter(u, self._zu) if self._sos else u
        yf = self._filter(y, self._zy) if self._sos else y
        L, p = self._hist, self._pos
        e_best = math.nan
        if self._iv is not None:
            return self._update_iv(uf, yf, L, p)
        if self._n_seen >= self._warmup:
            y1, y2 = self._y1, self._y2
            phi = self._phi
            phi[:, 0] = self._s0 * y1
            phi[:, 1] = self._s1 * (y1 - y2)
            np.multiply(self._ubuf[self._tap_index[p]], self._tap_scale, out=phi[:, 2:])
            target = (yf - 2.0 * y1 + y2) * self._inv_dt2
            frozen = self.freeze and not self.monitor.excited
            errors = self._bank.step(phi, target, freeze=frozen)
            self.frozen = frozen
            e_best = float(errors[self._best])
            self._window.update(phi, target)
            if self._monitor_window is not self._window:
                self._monitor_window.update(phi, target)
            self._n_seen += 1
            self._count += 1
            if self._count == self.check_every:
                self._count = 0
                self._rank()
            elif self._count == self._assess_at:  # half a block later: spreads the cost of the checks
                r, w = self._monitor_window.folded()
                self.monitor.assess(r[self._best], w)
        else:
            self._n_seen += 1
        self._ubuf[p] = uf
        self._ubuf[p + L] = uf
        self._pos = (p + 1) % L
        self._y2, self._y1 = self._y1, yf
        self.last_error = e_best
        return e_best

    def _update_compiled_rls(self, u: float, y: float) -> float:
        """:meth:`update` (rls): prefilter, regressors and the bank's step in one compiled call."""
        warm = self._ks[1] >= self._warmup  # K_SEEN
        if not warm:
            self._kernel(u, y, self._phi, self._zrow_idle, self._fs, self._ks, self._sos_arr, self._zi_arr, self._cs,
                         self._ubuf, self._cand, self._tap_scale, False, 0, *self._bank_state)
            self.last_error = math.nan
            return math.nan
        window = self._window
        frozen = self.freeze and not self.monitor.excited
        zrow = window.row()
        e_best = self._kernel(u, y, self._phi, zrow, self._fs, self._ks, self._sos_arr, self._zi_arr, self._cs,
                              self._ubuf, self._cand, self._tap_scale, frozen, self._best, *self._bank_state)
        window.push()
        self.frozen = frozen
        if self._monitor_window is not window:
            self._monitor_window.update(self._phi, float(zrow[0, -1]))
        self._count += 1
        if self._count == self.check_every:
            self._count = 0
            self._rank()
        elif self._count == self._assess_at:
            r, w = self._monitor_window.folded()
            self.monitor.assess(r[self._best], w)
        self.last_error = e_best
        return e_best

    def _update_compiled_iv(self, u: float, y: float) -> float:
        """:meth:`update` (iv) with the prefilter, instruments and auxiliary model compiled."""
        iv = self._iv
        warm = self._ks[1] >= self._warmup  # K_SEEN
        e_best = self._kernel(u, y, iv.row() if warm else self._row_idle, self._fs, self._ks, self._sos_arr,
                              self._zi_arr, self._cs, self._ubuf, self._cand, self._tap_scale, self._best_theta_arr,
                              self._aux_theta_arr)
        self.last_error = e_best
        if not warm:
            return e_best
        self.frozen = not self._gate
        if iv.push():
            self._fold_iv()
            k = self._k
            self._ks[k.K_BEST] = self._best
            self._ks[k.K_AUX] = self._aux_index
            self._best_theta_arr[:] = self._best_theta
            self._aux_theta_arr[:] = self._aux_theta
        if e_best == e_best:
            self.last_output_error = float(self._fs[4]) * self.y_scale  # F_OUT_ERR
            if self.change_signal == "output":
                return self.last_output_error
        return e_best

    def _update_iv(self, uf: float, yf: float, L: int, p: int) -> float:
        e_best = math.nan
        if self._n_seen >= self._warmup:
            y1, y2, x1, x2 = self._y1, self._y2, self._x1, self._x2
            iv = self._iv
            row = iv.row()
            s0, s1 = self._s0, self._s1
            row[:, 0] = s0 * x1
            row[:, 1] = s1 * (x1 - x2)
            f0, f1 = s0 * y1, s1 * (y1 - y2)
            row[:, 2] = f0
            row[:, 3] = f1
            taps = row[:, 4:7]
            np.multiply(self._ubuf[self._tap_index[p]], self._tap_scale, out=taps)
            target = (yf - 2.0 * y1 + y2) * self._inv_dt2
            row[:, 7] = target
            tb = taps[self._best].tolist()
            th = self._best_theta
            e_best = target - (th[0] * f0 + th[1] * f1 + th[2] * tb[0] + th[3] * tb[1] + th[4] * tb[2])
            # the auxiliary model one step on: x̂ = 2x̂₁ − x̂₂ + dt²·(ζᵀθ_aux), from the filtered input
            ta = tb if self._aux_index == self._best else taps[self._aux_index].tolist()
            ax = self._aux_theta
            x = 2.0 * x1 - x2 + (ax[0] * s0 * x1 + ax[1] * s1 * (x1 - x2) + ax[2] * ta[0] + ax[3] * ta[1]
                                 + ax[4] * ta[2]) / self._inv_dt2
            self._x2, self._x1 = x1, x
            output_error = yf - x
            self.frozen = not self._gate
            self._n_seen += 1
            if iv.push():
                self._fold_iv()
        else:
            self._n_seen += 1
            self._x2, self._x1 = self._x1, yf  # start the auxiliary model on the measured output
        self._ubuf[p] = uf
        self._ubuf[p + L] = uf
        self._pos = (p + 1) % L
        self._y2, self._y1 = self._y1, yf
        self.last_error = e_best
        if e_best == e_best:
            self.last_output_error = output_error * self.y_scale
            if self.change_signal == "output":
                return self.last_output_error
        return e_best

    def _fold_iv(self) -> None:
        """Every ``check_every`` samples: fold the block in, re-rank, refresh the auxiliary model, re-assess."""
        iv = self._iv
        iv.fold(update=self._gate)
        # The candidate: the one whose window holds its own delay estimate. Residuals do not rank
        # the candidates under output noise (the least-squares ones are mostly noise and biased, an
        # IV fit does not minimise its residual), so the best candidate walks to ⌊delay⌋ of its
        # estimate, one candidate per block, and falls back on the smallest IV residual over the
        # memory when its model does not map to a continuous one.
        self._residuals = None  # computed when asked for (selection_residuals) or needed below
        if self._gate and iv.n_updates:
            i = self._best
            mapped = discrete_to_sopdt(iv.theta[i] * self._scale, int(self.candidates[i]), dt_s=self.dt_s)
            if mapped[4]:
                j = int(np.clip(math.floor(mapped[3]), self.candidates[0], self.candidates[-1]) - self.candidates[0])
                self._best = i + int(np.sign(j - i))
            else:
                self._best = int(np.argmin(self.selection_residuals))
        i = self._best
        self._best_theta = iv.theta[i].tolist()
        # the auxiliary model follows the reported model (the candidate whose window holds the
        # delay) while it is a stable one; before the first update the window's own fit (else the
        # instruments would stay the nominal model's, poor ones, and the monitor would never see
        # the information that would let the estimator start)
        theta = iv.theta if (iv.n_updates and self._gate) else iv.window_theta
        est = self.estimate() if (iv.n_updates and self._gate) else None
        if est is None:
            mapped = discrete_to_sopdt(theta[i] * self._scale, int(self.candidates[i]), dt_s=self.dt_s)
            ok, j = mapped[4] and mapped[1] > 0, i
        else:
            ok, j = est.valid and est.a1 > 0, int(est.candidate - self.candidates[0])
        if ok:
            self._aux_index, self._aux_theta = j, theta[j].tolist()
        # the batch-means score needs many blocks before it is a covariance (one block gives a rank-one S)
        if iv.window_weight >= _MIN_BLOCKS * self.check_every:
            self.monitor.assess(iv.covariance(i, window=True), iv.residual_mean_square(i, window=True),
                                spans=iv.instrument_rank_ok(i))
        self._gate = not (self.freeze and not self.monitor.excited)

    def _rank(self) -> None:
        """Re-rank the candidates by their windowed least-squares residual (every ``check_every`` samples).

        The excitation is re-assessed on the best candidate's window half a block later.

        The windowed residual does not depend on how far each recursive estimator has
        converged (the a-priori errors do: right after a plant change they rank the
        candidates by adaptation speed, not by delay), and it goes on while frozen.
        """
        res = self._window.residual_sums()
        self._residuals = res
        j = int(np.argmin(res))
        # hysteresis: neighbouring candidates fit about equally well (see the module
        # docstring); flapping between them would only add noise. No re-ranking while
        # frozen: data that do not excite the model do not tell the delays apart either.
        if not self.frozen and res[j] < (1.0 - _SWITCH_MARGIN) * res[self._best]:
            self._best = j
        if self._monitor_window is not self._window:
            self._monitor_window.matrix  # fold it as well
        if self._assess_at == 0:
            r, w = self._monitor_window.folded()
            self.monitor.assess(r[self._best], w)

    def restart(self, relative_std: float = 0.5) -> None:
        """Widen every candidate's covariance by ``relative_std`` of the nominal scale, keeping θ.

        For a detected change of the plant: ``P ← P + relative_std²·C`` in the directions
        the data determine (A0, A1, tap sum and asymmetry; C the prior's shape), so the
        data before the change weigh no more than a prior of that width centred on the
        old estimate, instead of fading over the RLS memory (which would bias the new
        estimate for a few memories). The curvature direction is left alone. iv: the
        data before the change keep the weight :data:`IV_RESTART_KEEP` (``relative_std``
        is not used; the prior's information, the window the monitor judges and the
        auxiliary model are left as they are).
        """
        rel = _check_positive("relative_std", relative_std)
        if self._iv is not None:
            # iv: the old data weigh IV_RESTART_KEEP of a memory (the prior's information stays as it is)
            self._iv.restart(IV_RESTART_KEEP)
            return
        self._bank.restart(rel * rel * self._restart_shape, add=True)

    # --- read-out ----------------------------------------------------------------------------
    @property
    def n_updates(self) -> int:
        """Samples that updated the bank (frozen samples not counted)."""
        return self._bank.n_updates if self._iv is None else self._iv.n_updates

    @property
    def best_candidate(self) -> int:
        """Whole-sample delay m of the candidate with the smallest windowed residual."""
        return int(self.candidates[self._best])

    @property
    def selection_residuals(self) -> np.ndarray:
        """The candidates' windowed residual sums, (B,): rls least squares over the selection window (the
        ranking), iv each candidate's own IV fit over the memory (the fallback of the candidate walk)."""
        if self._residuals is None:
            self._residuals = self._iv.window_residuals()
        return self._residuals.copy()

    @property
    def bank(self) -> RlsBank:
        """The RLS bank (read-only use: its θ are scaled by the nominal magnitudes, in normalised units; rls only)."""
        return self._bank

    def candidate_theta(self, index: int) -> np.ndarray:
        """Regression parameters [A0, A1, B1, B2, B3] of bank entry ``index`` (taps for u/u_scale → y/y_scale)."""
        th = self._bank.theta_of(index) if self._iv is None else self._iv.theta[index]
        return th * self._scale

    @property
    def output_noise_std(self) -> float:
        """The output noise's standard deviation, white-equivalent, in the units of y (iv; NaN before any update).

        The equation error of the true model is the band-passed output noise through
        ``A(q) = Δ²/dt² + A1·Δq⁻¹/dt + A0·q⁻¹``, so the mean square residual of the
        reported candidate's fit over the memory (at its current θ, exact from the
        moments), divided by the noise gain ``Σ(a ∗ h)²`` of A and the band-pass h
        together, is the variance of a white sensor noise that would give it. Model
        error (right after a change, dynamics beyond the SOPDT) counts as noise too.
        """
        if self._iv is None or not self.n_updates:
            return math.nan
        est = self.estimate()
        j = int(est.candidate - self.candidates[0])
        ms = self._iv.residual_mean_square(j, window=True)
        a0, a1 = (float(v) for v in self._iv.window_theta[j, :2] * self._scale[:2])
        dt = self.dt_s
        c = [1.0 / dt**2, -2.0 / dt**2 + a0 + a1 / dt, 1.0 / dt**2 - a1 / dt]
        gain = float(np.asarray(c) @ self._bp_gram @ np.asarray(c))
        if not (math.isfinite(ms) and gain > 0):
            return math.nan
        return math.sqrt(ms / gain) * self.y_scale

    def _continuous(self, theta_scaled, m: int) -> np.ndarray:
        b0, a1, a0, delay, _ = discrete_to_sopdt(theta_scaled * self._scale, m, dt_s=self.dt_s)
        return np.array([b0 * self._b0_unit, a1, a0, delay * self.dt_s])

    def intervals(self, estimate: SopdtEstimate | None = None) -> dict[str, float]:
        """Half-widths of 95 % intervals of ``b0``, ``a1``, ``a0``, ``delay_s`` (iv; NaN for rls or before updates).

        The sandwich covariance of the reported candidate's regression parameters over
        the memory (:class:`~workbench.online.iv.BlockIv`: scaled by the residuals, so by
        the noise), mapped to the continuous parameters by the Jacobian of
        :func:`discrete_to_sopdt` (forward differences, steps 1e-7 of the scaled
        parameters, which are O(1)), times 1.96. ``estimate``: the current
        :meth:`estimate` if the caller has it (saves recomputing it).
        """
        keys = ("b0", "a1", "a0", "delay_s")
        nan = {k: math.nan for k in keys}
        if self._iv is None or not self.n_updates:
            return nan
        est = self.estimate() if estimate is None else estimate
        if not est.valid:
            return nan
        j = int(est.candidate - self.candidates[0])
        th = self._iv.theta[j]
        cov = self._iv.covariance(j)
        jac = np.empty((4, _N))
        base = self._continuous(th, est.candidate)
        for i in range(_N):
            h = 1e-7 * (1.0 + abs(th[i]))
            e = th.copy()
            e[i] += h
            jac[:, i] = (self._continuous(e, est.candidate) - base) / h
        var = np.einsum("ij,jk,ik->i", jac, cov, jac)
        return {k: (Z95 * math.sqrt(v) if v >= 0 and math.isfinite(v) else math.nan) for k, v in zip(keys, var)}

    def estimate(self) -> SopdtEstimate:
        """The current continuous model and delay (see the module docstring for which candidate)."""
        level, excited = self.monitor.level, self.monitor.excited
        if self.n_updates == 0:
            return SopdtEstimate(math.nan, math.nan, math.nan, math.nan, math.nan, self.best_candidate, False,
                                 excited, level, 0)
        i = self._best
        m = int(self.candidates[i])
        res = discrete_to_sopdt(self.candidate_theta(i), m, dt_s=self.dt_s)
        if res[4]:
            # report the candidate whose window [m, m+1] holds the estimate: its structure is exact
            j = int(np.clip(math.floor(res[3]), self.candidates[0], self.candidates[-1])) - int(self.candidates[0])
            if j != i:
                alt = discrete_to_sopdt(self.candidate_theta(j), int(self.candidates[j]), dt_s=self.dt_s)
                if alt[4]:
                    res, m = alt, int(self.candidates[j])
        b0, a1, a0, delay, valid = res
        return SopdtEstimate(b0=b0 * self._b0_unit, a1=a1, a0=a0, delay_s=delay * self.dt_s, delay_samples=delay, candidate=m,
                             valid=valid, excited=excited, excitation_level=level, n_updates=self.n_updates)


def to_physical(model: Sopdt | SopdtEstimate, *, stiffness_nm_per_rad: float | None = None,
                spring_n_per_m: float | None = None, input_gain_nm_per_a: float | None = None,
                params: KneeParams | None = None):
    """Inertia, damping, stiffness (motor domain) of an estimate: :func:`~workbench.ident.physical.physical_from_sopdt`.

    With the input gain known the measure spring is not: ``a0/b0 = k/(gain·c) = S_m·n/gain``
    (k = n²·S_total, c = n·S_total/S_m) gives it from the estimate itself, and the
    mapping then uses ``params.with_spring(S_m)`` for c, so a spring changed in the
    middle of a run shows as a new stiffness instead of being read through the old
    spring's output gain. Stiffness or spring known: as in identification.

    Raises
    ------
    ValueError, FitError
        As :func:`~workbench.ident.physical.physical_from_sopdt` (non-physical estimate,
        not exactly one known quantity).
    """
    from ..ident.physical import physical_from_sopdt

    m = model.sopdt() if isinstance(model, SopdtEstimate) else model
    p = retuned_build() if params is None else params
    if input_gain_nm_per_a is not None and stiffness_nm_per_rad is None and spring_n_per_m is None:
        if not (m.a0 > 0 and m.b0 > 0):
            raise FitError(f"non-physical model (a0 = {m.a0:.4g}, b0 = {m.b0:.4g})")
        spring = m.a0 * float(input_gain_nm_per_a) / (m.b0 * p.motor_to_cable_m_per_rad)
        if not (math.isfinite(spring) and spring > 0):
            raise FitError(f"non-physical measure spring {spring:.4g} N/m implied by the estimate")
        p = p.with_spring(spring)
    return physical_from_sopdt(m, stiffness_nm_per_rad=stiffness_nm_per_rad, spring_n_per_m=spring_n_per_m,
                               input_gain_nm_per_a=input_gain_nm_per_a, params=p)


class BatchedOnlineSopdt:
    """N :class:`OnlineSopdt` (estimator ``rls``, compiled engine) of the same settings, advanced together.

    For N scenarios in lockstep (a sweep, the self-tuning LQG): every per-estimator array
    (prefilter states, input ring, the RLS bank's ``[S | θ]``, the windowed information,
    the excitation monitor's noise floor and decision) gets a leading axis N, one compiled
    call (:func:`workbench.online._kernels.sopdt_rls_batch_step`) does every scenario's
    sample, and the per-block work (ranking the candidates, the monitor's assessment) is
    vectorised over the scenarios. Scenario i's estimate equals that of an
    :class:`OnlineSopdt` with the same keyword arguments fed scenario i's samples, to
    rounding (``tests/online/test_sopdt_batched.py``).

    Parameters
    ----------
    n_scenarios : int
        N.
    **options
        :class:`OnlineSopdt`'s keyword arguments. Not supported here (ValueError):
        ``estimator="iv"``, ``engine="numpy"``, an ``excitation_window_s`` other than the
        selection window.
    """

    def __init__(self, n_scenarios: int, **options):
        if isinstance(n_scenarios, bool) or not isinstance(n_scenarios, (int, np.integer)) or n_scenarios < 1:
            raise ValueError(f"n_scenarios must be an integer >= 1, got {n_scenarios!r}")
        if options.get("estimator", "rls") != "rls" or options.get("engine", "compiled") != "compiled":
            raise ValueError("BatchedOnlineSopdt runs estimator 'rls' on the compiled engine only")
        ref = OnlineSopdt(**options)  # the settings, checked, and every state array at its start
        if ref._monitor_window is not ref._window:
            raise ValueError("BatchedOnlineSopdt: excitation_window_s must equal selection_window_s")
        self.n = n = int(n_scenarios)
        self.reference = ref
        self.dt_s, self.candidates, self.freeze = ref.dt_s, ref.candidates, ref.freeze
        self.check_every = ref.check_every
        self._assess_at = ref._assess_at
        self._scale, self._b0_unit = ref._scale, ref._b0_unit
        self._k = compiled()

        def stack(a):
            return np.array(np.broadcast_to(a, (n,) + np.shape(a)), order="C")  # a writable copy, also for N = 1

        self._fs, self._ks, self._ubuf, self._phi = stack(ref._fs), stack(ref._ks), stack(ref._ubuf), stack(ref._phi)
        aug, ist, self._c, trace, room, self._q_arg, work = ref._bank_state
        self._aug, self._ist, self._trace, self._room, self._work = (stack(a) for a in (aug, ist, trace, room, work))
        self._consts = (ref._sos_arr, ref._zi_arr, ref._cs)
        self._cand, self._tap_scale = ref._cand, ref._tap_scale
        self._zrow_idle = stack(ref._zrow_idle)
        self._warmup = ref._warmup
        self._seen = 0
        # the windowed information (one window ranks the candidates and feeds the monitor)
        w = ref._window
        self._block, self._rho, self._wts = w.block, w.rho, w._w
        b = self.candidates.size
        self._z = np.empty((w.block, n, b, _N + 1))  # rows of a block, (N, B, 6) each: contiguous for the kernel
        self._r = np.zeros((n, b, _N + 1, _N + 1))
        self._fill, self._weight = 0, 0.0
        self._count = 0
        self.best = np.full(n, ref._best, dtype=np.int64)
        self.frozen = np.ones(n, dtype=bool)
        self.residuals = np.full((n, b), math.inf)
        self.last_error = np.full(n, math.nan)
        # the monitor (an ExcitationMonitor on a reference θ: its yardstick is a constant)
        mon = ref.monitor
        self._mon = mon
        scale = np.abs(mon.scale_combinations @ np.asarray(mon.reference_theta(), dtype=float))
        self._mon_scale = scale if not mon._default_combinations else None
        self.level = np.full(n, math.inf)
        self.excited = np.zeros(n, dtype=bool)
        self.noise_variance = np.full(n, math.nan)

    # --- per sample ------------------------------------------------------------------------
    def update(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One sample of every scenario, ``u`` and ``y`` (N,); returns the best candidates' errors (N,) (NaN: start-up)."""
        u = np.ascontiguousarray(u, dtype=float)
        y = np.ascontiguousarray(y, dtype=float)
        if u.shape != (self.n,) or y.shape != (self.n,):
            raise ValueError(f"u and y must have shape ({self.n},), got {u.shape} and {y.shape}")
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise ValueError("non-finite sample")
        sos, zi, cs = self._consts
        kern = self._k.sopdt_rls_batch_step
        e = self.last_error
        if self._seen < self._warmup:  # all scenarios started together: the start-up is common
            kern(u, y, self._phi, self._zrow_idle, self._fs, self._ks, sos, zi, cs, self._ubuf, self._cand,
                 self._tap_scale, np.zeros(self.n, dtype=bool), np.zeros(self.n, dtype=np.int64), self._aug,
                 self._ist, self._c, self._trace, self._room, self._q_arg, self._work, e)
            self._seen += 1
            e[:] = math.nan
            return e.copy()
        self._seen += 1
        frozen = ~self.excited if self.freeze else np.zeros(self.n, dtype=bool)
        if self._fill == self._block:
            self._fold()
        kern(u, y, self._phi, self._z[self._fill], self._fs, self._ks, sos, zi, cs, self._ubuf, self._cand,
             self._tap_scale, frozen, self.best, self._aug, self._ist, self._c, self._trace, self._room, self._q_arg,
             self._work, e)
        self._fill += 1
        self.frozen = frozen
        self._count += 1
        if self._count == self.check_every:
            self._count = 0
            self._rank()
        elif self._count == self._assess_at:
            self._assess()
        return e.copy()

    def _fold(self) -> None:
        """:meth:`WindowedInformation._fold` of every scenario's window at once."""
        k = self._fill
        if k == 0:
            return
        z = self._z[:k]  # (k, N, B, 6)
        w = self._wts[self._block - k:]
        decay = self._rho**k
        self._r *= decay
        self._r += np.matmul(z.transpose(1, 2, 3, 0) * w, z.transpose(1, 2, 0, 3))
        self._weight = decay * self._weight + float(w.sum())
        self._fill = 0

    def _rank(self) -> None:
        """:meth:`OnlineSopdt._rank` of every scenario (the windowed residuals, the switch with hysteresis)."""
        self._fold()
        r = self._r
        d = np.einsum("...ii->...i", r)
        ridge = 1e-12 * np.maximum(d, 1e-300)
        chol = np.linalg.cholesky(r + ridge[..., None] * np.eye(_N + 1))
        res = chol[..., -1, -1] ** 2
        self.residuals = res
        rows = np.arange(self.n)
        j = np.argmin(res, axis=1)
        switch = ~self.frozen & (res[rows, j] < (1.0 - _SWITCH_MARGIN) * res[rows, self.best])
        self.best = np.where(switch, j, self.best)
        if self._assess_at == 0:
            self._assess()

    def _assess(self) -> None:
        """:meth:`ExcitationMonitor.assess` of every scenario on its best candidate's window (as of the last fold).

        The products keep the reference's shapes and memory layout, stacked ((5, 5) @ (5,) as
        (N, 5, 5) @ (N, 5, 1) on the same strided column, the dot product as (N, 1, 5) @ (N, 5, 1)),
        so numpy makes the same BLAS call per scenario, and the scalar steps (the power of the
        noise floor) are done in Python floats as there: the decisions are the reference's.
        """
        mon, n = self._mon, _N
        weight = self._weight
        level = np.full(self.n, math.inf)
        r_all = self._r[np.arange(self.n), self.best]  # (N, 6, 6), each as r[best] of one window
        ryy = r_all[:, n, n]
        diag = np.einsum("sii->si", r_all[:, :n, :n]).copy()
        # the reference's early returns, in its comparisons (NaN compares as it does there)
        ok = (ryy > 0) & ~np.any(diag <= 0, axis=1) if weight > n + 1 else np.zeros(self.n, dtype=bool)
        idx = np.flatnonzero(ok)
        if idx.size:
            r_aug = r_all[idx]
            dd = 1.0 / np.sqrt(diag[idx])
            outer = dd[:, :, None] * dd[:, None, :]
            w, v = np.linalg.eigh(r_aug[:, :n, :n] * outer)
            regular = ~(w[:, 0] <= _SINGULAR_RTOL * w[:, -1])
            idx, r_aug, w, v, outer = idx[regular], r_aug[regular], w[regular], v[regular], outer[regular]
        if idx.size:
            inv = np.matmul(v / w[:, None, :], v.transpose(0, 2, 1)) * outer
            rpy = r_aug[:, :n, n:]  # (N, 5, 1): the column r_aug[:n, n] of each, strided as there
            theta = np.matmul(inv, rpy)
            fit = np.matmul(r_aug[:, None, :n, n], theta)[:, 0, 0]
            gain = mon._noise_gain
            nv_all = self.noise_variance
            sigma2 = np.empty(idx.size)
            for j, s in enumerate(idx.tolist()):  # a few float operations per scenario, as in the reference
                ryy_s = float(ryy[s])
                resid = max(ryy_s - float(fit[j]), 0.0)
                sigma2_w = max(resid / max(weight - n, 1.0), 1e-24 * ryy_s / weight)
                nv = float(nv_all[s])
                if not math.isfinite(nv) or sigma2_w < nv:
                    nv = sigma2_w
                else:
                    nv *= (sigma2_w / nv) ** gain
                nv_all[s] = nv
                sigma2[j] = min(sigma2_w, nv)
            t = mon.combinations
            cov = sigma2[:, None, None] * np.matmul(np.matmul(t, inv), t.T)
            scale = self._mon_scale
            if scale is None:  # judged relative to the window's own estimate, with the floor
                scale = np.abs(np.matmul(mon.scale_combinations, theta)[:, :, 0])
                floor = mon.floor_fraction * np.sqrt(ryy[idx] / weight)[:, None] / np.sqrt(diag[idx] / weight)
                scale = np.maximum(scale, floor)
            else:
                scale = np.broadcast_to(scale, (idx.size, scale.size))
            good = ~np.any(scale <= 0, axis=1)
            cov_rel = cov / (scale[:, :, None] * scale[:, None, :])
            top = np.linalg.eigvalsh(cov_rel)[:, -1]
            level[idx[good]] = np.sqrt(np.maximum(top[good], 0.0))
        self.level = level
        self.excited = level <= mon.threshold

    # --- read-out ----------------------------------------------------------------------------
    @property
    def n_updates(self) -> np.ndarray:
        """Samples that updated each scenario's bank (frozen samples not counted), (N,)."""
        return self._ist[:, 2].copy()

    def candidate_theta(self, scenario: int, index: int) -> np.ndarray:
        """As :meth:`OnlineSopdt.candidate_theta`, of scenario ``scenario``."""
        return self._aug[scenario, index, :, _N] * self._scale

    def estimate(self, scenario: int) -> SopdtEstimate:
        """Scenario ``scenario``'s :meth:`OnlineSopdt.estimate`."""
        s = int(scenario)
        level, excited = float(self.level[s]), bool(self.excited[s])
        n_up = int(self._ist[s, 2])
        cand = self.candidates
        i = int(self.best[s])
        if n_up == 0:
            return SopdtEstimate(math.nan, math.nan, math.nan, math.nan, math.nan, int(cand[i]), False, excited,
                                 level, 0)
        m = int(cand[i])
        res = discrete_to_sopdt(self.candidate_theta(s, i), m, dt_s=self.dt_s)
        if res[4]:
            j = int(np.clip(math.floor(res[3]), cand[0], cand[-1])) - int(cand[0])
            if j != i:
                alt = discrete_to_sopdt(self.candidate_theta(s, j), int(cand[j]), dt_s=self.dt_s)
                if alt[4]:
                    res, m = alt, int(cand[j])
        b0, a1, a0, delay, valid = res
        return SopdtEstimate(b0=b0 * self._b0_unit, a1=a1, a0=a0, delay_s=delay * self.dt_s, delay_samples=delay,
                             candidate=m, valid=valid, excited=excited, excitation_level=level, n_updates=n_up)
