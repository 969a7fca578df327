"""Baselines: ``straight`` (omega = 0) and ``loiter`` (constant turn at omega_max)."""
from __future__ import annotations

import numpy as np

from ..model import kinematics
from .base import Decision, Planner


class ConstantTurn(Planner):
    """Apply the same turn rate ``fraction * omega_max`` at every step.

    The cost reported is det of the filter's current covariance (nothing is planned).
    """

    plan_points = 1

    def __init__(self, fraction: float, name: str):
        self.fraction = float(fraction)
        self.name = name

    def _decide(self, state, belief, model, ukf):
        n = belief.mean.shape[0]
        omega = np.full(n, self.fraction * model.omega_max)
        nxt = kinematics(belief.mean, omega, model)
        cost = np.linalg.det(belief.cov)
        return Decision(omega=omega, cost=cost, branch=omega[:, None], plan=nxt[:, None, :2]), state


def Straight() -> ConstantTurn:
    """Fly straight on: omega = 0."""
    return ConstantTurn(0.0, "straight")


def Loiter() -> ConstantTurn:
    """Loiter in place: a constant turn at omega_max (the paper's uninformative baseline)."""
    return ConstantTurn(1.0, "loiter")
