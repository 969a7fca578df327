"""What the deep planners (``tree``, ``cem``) share: constructor, node expansion, branch cost,
steer-away.

A *node* is a belief reached by a branch of turn rates from the filter's current belief,
evaluated as in LSLA (docs/MODEL.md §Planners): a UKF prediction with the node's turn rate
and the covariance-only update with R at the predicted mean, using the beacons the vehicle
hears now. Branches are sequences of *levels*; a level holds its turn rate for ``hold``
filter steps, and every one of those steps is a node (its objective counts, and Eq. 16 is
checked at its predicted position). Nodes are stored flat, ``(M, ...)``, with ``run (M,)``
naming the run each belongs to, so each run may keep a different number of nodes.

Branch cost (with o_s the node objective at filter step s = 1..S of the branch, and
:func:`aoa_ipp.planners.lsla.node_objective` giving o_s):

- ``branch="all"``: ``C = sum_s discount**(s-1) o_s``; ``branch="leaf"``: ``C = o_S``;
- plus ``terminal_weight * log det P_S`` (the posterior covariance of the last node), the
  terminal cost: with it a long branch is scored by where it ends, not only by its first
  steps, whose det P is orders of magnitude larger than the later ones'.

With ``discount = 1`` and ``terminal_weight = 0`` the cost is LSLA's, bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import ModelParams, kinematics
from ..objectives import OBJECTIVES, score
from ..schema import param, rules
from ..ukf import UKFParams
from .base import Decision, Planner, params_from_args
from .lsla import BRANCH_MODES, node_objective
from .lsla_kernel import expand_nodes, kernel_constants
from .._numba import HAVE_NUMBA, kernel_array, njit as _njit

SUMMARIES = ("mean", "p_pred", "cov", "clearance", "det_pred", "det_upd", "tr_upd",
             "pd_pred", "pd_upd")


def belief_arrays(belief, predict_beacons: bool):
    """``(mean, cov, heard, beacons, velocity)`` of a Belief as float/bool arrays; beacons
    not heard are zeroed (they never matter, and callers may pass NaN for a lost beacon);
    ``velocity`` is None unless the look-ahead predicts beacons."""
    heard = np.asarray(belief.heard, dtype=bool)
    beacons = np.where(heard[..., None], np.asarray(belief.beacons, dtype=float), 0.0)
    velocity = (np.where(heard[..., None], np.asarray(belief.beacon_velocity, dtype=float), 0.0)
                if predict_beacons else None)
    return (np.asarray(belief.mean, dtype=float), np.asarray(belief.cov, dtype=float), heard,
            beacons, velocity)


def beacons_at(beacons, velocity, step: int, model: ModelParams, predict_beacons: bool):
    """Beacon positions (N, B, 2) the look-ahead uses at filter step ``step`` (1-based)."""
    return beacons + (step * model.T) * velocity if predict_beacons else beacons


def expand(mean, cov, omegas, run, beacons, heard, consts: tuple) -> dict:
    """Evaluate children of M nodes with the compiled level kernel.

    mean (M, 3), cov (M, 3, 3); omegas (M, c), row i the turn rates of node i's c children;
    run: (M,) int, the run of every node, or an int P when the nodes are P per run in run
    order; beacons (N, B, 2), heard (N, B) per run; consts from :func:`kernel_constants`.
    Returns a dict of (M, c, ...) arrays: ``mean`` (predicted), ``cov`` (updated
    covariance), ``clearance`` (distance to the nearest heard beacon), ``det_pred``,
    ``det_upd``, ``tr_upd``, ``pd_pred``, ``pd_upd`` (see :mod:`aoa_ipp.planners.lsla_kernel`).
    """
    if isinstance(run, (int, np.integer)):
        per_run = int(run)
    else:
        per_run, beacons, heard = 1, beacons[run], heard[run]
    out = expand_nodes(kernel_array(mean), kernel_array(cov),
                       kernel_array(omegas, dtype=float), kernel_array(beacons),
                       kernel_array(heard), per_run, *consts, True, True)
    res = dict(zip(SUMMARIES, out))
    res.pop("p_pred")
    return res


#: node objectives the compiled searches score themselves, by code (:func:`objective_value`);
#: ``logdet`` is scored by numpy's log, so a search with it (or a terminal cost) keeps its
#: Python loop
COMPILED_OBJECTIVES = {"posterior": 0, "predicted": 1, "trace": 2}


@_njit
def objective_value(code, det_pred, det_upd, tr_upd, pd_pred, pd_upd):
    """One node's :func:`aoa_ipp.planners.lsla.node_objective` in compiled code, for an
    objective of :data:`COMPILED_OBJECTIVES`: +inf where the scored covariance is not
    positive definite."""
    if code == 1:
        return det_pred if pd_pred else np.inf
    if code == 0:
        return det_upd if pd_upd else np.inf
    return tr_upd if pd_upd else np.inf


def branch_cost_param(name: str):
    """The declaration (default, rules, doc) of the branch-cost field ``name`` — objective,
    branch, discount, terminal_weight, predict_beacons — which ``TreeParams`` and
    ``CEMParams`` both have (module docstring)."""
    declarations = {
        "objective": lambda: param("posterior", rules.one_of(*OBJECTIVES), doc="node objective (as LSLA)"),
        "branch": lambda: param("all", rules.one_of(*BRANCH_MODES),
                                doc="branch cost: (discounted) sum over the nodes (all) or the leaf's"),
        "discount": lambda: param(1.0, rules.greater_than(0), rules.at_most(1),
                                  doc="weight discount**(s-1) of the node at filter step s"),
        "terminal_weight": lambda: param(0.0, rules.non_negative(),
                                         doc="weight of log det P of the branch's last node"),
        "predict_beacons": lambda: param(False, doc="move mobile beacons on at their current "
                                         "velocity during the look-ahead (as LSLA)"),
    }
    return declarations[name]()


@dataclass(frozen=True)
class BranchCost:
    """The branch cost of the module docstring for one planner's settings."""

    objective: str
    branch: str
    discount: float = 1.0
    terminal_weight: float = 0.0

    @classmethod
    def of(cls, params) -> "BranchCost":
        """The branch cost of a planner's parameters (objective, branch, discount,
        terminal_weight fields)."""
        return cls(params.objective, params.branch, params.discount, params.terminal_weight)

    def add(self, cost, node_obj, step: int):
        """Running cost after the node at filter step ``step`` (1-based): arrays of one shape."""
        if self.branch == "leaf":
            return node_obj
        if self.discount != 1.0:
            node_obj = self.discount ** (step - 1) * node_obj
        return cost + node_obj

    def compiled(self, steps: int):
        """This cost's arguments of the compiled searches, ``(objective code, leaf only,
        discounted, factors)`` with ``factors[s - 1] = discount ** (s - 1)`` for s = 1..steps
        computed by Python's pow as :meth:`add` does; None where they do not score it
        (``logdet``, a terminal cost, or no numba): the search's Python loop then."""
        if not HAVE_NUMBA or self.objective not in COMPILED_OBJECTIVES or self.terminal_weight != 0.0:
            return None
        factors = np.array([self.discount ** (s - 1) for s in range(1, steps + 1)])
        return (COMPILED_OBJECTIVES[self.objective], self.branch == "leaf", self.discount != 1.0,
                factors)

    def total(self, cost, level: dict):
        """Cost of branches ending at the nodes of ``level`` (the terminal cost added)."""
        if self.terminal_weight == 0.0:
            return cost
        return cost + self.terminal_weight * node_objective(level, "logdet")


class BeliefSearch(Planner):
    """Base of the deep planners: ``TreeSearch(params)`` or ``TreeSearch(depth=..., ...)``
    with the fields of ``params_class`` (likewise ``CEM``); ``plan_points`` is the params'
    ``levels_field`` (levels of a branch), ``cost_rule`` their :class:`BranchCost`."""

    #: the :class:`aoa_ipp.schema.Params` subclass of the planner's parameters
    params_class: type
    #: name of the params field giving the number of levels of a branch
    levels_field: str

    def __init__(self, *args, **kw):
        self.params = params_from_args(self.params_class, args, kw)
        self.plan_points = getattr(self.params, self.levels_field)
        self.cost_rule = BranchCost.of(self.params)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


def feasible(level: dict, node_obj, model: ModelParams):
    """Eq. 16 and a finite objective: which evaluated nodes may lie on a chosen branch."""
    return ~(level["clearance"] < model.d_min) & np.isfinite(node_obj)


def steer_away(mean0, cov0, beacons, velocity, heard, omegas, levels: int, hold: int,
               objective: str, predict_beacons: bool, model: ModelParams, ukf: UKFParams,
               exact: bool):
    """The all-infeasible fallback of LSLA for R runs, level by level and greedily.

    At every level take the turn rate (of ``omegas``, (m,)) whose node is farthest from the
    nearest active beacon, the level's nodes counting by their smallest clearance over the
    ``hold`` steps (NaN, a broken candidate, counts as nearest). Returns ``branch (R,
    levels)``, ``plan (R, levels, 2)`` — the level-end positions, or where a node below a
    broken covariance has none, the noise-free Eq. 1 path from the last finite one — and
    ``cost (R,)``: the objective of the first level's last node, or of the current
    covariance if that is not finite. With ``hold = 1`` this is LSLA's rule exactly.
    """
    R, m = mean0.shape[0], omegas.shape[0]
    rows = np.arange(R)
    consts = kernel_constants(model, ukf, exact)
    mean, cov = mean0, cov0
    x = mean0
    branch = np.empty((R, levels))
    plan = np.empty((R, levels, 2))
    cost = None
    step = 0
    for j in range(levels):
        child_omegas = np.broadcast_to(omegas, (R, m))
        clear = np.full((R, m), np.inf)
        m_j, c_j = mean, cov
        for h in range(hold):
            step += 1
            b = beacons_at(beacons, velocity, step, model, predict_beacons)
            if h == 0:
                level = expand(m_j, c_j, child_omegas, 1, b, heard, consts)
                m_j, c_j = level["mean"], level["cov"]  # (R, m, ...)
            else:
                level = expand(m_j.reshape(R * m, 3), c_j.reshape(R * m, 3, 3),
                               child_omegas.reshape(R * m, 1), m, b, heard, consts)
                level = {k: v.reshape((R, m) + v.shape[2:]) for k, v in level.items()}
                m_j, c_j = level["mean"], level["cov"]
            c = np.where(np.isnan(level["clearance"]), -np.inf, level["clearance"])
            clear = np.minimum(clear, c)
        pick = np.argmax(clear, axis=1)
        branch[:, j] = omegas[pick]
        if j == 0:
            cost = node_objective(level, objective)[rows, pick]
        mean, cov = m_j[rows, pick], c_j[rows, pick]
        for _ in range(hold):
            x = kinematics(x, branch[:, j], model)
        x = np.where(np.isfinite(mean).all(-1, keepdims=True), mean, x)
        plan[:, j] = x[:, :2]
    cost = np.where(np.isfinite(cost), cost, score(cov0, objective))
    return branch, plan, cost


def finish(branch, plan, cost, arrays, omegas, levels: int, hold: int, objective: str,
           predict_beacons: bool, model: ModelParams, ukf: UKFParams, exact: bool):
    """The decision of a search: runs whose ``cost`` is not finite steer away
    (:func:`steer_away`). branch (N, levels), plan (N, levels, 2), cost (N,) of the chosen
    branches; arrays from :func:`belief_arrays`. Returns ``(Decision, steered_away (N,) bool,
    node evaluations of the fallback)``."""
    away = ~np.isfinite(cost)
    evaluated = 0
    if away.any():
        mean0, cov0, heard, beacons, velocity = arrays
        r = np.flatnonzero(away)
        b_away, p_away, c_away = steer_away(
            mean0[r], cov0[r], beacons[r], None if velocity is None else velocity[r], heard[r],
            omegas, levels, hold, objective, predict_beacons, model, ukf, exact)
        branch, plan, cost = branch.copy(), plan.copy(), cost.copy()
        branch[r], plan[r], cost[r] = b_away, p_away, c_away
        evaluated = r.size * omegas.shape[0] * levels * hold
    return Decision(omega=branch[:, 0].copy(), cost=cost, branch=branch, plan=plan), away, evaluated
