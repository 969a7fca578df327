"""Beacons (docs/MODEL.md §Scenarios): stationary, random-waypoint mobile, and loss schedules.

A beacon model produces, for one run, positions and velocities at every step:
``positions (K+1, B, 2)`` km and ``velocities (K+1, B, 2)`` km/s, where the velocity at
step k is the one the beacon moves with from k to k+1.
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from ._numba import njit as _njit
from .registry import BeaconSpec, register_beacons
from .schema import ParamError, Params, param, rules


@dataclass(frozen=True)
class StationaryBeacons(Params):
    """Beacons fixed at ``positions`` ((x, y) pairs, km), distinct and finite."""

    positions: tuple[tuple[float, float], ...] | None = param(
        None, rules.optional(rules.each(rules.each(rules.finite()))), unit="km",
        doc="[[x, y], ...] of every beacon (required)")

    def check(self):
        if not self.positions:
            raise ParamError("positions", "stationary beacons need positions [[x, y], ...]")
        seen = {}
        for i, p in enumerate(self.positions):
            if p in seen:
                raise ParamError(f"positions[{i}]", f"duplicates beacon {seen[p]} at {list(p)!r}")
            seen[p] = i

    @property
    def count(self) -> int:
        return len(self.positions)

    def track(self, n_steps: int, T: float, rng: np.random.Generator):
        """Positions and velocities over ``n_steps + 1`` steps; ``rng`` is not used."""
        pos = np.broadcast_to(np.asarray(self.positions), (n_steps + 1, self.count, 2)).copy()
        return pos, np.zeros_like(pos)


#: What a random-waypoint beacon does on reaching its target: draw a new target (the
#: default), stop there, or keep its first heading and bounce off the square's edges
#: (docs/MODEL.md §Beacon motion).
ON_ARRIVAL = ("new_target", "stop", "bounce")


@dataclass(frozen=True)
class RandomWaypointBeacons(Params):
    """Random-waypoint mobility in the square ``[-area/2, area/2]^2``.

    Each beacon starts at a uniform random point and moves in a straight line at ``speed``
    (km/s) toward a uniform random target. On arrival (``on_arrival``): ``new_target``
    continues, within the same step, toward a new uniform target; ``stop`` stays at the
    target (velocity 0 from then on); ``bounce`` never turns toward a target again but keeps
    the heading toward its first one and reflects specularly off the square's edges.
    Everything is drawn from the run's own ``rng``.
    """

    count: int = param(3, rules.at_least(1), doc="number of beacons")
    area: float = param(20.0, rules.positive(), unit="km",
                        doc="side of the square centred on the origin")
    speed: float = param(0.050, rules.positive(), unit="km/s", doc="beacon speed")
    on_arrival: str = param("new_target", rules.one_of(*ON_ARRIVAL),
                            doc="on reaching the target: new_target, stop, or bounce off the edges")

    def check_model(self, model):
        if self.area < self.speed * model.T:
            raise ParamError("area", f"must be >= beacons.speed * T = {self.speed * model.T!r} "
                             "km: a beacon would cross its square more than once per step "
                             f"(got {self.area!r})")

    def _uniform(self, rng, size):
        return rng.uniform(-self.area / 2, self.area / 2, size=size)

    def track(self, n_steps: int, T: float, rng: np.random.Generator):
        B = int(self.count)
        pos = np.empty((n_steps + 1, B, 2))
        vel = np.zeros((n_steps + 1, B, 2))
        current = self._uniform(rng, (B, 2))
        target = self._uniform(rng, (B, 2))
        pos[0] = current
        if self.on_arrival == "bounce":
            return self._bounce(pos, vel, target, n_steps, T)
        # The walk is a float recurrence, compiled in _random_waypoint_walk. Its new targets
        # are the stream's next uniforms in order, so they are drawn ahead in a block; a
        # block too short reruns the walk on a longer one drawn again from the saved state,
        # and the stream is finally left where drawing exactly the used targets leaves it.
        start = rng.bit_generator.state
        n_draws = 16
        while True:
            draws = self._uniform(rng, (n_draws, 2))
            walked, targets = current.copy(), target.copy()
            used = _random_waypoint_walk(pos, vel, walked, targets, draws, self.speed,
                                         self.speed * T, self.on_arrival == "stop")
            if used >= 0:
                break
            rng.bit_generator.state = start
            n_draws *= 4
        rng.bit_generator.state = start
        self._uniform(rng, (used, 2))
        current, target = walked, targets
        last = target - current
        norm = np.hypot(last[:, 0], last[:, 1])[:, None]
        vel[n_steps] = np.where(norm > 0, self.speed * last / np.where(norm > 0, norm, 1.0), 0.0)
        return pos, vel

    def _bounce(self, pos, vel, target, n_steps: int, T: float):
        """Straight lines at ``speed`` reflected at the edges: each coordinate of the free
        path ``p_0 + v t`` folded into ``[-a/2, a/2]`` (a triangle wave of period 2a); the
        velocity's component flips with each reflection (an odd number of folds)."""
        a, h = self.area, self.area / 2
        d = target - pos[0]
        norm = np.hypot(d[:, 0], d[:, 1])[:, None]
        v = np.where(norm > 0, self.speed * d / np.where(norm > 0, norm, 1.0), 0.0)
        free = pos[0][None] + v[None] * (np.arange(n_steps + 1) * T)[:, None, None]
        y = np.mod(free + h, 2 * a)
        odd = y > a
        pos[:] = np.where(odd, 2 * a - y, y) - h
        vel[:] = np.where(odd, -v[None], v[None])
        return pos, vel


@_njit
def _random_waypoint_walk(pos, vel, current, target, draws, speed, hop, stop):
    """Random-waypoint steps k = 0..K-1 of B beacons into ``pos[1:]`` (K+1, B, 2) and
    ``vel[:-1]`` (K+1, B, 2), from ``current`` and ``target`` (B, 2), which end as the
    positions and targets after step K. Each step covers ``hop`` km toward the target; on
    arrival a beacon stops (``stop``: its velocity stays as allocated, 0) or takes the next
    row of ``draws`` (n, 2) as its new target within the same step. Returns how many rows it
    used, or -1 when it needed more than n (then ``pos``, ``vel`` are partly written)."""
    n_steps, B = pos.shape[0] - 1, pos.shape[1]
    stopped = np.zeros(B, dtype=np.bool_)
    used = 0
    for k in range(n_steps):
        for b in range(B):
            if stopped[b]:
                continue
            px, py = current[b, 0], current[b, 1]
            gx, gy = target[b, 0], target[b, 1]
            left = hop
            d = math.hypot(gx - px, gy - py)
            # direction of travel during this step (toward the current target)
            if d > 0:
                vel[k, b, 0] = speed * (gx - px) / d
                vel[k, b, 1] = speed * (gy - py) / d
            else:
                vel[k, b, 0] = 0.0
                vel[k, b, 1] = 0.0
            while left > 0:
                d = math.hypot(gx - px, gy - py)
                if d <= left:
                    px, py, left = gx, gy, left - d
                    if stop:
                        stopped[b] = True
                        left = 0.0
                    else:
                        if used == draws.shape[0]:
                            return -1
                        gx, gy = draws[used, 0], draws[used, 1]
                        used += 1
                else:
                    f = left / d
                    px, py, left = px + (gx - px) * f, py + (gy - py) * f, 0.0
            current[b, 0], current[b, 1] = px, py
            target[b, 0], target[b, 1] = gx, gy
        pos[k + 1] = current
    return used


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


register_beacons(BeaconSpec("random_waypoint", RandomWaypointBeacons,
                            doc="random-waypoint mobile beacons in a square"))
register_beacons(BeaconSpec("stationary", StationaryBeacons, doc="beacons at fixed positions"))
