"""The closed loop compiled: :func:`workbench.sim.simulate`'s step and the fixed controllers in one numba loop.

The numpy simulator (:mod:`workbench.sim`) makes ~55 numpy calls per sample on (N,) arrays,
so it costs a few hundred µs per step whatever N. Here the whole step of one scenario (sensors
``y = C x``, noise and quantisation, the controller, the ring-buffered fractional delay,
saturation, the implicit Coulomb/stiction friction, the exact ZOH update) is scalar code
compiled with numba: the time loop runs inside, scenarios outside in a ``prange`` (the
scenarios are independent), the state stays in registers and L1, and each output is written
once. The numpy path stays the reference: same equations in the same order, the same noise
(the per-scenario streams of :func:`workbench.sim._noise_source`, drawn in numpy in the same
1024-sample blocks and handed to the kernel block by block), so the two agree to rounding
(``tests/test_kernel.py``: 1e-10 relative for every controller the kernel runs).

Controllers the kernel runs (exact types; a subclass may override ``step``, so it runs on
the numpy path): :class:`workbench.control.lqg.LqgController` (any ``delay_compensation``,
one or two measured outputs), :class:`workbench.control.lqg_kf.KalmanLqgController`
(``lqg_kf``), :class:`workbench.control.pid.PidController`, and the MRAS layers:
:class:`workbench.adaptive.mrac.KneeMrac` (rules ``mit``, ``mit-normalised``, ``lyapunov``; its
projection bounds, σ-leakage, dead zone, and the freezes on a still reference and a torque at
its limit), alone or under :class:`workbench.adaptive.supervisor.Supervisor` with a
``KalmanLqgController`` fallback (the registry's ``lqg_mit``, ``lqg_lyapunov``: its LVDT checks,
latched fallbacks, blend, torque and torque-rate limits). Each is the numpy class's ``step``
written out for one scenario, the same equations in the same order (``_adaptive_step``).
Anything else (the self-tuning LQG, a researcher's prototype) runs on the numpy path through
the :class:`workbench.sim.Controller` protocol: :func:`supported` says which, and why not.

Two ways out:

* :func:`simulate_compiled`: the full :class:`workbench.sim.SimResult`, like ``simulate``
  (:func:`simulate_compiled_state` adds an MRAS layer's final adapted gains and supervisor
  counters, :class:`AdaptiveState`: the kernel reads a controller, it never steps it);
* :func:`sweep_metrics`: only the sweep's per-scenario metrics (those of
  :func:`workbench.control.robustness.tracking_metrics` and ``loop_stable``), accumulated
  in the loop. No trace is kept: the stability criterion's deviation ``y(t) − y(t − P)``
  needs the last P samples of the true LVDT (P the reference's period, 250 for the 4 Hz
  sine), a ring of P values per scenario, and nothing else.

Compilation: one function and the MRAS layer's sample (``_adaptive_step``, its helpers inlined
into it), ``cache=True`` (numba's on-disk cache beside this file, or in ``NUMBA_CACHE_DIR``), so
only the first process on a machine pays it: 18 s measured on the benchmark's loaded two-core
machine before the MRAS layers, which add about 60 % (side by side on a machine loaded 5-fold:
34 s without them, 55 s with; see ``_build``; ``workbench bench``, kernel section); a later process
imports numba and loads the compiled kernel in about 2 s. Editing this file invalidates the cache.

Threads: ``prange`` over groups of :data:`LANES` scenarios (numba's threads, all cores by
default; ``threads=`` sets them per call). Each scenario's arithmetic is the same whatever the
threads, lanes or chunking, so the rows of a sweep do not depend on them.
"""

from __future__ import annotations

import contextlib
import math
import threading
from dataclasses import dataclass

import numpy as np

from .sim import DiscretePlant, SimResult, _noise_source

__all__ = ["supported", "unsupported_reason", "available", "simulate_compiled", "simulate_compiled_state",
           "sweep_metrics", "KernelMetrics", "AdaptiveState", "warm_up", "NOISE_BLOCK"]

#: Scenarios stepped side by side in the innermost loop (see the kernel's comment); results do not depend on it.
LANES = 8
#: Samples per noise block: must be the numpy path's (``simulate``'s ``chunk``) so the streams align.
NOISE_BLOCK = 1024

_NONE, _LQG, _KF, _PID, _MRAS, _SUP = 0, 1, 2, 3, 4, 5
_RULES = {"mit": 0, "mit-normalised": 1, "lyapunov": 2}
_MODES = {"none": 0, "aligned": 1, "predict": 2}
#: metric accumulators per scenario (columns of ``acc``), then one per deviation window
(_A_E2, _A_Y2, _A_R2, _A_PEAK_TAU, _A_RATE2, _A_PREV_TAU, _A_SAT_W, _A_FINITE, _A_MAX_Y_HALF, _A_SAT_HALF,
 _A_PEAK_Y, _A_DEV) = range(12)


def _jit():
    import numba

    return numba


_kernel_fn = None


def _compiled():
    global _kernel_fn
    if _kernel_fn is None:
        _kernel_fn = _build()
    return _kernel_fn


def _clip(v, lo, hi):
    """``np.clip`` of one value: NaN in any argument gives NaN (numpy's _NPY_MIN(_NPY_MAX(v, lo), hi))."""
    if v != v or lo != lo or hi != hi:
        return math.nan
    t = v if v > lo else lo
    return t if t < hi else hi


# --- the MRAS layers (KneeMrac, alone or under the Supervisor with its lqg_kf fallback) ----------
# Scalars of the adaptive kinds in ``cf`` (indices), the 3-vectors (θ₀, bounds, Γ_θ) at their first index
(_F_KDC, _F_LIM, _F_GAIN, _F_KFRATE, _F_LAM, _F_MINR2, _F_GAMMA, _F_ALPHA, _F_SIGMA, _F_DZ, _F_DT, _F_KMAX) = range(12)
_F_TH0, _F_LO, _F_HI, _F_GT = 12, 15, 18, 21
(_F_SGAIN, _F_SLIM, _F_SRATE, _F_ELIM, _F_SLAM, _F_SPIKE, _F_BLEND) = range(24, 31)
_F_BLO, _F_BHI = 31, 34
(_F_FKDC, _F_FLIM, _F_FGAIN, _F_FRATE, _F_CLIPTOL) = range(37, 42)
_N_CF = 42
#: the supervisor's state, after its offset in ``cs``
(_S_YGOOD, _S_HAVE, _S_BAD, _S_SAME, _S_RPREV, _S_YPREV, _S_E2, _S_W, _S_FALLEN, _S_TAUPREV, _S_COUNT,
 _S_FALL_K) = range(12)
_S_WIDTH = 12
#: ``ci`` of the adaptive kinds: rule, m, ring length m + 1, p (adapted gains), freeze on saturation,
#: supervisor has bounds, stuck and fault sample counts, then the offsets in ``cs`` (see _layout)
_I_OFF = 8
_OFFSETS = ("xhat", "ring", "xm", "xm_ring", "phi_prev", "frozen", "r2", "theta", "e", "kappa", "violations", "r_f",
            "sup", "fb_xhat", "fb_ring", "fb_r_f")


def _kf_step(i, h, y, m, cm1, r0, cw, w0, cvec, v0, cs, oxh, orb):
    """KalmanLqgController.estimate(y) then .predict() of scenario i on its state in ``cs``: returns x_p.

    Matrices from row ``r0`` of ``cm1`` (Φ, then Φᵐ), weights from row ``w0`` of ``cw``, vectors
    from row ``v0`` of ``cvec`` (Γ, c, L); the torque ring (length m + 1, written twice) at ``orb``.
    """
    old = cs[i, orb + h]  # buf[:, 0]: the torque acting now
    x0, x1 = cs[i, oxh], cs[i, oxh + 1]
    p0 = (x0 * cm1[r0, 0] + x1 * cm1[r0, 1]) + old * cvec[v0, 0]
    p1 = (x0 * cm1[r0 + 1, 0] + x1 * cm1[r0 + 1, 1]) + old * cvec[v0, 1]
    innov = y - (p0 * cvec[v0 + 1, 0] + p1 * cvec[v0 + 1, 1])
    x0 = p0 + innov * cvec[v0 + 2, 0]
    x1 = p1 + innov * cvec[v0 + 2, 1]
    cs[i, oxh] = x0
    cs[i, oxh + 1] = x1
    a0 = x0 * cm1[r0 + 2, 0] + x1 * cm1[r0 + 2, 1]
    a1 = x0 * cm1[r0 + 3, 0] + x1 * cm1[r0 + 3, 1]
    b0 = 0.0
    b1 = 0.0
    base = orb + h + 1  # buf[:, 1:], contiguous in the doubled ring
    for j in range(m):
        bj = cs[i, base + j]
        b0 += bj * cw[w0, j]
        b1 += bj * cw[w0 + 1, j]
    return a0 + b0, a1 + b1


def _reference_step(i, rk, rate, cs, o):
    """KalmanLqgController.reference: r_f moves towards r by at most ``rate`` per sample."""
    if math.isfinite(rate):
        rf = cs[i, o] + _clip(rk - cs[i, o], -rate, rate)
    else:
        rf = rk
    cs[i, o] = rf
    return rf


def _fall(i, k, cs, os_):
    """Supervisor._fall_back for one scenario: latch, count once, note the sample."""
    if cs[i, os_ + _S_FALLEN] == 0.0:
        cs[i, os_ + _S_FALLEN] = 1.0
        cs[i, os_ + _S_COUNT] += 1.0
        cs[i, os_ + _S_FALL_K] = k


def _adaptive_step(i, k, h, rk, y0, kind, cm1, cw, cvec, cf, ci, cs):
    """One sample of KneeMrac.step (kind _MRAS) or of Supervisor(KneeMrac, lqg_kf).step (_SUP): u[k].

    The numpy classes' equations in their order (workbench/adaptive/mrac.py, supervisor.py,
    control/lqg_kf.py), one scenario, its state in ``cs[i]``.
    """
    rule, m, lb, p = ci[0], ci[1], ci[2], ci[3]
    o = _I_OFF
    oxh, orb, oxm, omb, opp, ofz = ci[o], ci[o + 1], ci[o + 2], ci[o + 3], ci[o + 4], ci[o + 5]
    or2, oth, oe, okr, ocv, orf = ci[o + 6], ci[o + 7], ci[o + 8], ci[o + 9], ci[o + 10], ci[o + 11]
    os_ = ci[o + 12]
    y = y0
    if kind == _SUP:
        # the LVDT checked: a non-finite reading or a spike is held; a reading frozen while r moves counts
        finite = math.isfinite(y0)
        jump = finite and cs[i, os_ + _S_HAVE] > 0.0 and abs(y0 - cs[i, os_ + _S_YGOOD]) > cf[_F_SPIKE]
        valid = finite and not jump
        bad = 0.0 if valid else cs[i, os_ + _S_BAD] + 1.0
        cs[i, os_ + _S_BAD] = bad
        if not valid and bad == 1.0:
            cs[i, os_ + _S_COUNT] += 1.0
        if valid:
            cs[i, os_ + _S_YGOOD] = y0
            cs[i, os_ + _S_HAVE] = 1.0
        yp = cs[i, os_ + _S_YPREV]
        if valid and y0 == yp and abs(rk - cs[i, os_ + _S_RPREV]) > 0:
            cs[i, os_ + _S_SAME] += 1.0
        elif valid and y0 != yp:
            cs[i, os_ + _S_SAME] = 0.0
        if valid:
            cs[i, os_ + _S_YPREV] = y0
        cs[i, os_ + _S_RPREV] = rk
        if bad >= ci[7]:
            _fall(i, k, cs, os_)
        if cs[i, os_ + _S_SAME] >= ci[6]:
            _fall(i, k, cs, os_)
        y = cs[i, os_ + _S_YGOOD]

    # --- KneeMrac.step ---
    rf = _reference_step(i, rk, cf[_F_KFRATE], cs, orf)
    z0, z1 = _kf_step(i, h, y, m, cm1, 0, cw, 0, cvec, 0, cs, oxh, orb)
    lam = cf[_F_LAM]
    r2 = (1 - lam) * cs[i, or2] + lam * (rk * rk)
    cs[i, or2] = r2
    quiet = r2 < cf[_F_MINR2]
    lim, kdc, dt, sig, dz = cf[_F_LIM], cf[_F_KDC], cf[_F_DT], cf[_F_SIGMA], cf[_F_DZ]
    k0_, k1_ = cvec[3, 0], cvec[3, 1]
    freeze = ci[4] != 0
    if rule == 2:  # lyapunov
        ph0 = kdc * rf
        ph1 = -k0_ * z0
        ph2 = -k1_ * z1
        e0 = z0 - cs[i, oxm]
        e1 = z1 - cs[i, oxm + 1]
        cs[i, oe] = e0
        cs[i, oe + 1] = e1
        sv = e0 * cvec[6, 0] + e1 * cvec[6, 1]
        if k > 0:
            active = abs(sv) >= dz and cs[i, ofz] == 0.0
            for j in range(3):
                th = cs[i, oth + j]
                rate = -(cf[_F_GT + j] * cs[i, opp + j] * sv) / dt
                rate = rate - sig * (th - cf[_F_TH0 + j])
                if not active:
                    rate = 0.0
                cs[i, oth + j] = _clip(th + dt * rate, cf[_F_LO + j], cf[_F_HI + j])
        kr = (cf[_F_GT] * (ph0 * ph0) + cf[_F_GT + 1] * (ph1 * ph1) + cf[_F_GT + 2] * (ph2 * ph2)) / cf[_F_KMAX]
        cs[i, okr] = kr
        if kr >= 1:
            cs[i, ocv] += 1.0
        tau = cs[i, oth] * ph0 + cs[i, oth + 1] * ph1 + cs[i, oth + 2] * ph2
        cs[i, opp] = ph0
        cs[i, opp + 1] = ph1
        cs[i, opp + 2] = ph2
    else:  # mit, mit-normalised: the input gain
        u_kf = -(z0 * k0_ + z1 * k1_) + kdc * rf
        slot = omb + 2 * h  # the model's state m samples ago
        ymod = cs[i, slot] * cvec[5, 0] + cs[i, slot + 1] * cvec[5, 1]
        e_y = y - ymod
        rate = -cf[_F_GAMMA] * e_y * ymod
        if rule == 1:
            rate = rate / (cf[_F_ALPHA] + ymod * ymod)
        th = cs[i, oth]
        tau = th * u_kf
        frozen = quiet or (abs(tau) >= lim and freeze)
        rate = rate - sig * (th - cf[_F_TH0])
        if not (abs(e_y) >= dz) or frozen:
            rate = 0.0
        cs[i, oth] = _clip(th + dt * rate, cf[_F_LO], cf[_F_HI])
    tau_c = _clip(tau, -lim, lim)
    cs[i, ofz] = 1.0 if (quiet or (abs(tau) >= lim and freeze)) else 0.0
    cs[i, orb + h] = tau_c  # kf.push: the filter sees the torque sent
    cs[i, orb + lb + h] = tau_c
    x0, x1 = cs[i, oxm], cs[i, oxm + 1]
    n0 = (x0 * cm1[4, 0] + x1 * cm1[4, 1]) + rf * cvec[4, 0]
    n1 = (x0 * cm1[5, 0] + x1 * cm1[5, 1]) + rf * cvec[4, 1]
    cs[i, oxm] = n0
    cs[i, oxm + 1] = n1
    cs[i, omb + 2 * h] = n0
    cs[i, omb + 2 * h + 1] = n1
    u_p = tau_c / cf[_F_GAIN]
    if kind != _SUP:
        return u_p

    # --- the fallback lqg_kf on the same checked reading, then the Supervisor's blend and limits ---
    ofx, ofb, ofr = ci[o + 13], ci[o + 14], ci[o + 15]
    rf2 = _reference_step(i, rk, cf[_F_FRATE], cs, ofr)
    f0, f1 = _kf_step(i, h, y, m, cm1, 6, cw, 2, cvec, 7, cs, ofx, ofb)
    flim = cf[_F_FLIM]
    tau_f = _clip(-(f0 * cvec[10, 0] + f1 * cvec[10, 1]) + cf[_F_FKDC] * rf2, -flim, flim)
    cs[i, ofb + h] = tau_f
    cs[i, ofb + lb + h] = tau_f
    u_f = tau_f / cf[_F_FGAIN]
    if ci[5] != 0:
        out = False
        for j in range(p):
            th = cs[i, oth + j]
            if th < cf[_F_BLO + j] or th > cf[_F_BHI + j]:
                out = True
        if out:
            _fall(i, k, cs, os_)
    slam = cf[_F_SLAM]
    d = cs[i, os_ + _S_YGOOD] - rk
    e2 = (1 - slam) * cs[i, os_ + _S_E2] + slam * (d * d)
    cs[i, os_ + _S_E2] = e2
    if math.sqrt(e2) > cf[_F_ELIM]:
        _fall(i, k, cs, os_)
    if not math.isfinite(u_p):
        _fall(i, k, cs, os_)
        u_p = 0.0
    target = 0.0 if cs[i, os_ + _S_FALLEN] != 0.0 else 1.0
    w = cs[i, os_ + _S_W]
    bs = cf[_F_BLEND]
    w = _clip(w + _clip(target - w, -bs, bs), 0.0, 1.0)
    cs[i, os_ + _S_W] = w
    sg = cf[_F_SGAIN]
    tau = sg * (w * u_p + (1 - w) * u_f)
    slim, srate = cf[_F_SLIM], cf[_F_SRATE]
    tp = cs[i, os_ + _S_TAUPREV]
    tl = _clip(_clip(tau, -slim, slim), tp - srate, tp + srate)
    if abs(tl - tau) > cf[_F_CLIPTOL]:
        cs[i, os_ + _S_COUNT] += 1.0
    cs[i, os_ + _S_TAUPREV] = tl
    return tl / sg


def _build():
    global _clip, _kf_step, _reference_step, _fall, _adaptive_step
    nb = _jit()
    prange = nb.prange
    if not hasattr(_clip, "py_func"):
        # module-level dispatchers (a closure's would defeat numba's cache), compiled lazily with the kernel
        jit = nb.njit(cache=True, nogil=True, error_model="numpy")
        _clip = jit(_clip)  # scalars only: LLVM inlines it
        # The functions taking arrays inlined in numba's IR: called, they pass the arrays every sample.
        # Measured side by side (sweep_metrics, no sensors, one thread; first compile, loaded machine):
        # the MRAS sample 1.41x the LQG's inlined, 1.91x with _adaptive_step called; the first
        # compile 55 s inlined, 35 s with _adaptive_step called (34 s without the MRAS layers).
        # The sweeps' speed wins: the compile is paid once per machine.
        inl = nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
        _kf_step = inl(_kf_step)
        _reference_step = inl(_reference_step)
        _fall = inl(_fall)
        _adaptive_step = inl(_adaptive_step)

    @nb.njit(cache=True, parallel=True, nogil=True, fastmath=False, error_model="numpy")
    def block(k0, k1, n_steps,
              ad, b_new, b_old, b_tq, c, dm, gain, lim, coul, stic, nstd, res, iv,
              has_fraction, fmask, has_friction, noisy, noise, ref, load, has_load,
              x, stuck, ubuf, tripped, fault,
              kind, cm1, cm2, cw, cvec, cgy, cols, cf, ci, cs,
              keep, tr_u, tr_tau, tr_f, tr_sat, tr_y, tr_yt, keep_x, tr_x,
              do_metrics, mi, dt, acc, yring):
        n = x.shape[0]
        nx = x.shape[1]
        ny = c.shape[1]
        blen = ubuf.shape[1]
        nc = cm1.shape[0]
        shared_ref = ref.shape[0] == 1
        # metrics layout (mi): window start, half start, period P, first deviation edge, window width w,
        # number of windows, lvdt index
        kw0, kh0, per, e0, ww, nwin, il = mi[0], mi[1], mi[2], mi[3], mi[4], mi[5], mi[6]
        # Scenarios in groups of LANES, the lanes innermost: one scenario's step is a chain of
        # dependent operations (C x, the controller, Φ x, the friction's division), so lanes
        # side by side let the CPU overlap their chains; the groups run in parallel.
        n_groups = (n + LANES - 1) // LANES
        lb = ci[2] if (kind == _LQG or kind == _KF or kind == _MRAS or kind == _SUP) else 1
        for grp in prange(n_groups):
            i0 = grp * LANES
            i1 = min(i0 + LANES, n)
            xf = np.empty((LANES, nx))
            ym = np.empty((LANES, ny))
            yt = np.empty((LANES, ny))
            xp = np.empty((LANES, max(nc, 1)))
            xn = np.empty((LANES, max(nc, 1)))
            # ring positions, advanced by one per sample (an integer % per access costs more than the step's flops)
            h = k0 % lb                         # k % lb: the controller's oldest command
            wpos = k0 % blen                    # k % blen: where u[k] goes
            ypos = k0 % per if per > 0 else 0   # y[k − P]
            for k in range(k0, k1):
                for i in range(i0, i1):
                    l = i - i0
                    if keep_x:
                        for j in range(nx):
                            tr_x[i, k, j] = x[i, j]
                    four = nx == 4  # the knee's two-domain model, written out (a loop of unknown length is ~3x slower)
                    if four:
                        x0, x1, x2, x3 = x[i, 0], x[i, 1], x[i, 2], x[i, 3]
                    for o in range(ny):
                        if four:
                            s = c[i, o, 0] * x0 + c[i, o, 1] * x1 + c[i, o, 2] * x2 + c[i, o, 3] * x3
                        else:
                            s = 0.0
                            for j in range(nx):
                                s += c[i, o, j] * x[i, j]
                        yt[l, o] = s
                        if noisy:
                            v = s + nstd[i, o] * noise[i, k - k0, o]
                        else:
                            v = s
                        q = res[i, o]
                        if q > 0:
                            v = np.round(v / q) * q
                        ym[l, o] = v
                    rk = ref[0, k] if shared_ref else ref[i, k]

                    # --- the controller: u[k] from (r[k], y[k]) -----------------------------------------
                    u = 0.0
                    if kind == _LQG or kind == _KF:
                        kdc, clim, cgain, rate = cf[0], cf[1], cf[2], cf[3]
                        mode, m = ci[0], ci[1]
                        # the command ring is written twice (at h and h + lb), so m consecutive entries from any
                        # h are one contiguous run: no wrap test in the prediction's dot product
                        r_off = nc + 2 * ci[2]  # r_f after x_hat and the ring
                        if math.isfinite(rate):
                            d_r = rk - cs[i, r_off]
                            if d_r > rate:
                                d_r = rate
                            elif d_r < -rate:
                                d_r = -rate
                            rf = cs[i, r_off] + d_r
                        else:
                            rf = rk
                        cs[i, r_off] = rf
                        if kind == _KF:
                            # x_prior = Φ x̂ + Γ u[k−1−m]; x̂ = x_prior + L (y_lvdt − c x_prior)
                            old = cs[i, nc + h]
                            for a in range(nc):
                                s = 0.0
                                for b in range(nc):
                                    s += cm2[a, b] * cs[i, b]
                                xp[l, a] = s + old * cvec[1, a]
                            s = 0.0
                            for a in range(nc):
                                s += xp[l, a] * cvec[2, a]
                            innov = ym[l, 0] - s
                            for a in range(nc):
                                cs[i, a] = xp[l, a] + innov * cvec[3, a]
                            # prediction Φᵐ x̂ + Σ w_j u[k−m+j]
                            fb = 0.0
                            for a in range(nc):
                                s = 0.0
                                for b in range(nc):
                                    s += cm1[a, b] * cs[i, b]
                                base = nc + h + 1
                                for jj in range(m):
                                    s += cw[a, jj] * cs[i, base + jj]
                                fb += cvec[0, a] * s
                            tau = -fb + kdc * rf
                            if tau > clim:
                                tau = clim
                            elif tau < -clim:
                                tau = -clim
                            cs[i, nc + h] = tau
                            cs[i, nc + lb + h] = tau
                        else:
                            fb = 0.0
                            predict = mode == 2 and m > 0
                            two = nc == 2 and predict  # the report's design: both chains in one pass
                            if two:
                                h0, h1 = cs[i, 0], cs[i, 1]
                                s0 = cm1[0, 0] * h0 + cm1[0, 1] * h1
                                s1 = cm1[1, 0] * h0 + cm1[1, 1] * h1
                                base = nc + h
                                for jj in range(m):
                                    bj = cs[i, base + jj]
                                    s0 += cw[0, jj] * bj
                                    s1 += cw[1, jj] * bj
                                fb = cvec[0, 0] * s0 + cvec[0, 1] * s1
                            for a in range(0 if two else nc):
                                if predict:
                                    s = 0.0
                                    for b in range(nc):
                                        s += cm1[a, b] * cs[i, b]
                                    base = nc + h
                                    for jj in range(m):
                                        s += cw[a, jj] * cs[i, base + jj]
                                else:
                                    s = cs[i, a]
                                fb += cvec[0, a] * s
                            tau = -fb + kdc * rf
                            if tau > clim:
                                tau = clim
                            elif tau < -clim:
                                tau = -clim
                            if mode == 0 or m == 0:
                                acting = tau
                            else:
                                acting = cs[i, nc + h]
                            if two:
                                n0 = cm2[0, 0] * h0 + cm2[0, 1] * h1 + acting * cvec[1, 0]
                                n1 = cm2[1, 0] * h0 + cm2[1, 1] * h1 + acting * cvec[1, 1]
                                for jj in range(cols.shape[0]):
                                    yj = ym[l, cols[jj]]
                                    n0 += cgy[0, jj] * yj
                                    n1 += cgy[1, jj] * yj
                                cs[i, 0] = n0
                                cs[i, 1] = n1
                            else:
                                for a in range(nc):
                                    s = 0.0
                                    for b in range(nc):
                                        s += cm2[a, b] * cs[i, b]
                                    s += acting * cvec[1, a]
                                    for jj in range(cols.shape[0]):
                                        s += cgy[a, jj] * ym[l, cols[jj]]
                                    xn[l, a] = s
                                for a in range(nc):
                                    cs[i, a] = xn[l, a]
                            if m > 0:
                                cs[i, nc + h] = tau
                                cs[i, nc + lb + h] = tau
                        u = tau / cgain
                    elif kind == _PID:
                        kp, ki, bw, cw_, pad, pbd, tt, ulim = cf[0], cf[1], cf[3], cf[4], cf[5], cf[6], cf[7], cf[8]
                        y0 = ym[l, ci[0]]
                        e = rk - y0
                        ed = cw_ * rk - y0
                        if cs[i, 3] == 0.0:  # first sample: no derivative kick from the initial condition
                            cs[i, 2] = ed
                            cs[i, 3] = 1.0
                        dd = pad * cs[i, 1] + pbd * (ed - cs[i, 2])
                        cs[i, 1] = dd
                        cs[i, 2] = ed
                        v = kp * (bw * rk - y0) + cs[i, 0] + dd
                        uu = v
                        if uu > ulim:
                            uu = ulim
                        elif uu < -ulim:
                            uu = -ulim
                        cs[i, 0] = cs[i, 0] + cf[9] * (ki * e + (uu - v) / tt)
                        u = uu
                    elif kind == _MRAS or kind == _SUP:
                        u = _adaptive_step(i, k, h, rk, ym[l, 0], kind, cm1, cw, cvec, cf, ci, cs)

                    # --- the drive: trip on a non-finite command, delay, saturate ---------------------------
                    if not tripped[i] and not math.isfinite(u):
                        fault[i] = k
                        tripped[i] = True
                    if tripped[i]:
                        u = 0.0
                    ubuf[i, wpos] = u
                    rpos = wpos - dm[i]  # u[k − m]
                    if rpos < 0:
                        rpos += blen
                    opos = rpos - 1  # u[k − m − 1]
                    if opos < 0:
                        opos += blen
                    gi, li = gain[i], lim[i]
                    raw = gi * ubuf[i, rpos]
                    tn = raw
                    if tn > li:
                        tn = li
                    elif tn < -li:
                        tn = -li
                    sat = tn != raw
                    if four:
                        for a in range(4):
                            xf[l, a] = (ad[i, a, 0] * x0 + ad[i, a, 1] * x1 + ad[i, a, 2] * x2 + ad[i, a, 3] * x3
                                        + b_new[i, a] * tn)
                    else:
                        for a in range(nx):
                            s = 0.0
                            for b in range(nx):
                                s += ad[i, a, b] * x[i, b]
                            xf[l, a] = s + b_new[i, a] * tn
                    tau_out = tn
                    if has_fraction:
                        raw_o = gi * ubuf[i, opos]
                        to = raw_o
                        if to > li:
                            to = li
                        elif to < -li:
                            to = -li
                        if four:
                            for a in range(4):
                                xf[l, a] += b_old[i, a] * to
                        else:
                            for a in range(nx):
                                xf[l, a] += b_old[i, a] * to
                        sat = sat or (to != raw_o)
                        if fmask[i]:
                            tau_out = to
                    if has_load:
                        lk = load[0, k] if load.shape[0] == 1 else load[i, k]
                        for a in range(nx):
                            xf[l, a] += b_tq[i, a] * lk
                    fr = 0.0
                    if has_friction:
                        fst = xf[l, iv] / b_tq[i, iv]
                        limit = stic[i] if stuck[i] else coul[i]
                        stuck[i] = abs(fst) <= limit
                        if stuck[i]:
                            fr = fst
                        else:
                            fr = coul[i] * np.sign(fst)
                        if four:
                            for a in range(4):
                                xf[l, a] -= b_tq[i, a] * fr
                        else:
                            for a in range(nx):
                                xf[l, a] -= b_tq[i, a] * fr
                        if stuck[i]:
                            xf[l, iv] = 0.0
                    if four:
                        for a in range(4):
                            x[i, a] = xf[l, a]
                    else:
                        for a in range(nx):
                            x[i, a] = xf[l, a]

                    if keep:
                        tr_u[i, k] = u
                        tr_tau[i, k] = tau_out
                        tr_f[i, k] = fr
                        tr_sat[i, k] = sat
                        for o in range(ny):
                            tr_y[i, k, o] = ym[l, o]
                            tr_yt[i, k, o] = yt[l, o]
                    if do_metrics:
                        yl = yt[l, il]
                        a_t = abs(tau_out)
                        if not (math.isfinite(tau_out)):
                            acc[i, _A_FINITE] = 0.0
                        for o in range(ny):
                            if not math.isfinite(yt[l, o]):
                                acc[i, _A_FINITE] = 0.0
                        pk = acc[i, _A_PEAK_TAU]
                        if a_t > pk or a_t != a_t:
                            if pk == pk:  # NaN sticks, as in np.max
                                acc[i, _A_PEAK_TAU] = a_t
                        a_y = abs(yl)
                        pk = acc[i, _A_PEAK_Y]
                        if (a_y > pk or a_y != a_y) and pk == pk:
                            acc[i, _A_PEAK_Y] = a_y
                        if k >= kw0:
                            e_ = yl - rk
                            acc[i, _A_E2] += e_ * e_
                            acc[i, _A_Y2] += yl * yl
                            acc[i, _A_R2] += rk * rk
                            if sat:
                                acc[i, _A_SAT_W] += 1.0
                            if k > kw0:
                                dr = (tau_out - acc[i, _A_PREV_TAU]) / dt
                                acc[i, _A_RATE2] += dr * dr
                        acc[i, _A_PREV_TAU] = tau_out
                        if k >= kh0:
                            pk = acc[i, _A_MAX_Y_HALF]
                            if (a_y > pk or a_y != a_y) and pk == pk:
                                acc[i, _A_MAX_Y_HALF] = a_y
                            if sat:
                                acc[i, _A_SAT_HALF] += 1.0
                        if nwin > 0 and k >= e0:
                            wi = (k - e0) // ww
                            if wi < nwin:
                                if per > 0:
                                    d_ = yl - yring[i, ypos]
                                else:
                                    d_ = yl
                                acc[i, _A_DEV + wi] += d_ * d_
                        if per > 0:
                            yring[i, ypos] = yl
                if per > 0:
                    ypos += 1
                    if ypos == per:
                        ypos = 0
                h += 1
                if h == lb:
                    h = 0
                wpos += 1
                if wpos == blen:
                    wpos = 0

    return block


# --- controllers as the kernel sees them -------------------------------------------------------

@dataclass(frozen=True)
class _Spec:
    """A controller as arrays: matrices ``cm1``, ``cm2`` (nc, nc), prediction weights ``cw``
    (nc, m), vectors ``cvec`` (4, nc), output gains ``cgy`` (nc, ncols) and their columns
    ``cols``, scalars ``cf`` and integers ``ci``; ``width`` floats of state per scenario."""

    kind: int
    cm1: np.ndarray
    cm2: np.ndarray
    cw: np.ndarray
    cvec: np.ndarray
    cgy: np.ndarray
    cols: np.ndarray
    cf: np.ndarray
    ci: np.ndarray
    width: int
    init: np.ndarray | None = None  # the state after the controller's reset (zeros if None)
    n_theta: int = 0


def _f(a) -> np.ndarray:
    return np.ascontiguousarray(np.atleast_2d(np.asarray(a, dtype=float)))


def _cf(*v) -> np.ndarray:
    out = np.zeros(10)
    out[:len(v)] = v
    return out


def _spec(ctrl, ny: int) -> _Spec | str:
    """The kernel's arrays for ``ctrl``, or why it cannot run it."""
    from .control.lqg import LqgController
    from .control.lqg_kf import KalmanLqgController
    from .control.pid import PidController

    t = type(ctrl)
    if t is LqgController:
        nc = ctrl.design.a.shape[0]
        m = ctrl.m
        lb = max(m, 1)
        cols = np.asarray(ctrl.cols, dtype=np.int64)
        if cols.size and (cols.min() < 0 or cols.max() >= ny):
            return f"LqgController reads output columns {list(cols)} of a plant with {ny} outputs"
        cvec = np.zeros((4, nc))
        cvec[0] = ctrl.design.K[0]
        cvec[1] = ctrl.gam_u[:, 0]
        return _Spec(kind=_LQG, cm1=_f(ctrl.phi_m), cm2=_f(ctrl.phi_e),
                     cw=_f(ctrl.pred_w if m else np.zeros((nc, 1))), cvec=cvec, cgy=_f(ctrl.gam_y), cols=cols,
                     cf=_cf(ctrl.design.Kdc, ctrl.limit, ctrl.gain, ctrl.rate),
                     ci=np.array([_MODES[ctrl.mode], m, lb], dtype=np.int64), width=nc + 2 * lb + 1)
    if t is KalmanLqgController:
        kd = ctrl.kd
        nc = kd.phi.shape[0]
        m = ctrl.m
        cvec = np.zeros((4, nc))
        cvec[0] = ctrl.K[0]
        cvec[1] = kd.gam[:, 0]
        cvec[2] = kd.c[0]
        cvec[3] = kd.L[:, 0]
        return _Spec(kind=_KF, cm1=_f(ctrl.phi_m), cm2=_f(kd.phi), cw=_f(ctrl.pred_w if m else np.zeros((nc, 1))),
                     cvec=cvec, cgy=np.zeros((nc, 1)), cols=np.zeros(0, dtype=np.int64),
                     cf=_cf(ctrl.Kdc, ctrl.limit, ctrl.gain, ctrl.rate),
                     ci=np.array([0, m, m + 1], dtype=np.int64), width=nc + 2 * (m + 1) + 1)
    if t is PidController:
        g = ctrl.g
        if not 0 <= ctrl.col < ny:
            return f"PidController reads output column {ctrl.col} of a plant with {ny} outputs"
        return _Spec(kind=_PID, cm1=np.zeros((1, 1)), cm2=np.zeros((1, 1)), cw=np.zeros((1, 1)), cvec=np.zeros((4, 1)),
                     cgy=np.zeros((1, 1)), cols=np.zeros(0, dtype=np.int64),
                     cf=_cf(g.kp, g.ki, g.kd, g.b, g.c, ctrl.ad, ctrl.bd, ctrl.tt, ctrl.u_limit, ctrl.dt_s),
                     ci=np.array([ctrl.col], dtype=np.int64), width=4)
    mrac_cls = _loaded_class(".adaptive.mrac", "KneeMrac")
    sup_cls = _loaded_class(".adaptive.supervisor", "Supervisor")
    if mrac_cls is not None and t is mrac_cls:
        return _adaptive_spec(ctrl, None)
    if sup_cls is not None and t is sup_cls:
        if type(ctrl.primary) is not mrac_cls:
            q = type(ctrl.primary)
            return f"the kernel runs the Supervisor over KneeMrac, not over {q.__module__}.{q.__qualname__}"
        if type(ctrl.fallback) is not KalmanLqgController:
            q = type(ctrl.fallback)
            return (f"the kernel runs the Supervisor with a KalmanLqgController (lqg_kf) fallback, "
                    f"not {q.__module__}.{q.__qualname__}")
        return _adaptive_spec(ctrl.primary, ctrl)
    return (f"the kernel runs LqgController, KalmanLqgController (lqg_kf), PidController, KneeMrac and the "
            f"Supervisor over KneeMrac, not {t.__module__}.{t.__qualname__}")


def _loaded_class(module: str, name: str):
    """The class if its module is imported (an instance of it cannot exist otherwise), else None:
    checking a controller's type never imports the adaptive layers (and python-control)."""
    import sys

    mod = sys.modules.get(__package__ + module)
    return None if mod is None else getattr(mod, name, None)


def _layout(lb: int, supervised: bool) -> dict[str, int]:
    """Offsets of the adaptive kinds' state in a row of ``cs`` (the controllers are 2-state), and its width."""
    sizes = dict(xhat=2, ring=2 * lb, xm=2, xm_ring=2 * lb, phi_prev=3, frozen=1, r2=1, theta=3, e=2, kappa=1,
                 violations=1, r_f=1, sup=_S_WIDTH if supervised else 0, fb_xhat=2 if supervised else 0,
                 fb_ring=2 * lb if supervised else 0, fb_r_f=1 if supervised else 0)
    out, at = {}, 0
    for name in _OFFSETS:
        out[name] = at
        at += sizes[name]
    out["width"] = at
    return out


def _vec(v, p: int, what: str) -> np.ndarray | str:
    try:
        return np.array(np.broadcast_to(np.asarray(v, dtype=float), (p,)))
    except ValueError:
        return f"{what} of shape {np.shape(v)} for {p} adapted gains"


def _adaptive_spec(mrac, sup) -> _Spec | str:
    """KneeMrac (``sup`` None) or Supervisor(KneeMrac, KalmanLqgController) as the kernel's arrays."""
    from .control.lqg_kf import KalmanLqgController

    if mrac.record:
        return "KneeMrac with record=True keeps a history of θ, which the kernel does not"
    kf = mrac.kf
    if type(kf) is not KalmanLqgController:
        return f"KneeMrac's filter is a {type(kf).__qualname__}, not a KalmanLqgController"
    nc = kf.kd.phi.shape[0]
    if nc != 2 or mrac.a_m.shape != (2, 2):
        return f"the kernel runs KneeMrac on a 2-state design model, not {nc} states"
    m = int(kf.m)
    lb = m + 1
    if mrac.rule not in _RULES:
        return f"KneeMrac rule {mrac.rule!r}"
    p = 3 if mrac.rule == "lyapunov" else 1
    rob = mrac.rob
    lo, hi, th0 = _vec(rob.lower, p, "projection bound"), _vec(rob.upper, p, "projection bound"), \
        _vec(mrac.theta0, p, "theta0")
    for v in (lo, hi, th0):
        if isinstance(v, str):
            return v
    cf = np.zeros(_N_CF)
    cf[[_F_KDC, _F_LIM, _F_GAIN, _F_KFRATE]] = mrac.Kdc, mrac.limit, mrac.gain, kf.rate
    cf[[_F_LAM, _F_MINR2, _F_ALPHA, _F_SIGMA, _F_DZ, _F_DT]] = (1.0 / mrac.win, mrac.min_ref**2, mrac.alpha,
                                                                 rob.sigma, rob.dead_zone, mrac.dt_s)
    if p == 3:
        gt = _vec(mrac.gamma_theta, 3, "gamma_theta")
        if isinstance(gt, str):
            return gt
        cf[_F_GT:_F_GT + 3] = gt
        cf[_F_KMAX] = mrac.kappa_max
    else:
        if np.ndim(mrac.gamma) != 0:
            return f"the MIT rules take a scalar gain, not {mrac.gamma!r}"
        cf[_F_GAMMA] = float(mrac.gamma)
        cf[_F_KMAX] = 1.0
    cf[_F_TH0:_F_TH0 + p], cf[_F_LO:_F_LO + p], cf[_F_HI:_F_HI + p] = th0, lo, hi
    mats = [kf.kd.phi, kf.phi_m, mrac.a_m]
    ws = [kf.pred_w]
    vecs = [kf.kd.gam[:, 0], kf.kd.c[0], kf.kd.L[:, 0], mrac.K, mrac.b_m, mrac.c, mrac.pg]
    lay = _layout(lb, sup is not None)
    has_bounds = 0
    stuck_n = fault_n = 0
    if sup is not None:
        fb = sup.fallback
        if fb.kd.phi.shape[0] != 2:
            return f"the kernel runs an lqg_kf fallback on a 2-state model, not {fb.kd.phi.shape[0]} states"
        if int(fb.m) != m:
            return f"the fallback's delay ({fb.m} samples) differs from KneeMrac's ({m})"
        mats += [fb.kd.phi, fb.phi_m]
        ws.append(fb.pred_w)
        vecs += [fb.kd.gam[:, 0], fb.kd.c[0], fb.kd.L[:, 0], np.asarray(fb.K, dtype=float)[0]]
        cf[[_F_SGAIN, _F_SLIM, _F_SRATE, _F_ELIM, _F_SLAM, _F_SPIKE, _F_BLEND]] = (
            sup.gain, sup.limit, sup.rate, sup.error_limit, sup.lam, sup.spike, sup.blend_step)
        cf[[_F_FKDC, _F_FLIM, _F_FGAIN, _F_FRATE, _F_CLIPTOL]] = (fb.Kdc, fb.limit, fb.gain, fb.rate,
                                                                   1e-12 * max(sup.limit, 1.0))
        if sup.bounds is not None:
            b_lo, b_hi = _vec(sup.bounds[0], p, "theta_bounds"), _vec(sup.bounds[1], p, "theta_bounds")
            for v in (b_lo, b_hi):
                if isinstance(v, str):
                    return v
            cf[_F_BLO:_F_BLO + p], cf[_F_BHI:_F_BHI + p] = b_lo, b_hi
            has_bounds = 1
        stuck_n, fault_n = int(sup.stuck_n), int(sup.fault_n)
    cw = np.zeros((2 * len(ws), max(m, 1)))
    for j, w in enumerate(ws):
        cw[2 * j:2 * j + 2, :m] = w
    init = np.zeros(lay["width"])
    init[lay["theta"]:lay["theta"] + p] = th0
    init[lay["frozen"]] = 1.0
    if sup is not None:
        init[lay["sup"] + _S_YPREV] = np.nan
        init[lay["sup"] + _S_W] = 1.0
    ci = np.array([_RULES[mrac.rule], m, lb, p, int(bool(rob.freeze_when_saturated)), has_bounds, stuck_n, fault_n,
                   *(lay[name] for name in _OFFSETS)], dtype=np.int64)
    return _Spec(kind=_SUP if sup is not None else _MRAS, cm1=_f(np.concatenate(mats, axis=0)), cm2=np.zeros((1, 1)),
                 cw=np.ascontiguousarray(cw), cvec=_f(np.stack([np.asarray(v, dtype=float) for v in vecs])),
                 cgy=np.zeros((1, 1)), cols=np.zeros(0, dtype=np.int64), cf=cf, ci=ci, width=lay["width"], init=init,
                 n_theta=p)


def unsupported_reason(controller, *, n_outputs: int = 2) -> str | None:
    """None if the kernel runs ``controller`` (on a plant with ``n_outputs``), else why not."""
    s = _spec(controller, n_outputs)
    return s if isinstance(s, str) else None


def supported(controller, *, n_outputs: int = 2) -> bool:
    """Whether the kernel runs ``controller`` (its exact type; see the module docstring)."""
    return unsupported_reason(controller, n_outputs=n_outputs) is None


def available() -> bool:
    """numba imports (it is a dependency; False only on a broken install)."""
    try:
        _jit()
    except ImportError:
        return False
    return True


# --- the driver ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class KernelMetrics:
    """Per-scenario arrays (N,) of a run reduced in the loop: the fields of
    :class:`workbench.control.robustness.TrackingMetrics` (``stable`` is ``loop_stable``),
    ``peak_lvdt_m`` (largest |true LVDT| over the run) and ``fault_step`` (as in SimResult)."""

    rms_error_m: np.ndarray
    amplitude_ratio: np.ndarray
    peak_torque_nm: np.ndarray
    torque_rate_rms_nm_per_s: np.ndarray
    saturated_fraction: np.ndarray
    stable: np.ndarray
    peak_lvdt_m: np.ndarray
    fault_step: np.ndarray


_D1 = np.zeros(1)
_D2 = np.zeros((1, 1))
_D3 = np.zeros((1, 1, 1))
_B2 = np.zeros((1, 1), dtype=bool)


_LOCK = threading.Lock()


def _threading_layer() -> str | None:
    """numba's threading layer, None before the first parallel call (when it is chosen)."""
    try:
        return _jit().threading_layer()
    except ValueError:
        return None


def _threads(threads: int | None):
    nb = _jit()

    @contextlib.contextmanager
    def ctx():
        if threads is None:
            yield
            return
        old = nb.get_num_threads()
        nb.set_num_threads(max(1, min(int(threads), nb.config.NUMBA_NUM_THREADS)))
        try:
            yield
        finally:
            nb.set_num_threads(old)

    return ctx()


def _run(plant: DiscretePlant, controller, reference, *, load_torque_nm, x0, seed, scenario_ids, keep: bool,
         keep_states: bool, metrics: dict | None, threads: int | None, progress):
    n, nx, ny = plant.n_scenarios, plant.n_states, plant.n_outputs
    spec = _spec(controller, ny)
    if isinstance(spec, str):
        raise ValueError(spec)
    ref = np.asarray(reference, dtype=float)
    ref2 = ref[None] if ref.ndim == 1 else ref
    n_steps = ref2.shape[-1]
    if n_steps < 1:
        raise ValueError("reference has no samples")
    if ref2.shape[0] not in (1, n) or ref2.ndim != 2:
        raise ValueError(f"reference must have shape (T,) or ({n}, T), got {ref.shape}")
    shared = ref2.shape[0] == 1 or bool(np.all(ref2 == ref2[:1]))
    ref_k = np.ascontiguousarray(ref2[:1] if shared else ref2)
    has_load = load_torque_nm is not None
    if has_load:
        load = np.asarray(load_torque_nm, dtype=float)
        load = np.ascontiguousarray(np.broadcast_to(load[None] if load.ndim == 1 else load,
                                                    (load.shape[0] if load.ndim == 2 else 1, n_steps)))
        if load.shape[0] not in (1, n):
            raise ValueError(f"load_torque_nm must have shape (T,) or ({n}, T)")
    else:
        load = _D2
    x = np.zeros((n, nx)) if x0 is None else np.ascontiguousarray(np.broadcast_to(np.asarray(x0, dtype=float), (n, nx)))
    ids = np.arange(n) if scenario_ids is None else np.asarray(scenario_ids, dtype=int)
    if ids.shape != (n,):
        raise ValueError(f"scenario_ids must have shape ({n},)")
    iv = plant.velocity_index
    stuck = np.ascontiguousarray(x[:, iv] == 0.0)
    m = np.asarray(plant.delay_samples, dtype=np.int64)
    ubuf = np.zeros((n, int(m.max()) + 2))
    tripped = np.zeros(n, dtype=bool)
    fault = np.full(n, -1, dtype=np.int64)
    cs = np.zeros((n, spec.width))
    if spec.init is not None:
        cs[:] = spec.init
    noisy = bool(np.any(plant.noise_std > 0))
    c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731

    if keep:
        tr = dict(u=np.empty((n, n_steps)), tau=np.empty((n, n_steps)), f=np.zeros((n, n_steps)),
                  sat=np.zeros((n, n_steps), dtype=bool), y=np.empty((n, n_steps, ny)), yt=np.empty((n, n_steps, ny)))
        tr_x = np.empty((n, n_steps, nx)) if keep_states else _D3
    else:
        tr = dict(u=_D2, tau=_D2, f=_D2, sat=_B2, y=_D3, yt=_D3)
        tr_x = _D3
    if metrics is not None:
        mi = np.array([metrics["window_start"], metrics["half_start"], metrics["period"], metrics["dev_start"],
                       metrics["dev_width"], metrics["windows"], metrics["lvdt_index"]], dtype=np.int64)
        acc = np.zeros((n, _A_DEV + max(int(metrics["windows"]), 1)))
        acc[:, _A_FINITE] = 1.0
        yring = np.zeros((n, max(int(metrics["period"]), 1)))
        dt_m = float(metrics["dt_s"])
    else:
        mi, acc, yring, dt_m = np.zeros(7, dtype=np.int64), _D2, _D2, 1.0

    fn = _compiled()
    # numba's fallback threading layer (workqueue, when neither OpenMP nor TBB is there) must not be
    # entered by two threads at once (dask with threads): one call at a time then
    guard = _LOCK if _threading_layer() in ("workqueue", None) else contextlib.nullcontext()
    noise_iter = _noise_source(seed, ids, ny, NOISE_BLOCK) if noisy else None
    args_plant = (c(plant.ad), c(plant.b_new), c(plant.b_old), c(plant.b_torque), c(plant.c), m,
                  c(plant.torque_per_amp_nm), c(plant.torque_limit_nm), c(plant.coulomb_nm), c(plant.stiction_nm),
                  c(plant.noise_std), c(plant.resolution), int(iv), bool(np.any(plant.delay_fraction > 0)),
                  np.ascontiguousarray(plant.delay_fraction > 0), bool(np.any(plant.stiction_nm > 0)), noisy)
    with guard, _threads(threads):
        for k0 in range(0, n_steps, NOISE_BLOCK):
            k1 = min(k0 + NOISE_BLOCK, n_steps)
            noise = next(noise_iter) if noisy else _D3
            fn(k0, k1, n_steps, *args_plant, noise, ref_k, load, has_load,
               x, stuck, ubuf, tripped, fault,
               spec.kind, spec.cm1, spec.cm2, spec.cw, spec.cvec, spec.cgy, spec.cols, spec.cf, spec.ci, cs,
               keep, tr["u"], tr["tau"], tr["f"], tr["sat"], tr["y"], tr["yt"], keep_states, tr_x,
               metrics is not None, mi, dt_m, acc, yring)
            if progress is not None:
                progress(n * (k1 - k0))
    return ref2, n_steps, tr, tr_x, fault, acc, (spec, cs)


@dataclass(frozen=True)
class AdaptiveState:
    """The MRAS layer's state at the end of a compiled run (what the numpy objects hold after ``simulate``).

    ``theta`` (N, p): KneeMrac's adapted gains; ``kappa_ratio``, ``certificate_violations`` (N,):
    its last κ/κ* and count of κ ≥ κ* (lyapunov; zeros for the MIT rules); under the Supervisor
    (else None): ``primary_weight`` (its ``w``), ``fallen`` (latched fallback), ``fallback_step``
    (the sample it fell back at, the time of its log entry over dt; −1 if never) and
    ``interventions`` (N,). The Supervisor's ``log`` itself is not kept (and a KneeMrac with
    ``record=True``, whose history the kernel would not keep, runs on the numpy path).
    """

    theta: np.ndarray
    kappa_ratio: np.ndarray
    certificate_violations: np.ndarray
    primary_weight: np.ndarray | None = None
    fallen: np.ndarray | None = None
    fallback_step: np.ndarray | None = None
    interventions: np.ndarray | None = None


def _adaptive_state(spec: _Spec, cs: np.ndarray) -> AdaptiveState | None:
    if spec.kind not in (_MRAS, _SUP):
        return None
    off = dict(zip(_OFFSETS, spec.ci[_I_OFF:].tolist()))
    th = cs[:, off["theta"]:off["theta"] + spec.n_theta].copy()
    out = dict(theta=th, kappa_ratio=cs[:, off["kappa"]].copy(),
               certificate_violations=cs[:, off["violations"]].astype(np.int64))
    if spec.kind == _SUP:
        o = off["sup"]
        fallen = cs[:, o + _S_FALLEN] != 0.0
        out.update(primary_weight=cs[:, o + _S_W].copy(), fallen=fallen,
                   fallback_step=np.where(fallen, cs[:, o + _S_FALL_K], -1).astype(np.int64),
                   interventions=cs[:, o + _S_COUNT].astype(np.int64))
    return AdaptiveState(**out)


def simulate_compiled(plant: DiscretePlant, controller, reference, *, load_torque_nm=None, x0=None, seed: int = 0,
                      scenario_ids=None, keep_states: bool = False, threads: int | None = None,
                      progress=None) -> SimResult:
    """:func:`workbench.sim.simulate` in the compiled loop (same arguments, same result to rounding).

    ``controller`` must be one the kernel runs (:func:`supported`; a ``ValueError`` otherwise);
    it is read, not stepped: its own state is left as it was (:func:`simulate_compiled_state`
    also returns an MRAS layer's final state). ``threads``: numba threads over scenarios
    (default numba's, all cores); ``progress``: called with the scenario-steps of each finished block.
    """
    return simulate_compiled_state(plant, controller, reference, load_torque_nm=load_torque_nm, x0=x0, seed=seed,
                                   scenario_ids=scenario_ids, keep_states=keep_states, threads=threads,
                                   progress=progress)[0]


def simulate_compiled_state(plant: DiscretePlant, controller, reference, *, load_torque_nm=None, x0=None,
                            seed: int = 0, scenario_ids=None, keep_states: bool = False, threads: int | None = None,
                            progress=None) -> tuple[SimResult, AdaptiveState | None]:
    """:func:`simulate_compiled` and the controller's final :class:`AdaptiveState` (None unless an MRAS layer)."""
    ref2, n_steps, tr, tr_x, fault, _, (spec, cs) = _run(
        plant, controller, reference, load_torque_nm=load_torque_nm, x0=x0, seed=seed, scenario_ids=scenario_ids,
        keep=True, keep_states=keep_states, metrics=None, threads=threads, progress=progress)
    n = plant.n_scenarios
    res = SimResult(t=np.arange(n_steps) * plant.dt_s, r=np.array(np.broadcast_to(ref2, (n, n_steps))), u=tr["u"],
                    torque_nm=tr["tau"], friction_nm=tr["f"], y=tr["y"], y_true=tr["yt"],
                    x=tr_x if keep_states else None, saturated=tr["sat"], fault_step=fault,
                    output_names=plant.output_names)
    return res, _adaptive_state(spec, cs)


def _stable_defaults() -> dict:
    import inspect

    from .control.robustness import loop_stable

    return {k: p.default for k, p in inspect.signature(loop_stable).parameters.items() if k != "res"}


def sweep_metrics(plant: DiscretePlant, controller, reference, *, window_s: float = 1.0, seed: int = 0,
                  scenario_ids=None, threads: int | None = None, progress=None,
                  lvdt_output: str = "lvdt") -> KernelMetrics:
    """The run reduced to :func:`workbench.control.robustness.tracking_metrics` in the loop, no traces.

    Same numbers as ``tracking_metrics(simulate(...), window_s=window_s, dt_s=plant.dt_s)`` (and
    ``loop_stable`` with its defaults) to rounding. The reference must be shared by all
    scenarios (a (T,) array), as in the sweeps and border searches.
    """
    from .control.robustness import reference_period

    ref = np.asarray(reference, dtype=float)
    if ref.ndim != 1:
        raise ValueError("sweep_metrics needs one reference shared by all scenarios, shape (T,)")
    t_len = ref.shape[0]
    if t_len < 1:
        raise ValueError("reference has no samples")
    if lvdt_output not in plant.output_names:
        raise ValueError(f"no output {lvdt_output!r}; outputs are {', '.join(plant.output_names)}")
    sd = _stable_defaults()
    windows = int(sd["windows"])
    nw = min(max(int(round(window_s / plant.dt_s)), 4), t_len)
    start = t_len // 2
    p = reference_period(ref)
    w = (t_len - max(t_len // 2, p)) // windows
    dev_ok = w >= 4
    spec = dict(window_start=t_len - nw, half_start=start, period=p, dev_start=t_len - w * windows if dev_ok else 0,
                dev_width=max(w, 1), windows=windows if dev_ok else 0, lvdt_index=plant.output_names.index(lvdt_output),
                dt_s=plant.dt_s)
    n = plant.n_scenarios
    from . import _kernel_lqg

    cspec = _spec(controller, plant.n_outputs)
    if not isinstance(cspec, str) and _kernel_lqg.reason(plant, cspec) is None:
        # the report's LQG on the knee: the vectorised path, the same numbers (tests/test_kernel_fast.py)
        ids = np.arange(n) if scenario_ids is None else np.asarray(scenario_ids, dtype=int)
        if ids.shape != (n,):
            raise ValueError(f"scenario_ids must have shape ({n},)")
        mi = np.array([spec["window_start"], spec["half_start"], spec["period"], spec["dev_start"], spec["dev_width"],
                       spec["windows"], spec["lvdt_index"]], dtype=np.int64)
        fault, acc = _kernel_lqg.run(plant, cspec, ref, mi=mi, dt_m=plant.dt_s, n_acc=_A_DEV + max(spec["windows"], 1),
                                     n_ring=max(p, 1), seed=seed, ids=ids, threads=threads, progress=progress,
                                     block_len=NOISE_BLOCK)
    else:
        _, _, _, _, fault, acc, _ = _run(plant, controller, ref, load_torque_nm=None, x0=None, seed=seed,
                                      scenario_ids=scenario_ids, keep=False, keep_states=False, metrics=spec,
                                      threads=threads, progress=progress)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        amp = float(np.max(np.abs(ref)))
        r_rms = float(np.sqrt(np.mean(ref[start:] ** 2)))
        finite = acc[:, _A_FINITE] > 0
        blown = (amp > 0) & ~(acc[:, _A_MAX_Y_HALF] <= sd["blowup"] * amp)
        at_limit = acc[:, _A_SAT_HALF] / (t_len - start) > sd["pinned"]
        if dev_ok:
            rms = np.sqrt(acc[:, _A_DEV:_A_DEV + windows] / w)
            grows = (np.all(rms[:, 1:] > rms[:, :-1], axis=1) & (rms[:, -1] > sd["growth"] * rms[:, 0])
                     & (rms[:, -1] > sd["visible"] * r_rms))
        else:
            grows = np.zeros(n, dtype=bool)
        stable = finite & ~blown & ~at_limit & ~grows
        r_w = np.sqrt(acc[:, _A_R2] / nw)
        return KernelMetrics(
            rms_error_m=np.sqrt(acc[:, _A_E2] / nw),
            amplitude_ratio=np.sqrt(acc[:, _A_Y2] / nw) / np.maximum(r_w, 1e-300),
            peak_torque_nm=acc[:, _A_PEAK_TAU].copy(),
            torque_rate_rms_nm_per_s=np.sqrt(acc[:, _A_RATE2] / (nw - 1)) if nw > 1 else np.full(n, np.nan),
            saturated_fraction=acc[:, _A_SAT_W] / nw,
            stable=stable, peak_lvdt_m=acc[:, _A_PEAK_Y].copy(), fault_step=fault)


def warm_up() -> None:
    """Compile the kernel (or load it from numba's cache) with a two-sample run."""
    from .control.pid import PidController, PidGains
    from .sim import discrete_plant

    plant = discrete_plant(np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([0.0, 1.0]), np.eye(2), dt_s=1e-3,
                           coulomb_nm=0.1, noise_std=1e-3, resolution=1e-4)
    simulate_compiled(plant, PidController(PidGains(kp=1.0, ki=0.0, kd=0.0), dt_s=1e-3), np.zeros(2))
    from . import _kernel_lqg

    _kernel_lqg.warm_up()  # the vectorised path sweep_metrics takes for the report's LQG on the knee
