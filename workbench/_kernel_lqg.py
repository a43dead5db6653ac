"""The sweep's commonest run vectorised: the report's LQG on the 4-state knee, metrics only.

:func:`workbench.kernel.sweep_metrics` steps one scenario at a time in scalar code (the
controller kind chosen per sample, the state in rows of memory). For the case most sweeps,
border searches and studies run, the report's LQG (:class:`workbench.control.lqg.LqgController`
with the 2-state design model and the delay predictor: the kernel's ``two`` branch) on the
4-state knee plant, metrics accumulated in the loop, ``sweep_metrics`` calls this module
instead: it steps a whole segment of scenarios at once, structure-of-arrays with the scenarios
contiguous and innermost (state and parameters as rows of scenarios), the time loop outside
and, for each sample, a few loops over the segment's scenarios with no branch per scenario
(min/max, the trip, friction's stick-or-slip as selects; the plant's options as selects on flags
the whole batch shares), which LLVM compiles to packed AVX instructions (``vmulpd``, ``vaddpd``,
``vdivpd``, ``vcmppd``, ``vroundpd`` on ymm registers; the benchmark counts them, numba's
``inspect_asm`` in a fresh process: ``benchmarks/bench_kernel.py``). Segments run in parallel
(``prange``). No fastmath: every scenario's arithmetic is the generic kernel's, the same
operations in the same order, so the metrics are the same to the bit
(``tests/test_kernel_fast.py``: every field equal).

What it takes to vectorise (each found by LLVM's vectoriser remarks):

* the plant's delay line is read at a row the whole segment shares: the scenarios are sorted by
  their whole-sample delay and a segment holds scenarios of one delay (LLVM does not use
  gathers on this CPU, so a row per lane keeps the loop scalar);
* indices unsigned (numba then leaves out its negative-index wrap, a select per address);
* the state a loop reads and writes at several rows lives in one flat array, ``st``, its rows a
  compile-time constant apart (rows of a 2-D array are a run-time stride apart, each pair an
  overlap check, and past eight LLVM gives up); a row is never chosen at run time for a load
  (``a if flag else b`` of two loads becomes a load from a chosen address: the same);
* the loops are in a ``prange`` body, whose array arguments numba marks ``noalias`` when its
  alias analysis finds none, and it counts any copied ``bool`` local as one: flags are ints;
* loops stay of moderate size (one loop per sample step of the controller, drive, plant and
  metrics; the predictor's sums, the quantisation and the windows' sums in loops of their own).

The noise: the same per-scenario numpy Generators as :func:`workbench.sim._noise_source`, drawn
block by block straight into the block array in the sorted order (no ``np.stack`` copy); the
kernel copies each sample's into rows (a scalar loop: the block is scenario-major).

Anything else (another controller, a trace, a load torque, an initial state) runs on the
generic kernel; :func:`reason` says why a run does not take this path, :func:`disabled` forces
the generic kernel (tests, benchmarks; a process-wide switch). Compiled on first use with
``cache=True``, in its own file, so editing it does not invalidate the generic kernel's cache.
"""

from __future__ import annotations

import contextlib

import numpy as np

#: scenarios per segment (at most): a segment's rows (state, parameters, rings) stay in L1/L2
SEGMENT = 32

# the generic kernel's metric columns (``workbench.kernel._A_*``): compiled in as constants here,
# so :func:`_check_layout` compares them with the kernel's at run time (the caches are separate)
(_A_E2, _A_Y2, _A_R2, _A_PEAK_TAU, _A_RATE2, _A_PREV_TAU, _A_SAT_W, _A_FINITE, _A_MAX_Y_HALF, _A_SAT_HALF,
 _A_PEAK_Y, _A_DEV) = range(12)

_enabled = True
_fn = None


@contextlib.contextmanager
def disabled():
    """Within the block, :func:`workbench.kernel.sweep_metrics` runs the generic kernel (tests, benchmarks)."""
    global _enabled
    old = _enabled
    _enabled = False
    try:
        yield
    finally:
        _enabled = old


def enabled() -> bool:
    return _enabled


def warm_up() -> None:
    """Compile the fast path (or load it from numba's cache) with a short run of the report's LQG on the knee."""
    from . import kernel
    from .controllers import make_controller
    from .params import retuned_build
    from .sim import knee_plant

    global _enabled
    old = _enabled
    _enabled = True
    try:
        kernel.sweep_metrics(knee_plant([retuned_build()]), make_controller("lqg"), np.zeros(8))
    finally:
        _enabled = old


def _check_layout():
    from . import kernel

    mine = (_A_E2, _A_Y2, _A_R2, _A_PEAK_TAU, _A_RATE2, _A_PREV_TAU, _A_SAT_W, _A_FINITE, _A_MAX_Y_HALF,
            _A_SAT_HALF, _A_PEAK_Y, _A_DEV)
    theirs = (kernel._A_E2, kernel._A_Y2, kernel._A_R2, kernel._A_PEAK_TAU, kernel._A_RATE2, kernel._A_PREV_TAU,
              kernel._A_SAT_W, kernel._A_FINITE, kernel._A_MAX_Y_HALF, kernel._A_SAT_HALF, kernel._A_PEAK_Y,
              kernel._A_DEV)
    if mine != theirs:
        raise RuntimeError("workbench._kernel_lqg's metric columns differ from workbench.kernel's")


def reason(plant, spec) -> str | None:
    """None if the fast path runs ``spec`` (the kernel's arrays of the controller) on ``plant``, else why not."""
    from . import kernel

    if not _enabled:
        return "the fast path is disabled"
    if spec.kind != kernel._LQG:
        return "the fast path runs the LqgController only"
    nc = spec.cm1.shape[0]
    mode, m = int(spec.ci[0]), int(spec.ci[1])
    if not (nc == 2 and mode == 2 and m > 0):
        return "the fast path runs the 2-state design with the delay predictor only"
    if spec.cols.tolist() not in ([0], [1], [0, 1]):
        return "the fast path runs an LqgController reading output 0, 1 or both in that order"
    if plant.n_states != 4 or plant.velocity_index != 1 or plant.n_outputs != 2:
        return "the fast path runs the 4-state knee plant (two outputs, velocity state 1) only"
    if not np.all(plant.c == plant.c[:1]):
        return "the fast path runs plants sharing one output matrix C (the knee's sensors)"
    return None


def _compiled():
    global _fn
    if _fn is None:
        _fn = _build()
    return _fn


# rows of a segment's working array in ``st`` (R_ROWS × SEGMENT floats per segment, one flat
# argument array): the state the step reads and writes at several rows. The rows lie a
# compile-time constant apart, so LLVM sees that they cannot overlap and needs no run-time check
# (rows of a 2-D argument are a run-time stride apart: thirty such checks and it gives up).
_R_X = 0          # plant state x0..x3
_R_HAT = 4        # the estimator's x̂ (2)
_R_RF = 6         # filtered reference
_R_STUCK = 7      # friction stuck flag (0/1)
#                   row 8 unused
_R_FAULT = 9      # fault sample (float: exact below 2⁵³), −1 if none: the drive has tripped iff ≥ 0
_R_ACC = 10       # the metric accumulators _A_E2.._A_PEAK_Y (11)
_R_P = 21         # the predictor's sums (2)
_R_YM = 23        # measured outputs (2)
_R_TAU = 25       # the controller's torque (into its ring after the pass)
_R_U = 26         # the command (into the drive's delay line after the pass)
_R_NZ = 27        # this sample's noise (2)
_R_TO = 29        # the torque in effect (tau_out): the next sample's previous one
_R_YL = 30        # the true LVDT (the metrics' output)
_R_SAT = 31       # saturated (0/1), for the window's metrics
R_ROWS = 32


def _at(b, row, q):
    """Index of scenario ``q`` of row ``row`` of the segment starting at ``b`` in ``st`` (unsigned:
    numba then leaves out its negative-index wrap, a select per address that LLVM cannot vectorise)."""
    return b + np.uint64(row * SEGMENT + q)


def _build():
    global _at
    import numba as nb

    prange = nb.prange
    R = R_ROWS
    if not hasattr(_at, "py_func"):
        _at = nb.njit(cache=True, inline="always")(_at)

    # No bool-typed local is copied in the body (a flag is a float or an int): numba's alias analysis
    # counts bools as mutable, and any alias keeps it from marking the parfor's arrays ``noalias``,
    # without which LLVM cannot vectorise a loop that writes one array and reads thirty.
    @nb.njit(cache=True, parallel=True, nogil=True, fastmath=False, error_model="numpy")
    def block(k0, k1, seg0, seg1, segd,
              co, ad_t, bn_t, bo_t, bt_t, gain, lim, coul, stic, nstd_t, res_t, quant, fmask,
              has_fraction, has_friction, noisy, noise, ref, st, ubuf,
              cm1, cm2, cw, cvec, cgy, cols, kdc, clim, cgain, rate, m, lb, ring,
              mi, dt, dev, yring):
        blen = ubuf.shape[0]
        ncols = cols.shape[0]
        kw0, kh0, per, e0, ww, nwin, il = mi[0], mi[1], mi[2], mi[3], mi[4], mi[5], mi[6]
        fin_rate = 1 if abs(rate) < np.inf else 0
        c00, c01, c10, c11 = cm1[0, 0], cm1[0, 1], cm1[1, 0], cm1[1, 1]
        e00, e01, e10, e11 = cm2[0, 0], cm2[0, 1], cm2[1, 0], cm2[1, 1]
        k0_, k1_, g0_, g1_ = cvec[0, 0], cvec[0, 1], cvec[1, 0], cvec[1, 1]
        w00, w10 = cw[0, 0], cw[1, 0]
        q0 = quant[0]
        q1 = quant[1]
        frac = 1 if has_fraction else 0
        fric = 1 if has_friction else 0
        noi = 1 if noisy else 0
        yl_first = 1 if il == 0 else 0  # rows chosen by selects: a row read at a run-time index needs a check
        # Γ_y y over the measured columns: output 0, 1 or both in that order (selects, not loads at a chosen row)
        use0 = 1 if cols[0] == 0 else 0
        use1 = 1 if cols[ncols - 1] == 1 else 0
        g00 = cgy[0, 0]
        g10 = cgy[1, 0]
        g01 = cgy[0, ncols - 1]
        g11 = cgy[1, ncols - 1]
        for s in prange(seg0.shape[0]):
            j0 = np.uint64(seg0[s])
            w = seg1[s] - seg0[s]
            d = segd[s]
            b = np.uint64(s * R * SEGMENT)
            # ring positions, shared by the segment (the generic kernel's h, wpos, ypos)
            h = k0 % lb
            wpos = k0 % blen
            ypos = k0 % per if per > 0 else 0
            for k in range(k0, k1):
                rk = ref[k]
                kk = k - k0
                if noi:
                    for q in range(w):  # scenario-major noise into rows (scalar: its stride is 2 kB)
                        j = j0 + np.uint64(q)
                        st[_at(b, _R_NZ, q)] = noise[j, kk, 0]
                        st[_at(b, _R_NZ + 1, q)] = noise[j, kk, 1]
                # --- sensors y = C x and noise; LqgController's prediction Φᵐ x̂ + Σ w_j τ[k−m+j] ---
                for q in range(w):
                    j = j0 + np.uint64(q)
                    x0 = st[_at(b, _R_X, q)]
                    x1 = st[_at(b, _R_X + 1, q)]
                    x2 = st[_at(b, _R_X + 2, q)]
                    x3 = st[_at(b, _R_X + 3, q)]
                    s0 = co[0, 0] * x0 + co[0, 1] * x1 + co[0, 2] * x2 + co[0, 3] * x3
                    s1 = co[1, 0] * x0 + co[1, 1] * x1 + co[1, 2] * x2 + co[1, 3] * x3
                    yl = s0 if yl_first else s1
                    st[_at(b, _R_YL, q)] = yl
                    a_y = abs(yl)
                    pk = st[_at(b, _R_ACC + _A_PEAK_Y, q)]
                    st[_at(b, _R_ACC + _A_PEAK_Y, q)] = a_y if ((a_y > pk) | (a_y != a_y)) & (pk == pk) else pk
                    fa = st[_at(b, _R_ACC + _A_FINITE, q)]
                    fa = fa if (s0 - s0) == 0.0 else 0.0
                    fa = fa if (s1 - s1) == 0.0 else 0.0
                    st[_at(b, _R_ACC + _A_FINITE, q)] = fa
                    v0 = (s0 + nstd_t[0, j] * st[_at(b, _R_NZ, q)]) if noi else s0
                    v1 = (s1 + nstd_t[1, j] * st[_at(b, _R_NZ + 1, q)]) if noi else s1
                    st[_at(b, _R_YM, q)] = v0
                    st[_at(b, _R_YM + 1, q)] = v1
                    a0 = st[_at(b, _R_HAT, q)]
                    a1 = st[_at(b, _R_HAT + 1, q)]
                    bj = ring[h, j]  # the first of the predictor's m terms (m ≥ 1)
                    st[_at(b, _R_P, q)] = (c00 * a0 + c01 * a1) + w00 * bj
                    st[_at(b, _R_P + 1, q)] = (c10 * a0 + c11 * a1) + w10 * bj
                # quantisation (its division only where some scenario quantises the output)
                if q0:
                    for q in range(w):
                        rq = res_t[0, j0 + np.uint64(q)]
                        v = st[_at(b, _R_YM, q)]
                        vq = np.round(v / rq) * rq
                        st[_at(b, _R_YM, q)] = vq if rq > 0 else v
                if q1:
                    for q in range(w):
                        rq = res_t[1, j0 + np.uint64(q)]
                        v = st[_at(b, _R_YM + 1, q)]
                        vq = np.round(v / rq) * rq
                        st[_at(b, _R_YM + 1, q)] = vq if rq > 0 else v
                jj = 1  # the other terms, six or three a loop (each sum in the generic kernel's order)
                while jj + 5 < m:
                    ra = h + jj
                    wa0, wa1, wb0, wb1, wc0, wc1 = cw[0, jj], cw[1, jj], cw[0, jj + 1], cw[1, jj + 1], cw[0, jj + 2], \
                        cw[1, jj + 2]
                    wd0, wd1, we0, we1, wf0, wf1 = cw[0, jj + 3], cw[1, jj + 3], cw[0, jj + 4], cw[1, jj + 4], \
                        cw[0, jj + 5], cw[1, jj + 5]
                    for q in range(w):
                        j = j0 + np.uint64(q)
                        ba = ring[ra, j]
                        bb = ring[ra + 1, j]
                        bc = ring[ra + 2, j]
                        bd = ring[ra + 3, j]
                        be = ring[ra + 4, j]
                        bf = ring[ra + 5, j]
                        st[_at(b, _R_P, q)] = (((((st[_at(b, _R_P, q)] + wa0 * ba) + wb0 * bb) + wc0 * bc) + wd0 * bd)
                                               + we0 * be) + wf0 * bf
                        st[_at(b, _R_P + 1, q)] = (((((st[_at(b, _R_P + 1, q)] + wa1 * ba) + wb1 * bb) + wc1 * bc)
                                                   + wd1 * bd) + we1 * be) + wf1 * bf
                    jj += 6
                while jj + 2 < m:
                    ra = h + jj
                    wa0, wa1, wb0, wb1, wc0, wc1 = cw[0, jj], cw[1, jj], cw[0, jj + 1], cw[1, jj + 1], cw[0, jj + 2], \
                        cw[1, jj + 2]
                    for q in range(w):
                        j = j0 + np.uint64(q)
                        ba = ring[ra, j]
                        bb = ring[ra + 1, j]
                        bc = ring[ra + 2, j]
                        st[_at(b, _R_P, q)] = ((st[_at(b, _R_P, q)] + wa0 * ba) + wb0 * bb) + wc0 * bc
                        st[_at(b, _R_P + 1, q)] = ((st[_at(b, _R_P + 1, q)] + wa1 * ba) + wb1 * bb) + wc1 * bc
                    jj += 3
                if m - jj == 2:
                    ra = h + jj
                    wa0, wa1, wb0, wb1 = cw[0, jj], cw[1, jj], cw[0, jj + 1], cw[1, jj + 1]
                    for q in range(w):
                        j = j0 + np.uint64(q)
                        ba = ring[ra, j]
                        bb = ring[ra + 1, j]
                        st[_at(b, _R_P, q)] = (st[_at(b, _R_P, q)] + wa0 * ba) + wb0 * bb
                        st[_at(b, _R_P + 1, q)] = (st[_at(b, _R_P + 1, q)] + wa1 * ba) + wb1 * bb
                elif m - jj == 1:
                    ra = h + jj
                    wa0, wa1 = cw[0, jj], cw[1, jj]
                    for q in range(w):
                        ba = ring[ra, j0 + np.uint64(q)]
                        st[_at(b, _R_P, q)] += wa0 * ba
                        st[_at(b, _R_P + 1, q)] += wa1 * ba
                rpos = wpos - d  # u[k − m], u[k − m − 1]: rows shared by the segment (one delay)
                if rpos < 0:
                    rpos += blen
                opos = rpos - 1
                if opos < 0:
                    opos += blen
                now = 1 if d == 0 else 0  # u[k − 0] is this sample's, not yet in the line
                # the sample's metric windows
                in_w = 1 if k >= kw0 else 0
                in_half = 1 if k >= kh0 else 0
                in_dev = 0
                wi = 0
                if nwin > 0 and k >= e0:
                    wi = (k - e0) // ww
                    if wi < nwin:
                        in_dev = 1
                    else:
                        wi = 0
                has_per = 1 if per > 0 else 0
                # the stability check's deviation y(t) − y(t − P) in its windows, and the ring of the last P outputs
                if has_per:
                    if in_dev:
                        for q in range(w):
                            j = j0 + np.uint64(q)
                            yl = st[_at(b, _R_YL, q)]
                            d_ = yl - yring[ypos, j]
                            dev[wi, j] += d_ * d_
                            yring[ypos, j] = yl
                    else:
                        for q in range(w):
                            yring[ypos, j0 + np.uint64(q)] = st[_at(b, _R_YL, q)]
                elif in_dev:
                    for q in range(w):
                        yl = st[_at(b, _R_YL, q)]
                        dev[wi, j0 + np.uint64(q)] += yl * yl
                # --- the controller's command, the drive, the plant, friction, the metrics: one loop ---
                for q in range(w):
                    j = j0 + np.uint64(q)
                    rprev = st[_at(b, _R_RF, q)]
                    d_r = rk - rprev
                    d_r = rate if d_r > rate else (-rate if d_r < -rate else d_r)
                    rfv = (rprev + d_r) if fin_rate else rk
                    st[_at(b, _R_RF, q)] = rfv
                    fb = k0_ * st[_at(b, _R_P, q)] + k1_ * st[_at(b, _R_P + 1, q)]
                    t = -fb + kdc * rfv
                    t = clim if t > clim else (-clim if t < -clim else t)
                    acting = ring[h, j]
                    a0 = st[_at(b, _R_HAT, q)]
                    a1 = st[_at(b, _R_HAT + 1, q)]
                    n0 = e00 * a0 + e01 * a1 + acting * g0_
                    n1 = e10 * a0 + e11 * a1 + acting * g1_
                    y0 = st[_at(b, _R_YM, q)]
                    y1 = st[_at(b, _R_YM + 1, q)]
                    n0 = (n0 + g00 * y0) if use0 else n0
                    n1 = (n1 + g10 * y0) if use0 else n1
                    n0 = (n0 + g01 * y1) if use1 else n0
                    n1 = (n1 + g11 * y1) if use1 else n1
                    st[_at(b, _R_HAT, q)] = n0
                    st[_at(b, _R_HAT + 1, q)] = n1
                    st[_at(b, _R_TAU, q)] = t
                    u = t / cgain
                    # the drive trips on a non-finite command
                    f_old = st[_at(b, _R_FAULT, q)]
                    bad = (f_old < 0.0) & ((u - u) != 0.0)
                    f_new = k if bad else f_old
                    st[_at(b, _R_FAULT, q)] = f_new
                    u = 0.0 if f_new >= 0.0 else u
                    st[_at(b, _R_U, q)] = u
                    # the drive: delay, saturation
                    gi = gain[j]
                    li = lim[j]
                    ub = ubuf[rpos, j]
                    raw = gi * (u if now else ub)
                    tn = li if raw > li else (-li if raw < -li else raw)
                    satf = 1.0 if tn != raw else 0.0
                    x0 = st[_at(b, _R_X, q)]
                    x1 = st[_at(b, _R_X + 1, q)]
                    x2 = st[_at(b, _R_X + 2, q)]
                    x3 = st[_at(b, _R_X + 3, q)]
                    f0 = ad_t[0, 0, j] * x0 + ad_t[0, 1, j] * x1 + ad_t[0, 2, j] * x2 + ad_t[0, 3, j] * x3 + bn_t[0, j] * tn
                    f1 = ad_t[1, 0, j] * x0 + ad_t[1, 1, j] * x1 + ad_t[1, 2, j] * x2 + ad_t[1, 3, j] * x3 + bn_t[1, j] * tn
                    f2 = ad_t[2, 0, j] * x0 + ad_t[2, 1, j] * x1 + ad_t[2, 2, j] * x2 + ad_t[2, 3, j] * x3 + bn_t[2, j] * tn
                    f3 = ad_t[3, 0, j] * x0 + ad_t[3, 1, j] * x1 + ad_t[3, 2, j] * x2 + ad_t[3, 3, j] * x3 + bn_t[3, j] * tn
                    # the fractional delay: the older sample over the rest of the step (selects on a shared flag)
                    raw_o = gi * ubuf[opos, j]
                    to = li if raw_o > li else (-li if raw_o < -li else raw_o)
                    f0 = (f0 + bo_t[0, j] * to) if frac else f0
                    f1 = (f1 + bo_t[1, j] * to) if frac else f1
                    f2 = (f2 + bo_t[2, j] * to) if frac else f2
                    f3 = (f3 + bo_t[3, j] * to) if frac else f3
                    satf = 1.0 if (frac != 0) & (to != raw_o) else satf
                    tau_out = to if (frac != 0) & (fmask[j] != 0.0) else tn
                    st[_at(b, _R_TO, q)] = tau_out
                    # implicit Coulomb friction with stiction (velocity state 1)
                    st_old = st[_at(b, _R_STUCK, q)]
                    fst = f1 / bt_t[1, j]
                    cj = coul[j]
                    limit = stic[j] if st_old != 0.0 else cj
                    stk = 1.0 if abs(fst) <= limit else 0.0
                    sg = 1.0 if fst > 0.0 else (-1.0 if fst < 0.0 else fst)
                    fr = fst if stk != 0.0 else cj * sg
                    f0 = (f0 - bt_t[0, j] * fr) if fric else f0
                    f1 = (f1 - bt_t[1, j] * fr) if fric else f1
                    f2 = (f2 - bt_t[2, j] * fr) if fric else f2
                    f3 = (f3 - bt_t[3, j] * fr) if fric else f3
                    f1 = 0.0 if (fric != 0) & (stk != 0.0) else f1
                    st[_at(b, _R_STUCK, q)] = stk if fric else st_old
                    st[_at(b, _R_X, q)] = f0
                    st[_at(b, _R_X + 1, q)] = f1
                    st[_at(b, _R_X + 2, q)] = f2
                    st[_at(b, _R_X + 3, q)] = f3
                    # the metrics (tracking_metrics, loop_stable)
                    fa = st[_at(b, _R_ACC + _A_FINITE, q)]
                    st[_at(b, _R_ACC + _A_FINITE, q)] = fa if (tau_out - tau_out) == 0.0 else 0.0
                    a_t = abs(tau_out)
                    pk = st[_at(b, _R_ACC + _A_PEAK_TAU, q)]
                    st[_at(b, _R_ACC + _A_PEAK_TAU, q)] = a_t if ((a_t > pk) | (a_t != a_t)) & (pk == pk) else pk
                    st[_at(b, _R_SAT, q)] = satf
                # the windows' sums in loops of their own, run only in their windows (the second half, the last window_s)
                if in_half:
                    for q in range(w):
                        a_y = abs(st[_at(b, _R_YL, q)])
                        pk = st[_at(b, _R_ACC + _A_MAX_Y_HALF, q)]
                        st[_at(b, _R_ACC + _A_MAX_Y_HALF, q)] = a_y if ((a_y > pk) | (a_y != a_y)) & (pk == pk) else pk
                        st[_at(b, _R_ACC + _A_SAT_HALF, q)] += st[_at(b, _R_SAT, q)]
                if in_w:
                    for q in range(w):
                        yl = st[_at(b, _R_YL, q)]
                        e_ = yl - rk
                        st[_at(b, _R_ACC + _A_E2, q)] += e_ * e_
                        st[_at(b, _R_ACC + _A_Y2, q)] += yl * yl
                        st[_at(b, _R_ACC + _A_R2, q)] += rk * rk
                        st[_at(b, _R_ACC + _A_SAT_W, q)] += st[_at(b, _R_SAT, q)]
                if k > kw0:  # the torque rate, its division only in its window
                    for q in range(w):
                        dr = (st[_at(b, _R_TO, q)] - st[_at(b, _R_ACC + _A_PREV_TAU, q)]) / dt
                        st[_at(b, _R_ACC + _A_RATE2, q)] += dr * dr
                # the torque into the controller's ring, the command into the drive's line
                for q in range(w):
                    j = j0 + np.uint64(q)
                    ring[h, j] = st[_at(b, _R_TAU, q)]
                    ubuf[wpos, j] = st[_at(b, _R_U, q)]
                    st[_at(b, _R_ACC + _A_PREV_TAU, q)] = st[_at(b, _R_TO, q)]
                for q in range(w):  # a loop of its own: two rows of one argument would need an overlap check
                    ring[h + lb, j0 + np.uint64(q)] = st[_at(b, _R_TAU, q)]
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


def _soa(a) -> np.ndarray:
    """(N, ...) → (..., N) C-contiguous: the scenarios innermost."""
    a = np.asarray(a, dtype=float)
    return np.ascontiguousarray(np.moveaxis(a, 0, -1))


def run(plant, spec, ref, *, mi, dt_m, n_acc, n_ring, seed, ids, threads, progress, block_len):
    """The metrics run of :func:`workbench.kernel.sweep_metrics` on the fast path: ``(fault, acc)``
    in the generic kernel's layout ((N,) and (N, n_acc), the original scenario order)."""
    from . import kernel

    _check_layout()
    n, ny = plant.n_scenarios, plant.n_outputs
    n_steps = ref.shape[0]
    dm = np.asarray(plant.delay_samples, dtype=np.int64)
    order = np.argsort(dm, kind="stable")
    dsort = dm[order]
    # segments: runs of one delay, at most SEGMENT scenarios each
    seg0, seg1 = [], []
    edges = np.flatnonzero(np.diff(dsort)) + 1
    for a, b in zip(np.r_[0, edges], np.r_[edges, n]):
        for s in range(a, b, SEGMENT):
            seg0.append(s)
            seg1.append(min(s + SEGMENT, b))
    seg0 = np.array(seg0, dtype=np.int64)
    seg1 = np.array(seg1, dtype=np.int64)
    segd = np.ascontiguousarray(dsort[seg0])
    p = lambda a: _soa(np.asarray(a)[order])  # noqa: E731
    co, ad_t = np.ascontiguousarray(plant.c[0], dtype=float), p(plant.ad)
    bn_t, bo_t, bt_t = p(plant.b_new), p(plant.b_old), p(plant.b_torque)
    gain, lim = p(plant.torque_per_amp_nm), p(plant.torque_limit_nm)
    coul, stic = p(plant.coulomb_nm), p(plant.stiction_nm)
    nstd_t, res_t = p(plant.noise_std), p(plant.resolution)
    quant = np.ascontiguousarray(np.any(res_t > 0, axis=1).astype(np.int64))
    fmask = p((plant.delay_fraction > 0).astype(float))
    has_fraction = bool(np.any(plant.delay_fraction > 0))
    has_friction = bool(np.any(plant.stiction_nm > 0))
    noisy = bool(np.any(plant.noise_std > 0))

    # the state, segment by segment in rows of R_ROWS × SEGMENT (see _R_*); zero but for these
    nseg = seg0.size
    st = np.zeros((nseg, R_ROWS, SEGMENT))
    st[:, _R_STUCK] = 1.0  # x0 = 0: at rest, stuck
    st[:, _R_FAULT] = -1.0
    st[:, _R_ACC + _A_FINITE] = 1.0
    st = st.reshape(-1)
    blen = int(dm.max()) + 2
    ubuf = np.zeros((blen, n))
    m, lb = int(spec.ci[1]), int(spec.ci[2])
    ring = np.zeros((2 * lb, n))
    dev = np.zeros((n_acc - _A_DEV, n))
    yring = np.zeros((n_ring, n))
    kdc, clim, cgain, rate = (float(v) for v in spec.cf[:4])
    cw = np.ascontiguousarray(spec.cw)
    cols = np.ascontiguousarray(spec.cols, dtype=np.int64)
    cgy = np.ascontiguousarray(spec.cgy)
    ref_c = np.ascontiguousarray(ref, dtype=float)
    if noisy:
        gens = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(i),))) for i in ids[order]]
        noise = np.empty((n, block_len, ny))
    else:
        gens, noise = [], np.zeros((1, 1, 1))

    fn = _compiled()
    guard = kernel._LOCK if kernel._threading_layer() in ("workqueue", None) else contextlib.nullcontext()
    with guard, kernel._threads(threads):
        for k0 in range(0, n_steps, block_len):
            k1 = min(k0 + block_len, n_steps)
            for j, g in enumerate(gens):  # the numpy path's streams, each scenario's block drawn in place
                g.standard_normal(out=noise[j])
            fn(k0, k1, seg0, seg1, segd, co, ad_t, bn_t, bo_t, bt_t, gain, lim, coul, stic, nstd_t, res_t, quant,
               fmask, has_fraction, has_friction, noisy, noise, ref_c, st, ubuf,
               np.ascontiguousarray(spec.cm1), np.ascontiguousarray(spec.cm2), cw, np.ascontiguousarray(spec.cvec),
               cgy, cols, kdc, clim, cgain, rate, m, lb, ring, mi, float(dt_m), dev, yring)
            if progress is not None:
                progress(n * (k1 - k0))
    st = st.reshape(nseg, R_ROWS, SEGMENT)
    acc = np.empty((n, n_acc))
    fault = np.empty(n)
    for s, (a, b) in enumerate(zip(seg0, seg1)):
        rows = order[a:b]
        acc[rows, :_A_DEV] = st[s, _R_ACC:_R_ACC + _A_DEV, :b - a].T
        fault[rows] = st[s, _R_FAULT, :b - a]
    acc[order, _A_DEV:] = dev.T
    return fault.astype(np.int64), acc
