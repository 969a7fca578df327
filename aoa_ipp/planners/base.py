"""The planner interface: decide the next turn rate for a batch of runs at once."""
from __future__ import annotations

import numbers
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model import ModelParams
from ..ukf import UKFParams


def check_int(owner: str, name: str, value, minimum: int) -> int:
    """A planner parameter that must be an integer >= ``minimum`` (bools refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{owner}.{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{owner}.{name} must be >= {minimum}, got {value!r}")
    return int(value)


@dataclass
class Decision:
    """One planning decision for a batch of N runs.

    omega : (N,) turn rate to apply for the next step, |omega| <= omega_max.
    cost : (N,) cost of the chosen branch (the planner's objective; finite).
    branch : (N, P) turn rates along the chosen branch (P = l for LSLA, 1 otherwise).
    plan : (N, P, 2) predicted positions of the chosen branch's waypoints (km).
    wall_time_s : wall time of the whole batched decision, seconds.
    """

    omega: np.ndarray
    cost: np.ndarray
    branch: np.ndarray
    plan: np.ndarray
    wall_time_s: float = 0.0


@dataclass(frozen=True)
class Belief:
    """What a planner sees for N runs: the filter's belief and the beacons it hears.

    mean (N, 3), cov (N, 3, 3), beacons (N, B, 2) positions now, beacon_velocity (N, B, 2)
    (km/s; used only by planners that predict beacons forward), heard (N, B) bool — the
    active beacons (lost beacons are excluded from look-ahead and constraints).
    """

    mean: np.ndarray
    cov: np.ndarray
    beacons: np.ndarray
    beacon_velocity: np.ndarray
    heard: np.ndarray


class Planner(ABC):
    """Base class: subclasses implement :meth:`_decide`; :meth:`decide` times it.

    Planners are immutable configuration plus an explicit per-batch ``state`` object
    (``None`` for memoryless planners) threaded through :meth:`decide`, so they hold no
    hidden state and a batch can be split across workers freely.
    """

    name: str = "planner"
    #: number of waypoints P in :attr:`Decision.branch` / :attr:`Decision.plan`
    plan_points: int = 1

    def init_state(self, rngs: list[np.random.Generator], model: ModelParams) -> Any:
        """Per-batch planner state for runs whose planner streams are ``rngs``."""
        return None

    def decide(self, state: Any, belief: Belief, model: ModelParams, ukf: UKFParams):
        """Return ``(Decision, new_state)``; ``Decision.wall_time_s`` is measured here."""
        start = time.perf_counter()
        decision, state = self._decide(state, belief, model, ukf)
        decision.wall_time_s = time.perf_counter() - start
        return decision, state

    @abstractmethod
    def _decide(self, state: Any, belief: Belief, model: ModelParams, ukf: UKFParams):
        ...

    def params(self) -> dict:
        """The planner's parameters (logged with every run)."""
        return {}
