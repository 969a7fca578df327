"""Planners behind one interface (:class:`Planner`): LSLA, RIG-tree, straight, loiter."""
from __future__ import annotations

from .base import Belief, Decision, Planner
from .simple import Loiter, Straight

PLANNER_NAMES = ("lsla", "rig", "straight", "loiter")


def make_planner(name: str, **params) -> Planner:
    """Build a planner by its config name with its parameters (see ``conf/planner``)."""
    if name == "lsla":
        from .lsla import LSLA

        return LSLA(**params)
    if name == "rig":
        from .rig import RIGTree

        return RIGTree(**params)
    if name == "straight":
        return Straight()
    if name == "loiter":
        return Loiter()
    raise ValueError(f"unknown planner {name!r}; expected one of {', '.join(PLANNER_NAMES)}")


__all__ = ["Belief", "Decision", "Planner", "make_planner", "PLANNER_NAMES", "Straight", "Loiter"]
