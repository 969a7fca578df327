"""Information objectives on 3x3 covariances (paper Eq. 11 and two common alternatives).

All take covariances (..., 3, 3) and return (...); smaller is better.
- ``det``: D-optimality, the paper's objective.
- ``trace``: A-optimality (beyond the paper).
- ``logdet``: log det, the Gaussian entropy up to constants (beyond the paper).
Which covariance is scored (posterior or predicted) is the planner's choice
(docs/MODEL.md §Objective).
"""
from __future__ import annotations

import numpy as np

#: Objective names accepted by the planners (``posterior``/``predicted`` score det).
OBJECTIVES = ("posterior", "predicted", "trace", "logdet")


def det3(P):
    """Closed-form determinant of 3x3 matrices, (..., 3, 3) -> (...)."""
    P = np.asarray(P, dtype=float)
    return (P[..., 0, 0] * (P[..., 1, 1] * P[..., 2, 2] - P[..., 1, 2] * P[..., 2, 1])
            - P[..., 0, 1] * (P[..., 1, 0] * P[..., 2, 2] - P[..., 1, 2] * P[..., 2, 0])
            + P[..., 0, 2] * (P[..., 1, 0] * P[..., 2, 1] - P[..., 1, 1] * P[..., 2, 0]))


def trace3(P):
    """Trace of 3x3 matrices, (..., 3, 3) -> (...)."""
    P = np.asarray(P, dtype=float)
    return P[..., 0, 0] + P[..., 1, 1] + P[..., 2, 2]


def score(P, objective: str):
    """Objective value of covariances P (..., 3, 3) for an objective name in OBJECTIVES.

    ``posterior`` and ``predicted`` both score det (Eq. 11); they differ in *which*
    covariance the planner passes. Non-finite or non-positive determinants (a covariance
    that lost positive definiteness) score +inf, so such a node is never chosen.
    """
    if objective in ("posterior", "predicted"):
        value = det3(P)
        return np.where(np.isfinite(value) & (value > 0), value, np.inf)
    if objective == "trace":
        value = trace3(P)
        return np.where(np.isfinite(value) & (det3(P) > 0), value, np.inf)
    if objective == "logdet":
        d = det3(P)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(np.isfinite(d) & (d > 0), np.log(np.where(d > 0, d, 1.0)), np.inf)
    raise ValueError(f"unknown objective {objective!r}; expected one of {OBJECTIVES}")
