"""Planners behind one interface (:class:`Planner`) and the planner registry.

Every module of this package registers its planners (:func:`aoa_ipp.registry.register_planner`);
installed plugins add theirs through the entry-point group ``aoa_ipp.planners``.
"""
from __future__ import annotations

from .base import Belief, Decision, Planner


def make_planner(name: str, scenario=None, **params) -> Planner:
    """Build the registered planner ``name`` from its parameters (keyword values of its
    :class:`aoa_ipp.schema.Params` class); ``scenario`` is what planners that need the world
    (RIG's sampling box) are built for."""
    from ..registry import planners

    spec = planners.get(name)
    return spec.build(spec.params.from_dict(params), scenario)


__all__ = ["Belief", "Decision", "Planner", "make_planner"]
