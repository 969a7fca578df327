"""Planner 1: the l-step look-ahead over the turn rate (LSLA), batched over runs and nodes.

At every step the tree of depth ``l`` is expanded from the filter's belief: each node has
``m`` children with turn rates ``np.linspace(-omega_max, omega_max, m)`` (the Eq. 1 reading;
the arc offset ``T omega / 2`` of Eq. 17 is applied inside :func:`aoa_ipp.model.kinematics`).
A node is evaluated from its parent's belief by a UKF prediction with the child's turn rate
followed by the covariance-only update with R at the predicted mean (docs/MODEL.md §Objective),
using the beacons the vehicle hears now. The node's mean stays at the prediction and its
covariance is the updated one; its children propagate from that.

Node objective (Eq. 11 and the options of docs/MODEL.md §Objective): ``det`` of the updated
covariance (``posterior``), ``det`` of the predicted covariance (``predicted``), or trace /
log det of the updated covariance. Branch cost: the sum of the node objectives along the
branch (``branch="all"``) or the leaf's objective (``branch="leaf"``). The proximity
constraint of Eq. 16 makes a node closer than ``d_min`` to an active beacon infeasible,
and with it every branch through it. A candidate whose scored covariance is not finite and
positive definite is infeasible too (the UKF calls run with ``check=False``, so a broken
candidate yields NaN or a non-positive determinant, scored +inf, and NaN descendants). With
``objective="predicted"`` the leaves' covariance updates are skipped: nothing uses them.

Batching: level ``j`` of the tree holds ``m**j`` nodes for each of the N runs, arrays
``(N, m**j, ...)``; node ``i`` of level ``j`` has children ``i*m + k``, k = 0..m-1, so the
index of a leaf written in base m lists the turn-rate indices along its branch, first step
most significant. Each level is one call of :func:`aoa_ipp.ukf.predict` (sigma points drawn
once per parent, the m turn rates broadcast) and one of :func:`aoa_ipp.ukf.covariance_update`.
Every operation is elementwise or a reduction over a short per-run axis, so a run's decision
does not depend on the other runs of the batch (bit for bit).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import ukf as ukf_mod
from ..model import ModelParams, distances, kinematics
from ..objectives import OBJECTIVES, det3, score, trace3
from ..ukf import UKFParams
from ..registry import PlannerSpec, register_planner
from ..schema import Params, param, rules
from .base import (Belief, Decision, LookaheadUKFParams, Planner, exact_param, lookahead_ukf_param,
                   params_from_args as _params)
from .._numba import HAVE_NUMBA, kernel_array
from .lsla_kernel import expand_level, kernel_constants

BRANCH_MODES = ("all", "leaf")


def node_objective(level, objective: str) -> np.ndarray:
    """Objective of every child of a level (same shape as ``level["det_upd"]``) from the
    kernel's per-child summaries; +inf where the scored covariance is not positive definite
    (such a node is infeasible)."""
    if objective == "predicted":
        return np.where(level["pd_pred"], level["det_pred"], np.inf)
    value = {"posterior": level["det_upd"], "trace": level["tr_upd"]}.get(objective)
    if value is None:  # logdet
        value = np.log(np.where(level["pd_upd"], level["det_upd"], 1.0))
    return np.where(level["pd_upd"], value, np.inf)


BACKENDS = ("auto", "numba", "numpy")


@dataclass(frozen=True)
class LSLAParams(Params):
    """Parameters of the l-step look-ahead (docs/MODEL.md §Planners / LSLA)."""

    l: int = param(3, rules.at_least(1), unit="levels", doc="look-ahead depth")  # noqa: E741
    m: int = param(3, rules.at_least(2), doc="children per node: turn rates evenly spaced "
                   "over [-omega_max, omega_max]")
    objective: str = param("posterior", rules.one_of(*OBJECTIVES),
                           doc="node objective: det after the covariance-only update "
                           "(posterior), det before it (predicted, Eq. 11 literally), trace, "
                           "log det")
    branch: str = param("all", rules.one_of(*BRANCH_MODES),
                        doc="branch cost: sum of node objectives (all) or the leaf's (leaf)")
    predict_beacons: bool = param(False, doc="move mobile beacons on at their current "
                                  "velocity during the look-ahead (beyond the paper)")
    lookahead_ukf: LookaheadUKFParams = lookahead_ukf_param()
    exact: bool = exact_param()


class LSLA(Planner):
    """l-step look-ahead planner (docs/MODEL.md §Planners / LSLA), memoryless (``state`` is passed
    through).

    ``LSLA(params)`` or ``LSLA(l, m, ...)`` with the fields of :class:`LSLAParams`.
    ``backend`` chooses how the tree is evaluated: ``"numba"`` (the look-ahead engine,
    :mod:`aoa_ipp.planners.lsla_kernel`), ``"numpy"`` (the batched :mod:`aoa_ipp.ukf`
    reference), or ``"auto"`` (numba when installed). Both compute the same UKF; the exact
    engine's updated covariances agree with numpy's to ~1e-14 relative. The backend is not
    a parameter of the science, so it is not in the config.

    With the engine, LSLA is a configuration of the tree search: :attr:`tree` is
    ``TreeSearch(depth=l, hold=1, m=m, beam=0, dominance=False)`` with LSLA's objective,
    branch cost, beacon prediction, look-ahead UKF and ``exact``, and a decision is its
    search (one compiled call for the objectives it compiles). :meth:`decide_levels`, the
    level-by-level loop over the whole tree (:meth:`evaluate`), is its slow path and oracle:
    the same decisions, costs, branches and plans, bit for bit (tests/test_lsla.py).
    """

    name = "lsla"

    def __init__(self, *args, backend: str = "auto", **kw):
        self.params = p = _params(LSLAParams, args, kw)
        self.l, self.m = p.l, p.m
        self.objective, self.branch, self.predict_beacons = p.objective, p.branch, p.predict_beacons
        self.plan_points = self.l
        if backend not in BACKENDS:
            raise ValueError(f"LSLA.backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "numba" and not HAVE_NUMBA:
            raise ValueError("LSLA.backend='numba' needs the numba package")
        self.backend = "numba" if backend == "auto" and HAVE_NUMBA else ("numpy" if backend == "auto" else backend)
        from .tree import TreeSearch  # the tree search imports node_objective from here

        self.tree = TreeSearch(depth=p.l, hold=1, m=p.m, beam=0, dominance=False,
                               objective=p.objective, branch=p.branch,
                               predict_beacons=p.predict_beacons, lookahead_ukf=p.lookahead_ukf,
                               exact=p.exact)

    def __repr__(self) -> str:
        return f"LSLA({self.params!r}, backend={self.backend!r})"

    def turn_rates(self, model: ModelParams) -> np.ndarray:
        """The m candidate turn rates of every node, shape (m,), evenly spaced over
        ``[-turn_limit, turn_limit]`` (``omega_max`` by default; ``scenario.turn_reading``)."""
        return np.linspace(-model.turn_limit, model.turn_limit, self.m)

    def _expand(self, mean, cov, omegas, beacons, heard, need_update, keep_cov, model, ukf):
        """Evaluate the m children of every node of a level.

        mean (N, P, 3), cov (N, P, 3, 3) of the P parents per run; beacons (N, B, 2) and heard
        (N, B) for this depth. Returns a dict of (N, P, m, ...) arrays: ``mean`` (predicted),
        ``cov`` (updated covariance, only with ``keep_cov``: the children's parents),
        ``clearance`` (distance to the nearest heard beacon), ``det_pred``, ``det_upd``,
        ``tr_upd``, ``pd_pred``, ``pd_upd`` (positive definiteness of the predicted and
        updated covariances).
        """
        n, P = mean.shape[:2]
        m = omegas.shape[0]
        if self.backend == "numba":
            out = expand_level(
                kernel_array(mean.reshape(n * P, 3)),
                kernel_array(cov.reshape(n * P, 3, 3)), kernel_array(omegas),
                kernel_array(beacons), kernel_array(heard), P,
                *kernel_constants(model, ukf, self.params.exact), need_update, keep_cov)
            names = ("mean", "p_pred", "cov", "clearance", "det_pred", "det_upd", "tr_upd",
                     "pd_pred", "pd_upd")
            res = {k: v.reshape((n, P, m) + v.shape[2:]) for k, v in zip(names, out)
                   if k not in ("p_pred", "cov") or keep_cov}
            res.pop("p_pred", None)
            return res
        heard_nodes = heard[:, None, None, :]  # (N, 1 parent axis, 1 child axis, B)
        bj = beacons[:, None, None, :, :]
        m_pred, p_pred, points = ukf_mod.predict(mean[:, :, None, :], cov[:, :, None, :, :],
                                                 omegas, model, ukf, check=False)
        res = {"mean": m_pred,
               "clearance": np.where(heard_nodes, distances(m_pred, bj), np.inf).min(axis=-1, initial=np.inf),
               "det_pred": det3(p_pred), "pd_pred": ukf_mod.cholesky3(p_pred)[1]}
        if need_update:
            p_upd = ukf_mod.covariance_update(m_pred, p_pred, heard_nodes, bj, model, ukf,
                                              points=points, check=False)
            res.update(det_upd=det3(p_upd), tr_upd=trace3(p_upd), pd_upd=ukf_mod.cholesky3(p_upd)[1])
            if keep_cov:
                res["cov"] = p_upd
        else:
            shape = m_pred.shape[:-1]
            res.update(det_upd=np.full(shape, np.nan), tr_upd=np.full(shape, np.nan),
                       pd_upd=np.zeros(shape, dtype=bool))
        return res


    def evaluate(self, belief: Belief, model: ModelParams, ukf: UKFParams) -> dict:
        """The whole look-ahead tree of N runs, as :meth:`decide` scores it: ``total`` (N,
        m**l), the cost of every branch (+inf where infeasible; leaf index in base m = the
        turn-rate indices, first step most significant), ``node_objective``, ``mean`` and
        ``clearance``: per level j = 1..l, arrays (N, m**j) (means (N, m**j, 3)) of every
        node, and ``omegas`` (m,)."""
        l, m = self.l, self.m
        omegas = self.turn_rates(model)
        mean0 = np.asarray(belief.mean, dtype=float)
        cov0 = np.asarray(belief.cov, dtype=float)
        n = mean0.shape[0]
        heard = np.asarray(belief.heard, dtype=bool)
        # Positions of beacons that are not heard never matter (zero gain, no constraint);
        # zeroing them lets callers pass NaN for a lost beacon.
        beacons = np.where(heard[..., None], np.asarray(belief.beacons, dtype=float), 0.0)
        if self.predict_beacons:
            velocity = np.where(heard[..., None], np.asarray(belief.beacon_velocity, dtype=float), 0.0)
        predicted = self.objective == "predicted"
        leaf_only = self.branch == "leaf"

        mean = mean0[:, None, :]  # (N, P, 3) with P = m**(j-1) parents
        cov = cov0[:, None, :, :]
        cost = np.zeros((n, 1))
        ok = np.ones((n, 1), dtype=bool)
        level_means = []  # (N, m**j, 3) for j = 1..l
        level_clearance = []  # (N, m**j) distance to the nearest active beacon
        level_objectives = []  # (N, m**j) node objectives
        for j in range(1, l + 1):
            bj = beacons + (j * model.T) * velocity if self.predict_beacons else beacons
            # One prediction per level: sigma points drawn once per parent, m turn rates broadcast.
            need_update = not (predicted and j == l)  # a leaf's update is used by nothing then
            level = self._expand(mean, cov, omegas, bj, heard, need_update, j < l, model, ukf)
            node_obj = node_objective(level, self.objective)  # (N, P, m)
            clearance = level["clearance"]
            node_ok = ~(clearance < model.d_min) & np.isfinite(node_obj)
            size = mean.shape[1] * m
            ok = (ok[:, :, None] & node_ok).reshape(n, size)
            cost = (node_obj if leaf_only else cost[:, :, None] + node_obj).reshape(n, size)
            mean = level["mean"].reshape(n, size, 3)
            if j < l:
                cov = level["cov"].reshape(n, size, 3, 3)
            level_means.append(mean)
            level_clearance.append(clearance.reshape(n, size))
            level_objectives.append(node_obj.reshape(n, size))

        return {"total": np.where(ok, cost, np.inf), "node_objective": level_objectives,
                "mean": level_means, "clearance": level_clearance, "omegas": omegas}

    def _decide(self, state, belief: Belief, model: ModelParams, ukf: UKFParams):
        """Decide for N runs: returns ``(Decision, state)``, by the tree search (:attr:`tree`)
        with the engine, else by :meth:`decide_levels`."""
        if self.backend == "numba":
            return self.tree.search(belief, model, ukf)[0], state
        return self.decide_levels(belief, model, ukf), state

    def decide_levels(self, belief: Belief, model: ModelParams, ukf: UKFParams) -> Decision:
        """The decision for N runs from the whole tree, level by level (:meth:`evaluate`);
        see :class:`Decision` for shapes.

        Infeasible nodes (Eq. 16, or a candidate covariance that is not finite and positive
        definite, which scores +inf) are never chosen. If no branch of a run is feasible the
        vehicle steers away: the first-step turn rate whose waypoint is farthest from the
        nearest active beacon, cost = that first-level node's objective (or the objective
        of the current covariance if that is not finite); the rest of its branch repeats the
        same rule greedily down the tree so that ``branch`` and ``plan`` stay finite.
        """
        l, m = self.l, self.m
        tree = self.evaluate(belief, model, ukf)
        total, omegas = tree["total"], tree["omegas"]
        level_means, level_clearance = tree["mean"], tree["clearance"]
        first_objective = tree["node_objective"][0]
        mean0 = np.asarray(belief.mean, dtype=float)
        cov0 = np.asarray(belief.cov, dtype=float)
        n = mean0.shape[0]
        leaf = np.argmin(total, axis=1)  # first minimum: ties go to the lowest index
        rows = np.arange(n)
        chosen_cost = total[rows, leaf]
        feasible = np.isfinite(chosen_cost)
        # index of the chosen branch's node at level j: leaf // m**(l - j)
        index = [leaf // m ** (l - j) for j in range(1, l + 1)]

        if not np.all(feasible):
            # Steer away: at each level take the child farthest from the nearest active beacon
            # (NaN clearance, a broken candidate, counts as nearest).
            parent = np.zeros(n, dtype=int)
            for j in range(l):
                children = parent[:, None] * m + np.arange(m)
                clear = level_clearance[j][rows[:, None], children]
                clear = np.where(np.isnan(clear), -np.inf, clear)
                pick = children[rows, np.argmax(clear, axis=1)]
                index[j] = np.where(feasible, index[j], pick)
                parent = pick
            away = first_objective[rows, index[0]]
            fallback = score(cov0, self.objective)
            away = np.where(np.isfinite(away), away, fallback)
            chosen_cost = np.where(feasible, chosen_cost, away)

        branch = np.stack([omegas[idx % m] for idx in index], axis=1)  # (N, l)
        plan = np.stack([level_means[j][rows, index[j], :2] for j in range(l)], axis=1)  # (N, l, 2)
        if not np.all(feasible) and not np.isfinite(plan).all():
            # A steered-away branch can pass below a node whose updated covariance broke (its
            # children's sigma points, hence their means, are NaN). Its waypoints are then the
            # noise-free Eq. 1 path of the branch's turn rates from the last finite node, so
            # the plan stays finite; a feasible branch is finite by construction.
            x = mean0
            for j in range(l):
                node = level_means[j][rows, index[j]]
                x = np.where(np.isfinite(node).all(-1, keepdims=True), node,
                             kinematics(x, branch[:, j], model))
                plan[:, j] = np.where(feasible[:, None], plan[:, j], x[:, :2])
        decision = Decision(omega=branch[:, 0].copy(), cost=chosen_cost, branch=branch, plan=plan)
        return decision


SPEC = register_planner(PlannerSpec(
    name="lsla", params=LSLAParams, build=lambda params, scenario: LSLA(params),
    report_keys=("l", "m", "branch", "objective"),
    nodes_per_decision=lambda p: sum(p.m ** j for j in range(1, p.l + 1)),
    plan="branch", group_key="branch", doc="l-step look-ahead over the turn rate (the paper's planner)"))
