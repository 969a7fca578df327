"""Compiled (numba) parts of the Gaussian-sum UKF (:mod:`aoa_ipp.estimators.gsukf`).

:func:`merge_candidates` is the merge's pre-filter: which runs have a pair of live
components close enough that the exact, greedy merge loop must look at them. It decides
nothing itself, so its rounding moves no number as long as it never leaves out a run the
loop would merge: it keeps a run when a pair's squared Mahalanobis distance is below
``threshold * (1 + MARGIN)``, far above the rounding of a 3x3 Cholesky solve against the
loop's LU solve, and whenever a live covariance does not factor.
"""
from __future__ import annotations

import numpy as np

from .._numba import HAVE_NUMBA, njit
from ..kernels import chol3, wrap

__all__ = ["HAVE_NUMBA", "MARGIN", "merge_candidates"]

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
