"""Receding-horizon optimisation of continuous turn-rate sequences by the cross-entropy method
(``planner=cem``, docs/MODEL.md §Planners).

A plan is a sequence of ``horizon`` turn rates in [-turn_limit, turn_limit] (``omega_max``
unless ``scenario.turn_reading`` says otherwise), each held for ``hold`` filter steps. Per
decision and run, for ``iterations`` rounds: draw ``samples`` sequences
``clip(mu + sigma z, -turn_limit, turn_limit)``, ``z ~ N(0, I)`` from the run's own
planner stream (the first sample of every round is ``clip(mu)`` itself, no noise); score
each by the branch cost of :mod:`aoa_ipp.planners.belief_search` along its beliefs (the
same node evaluation, Eq. 16 at every filter step, infeasible = +inf); refit ``mu`` and
``sigma`` (per level) to the mean and standard deviation of the ``elites`` best feasible
samples, ``sigma`` floored at ``min_std * turn_limit``. The sequence of least cost seen in
any round is the plan; its first turn rate is applied. The next decision starts from it
shifted by one filter step (with ``hold > 1`` the shifted per-step sequence is averaged
back over each level's steps; the last level repeats) with ``sigma = init_std *
turn_limit``. If no sample of a run is feasible the vehicle steers away as LSLA does with m
= 3 turn rates (:func:`aoa_ipp.planners.belief_search.steer_away`).

State (:class:`CEMState`): the runs' generators and their previous plans, so a run's
decision depends only on its own belief and stream: bit-identical under any batch split.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import ModelParams
from ..registry import PlannerSpec, register_planner
from ..schema import ParamError, Params, param, rules
from ..ukf import UKFParams
from .base import Belief, LookaheadUKFParams, exact_param, lookahead_ukf_param
from .belief_search import (BeliefSearch, beacons_at, belief_arrays,
                            branch_cost_param, expand, objective_value,
                            feasible, finish, kernel_constants)
from .lsla import node_objective
from .lsla_kernel import expand_nodes
from .._numba import kernel_array, njit as _njit

#: turn rates the steer-away fallback chooses from (LSLA's default m)
STEER_AWAY_RATES = 3


@dataclass(frozen=True)
class CEMParams(Params):
    """Parameters of the cross-entropy planner (module docstring; docs/MODEL.md §Planners)."""

    horizon: int = param(8, rules.at_least(1), unit="levels", doc="turn rates per plan")
    hold: int = param(2, rules.at_least(1), unit="steps", doc="filter steps each is held")
    samples: int = param(24, rules.at_least(2), doc="sequences drawn per round")
    elites: int = param(4, rules.at_least(1), doc="best samples the distribution is refit to")
    iterations: int = param(3, rules.at_least(1), doc="rounds per decision")
    init_std: float = param(0.5, rules.non_negative(), unit="turn_limit",
                            doc="standard deviation of the first round")
    min_std: float = param(0.05, rules.non_negative(), unit="turn_limit",
                           doc="floor of the refit standard deviation")
    objective: str = branch_cost_param("objective")
    branch: str = branch_cost_param("branch")
    discount: float = branch_cost_param("discount")
    terminal_weight: float = branch_cost_param("terminal_weight")
    predict_beacons: bool = branch_cost_param("predict_beacons")
    lookahead_ukf: LookaheadUKFParams = lookahead_ukf_param()
    exact: bool = exact_param()

    def check(self) -> None:
        if self.elites > self.samples:
            raise ParamError("elites", f"must be <= samples = {self.samples} (got {self.elites})")


@_njit
def _score_sequences(mean, cov, beacons, velocity, heard, omegas, per_run, hold, objective,
                     leaf_only, discounted, factors, predict_beacons, d_min,
                     V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact):
    """CEM.score's loop in one compiled call, for ``terminal_weight = 0`` and an objective of
    ``belief_search.COMPILED_OBJECTIVES``: the sequences ``omegas`` (R, H) from beliefs ``mean`` (R, 3), ``cov``
    (R, 3, 3), ``per_run`` sequences per run; ``factors[s - 1]`` is BranchCost's ``discount **
    (s - 1)`` (Python's pow), used where ``discounted``. Returns (total cost (R,), +inf where
    infeasible; level-end positions (R, H, 2))."""
    R, H = omegas.shape
    cost = np.zeros(R)
    ok = np.ones(R, dtype=np.bool_)
    waypoints = np.empty((R, H, 2))
    own = np.empty((R, 1))
    step = 0
    for j in range(H):
        for r in range(R):
            own[r, 0] = omegas[r, j]
        for _ in range(hold):
            step += 1
            b = beacons + (step * T) * velocity if predict_beacons else beacons
            out = expand_nodes(mean, cov, own, b, heard, per_run, V, T, qdiag, sigma2,
                               sigma2_min, range_linear, wm, wc, lam, redraw, exact, np.bool_(True),
                               np.bool_(True))
            clearance, det_pred, det_upd, tr_upd, pd_pred, pd_upd = out[3:]
            for r in range(R):
                obj = objective_value(objective, det_pred[r, 0], det_upd[r, 0], tr_upd[r, 0],
                                      pd_pred[r, 0], pd_upd[r, 0])
                ok[r] = ok[r] & (not (clearance[r, 0] < d_min)) & np.isfinite(obj)
                if leaf_only:
                    cost[r] = obj
                elif discounted:
                    cost[r] = cost[r] + factors[step - 1] * obj
                else:
                    cost[r] = cost[r] + obj
            mean = out[0].reshape(R, 3)
            cov = out[2].reshape(R, 3, 3)
        for r in range(R):
            waypoints[r, j, 0] = mean[r, 0]
            waypoints[r, j, 1] = mean[r, 1]
    for r in range(R):
        if not ok[r]:
            cost[r] = np.inf
    return cost, waypoints


@_njit
def _rounds(mu, sigma, z, w, elites, floor, mean0, cov0, beacons, velocity, heard, hold,
            objective, leaf_only, discounted, factors, predict_beacons, d_min,
            V, T, qdiag, sigma2, sigma2_min, range_linear, wm, wc, lam, redraw, exact):
    """CEM.search's rounds for N runs in one compiled call: ``z`` (N, iterations, S, H) the
    rounds' standard normals (sample 0 zero), ``mu``, ``sigma`` (N, H) the first round's
    distribution, ``w`` the turn-rate bound (``turn_limit``), ``floor`` = min_std * w. The same operations as the Python loop of
    :meth:`CEM.search` in the same order (sums over the elites from the first one, as
    numpy's reduction does). Returns (best cost (N,), best sequence (N, H), its level-end
    positions (N, H, 2))."""
    n, iterations, S, H = z.shape
    mu = mu.copy()
    sigma = sigma.copy()
    best_cost = np.full(n, np.inf)
    best = np.zeros((n, H))
    best_plan = np.zeros((n, H, 2))
    omegas = np.empty((n * S, H))
    mean = np.empty((n * S, 3))
    cov = np.empty((n * S, 3, 3))
    for r in range(n):
        for q in range(S):
            mean[r * S + q] = mean0[r]
            cov[r * S + q] = cov0[r]
    for it in range(iterations):
        for r in range(n):
            for q in range(S):
                for h in range(H):
                    x = mu[r, h] + sigma[r, h] * z[r, it, q, h]
                    omegas[r * S + q, h] = min(max(x, -w), w)
        cost, waypoints = _score_sequences(mean, cov, beacons, velocity, heard, omegas, S, hold,
                                           objective, leaf_only, discounted, factors,
                                           predict_beacons, d_min, V, T, qdiag, sigma2,
                                           sigma2_min, range_linear, wm, wc, lam, redraw, exact)
        for r in range(n):
            c = cost[r * S:(r + 1) * S]
            order = np.argsort(c, kind="mergesort")
            top = r * S + order[0]
            if cost[top] < best_cost[r]:
                best_cost[r] = cost[top]
                best[r] = omegas[top]
                best_plan[r] = waypoints[top]
            count = 0
            for e in range(elites):
                count += 1 if np.isfinite(c[order[e]]) else 0
            if count == 0:
                continue  # no feasible elite: the run keeps its distribution
            for h in range(H):
                acc = 0.0
                for e in range(elites):
                    v = omegas[r * S + order[e], h] if np.isfinite(c[order[e]]) else 0.0
                    acc = v if e == 0 else acc + v
                e_mean = acc / count
                acc = 0.0
                for e in range(elites):
                    d = omegas[r * S + order[e], h] - e_mean
                    v = d ** 2 if np.isfinite(c[order[e]]) else 0.0
                    acc = v if e == 0 else acc + v
                mu[r, h] = e_mean
                sigma[r, h] = max(np.sqrt(acc / count), floor)
    return best_cost, best, best_plan


@dataclass
class CEMState:
    """rngs: the N runs' planner streams (advanced by every decision); plan (N, horizon):
    each run's previous plan, shifted (NaN before the first decision: start from 0)."""

    rngs: list
    plan: np.ndarray


class CEM(BeliefSearch):
    """Cross-entropy receding-horizon planner (module docstring)."""

    name = "cem"

    params_class = CEMParams
    levels_field = "horizon"

    def init_state(self, rngs, model: ModelParams) -> CEMState:
        return CEMState(list(rngs), np.full((len(rngs), self.params.horizon), np.nan))

    def score(self, omegas, mean0, cov0, beacons, velocity, heard, model, ukf, compiled=True):
        """Branch costs of S sequences per run: omegas (N, S, H) -> cost (N, S), level-end
        positions (N, S, H, 2). With numba, an objective the compiled loop scores and no
        terminal cost, one compiled call (:func:`_score_sequences`); ``compiled=False`` runs
        the Python loop over filter steps, its exact slow path (the same bits)."""
        p = self.params
        n, S, H = omegas.shape
        consts = kernel_constants(model, ukf, p.exact)
        mean = np.repeat(mean0, S, axis=0)
        cov = np.repeat(cov0, S, axis=0)
        flat = omegas.reshape(n * S, H)
        cost_args = self.cost_rule.compiled(H * p.hold) if compiled else None
        if cost_args is not None:
            total, waypoints = _score_sequences(
                kernel_array(mean), kernel_array(cov), kernel_array(beacons),
                np.zeros_like(beacons) if velocity is None else kernel_array(velocity),
                kernel_array(heard), kernel_array(flat, dtype=float), S, p.hold,
                *cost_args, p.predict_beacons, model.d_min, *consts)
            return total.reshape(n, S), waypoints.reshape(n, S, H, 2)
        cost = np.zeros(n * S)
        ok = np.ones(n * S, dtype=bool)
        waypoints = np.empty((n * S, H, 2))
        step = 0
        for j in range(H):
            for _ in range(p.hold):
                step += 1
                b = beacons_at(beacons, velocity, step, model, p.predict_beacons)
                level = expand(mean, cov, flat[:, j:j + 1], S, b, heard, consts)
                level = {key: v[:, 0] for key, v in level.items()}
                obj = node_objective(level, p.objective)
                ok &= feasible(level, obj, model)
                cost = self.cost_rule.add(cost, obj, step)
                mean, cov = level["mean"], level["cov"]
            waypoints[:, j] = mean[:, :2]
        total = np.where(ok, self.cost_rule.total(cost, level), np.inf)
        return total.reshape(n, S), waypoints.reshape(n, S, H, 2)

    def _shift(self, plan):
        """The previous plans (N, H) shifted by one filter step (module docstring)."""
        steps = np.repeat(plan, self.params.hold, axis=1)
        steps = np.concatenate([steps[:, 1:], steps[:, -1:]], axis=1)
        return steps.reshape(plan.shape[0], self.params.horizon, self.params.hold).mean(axis=2)

    def search(self, state: CEMState, belief: Belief, model: ModelParams, ukf: UKFParams,
               compiled: bool = True):
        """``(Decision, new_state, nodes_evaluated, steered_away)`` for the N runs of
        ``state``; the last (N,) bool: the runs none of whose samples was feasible.
        With numba, an objective the compiled search scores and no terminal cost, all rounds
        are one compiled call (:func:`_rounds`: the rounds' normals drawn up front, which
        takes the same numbers from each stream); ``compiled=False`` runs the Python loop
        over rounds, every round scored by the Python loop (:meth:`score`): its exact slow
        path (the same bits)."""
        p = self.params
        arrays = belief_arrays(belief, p.predict_beacons)
        mean0, cov0, heard, beacons, velocity = arrays
        n = mean0.shape[0]
        if state is None or len(state.rngs) != n:
            raise ValueError("CEM.decide needs the state from init_state for the same N runs")
        w = model.turn_limit
        H, S = p.horizon, p.samples
        mu = np.where(np.isnan(state.plan), 0.0, state.plan)
        sigma = np.full((n, H), p.init_std * w)
        cost_args = self.cost_rule.compiled(H * p.hold) if compiled else None
        if cost_args is not None:
            z = np.zeros((n, p.iterations, S, H))
            for r, rng in enumerate(state.rngs):
                z[r, :, 1:] = rng.standard_normal((p.iterations, S - 1, H))
            best_cost, best, best_plan = _rounds(
                mu, sigma, z, w, p.elites, p.min_std * w, kernel_array(mean0),
                kernel_array(cov0), kernel_array(beacons),
                np.zeros_like(beacons) if velocity is None else kernel_array(velocity),
                kernel_array(heard), p.hold, *cost_args, p.predict_beacons, model.d_min,
                *kernel_constants(model, ukf, p.exact))
            return self._finish(state, arrays, best, best_plan, best_cost, model, ukf)
        best_cost = np.full(n, np.inf)
        best = np.zeros((n, H))
        best_plan = np.zeros((n, H, 2))
        rows = np.arange(n)
        for _ in range(p.iterations):
            z = np.stack([rng.standard_normal((S - 1, H)) for rng in state.rngs])
            z = np.concatenate([np.zeros((n, 1, H)), z], axis=1)
            omegas = np.clip(mu[:, None, :] + sigma[:, None, :] * z, -w, w)
            cost, waypoints = self.score(omegas, mean0, cov0, beacons, velocity, heard, model, ukf,
                                         compiled)
            order = np.argsort(cost, axis=1, kind="stable")
            top = order[:, 0]
            better = cost[rows, top] < best_cost
            best_cost = np.where(better, cost[rows, top], best_cost)
            best = np.where(better[:, None], omegas[rows, top], best)
            best_plan = np.where(better[:, None, None], waypoints[rows, top], best_plan)
            elite = order[:, :p.elites]
            finite = np.isfinite(np.take_along_axis(cost, elite, axis=1))  # (N, E)
            chosen = np.take_along_axis(omegas, elite[..., None], axis=1)  # (N, E, H)
            count = finite.sum(axis=1)[:, None]
            wgt = finite[..., None]
            with np.errstate(invalid="ignore", divide="ignore"):
                e_mean = np.where(wgt, chosen, 0.0).sum(axis=1) / count
                e_var = np.where(wgt, (chosen - e_mean[:, None, :]) ** 2, 0.0).sum(axis=1) / count
            refit = count > 0  # a run with no feasible elite keeps its distribution
            mu = np.where(refit, e_mean, mu)
            sigma = np.where(refit, np.maximum(np.sqrt(e_var), p.min_std * w), sigma)
        return self._finish(state, arrays, best, best_plan, best_cost, model, ukf)

    def _finish(self, state, arrays, best, best_plan, best_cost, model, ukf):
        """:meth:`search`'s result from the best sequences of its rounds."""
        p = self.params
        lim, n = model.turn_limit, best.shape[0]
        evaluated = p.iterations * p.samples * p.horizon * p.hold * n
        decision, away, fallback = finish(best, best_plan, best_cost, arrays,
                                          np.linspace(-lim, lim, STEER_AWAY_RATES), p.horizon, p.hold,
                                          p.objective, p.predict_beacons, model, ukf, p.exact)
        return decision, CEMState(state.rngs, self._shift(decision.branch)), evaluated + fallback, away

    def _decide(self, state, belief: Belief, model: ModelParams, ukf: UKFParams):
        decision, state, _, _ = self.search(state, belief, model, ukf)
        return decision, state


SPEC = register_planner(PlannerSpec(
    name="cem", params=CEMParams, build=lambda params, scenario: CEM(params),
    report_keys=("horizon", "hold", "samples", "iterations", "objective"),
    nodes_per_decision=lambda p: float(p.iterations * p.samples * p.horizon * p.hold),
    plan="branch", group_key="hold",
    doc="receding-horizon cross-entropy optimisation of turn-rate sequences"))
