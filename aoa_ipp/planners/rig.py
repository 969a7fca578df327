"""Planner 2: the rapidly-exploring information gathering tree (RIG-tree) baseline.

Hollinger & Sukhatme, "Sampling-based robotic information gathering algorithms", IJRR 2014,
Algorithm 1 (RIG-tree), adapted as a receding-horizon waypoint selector with the same
objective and UKF as LSLA (docs/MODEL.md §Planners / RIG-tree):

1. Root = the filter's current estimate and covariance. For ``n_samples`` iterations: draw
   ``x_samp`` uniformly in the box; ``x_feasible`` = Steer(nearest open node, x_samp, step);
   for every open node within ``r_near`` of ``x_feasible`` (in index order) extend an edge
   ``x_new`` = Steer(node, x_feasible, step) and propagate the node's belief along it; the
   new node's cost is its path length; a new node that is dominated (another node within
   ``prune_radius`` with cost <= and objective <=) is pruned; a node whose cost exceeds
   ``budget`` is closed (kept as an end point, never extended).
2. Best node = least objective among closed nodes (among all non-root nodes if none is
   closed); the next waypoint is the root's child on the path to it.
3. The vehicle turns toward the waypoint at most at omega_max and replans when the
   waypoint is reached (within V*T) or after ``replan_every`` steps.

Belief propagation along an edge (the adaptation). An edge is a whole number ``n`` of
Eq. 1 steps of length V*T along the straight line from the parent: Steer rounds the
distance to the nearest multiple of V*T (at most ``floor(step / (V T))`` steps; a target
closer than V*T/2 gives no edge). So every propagation step is an exact step of the
vehicle, no partial step is needed, and a node's cost is exactly ``n V T`` more than its
parent's. At step ``s`` of an edge the mean is put on the edge, ``[p0 + s V T u, theta]``
with ``theta`` the edge direction (the heading of the mean is *set* to the edge direction;
its variance is not changed); then :func:`aoa_ipp.ukf.predict` with ``omega = 0`` and
:func:`aoa_ipp.ukf.covariance_update` with R at the predicted mean and the beacons the
vehicle hears now (``belief.heard``), which stay where they are now (as in LSLA). The
node's covariance is the updated one. Node objective: :func:`aoa_ipp.objectives.score` of
the node's updated covariance, or for ``objective="predicted"`` of the predicted
covariance of the edge's last step. The proximity constraint (Eq. 16) is checked at every
position of the edge, not only at its end: an edge passing closer than ``d_min`` to an
active beacon gives no node; so does an edge whose covariance lost positive definiteness.
Edges ignore the turn-rate limit (RIG plans for a point robot, and the heading of the
mean jumps to each edge's direction); the vehicle follows the plan with the saturated
pursuit of step 3, so the tree's beliefs are an approximation of the flown path.

Batching: all edges of one iteration, of all runs replanning at the same decision, are
propagated together, one :func:`~aoa_ipp.ukf.predict` and one
:func:`~aoa_ipp.ukf.covariance_update` call per propagation step; edges are sorted by their
number of steps so the edges still active at step ``s`` are a prefix of the batch. The
UKF functions are elementwise over the batch, and every run draws its samples from its own
generator, so a run's tree and decision do not depend on the other runs (bit for bit).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import ukf as ukf_mod
from ..angles import wrap
from ..model import ModelParams
from ..objectives import OBJECTIVES, score
from ..ukf import UKFParams
from .._numba import HAVE_NUMBA, kernel_array
from .lsla_kernel import expand_level, kernel_constants, propagate_straight
from ..registry import PlannerSpec, register_planner
from ..schema import ParamError, Params, param, rules
from .base import (Belief, Decision, LookaheadUKFParams, Planner, exact_param, lookahead_ukf_param,
                   params_from_args as _params)


@dataclass
class RIGTreeNodes:
    """The tree one run built at one replan (M nodes; node 0 is the root).

    position (M, 2) km; heading (M,) rad (the root's is the estimate's, the others' the
    direction of the edge into them); cov (M, 3, 3) the node's (updated) covariance;
    cost (M,) path length from the root, km; objective (M,) the node's objective;
    parent (M,) int, -1 for the root; closed (M,) bool (cost > budget); best: index of the
    best node; waypoint_node: index of the root's child on the path to it (-1 if the tree
    has no node but the root).
    """

    position: np.ndarray
    heading: np.ndarray
    cov: np.ndarray
    cost: np.ndarray
    objective: np.ndarray
    parent: np.ndarray
    closed: np.ndarray
    best: int = 0
    waypoint_node: int = -1

    @property
    def size(self) -> int:
        return int(self.cost.shape[0])


@dataclass
class RIGState:
    """Per-batch state of :class:`RIGTree` for N runs.

    rngs : list of N generators (advanced in place by each replan: n_samples x 2 uniforms);
    waypoint (N, 2) current waypoints, NaN before the first plan; steps_since_replan (N,)
    int; best_cost (N,) objective of the best node of the current plan; trees: list of N
    :class:`RIGTreeNodes` (the last tree each run built, None before the first).
    """

    rngs: list
    waypoint: np.ndarray
    steps_since_replan: np.ndarray
    best_cost: np.ndarray
    trees: list = field(default_factory=list)


class _GrowingTree:
    """Append-only node arrays of one run's tree, with capacity doubling."""

    def __init__(self, mean, cov, objective, capacity: int = 64):
        self.n = 0
        self.position = np.empty((capacity, 2))
        self.heading = np.empty(capacity)
        self.cov = np.empty((capacity, 3, 3))
        self.cost = np.empty(capacity)
        self.objective = np.empty(capacity)
        self.parent = np.empty(capacity, dtype=np.int64)
        self.closed = np.empty(capacity, dtype=bool)
        self.append(mean[:2], mean[2], cov, 0.0, objective, -1, False)

    def _grow(self):
        cap = 2 * self.cost.shape[0]
        for name in ("position", "heading", "cov", "cost", "objective", "parent", "closed"):
            old = getattr(self, name)
            new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)

    def append(self, position, heading, cov, cost, objective, parent, closed):
        if self.n == self.cost.shape[0]:
            self._grow()
        i = self.n
        self.position[i] = position
        self.heading[i] = heading
        self.cov[i] = cov
        self.cost[i] = cost
        self.objective[i] = objective
        self.parent[i] = parent
        self.closed[i] = closed
        self.n += 1

    def freeze(self) -> RIGTreeNodes:
        n = self.n
        return RIGTreeNodes(self.position[:n].copy(), self.heading[:n].copy(), self.cov[:n].copy(),
                            self.cost[:n].copy(), self.objective[:n].copy(),
                            self.parent[:n].copy(), self.closed[:n].copy())


def best_node(tree: RIGTreeNodes) -> int:
    """Index of the best node: least objective among closed nodes, else among non-root nodes.

    Returns 0 (the root) when the tree holds nothing else. Ties go to the lowest index.
    """
    if tree.size <= 1:
        return 0
    candidates = np.flatnonzero(tree.closed)
    if candidates.size == 0:
        candidates = np.arange(1, tree.size)
    return int(candidates[np.argmin(tree.objective[candidates])])


def root_child_on_path(tree: RIGTreeNodes, node: int) -> int:
    """The ancestor of ``node`` whose parent is the root (-1 if ``node`` is the root)."""
    if node == 0:
        return -1
    while tree.parent[node] != 0:
        node = int(tree.parent[node])
    return node


def _edge_step(mean, cov, beacons, heard, model, ukf, exact):
    """One straight step (omega = 0) of E beliefs: (predicted cov, updated cov), each (E, 3, 3).

    The look-ahead engine computes this UKF step (one child per parent; ``exact`` as in
    :func:`aoa_ipp.planners.lsla_kernel.kernel_constants`); without numba the numpy
    reference (libm's atan2) is used.
    """
    if HAVE_NUMBA:
        out = expand_level(kernel_array(mean), kernel_array(cov), _ZERO_TURN,
                           kernel_array(beacons), kernel_array(heard), 1,
                           *kernel_constants(model, ukf, exact), True, True)
        return out[1][:, 0], out[2][:, 0]
    m1, Pp, pts = ukf_mod.predict(mean, cov, np.zeros(mean.shape[0]), model, ukf, check=False)
    return Pp, ukf_mod.covariance_update(m1, Pp, heard, beacons, model, ukf, points=pts, check=False)


_ZERO_TURN = np.zeros(1)


def propagate_edges(start, direction, n_steps, cov, beacons, heard, model: ModelParams,
                    ukf: UKFParams, objective: str, exact: bool, compiled: bool = HAVE_NUMBA):
    """Propagate beliefs along E straight edges of ``n_steps`` Eq. 1 steps each (batched).

    Shapes: start (E, 2) the parents' positions, direction (E,) edge headings, n_steps (E,)
    int >= 1, cov (E, 3, 3) the parents' covariances, beacons (E, B, 2), heard (E, B).
    At step s the mean is ``[start + s V T u, direction]``; predict with omega = 0, then the
    covariance-only update (R at the predicted mean). Returns ``(cov (E, 3, 3), objective
    (E,), feasible (E,))``: the end covariance, its objective (``predicted``: the last
    predicted covariance) and whether every position of the edge keeps ``d_min`` from the
    heard beacons and the covariance stayed positive definite (objective finite). ``exact``:
    libm's atan2 in the look-ahead (``RIGParams.exact``). ``compiled``: the whole loop in one
    call of :func:`aoa_ipp.planners.lsla_kernel.propagate_straight` (the default with numba),
    else step by step from Python (the oracle of the compiled loop, bit for bit).
    """
    E = start.shape[0]
    VT = model.V * model.T
    order = np.argsort(-n_steps, kind="stable")  # longest first: active edges are a prefix
    start, direction, n_steps = start[order], direction[order], n_steps[order]
    beacons, heard = beacons[order], heard[order]
    u = np.stack([np.cos(direction), np.sin(direction)], axis=-1)
    d_min2 = model.d_min**2
    if compiled and E:  # propagate_straight copies the parents' covariances itself
        P, P_pred_last, feasible = propagate_straight(
            kernel_array(start, dtype=float), kernel_array(u),
            kernel_array(direction, dtype=float), kernel_array(n_steps, dtype=np.int64),
            kernel_array(cov[order], dtype=float), kernel_array(beacons, dtype=float),
            kernel_array(heard, dtype=np.bool_), float(d_min2), *kernel_constants(model, ukf, exact))
    else:
        P = np.array(cov[order], dtype=float)
        feasible = np.ones(E, dtype=bool)
        P_pred_last = np.empty_like(P)
        mean = np.empty((E, 3))
        mean[:, 2] = direction
        for s in range(int(n_steps.max()) if E else 0):
            k = int(np.count_nonzero(n_steps > s))
            mean[:k, :2] = start[:k] + (s * VT) * u[:k]
            Pp, P[:k] = _edge_step(mean[:k], P[:k], beacons[:k], heard[:k], model, ukf, exact)
            ending = n_steps[:k] == s + 1
            P_pred_last[:k][ending] = Pp[ending]
            pos = start[:k] + ((s + 1) * VT) * u[:k]
            off = beacons[:k] - pos[:, None, :]
            close = heard[:k] & ((off[..., 0] ** 2 + off[..., 1] ** 2) < d_min2)
            feasible[:k] &= ~close.any(axis=-1)
    obj = score(P_pred_last if objective == "predicted" else P, objective)
    feasible &= np.isfinite(obj)
    inverse = np.empty(E, dtype=np.int64)
    inverse[order] = np.arange(E)
    return P[inverse], obj[inverse], feasible[inverse]


@dataclass(frozen=True)
class RIGParams(Params):
    """Parameters of the RIG-tree planner (docs/MODEL.md §Planners / RIG-tree).

    Defaults (the paper does not give them; V = 0.030 km/s, T = 1 s, omega_max = 0.1 rad/s,
    so the minimum turn radius is V / omega_max = 0.3 km and a U-turn takes ~31 s / ~0.94 km):

    - ``step = 1.0`` km (33 steps, 33 s of flight): about three turn radii, so the
      straight edges of the tree are paths the vehicle can actually follow after turning
      onto them, while 10-20 km boxes still take 10-20 edges to cross; belief propagation
      costs one UKF predict + update per 0.03 km, so a longer step makes every edge dearer.
    - ``budget = 3.0`` km (100 s of flight, three edges deep): far beyond LSLA's look-ahead
      (l V T = 0.09 km for l = 3) so RIG sees how the bearing geometry changes over km, yet
      short enough that the tree stays tractable (its size grows roughly like
      n_samples^(budget/step)) and that mobile beacons (0.05 km/s), which the tree holds
      still, have not moved too far by the horizon.
    - ``prune_radius = 1.0`` km (one step): with ``r_near`` covering the tree every open
      node extends toward every sample, so the tree grows like n_samples^2 or faster and
      pruning is what keeps RIG usable. A node within one edge of a node that is both
      cheaper and better informed is not worth growing. Measured for one vehicle, 10 km
      box, n_samples = 81, r_near = 10: 0.25 km gave ~4100 nodes and ~14 s per replan,
      0.5 km ~1200 nodes and ~4 s, 1.0 km ~40-220 nodes and ~1-2.5 s, for a best-node
      det only 2-3 times higher.
    - ``replan_every = 30`` decisions (30 s, 0.9 km): a little under the time to fly one full
      step, so the plan is refreshed at least once per edge even if the waypoint is never
      reached within V*T (a waypoint inside the turning circle makes the vehicle orbit it)
      and before the tree's still-beacon assumption has gone stale.

    Note on ``r_near``: the nearest open node is always within ``step`` of ``x_feasible``,
    so with ``r_near >= step`` the tree always grows, and ``r_near`` only drops the open
    nodes farther than ``r_near`` from the sample's feasible point; these exist only when
    the tree spans more than ``r_near`` (``budget + step`` > ``r_near``). With the defaults
    (tree radius <= 4 km) r_near = 4 and 10 build nearly the same trees; a larger ``step``
    and ``budget`` (e.g. 2 and 4 km, or step 4 km) make r_near = 4 prune connections as in
    the paper's Fig. 4, at 2-3 times the cost per replan.

    ``around_vehicle = h`` draws the samples in ``[x - h, x + h] x [y - h, y + h]`` around the
    estimated position of each replan instead of the fixed box (the same uniforms of the
    run's stream, so the stream does not move); ``bounds`` is then unused. The paper does not
    say where its samples come from; a fixed box far larger than the vehicle's reach spends
    most samples on directions the tree cannot follow (scenarios 4-5: a 7 x 37 km box).
    """

    n_samples: int = param(81, rules.at_least(1), doc="sampled waypoints (RIG iterations) per "
                           "replan (the paper: up to 81)")
    r_near: float = param(10.0, rules.positive(), unit="km", doc="near radius (the paper: 4 "
                          "and 10)")
    step: float = param(1.0, rules.positive(), unit="km", doc="Steer's maximum edge length, "
                        ">= V*T")
    budget: float = param(3.0, rules.positive(), unit="km", doc="path-length budget of the "
                          "tree; nodes beyond it are closed")
    prune_radius: float = param(1.0, rules.non_negative(), unit="km",
                                doc="co-location radius of the pruning test")
    replan_every: int = param(30, rules.at_least(1), unit="steps",
                              doc="replan after this many decisions at the latest")
    objective: str = param("posterior", rules.one_of(*OBJECTIVES), doc="node objective")
    bounds: tuple[float, float, float, float] | None = param(
        None, rules.optional(rules.each(rules.finite())), unit="km",
        doc="sampling box [xmin, xmax, ymin, ymax]; null = the scenario's box (Scenario.box)")
    around_vehicle: float | None = param(
        None, rules.optional(rules.positive()), unit="km",
        doc="half-width of a sampling square centred on the vehicle's estimate at each "
            "replan, used instead of the box; null = sample in the box")
    lookahead_ukf: LookaheadUKFParams = lookahead_ukf_param()
    exact: bool = exact_param()

    def check(self):
        b = self.bounds
        if b is not None and not (b[0] < b[1] and b[2] < b[3]):
            raise ParamError("bounds", "must be [xmin, xmax, ymin, ymax] with xmin < xmax and "
                             f"ymin < ymax (got {list(b)!r})")

    def check_model(self, model):
        if self.step < model.V * model.T:
            raise ParamError("step", f"must be >= one step of flight V*T = "
                             f"{model.V * model.T!r} km (got {self.step!r})")


class RIGTree(Planner):
    """RIG-tree receding-horizon waypoint planner (docs/MODEL.md §Planners / RIG-tree; Hollinger &
    Sukhatme 2014), with the parameters of :class:`RIGParams`.

    ``RIGTree(params, bounds=...)`` or ``RIGTree(n_samples=..., ...)``; ``bounds`` (the box
    samples are drawn in, km) defaults to ``params.bounds``, else (-10, 10, -10, 10).
    """

    name = "rig"
    plan_points = 1

    def __init__(self, *args, bounds=None, **kw):
        p = _params(RIGParams, args, kw)
        if bounds is not None:
            p = p.replace(bounds=tuple(bounds))
        self.params = p
        self.n_samples, self.r_near, self.step, self.budget = p.n_samples, p.r_near, p.step, p.budget
        self.prune_radius, self.replan_every, self.objective = p.prune_radius, p.replan_every, p.objective
        self.bounds = p.bounds if p.bounds is not None else (-10.0, 10.0, -10.0, 10.0)
        self.around_vehicle = p.around_vehicle

    def _max_steps(self, model: ModelParams) -> int:
        self.params.check_model(model)
        return max(1, int(np.floor(self.step / (model.V * model.T) + 1e-9)))

    def init_state(self, rngs, model: ModelParams) -> RIGState:
        self._max_steps(model)
        n = len(rngs)
        return RIGState(rngs=list(rngs), waypoint=np.full((n, 2), np.nan),
                        steps_since_replan=np.zeros(n, dtype=np.int64),
                        best_cost=np.full(n, np.nan), trees=[None] * n)

    # ---- planning -------------------------------------------------------------------
    def build_trees(self, means, covs, beacons, heard, rngs, model: ModelParams, ukf: UKFParams):
        """Grow one RIG-tree per run, all runs in lockstep (step 1 of the algorithm).

        Shapes: means (R, 3), covs (R, 3, 3), beacons (R, B, 2), heard (R, B); rngs a list
        of R generators (each draws ``n_samples x 2`` uniforms, scaled to the box or, with
        ``around_vehicle``, to the square around ``means[r, :2]``). Returns R :class:`RIGTreeNodes`
        with ``best`` and ``waypoint_node`` filled in.
        """
        R = means.shape[0]
        VT = model.V * model.T
        n_max = self._max_steps(model)
        xmin, xmax, ymin, ymax = self.bounds
        lo = np.broadcast_to(np.array([xmin, ymin]), (R, 2))
        hi = np.broadcast_to(np.array([xmax, ymax]), (R, 2))
        if self.around_vehicle is not None:
            lo, hi = means[:, :2] - self.around_vehicle, means[:, :2] + self.around_vehicle
        samples = [lo[r] + (hi[r] - lo[r]) * rng.uniform(size=(self.n_samples, 2))
                   for r, rng in enumerate(rngs)]
        root_obj = score(covs, self.objective)
        trees = [_GrowingTree(means[r], covs[r], root_obj[r]) for r in range(R)]
        for j in range(self.n_samples):
            # Gather the edges of every run for this iteration.
            e_run, e_parent, e_dir, e_n = [], [], [], []
            for r, tree in enumerate(trees):
                pos = tree.position[: tree.n]
                open_ = np.flatnonzero(~tree.closed[: tree.n])
                d = samples[r][j] - pos[open_]
                dist = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
                i = int(np.argmin(dist))
                nearest = pos[open_[i]]
                x_feas = nearest + d[i] * (min(1.0, self.step / dist[i]) if dist[i] > 0 else 0.0)
                d = x_feas - pos[open_]
                dist = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
                steps = np.minimum(np.rint(dist / VT), n_max).astype(np.int64)
                sel = (dist <= self.r_near) & (steps >= 1)
                if not sel.any():
                    continue
                e_run.append(np.full(int(sel.sum()), r))
                e_parent.append(open_[sel])
                e_dir.append(np.arctan2(d[sel, 1], d[sel, 0]))
                e_n.append(steps[sel])
            if not e_run:
                continue
            e_run = np.concatenate(e_run)
            e_parent = np.concatenate(e_parent)
            e_dir = np.concatenate(e_dir)
            e_n = np.concatenate(e_n)
            start = np.stack([trees[r].position[p] for r, p in zip(e_run, e_parent)])
            cov0 = np.stack([trees[r].cov[p] for r, p in zip(e_run, e_parent)])
            cov1, obj, feasible = propagate_edges(start, e_dir, e_n, cov0, beacons[e_run],
                                                  heard[e_run], model, ukf, self.objective,
                                                  self.params.exact)
            length = e_n * VT
            end = start + length[:, None] * np.stack([np.cos(e_dir), np.sin(e_dir)], axis=-1)
            # Add run by run, in near-node order, pruning against the tree as it grows
            # (Hollinger's sequential loop; propagation did not depend on the other new nodes).
            for r in np.unique(e_run):
                tree = trees[r]
                for e in np.flatnonzero((e_run == r) & feasible):
                    cost = tree.cost[e_parent[e]] + length[e]
                    n = tree.n
                    d = tree.position[:n] - end[e]
                    near = (d[:, 0] ** 2 + d[:, 1] ** 2) <= self.prune_radius**2
                    if np.any(near & (tree.cost[:n] <= cost) & (tree.objective[:n] <= obj[e])):
                        continue
                    tree.append(end[e], e_dir[e], cov1[e], cost, obj[e], e_parent[e],
                                cost > self.budget)
        out = []
        for tree in trees:
            t = tree.freeze()
            t.best = best_node(t)
            t.waypoint_node = root_child_on_path(t, t.best)
            out.append(t)
        return out

    def _fallback_waypoint(self, mean, beacons, heard):
        """Waypoint when the tree has no node but the root: one step away from the nearest
        heard beacon (straight ahead if none is heard)."""
        if heard.any():
            off = mean[:2] - beacons[heard]
            i = int(np.argmin((off**2).sum(axis=-1)))
            direction = np.arctan2(off[i, 1], off[i, 0])
        else:
            direction = mean[2]
        return mean[:2] + self.step * np.array([np.cos(direction), np.sin(direction)])

    def _decide(self, state: RIGState, belief: Belief, model: ModelParams, ukf: UKFParams):
        mean = np.asarray(belief.mean, dtype=float)
        N = mean.shape[0]
        if state is None or len(state.rngs) != N:
            raise ValueError("RIGTree.decide needs the state from init_state for the same N runs")
        VT = model.V * model.T
        waypoint = state.waypoint.copy()
        steps = state.steps_since_replan.copy()
        best_cost = state.best_cost.copy()
        trees = list(state.trees)
        with np.errstate(invalid="ignore"):
            reached = np.hypot(*(waypoint - mean[:, :2]).T) <= VT
        replan = np.isnan(waypoint).any(axis=1) | reached | (steps >= self.replan_every)
        idx = np.flatnonzero(replan)
        if idx.size:
            cov = np.asarray(belief.cov, dtype=float)
            beacons = np.asarray(belief.beacons, dtype=float)
            heard = np.asarray(belief.heard, dtype=bool)
            new = self.build_trees(mean[idx], cov[idx], beacons[idx], heard[idx],
                                   [state.rngs[i] for i in idx], model, ukf)
            for i, tree in zip(idx, new):
                trees[i] = tree
                if tree.waypoint_node >= 0:
                    waypoint[i] = tree.position[tree.waypoint_node]
                    best_cost[i] = tree.objective[tree.best]
                else:
                    waypoint[i] = self._fallback_waypoint(mean[i], beacons[i], heard[i])
                    best_cost[i] = tree.objective[0]
                steps[i] = 0
        omega = turn_toward(mean, waypoint, model)
        steps += 1
        decision = Decision(omega=omega, cost=best_cost.copy(), branch=omega[:, None],
                            plan=waypoint[:, None, :].copy())
        return decision, RIGState(state.rngs, waypoint, steps, best_cost, trees)


def turn_toward(mean, waypoint, model: ModelParams):
    """Turn rate toward the waypoint, saturated at omega_max (docs/MODEL.md §Planners / RIG-tree, step 3;
    at ``model.turn_limit``, omega_max / 2 under ``scenario.turn_reading=arc_over_T``).

    ``omega = clip(wrap(atan2(wy - y, wx - x) - phi) / T, -omega_max, omega_max)``;
    mean (N, 3), waypoint (N, 2) -> (N,).
    """
    d = waypoint - mean[:, :2]
    err = wrap(np.arctan2(d[:, 1], d[:, 0]) - mean[:, 2])
    return np.clip(err / model.T, -model.turn_limit, model.turn_limit)  # omega_max by default


def _build(params: RIGParams, scenario) -> RIGTree:
    """``bounds: null`` samples in the scenario's box (:attr:`Scenario.box`)."""
    if params.bounds is None and scenario is not None:
        return RIGTree(params, bounds=scenario.box)
    return RIGTree(params)


SPEC = register_planner(PlannerSpec(
    name="rig", params=RIGParams, build=_build, report_keys=("r_near", "n_samples"),
    nodes_per_decision=lambda p: p.n_samples, plan="waypoint", group_key="r_near",
    doc="RIG-tree receding-horizon waypoint planner (Hollinger & Sukhatme 2014)"))
