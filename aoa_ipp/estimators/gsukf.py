"""Gaussian-sum UKF: a bank of UKFs over a split of the prior (docs/MODEL.md §Estimator).

State: component means (N, C, 3), covariances (N, C, 3, 3) and normalized log weights
(N, C) (``-inf`` marks a pruned or merged component).

**Split of the prior** (:func:`split_prior`): the position part of ``N(mean0, P0)`` is
split on a ``grid x grid`` lattice in the whitened position coordinates. Along each axis
the lattice points are ``c_j = s_j sqrt((1 - spread^2) / var_s)``, ``s_j = j - (grid-1)/2``
with binomial weights ``C(grid-1, j) / 2^(grid-1)`` (variance ``var_s = (grid-1)/4``); a
component sits at ``mean0 + G Lp c`` (``Lp Lp^T = Pp`` the position block of P0,
``G = P0[:, :2] Pp^-1`` carries the heading along by its regression on the position) with
covariance ``P0 - (1 - spread^2) P0[:, :2] Pp^-1 P0[:2, :]``. The mixture has exactly the
prior's mean and covariance; each component's position standard deviations are ``spread``
times the prior's. ``grid = 1`` is the prior itself (one component).

**Step**: every component is predicted and updated by :func:`aoa_ipp.ukf.predict` and
:func:`aoa_ipp.ukf.update_statistics` — today's UKF — and its weight multiplied by its
innovation likelihood ``N(nu; 0, S)`` (wrapped bearing residuals). Components whose weight
falls below ``prune`` are dropped; then, heaviest first, each component absorbs every other
whose mean lies within squared Mahalanobis distance ``merge`` under its covariance (moment
matching, heading residuals wrapped). A component whose covariance stops being positive
definite is dropped; the run fails only when none is left.

**Re-split** (``resplit > 0`` and ``grid > 1``): when the mixture's NIS (below) exceeds the
upper ``resplit`` point of chi2(dof), the bearings contradict every component: the bank no
longer covers the state (a 3x3 split has no component beyond 1.22 prior standard
deviations per axis, so a 3.5-sigma initial error is ~4 component sigmas from all of
them). The predicted bank is then moment-matched, its covariance multiplied by
``inflation``, split as the prior is (:func:`split_prior`), and the step's update applied
to that bank instead (docs/MODEL.md §Gaussian-sum UKF). The NIS returned is that of the
contradicted bank.

**Summary** (logged and planned from): the moment-matched Gaussian of the mixture, the
heading mean relative to the heaviest component's; with one component left, that component
itself (so with ``grid = 1`` this filter is the UKF bit for bit).

**Cost**: a bank keeps ``grid^2`` slots, pruned and merged ones carrying weight 0, whose
values nothing reads. So only the live components are stepped: a run whose bank is one
Gaussian (most runs after the start-up) as a bank of width 1, the other runs' live slots
alone through the compiled UKF step (which computes each component on its own); the
positive-definiteness tests are compiled and the merge's pre-filter too
(:mod:`aoa_ipp.estimators.gsukf_kernel`; the greedy loop still decides every merge). The
same operations reach every live component, so the same bits: the sums over the slots add
exact zeros, and the arrays are kept C-contiguous, since numpy sums over an axis in another
order in another memory layout. ``GaussianSumUKF(live_only=False, compiled=False)`` steps
every slot of every bank on the numpy path, the oracle of the tests.

**NIS**: of the mixture's predictive innovation: ``nu = sum_c w_c nu_c``, ``S = sum_c w_c
(S_c + (nu_c - nu)(nu_c - nu)^T)`` with the predicted weights.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from math import comb

import numpy as np

from ..angles import circular_mean, wrap
from ..registry import EstimatorSpec, register_estimator
from ..schema import ParamError, param, rules
from .. import ukf_kernel
from ..ukf import UKFParams, innovation_statistics, predict, update_statistics
from . import gsukf_kernel
from .base import Estimator, StepOutput, normalize_log_weights, summary_ok


@dataclass(frozen=True)
class GSUKFParams(UKFParams):
    """Gaussian-sum UKF parameters: those of the component UKF (also the planners'
    look-ahead) and the split, pruning and merging of the bank (module docstring)."""

    grid: int = param(5, rules.at_least(1), unit="components per axis",
                      doc="the prior's position is split on a grid x grid lattice")
    spread: float = param(0.5, rules.greater_than(0.0), rules.at_most(1.0),
                          doc="component position std as a fraction of the prior's")
    prune: float = param(1e-3, rules.non_negative(), doc="drop components with a smaller "
                         "weight (in [0, 1))")
    merge: float = param(1.0, rules.non_negative(), doc="merge components within this "
                         "squared Mahalanobis distance (0: never)")
    resplit: float = param(1e-6, rules.non_negative(), doc="re-split the predicted bank when "
                           "its NIS has a chi-square tail probability below this (0: never)")
    inflation: float = param(4.0, rules.at_least(1.0), doc="covariance factor of a re-split "
                             "bank's Gaussian")

    def check(self) -> None:
        super().check()
        if not self.prune < 1.0:
            raise ParamError("prune", f"must be < 1 (got {self.prune!r})")
        if not self.resplit < 1.0:
            raise ParamError("resplit", f"must be < 1 (got {self.resplit!r})")

    @functools.cached_property
    def ukf(self) -> UKFParams:
        """The component UKF's parameters."""
        return UKFParams(alpha=self.alpha, beta=self.beta, kappa=self.kappa, redraw=self.redraw)


def split_prior(mean0, P0, grid: int, spread: float, model):
    """Split ``N(mean0[i], P0)`` into ``grid^2`` components (module docstring).

    mean0 (N, 3), P0 (3, 3) -> (means (N, C, 3), covs (C, 3, 3), weights (C,)), C = grid^2.
    """
    mean0 = np.asarray(mean0, dtype=float)
    P0 = np.asarray(P0, dtype=float)
    if grid == 1:
        return mean0[:, None, :].copy(), P0[None].copy(), np.ones(1)
    s = np.arange(grid) - (grid - 1) / 2.0
    b = np.array([comb(grid - 1, j) for j in range(grid)], dtype=float) / 2.0 ** (grid - 1)
    c = s * np.sqrt((1.0 - spread**2) / ((grid - 1) / 4.0))
    ca, cb = np.meshgrid(c, c, indexing="ij")
    u = np.stack([ca.ravel(), cb.ravel()], axis=-1)                  # (C, 2) whitened offsets
    weights = np.outer(b, b).ravel()
    Pp = P0[:2, :2]
    G = P0[:, :2] @ np.linalg.inv(Pp)                                  # (3, 2)
    offsets = u @ np.linalg.cholesky(Pp).T @ G.T                       # (C, 3)
    covs = P0 - (1.0 - spread**2) * (G @ P0[:2, :])
    covs = np.broadcast_to(0.5 * (covs + covs.T), (len(weights), 3, 3)).copy()
    means = mean0[:, None, :] + offsets[None]
    if model.heading_is_angle:
        means[..., 2] = wrap(means[..., 2])
    return means, covs, weights


def _residuals(means, center, model):
    """``means - center`` over the last axis with the heading residual wrapped if it is an angle."""
    d = means - center
    if model.heading_is_angle:
        d[..., 2] = wrap(d[..., 2])
    return d


def mixture_innovation(w_pred, active, nu, S, nis_c, logdet_c, heard):
    """The mixture's predictive innovation NIS (module docstring, "NIS"), its degrees of
    freedom, and each component's innovation log-likelihood (up to a constant).

    w_pred (N, C) the predicted weights (0 where not ``active``), nu (N, C, B) and S (N, C, B,
    B) the components' innovations and their covariances, nis_c and logdet_c (N, C) their own
    NIS and log det S, heard (N, B) -> (nis (N,), dof (N,), log_lik (N, C)).
    :func:`aoa_ipp.estimators.gsukf_kernel.mixture_innovation` is the same arithmetic compiled."""
    nu_m = np.where(active[..., None], w_pred[..., None] * nu, 0.0).sum(axis=1)
    dnu = nu - nu_m[:, None, :]
    S_c = S + dnu[..., :, None] * dnu[..., None, :]
    S_m = np.where(active[..., None, None], w_pred[..., None, None] * S_c, 0.0).sum(axis=1)
    nis, _, dof = innovation_statistics(nu_m, S_m, heard)
    return nis, dof, -0.5 * (np.where(dof[:, None] > 0, nis_c, 0.0) + logdet_c)


def moment_match(means, covs, weights, model, reference):
    """One Gaussian with the moments of a mixture: (..., C, 3), (..., C, 3, 3), (..., C) -> ((..., 3), (..., 3, 3)).

    ``weights`` need not sum to 1 (they are normalized); zero weights drop a component
    (its mean and covariance may be anything finite or not). ``reference`` (..., 3): the
    heading of the mean is taken relative to ``reference[..., 2]``.
    """
    use = weights > 0
    w = np.where(use, weights, 0.0)
    w = w / w.sum(axis=-1, keepdims=True)
    m_safe = np.where(use[..., None], means, reference[..., None, :])
    P_safe = np.where(use[..., None, None], covs, 0.0)
    mean = np.empty(means.shape[:-2] + (3,))
    mean[..., :2] = (w[..., None] * m_safe[..., :2]).sum(axis=-2)
    if model.heading_is_angle:
        mean[..., 2] = circular_mean(m_safe[..., 2], w, reference=reference[..., 2])
    else:
        mean[..., 2] = (w * m_safe[..., 2]).sum(axis=-1)
    d = _residuals(m_safe, mean[..., None, :], model)
    spread = d[..., :, None] * d[..., None, :]
    cov = (w[..., None, None] * (P_safe + spread)).sum(axis=-3)
    return mean, 0.5 * (cov + np.swapaxes(cov, -1, -2))


class GaussianSumUKF(Estimator):
    """A bank of UKFs over a split prior, weighted by their innovation likelihoods."""

    name = "gsukf"

    def __init__(self, params: GSUKFParams = GSUKFParams(), compiled: bool | None = None,
                 live_only: bool = True):
        super().__init__(params, compiled)
        #: step the live components alone: a run whose bank is one Gaussian as a bank of
        #: width 1, the others' live slots only (the same bits: module docstring, "Cost");
        #: False steps every slot of every bank, the oracle
        self.live_only = live_only

    @property
    def lookahead_ukf(self) -> UKFParams:
        return self.params.ukf

    def init_state(self, mean0, P0, rngs, model):
        p = self.params
        means, covs, weights = split_prior(mean0, P0, p.grid, p.spread, model)
        covs = np.broadcast_to(covs, means.shape + (3,)).copy()
        log_w = np.broadcast_to(np.log(weights), means.shape[:2]).copy()
        state = {"means": means, "covs": covs, "log_weights": log_w}
        mean, cov = self._summary(state, model)
        return state, StepOutput(mean=mean, cov=cov, nis=np.full(means.shape[0], np.nan),
                                 nis_dof=np.zeros(means.shape[0], dtype=int),
                                 ok=summary_ok(mean, cov))

    def _summary(self, state, model):
        means, covs, log_w = state["means"], state["covs"], state["log_weights"]
        best = np.argmax(log_w, axis=-1)
        rows = np.arange(means.shape[0])
        one_m, one_P = means[rows, best], covs[rows, best]
        single = np.isfinite(log_w).sum(axis=-1) == 1
        if single.all():
            return one_m.copy(), one_P.copy()
        with np.errstate(invalid="ignore", over="ignore"):
            mm, mP = self._moment_match(means, covs, np.exp(log_w), model, one_m)
        return (np.where(single[:, None], one_m, mm), np.where(single[:, None, None], one_P, mP))

    def _moment_match(self, means, covs, weights, model, reference):
        """:func:`moment_match` of banks (N, C, ...), compiled where the UKF step is (the same
        bits, :func:`aoa_ipp.estimators.gsukf_kernel.moment_match`)."""
        if (self.compiled is not False and gsukf_kernel.HAVE_NUMBA
                and weights.shape[-1] <= gsukf_kernel.PAIRWISE_BLOCK):
            return gsukf_kernel.moment_match(
                np.ascontiguousarray(means, dtype=float), np.ascontiguousarray(covs, dtype=float),
                np.ascontiguousarray(weights, dtype=float),
                np.ascontiguousarray(reference, dtype=float), bool(model.heading_is_angle))
        return moment_match(means, covs, weights, model, reference)

    def _merge(self, state, model):
        """Greedy merging, heaviest component first, of the runs with several components."""
        thr = self.params.merge
        means, covs, log_w = state["means"], state["covs"], state["log_weights"]
        several = np.flatnonzero(np.isfinite(log_w).sum(axis=-1) > 1)
        if several.size == 0:
            return state
        # only runs with a pair of live components within the threshold (with a margin for
        # the rounding of inv, or of the compiled pre-filter, against solve) enter the loop,
        # which decides exactly
        alive = np.isfinite(log_w[several])
        if self.compiled is not False and gsukf_kernel.HAVE_NUMBA:
            near = gsukf_kernel.merge_candidates(means[several], covs[several], alive, thr,
                                                 bool(model.heading_is_angle))
        else:
            d = _residuals(means[several, None, :, :], means[several, :, None, :], model)
            with np.errstate(invalid="ignore"):
                P_inv = np.linalg.inv(np.where(alive[..., None, None], covs[several], np.eye(3)))
                d2 = (d * (P_inv[:, :, None] * d[..., None, :]).sum(axis=-1)).sum(axis=-1)
            pair = alive[:, :, None] & alive[:, None, :] & ~np.eye(alive.shape[1], dtype=bool)
            near = np.any(pair & (d2 < thr * (1 + 1e-9)), axis=(1, 2))
        for n in several[near]:
            alive = np.isfinite(log_w[n])
            for i in np.argsort(-log_w[n], kind="stable"):
                if not alive[i]:
                    continue
                others = np.flatnonzero(alive)
                d = _residuals(means[n, others], means[n, i], model)
                d2 = (d * np.linalg.solve(covs[n, i], d.T).T).sum(axis=-1)
                group = others[d2 < thr]
                group = group[group != i]
                if group.size == 0:
                    continue
                members = np.concatenate([[i], group])
                w = np.exp(log_w[n, members])
                m, P = moment_match(means[n, members], covs[n, members], w, model, means[n, i])
                means[n, i], covs[n, i] = m, P
                log_w[n, i] = np.log(w.sum())
                log_w[n, group] = -np.inf
                alive[group] = False
        return state

    def _update_bank(self, log_w, m_p, P_p, z, heard, beacons, model, points=None):
        """Update every live component of the predicted bank ``(log_w, m_p, P_p)`` with the
        bearings and weight it by its innovation likelihood, then prune.

        Returns (means, covs, new log weights, comp_ok, mixture NIS, its dof); ``points``
        the predicted sigma points of the components, if at hand."""
        p, ukf = self.params, self.params.ukf
        active = np.isfinite(log_w)
        beacons = np.asarray(beacons)
        B = heard.shape[-1]
        rows, cols = self._live_slots(active)
        if rows is None:
            means, covs, nu, S, nis_c, logdet_c, _ = update_statistics(
                m_p, P_p, z[:, None, :], heard[:, None, :], beacons[:, None], model, ukf,
                points=points, check=False, compiled=self.compiled)
        else:  # the live slots alone; the others keep the prediction (nothing reads them)
            live = update_statistics(
                m_p[rows, cols], P_p[rows, cols], z[rows], heard[rows], beacons[rows], model,
                ukf, points=None if points is None else points[rows, cols], check=False,
                compiled=self.compiled)
            means, covs = m_p.copy(), P_p.copy()
            nu, S = np.zeros(active.shape + (B,)), np.broadcast_to(np.eye(B), active.shape + (B, B)).copy()
            nis_c, logdet_c = np.full(active.shape, np.nan), np.zeros(active.shape)
            for full, part in zip((means, covs, nu, S, nis_c, logdet_c), live):
                full[rows, cols] = part

        w_pred = np.where(active, np.exp(log_w), 0.0)
        # numpy sums over the slots one after the other, except with one beacon (pairwise)
        use_kernel = (self.compiled is not False and gsukf_kernel.HAVE_NUMBA
                      and 2 <= B <= ukf_kernel.MAX_BEACONS)
        nis, dof, log_lik = (gsukf_kernel.mixture_innovation if use_kernel else mixture_innovation)(
            w_pred, active, nu, S, nis_c, logdet_c, heard)
        comp_ok = active & self._ok(means, covs, model, B) & np.isfinite(log_lik)
        new_w = normalize_log_weights(np.where(comp_ok, log_w + log_lik, -np.inf))[0]
        if p.prune > 0:
            new_w = normalize_log_weights(np.where(new_w >= np.log(p.prune), new_w, -np.inf))[0]
        return means, covs, new_w, comp_ok, nis, dof

    def _resplit(self, log_w, m_p, P_p, model):
        """The predicted bank of each run re-split: its moment-matched Gaussian with the
        covariance times ``inflation``, split as the prior is (:func:`split_prior`)."""
        p = self.params
        with np.errstate(invalid="ignore", over="ignore"):
            best = np.argmax(log_w, axis=-1)
            ref = m_p[np.arange(m_p.shape[0]), best]
            mean, cov = self._moment_match(m_p, P_p, np.where(np.isfinite(log_w), np.exp(log_w), 0.0),
                                           model, ref)
        n, C = m_p.shape[0], p.grid**2
        means, covs, new_w = np.empty((n, C, 3)), np.empty((n, C, 3, 3)), np.empty((n, C))
        for j in range(n):
            mj, cj, wj = split_prior(mean[j:j + 1], p.inflation * cov[j], p.grid, p.spread, model)
            means[j], covs[j], new_w[j] = mj[0], cj, np.log(wj)
        return new_w, means, covs

    def step(self, state, omega, z, heard, beacons, model):
        log_w = state["log_weights"]
        N, C = log_w.shape
        single = np.isfinite(log_w).sum(axis=-1) == 1
        if not self.live_only or C == 1 or not single.any():
            return self._step_bank(state, omega, z, heard, beacons, model)
        omega, z = np.asarray(omega, dtype=float), np.asarray(z, dtype=float)
        heard, beacons = np.asarray(heard, dtype=bool), np.asarray(beacons, dtype=float)
        rows = np.flatnonzero(single)
        slot = np.argmax(log_w[rows], axis=-1)
        one = {k: state[k][rows, slot][:, None] for k in ("means", "covs", "log_weights")}
        parts = [(rows, *self._step_bank(one, omega[rows], z[rows], heard[rows], beacons[rows],
                                         model))]
        if rows.size < N:
            rest = np.flatnonzero(~single)
            sub = {k: state[k][rest] for k in ("means", "covs", "log_weights")}
            parts.append((rest, *self._step_bank(sub, omega[rest], z[rest], heard[rest],
                                                 beacons[rest], model)))
        new = {"means": np.empty((N, C, 3)), "covs": np.empty((N, C, 3, 3)),
               "log_weights": np.full((N, C), -np.inf)}
        out = {f: np.empty((N,) + getattr(parts[0][2], f).shape[1:],
                           dtype=getattr(parts[0][2], f).dtype) for f in _OUTPUT_FIELDS}
        for r, bank, o in parts:
            w = bank["log_weights"].shape[1]
            new["log_weights"][r, :w] = bank["log_weights"]
            for k in ("means", "covs"):
                if w < C:  # a width-1 bank not re-split: the other slots copy it, weight 0
                    new[k][r] = bank[k][:, :1]
                new[k][r, :w] = bank[k]
            for f in _OUTPUT_FIELDS:
                out[f][r] = getattr(o, f)
        return new, StepOutput(**out)

    def _ok(self, mean, cov, model, B):
        """:func:`~aoa_ipp.estimators.base.summary_ok` of (..., 3), (..., 3, 3), compiled where
        the UKF step is (the same test, :func:`aoa_ipp.ukf_kernel.summary_ok`)."""
        lead = mean.shape[:-1]
        if self.compiled is not False and ukf_kernel.available(model, B):
            ok = ukf_kernel.summary_ok(mean.reshape(-1, 3), cov.reshape(-1, 3, 3))
        else:
            ok = summary_ok(mean.reshape(-1, 3), cov.reshape(-1, 3, 3))
        return ok.reshape(lead)

    def _live_slots(self, active):
        """(rows, slots) of the live components of banks ``active`` (N, C), or (None, None)
        to step every slot (all live, or not ``live_only``). The compiled UKF step computes
        each component on its own, so the live ones stepped alone keep their bits."""
        if not self.live_only or active.all():
            return None, None
        return np.nonzero(active)

    def _step_bank(self, state, omega, z, heard, beacons, model):
        """The step of every slot of every bank of ``state`` (any width: a bank narrower
        than ``grid^2`` is widened where it is re-split)."""
        p, ukf = self.params, self.params.ukf
        heard = np.asarray(heard, dtype=bool)
        log_w = state["log_weights"]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            rows, cols = self._live_slots(np.isfinite(log_w))
            if rows is None:
                m_p, P_p, pts = predict(state["means"], state["covs"],
                                        np.asarray(omega)[:, None], model, ukf, check=False,
                                        compiled=self.compiled)
            else:  # the live slots alone; the others keep their values (nothing reads them)
                live = predict(state["means"][rows, cols], state["covs"][rows, cols],
                               np.asarray(omega)[rows], model, ukf, check=False,
                               compiled=self.compiled)
                m_p, P_p = state["means"].copy(), state["covs"].copy()
                pts = np.zeros(log_w.shape + (7, 3))
                for full, part in zip((m_p, P_p, pts), live):
                    full[rows, cols] = part
            means, covs, new_w, comp_ok, nis, dof = self._update_bank(
                log_w, m_p, P_p, z, heard, beacons, model, points=pts)
            if p.resplit > 0 and p.grid > 1:
                # bearings the bank predicts with a chi-square tail probability below
                # `resplit`: it does not cover the state; re-split its prediction, wider
                flag = (dof > 0) & (nis > _chi2_isf(p.resplit, np.maximum(dof, 1)))
                idx = np.flatnonzero(flag)
                if idx.size:
                    lw_r, m_r, P_r = self._resplit(log_w[idx], m_p[idx], P_p[idx], model)
                    m2, P2, w2, ok2, _, _ = self._update_bank(
                        lw_r, m_r, P_r, z[idx], heard[idx], np.asarray(beacons)[idx], model)
                    better = ok2.any(axis=-1)
                    idx, m2, P2, w2, ok2 = idx[better], m2[better], P2[better], w2[better], ok2[better]
                    means, covs, new_w, comp_ok, log_w = _widen(
                        m2.shape[1], means, covs, new_w, comp_ok, log_w)
                    means[idx], covs[idx], new_w[idx], comp_ok[idx] = m2, P2, w2, ok2
        any_ok = comp_ok.any(axis=-1)
        # runs without any good component keep finite placeholders; simulate discards them
        new_w = np.where(any_ok[:, None], new_w, log_w)
        new = {"means": means, "covs": covs, "log_weights": new_w}
        if p.merge > 0 and p.grid > 1:
            new = self._merge(new, model)
        mean, cov = self._summary(new, model)
        ok = any_ok & self._ok(mean, cov, model, np.shape(beacons)[-2])
        return new, StepOutput(mean=mean, cov=cov, nis=nis, nis_dof=dof, ok=ok)


_OUTPUT_FIELDS = tuple(f.name for f in dataclasses.fields(StepOutput))


def _widen(C, means, covs, new_w, comp_ok, log_w):
    """C-contiguous copies of a bank's arrays with ``C`` slots: the slots added copy the
    first one, with weight 0 (log ``-inf``) and not ok. (The layout matters: numpy's sums
    over the slots of the summary and the merge take another order in another layout.)"""
    w = means.shape[1]
    if w == C:
        return means.copy(), covs.copy(), new_w.copy(), comp_ok.copy(), log_w

    def grow(a, fill):
        out = np.empty(a.shape[:1] + (C,) + a.shape[2:], dtype=a.dtype)
        out[:, :w], out[:, w:] = a, fill
        return out

    return (grow(means, means[:, :1]), grow(covs, covs[:, :1]), grow(new_w, -np.inf),
            grow(comp_ok, False), grow(log_w, -np.inf))


def _chi2_isf(p: float, dof):
    """Upper ``p`` point of chi2(dof), dof an int array (>= 1)."""
    dof = np.asarray(dof)
    return _chi2_table(p, int(dof.max()))[dof - 1]


@functools.lru_cache(maxsize=64)
def _chi2_table(p: float, most: int) -> np.ndarray:
    """``stats.chi2.isf(p, k)`` for k = 1..most (elementwise, so the same values as for any
    array of them), read-only."""
    from scipy import stats

    table = stats.chi2.isf(p, np.arange(1, most + 1))
    table.flags.writeable = False
    return table


SPEC = register_estimator(EstimatorSpec(
    name="gsukf", params=GSUKFParams, build=GaussianSumUKF,
    report_keys=("grid", "spread"),
    doc="Gaussian-sum UKF over a grid split of the position prior"))
