"""The compiled random-waypoint walk (aoa_ipp.beacons._random_waypoint_walk) against the
loop it replaced, kept here verbatim as the oracle: positions, velocities and what is left
in the random stream agree bit for bit."""
import numpy as np
import pytest

from aoa_ipp.beacons import RandomWaypointBeacons


def track_loop(beacons: RandomWaypointBeacons, n_steps: int, T: float, rng):
    """RandomWaypointBeacons.track for on_arrival new_target / stop as it was written in
    plain numpy (one np.hypot per leg, one rng.uniform(size=2) per new target)."""
    B = int(beacons.count)
    pos = np.empty((n_steps + 1, B, 2))
    vel = np.zeros((n_steps + 1, B, 2))
    current = beacons._uniform(rng, (B, 2))
    target = beacons._uniform(rng, (B, 2))
    pos[0] = current
    hop = beacons.speed * T
    stopped = np.zeros(B, dtype=bool)
    for k in range(n_steps):
        for b in range(B):
            if stopped[b]:
                continue
            p, g, left = current[b].copy(), target[b], hop
            d = np.hypot(*(g - p))
            vel[k, b] = beacons.speed * (g - p) / d if d > 0 else 0.0
            while left > 0:
                d = np.hypot(*(g - p))
                if d <= left:
                    p, left = g.copy(), left - d
                    if beacons.on_arrival == "stop":
                        stopped[b], left = True, 0.0
                    else:
                        g = beacons._uniform(rng, 2)
                else:
                    p, left = p + (g - p) * (left / d), 0.0
            current[b], target[b] = p, g
        pos[k + 1] = current
    last = target - current
    norm = np.hypot(last[:, 0], last[:, 1])[:, None]
    vel[n_steps] = np.where(norm > 0, beacons.speed * last / np.where(norm > 0, norm, 1.0), 0.0)
    return pos, vel


@pytest.mark.parametrize("on_arrival", ["new_target", "stop"])
@pytest.mark.parametrize("count, area, speed, n_steps, T", [
    (3, 20.0, 0.050, 500, 1.0),    # scenario 1: a few arrivals per run
    (2, 0.5, 0.3, 400, 1.0),       # hundreds of arrivals: the draw block is extended
    (4, 1.0, 1.0, 50, 1.0),        # a step crosses the square: several targets per step
    (1, 20.0, 0.05, 1, 2.0),       # one step
])
def test_walk_equals_the_loop_bit_for_bit(on_arrival, count, area, speed, n_steps, T):
    beacons = RandomWaypointBeacons(count=count, area=area, speed=speed, on_arrival=on_arrival)
    for seed in range(8):
        rng_new, rng_old = np.random.default_rng(seed), np.random.default_rng(seed)
        pos, vel = beacons.track(n_steps, T, rng_new)
        pos_ref, vel_ref = track_loop(beacons, n_steps, T, rng_old)
        assert pos.tobytes() == pos_ref.tobytes()
        assert vel.tobytes() == vel_ref.tobytes()
        # the stream is left exactly where the loop left it
        assert rng_new.bit_generator.state == rng_old.bit_generator.state
        assert rng_new.random() == rng_old.random()


def test_many_arrivals_do_happen_in_the_extended_case():
    """The second case above really needs more than the first block of 16 targets."""
    beacons = RandomWaypointBeacons(count=2, area=0.5, speed=0.3)
    pos, _ = beacons.track(400, 1.0, np.random.default_rng(0))
    step = np.hypot(*np.diff(pos, axis=0).transpose(2, 0, 1))
    assert np.sum(step < 0.3 - 1e-9) > 16  # a step shorter than a hop turned at a target
