"""The look-ahead engine: compiled evaluation of one tree level (numba), numerically the same
UKF as :mod:`aoa_ipp.ukf`.

For M parent beliefs and m turn rates it computes, for every child, exactly what
:func:`aoa_ipp.ukf.predict` followed by :func:`aoa_ipp.ukf.covariance_update` compute
(same sigma points, weights, circular means, wrapped residuals, symmetrization, and the
same redraw convention): no (M, m, 7, 3, 3) temporaries, sigma points and their
sines/cosines computed once per parent, and the innovation covariance solved by an
unrolled Cholesky factorization. Agreement with the numpy path is tested to ~1e-12
relative; the numpy path stays the reference (``LSLA(backend="numpy")``).

Two implementations:

- :func:`expand_level` and :func:`expand_nodes`, the engine every planner uses, lay a block
  of children out as structure of arrays (node index last) and run every step of the UKF as
  a loop across the block's nodes, which LLVM vectorizes. Each node sees the operations of
  the node-by-node kernel in the same order, without ``fastmath``. The bearings are the
  one difference, chosen by ``exact`` (docs/MODEL.md §Look-ahead arithmetic): ``exact=False``
  (the planners' default) computes them with :func:`aoa_ipp.kernels.atan2_poly`, vectorized,
  within 2 ulp of libm's; ``exact=True`` with libm's ``atan2``, one call at a time, and the
  results are then bit for bit the node-by-node kernel's. Only libm's ``cos`` and ``sin``
  of the parents' sigma points stay scalar calls either way.
- :func:`expand_scalar`, the node-by-node kernel, is the exact slow path and the oracle in
  the tests (tests/test_engine.py, bit for bit; tests/test_fast_atan2.py, to 1e-11).

Shapes: mean (M, 3), cov (M, 3, 3), omegas (m,) shared by all parents (:func:`expand_nodes`
and :func:`expand_scalar`: (M, m), a row per parent, or (1, m) shared), beacons (N, B, 2)
and heard (N, B) for the N runs, with parent i belonging to run ``i // parents_per_run``.
Outputs: predicted means (M, m, 3); predicted and updated covariances (M, m, 3, 3) — only
with ``store_cov``, else empty (the leaf level needs none); the distance to the nearest
heard beacon (M, m) (+inf with none heard); and per child (M, m): det of the predicted
covariance, det and trace of the updated one, and whether each of the two is positive
definite (closed-form Cholesky). A parent whose covariance is not positive definite yields
NaN children, flagged not PD; without ``need_update`` the updated quantities are NaN / False.
"""
from __future__ import annotations

import math

import numpy as np

from .._numba import HAVE_NUMBA, njit as _njit, njit_vector as _njit_vector
from ..kernels import (atan2_poly, atan2_poly_ok, chol3 as _chol3, det3 as _det3, same as _same,
                       sigma as _sigma, symmetrize_into as _symmetrize_into, wrap as _wrap,
                       wrap_near, wrap_near_ok)


#: kernel_constants' results by (id(model), id(ukf), exact), each beside the (frozen) model
#: and UKF parameters it was computed from, which keeps their ids from being reused
_CONSTANTS: dict = {}


def kernel_constants(model, ukf, exact: bool) -> tuple:
    """The model, UKF and arithmetic arguments of the engine's entry points (everything after
    ``parents_per_run`` up to ``need_update``): ``(V, T, qdiag, sigma2, sigma2_min,
    range_linear, wm, wc, lam, redraw, exact)``. ``range_linear`` is Eq. 7's range law
    (``model.range_law == "linear"``: R = sigma2 d + sigma2_min, else sigma2 d^2 +
    sigma2_min). ``exact`` evaluates the bearings with libm's ``atan2`` (the exact slow
    path), else with :func:`aoa_ipp.kernels.atan2_poly`. Computed once per pair of (frozen)
    parameter objects and kept: a one-vehicle decision is a few hundred microseconds, of
    which building these would be a few; the engine only reads them."""
    key = (id(model), id(ukf), bool(exact))
    hit = _CONSTANTS.get(key)
    if hit is not None and hit[0] is model and hit[1] is ukf:
        return hit[2]
    wm, wc = ukf.weights
    consts = (model.V, model.T, np.diag(model.Q).copy(), model.sigma2, model.sigma2_min,
              model.range_law == "linear", wm, wc, ukf.lam, ukf.redraw, bool(exact))
    if len(_CONSTANTS) >= 64:  # a bounded memory: parameter objects come and go in tests
        _CONSTANTS.clear()
    _CONSTANTS[key] = (model, ukf, consts)
    return consts


@_njit
def expand_level(mean, cov, omegas, beacons, heard, parents_per_run,
                 V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact, need_update, store_cov):
    """The m children of every parent, all parents sharing the turn rates ``omegas`` (m,)."""
    return _expand_soa(mean, cov, omegas.reshape(1, omegas.shape[0]), beacons, heard, parents_per_run,
                       V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact, need_update,
                       store_cov)


@_njit
def expand_nodes(mean, cov, omegas, beacons, heard, parents_per_run,
                 V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact, need_update, store_cov):
    """Like :func:`expand_level` with turn rates of its own for every parent: ``omegas`` (M, m)
    (row i for parent i). Deep searches use it to hold a node's turn rate (m = 1)."""
    return _expand_soa(mean, cov, omegas, beacons, heard, parents_per_run,
                       V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact, need_update,
                       store_cov)


@_njit
def propagate_straight(start, u, direction, n_steps, cov, beacons, heard, d_min2,
                       V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact):
    """RIG's edge propagation in one call: E straight edges (omega = 0), edge e taking
    ``n_steps[e]`` steps of the engine's UKF step (:func:`expand_level` with one child per
    parent, predicted and updated covariances stored) from the parent's covariance
    ``cov[e]``, its mean at step s ``[start[e] + s V T u[e], direction[e]]``.

    The loop of :func:`aoa_ipp.planners.rig.propagate_edges` (its step-by-step oracle), which holds
    the edges sorted longest first (``n_steps`` non-increasing, so the edges still moving
    are a prefix), with the same operations in the same order: ``u`` (E, 2) the directions'
    cos and sin, beacons (E, B, 2), heard (E, B), ``d_min2`` the squared minimum distance
    to a heard beacon. Returns ``(P (E, 3, 3) the end covariances, P_pred_last (E, 3, 3)
    the last predicted ones, clear (E,) whether every position after a step kept d_min
    from the heard beacons)``; the model arguments are :func:`kernel_constants`'.
    """
    E = start.shape[0]
    B = beacons.shape[1]
    VT = V * T
    P = cov.copy()
    P_pred_last = np.empty_like(P)
    clear = np.ones(E, dtype=np.bool_)
    mean = np.empty((E, 3))
    for e in range(E):
        mean[e, 2] = direction[e]
    zero_turn = np.zeros((1, 1))
    k = E
    n_max = n_steps[0] if E else 0
    for s in range(n_max):
        while k > 0 and n_steps[k - 1] <= s:
            k -= 1
        for e in range(k):
            mean[e, 0] = start[e, 0] + (s * VT) * u[e, 0]
            mean[e, 1] = start[e, 1] + (s * VT) * u[e, 1]
        out = _expand_soa(mean[:k], P[:k], zero_turn, beacons[:k], heard[:k], np.int64(1),
                          V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw,
                          exact, np.bool_(True), np.bool_(True))
        p_pred, p_upd = out[1], out[2]
        for e in range(k):
            for a in range(3):
                for b in range(3):
                    P[e, a, b] = p_upd[e, 0, a, b]
            if n_steps[e] == s + 1:
                for a in range(3):
                    for b in range(3):
                        P_pred_last[e, a, b] = p_pred[e, 0, a, b]
            px = start[e, 0] + ((s + 1) * VT) * u[e, 0]
            py = start[e, 1] + ((s + 1) * VT) * u[e, 1]
            for bb in range(B):
                ox = beacons[e, bb, 0] - px
                oy = beacons[e, bb, 1] - py
                if heard[e, bb] and (ox * ox + oy * oy) < d_min2:
                    clear[e] = False
    return P, P_pred_last, clear


@_njit
def expand_scalar(mean, cov, omegas, beacons, heard, parents_per_run,
                  V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, need_update, store_cov):
    """The exact slow path of the engine, node by node: :func:`expand_nodes`' arguments
    without ``exact``, and its results with ``exact=True``, bit for bit. Kept as the oracle
    of the vectorized engine (tests)."""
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
                    d2 = (beacons[run, a, 0] - mx) ** 2 + (beacons[run, a, 1] - my) ** 2
                    if range_linear:  # Eq. 7 linear in d (ModelParams.range_law)
                        S[a, a] += sigma2 * math.sqrt(d2) + sigma2_min
                    else:
                        S[a, a] += sigma2 * d2 + sigma2_min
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


# --------------------------------------------------------------------------------------
# The vectorized engine: the same arithmetic as _expand_scalar, laid out as structure of
# arrays over a block of children so that LLVM vectorizes every loop across nodes. Each
# node sees exactly the operations of the scalar kernel in the same order (no fastmath, no
# reassociation), so with ``exact`` the results agree bit for bit; only libm's cos and sin
# (and with ``exact`` its atan2) remain scalar calls. Wraps go through wrap_near (two
# selects) and fall back to wrap for any argument outside (-2 pi, 2 pi).

#: children evaluated together: a block holds the children of ``max(1, BLOCK // m)`` parents
BLOCK = 256


@_njit_vector
def _wrap_block(raw, out, n):
    """out[:n] = wrap(raw[:n]), vectorized where every argument lies in (-2 pi, 2 pi)."""
    bad = 0
    for t in range(n):
        a = raw[t]
        out[t] = wrap_near(a)
        bad += 0 if wrap_near_ok(a) else 1
    if bad:
        for t in range(n):
            if not wrap_near_ok(raw[t]):
                out[t] = _wrap(raw[t])


@_njit_vector
def _chol_block(s, A, L, ok, n):
    """chol3(s, A[:, :, t], L[:, :, t]) for t < n, branch-free: ok[t] is chol3's answer; L
    holds its factor where ok[t] (elsewhere whatever the same formulas give)."""
    for t in range(n):
        a00 = s * A[0, 0, t]
        l00 = math.sqrt(a00)
        l10 = s * A[1, 0, t] / l00
        l20 = s * A[2, 0, t] / l00
        r11 = s * A[1, 1, t] - l10 * l10
        l11 = math.sqrt(r11)
        l21 = (s * A[2, 1, t] - l20 * l10) / l11
        r22 = s * A[2, 2, t] - l20 * l20 - l21 * l21
        l22 = math.sqrt(r22)
        L[0, 0, t] = l00; L[1, 0, t] = l10; L[2, 0, t] = l20
        L[0, 1, t] = 0.0; L[1, 1, t] = l11; L[2, 1, t] = l21
        L[0, 2, t] = 0.0; L[1, 2, t] = 0.0; L[2, 2, t] = l22
        ok[t] = ((a00 > 0.0) & (r11 > 0.0) & (r22 > 0.0) & math.isfinite(l10)
                 & math.isfinite(l20) & math.isfinite(l21))


@_njit_vector
def _sigma_block(mu, L, out, raw, n):
    """sigma(mu[:, t], L[:, :, t], out[:, :, t]) for t < n: the 7 sigma points of means and
    Cholesky factors of (n + lambda) P, headings wrapped (``raw``: scratch of n)."""
    for c in range(3):
        for t in range(n):
            out[0, c, t] = mu[c, t]
        for k in range(3):
            for t in range(n):
                out[1 + k, c, t] = mu[c, t] + L[c, k, t]
                out[4 + k, c, t] = mu[c, t] - L[c, k, t]
    for s in range(7):
        for t in range(n):
            raw[t] = out[s, 2, t]
        _wrap_block(raw, out[s, 2], n)


@_njit_vector
def _sym_det_block(Pb, P, det, n):
    """P = (Pb + Pb^T) / 2 and det[t] = det3(P[:, :, t]) for t < n."""
    for a in range(3):
        for b in range(a, 3):
            for t in range(n):
                v = 0.5 * (Pb[a, b, t] + Pb[b, a, t])
                P[a, b, t] = v
                P[b, a, t] = v
    for t in range(n):
        det[t] = (P[0, 0, t] * (P[1, 1, t] * P[2, 2, t] - P[1, 2, t] * P[2, 1, t])
                  - P[0, 1, t] * (P[1, 0, t] * P[2, 2, t] - P[1, 2, t] * P[2, 0, t])
                  + P[0, 2, t] * (P[1, 0, t] * P[2, 1, t] - P[1, 1, t] * P[2, 0, t]))


@_njit_vector
def _cov_block(wc, D, E, out, n):
    """out[a, b, t] = sum_s wc[s] D[s, a, t] E[s, b, t] (summed in the order s = 0..6)."""
    for a in range(out.shape[0]):
        for b in range(out.shape[1]):
            for t in range(n):  # the sum over s is unrolled: the loop over t vectorizes
                v = 0.0
                for s in range(7):
                    v += wc[s] * D[s, a, t] * E[s, b, t]
                out[a, b, t] = v


@_njit_vector
def _bearings_block(bx, by, X, H, redraw, exact, n):
    """H[s, t] = atan2(by[t] - X[s, 1, t], bx[t] - X[s, 0, t]) for the 7 sigma points and
    t < n: with ``exact`` libm's atan2, one call at a time, else the polynomial atan2,
    vectorized, and libm's where :func:`atan2_poly_ok` is false ((0, 0), non-finite input).
    With ``redraw``, points 3 and 6 differ from point 0 in phi only, so their atan2 input is
    point 0's and so is their bearing, computed once; where the input differs after all (a
    zero of the other sign) it is computed."""
    if exact:
        for t in range(n):
            dx0 = bx[t] - X[0, 0, t]
            dy0 = by[t] - X[0, 1, t]
            h0 = math.atan2(dy0, dx0)
            H[0, t] = h0
            for s in range(1, 7):
                dx = bx[t] - X[s, 0, t]
                dy = by[t] - X[s, 1, t]
                if _same(dx, dx0) and _same(dy, dy0):
                    H[s, t] = h0
                else:
                    H[s, t] = math.atan2(dy, dx)
        return
    bad = 0
    for s in range(7):
        if redraw and (s == 3 or s == 6):
            continue
        for t in range(n):
            dx = bx[t] - X[s, 0, t]
            dy = by[t] - X[s, 1, t]
            H[s, t] = atan2_poly(dy, dx)
            bad += 0 if atan2_poly_ok(dy, dx) else 1
    if redraw:
        for s in (3, 6):
            for t in range(n):
                dx = bx[t] - X[s, 0, t]
                dy = by[t] - X[s, 1, t]
                H[s, t] = H[0, t]
                bad += 0 if _same(dx, bx[t] - X[0, 0, t]) & _same(dy, by[t] - X[0, 1, t]) else 1
    if bad:
        for s in range(7):
            for t in range(n):
                dx = bx[t] - X[s, 0, t]
                dy = by[t] - X[s, 1, t]
                if not atan2_poly_ok(dy, dx):
                    H[s, t] = math.atan2(dy, dx)
                elif redraw and (s == 3 or s == 6):
                    H[s, t] = atan2_poly(dy, dx)


@_njit_vector
def _expand_soa(mean, cov, omegas, beacons, heard, parents_per_run,
                V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact, need_update, store_cov):
    M = mean.shape[0]
    m = omegas.shape[1]
    R = omegas.shape[0]
    shared = R == 1
    B = beacons.shape[1]
    n_lam = 3.0 + lam
    nan = math.nan
    TV = T * V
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
    cos_half = np.empty((R, m))
    sin_half = np.empty((R, m))
    # cos and sin of T w / 2, computed once per distinct turn rate among the last few (rows
    # of per-parent turn rates repeat a few values: a deep search's held levels)
    seen_w = np.empty(8)
    seen_c = np.empty(8)
    seen_s = np.empty(8)
    n_seen = 0
    for r in range(R):
        for j in range(m):
            w = omegas[r, j]
            q = 0
            while q < n_seen and not _same(seen_w[q], w):
                q += 1
            if q == n_seen:
                q = n_seen if n_seen < 8 else (r * m + j) % 8  # a free slot, else round robin
                n_seen = min(n_seen + 1, 8)
                seen_w[q] = w
                seen_c[q] = math.cos(0.5 * T * w)
                seen_s[q] = math.sin(0.5 * T * w)
            cos_half[r, j] = seen_c[q]
            sin_half[r, j] = seen_s[q]
    PB = max(1, min(BLOCK // m, M))  # parents per block; scratch no larger than the call needs
    NB = PB * m
    # parents of a block: sigma points, sines/cosines of their headings, their run's beacons
    mp = np.empty((3, PB))
    Cp = np.empty((3, 3, PB))
    Lp = np.empty((3, 3, PB))
    pok = np.zeros(PB, dtype=np.bool_)
    par_pts = np.zeros((7, 3, PB))
    par_c = np.zeros((7, PB))
    par_s = np.zeros((7, PB))
    par_w = np.empty((m, PB))
    par_ch = np.empty((m, PB))
    par_sh = np.empty((m, PB))
    # children of a block, node index last: child t = j * pb + p is turn rate j of parent p
    X = np.empty((7, 3, NB))      # the update's sigma points
    bx = np.empty((B, NB))
    by = np.empty((B, NB))
    hb = np.empty((B, NB))
    Y = np.empty((7, 3, NB))      # propagated sigma points
    D = np.empty((7, 3, NB))      # their residuals
    mu = np.empty((3, NB))
    raw = np.empty(NB)
    tmp = np.empty(NB)
    acc = np.empty(NB)
    near = np.empty(NB)
    Pb = np.empty((3, 3, NB))
    Pp = np.empty((3, 3, NB))
    Pu = np.empty((3, 3, NB))
    Lc = np.empty((3, 3, NB))
    dpred = np.empty(NB)
    dupd = np.empty(NB)
    okp = np.empty(NB, dtype=np.bool_)
    oku = np.empty(NB, dtype=np.bool_)
    okr = np.empty(NB, dtype=np.bool_)
    valid = np.empty(NB, dtype=np.bool_)
    H = np.empty((7, NB))
    Z = np.empty((7, NB))
    dz = np.empty((7, B, NB))
    S = np.empty((B, B, NB))
    Pxz = np.empty((3, B, NB))
    Ls = np.empty((B, B, NB))
    K = np.empty((3, B, NB))
    KS = np.empty((3, B, NB))
    for i0 in range(0, M, PB):
        pb = min(PB, M - i0)
        nb = pb * m
        # --- parents: Cholesky factors and sigma points across the block (chol3 and sigma,
        # the points of a parent that is not positive definite zero), then libm's cos and sin
        for p in range(pb):
            for a in range(3):
                mp[a, p] = mean[i0 + p, a]
                for b in range(3):
                    Cp[a, b, p] = cov[i0 + p, a, b]
        _chol_block(n_lam, Cp, Lp, pok, pb)
        _sigma_block(mp, Lp, par_pts, raw, pb)
        for s in range(7):
            for c in range(3):
                for p in range(pb):
                    par_pts[s, c, p] = par_pts[s, c, p] if pok[p] else 0.0
        for p in range(pb):
            i = i0 + p
            for s in range(7):
                par_c[s, p] = math.cos(par_pts[s, 2, p])
                par_s[s, p] = math.sin(par_pts[s, 2, p])
            row = 0 if shared else i
            for j in range(m):
                par_w[j, p] = omegas[row, j]
                par_ch[j, p] = cos_half[row, j]
                par_sh[j, p] = sin_half[row, j]
            run = i // parents_per_run
            for bb in range(B):
                for j in range(m):
                    bx[bb, j * pb + p] = beacons[run, bb, 0]
                    by[bb, j * pb + p] = beacons[run, bb, 1]
                    hb[bb, j * pb + p] = 1.0 if heard[run, bb] else 0.0
        # --- predict: Eq. 1 on every sigma point (cos/sin(phi + T w / 2) by the addition
        # formula), weighted mean with the circular heading mean, covariance plus Q
        for s in range(7):
            for j in range(m):
                o = j * pb
                for p in range(pb):
                    Y[s, 0, o + p] = par_pts[s, 0, p] + TV * (par_c[s, p] * par_ch[j, p] - par_s[s, p] * par_sh[j, p])
                    Y[s, 1, o + p] = par_pts[s, 1, p] + TV * (par_s[s, p] * par_ch[j, p] + par_c[s, p] * par_sh[j, p])
                    raw[o + p] = par_pts[s, 2, p] + T * par_w[j, p]
            _wrap_block(raw, Y[s, 2], nb)
        for t in range(nb):
            mu[0, t] = 0.0
            mu[1, t] = 0.0
            acc[t] = 0.0
        for s in range(7):
            ws = wm[s]
            for t in range(nb):
                mu[0, t] += Y[s, 0, t] * ws
                mu[1, t] += Y[s, 1, t] * ws
                raw[t] = Y[s, 2, t] - Y[0, 2, t]
            _wrap_block(raw, tmp, nb)
            for t in range(nb):
                acc[t] += tmp[t] * ws
        for t in range(nb):
            raw[t] = Y[0, 2, t] + acc[t]
        _wrap_block(raw, mu[2], nb)
        for s in range(7):
            for t in range(nb):
                D[s, 0, t] = Y[s, 0, t] - mu[0, t]
                D[s, 1, t] = Y[s, 1, t] - mu[1, t]
                raw[t] = Y[s, 2, t] - mu[2, t]
            _wrap_block(raw, D[s, 2], nb)
        _cov_block(wc, D, D, Pb, nb)
        for a in range(3):
            qa = qdiag[a]
            for t in range(nb):
                Pb[a, a, t] += qa
        _sym_det_block(Pb, Pp, dpred, nb)
        _chol_block(1.0, Pp, Lc, okp, nb)
        for t in range(nb):
            near[t] = math.inf
        for bb in range(B):
            for t in range(nb):
                dist = math.sqrt((bx[bb, t] - mu[0, t]) ** 2 + (by[bb, t] - mu[1, t]) ** 2)
                near[t] = dist if (hb[bb, t] != 0.0) & (dist < near[t]) else near[t]
        # --- covariance-only update, R at the predicted mean
        if need_update:
            for j in range(m):
                for p in range(pb):
                    valid[j * pb + p] = pok[p]
            if redraw:
                _chol_block(n_lam, Pp, Lc, okr, nb)
                for t in range(nb):
                    valid[t] = valid[t] & okr[t]
                _sigma_block(mu, Lc, X, raw, nb)
            else:
                for s in range(7):
                    for c in range(3):
                        for t in range(nb):
                            X[s, c, t] = Y[s, c, t]
            for s in range(7):
                for t in range(nb):
                    D[s, 0, t] = X[s, 0, t] - mu[0, t]
                    D[s, 1, t] = X[s, 1, t] - mu[1, t]
                    raw[t] = X[s, 2, t] - mu[2, t]
                _wrap_block(raw, D[s, 2], nb)
            for bb in range(B):
                _bearings_block(bx[bb], by[bb], X, H, redraw, exact, nb)
                for s in range(7):
                    for t in range(nb):
                        raw[t] = H[s, t] - X[s, 2, t]
                    _wrap_block(raw, Z[s], nb)
                for t in range(nb):
                    acc[t] = 0.0
                for s in range(7):
                    ws = wm[s]
                    for t in range(nb):
                        raw[t] = Z[s, t] - Z[0, t]
                    _wrap_block(raw, tmp, nb)
                    for t in range(nb):
                        acc[t] += tmp[t] * ws
                for t in range(nb):
                    raw[t] = Z[0, t] + acc[t]
                _wrap_block(raw, tmp, nb)  # zhat
                for s in range(7):
                    for t in range(nb):
                        raw[t] = Z[s, t] - tmp[t]
                    _wrap_block(raw, dz[s, bb], nb)
                    for t in range(nb):
                        dz[s, bb, t] = dz[s, bb, t] * hb[bb, t]
            _cov_block(wc, dz, dz, S, nb)
            for a in range(B):
                if range_linear:  # Eq. 7 linear in d (ModelParams.range_law)
                    for t in range(nb):
                        r_a = sigma2 * math.sqrt((bx[a, t] - mu[0, t]) ** 2 + (by[a, t] - mu[1, t]) ** 2) + sigma2_min
                        S[a, a, t] += r_a if hb[a, t] != 0.0 else 1.0
                else:
                    for t in range(nb):
                        r_a = sigma2 * ((bx[a, t] - mu[0, t]) ** 2 + (by[a, t] - mu[1, t]) ** 2) + sigma2_min
                        S[a, a, t] += r_a if hb[a, t] != 0.0 else 1.0
            _cov_block(wc, D, dz, Pxz, nb)
            # K = Pxz S^-1 through the Cholesky factor of S (S K^T = Pxz^T)
            for c in range(B):
                for t in range(nb):
                    acc[t] = S[c, c, t]
                for k in range(c):
                    for t in range(nb):
                        acc[t] -= Ls[c, k, t] * Ls[c, k, t]
                for t in range(nb):
                    valid[t] = valid[t] & (acc[t] > 0.0)
                    Ls[c, c, t] = math.sqrt(acc[t])
                for r in range(c + 1, B):
                    for t in range(nb):
                        acc[t] = S[r, c, t]
                    for k in range(c):
                        for t in range(nb):
                            acc[t] -= Ls[r, k, t] * Ls[c, k, t]
                    for t in range(nb):
                        Ls[r, c, t] = acc[t] / Ls[c, c, t]
            for a in range(3):
                for r in range(B):  # forward: Ls y = Pxz[a]
                    for t in range(nb):
                        acc[t] = Pxz[a, r, t]
                    for k in range(r):
                        for t in range(nb):
                            acc[t] -= Ls[r, k, t] * K[a, k, t]
                    for t in range(nb):
                        K[a, r, t] = acc[t] / Ls[r, r, t]
                for r in range(B - 1, -1, -1):  # backward: Ls^T x = y
                    for t in range(nb):
                        acc[t] = K[a, r, t]
                    for k in range(r + 1, B):
                        for t in range(nb):
                            acc[t] -= Ls[k, r, t] * K[a, k, t]
                    for t in range(nb):
                        K[a, r, t] = acc[t] / Ls[r, r, t]
            for a in range(3):
                for b in range(B):
                    for t in range(nb):
                        acc[t] = 0.0
                    for k in range(B):
                        for t in range(nb):
                            acc[t] += K[a, k, t] * S[k, b, t]
                    for t in range(nb):
                        KS[a, b, t] = acc[t]
            for a in range(3):
                for b in range(3):
                    for t in range(nb):
                        acc[t] = 0.0
                    for k in range(B):
                        for t in range(nb):
                            acc[t] += KS[a, k, t] * K[b, k, t]
                    for t in range(nb):
                        Pb[a, b, t] = Pp[a, b, t] - acc[t]
            _sym_det_block(Pb, Pu, dupd, nb)
            _chol_block(1.0, Pu, Lc, oku, nb)
        # --- write the block's children
        for p in range(pb):
            i = i0 + p
            if not pok[p]:
                m_pred[i] = nan
                clearance[i] = nan
                if store_cov:
                    p_pred[i] = nan
                    p_upd[i] = nan
                continue
            for j in range(m):
                t = j * pb + p
                for c in range(3):
                    m_pred[i, j, c] = mu[c, t]
                clearance[i, j] = near[t]
                det_pred[i, j] = dpred[t]
                pd_pred[i, j] = okp[t]
                if store_cov:
                    for a in range(3):
                        for b in range(3):
                            p_pred[i, j, a, b] = Pp[a, b, t]
                    p_upd[i, j] = nan
                if need_update and valid[t]:
                    det_upd[i, j] = dupd[t]
                    tr_upd[i, j] = Pu[0, 0, t] + Pu[1, 1, t] + Pu[2, 2, t]
                    pd_upd[i, j] = oku[t]
                    if store_cov:
                        for a in range(3):
                            for b in range(3):
                                p_upd[i, j, a, b] = Pu[a, b, t]
    return m_pred, p_pred, p_upd, clearance, det_pred, det_upd, tr_upd, pd_pred, pd_upd
