"""RIG-tree planner (docs/MODEL.md §Planners / RIG-tree): tree invariants, pruning, waypoint, turn, batching."""
from __future__ import annotations

import numpy as np
import pytest

from aoa_ipp.model import ModelParams
from aoa_ipp.objectives import score
from aoa_ipp.planners import make_planner
from aoa_ipp.planners.base import Belief
from aoa_ipp.planners.rig import RIGTree, turn_toward
from aoa_ipp.ukf import UKFParams, covariance_update, predict

MODEL = ModelParams()
UKF = UKFParams()
VT = MODEL.V * MODEL.T
P0 = np.diag([0.04, 0.04, 0.0076])
BEACONS = np.array([[0.6, 0.4], [-0.5, 0.3], [0.1, -0.7]])


def small_planner(**kw):
    """5-step edges, two edges deep, a 2 x 2 km box: trees of a few dozen nodes."""
    args = dict(n_samples=10, r_near=10.0, step=0.15, budget=0.3, prune_radius=0.02,
                replan_every=5, bounds=(-1.0, 1.0, -1.0, 1.0))
    args.update(kw)
    return RIGTree(**args)


def belief(mean=(0.0, 0.0, np.pi), cov=P0, beacons=BEACONS, heard=None, n=1):
    mean = np.broadcast_to(np.asarray(mean, float), (n, 3)).copy()
    cov = np.broadcast_to(cov, (n, 3, 3)).copy()
    b = np.broadcast_to(beacons, (n,) + beacons.shape).copy()
    h = np.ones(b.shape[:2], bool) if heard is None else np.broadcast_to(heard, b.shape[:2]).copy()
    return Belief(mean, cov, b, np.zeros_like(b), h)


def build(planner, bel, seed=0, model=MODEL):
    return planner.build_trees(bel.mean, bel.cov, bel.beacons, bel.heard,
                               [np.random.default_rng(seed + i) for i in range(bel.mean.shape[0])],
                               model, UKF)


class FixedSamples:
    """A sample stream with chosen points (stands in for a Generator's ``uniform``)."""

    def __init__(self, points, bounds):
        xmin, xmax, ymin, ymax = bounds
        lo, hi = np.array([xmin, ymin]), np.array([xmax, ymax])
        self.u = (np.asarray(points, float) - lo) / (hi - lo)

    def uniform(self, size):
        assert size == self.u.shape
        return self.u.copy()


@pytest.fixture(scope="module")
def tree():
    return build(small_planner(), belief())[0]


def test_cost_is_path_length_and_grows(tree):
    assert tree.size > 10 and tree.parent[0] == -1 and tree.cost[0] == 0.0
    child = np.arange(1, tree.size)
    par = tree.parent[child]
    assert np.all(par < child)
    edge = np.linalg.norm(tree.position[child] - tree.position[par], axis=1)
    np.testing.assert_allclose(tree.cost[child], tree.cost[par] + edge, rtol=0, atol=1e-12)
    assert np.all(tree.cost[child] > tree.cost[par])
    # edges are whole steps of V*T, at most step long, and the heading is the edge direction
    steps = edge / VT
    np.testing.assert_allclose(steps, np.rint(steps), atol=1e-9)
    assert np.all(edge <= 0.15 + 1e-12)
    d = tree.position[child] - tree.position[par]
    np.testing.assert_allclose(tree.heading[child], np.arctan2(d[:, 1], d[:, 0]), atol=1e-12)


def test_closed_nodes_over_budget_and_never_extended(tree):
    np.testing.assert_array_equal(tree.closed, tree.cost > 0.3)
    assert tree.closed.any() and not tree.closed[0]
    assert not np.any(tree.closed[tree.parent[1:]])


def test_node_covariance_matches_stepwise_oracle(tree):
    """Every node's covariance = the parent's pushed through n single-step predict/updates."""
    bel = belief()
    for k in range(1, tree.size):
        p = tree.parent[k]
        d = tree.position[k] - tree.position[p]
        n = int(round(np.hypot(*d) / VT))
        theta = np.arctan2(d[1], d[0])
        P = tree.cov[p]
        for s in range(n):
            x = tree.position[p] + s * VT * np.array([np.cos(theta), np.sin(theta)])
            m1, Pp, pts = predict(np.array([x[0], x[1], theta]), P, 0.0, MODEL, UKF)
            P = covariance_update(m1, Pp, bel.heard[0], bel.beacons[0], MODEL, UKF, points=pts)
        np.testing.assert_allclose(tree.cov[k], P, rtol=1e-12, atol=1e-18)
        assert tree.objective[k] == score(tree.cov[k], "posterior")


def test_proximity_constraint_on_nodes_and_edges():
    model = ModelParams(d_min=0.15)
    beacons = np.array([[0.1, 0.05], [-0.3, -0.1], [0.8, 0.8]])
    planner = small_planner(n_samples=15, bounds=(-0.5, 0.5, -0.5, 0.5))
    t = build(planner, belief(mean=(-0.25, 0.2, 0.0), beacons=beacons), model=model)[0]
    for k in range(1, t.size):
        p = t.parent[k]
        n = int(round(np.linalg.norm(t.position[k] - t.position[p]) / VT))
        pts = t.position[p] + np.linspace(0, 1, n + 1)[:, None] * (t.position[k] - t.position[p])
        dist = np.linalg.norm(pts[:, None, :] - beacons[None], axis=-1)
        assert dist.min() >= 0.15
    # the constraint was binding: without it the same samples put nodes inside d_min
    free = build(planner, belief(mean=(-0.25, 0.2, 0.0), beacons=beacons))[0]
    assert np.linalg.norm(free.position[:, None] - beacons[None], axis=-1).min() < 0.15
    # an unheard beacon does not constrain
    heard = np.array([False, True, True])
    t2 = build(planner, belief(mean=(-0.25, 0.2, 0.0), beacons=beacons, heard=heard), model=model)[0]
    assert np.linalg.norm(t2.position - beacons[0], axis=-1).min() < 0.15


def test_no_node_dominated_by_an_earlier_node(tree):
    r = 0.02
    for k in range(1, tree.size):
        near = np.linalg.norm(tree.position[:k] - tree.position[k], axis=1) <= r
        dom = near & (tree.cost[:k] <= tree.cost[k]) & (tree.objective[:k] <= tree.objective[k])
        assert not dom.any()


def test_dominated_node_is_pruned():
    """No beacon heard, so det only grows with the number of steps. Samples: A = (0.3, 0),
    then (0.3, 0.3) (adds B from the root and C from A), then A's position again: the
    edges from root, B and C end at (or within V*T/2 of) A with cost >= A's and det >= A's,
    so all three are pruned; with prune_radius = 0 the ones not exactly on A survive."""
    bounds = (-1.0, 1.0, -1.0, 1.0)
    pts = [(0.3, 0.0), (0.3, 0.3), (0.3, 0.0)]
    heard = np.zeros(3, bool)
    bel = belief(mean=(0.0, 0.0, 0.0), heard=heard)

    def grow(n, prune_radius):
        p = RIGTree(n_samples=n, r_near=10.0, step=0.3, budget=10.0, prune_radius=prune_radius,
                    bounds=bounds)
        return p.build_trees(bel.mean, bel.cov, bel.beacons, bel.heard,
                             [FixedSamples(pts[:n], bounds)], MODEL, UKF)[0]

    two = grow(2, 0.05)
    np.testing.assert_allclose(two.position, [[0, 0], [0.3, 0], [0.3 / np.sqrt(2)] * 2, [0.3, 0.3]],
                               atol=1e-12)
    np.testing.assert_allclose(two.cost, [0, 0.3, 0.3, 0.6], atol=1e-12)
    pruned = grow(3, 0.05)
    assert pruned.size == 4
    np.testing.assert_array_equal(pruned.position, two.position)
    kept = grow(3, 0.0)
    assert kept.size >= 6
    new = np.arange(4, kept.size)
    # the extra nodes are indeed dominated by A = node 1 within 0.05 km
    assert np.all(np.linalg.norm(kept.position[new] - kept.position[1], axis=1) <= 0.05)
    assert np.all(kept.cost[new] >= kept.cost[1]) and np.all(kept.objective[new] >= kept.objective[1])


def test_waypoint_is_root_child_on_best_path():
    planner = small_planner()
    bel = belief(n=3, mean=(0.0, 0.0, np.pi))
    bel = Belief(bel.mean + np.array([[0, 0, 0], [0.2, -0.1, 1.0], [-0.3, 0.4, -2.0]]), bel.cov,
                 bel.beacons, bel.beacon_velocity, bel.heard)
    state = planner.init_state([np.random.default_rng(s) for s in (1, 2, 3)], MODEL)
    dec, state = planner.decide(state, bel, MODEL, UKF)
    for i, t in enumerate(state.trees):
        cand = np.flatnonzero(t.closed) if t.closed.any() else np.arange(1, t.size)
        best = cand[np.argmin(t.objective[cand])]
        path = [best]
        while path[-1] != 0:
            path.append(t.parent[path[-1]])
        child = path[-2]
        assert t.parent[child] == 0
        np.testing.assert_array_equal(dec.plan[i, 0], t.position[child])
        np.testing.assert_array_equal(state.waypoint[i], t.position[child])
        assert dec.cost[i] == t.objective[best] and np.isfinite(dec.cost[i])
        assert dec.branch[i, 0] == dec.omega[i]
    assert dec.omega.shape == (3,) and dec.plan.shape == (3, 1, 2) and dec.branch.shape == (3, 1)


def test_turn_command_saturates_and_points_at_waypoint():
    w = MODEL.omega_max
    mean = np.array([[0, 0, 0.0], [0, 0, 0.0], [0, 0, 0.0], [0, 0, np.pi - 0.01],
                     [0, 0, -np.pi + 0.01], [1, 1, 0.5]])
    wp = np.array([[1.0, 0.0], [np.cos(0.05), np.sin(0.05)], [0.0, -1.0],
                   [np.cos(-np.pi + 0.02), np.sin(-np.pi + 0.02)],
                   [np.cos(np.pi - 0.03), np.sin(np.pi - 0.03)], [1.0, 2.0]])
    omega = turn_toward(mean, wp, MODEL)
    # across the seam: heading pi-0.01, waypoint at -pi+0.02 is 0.03 rad to the left
    np.testing.assert_allclose(omega, [0.0, 0.05, -w, 0.03, -0.04, w], atol=1e-12)
    # a brute-force check: the command never exceeds omega_max and never turns away
    rng = np.random.default_rng(5)
    mean = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.uniform(-np.pi, np.pi, 500)])
    wp = rng.uniform(-1, 1, (500, 2))
    omega = turn_toward(mean, wp, MODEL)
    assert np.all(np.abs(omega) <= w)
    bearing = np.arctan2(wp[:, 1] - mean[:, 1], wp[:, 0] - mean[:, 0]) - mean[:, 2]
    err = np.angle(np.exp(1j * bearing))
    assert np.all(omega * err >= 0)
    np.testing.assert_allclose(omega, np.clip(err / MODEL.T, -w, w), atol=1e-12)


def test_same_seed_same_decision_and_replan_schedule():
    planner = small_planner(replan_every=3)
    bel = belief()
    s1 = planner.init_state([np.random.default_rng(7)], MODEL)
    s2 = planner.init_state([np.random.default_rng(7)], MODEL)
    d1, s1 = planner.decide(s1, bel, MODEL, UKF)
    d2, s2 = planner.decide(s2, bel, MODEL, UKF)
    for a in ("omega", "cost", "branch", "plan"):
        np.testing.assert_array_equal(getattr(d1, a), getattr(d2, a))
    np.testing.assert_array_equal(s1.trees[0].cov, s2.trees[0].cov)
    s3 = planner.init_state([np.random.default_rng(8)], MODEL)
    _, s3 = planner.decide(s3, bel, MODEL, UKF)
    assert s3.trees[0].size != s1.trees[0].size or not np.array_equal(
        s3.trees[0].position, s1.trees[0].position)
    # no replan before replan_every: the rng is untouched and the waypoint kept
    tree0, wp0 = s1.trees[0], s1.waypoint.copy()
    rng_state = s1.rngs[0].bit_generator.state
    for _ in range(2):
        _, s1 = planner.decide(s1, bel, MODEL, UKF)
        assert s1.trees[0] is tree0 and s1.rngs[0].bit_generator.state == rng_state
        np.testing.assert_array_equal(s1.waypoint, wp0)
    _, s1 = planner.decide(s1, bel, MODEL, UKF)
    assert s1.trees[0] is not tree0 and s1.steps_since_replan[0] == 1


def test_replan_when_waypoint_reached():
    planner = small_planner(replan_every=100)
    bel = belief()
    state = planner.init_state([np.random.default_rng(3)], MODEL)
    _, state = planner.decide(state, bel, MODEL, UKF)
    tree0 = state.trees[0]
    wp = state.waypoint[0]
    near = belief(mean=(wp[0] + 0.9 * VT, wp[1], 0.0))
    _, state = planner.decide(state, near, MODEL, UKF)
    assert state.trees[0] is not tree0
    assert np.allclose(state.trees[0].position[0], near.mean[0, :2])


def test_batch_equals_single_runs():
    planner = small_planner(replan_every=2)
    rng = np.random.default_rng(11)
    n = 3
    means = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    covs = np.stack([P0 * s for s in (1.0, 2.0, 0.5)])
    beacons = rng.uniform(-1, 1, (n, 3, 2))
    heard = np.array([[True, True, True], [True, False, True], [False, True, True]])
    seeds = [21, 22, 23]

    def run(sel, steps=4):
        state = planner.init_state([np.random.default_rng(seeds[i]) for i in sel], MODEL)
        out = []
        m = means[sel].copy()
        for k in range(steps):
            b = Belief(m, covs[sel], beacons[sel], np.zeros_like(beacons[sel]), heard[sel])
            d, state = planner.decide(state, b, MODEL, UKF)
            out.append((d, [state.trees[j] for j in range(len(sel))]))
            m = m.copy()
            m[:, 0] += VT * np.cos(m[:, 2])
            m[:, 1] += VT * np.sin(m[:, 2])
            m[:, 2] += d.omega * MODEL.T
            if k == 0 and 1 in sel:  # run 1 reaches its waypoint: it alone replans at k = 1
                m[sel.index(1), :2] = state.waypoint[sel.index(1)]
        return out

    batch = run([0, 1, 2])
    # at k = 1 only run 1 replans (waypoint reached); at k = 2 runs 0 and 2 (replan_every)
    assert batch[1][1][0] is batch[0][1][0] and batch[1][1][2] is batch[0][1][2]
    assert batch[1][1][1] is not batch[0][1][1]
    assert batch[2][1][0] is not batch[1][1][0]
    for i in range(n):
        single = run([i])
        for (db, tb), (ds, ts) in zip(batch, single):
            for a in ("omega", "cost", "branch", "plan"):
                np.testing.assert_array_equal(getattr(db, a)[i], getattr(ds, a)[0])
            for f in ("position", "cov", "cost", "objective", "parent", "closed"):
                np.testing.assert_array_equal(getattr(tb[i], f), getattr(ts[0], f))


def test_fallback_when_tree_is_empty():
    """No beacon heard and the root dominates every child within prune_radius: the tree is
    the root alone; the vehicle keeps its heading (nothing to flee) and the cost is finite."""
    planner = small_planner(prune_radius=0.5)
    bel = belief(mean=(0.0, 0.0, 0.3), heard=np.zeros(3, bool))
    state = planner.init_state([np.random.default_rng(0)], MODEL)
    dec, state = planner.decide(state, bel, MODEL, UKF)
    assert state.trees[0].size == 1 and state.trees[0].waypoint_node == -1
    np.testing.assert_allclose(dec.plan[0, 0], 0.15 * np.array([np.cos(0.3), np.sin(0.3)]))
    assert dec.omega[0] == pytest.approx(0.0, abs=1e-12)
    assert dec.cost[0] == score(P0, "posterior")


def test_make_planner_and_params():
    p = make_planner("rig", n_samples=9, r_near=4.0)
    assert isinstance(p, RIGTree) and p.name == "rig" and p.plan_points == 1
    prm = p.params.to_dict()
    assert prm["n_samples"] == 9 and prm["r_near"] == 4.0
    assert set(prm) == {"n_samples", "r_near", "step", "budget", "prune_radius", "replan_every",
                        "objective", "bounds", "around_vehicle", "lookahead_ukf", "exact"}
    assert RIGTree(**prm).params == p.params


@pytest.mark.parametrize("kw", [
    dict(n_samples=0), dict(n_samples=2.5), dict(n_samples=True), dict(r_near=0.0),
    dict(r_near=-1.0), dict(step=0.0), dict(step=float("nan")), dict(budget=-1.0),
    dict(prune_radius=-0.1), dict(replan_every=0), dict(replan_every=1.5),
    dict(objective="entropy"), dict(bounds=(1.0, -1.0, 0.0, 1.0)), dict(bounds=(0.0, 1.0, 0.0)),
    dict(bounds=(0.0, 1.0, 0.0, float("inf"))), dict(bounds="box"), dict(r_near="10"),
    dict(around_vehicle=0.0), dict(around_vehicle=-1.0), dict(around_vehicle=float("inf")),
])
def test_bad_params_raise(kw):
    with pytest.raises(ValueError, match=f"^{next(iter(kw))}(\\[\\d\\])?: "):
        RIGTree(**kw)


def test_step_shorter_than_one_move_raises():
    with pytest.raises(ValueError, match="V\\*T"):
        RIGTree(step=0.01).init_state([np.random.default_rng(0)], MODEL)


def test_around_vehicle_samples_the_square_around_each_estimate():
    """``around_vehicle = h`` is the box ``[x-h, x+h] x [y-h, y+h]`` of each run's estimate:
    the same trees as ``bounds`` set to that box run by run (the same uniforms); dyadic
    numbers so the two boxes are equal bit for bit."""
    h = 0.5
    means = [(0.25, -0.5, np.pi), (-0.75, 0.25, 0.5)]
    bel = belief(n=2)
    bel.mean[:] = means
    local = build(small_planner(around_vehicle=h), bel)
    for r, (x, y, _) in enumerate(means):
        one = belief(mean=means[r])
        box = (x - h, x + h, y - h, y + h)
        ref = small_planner(bounds=box).build_trees(one.mean, one.cov, one.beacons, one.heard,
                                                    [np.random.default_rng(r)], MODEL, UKF)[0]
        assert local[r].size == ref.size > 1
        np.testing.assert_array_equal(local[r].position, ref.position)
        np.testing.assert_array_equal(local[r].cov, ref.cov)
    far = small_planner(bounds=(-1.0, 1.0, -1.0, 1.0)).build_trees(
        bel.mean, bel.cov, bel.beacons, bel.heard, [np.random.default_rng(r) for r in range(2)],
        MODEL, UKF)
    assert not np.array_equal(far[1].position, local[1].position)


@pytest.mark.parametrize("exact", [False, True], ids=["poly_atan2", "libm_atan2"])
@pytest.mark.parametrize("objective", ["posterior", "predicted", "trace"])
def test_compiled_edge_propagation_is_the_step_by_step_loop_bit_for_bit(objective, exact):
    """propagate_edges in one compiled call (lsla_kernel.propagate_straight) against its
    step-by-step Python loop: every end covariance, objective and feasibility bit for bit,
    on edges of 1-40 steps (ties and a single edge included), headings at and across the
    +-pi seam, beacons not heard, an edge passing within d_min of a beacon, and a parent
    whose covariance is not positive definite."""
    from aoa_ipp.planners.rig import propagate_edges

    rng = np.random.default_rng(7)
    for E, B in ((1, 3), (2, 1), (17, 3), (60, 4)):
        start = rng.uniform(-3.0, 3.0, (E, 2))
        direction = rng.uniform(-np.pi, np.pi, E)
        direction[: min(E, 3)] = [np.pi, -np.pi, np.nextafter(np.pi, 0.0)][: min(E, 3)]
        n_steps = rng.integers(1, 41, E)
        n_steps[: E // 3] = n_steps[0]  # ties in the sort
        A = rng.normal(size=(E, 3, 3)) * [0.2, 0.2, 0.05]
        cov = A @ np.swapaxes(A, 1, 2) + np.diag([0.01, 0.01, 0.001])
        if E > 2:
            cov[2] = np.diag([0.04, -0.01, 0.0076])  # not positive definite
        beacons = rng.uniform(-4.0, 4.0, (E, B, 2))
        heard = rng.uniform(size=(E, B)) < 0.8
        if E > 4:  # a heard beacon on edge 4's path, 0.05 km past its first step
            beacons[4, 0] = start[4] + (VT + 0.05) * np.array([np.cos(direction[4]), np.sin(direction[4])])
            heard[4, 0] = True
        args = (start, direction, n_steps, cov, beacons, heard, MODEL, UKF, objective, exact)
        fast = propagate_edges(*args, compiled=True)
        slow = propagate_edges(*args, compiled=False)
        for a, b in zip(fast, slow):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert np.array_equal(a, b, equal_nan=True)
        assert np.array_equal(np.signbit(fast[0]), np.signbit(slow[0]))
        if E > 4:
            assert not fast[2][4]
        if E > 2:
            assert not fast[2][2]
        assert fast[2].any()
