"""The online estimators' per-sample work compiled with numba: the same equations as the numpy code.

Imported lazily, on the first use of ``engine="compiled"`` (:func:`workbench.online.rls.compiled`),
so that ``import workbench.online`` does not import numba. Each function here is the
numpy reference's arithmetic written as scalar loops, in the same order of branches
(:meth:`workbench.online.rls.RlsBank._step_numpy`, :meth:`workbench.online.sopdt.OnlineSopdt.update`),
so the two agree to rounding (``tests/online/test_rls_kernel.py``: 1e-10 relative over long
records, every scheme and option). The settings are :mod:`workbench.kernel`'s (``cache=True``:
numba's on-disk cache, so only the first process on a machine compiles; no fastmath, numpy's
error model) without ``parallel`` (one sample of a 20-estimator bank is far too little work for
threads).
"""

from __future__ import annotations

import numba as nb
import numpy as np

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")

# scheme codes (rls.SCHEMES order)
EXPONENTIAL, DIRECTIONAL, BOUNDED, KALMAN, NONE = 0, 1, 2, 3, 4
# rls constants c[...]: σ², λ, 1/λ, λ^(−½), λ^(−3/2), λ^(−½) − 1, floor·σ², max_trace (inf: none), ΣQ½²
C_S2, C_LAM, C_LAM_INV, C_GDIR, C_GDIR3, C_BETA, C_FLOOR, C_MAXTR, C_QSUM = range(9)
N_CONSTANTS = 9


@nb.njit(**_JIT)
def _sq_norm(s, i):
    n = s.shape[1]
    acc = 0.0
    for r in range(n):
        for c in range(n):
            acc += s[i, r, c] * s[i, r, c]
    return acc


@nb.njit(**_JIT)
def _kalman_time_update(aug, q_sqrt_t, c, trace):
    """S̃ with S̃S̃ᵀ = SSᵀ + Q from the QR decomposition of [Sᵀ; Q^½ᵀ] (as the numpy path, per estimator)."""
    b, n = aug.shape[0], aug.shape[1]
    stacked = np.empty((2 * n, n))
    has_bound = c[C_MAXTR] < np.inf
    for i in range(b):
        for r in range(n):
            for col in range(n):
                stacked[r, col] = aug[i, col, r]
        room = True
        if has_bound:
            room = _sq_norm(aug, i) + c[C_QSUM] <= c[C_MAXTR]
        for r in range(n):
            for col in range(n):
                stacked[n + r, col] = q_sqrt_t[r, col] if room else 0.0
        _, rr = np.linalg.qr(stacked)
        for r in range(n):
            for col in range(n):
                aug[i, r, col] = rr[col, r]
        trace[i] = _sq_norm(aug, i)


# int state ist[...]: scheme code, freeze (0/1), samples updated so far, guard and trace-refresh periods
I_SCHEME, I_FREEZE, I_UPDATES, I_GUARD, I_REFRESH = range(5)


@nb.njit(**_JIT)
def rls_step(aug, phi, y, ist, c, trace, room, q_sqrt_t, work):
    """One sample for every estimator of the bank; returns the a-priori errors (B,).

    ``aug`` = [S | θ] (B, n, n+1), updated in place, as ``trace`` (bounded, kalman),
    ``room`` (directional) and the update count ``ist[I_UPDATES]``. ``y`` has length B or 1
    (the same target for all). ``work``: scratch, (B, 2n + 4).
    """
    e = np.empty(aug.shape[0])
    freeze = ist[I_FREEZE] != 0
    rls_step_into(e, aug, phi, y, ist[I_SCHEME], freeze, ist[I_UPDATES], c, trace, room, q_sqrt_t, ist[I_GUARD],
                  ist[I_REFRESH], work)
    if not freeze:
        ist[I_UPDATES] += 1
    return e


@nb.njit(**_JIT)
def rls_step_into(e, aug, phi, y, scheme, freeze, n_updates, c, trace, room, q_sqrt_t, guard_every, refresh_every,
                  work):
    """:func:`rls_step` writing the errors into ``e`` (B,) (for the estimators' fused per-sample kernels)."""
    b, n = aug.shape[0], aug.shape[1]
    shared_y = y.shape[0] == 1
    if scheme == KALMAN and not freeze:
        _kalman_time_update(aug, q_sqrt_t, c, trace)
    f = work[:, :n]
    for i in range(b):
        acc_t = 0.0
        for j in range(n):
            acc_t += phi[i, j] * aug[i, j, n]
        e[i] = (y[0] if shared_y else y[i]) - acc_t
        for col in range(n):
            acc = 0.0
            for j in range(n):
                acc += phi[i, j] * aug[i, j, col]
            f[i, col] = acc
    if freeze:
        return
    u = work[:, n:2 * n]
    r = work[:, 2 * n]
    for i in range(b):
        for row in range(n):
            acc = 0.0
            for col in range(n):
                acc += aug[i, row, col] * f[i, col]
            u[i, row] = acc
        acc = 0.0
        for col in range(n):
            acc += f[i, col] * f[i, col]
        r[i] = acc
    s2 = c[C_S2]
    kappa = work[:, 2 * n + 1]
    g2 = work[:, 2 * n + 2]
    d = work[:, 2 * n + 3]
    if scheme == DIRECTIONAL:
        if n_updates % guard_every == 0:
            for i in range(b):
                room[i] = _sq_norm(aug, i) < c[C_MAXTR]
        all_apply = True
        for i in range(b):
            if not (r[i] > c[C_FLOOR] and room[i]):
                all_apply = False
        for i in range(b):
            r_safe = max(r[i], 1e-300)
            if all_apply:
                g2[i] = c[C_LAM_INV]
                d[i] = g2[i] * r[i] + s2
                root = np.sqrt(d[i]) if s2 == 1.0 else np.sqrt(d[i] * s2)
                kappa[i] = c[C_BETA] / r_safe - c[C_GDIR3] / (d[i] + root)
            else:
                a = 1.0 if (r[i] > c[C_FLOOR] and room[i]) else 0.0
                g = 1.0 + c[C_BETA] * a
                g2[i] = g * g
                d[i] = g2[i] * r[i] + s2
                kappa[i] = c[C_BETA] * a / r_safe - g2[i] * g / (d[i] + np.sqrt(d[i] * s2))
    elif scheme == BOUNDED:
        for i in range(b):
            lam = min(max(trace[i] / c[C_MAXTR], c[C_LAM]), 1.0)
            inv_sqrt = 1.0 / np.sqrt(lam)
            for row in range(n):
                for col in range(n):
                    aug[i, row, col] *= inv_sqrt
            g2[i] = 1.0 / lam
            d[i] = g2[i] * r[i] + s2
            kappa[i] = -(g2[i] * inv_sqrt) / (d[i] + np.sqrt(d[i] * s2))
            uu = 0.0
            for row in range(n):
                uu += u[i, row] * u[i, row]
            trace[i] = trace[i] * g2[i] - g2[i] * g2[i] / d[i] * uu
    elif scheme == EXPONENTIAL:
        gd = c[C_GDIR]
        for i in range(b):
            for row in range(n):
                for col in range(n):
                    aug[i, row, col] *= gd
            g2[i] = c[C_LAM_INV]
            d[i] = g2[i] * r[i] + s2
            kappa[i] = -(g2[i] * gd) / (d[i] + np.sqrt(d[i] * s2))
    else:  # none, kalman (its time update is done)
        for i in range(b):
            g2[i] = 1.0
            d[i] = r[i] + s2
            kappa[i] = -1.0 / (d[i] + np.sqrt(d[i] * s2))
    # [S | θ] += u ⊗ [κ f, g² e / D]
    for i in range(b):
        wt = g2[i] * e[i] / d[i]
        for row in range(n):
            ur = u[i, row]
            for col in range(n):
                aug[i, row, col] += ur * (kappa[i] * f[i, col])
            aug[i, row, n] += ur * wt
    if scheme == BOUNDED and (n_updates + 1) % refresh_every == 0:
        for i in range(b):
            trace[i] = _sq_norm(aug, i)


# --- OnlineSopdt's per-sample work ---------------------------------------------------------------
# float state fs[...]: y1, y2, x1, x2 (the auxiliary model), the last output error, then the
# band-pass states of u (2 per section) and of y; int state ks[...]: position in the input ring,
# samples seen, warm-up, best candidate, auxiliary-model candidate
F_Y1, F_Y2, F_X1, F_X2, F_OUT_ERR, F_FILTERS = range(6)
K_POS, K_SEEN, K_WARMUP, K_BEST, K_AUX = range(5)
# constants cs[...]: 1/u_scale, 1/y_scale, s0, s1, 1/dt²
C_INV_U, C_INV_Y, C_S0, C_S1, C_INV_DT2 = range(5)


@nb.njit(**_JIT)
def _prefilter(fs, ks, sos, zi, cs, u, y):
    """Scale and band-pass one sample of u and y (the reference's ``_filter`` on floats, section by section)."""
    u *= cs[C_INV_U]
    y *= cs[C_INV_Y]
    n_sec = sos.shape[0]
    zu = F_FILTERS
    zy = F_FILTERS + 2 * n_sec
    if ks[K_SEEN] == 0:  # the filters start in steady state
        for s in range(n_sec):
            fs[zu + 2 * s] = zi[s, 0] * u
            fs[zu + 2 * s + 1] = zi[s, 1] * u
            fs[zy + 2 * s] = zi[s, 0] * y
            fs[zy + 2 * s + 1] = zi[s, 1] * y
    return _biquads(fs, zu, sos, u), _biquads(fs, zy, sos, y)


@nb.njit(**_JIT)
def _biquads(fs, off, sos, x):
    for s in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 3], sos[s, 4]
        out = b0 * x + fs[off + 2 * s]
        fs[off + 2 * s] = b1 * x - a1 * out + fs[off + 2 * s + 1]
        fs[off + 2 * s + 1] = b2 * x - a2 * out
        x = out
    return x


@nb.njit(**_JIT)
def _taps(out, col, ubuf, p, cand, tap_scale):
    """``out[:, col + j] = u_f[k − m − 1 − j]·scale_j`` per candidate m (the doubled ring: one contiguous read)."""
    half = ubuf.shape[0] // 2
    for i in range(cand.shape[0]):
        base = p + half - cand[i] - 1
        for j in range(3):
            out[i, col + j] = ubuf[base - j] * tap_scale[j]


@nb.njit(**_JIT)
def _advance(fs, ks, ubuf, uf, yf):
    half = ubuf.shape[0] // 2
    p = ks[K_POS]
    ubuf[p] = uf
    ubuf[p + half] = uf
    ks[K_POS] = (p + 1) % half
    fs[F_Y2] = fs[F_Y1]
    fs[F_Y1] = yf


@nb.njit(**_JIT)
def sopdt_iv_sample(u, y, row, fs, ks, sos, zi, cs, ubuf, cand, tap_scale, best_theta, aux_theta):
    """One sample of ``OnlineSopdt`` (estimator iv) up to the bank's buffer row; returns the equation error.

    NaN during the start-up.

    Fills ``row`` (B, 8) = [ζ0, ζ1, φ0, φ1, B1, B2, B3, t] when warm, steps the auxiliary
    model and leaves its output error in ``fs[F_OUT_ERR]``.
    """
    uf, yf = _prefilter(fs, ks, sos, zi, cs, u, y)
    e_best = np.nan
    if ks[K_SEEN] >= ks[K_WARMUP]:
        y1, y2, x1, x2 = fs[F_Y1], fs[F_Y2], fs[F_X1], fs[F_X2]
        s0, s1 = cs[C_S0], cs[C_S1]
        b = row.shape[0]
        f0, f1 = s0 * y1, s1 * (y1 - y2)
        z0, z1 = s0 * x1, s1 * (x1 - x2)
        _taps(row, 4, ubuf, ks[K_POS], cand, tap_scale)
        target = (yf - 2.0 * y1 + y2) * cs[C_INV_DT2]
        for i in range(b):
            row[i, 0] = z0
            row[i, 1] = z1
            row[i, 2] = f0
            row[i, 3] = f1
            row[i, 7] = target
        bi, ai = ks[K_BEST], ks[K_AUX]
        th = best_theta
        e_best = target - (th[0] * f0 + th[1] * f1 + th[2] * row[bi, 4] + th[3] * row[bi, 5] + th[4] * row[bi, 6])
        ax = aux_theta
        x = 2.0 * x1 - x2 + (ax[0] * s0 * x1 + ax[1] * s1 * (x1 - x2) + ax[2] * row[ai, 4] + ax[3] * row[ai, 5]
                             + ax[4] * row[ai, 6]) / cs[C_INV_DT2]
        fs[F_X2], fs[F_X1] = x1, x
        fs[F_OUT_ERR] = yf - x
    else:
        fs[F_X2], fs[F_X1] = fs[F_X1], yf  # start the auxiliary model on the measured output
    ks[K_SEEN] += 1
    _advance(fs, ks, ubuf, uf, yf)
    return e_best


@nb.njit(**_JIT)
def sopdt_rls_sample(u, y, phi, zrow, fs, ks, sos, zi, cs, ubuf, cand, tap_scale):
    """One sample of ``OnlineSopdt`` (estimator rls) up to the bank's step; returns the target (NaN: start-up).

    Fills the regressors ``phi`` (B, 5) and the window's row ``zrow`` (B, 6) = [φ, t] when warm.
    """
    uf, yf = _prefilter(fs, ks, sos, zi, cs, u, y)
    target = np.nan
    if ks[K_SEEN] >= ks[K_WARMUP]:
        y1, y2 = fs[F_Y1], fs[F_Y2]
        f0, f1 = cs[C_S0] * y1, cs[C_S1] * (y1 - y2)
        _taps(phi, 2, ubuf, ks[K_POS], cand, tap_scale)
        target = (yf - 2.0 * y1 + y2) * cs[C_INV_DT2]
        for i in range(phi.shape[0]):
            phi[i, 0] = f0
            phi[i, 1] = f1
            for j in range(5):
                zrow[i, j] = phi[i, j]
            zrow[i, 5] = target
    ks[K_SEEN] += 1
    _advance(fs, ks, ubuf, uf, yf)
    return target


# --- BlockIv's fold ---------------------------------------------------------------------------------

@nb.njit(**_JIT)
def _solve_sets(m, prior, prior_rhs, zeta_index, phi_index):
    """θ per set from ``(M_ζφ + Π) θ = M_ζt + Πθ₀`` (BlockIv._solve): Gaussian elimination, partial pivoting."""
    b, n = m.shape[0], zeta_index.shape[0]
    t = m.shape[1] - 1
    out = np.empty((b, n))
    a = np.empty((n, n))
    r = np.empty(n)
    for s in range(b):
        for i in range(n):
            for j in range(n):
                a[i, j] = m[s, zeta_index[i], phi_index[j]] + prior[i, j]
            r[i] = m[s, zeta_index[i], t] + prior_rhs[s, i]
        for col in range(n):
            piv = col
            for i in range(col + 1, n):
                if abs(a[i, col]) > abs(a[piv, col]):
                    piv = i
            if piv != col:
                for j in range(n):
                    a[col, j], a[piv, j] = a[piv, j], a[col, j]
                r[col], r[piv] = r[piv], r[col]
            if a[col, col] == 0.0:  # as numpy's solve: no silent inf
                raise np.linalg.LinAlgError("Singular matrix")
            for i in range(col + 1, n):
                f = a[i, col] / a[col, col]
                for j in range(col + 1, n):
                    a[i, j] -= f * a[col, j]
                r[i] -= f * r[col]
        for i in range(n - 1, -1, -1):
            acc = r[i]
            for j in range(i + 1, n):
                acc -= a[i, j] * out[s, j]
            out[s, i] = acc / a[i, i]
    return out


@nb.njit(**_JIT)
def iv_fold(buf, k, window, moments, score_moments, window_score_moments, extra, extra_dec, prev_dd, has_prev, dec,
            dec2, update, zeta_index, phi_index, prior, prior_rhs):
    """The moment updates and solves of :meth:`workbench.online.iv.BlockIv.fold` in one pass.

    Returns ``(mb, dd, window_theta, theta)`` (``theta`` of shape (0, n) when not ``update``).

    ``mb = Σ z zᵀ`` of the block's ``k`` rows per set; the window, the extra windows and (if
    ``update``) the estimator's moments decay and take it; the score's moments take
    ``Ď⊗Ď + Ď⊗Ď_prev + Ď_prev⊗Ď`` (``Ď = [ζ·t, −ζφᵀ]`` of the block, the lag-one cross terms
    only once there is a previous block), the estimator's with the squared decay.
    """
    b, w = window.shape[0], window.shape[1]
    n = zeta_index.shape[0]
    t = w - 1
    mb = np.zeros((b, w, w))
    for s in range(b):
        for r in range(k):
            for i in range(w):
                zi = buf[r, s, i]
                for j in range(w):
                    mb[s, i, j] += zi * buf[r, s, j]
    dd = np.empty((b, n, n + 1))
    for s in range(b):
        for i in range(n):
            dd[s, i, 0] = mb[s, zeta_index[i], t]
            for j in range(n):
                dd[s, i, j + 1] = -mb[s, zeta_index[i], phi_index[j]]
    for s in range(b):
        for i in range(w):
            for j in range(w):
                window[s, i, j] = window[s, i, j] * dec + mb[s, i, j]
                if update:
                    moments[s, i, j] = moments[s, i, j] * dec + mb[s, i, j]
        for e in range(extra.shape[0]):
            for i in range(w):
                for j in range(w):
                    extra[e, s, i, j] = extra[e, s, i, j] * extra_dec[e] + mb[s, i, j]
        for i in range(n):
            for j in range(n + 1):
                dij = dd[s, i, j]
                pij = prev_dd[s, i, j]
                for kk in range(n):
                    for ll in range(n + 1):
                        o = dij * dd[s, kk, ll]
                        if has_prev:
                            o += dij * prev_dd[s, kk, ll]
                            o += pij * dd[s, kk, ll]
                        window_score_moments[s, i, j, kk, ll] = window_score_moments[s, i, j, kk, ll] * dec + o
                        if update:
                            score_moments[s, i, j, kk, ll] = score_moments[s, i, j, kk, ll] * dec2 + o
    window_theta = _solve_sets(window, prior, prior_rhs, zeta_index, phi_index)
    theta = _solve_sets(moments, prior, prior_rhs, zeta_index, phi_index) if update else np.empty((0, n))
    return mb, dd, window_theta, theta


@nb.njit(**_JIT)
def sopdt_rls_sample_step(u, y, phi, zrow, fs, ks, sos, zi, cs, ubuf, cand, tap_scale, freeze, best,
                          aug, ist, c, trace, room, q_sqrt_t, work):
    """:func:`sopdt_rls_sample` and the bank's :func:`rls_step` in one call; returns the best candidate's error.

    The bank's arrays are :meth:`workbench.online.rls.RlsBank.compiled_state`. NaN during the start-up
    (the bank is not stepped then).
    """
    target = sopdt_rls_sample(u, y, phi, zrow, fs, ks, sos, zi, cs, ubuf, cand, tap_scale)
    if target != target:
        return np.nan
    ist[I_FREEZE] = 1 if freeze else 0
    e = np.empty(aug.shape[0])
    y1 = np.empty(1)
    y1[0] = target
    rls_step_into(e, aug, phi, y1, ist[I_SCHEME], freeze, ist[I_UPDATES], c, trace, room, q_sqrt_t, ist[I_GUARD],
                  ist[I_REFRESH], work)
    if not freeze:
        ist[I_UPDATES] += 1
    return e[best]


@nb.njit(**_JIT)
def iv_covariance(m, h, th, zeta_index, phi_index, prior):
    """:meth:`workbench.online.iv.BlockIv.covariance` of one set: ``A⁻¹ S(θ) A⁻ᵀ``, S clipped to PSD, symmetrised.

    ``m`` (w, w) the set's moments, ``h`` (n, n+1, n, n+1) its score moments, ``th`` (n,) its θ.
    """
    n = zeta_index.shape[0]
    a = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            a[i, j] = m[zeta_index[i], phi_index[j]] + prior[i, j]
    ai = np.linalg.inv(a)
    th1 = np.empty(n + 1)
    th1[0] = 1.0
    th1[1:] = th
    sc = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            acc = 0.0
            for j in range(n + 1):
                for ll in range(n + 1):
                    acc += h[i, j, k, ll] * th1[j] * th1[ll]
            sc[i, k] = acc
    w, v = np.linalg.eigh(0.5 * (sc + sc.T))  # the truncated lag-one sum need not be PSD: clip
    vw = v.copy()
    for j in range(n):
        wj = max(w[j], 0.0)
        for i in range(n):
            vw[i, j] *= wj
    c = ai @ (vw @ v.T) @ ai.T
    return 0.5 * (c + c.T)


@nb.njit(**_JIT)
def iv_rank_ok(zz, rtol):
    """:meth:`workbench.online.iv.BlockIv.instrument_rank_ok` on the instruments' moments ``zz`` (n, n)."""
    n = zz.shape[0]
    s = np.empty(n)
    for i in range(n):
        d = zz[i, i]
        if not (d > 0.0 and np.isfinite(d)):
            return False
        s[i] = 1.0 / np.sqrt(d)
    c = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            c[i, j] = zz[i, j] * (s[i] * s[j])
    w = np.linalg.eigvalsh(c)
    return w[0] > rtol * w[n - 1]


@nb.njit(**_JIT)
def sopdt_rls_batch_step(u, y, phi, zrow, fs, ks, sos, zi, cs, ubuf, cand, tap_scale, freeze, best, aug, ist, c,
                         trace, room, q_sqrt_t, work, e_best):
    """:func:`sopdt_rls_sample_step` for N independent estimators of the same settings, in one call.

    Every per-scenario argument has a leading axis N (``u``, ``y``, ``freeze``, ``best`` (N,);
    ``phi`` (N, B, 5), ``zrow`` (N, B, 6), ``fs``, ``ks``, ``ubuf``, the bank's ``aug``, ``ist``,
    ``trace``, ``room``, ``work``); the filter, scales, candidates and the bank's constants are
    shared. Scenario s does exactly what its own estimator's call would; ``e_best[s]`` its error.
    """
    for s in range(u.shape[0]):
        e_best[s] = sopdt_rls_sample_step(u[s], y[s], phi[s], zrow[s], fs[s], ks[s], sos, zi, cs, ubuf[s], cand,
                                          tap_scale, freeze[s], best[s], aug[s], ist[s], c, trace[s], room[s],
                                          q_sqrt_t, work[s])
