"""Deep look-ahead by pruned tree search over beliefs (``planner=tree``, docs/MODEL.md §Planners).

The covariance of a node does not depend on future measurement values (the update is
covariance-only, R at the predicted mean), so looking ahead is a deterministic search over
beliefs. The tree has ``depth`` levels; every node has ``m`` children with the turn rates
``np.linspace(-turn_limit, turn_limit, m)`` (as LSLA; ``turn_limit`` is ``omega_max``
unless ``scenario.turn_reading`` says otherwise), each held for ``hold`` filter steps,
evaluated by :func:`aoa_ipp.planners.belief_search.expand` (the compiled LSLA level
kernel). Branch cost, terminal cost and feasibility (Eq. 16, finite objective, at every
filter step) are those of :mod:`aoa_ipp.planners.belief_search`.

Pruning, after each level but the last, per run:

1. infeasible nodes are dropped (no feasible branch passes through them);
2. ``beam = K > 0``: keep the K nodes of least partial cost (the cost of the branch if it
   ended there, terminal cost included; ties to the lower index);
3. ``dominance``: reduced value iteration (Atanasov et al., ICRA 2014, the eps-delta
   algebraic redundancy): in order of partial cost, a node is dropped when an already kept
   node of the same run is within ``prune_radius`` km in position and ``prune_heading`` rad
   in heading (wrapped) and dominates it: its partial cost is <= and its covariance is
   below ``(1 + prune_tol)`` times the node's, ``P_j < (1 + eps) P_i`` in the Loewner order
   (strictly: ``(1 + eps) P_i - P_j`` positive definite). The node of least partial cost is
   never dropped.

Kept nodes stay in lexicographic order of their branches (first level most significant),
so with no pruning (``beam = 0``, ``dominance = False``) and ``hold = 1`` the chosen leaf
is the first minimum over the same costs as LSLA's, and the decision equals LSLA(l=depth, m)
bit for bit. If no branch of a run is feasible the vehicle steers away
(:func:`aoa_ipp.planners.belief_search.steer_away`). Every step is elementwise over nodes
or a reduction within one run's nodes, so a run's decision does not depend on the batch.

Decision: ``branch (N, depth)`` the turn rates of the chosen branch's levels, ``plan (N,
depth, 2)`` its level-end positions, ``cost`` the chosen branch's cost.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import ModelParams
from ..registry import PlannerSpec, register_planner
from ..schema import Params, param, rules
from ..ukf import UKFParams
from .base import Belief, LookaheadUKFParams, exact_param, lookahead_ukf_param
from .belief_search import (BeliefSearch, beacons_at, belief_arrays,
                            branch_cost_param, expand, objective_value,
                            feasible, finish, kernel_constants)
from .lsla import node_objective
from .._numba import kernel_array, njit as _njit
from ..kernels import chol3 as _chol3, wrap as _wrap
from .lsla_kernel import expand_level, expand_nodes


@dataclass(frozen=True)
class TreeParams(Params):
    """Parameters of the pruned tree search (module docstring; docs/MODEL.md §Planners).

    Defaults (docs/MODEL.md §Tree search): a 20 s horizon, 10 levels of 2 s, 3 turn rates, a
    beam of 27; under 20 ms per decision on one core (``python bench/bench.py --only deep``).
    """

    depth: int = param(10, rules.at_least(1), unit="levels", doc="tree depth")
    hold: int = param(2, rules.at_least(1), unit="steps",
                      doc="filter steps per level (the level's turn rate is held)")
    m: int = param(3, rules.at_least(2), doc="children per node: turn rates evenly spaced "
                   "over [-omega_max, omega_max]")
    beam: int = param(27, rules.at_least(0), doc="partial branches kept per depth (0 = all)")
    dominance: bool = param(False, doc="drop nodes dominated by a nearby kept node "
                            "(reduced value iteration)")
    prune_radius: float = param(0.03, rules.non_negative(), unit="km",
                                doc="dominance: how near in position")
    prune_heading: float = param(0.05, rules.non_negative(), unit="rad",
                                 doc="dominance: how near in heading")
    prune_tol: float = param(0.05, rules.non_negative(),
                             doc="dominance: P_j < (1 + prune_tol) P_i in the Loewner order")
    objective: str = branch_cost_param("objective")
    branch: str = branch_cost_param("branch")
    discount: float = branch_cost_param("discount")
    terminal_weight: float = branch_cost_param("terminal_weight")
    predict_beacons: bool = branch_cost_param("predict_beacons")
    lookahead_ukf: LookaheadUKFParams = lookahead_ukf_param()
    exact: bool = exact_param()


@_njit
def dominance_keep(order, run, pos, heading, cov, cost, radius, dheading, tol):
    """Greedy eps-delta pruning (module docstring, item 3) of M nodes -> keep (M,) bool.

    order (M,) visits the nodes run by run, each run's in increasing partial cost; run (M,),
    pos (M, 2), heading (M,), cov (M, 3, 3), cost (M,).
    """
    M = order.shape[0]
    keep = np.zeros(run.shape[0], dtype=np.bool_)
    kept = np.empty(M, dtype=np.int64)
    n_kept = 0
    D = np.empty((3, 3))
    L = np.empty((3, 3))
    current = -1
    for a in range(M):
        i = order[a]
        if run[i] != current:
            current = run[i]
            n_kept = 0
        dominated = False
        for b in range(n_kept):
            j = kept[b]
            if cost[j] > cost[i]:
                continue
            if (pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2 > radius * radius:
                continue
            if abs(_wrap(heading[i] - heading[j])) > dheading:
                continue
            for r in range(3):
                for c in range(3):
                    D[r, c] = (1.0 + tol) * cov[i, r, c] - cov[j, r, c]
            if _chol3(1.0, D, L):
                dominated = True
                break
        if not dominated:
            keep[i] = True
            kept[n_kept] = i
            n_kept += 1
    return keep


# --------------------------------------------------------------------------------------
# The whole search in one compiled call (the engine's entry point for the tree): the same
# levels, node evaluations, costs, pruning and choice as TreeSearch.search's Python loop,
# which stays the exact slow path (``compiled=False``) and the oracle in the tests.

@_njit
def _extend(to_turns, to_way, row, turns, waypoints, parent, j, turn, node_mean):
    """Row ``row`` of ``to_turns`` / ``to_way``: the branch of node ``parent`` (its j - 1
    turn-rate indices and level-end positions) extended by a child at level j."""
    for d in range(j - 1):
        to_turns[row, d] = turns[parent, d]
        to_way[row, d, 0] = waypoints[parent, d, 0]
        to_way[row, d, 1] = waypoints[parent, d, 1]
    to_turns[row, j - 1] = turn
    to_way[row, j - 1, 0] = node_mean[0]
    to_way[row, j - 1, 1] = node_mean[1]


@_njit
def _search_levels(mean0, cov0, beacons, velocity, heard, omegas, depth, hold, beam, dominance,
                   radius, dheading, tol, objective, leaf_only, discounted, factors, predict_beacons, d_min,
                   V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact):
    """TreeSearch.search's loop for N runs with ``terminal_weight = 0`` and an objective of
    ``belief_search.COMPILED_OBJECTIVES``; ``factors[s - 1]`` is BranchCost's ``discount ** (s - 1)`` (computed
    by Python's pow, as BranchCost does), used where ``discounted``. Returns ``(cost (N,), turns (N, depth) int, waypoints (N, depth, 2),
    done (N,) bool, evaluated)``; rows not ``done`` (no feasible branch) are undefined."""
    n = mean0.shape[0]
    m = omegas.shape[0]
    run = np.arange(n)
    mean = mean0.copy()
    cov = cov0.copy()
    cost = np.zeros(n)
    turns = np.zeros((n, depth), dtype=np.int64)
    waypoints = np.zeros((n, depth, 2))
    chosen = np.full(n, np.inf)
    best_turns = np.zeros((n, depth), dtype=np.int64)
    best_way = np.zeros((n, depth, 2))
    best_q = np.zeros(n, dtype=np.int64)
    done = np.zeros(n, dtype=np.bool_)
    evaluated = 0
    step = 0
    for j in range(1, depth + 1):
        M = run.shape[0]
        if M == 0:
            break
        C = M * m
        child_run = np.empty(C, dtype=np.int64)
        k = np.empty(C, dtype=np.int64)
        ccost = np.empty(C)
        for p in range(M):
            for c in range(m):
                child_run[p * m + c] = run[p]
                k[p * m + c] = c
                ccost[p * m + c] = cost[p]
        ok = np.ones(C, dtype=np.bool_)
        own = np.empty((C, 1))
        for c in range(C):
            own[c, 0] = omegas[k[c]]
        for h in range(hold):
            step += 1
            b = beacons + (step * T) * velocity if predict_beacons else beacons
            # the search's last nodes have no children: their covariances are not stored, and
            # with the predicted objective nothing uses their update (as LSLA's leaf level)
            last = j == depth and h == hold - 1
            update = not (last and objective == 1)
            if h == 0:
                out = expand_level(mean, cov, omegas, b[run], heard[run], np.int64(1), V, T, qdiag, sigma2,
                                   sigma2_min, range_linear, wm, wc, lam, redraw, exact, update, not last)
            else:
                out = expand_nodes(mean, cov, own, b[child_run], heard[child_run], np.int64(1), V, T, qdiag,
                                   sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact, update, not last)
            evaluated += C
            m_pred, p_upd, clearance = out[0], out[2], out[3]
            det_pred, det_upd, tr_upd, pd_pred, pd_upd = out[4], out[5], out[6], out[7], out[8]
            factor = factors[step - 1]
            P = m_pred.shape[0]
            w = m_pred.shape[1]
            for a in range(P):
                for c in range(w):
                    i = a * w + c
                    obj = objective_value(objective, det_pred[a, c], det_upd[a, c], tr_upd[a, c],
                                          pd_pred[a, c], pd_upd[a, c])
                    ok[i] = ok[i] & (not (clearance[a, c] < d_min)) & np.isfinite(obj)
                    if leaf_only:
                        ccost[i] = obj
                    elif discounted:
                        ccost[i] = ccost[i] + factor * obj
                    else:
                        ccost[i] = ccost[i] + obj
            mean = m_pred.reshape(C, 3)
            cov = p_upd.reshape(p_upd.shape[0] * w, 3, 3)  # empty after the last nodes
        # keep the feasible children; prune them unless this is the last level
        keep = np.flatnonzero(ok)
        if j < depth and keep.size and (beam > 0 or dominance):  # else every one is kept
            K = keep.size
            sel = np.empty(K, dtype=np.int64)
            n_sel = 0
            start = 0
            while start < K:  # runs are contiguous and ascending among the nodes
                stop = start
                while stop < K and child_run[keep[stop]] == child_run[keep[start]]:
                    stop += 1
                seg = keep[start:stop]
                order = np.argsort(ccost[seg], kind="mergesort")  # stable: ties to the index
                take = order.shape[0] if beam == 0 else min(beam, order.shape[0])
                for q in range(take):
                    sel[n_sel] = start + order[q]
                    n_sel += 1
                start = stop
            sel = sel[:n_sel]
            if dominance:
                idx = keep[sel]
                pos = np.ascontiguousarray(mean[idx, :2])
                heading = np.ascontiguousarray(mean[idx, 2])
                sub_keep = dominance_keep(np.arange(n_sel), child_run[idx], pos, heading,
                                          np.ascontiguousarray(cov[idx]), ccost[idx], radius,
                                          dheading, tol)
                sel = sel[sub_keep]
            keep = keep[np.sort(sel)]
        parent = keep // m
        if j == depth:
            # the last level: the first minimum per run over the kept nodes (in lexicographic
            # order), whose branch is its parent's plus its own turn rate
            for q in range(keep.size):
                c = keep[q]
                r = child_run[c]
                if not done[r] or ccost[c] < chosen[r]:
                    done[r] = True
                    chosen[r] = ccost[c]
                    best_q[r] = q
            for r in range(n):
                if done[r]:
                    q = best_q[r]
                    _extend(best_turns, best_way, r, turns, waypoints, parent[q], j, k[keep[q]],
                            mean[keep[q]])
            break
        new_turns = np.zeros((keep.size, depth), dtype=np.int64)
        new_way = np.zeros((keep.size, depth, 2))
        for q in range(keep.size):
            _extend(new_turns, new_way, q, turns, waypoints, parent[q], j, k[keep[q]], mean[keep[q]])
        turns, waypoints = new_turns, new_way
        run = child_run[keep]
        mean = np.ascontiguousarray(mean[keep])
        cov = np.ascontiguousarray(cov[keep])
        cost = ccost[keep]
    return chosen, best_turns, best_way, done, evaluated


class TreeSearch(BeliefSearch):
    """Pruned deep look-ahead (module docstring); memoryless (``state`` passed through)."""

    name = "tree"

    params_class = TreeParams
    levels_field = "depth"

    def turn_rates(self, model: ModelParams) -> np.ndarray:
        """The m turn rates of every node, evenly spaced over ``[-turn_limit, turn_limit]``,
        computed once per (frozen) model and kept: the search only reads them."""
        cached = getattr(self, "_turn_rates", None)
        if cached is None or cached[0] is not model:
            cached = (model, np.linspace(-model.turn_limit, model.turn_limit, self.params.m))
            self._turn_rates = cached
        return cached[1]

    def _prune(self, run, mean, cov, ranked):
        """Indices (ascending) of the nodes kept by the beam and dominance rules."""
        p = self.params
        idx = np.arange(run.shape[0])
        order = np.lexsort((idx, ranked, run))  # by run, then partial cost, then index
        if p.beam:
            first = np.searchsorted(run[order], run[order], side="left")
            order = order[np.arange(order.shape[0]) - first < p.beam]
        if p.dominance:
            keep = dominance_keep(order, run, kernel_array(mean[:, :2]),
                                  kernel_array(mean[:, 2]), cov, ranked,
                                  p.prune_radius, p.prune_heading, p.prune_tol)
            order = order[keep[order]]
        return np.sort(order)

    def search(self, belief: Belief, model: ModelParams, ukf: UKFParams, compiled: bool = True):
        """Run the search for N runs: ``(Decision, nodes_evaluated, steered_away)``: the
        number of filter-step node evaluations (the kernel's children) of the whole batch,
        and (N,) bool, the runs with no feasible branch.

        With numba, an objective the compiled search scores and no terminal cost, the whole
        search is one compiled call (:func:`_search_levels`); ``compiled=False`` runs the
        Python loop over levels, its exact slow path (the same bits)."""
        p = self.params
        omegas = self.turn_rates(model)
        m = p.m
        arrays = belief_arrays(belief, p.predict_beacons)
        mean0, cov0, heard, beacons, velocity = arrays
        n = mean0.shape[0]
        cost_args = self.cost_rule.compiled(p.depth * p.hold) if compiled else None
        if cost_args is not None:
            chosen_cost, turns, waypoints, done, evaluated = _search_levels(
                kernel_array(mean0), kernel_array(cov0), kernel_array(beacons),
                np.zeros_like(beacons) if velocity is None else kernel_array(velocity),
                kernel_array(heard), kernel_array(omegas), p.depth, p.hold, p.beam, p.dominance,
                p.prune_radius, p.prune_heading, p.prune_tol, *cost_args, p.predict_beacons,
                model.d_min, *kernel_constants(model, ukf, p.exact))
            if done.all():  # the common case: every run has a feasible branch
                branch, plan = omegas[turns], waypoints
            else:  # the rest steer away (finish)
                branch = np.empty((n, p.depth))
                plan = np.empty((n, p.depth, 2))
                branch[done] = omegas[turns[done]]
                plan[done] = waypoints[done]
            decision, away, fallback = finish(branch, plan, chosen_cost, arrays, omegas, p.depth,
                                              p.hold, p.objective, p.predict_beacons, model, ukf, p.exact)
            return decision, int(evaluated) + fallback, away

        consts = kernel_constants(model, ukf, p.exact)
        run = np.arange(n)
        mean, cov = mean0, cov0
        cost = np.zeros(n)
        turns = np.zeros((n, 0), dtype=np.int64)  # turn-rate index of every level so far
        waypoints = np.zeros((n, 0, 2))
        evaluated = 0
        step = 0
        ranked = cost
        for j in range(1, p.depth + 1):
            M = run.shape[0]
            if M == 0:
                break
            k = np.tile(np.arange(m), M)  # child c = parent * m + k
            child_run = np.repeat(run, m)
            ok = np.ones(M * m, dtype=bool)
            cost = np.repeat(cost, m)
            for h in range(p.hold):
                step += 1
                b = beacons_at(beacons, velocity, step, model, p.predict_beacons)
                if h == 0:
                    level = expand(mean, cov, np.broadcast_to(omegas, (M, m)), run, b, heard, consts)
                else:
                    level = expand(mean, cov, omegas[k][:, None], child_run, b, heard, consts)
                level = {key: v.reshape((M * m,) + v.shape[2:]) for key, v in level.items()}
                evaluated += M * m
                obj = node_objective(level, p.objective)
                ok &= feasible(level, obj, model)
                cost = self.cost_rule.add(cost, obj, step)
                mean, cov = level["mean"], level["cov"]
            ranked = self.cost_rule.total(cost, level)
            keep = np.flatnonzero(ok)
            if j < p.depth and keep.size:
                sub = self._prune(child_run[keep], mean[keep], cov[keep], ranked[keep])
                keep = keep[sub]
            parent = keep // m
            run, mean, cov = child_run[keep], mean[keep], cov[keep]
            cost, ranked = cost[keep], ranked[keep]
            turns = np.concatenate([turns[parent], k[keep, None]], axis=1)
            waypoints = np.concatenate([waypoints[parent], mean[:, None, :2]], axis=1)

        chosen_cost = np.full(n, np.inf)
        branch = np.empty((n, p.depth))
        plan = np.empty((n, p.depth, 2))
        if run.size:
            # first minimum per run: nodes are in (run, lexicographic) order
            order = np.lexsort((np.arange(run.size), ranked, run))
            first = order[np.searchsorted(run[order], np.unique(run))]
            done = run[first]
            chosen_cost[done] = ranked[first]
            branch[done] = omegas[turns[first]]
            plan[done] = waypoints[first]
        decision, away, fallback = finish(branch, plan, chosen_cost, arrays, omegas, p.depth,
                                          p.hold, p.objective, p.predict_beacons, model, ukf, p.exact)
        return decision, evaluated + fallback, away

    def _decide(self, state, belief: Belief, model: ModelParams, ukf: UKFParams):
        return self.search(belief, model, ukf)[0], state


def nodes_per_decision(p: TreeParams) -> float:
    """Filter-step node evaluations of one decision when no node is infeasible (an upper
    bound): each level expands min(beam, m**(j-1)) parents into m children for hold steps."""
    parents, total = 1, 0
    for _ in range(p.depth):
        total += parents * p.m * p.hold
        parents = parents * p.m if not p.beam else min(p.beam, parents * p.m)
    return float(total)


SPEC = register_planner(PlannerSpec(
    name="tree", params=TreeParams, build=lambda params, scenario: TreeSearch(params),
    report_keys=("depth", "hold", "m", "beam", "dominance", "objective"),
    nodes_per_decision=nodes_per_decision, plan="branch", group_key="hold",
    doc="deep look-ahead by pruned tree search over beliefs"))
