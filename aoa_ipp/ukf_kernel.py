"""The compiled UKF step: :func:`aoa_ipp.ukf.predict` and
:func:`aoa_ipp.ukf.update_with_innovation` for the model of :class:`aoa_ipp.model.ModelParams`,
in a few compiled calls instead of a hundred small numpy ones, and the same bits.

The arithmetic is the numpy path's, operation for operation (docs/MODEL.md §Estimator):

- every sum runs in the order numpy's reductions take for these short axes (sequentially
  from 0.0 over the 7 sigma points and over fewer than 8 beacons; numpy sums 8 or more
  terms pairwise, so the compiled step is used only for ``B < 8``);
- the transcendentals (``cos`` and ``sin`` of the sigma points' arcs, the bearings'
  ``atan2``, the ``log`` of the innovation covariance's determinant) are numpy's own ufuncs,
  called on the same values between the compiled stages, because numpy's SIMD ``arctan2``
  and ``log`` are not libm's;
- ``K S K^T`` is numpy's ``matmul``, which calls OpenBLAS's ``dgemm``: for the small
  matrices here it accumulates each entry in the order of the inner index with fused
  multiply-adds, which the compiled step does with ``llvm.fma``. That is a property of the
  BLAS and the CPU, not of numpy, so :func:`blas_matches` checks it on this machine for each
  ``B`` (on random stacked matrices of the filter's layouts) before the compiled step is
  used; where it fails the numpy path runs.

:func:`available` says whether a call can take the compiled step; :mod:`aoa_ipp.ukf`
dispatches to it and keeps its numpy path as the oracle (``compiled=False``), which
tests/test_ukf_kernel.py compares bit for bit, NaN patterns of failed runs included.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from ._numba import HAVE_NUMBA, kernel_array, njit_vector
from .kernels import wrap

#: The most beacons of a compiled step: numpy sums 8 or more terms pairwise, the compiled
#: step sequentially.
MAX_BEACONS = 7

if HAVE_NUMBA:
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _fma(typingctx, a, b, c):
        """``a * b + c`` rounded once (``llvm.fma.f64``)."""
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            d = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
            return builder.call(fn, args)

        return sig, codegen
else:  # pragma: no cover - without numba the numpy path runs
    def _fma(a, b, c):
        raise RuntimeError("the compiled UKF step needs numba")


@njit_vector
def _chol_nan(s, A, e, L):
    """aoa_ipp.ukf.cholesky3 of ``s * A[e]`` into L (3, 3): NaN where an entry's radicand is
    not positive, exactly as numpy's elementwise form; returns its ``ok``."""
    a00, a10, a11 = s * A[e, 0, 0], s * A[e, 1, 0], s * A[e, 1, 1]
    a20, a21, a22 = s * A[e, 2, 0], s * A[e, 2, 1], s * A[e, 2, 2]
    l00 = math.sqrt(a00) if a00 > 0 else math.nan
    l10 = a10 / l00
    l20 = a20 / l00
    r11 = a11 - l10 * l10
    l11 = math.sqrt(r11) if r11 > 0 else math.nan
    l21 = (a21 - l20 * l10) / l11
    r22 = a22 - l20 * l20 - l21 * l21
    l22 = math.sqrt(r22) if r22 > 0 else math.nan
    L[0, 0], L[1, 0], L[2, 0] = l00, l10, l20
    L[0, 1], L[1, 1], L[2, 1] = 0.0, l11, l21
    L[0, 2], L[1, 2], L[2, 2] = 0.0, 0.0, l22
    return (math.isfinite(l00) and math.isfinite(l11) and math.isfinite(l22)
            and math.isfinite(l10) and math.isfinite(l20) and math.isfinite(l21))


@njit_vector
def _sigma_into(mean, cov, e, s, L, pts):
    """aoa_ipp.ukf.sigma_points of element e into pts[e] (7, 3); returns the factor's ok."""
    ok = _chol_nan(s, cov, e, L)
    for c in range(3):
        pts[e, 0, c] = mean[e, c]
    for k in range(3):
        for c in range(3):
            pts[e, 1 + k, c] = mean[e, c] + L[c, k]
            pts[e, 4 + k, c] = mean[e, c] - L[c, k]
    for i in range(7):
        pts[e, i, 2] = wrap(pts[e, i, 2])
    return ok


@njit_vector
def _predict_points(mean, cov, omega, s, half_T):
    """Stage 1 of predict: sigma points (n, 7, 3), their arcs ``phi + (T / 2) omega``
    (n, 7) and the factors' ok (n,)."""
    n = mean.shape[0]
    pts = np.empty((n, 7, 3))
    arc = np.empty((n, 7))
    ok = np.empty(n, dtype=np.bool_)
    L = np.empty((3, 3))
    for e in range(n):
        ok[e] = _sigma_into(mean, cov, e, s, L, pts)
        step = half_T * omega[e]
        for i in range(7):
            arc[e, i] = pts[e, i, 2] + step
    return pts, arc, ok


@njit_vector
def _weighted_outer(a, b, wc, out):
    """out (p, q) = sum_i wc_i a_i b_i^T over the 7 rows, summed as numpy sums them."""
    for p in range(a.shape[1]):
        for q in range(b.shape[1]):
            acc = 0.0
            for i in range(7):
                acc += wc[i] * a[i, p] * b[i, q]
            out[p, q] = acc


@njit_vector
def _predict_rest(pts, cos_arc, sin_arc, omega, TV, T, Q, wm, wc):
    """Stage 2 of predict: the propagated points (Eq. 1), their mean, and the predicted
    covariance ``sym(sum Wc d d^T + Q)``."""
    n = pts.shape[0]
    prop = np.empty((n, 7, 3))
    mean = np.empty((n, 3))
    cov = np.empty((n, 3, 3))
    d = np.empty((7, 3))
    P = np.empty((3, 3))
    for e in range(n):
        turn = T * omega[e]
        for i in range(7):
            prop[e, i, 0] = pts[e, i, 0] + TV * cos_arc[e, i]
            prop[e, i, 1] = pts[e, i, 1] + TV * sin_arc[e, i]
            prop[e, i, 2] = wrap(pts[e, i, 2] + turn)
        for c in range(2):
            acc = 0.0
            for i in range(7):
                acc += prop[e, i, c] * wm[i]
            mean[e, c] = acc
        ref = prop[e, 0, 2]
        acc = 0.0
        for i in range(7):
            acc += wrap(prop[e, i, 2] - ref) * wm[i]
        mean[e, 2] = wrap(ref + acc)
        for i in range(7):
            for c in range(3):
                d[i, c] = prop[e, i, c] - mean[e, c]
            d[i, 2] = wrap(d[i, 2])
        _weighted_outer(d, d, wc, P)
        for a in range(3):
            for b in range(3):
                P[a, b] = P[a, b] + Q[a, b]
        for a in range(3):
            for b in range(3):
                cov[e, a, b] = 0.5 * (P[a, b] + P[b, a])
    return mean, cov, prop


@njit_vector
def _update_points(mean, cov, prop, redraw, s, beacons):
    """Stage 1 of the update: the update's sigma points (redrawn from the prediction, or
    the propagated ones), their factors' ok, and the offsets to the beacons for atan2."""
    n, B = beacons.shape[0], beacons.shape[1]
    ok = np.ones(n, dtype=np.bool_)
    if redraw:
        pts = np.empty((n, 7, 3))
        L = np.empty((3, 3))
        for e in range(n):
            ok[e] = _sigma_into(mean, cov, e, s, L, pts)
    else:
        pts = prop
    dy = np.empty((n, 7, B))
    dx = np.empty((n, 7, B))
    for e in range(n):
        for i in range(7):
            for b in range(B):
                dx[e, i, b] = beacons[e, b, 0] - pts[e, i, 0]
                dy[e, i, b] = beacons[e, b, 1] - pts[e, i, 1]
    return pts, ok, dy, dx


@njit_vector
def _cholesky_unrolled(S, L, inv):
    """aoa_ipp.ukf._cholesky_unrolled of one (B, B) matrix: L's lower entries and the
    reciprocals of its diagonal, NaN where not positive definite."""
    B = S.shape[0]
    for j in range(B):
        if j:
            acc = 0.0
            for k in range(j):
                acc += L[j, k] * L[j, k]
            d = S[j, j] - acc
        else:
            d = S[j, j]
        inv[j] = 1.0 / math.sqrt(d if d > 0 else math.nan)
        for i in range(j + 1, B):
            if j:
                acc = 0.0
                for k in range(j):
                    acc += L[i, k] * L[j, k]
                off = S[i, j] - acc
            else:
                off = S[i, j]
            L[i, j] = off * inv[j]
        L[j, j] = 1.0 / inv[j]


@njit_vector
def _update_rest(mean, cov, pts, atan, z, heard, beacons, wm, wc, sigma2, sigma2_min):
    """Stage 2 of the update, from the atan2 of the offsets: aoa_ipp.ukf.update_with_innovation
    (mean, covariance, innovation, S), aoa_ipp.ukf.innovation_statistics' NIS and dof, and
    the reciprocal diagonal of S's Cholesky factor (for its log determinant)."""
    n, B = heard.shape[0], heard.shape[1]
    m_out = np.empty((n, 3))
    P_out = np.empty((n, 3, 3))
    nu_out = np.empty((n, B))
    S_out = np.empty((n, B, B))
    nis = np.empty(n)
    dof = np.empty(n, dtype=np.int64)
    inv_out = np.empty((n, B))
    Z = np.empty((7, B))
    dz = np.empty((7, B))
    dx = np.empty((7, 3))
    zhat = np.empty(B)
    S = np.empty((B, B))
    Pxz = np.empty((3, B))
    L = np.zeros((B, B))
    inv = np.empty(B)
    y = np.empty((B, 3))
    X = np.empty((B, 3))
    KS = np.empty((3, B))
    D = np.empty((3, 3))
    v = np.empty(B)
    for e in range(n):
        for i in range(7):
            for b in range(B):
                Z[i, b] = wrap(atan[e, i, b] - pts[e, i, 2])
        for b in range(B):
            ref = Z[0, b]
            acc = 0.0
            for i in range(7):
                acc += wrap(Z[i, b] - ref) * wm[i]
            zhat[b] = wrap(ref + acc)
        for i in range(7):
            for b in range(B):
                dz[i, b] = wrap(Z[i, b] - zhat[b]) * (1.0 if heard[e, b] else 0.0)
            for c in range(3):
                dx[i, c] = pts[e, i, c] - mean[e, c]
            dx[i, 2] = wrap(dx[i, 2])
        _weighted_outer(dz, dz, wc, S)
        for b in range(B):
            ox = beacons[e, b, 0] - mean[e, 0]
            oy = beacons[e, b, 1] - mean[e, 1]
            r = sigma2 * (ox * ox + oy * oy) + sigma2_min
            S[b, b] = S[b, b] + (r if heard[e, b] else 1.0)
        _weighted_outer(dx, dz, wc, Pxz)
        # K = Pxz S^-1 through S X = Pxz^T, X = K^T (aoa_ipp.ukf._solve)
        _cholesky_unrolled(S, L, inv)
        for i in range(B):
            for p in range(3):
                acc = Pxz[p, i]
                for k in range(i):
                    acc = acc - L[i, k] * y[k, p]
                y[i, p] = acc * inv[i]
        for i in range(B - 1, -1, -1):
            for p in range(3):
                acc = y[i, p]
                for k in range(i + 1, B):
                    acc = acc - L[k, i] * X[k, p]
                X[i, p] = acc * inv[i]
        count = 0
        for b in range(B):
            if heard[e, b]:
                nu_out[e, b] = wrap(z[e, b] - zhat[b])
                count += 1
            else:
                nu_out[e, b] = 0.0
        for p in range(3):
            acc = 0.0
            for b in range(B):
                acc += X[b, p] * nu_out[e, b]
            m_out[e, p] = mean[e, p] + acc
        m_out[e, 2] = wrap(m_out[e, 2])
        # K S K^T as numpy's matmul computes it (module docstring)
        for p in range(3):
            for j in range(B):
                acc = 0.0
                for k in range(B):
                    acc = _fma(X[k, p], S[k, j], acc)
                KS[p, j] = acc
        for p in range(3):
            for q in range(3):
                acc = 0.0
                for k in range(B):
                    acc = _fma(KS[p, k], X[k, q], acc)
                D[p, q] = cov[e, p, q] - acc
        for p in range(3):
            for q in range(3):
                P_out[e, p, q] = 0.5 * (D[p, q] + D[q, p])
        for a in range(B):
            for b in range(B):
                S_out[e, a, b] = S[a, b]
        # NIS (aoa_ipp.ukf.innovation_statistics; its factor of S is the same as above)
        for i in range(B):
            acc = nu_out[e, i]
            for k in range(i):
                acc = acc - L[i, k] * v[k]
            v[i] = acc * inv[i]
        acc = 0.0
        for i in range(B):
            acc += v[i] * v[i]
        nis[e] = acc if count > 0 else math.nan
        dof[e] = count
        for i in range(B):
            inv_out[e, i] = inv[i]
    return m_out, P_out, nu_out, S_out, nis, dof, inv_out


@njit_vector
def _summary_ok(mean, cov):
    """aoa_ipp.estimators.base.summary_ok: finite mean and a positive definite covariance."""
    n = mean.shape[0]
    ok = np.empty(n, dtype=np.bool_)
    L = np.empty((3, 3))
    for e in range(n):
        ok[e] = (_chol_nan(1.0, cov, e, L) and math.isfinite(mean[e, 0])
                 and math.isfinite(mean[e, 1]) and math.isfinite(mean[e, 2]))
    return ok


@njit_vector
def _product(a, b):
    """The stacked product a (n, p, q) @ b (n, q, r) with fused multiply-adds in the order
    of q, as the compiled step forms K S K^T."""
    n, p, q = a.shape
    r = b.shape[2]
    out = np.empty((n, p, r))
    for e in range(n):
        for i in range(p):
            for j in range(r):
                acc = 0.0
                for k in range(q):
                    acc = _fma(a[e, i, k], b[e, k, j], acc)
                out[e, i, j] = acc
    return out


@functools.lru_cache(maxsize=None)
def blas_matches(B: int) -> bool:
    """Whether numpy's ``K @ S @ K^T`` equals the compiled step's product bit for bit on
    this machine, for ``B`` beacons: 2,000 random stacked matrices in the update's layouts
    (K a transposed view of the solve's result, as in :func:`aoa_ipp.ukf.update_with_innovation`)."""
    if not HAVE_NUMBA:
        return False
    rng = np.random.default_rng(B)
    Kt = rng.standard_normal((2000, B, 3)) * rng.uniform(1e-6, 1e2, (2000, 1, 1))
    A = rng.standard_normal((2000, B, B))
    S = A @ np.swapaxes(A, -1, -2) + np.eye(B)
    K = np.swapaxes(Kt, -1, -2)
    want = K @ S @ Kt
    got = _product(_product(kernel_array(K), S), Kt)
    return bool(np.array_equal(got, want))


def available(model, B: int) -> bool:
    """Whether the compiled step computes what the numpy path computes for ``model`` with
    ``B`` beacons: numba is there, the model is :class:`~aoa_ipp.model.ModelParams` itself
    with Eq. 7 quadratic in the distance (Eq. 1, Eq. 6 and Eq. 7 as the kernels read them,
    angles wrapped), ``0 < B <= MAX_BEACONS`` and :func:`blas_matches`."""
    from .model import ModelParams

    return (HAVE_NUMBA and type(model) is ModelParams and model.range_law == "quadratic"
            and 0 < B <= MAX_BEACONS and blas_matches(int(B)))


def _flat(a, lead, tail):
    """``a`` broadcast to ``lead + tail``, C-contiguous float, with the leading axes as one."""
    a = np.asarray(a, dtype=float)
    if a.shape != lead + tail:
        a = np.broadcast_to(a, lead + tail)
    return kernel_array(a).reshape((-1,) + tail)


def predict(mean, cov, omega, model, ukf):
    """:func:`aoa_ipp.ukf.predict` (without its check): (mean, cov, points, ok), shapes as
    there, ``ok`` the sigma points' factors (the leading shape)."""
    omega = np.asarray(omega, dtype=float)
    lead = np.broadcast_shapes(np.shape(mean)[:-1], np.shape(cov)[:-2], omega.shape)
    m, P = _flat(mean, lead, (3,)), _flat(cov, lead, (3, 3))
    w = _flat(omega, lead, ())
    wm, wc = ukf.weights
    pts, arc, ok = _predict_points(m, P, w, 3 + ukf.lam, 0.5 * model.T)
    m, P, prop = _predict_rest(pts, np.cos(arc), np.sin(arc), w, model.T * model.V, model.T,
                               model.Q, wm, wc)
    return (m.reshape(lead + (3,)), P.reshape(lead + (3, 3)), prop.reshape(lead + (7, 3)),
            ok.reshape(lead))


def update(mean, cov, z, heard, beacons, model, ukf, points=None):
    """:func:`aoa_ipp.ukf.update_with_innovation` (without its check) and
    :func:`aoa_ipp.ukf.innovation_statistics` of it: (mean, cov, innovation, S, nis, logdet,
    dof, points_ok), shapes as there; ``points_ok`` is the redrawn sigma points' factors (all
    True without redraw)."""
    beacons = np.asarray(beacons, dtype=float)
    heard = np.asarray(heard, dtype=bool)
    B = beacons.shape[-2]
    lead = np.broadcast_shapes(np.shape(mean)[:-1], np.shape(cov)[:-2], np.shape(z)[:-1],
                               heard.shape[:-1], beacons.shape[:-2])
    m, P = _flat(mean, lead, (3,)), _flat(cov, lead, (3, 3))
    zf = _flat(z, lead, (B,))
    hf = heard if heard.shape == lead + (B,) else np.broadcast_to(heard, lead + (B,))
    hf = kernel_array(hf).reshape(-1, B)
    bf = _flat(beacons, lead, (B, 2))
    prop = (np.empty((m.shape[0], 7, 3)) if ukf.redraw
            else _flat(points, lead, (7, 3)))
    wm, wc = ukf.weights
    pts, ok, dy, dx = _update_points(m, P, prop, ukf.redraw, 3 + ukf.lam, bf)
    m, P, nu, S, nis, dof, inv = _update_rest(m, P, pts, np.arctan2(dy, dx), zf, hf, bf, wm,
                                              wc, model.sigma2, model.sigma2_min)
    with np.errstate(divide="ignore", invalid="ignore"):
        # numpy's log, not libm's (they differ in the last bit), summed as there
        logdet = -2.0 * sum(np.log(inv[:, i]) for i in range(B))
    return (m.reshape(lead + (3,)), P.reshape(lead + (3, 3)), nu.reshape(lead + (B,)),
            S.reshape(lead + (B, B)), nis.reshape(lead), logdet.reshape(lead),
            dof.reshape(lead), ok.reshape(lead))


def summary_ok(mean, cov):
    """:func:`aoa_ipp.estimators.base.summary_ok` of (N, 3), (N, 3, 3)."""
    return _summary_ok(kernel_array(mean, dtype=float),
                       kernel_array(cov, dtype=float))
