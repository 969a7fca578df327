"""Closed-loop simulator: batch independence, common random numbers, failure isolation."""
import numpy as np
import pytest

from aoa_ipp.beacons import RandomWaypointBeacons, StationaryBeacons
from aoa_ipp.model import ModelParams
from aoa_ipp.objectives import det3
from aoa_ipp.planners import make_planner
from aoa_ipp.simulate import Scenario, run_streams, simulate
from aoa_ipp.trajectory import RUN_ARRAYS
from aoa_ipp.ukf import UKFParams

# Every per-run array except the wall-clock timing.
ARRAYS = tuple(name for name in RUN_ARRAYS if name != "decision_time_s")


def scenario_s1(duration=60.0, loss=()):
    return Scenario(ModelParams(), duration, [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                    RandomWaypointBeacons(3, 20.0, 0.050), loss=loss, name="s1")


@pytest.mark.parametrize("planner", ["loiter", "lsla"])
def test_batch_split_is_bit_identical(planner):
    sc = scenario_s1()
    p = make_planner(planner) if planner == "loiter" else make_planner("lsla", l=2, m=3)
    whole = simulate(sc, p, UKFParams(), seed=7, runs=range(10))
    first = simulate(sc, p, UKFParams(), seed=7, runs=range(5))
    second = simulate(sc, p, UKFParams(), seed=7, runs=range(5, 10))
    for name in ARRAYS:
        joined = np.concatenate([getattr(first, name), getattr(second, name)])
        assert np.array_equal(getattr(whole, name), joined, equal_nan=True), name


def test_common_random_numbers_across_planners():
    sc = scenario_s1(duration=30.0)
    a = simulate(sc, make_planner("straight"), UKFParams(), seed=3, runs=[0, 1, 2])
    b = simulate(sc, make_planner("loiter"), UKFParams(), seed=3, runs=[0, 1, 2])
    assert np.array_equal(a.beacons, b.beacons)
    assert np.array_equal(a.estimate[:, 0], b.estimate[:, 0])  # same initial error
    assert not np.array_equal(a.truth, b.truth)  # different maneuvers
    c = simulate(sc, make_planner("straight"), UKFParams(), seed=4, runs=[0, 1, 2])
    assert not np.array_equal(a.beacons, c.beacons)


def test_run_streams_match_seedsequence_spawn():
    children = np.random.SeedSequence(11).spawn(4)
    direct = np.random.default_rng(children[3].spawn(5)[2]).standard_normal(4)
    assert np.array_equal(run_streams(11, 3)["process"].standard_normal(4), direct)


def test_trajectory_contract_shapes_and_prior_step():
    sc = scenario_s1(duration=20.0)
    tr = simulate(sc, make_planner("loiter"), UKFParams(), seed=0, runs=[0, 1])
    K1 = sc.n_steps + 1
    assert tr.truth.shape == (2, K1, 3) and tr.covariance.shape == (2, K1, 3, 3)
    assert tr.bearings.shape == (2, K1, 3) and tr.beacons.shape == (2, K1, 3, 2)
    assert not tr.heard[:, 0].any() and np.isnan(tr.bearings[:, 0]).all()
    assert np.array_equal(np.isnan(tr.bearings[:, 1:]), ~tr.heard[:, 1:])
    assert np.allclose(tr.covariance[:, 0], sc.P0)
    assert np.array_equal(tr.truth[:, 0, :2], np.broadcast_to(sc.x0[:2], (2, 2)))
    assert np.all(tr.truth[:, 0, 2] == -np.pi)  # pi wrapped to [-pi, pi)
    # loiter applies omega_max, and the true heading changes by T*omega plus process noise
    assert np.all(tr.omega == sc.model.omega_max)
    assert np.all(np.abs(tr.bearings[np.isfinite(tr.bearings)]) <= np.pi)
    assert tr.error == [None, None] and np.all(tr.failed_step == -1)
    assert np.all(det3(tr.covariance[:, -1]) < det3(sc.P0))


def test_loss_schedule_silences_beacons():
    sc = scenario_s1(duration=30.0, loss=((1, 10.0), (2, 20.0)))
    tr = simulate(sc, make_planner("straight"), UKFParams(), seed=0, runs=[0])
    t = tr.t
    assert tr.heard[0, (t >= 1) & (t < 10)].all()
    assert not tr.heard[0, t >= 10, 1].any() and tr.heard[0, t >= 10, 0].all()
    assert not tr.heard[0, t >= 20, 2].any()


def test_random_waypoint_beacons_move_at_speed_inside_square():
    pos, vel = RandomWaypointBeacons(3, 10.0, 0.05).track(400, 1.0, np.random.default_rng(0))
    step = np.linalg.norm(np.diff(pos, axis=0), axis=-1)
    assert np.all(step <= 0.05 + 1e-12)
    assert np.mean(np.isclose(step, 0.05)) > 0.9  # corners on arrival are shorter chords
    assert np.all(np.abs(pos) <= 5.0)
    assert np.allclose(np.linalg.norm(vel, axis=-1), 0.05)


def test_failed_filter_is_isolated_and_named():
    # A vanishing measurement noise with huge prior makes the update lose definiteness
    # for some runs; whatever fails must be named while the others stay finite.
    model = ModelParams(sigma2=0.0, sigma2_min=1e-30, q=(0.0, 0.0, 0.0))
    sc = Scenario(model, 20.0, [0.0, 0.0, 0.0], np.diag([1e6, 1e6, 1e-30]),
                  StationaryBeacons(((1.0, 0.0), (1.0, 1e-9), (-3.0, 2.0))))
    tr = simulate(sc, make_planner("straight"), UKFParams(), seed=0, runs=range(6))
    assert np.all(np.isfinite(tr.estimate)) and np.all(np.isfinite(tr.covariance))
    for i, err in enumerate(tr.error):
        if err is not None:
            assert f"runs [{i}]" in err and tr.failed_step[i] > 0


def test_stationary_box_contains_start_and_beacons():
    sc = Scenario(ModelParams(), 10.0, [0.0, -30.0, np.pi], np.eye(3),
                  StationaryBeacons(((2.2, -3.084), (1.374, 3.006), (-4.75, 4.552))))
    xmin, xmax, ymin, ymax = sc.box
    assert xmin < -4.75 and xmax > 2.2 and ymin < -30 and ymax > 4.552
