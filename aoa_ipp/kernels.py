"""The compiled primitives every compiled kernel of the project shares (numba).

One place for the scalar building blocks of the UKF arithmetic in compiled code: the
wrap of docs/MODEL.md §Angles, the closed-form 3x3 Cholesky factorization (with its
positive-definiteness test), the sigma points of docs/MODEL.md §Sigma points, the
symmetrization and the 3x3 determinant. The planners' look-ahead engine
(:mod:`aoa_ipp.planners.lsla_kernel`), the tree search's dominance pruning and the particle
filter's kernels import them from here; each is the same arithmetic as its numpy
counterpart in :mod:`aoa_ipp.angles`, :mod:`aoa_ipp.ukf` and :mod:`aoa_ipp.objectives`.
"""
from __future__ import annotations

import math

import numpy as np

from ._numba import HAVE_NUMBA, njit

TWO_PI = 2.0 * math.pi


@njit
def wrap(a):
    """aoa_ipp.angles.wrap of one float (docs/MODEL.md §Angles); the common case (already
    wrapped) costs one compare."""
    if -math.pi <= a < math.pi:
        return a
    if not -TWO_PI < a < TWO_PI:
        a = np.fmod(a, TWO_PI)
    if a >= math.pi:
        return a - TWO_PI
    if a < -math.pi:
        return a + TWO_PI
    return a


@njit
def wrap_near(a):
    """:func:`wrap` for an ``a`` in (-2 pi, 2 pi), without a branch (two selects), so
    that loops of it vectorize; for such ``a`` it equals :func:`wrap` bit for bit. Callers
    test :func:`wrap_near_ok` and fall back to :func:`wrap` where it is false."""
    r = a - TWO_PI if a >= math.pi else a
    return r + TWO_PI if a < -math.pi else r


@njit
def wrap_near_ok(a):
    """Whether ``a`` lies in (-2 pi, 2 pi), where :func:`wrap_near` equals :func:`wrap`
    (false for NaN, whose payload only :func:`wrap` itself is sure to keep)."""
    return (-TWO_PI < a) & (a < TWO_PI)


@njit
def same(a, b):
    """a and b are the same float (zeros of the same sign; NaN is never the same)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@njit
def chol3(s, A, L):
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


@njit
def sigma(mean, L, pts):
    """The 7 sigma points (filterpy's order) of a mean and the Cholesky factor L of
    (n + lambda) P into pts (7, 3), headings wrapped."""
    for c in range(3):
        pts[0, c] = mean[c]
    for k in range(3):
        for c in range(3):
            pts[1 + k, c] = mean[c] + L[c, k]
            pts[4 + k, c] = mean[c] - L[c, k]
    for i in range(7):
        pts[i, 2] = wrap(pts[i, 2])


@njit
def symmetrize_into(A, out):
    """out = (A + A^T) / 2 for 3x3 A (the symmetrization of aoa_ipp.ukf.symmetrize)."""
    for a in range(3):
        for b in range(a, 3):
            v = 0.5 * (A[a, b] + A[b, a])
            out[a, b] = v
            out[b, a] = v


@njit
def det3(A):
    """Determinant of a 3x3 matrix by cofactors along the first row."""
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


__all__ = ["HAVE_NUMBA", "TWO_PI", "chol3", "det3", "same", "sigma", "symmetrize_into",
           "wrap", "wrap_near", "wrap_near_ok"]
