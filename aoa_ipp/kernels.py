"""The compiled primitives every compiled kernel of the project shares (numba).

One place for the scalar building blocks of the UKF arithmetic in compiled code: the
wrap of docs/MODEL.md §Angles, the closed-form 3x3 Cholesky factorization (with its
positive-definiteness test), the sigma points of docs/MODEL.md §Sigma points, the
symmetrization, the 3x3 determinant, and the look-ahead's polynomial ``atan2``
(:func:`atan2_poly`, docs/MODEL.md §Look-ahead arithmetic). The planners' look-ahead engine
(:mod:`aoa_ipp.planners.lsla_kernel`), the tree search's dominance pruning and the particle
filter's kernels import them from here; each is the same arithmetic as its numpy
counterpart in :mod:`aoa_ipp.angles`, :mod:`aoa_ipp.ukf` and :mod:`aoa_ipp.objectives`.
"""
from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np

from ._numba import HAVE_NUMBA, njit, njit_inline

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
    """a and b are the same float (zeros of the same sign; NaN is never the same); without a
    branch, so that loops of it vectorize."""
    return (a == b) & ((a != 0.0) | (math.copysign(1.0, a) == math.copysign(1.0, b)))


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


# --------------------------------------------------------------------------------------
# The look-ahead's atan2 (docs/MODEL.md §Look-ahead arithmetic). With a = min(|x|, |y|) /
# max(|x|, |y|) in [0, 1], atan(a) is taken as t + t s P(s), s = t^2, either with t = a
# (a <= tan(pi/8)) or as pi/4 + atan(t) with t = (min - max) / (min + max) (a > tan(pi/8));
# so |t| <= tan(pi/8) always, and P is the degree-10 polynomial that interpolates
# (atan(sqrt s) - sqrt s) / s^(3/2) at the 11 Chebyshev nodes of [0, tan(pi/8)^2]
# (:func:`atan_coefficients` derives it). The octant's offset k pi/4 is added as a
# two-double constant. Plain IEEE arithmetic without fused multiply-adds, so every machine
# gets the same bits; within 2 ulp of the exact atan2 (tests/test_fast_atan2.py).

#: P's coefficients, constant term first (:func:`atan_coefficients` re-derives them)
ATAN_COEFFICIENTS = (
    -0.3333333333333333, 0.1999999999999552, -0.14285714284666542, 0.11111111015256361,
    -0.09090904578123903, 0.07692183190826087, -0.06664511447381948, 0.0585814891280221,
    -0.0508544973794026, 0.03923165829558719, -0.01917688711906226)
#: k pi / 4 for k = 0..4 as a sum hi + lo of two doubles (hi the double nearest)
QUARTER_PI_HI = (0.0, 0.7853981633974483, 1.5707963267948966, 2.356194490192345, 3.141592653589793)
QUARTER_PI_LO = (0.0, 3.061616997868383e-17, 6.123233995736766e-17, 9.184850993605148e-17,
                 1.2246467991473532e-16)
#: tan(pi / 8) = sqrt(2) - 1, where the reduction switches
TAN_PI_8 = 0.41421356237309503

_PI_DIGITS = "3.14159265358979323846264338327950288419716939937510582097494459230781640628620899"


def atan_coefficients(degree: int = 10, digits: int = 60):
    """The coefficients of :data:`ATAN_COEFFICIENTS` (constant term first), re-derived in
    ``digits``-digit decimal arithmetic: the polynomial of ``degree`` interpolating
    f(s) = (atan(sqrt s) - sqrt s) / s^(3/2) = sum_k (-1)^k s^(k-1) / (2k + 1), k >= 1, at
    the Chebyshev nodes of [0, tan(pi/8)^2], each rounded to the nearest double. Also
    returns the hi/lo splits of k pi / 4 and tan(pi/8), as ``(coefficients, hi, lo, tan)``."""
    with localcontext() as ctx:
        ctx.prec = digits
        tiny = Decimal(10) ** -(digits - 5)
        pi = Decimal(_PI_DIGITS)

        def series(x, first, step):
            total, term, k = Decimal(0), first, 0
            while abs(term) > tiny:
                total += term
                k += 1
                term = step(term, k, x)
            return total

        def cos(x):
            return series(x, Decimal(1), lambda t, k, x: -t * x * x / ((2 * k - 1) * (2 * k)))

        def f(s):
            return series(s, Decimal(-1) / 3,
                          lambda t, k, s: -t * s * (2 * k + 1) / (2 * k + 3))

        tan8 = Decimal(2).sqrt() - 1
        smax = tan8 * tan8
        n = degree + 1
        nodes = [smax / 2 * (1 - cos(pi * (2 * i + 1) / (2 * n))) for i in range(n)]
        rows = []
        for x in nodes:
            powers = [Decimal(1)]
            for _ in range(degree):
                powers.append(powers[-1] * x)
            rows.append(powers + [f(x)])
        for c in range(n):  # Gauss-Jordan elimination with partial pivoting
            pivot = max(range(c, n), key=lambda r: abs(rows[r][c]))
            rows[c], rows[pivot] = rows[pivot], rows[c]
            for r in range(n):
                if r != c:
                    factor = rows[r][c] / rows[c][c]
                    rows[r] = [a - factor * b for a, b in zip(rows[r], rows[c])]
        coefficients = tuple(float(rows[i][n] / rows[i][i]) for i in range(n))
        hi = tuple(float(pi * k / 4) for k in range(5))
        lo = tuple(float(pi * k / 4 - Decimal(h)) for k, h in enumerate(hi))
        return coefficients, hi, lo, float(tan8)


_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10 = ATAN_COEFFICIENTS
#: k pi/4 is k times these, exactly, for k = 0..4 (tests/test_fast_atan2.py)
_H1, _L1 = QUARTER_PI_HI[1], QUARTER_PI_LO[1]


@njit_inline
def atan2_poly(y, x):
    """atan2(y, x) by the polynomial above, branch-free (selects only, the octant's offset
    by a product rather than a table) and inlined into its caller, so that loops of it
    vectorize. Equals libm's atan2 to within 2 ulp for finite (y, x) other than (0, 0);
    callers test :func:`atan2_poly_ok` and use ``math.atan2`` where it is false."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    small = ax if swap else ay
    large = ay if swap else ax
    big = small > TAN_PI_8 * large
    t = (small - large if big else small) / (small + large if big else large)  # one division
    s = t * t
    p = ((((((((((_C10 * s + _C9) * s + _C8) * s + _C7) * s + _C6) * s + _C5) * s + _C4) * s
              + _C3) * s + _C2) * s + _C1) * s + _C0)
    corr = t * (s * p)
    # the octant: atan2 = k pi/4 + sign * atan(t), k and sign from big, swap and x < 0
    k = 1.0 if big else 0.0
    k = 2.0 - k if swap else k
    k = 4.0 - k if x < 0.0 else k
    sign = -1.0 if swap != (x < 0.0) else 1.0
    off_hi = k * _H1  # QUARTER_PI_HI[k], exactly
    off_lo = k * _L1  # QUARTER_PI_LO[k], exactly
    r = (off_hi + sign * t) + (off_lo + sign * corr)
    return math.copysign(r, y)


@njit
def atan2_poly_ok(y, x):
    """Whether :func:`atan2_poly` applies to (y, x): both finite and not both zero (false
    for NaN)."""
    ax = abs(x)
    ay = abs(y)
    return (ax < math.inf) & (ay < math.inf) & ((ax > 0.0) | (ay > 0.0))


__all__ = ["ATAN_COEFFICIENTS", "HAVE_NUMBA", "QUARTER_PI_HI", "QUARTER_PI_LO", "TAN_PI_8", "TWO_PI",
           "atan2_poly", "atan2_poly_ok", "atan_coefficients", "chol3", "det3", "same", "sigma",
           "symmetrize_into", "wrap", "wrap_near", "wrap_near_ok"]
