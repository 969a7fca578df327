"""Beacons (docs/MODEL.md §Scenarios): stationary, random-waypoint mobile, and loss schedules.

A beacon model produces, for one run, positions and velocities at every step:
``positions (K+1, B, 2)`` km and ``velocities (K+1, B, 2)`` km/s, where the velocity at
step k is the one the beacon moves with from k to k+1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StationaryBeacons:
    """Beacons fixed at ``positions`` ((x, y) pairs, km)."""

    positions: tuple[tuple[float, float], ...]

    def __post_init__(self):
        pos = np.asarray(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ValueError(f"StationaryBeacons.positions must be (B, 2), got shape {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("StationaryBeacons.positions must be finite")
        object.__setattr__(self, "positions", tuple(tuple(map(float, p)) for p in pos))

    @property
    def count(self) -> int:
        return len(self.positions)

    def track(self, n_steps: int, T: float, rng: np.random.Generator):
        """Positions and velocities over ``n_steps + 1`` steps; ``rng`` is not used."""
        pos = np.broadcast_to(np.asarray(self.positions), (n_steps + 1, self.count, 2)).copy()
        return pos, np.zeros_like(pos)


@dataclass(frozen=True)
class RandomWaypointBeacons:
    """Random-waypoint mobility in the square ``[-area/2, area/2]^2``.

    Each beacon starts at a uniform random point and moves in a straight line at ``speed``
    (km/s) toward a uniform random target; on arrival it continues, within the same step,
    toward a new target. Everything is drawn from the run's own ``rng``.
    """

    count: int = 3
    area: float = 20.0
    speed: float = 0.050

    def __post_init__(self):
        if int(self.count) < 1:
            raise ValueError(f"RandomWaypointBeacons.count must be >= 1, got {self.count}")
        if not (np.isfinite(self.area) and self.area > 0):
            raise ValueError(f"RandomWaypointBeacons.area must be > 0, got {self.area}")
        if not (np.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"RandomWaypointBeacons.speed must be >= 0, got {self.speed}")

    def _check_step(self, T: float):
        if self.speed * T > self.area:
            raise ValueError(f"RandomWaypointBeacons: a step of speed * T = {self.speed * T} km "
                             f"exceeds the square's side {self.area} km")

    def _uniform(self, rng, size):
        return rng.uniform(-self.area / 2, self.area / 2, size=size)

    def track(self, n_steps: int, T: float, rng: np.random.Generator):
        self._check_step(T)
        B = int(self.count)
        pos = np.empty((n_steps + 1, B, 2))
        vel = np.zeros((n_steps + 1, B, 2))
        current = self._uniform(rng, (B, 2))
        target = self._uniform(rng, (B, 2))
        pos[0] = current
        hop = self.speed * T
        for k in range(n_steps):
            for b in range(B):
                p, g, left = current[b].copy(), target[b], hop
                d = np.hypot(*(g - p))
                # direction of travel during this step (toward the current target)
                vel[k, b] = self.speed * (g - p) / d if d > 0 else 0.0
                while left > 0:
                    d = np.hypot(*(g - p))
                    if d <= left:
                        p, left = g.copy(), left - d
                        g = self._uniform(rng, 2)
                    else:
                        p, left = p + (g - p) * (left / d), 0.0
                current[b], target[b] = p, g
            pos[k + 1] = current
        last = target - current
        norm = np.hypot(last[:, 0], last[:, 1])[:, None]
        vel[n_steps] = np.where(norm > 0, self.speed * last / np.where(norm > 0, norm, 1.0), 0.0)
        return pos, vel


def active_mask(loss: tuple[tuple[int, float], ...], n_beacons: int, t: np.ndarray):
    """Beacons still heard at each time: (K+1,) times -> (K+1, B) bool.

    ``loss`` holds ``(beacon, time)`` pairs: beacon ``i`` is unheard from ``time`` on
    (``t_k >= time``) for the rest of the run.
    """
    t = np.asarray(t, dtype=float)
    mask = np.ones((t.shape[0], n_beacons), dtype=bool)
    for beacon, time in loss:
        if not 0 <= int(beacon) < n_beacons:
            raise ValueError(f"loss schedule names beacon {beacon} but there are {n_beacons} beacons")
        mask[t >= time, int(beacon)] = False
    return mask
