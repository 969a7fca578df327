"""Compiled (numba) parts of the Gaussian-sum UKF (:mod:`aoa_ipp.estimators.gsukf`).

:func:`moment_match` is the summary's (and the re-split's) moment matching of a bank, and
:func:`mixture_innovation` the mixture's predictive innovation, its NIS and the
components' log-likelihoods: each the numpy path's arithmetic in numpy's own order of every
sum (over a leading axis one term after the other, over the last axis pairwise, as
:func:`_pairwise`), so the same bits. ``mixture_innovation`` is used for two to seven
beacons only: with one, numpy sums its slots pairwise as well.

:func:`merge_candidates` is the merge's pre-filter: which runs have a pair of live
components close enough that the exact, greedy merge loop must look at them. It decides
nothing itself, so its rounding moves no number as long as it never leaves out a run the
loop would merge: it keeps a run when a pair's squared Mahalanobis distance is below
``threshold * (1 + MARGIN)``, far above the rounding of a 3x3 Cholesky solve against the
loop's LU solve, and whenever a live covariance does not factor.
"""
from __future__ import annotations

import numpy as np

from .._numba import HAVE_NUMBA, njit, njit_vector
from ..kernels import chol3, wrap

__all__ = ["HAVE_NUMBA", "MARGIN", "PAIRWISE_BLOCK", "merge_candidates", "mixture_innovation",
           "moment_match"]

#: the pre-filter's relative margin on the merge threshold
MARGIN = 1e-6


@njit
def merge_candidates(means, covs, alive, threshold, heading_is_angle):
    """means (N, C, 3), covs (N, C, 3, 3), alive (N, C) bool -> (N,) bool: some live ``b``
    lies within ``threshold * (1 + MARGIN)`` of a live ``a != b`` in the squared Mahalanobis
    distance under ``covs[a]`` (the heading residual wrapped with ``heading_is_angle``)."""
    N, C = alive.shape
    out = np.zeros(N, dtype=np.bool_)
    L = np.empty((3, 3))
    limit = threshold * (1.0 + MARGIN)
    for n in range(N):
        for a in range(C):
            if out[n]:
                break
            if not alive[n, a]:
                continue
            if not chol3(1.0, covs[n, a], L):
                out[n] = True
                break
            for b in range(C):
                if b == a or not alive[n, b]:
                    continue
                d0 = means[n, b, 0] - means[n, a, 0]
                d1 = means[n, b, 1] - means[n, a, 1]
                d2 = means[n, b, 2] - means[n, a, 2]
                if heading_is_angle:
                    d2 = wrap(d2)
                y0 = d0 / L[0, 0]
                y1 = (d1 - L[1, 0] * y0) / L[1, 1]
                y2 = (d2 - L[2, 0] * y0 - L[2, 1] * y1) / L[2, 2]
                q = y0 * y0 + y1 * y1 + y2 * y2
                if not q >= limit:  # NaN keeps the run too
                    out[n] = True
                    break
    return out


@njit_vector
def mixture_innovation(w_pred, active, nu, S, nis_c, logdet_c, heard):
    """The mixture's predictive innovation and each component's log-likelihood, the
    arithmetic of :meth:`GaussianSumUKF._update_bank <aoa_ipp.estimators.gsukf.GaussianSumUKF>`
    and :func:`aoa_ipp.ukf.innovation_statistics` in the same order (numpy sums over the
    slots one after the other; Python's ``sum`` starts from 0), so the same bits.

    w_pred (N, C) the predicted weights (0 where not ``active``), nu (N, C, B), S (N, C, B, B),
    nis_c and logdet_c (N, C) the components' own, heard (N, B) -> (mixture NIS (N,), NaN
    where no beacon is heard or its S does not factor; dof (N,); log_lik (N, C))."""
    N, C, B = nu.shape
    nis = np.empty(N)
    dof = np.zeros(N, dtype=np.int64)
    log_lik = np.empty((N, C))
    nu_m = np.empty(B)
    dnu = np.empty(B)
    S_m = np.empty((B, B))
    L = np.empty((B, B))
    inv = np.empty(B)
    y = np.empty(B)
    for n in range(N):
        for b in range(B):
            acc = w_pred[n, 0] * nu[n, 0, b] if active[n, 0] else 0.0
            for c in range(1, C):
                acc += w_pred[n, c] * nu[n, c, b] if active[n, c] else 0.0
            nu_m[b] = acc
        for c in range(C):
            for b in range(B):
                dnu[b] = nu[n, c, b] - nu_m[b]
            for i in range(B):
                for j in range(B):
                    term = (w_pred[n, c] * (S[n, c, i, j] + dnu[i] * dnu[j])
                            if active[n, c] else 0.0)
                    S_m[i, j] = term if c == 0 else S_m[i, j] + term
        k = 0
        for b in range(B):
            k += heard[n, b]
        dof[n] = k
        # aoa_ipp.ukf._cholesky_unrolled and the forward substitution of innovation_statistics
        for j in range(B):
            d = S_m[j, j]
            if j:
                s = 0.0
                for q in range(j):
                    s = s + L[j, q] * L[j, q]
                d = d - s
            inv[j] = 1.0 / np.sqrt(d if d > 0 else np.nan)
            for i in range(j + 1, B):
                off = S_m[i, j]
                if j:
                    s = 0.0
                    for q in range(j):
                        s = s + L[i, q] * L[j, q]
                    off = off - s
                L[i, j] = off * inv[j]
            L[j, j] = 1.0 / inv[j]
        total = 0.0
        for i in range(B):
            acc = nu_m[i]
            for q in range(i):
                acc = acc - L[i, q] * y[q]
            y[i] = acc * inv[i]
            total = total + y[i] * y[i]
        nis[n] = total if k > 0 else np.nan
        for c in range(C):
            log_lik[n, c] = -0.5 * ((nis_c[n, c] if k > 0 else 0.0) + logdet_c[n, c])
    return nis, dof, log_lik


#: numpy's pairwise summation handles at most this many terms in one block
PAIRWISE_BLOCK = 128


@njit
def _pairwise(a, start, n):
    """numpy's ``pairwise_sum`` of ``a[start:start + n]`` (a 1-D float array), for n <= 128:
    sequential from 0 below 8 terms, else eight interleaved partial sums combined as a tree,
    then the rest one by one."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[start + i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[start + i]
        r1 += a[start + i + 1]
        r2 += a[start + i + 2]
        r3 += a[start + i + 3]
        r4 += a[start + i + 4]
        r5 += a[start + i + 5]
        r6 += a[start + i + 6]
        r7 += a[start + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@njit
def _reduce_last(a):
    """``a.sum()`` of a contiguous 1-D float array of at most 128 terms as numpy's add.reduce
    takes it: its identity 0 plus the pairwise sum of every term."""
    return 0.0 + _pairwise(a, 0, a.shape[0])


@njit
def moment_match(means, covs, weights, reference, heading_is_angle):
    """:func:`aoa_ipp.estimators.gsukf.moment_match` of (N, C, 3), (N, C, 3, 3), (N, C) with
    reference (N, 3), C <= 128, in numpy's order of every sum (over the slots one after the
    other where numpy reduces a leading axis, pairwise where it reduces the last), so the
    same bits."""
    N, C = weights.shape
    mean = np.empty((N, 3))
    cov = np.empty((N, 3, 3))
    w = np.empty(C)
    x = np.empty(C)
    m_safe = np.empty((C, 3))
    for n in range(N):
        for c in range(C):
            w[c] = weights[n, c] if weights[n, c] > 0 else 0.0
        total = _reduce_last(w)
        for c in range(C):
            w[c] = w[c] / total
            for k in range(3):
                m_safe[c, k] = means[n, c, k] if weights[n, c] > 0 else reference[n, k]
        for k in range(2):
            acc = w[0] * m_safe[0, k]
            for c in range(1, C):
                acc += w[c] * m_safe[c, k]
            mean[n, k] = acc
        if heading_is_angle:
            ref = reference[n, 2]
            for c in range(C):
                x[c] = wrap(m_safe[c, 2] - ref) * w[c]
            mean[n, 2] = wrap(ref + _reduce_last(x))
        else:
            for c in range(C):
                x[c] = w[c] * m_safe[c, 2]
            mean[n, 2] = _reduce_last(x)
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for c in range(C):
                    di = m_safe[c, i] - mean[n, i]
                    dj = m_safe[c, j] - mean[n, j]
                    if heading_is_angle:
                        if i == 2:
                            di = wrap(di)
                        if j == 2:
                            dj = wrap(dj)
                    P = covs[n, c, i, j] if weights[n, c] > 0 else 0.0
                    term = w[c] * (P + di * dj)
                    acc = term if c == 0 else acc + term
                cov[n, i, j] = acc
        for i in range(3):
            for j in range(i + 1, 3):
                a = 0.5 * (cov[n, i, j] + cov[n, j, i])
                b = 0.5 * (cov[n, j, i] + cov[n, i, j])
                cov[n, i, j], cov[n, j, i] = a, b
            cov[n, i, i] = 0.5 * (cov[n, i, i] + cov[n, i, i])
    return mean, cov
