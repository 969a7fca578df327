"""``weave``: an example aoa-ipp planner from another package.

The vehicle turns at ``fraction * omega_max`` to one side for ``period / 2`` steps, then to
the other side for as long, and so on: a fixed, uninformed weave. It shows everything a
planner plugin provides: a parameter class (defaults, units and range rules in one place;
``aoa-run`` validates ``planner.period=...`` with them), a :class:`Planner` with per-run
state, and the :class:`PlannerSpec` that the entry point ``aoa_ipp.planners: weave`` names.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aoa_ipp.model import kinematics
from aoa_ipp.planners import Decision, Planner
from aoa_ipp.registry import PlannerSpec
from aoa_ipp.schema import Params, param, rules


@dataclass(frozen=True)
class WeaveParams(Params):
    """Parameters of the weave."""

    period: int = param(60, rules.at_least(2), unit="steps",
                        doc="steps of one full weave (a left and a right half)")
    fraction: float = param(1.0, rules.in_range(0.0, 1.0),
                            doc="turn rate as a fraction of omega_max")


class Weave(Planner):
    """Turn left for ``period // 2`` steps, then right as long; the state is each run's step
    counter (N,), so a batch can be split across workers freely."""

    name = "weave"
    plan_points = 1

    def __init__(self, params: WeaveParams):
        self.params = params

    def init_state(self, rngs, model):
        return np.zeros(len(rngs), dtype=np.int64)

    def _decide(self, state, belief, model, ukf):
        half = max(1, self.params.period // 2)
        side = np.where((state // half) % 2 == 0, 1.0, -1.0)
        omega = side * self.params.fraction * model.omega_max
        waypoint = kinematics(belief.mean, omega, model)[:, None, :2]
        cost = np.linalg.det(belief.cov)  # nothing is planned: the current det P
        return Decision(omega=omega, cost=cost, branch=omega[:, None], plan=waypoint), state + 1


SPEC = PlannerSpec(name="weave", params=WeaveParams, build=lambda params, scenario: Weave(params),
                   report_keys=("period", "fraction"), plan="waypoint",
                   doc="weave left and right at a fixed period (example plugin)")
