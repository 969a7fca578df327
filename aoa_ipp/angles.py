"""Angle semantics: the one home of wrapping and circular means.

Every angle the project stores (heading ``phi``, bearings ``h_i``) lies in [-pi, pi).
Angles are never averaged or differenced as plain numbers: differences go through
:func:`wrap`, means through :func:`circular_mean`.
"""
from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap(angle):
    """Wrap angles (any shape) to [-pi, pi).

    ``fmod`` (exact) brings ``a`` into (-2pi, 2pi); then one subtraction of ``2pi`` from
    values in [pi, 2pi), or one addition to values in (-2pi, -pi), lands in [-pi, pi) —
    both exact by Sterbenz's lemma. The result is the exact remainder of ``a`` modulo the
    float ``2pi``; angles already in [-pi, pi) come back unchanged, bit for bit. The
    textbook ``(a + pi) mod 2pi - pi`` rounds through ``a + pi`` and so loses up to ~4e-16
    absolute even for small angles (``wrap(1e-12)`` was off by 9e-5 relative), corrupting
    small wrapped residuals. The compiled planner kernel implements the same three steps.
    """
    a = np.fmod(np.asarray(angle, dtype=float), TWO_PI)
    a = np.where(a >= np.pi, a - TWO_PI, a)
    return np.where(a < -np.pi, a + TWO_PI, a)


def circular_mean(angles, weights, axis: int = -1, reference=None):
    """Weighted circular mean of ``angles`` along ``axis``, wrapped to [-pi, pi).

    Defined relative to a reference angle ``r`` (default: the first element along
    ``axis``, i.e. the central sigma point in the UKF)::

        mean = wrap(r + sum_i w_i * wrap(a_i - r))          (weights sum to 1)

    This is exact for angles spread over less than pi around ``r`` and needs no
    sin/cos; it equals the arithmetic mean when no angle crosses the +-pi seam.

    Shapes: ``angles`` (..., n, ...) with ``n`` along ``axis``; ``weights`` (n,);
    returns the shape of ``angles`` without ``axis``.
    """
    angles = np.asarray(angles, dtype=float)
    moved = np.moveaxis(angles, axis, -1)
    ref = moved[..., 0] if reference is None else np.asarray(reference, dtype=float)
    diff = wrap(moved - ref[..., None])
    # An explicit multiply-and-sum (not matmul/BLAS) keeps every element's result
    # independent of how many others share the batch.
    return wrap(ref + (diff * np.asarray(weights, dtype=float)).sum(axis=-1))


def resultant_mean(angles, weights, axis: int = -1):
    """Weighted circular mean as the direction of the mean resultant vector.

    ``atan2(sum_i w_i sin a_i, sum_i w_i cos a_i)`` wrapped to [-pi, pi): needs no
    reference angle, so it suits widely spread samples (particle clouds), where
    :func:`circular_mean`'s reference-relative form assumes a spread below pi.

    Shapes: ``angles`` (..., n, ...) with ``n`` along ``axis``; ``weights`` broadcastable
    to ``angles``; returns the shape of ``angles`` without ``axis``.
    """
    angles = np.asarray(angles, dtype=float)
    weights = np.broadcast_to(np.asarray(weights, dtype=float), angles.shape)
    s = (weights * np.sin(angles)).sum(axis=axis)
    c = (weights * np.cos(angles)).sum(axis=axis)
    return wrap(np.arctan2(s, c))
