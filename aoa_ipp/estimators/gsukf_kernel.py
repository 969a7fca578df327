"""Compiled (numba) parts of the Gaussian-sum UKF (:mod:`aoa_ipp.estimators.gsukf`).

:func:`mixture_innovation` is the mixture's predictive innovation, its NIS and the
components' log-likelihoods, the numpy path's arithmetic in its order (the same bits for two
to seven beacons; with one, numpy sums over the slots pairwise).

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

__all__ = ["HAVE_NUMBA", "MARGIN", "merge_candidates", "mixture_innovation"]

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
