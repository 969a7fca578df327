"""Compiled evaluation of one LSLA tree level (numba), numerically the same UKF as :mod:`aoa_ipp.ukf`.

For M parent beliefs and m turn rates it computes, for every child, exactly what
:func:`aoa_ipp.ukf.predict` followed by :func:`aoa_ipp.ukf.covariance_update` compute
(same sigma points, weights, circular means, wrapped residuals, symmetrization, and the
same redraw convention), but node by node in compiled code: no (M, m, 7, 3, 3)
temporaries, sigma points and their sines/cosines computed once per parent, and the
innovation covariance solved by an unrolled Cholesky factorization. Agreement with the
numpy path is tested to ~1e-12 relative; the numpy path stays the reference
(``LSLA(backend="numpy")``).

Shapes: mean (M, 3), cov (M, 3, 3), omegas (m,) shared by all parents (:func:`expand_nodes`:
(M, m), a row per parent), beacons (N, B, 2) and heard (N, B) for the N runs, with parent i belonging to run ``i // parents_per_run``. Outputs: predicted means
(M, m, 3); predicted and updated covariances (M, m, 3, 3) — only with ``store_cov``, else
empty (the leaf level needs none); the distance to the nearest heard beacon (M, m) (+inf
with none heard); and per child (M, m): det of the predicted covariance, det and trace of
the updated one, and whether each of the two is positive definite (closed-form Cholesky).
A parent whose covariance is not positive definite yields NaN children, flagged not PD;
without ``need_update`` the updated quantities are NaN / False.
"""
from __future__ import annotations

import math

import numpy as np

from .._numba import HAVE_NUMBA, njit as _njit

TWO_PI = 2.0 * math.pi


@_njit
def _wrap(a):
    # identical to aoa_ipp.angles.wrap; the common case (already wrapped) costs one compare
    if -math.pi <= a < math.pi:
        return a
    if not -TWO_PI < a < TWO_PI:
        a = np.fmod(a, TWO_PI)
    if a >= math.pi:
        return a - TWO_PI
    if a < -math.pi:
        return a + TWO_PI
    return a


@_njit
def _same(a, b):
    """a and b are the same float (zeros of the same sign; NaN is never the same)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@_njit
def _chol3(s, A, L):
    """Lower Cholesky factor of s*A (3x3) into L; False if not positive definite."""
    a00 = s * A[0, 0]
    if not a00 > 0.0:
        return False
    l00 = math.sqrt(a00)
    l10 = s * A[1, 0] / l00
    l20 = s * A[2, 0] / l00
    r11 = s * A[1, 1] - l10 * l10
    if not r11 > 0.0:
        return False
    l11 = math.sqrt(r11)
    l21 = (s * A[2, 1] - l20 * l10) / l11
    r22 = s * A[2, 2] - l20 * l20 - l21 * l21
    if not r22 > 0.0:
        return False
    l22 = math.sqrt(r22)
    L[0, 0] = l00; L[1, 0] = l10; L[2, 0] = l20
    L[0, 1] = 0.0; L[1, 1] = l11; L[2, 1] = l21
    L[0, 2] = 0.0; L[1, 2] = 0.0; L[2, 2] = l22
    return math.isfinite(l10) and math.isfinite(l20) and math.isfinite(l21)


@_njit
def _sigma(mean, L, pts):
    for c in range(3):
        pts[0, c] = mean[c]
    for k in range(3):
        for c in range(3):
            pts[1 + k, c] = mean[c] + L[c, k]
            pts[4 + k, c] = mean[c] - L[c, k]
    for i in range(7):
        pts[i, 2] = _wrap(pts[i, 2])


@_njit
def _symmetrize_into(A, out):
    """out = (A + A^T) / 2 for 3x3 A (the symmetrization of aoa_ipp.ukf.symmetrize)."""
    for a in range(3):
        for b in range(a, 3):
            v = 0.5 * (A[a, b] + A[b, a])
            out[a, b] = v
            out[b, a] = v


@_njit
def _det3(A):
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


@_njit
def expand_level(mean, cov, omegas, beacons, heard, parents_per_run,
                 V, T, qdiag, sigma2, sigma2_min, wm, wc, lam, redraw, need_update, store_cov):
    """The m children of every parent, all parents sharing the turn rates ``omegas`` (m,)."""
    return _expand(mean, cov, omegas.reshape(1, omegas.shape[0]), beacons, heard, parents_per_run,
                   V, T, qdiag, sigma2, sigma2_min, wm, wc, lam, redraw, need_update, store_cov)


@_njit
def expand_nodes(mean, cov, omegas, beacons, heard, parents_per_run,
                 V, T, qdiag, sigma2, sigma2_min, wm, wc, lam, redraw, need_update, store_cov):
    """Like :func:`expand_level` with turn rates of its own for every parent: ``omegas`` (M, m)
    (row i for parent i). Deep searches use it to hold a node's turn rate (m = 1)."""
    return _expand(mean, cov, omegas, beacons, heard, parents_per_run,
                   V, T, qdiag, sigma2, sigma2_min, wm, wc, lam, redraw, need_update, store_cov)


@_njit
def _expand(mean, cov, omegas, beacons, heard, parents_per_run,
            V, T, qdiag, sigma2, sigma2_min, wm, wc, lam, redraw, need_update, store_cov):
    M = mean.shape[0]
    m = omegas.shape[1]
    shared = omegas.shape[0] == 1
    B = beacons.shape[1]
    n_lam = 3.0 + lam
    nan = math.nan
    m_pred = np.empty((M, m, 3))
    Mc = M if store_cov else 0
    p_pred = np.empty((Mc, m, 3, 3))
    p_upd = np.empty((Mc, m, 3, 3))
    clearance = np.empty((M, m))
    det_pred = np.full((M, m), nan)
    det_upd = np.full((M, m), nan)
    tr_upd = np.full((M, m), nan)
    pd_pred = np.zeros((M, m), dtype=np.bool_)
    pd_upd = np.zeros((M, m), dtype=np.bool_)
    Pp = np.empty((3, 3))
    Pu = np.empty((3, 3))
    Lc = np.empty((3, 3))
    L = np.empty((3, 3))
    pts = np.empty((7, 3))
    prop = np.empty((7, 3))
    upts = np.empty((7, 3))
    d = np.empty((7, 3))
    dz = np.empty((7, B))
    Z = np.empty((7, B))
    S = np.empty((B, B))
    Pxz = np.empty((3, B))
    Ls = np.empty((B, B))
    K = np.empty((3, B))
    KS = np.empty((3, B))
    Pb = np.empty((3, 3))
    cphi = np.empty(7)
    sphi = np.empty(7)
    cos_half = np.empty(m)
    sin_half = np.empty(m)
    for i in range(M):
        row = 0 if shared else i
        if i == 0 or not shared:
            for j in range(m):
                cos_half[j] = math.cos(0.5 * T * omegas[row, j])
                sin_half[j] = math.sin(0.5 * T * omegas[row, j])
        run = i // parents_per_run
        if not _chol3(n_lam, cov[i], L):
            m_pred[i] = nan; clearance[i] = nan
            if store_cov:
                p_pred[i] = nan; p_upd[i] = nan
            continue
        _sigma(mean[i], L, pts)
        for s in range(7):
            cphi[s] = math.cos(pts[s, 2])
            sphi[s] = math.sin(pts[s, 2])
        for j in range(m):
            w = omegas[row, j]
            # --- predict: Eq. 1 on every sigma point; cos/sin(phi + T w / 2) by the addition
            # formula from per-parent and per-turn-rate values (equal to ~1 ulp)
            for s in range(7):
                prop[s, 0] = pts[s, 0] + T * V * (cphi[s] * cos_half[j] - sphi[s] * sin_half[j])
                prop[s, 1] = pts[s, 1] + T * V * (sphi[s] * cos_half[j] + cphi[s] * sin_half[j])
                prop[s, 2] = _wrap(pts[s, 2] + T * w)
            mx = 0.0; my = 0.0; acc = 0.0
            ref = prop[0, 2]
            for s in range(7):
                mx += prop[s, 0] * wm[s]
                my += prop[s, 1] * wm[s]
                acc += _wrap(prop[s, 2] - ref) * wm[s]
            mphi = _wrap(ref + acc)
            m_pred[i, j, 0] = mx; m_pred[i, j, 1] = my; m_pred[i, j, 2] = mphi
            for s in range(7):
                d[s, 0] = prop[s, 0] - mx
                d[s, 1] = prop[s, 1] - my
                d[s, 2] = _wrap(prop[s, 2] - mphi)
            for a in range(3):
                for b in range(3):
                    acc = 0.0
                    for s in range(7):
                        acc += wc[s] * d[s, a] * d[s, b]
                    Pb[a, b] = acc
            for a in range(3):
                Pb[a, a] += qdiag[a]
            _symmetrize_into(Pb, Pp)
            det_pred[i, j] = _det3(Pp)
            pd_pred[i, j] = _chol3(1.0, Pp, Lc)
            if store_cov:
                p_pred[i, j] = Pp
            near = math.inf
            for bb in range(B):
                if heard[run, bb]:
                    dist = math.sqrt((beacons[run, bb, 0] - mx) ** 2 + (beacons[run, bb, 1] - my) ** 2)
                    if dist < near:
                        near = dist
            clearance[i, j] = near
            if store_cov:
                p_upd[i, j] = nan
            if not need_update:
                continue
            # --- covariance-only update, R at the predicted mean
            if redraw:
                if not _chol3(n_lam, Pp, L):
                    continue
                _sigma(m_pred[i, j], L, upts)
            else:
                for s in range(7):
                    for c in range(3):
                        upts[s, c] = prop[s, c]
            for s in range(7):
                d[s, 0] = upts[s, 0] - mx
                d[s, 1] = upts[s, 1] - my
                d[s, 2] = _wrap(upts[s, 2] - mphi)
            for bb in range(B):
                bx = beacons[run, bb, 0]
                by = beacons[run, bb, 1]
                dx0 = bx - upts[0, 0]
                dy0 = by - upts[0, 1]
                h0 = math.atan2(dy0, dx0)
                Z[0, bb] = _wrap(h0 - upts[0, 2])
                for s in range(1, 7):
                    dx = bx - upts[s, 0]
                    dy = by - upts[s, 1]
                    # Redrawn sigma points 3 and 6 differ from the mean in phi only (the
                    # Cholesky factor's last column is (0, 0, l22)): the same atan2 input,
                    # hence the same bearing, computed once.
                    if _same(dx, dx0) and _same(dy, dy0):
                        h = h0
                    else:
                        h = math.atan2(dy, dx)
                    Z[s, bb] = _wrap(h - upts[s, 2])
                acc = 0.0
                for s in range(7):
                    acc += _wrap(Z[s, bb] - Z[0, bb]) * wm[s]
                zhat = _wrap(Z[0, bb] + acc)
                hb = 1.0 if heard[run, bb] else 0.0
                for s in range(7):
                    dz[s, bb] = _wrap(Z[s, bb] - zhat) * hb
            for a in range(B):
                for b in range(B):
                    acc = 0.0
                    for s in range(7):
                        acc += wc[s] * dz[s, a] * dz[s, b]
                    S[a, b] = acc
                if heard[run, a]:
                    S[a, a] += sigma2 * ((beacons[run, a, 0] - mx) ** 2 + (beacons[run, a, 1] - my) ** 2) + sigma2_min
                else:
                    S[a, a] += 1.0
            for a in range(3):
                for b in range(B):
                    acc = 0.0
                    for s in range(7):
                        acc += wc[s] * d[s, a] * dz[s, b]
                    Pxz[a, b] = acc
            # K = Pxz S^-1 through the Cholesky factor of S (S K^T = Pxz^T)
            spd = True
            for c in range(B):
                acc = S[c, c]
                for k in range(c):
                    acc -= Ls[c, k] * Ls[c, k]
                if not acc > 0.0:
                    spd = False
                    break
                Ls[c, c] = math.sqrt(acc)
                for r in range(c + 1, B):
                    acc = S[r, c]
                    for k in range(c):
                        acc -= Ls[r, k] * Ls[c, k]
                    Ls[r, c] = acc / Ls[c, c]
            if not spd:
                continue
            for a in range(3):
                for r in range(B):  # forward: Ls y = Pxz[a]
                    acc = Pxz[a, r]
                    for k in range(r):
                        acc -= Ls[r, k] * K[a, k]
                    K[a, r] = acc / Ls[r, r]
                for r in range(B - 1, -1, -1):  # backward: Ls^T x = y
                    acc = K[a, r]
                    for k in range(r + 1, B):
                        acc -= Ls[k, r] * K[a, k]
                    K[a, r] = acc / Ls[r, r]
            for a in range(3):
                for b in range(B):
                    acc = 0.0
                    for k in range(B):
                        acc += K[a, k] * S[k, b]
                    KS[a, b] = acc
            for a in range(3):
                for b in range(3):
                    acc = 0.0
                    for k in range(B):
                        acc += KS[a, k] * K[b, k]
                    Pb[a, b] = Pp[a, b] - acc
            _symmetrize_into(Pb, Pu)
            det_upd[i, j] = _det3(Pu)
            tr_upd[i, j] = Pu[0, 0] + Pu[1, 1] + Pu[2, 2]
            pd_upd[i, j] = _chol3(1.0, Pu, Lc)
            if store_cov:
                p_upd[i, j] = Pu
    return m_pred, p_pred, p_upd, clearance, det_pred, det_upd, tr_upd, pd_pred, pd_upd
