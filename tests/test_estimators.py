"""Oracle tests of the estimators (aoa_ipp.estimators): UKF, particle filter, Gaussian-sum UKF.

Oracles:
- the Kalman filter (textbook matrix form, written here) on a linear-Gaussian model, on
  which the UKF is exact, the Gaussian-sum filter is exactly a bank of Kalman filters with
  Bayes weights, and the particle filter converges to it (tested within its Monte Carlo
  error, estimated from independent replicates);
- the closed loop as it was before estimators existed (a copy of its filter loop here);
- the chi-square distribution of the NIS of an exact filter;
- a rotation of the whole world (bearings relative to the heading are invariant), which
  moves the heading across the +-pi seam;
- plain means on unwrapped copies of angles straddling +-pi.

The linear-Gaussian model plugs into the filters through the same members as
:class:`aoa_ipp.model.ModelParams` (transition, measure, noise_variance, Q and the angle
flags): the filters are not mocked, only the model differs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from aoa_ipp.angles import wrap
from aoa_ipp.beacons import RandomWaypointBeacons
from aoa_ipp.estimators import UKFEstimator, keep_where
from aoa_ipp.estimators.gsukf import (GaussianSumUKF, GSUKFParams, mixture_innovation,
                                      moment_match, split_prior)
from aoa_ipp.estimators.pf import ParticleFilter, PFParams, systematic_indices, weighted_summary
from aoa_ipp.model import ModelParams, bearings
from aoa_ipp.planners import make_planner
from aoa_ipp.registry import estimators
from aoa_ipp.simulate import STREAMS, Scenario, run_streams, simulate
from aoa_ipp.ukf import (UKFParams, innovation_statistics, predict, update,
                         update_with_innovation)

MODEL = ModelParams()


# ------------------------------------------------------------- linear-Gaussian model
@dataclass(frozen=True)
class LinearGaussian:
    """x' = F x + g omega + w, w ~ N(0, Q); z_i = [b_ix, b_iy, -1] . x + v_i, v_i ~ N(0, r).

    No quantity is an angle; the "beacon" positions only set the measurement rows.
    """

    heading_is_angle = False
    measurement_is_angle = False
    r: float = 0.04

    @property
    def F(self):
        return np.array([[1.0, 0.0, 0.3], [0.0, 1.0, -0.2], [0.0, 0.0, 0.95]])

    @property
    def g(self):
        return np.array([0.0, 0.1, 1.0])

    @property
    def Q(self):
        return np.diag([0.01, 0.02, 0.005])

    def transition(self, state, omega):
        state = np.asarray(state, dtype=float)
        omega = np.asarray(omega, dtype=float)
        F, g = self.F, self.g
        out = np.empty(np.broadcast_shapes(state.shape, omega.shape + (3,)))
        for i in range(3):
            out[..., i] = (F[i, 0] * state[..., 0] + F[i, 1] * state[..., 1]
                           + F[i, 2] * state[..., 2] + g[i] * omega)
        return out

    def H(self, beacons):
        b = np.asarray(beacons, dtype=float)
        return np.concatenate([b, -np.ones(b.shape[:-1] + (1,))], axis=-1)  # (..., B, 3)

    def measure(self, state, beacons):
        H = self.H(beacons)
        s = np.asarray(state, dtype=float)[..., None, :]
        return H[..., 0] * s[..., 0] + H[..., 1] * s[..., 1] + H[..., 2] * s[..., 2]

    def noise_variance(self, state, beacons):
        shape = np.broadcast_shapes(np.shape(state)[:-1] + (1,), np.shape(beacons)[:-1])
        return np.full(shape, self.r)


LG = LinearGaussian()
LG_BEACONS = np.array([[1.0, 0.5], [-0.5, 1.5], [2.0, -1.0]])
LG_OMEGA = 0.05


def kf(mean, P, zs, heard, model=LG, beacons=LG_BEACONS, omega=LG_OMEGA):
    """Textbook Kalman filter over steps: returns lists of (mean, P, nis, log N(nu; 0, S))."""
    out = []
    for z, h in zip(zs, heard):
        mean = model.F @ mean + model.g * omega
        P = model.F @ P @ model.F.T + model.Q
        H = model.H(beacons)[h]
        S = H @ P @ H.T + model.r * np.eye(h.sum())
        nu = z[h] - H @ mean
        K = P @ H.T @ np.linalg.inv(S)
        mean = mean + K @ nu
        I_KH = np.eye(3) - K @ H
        P = I_KH @ P @ I_KH.T + model.r * K @ K.T
        nis = nu @ np.linalg.solve(S, nu) if h.any() else np.nan
        loglik = -0.5 * (nu @ np.linalg.solve(S, nu) + np.linalg.slogdet(S)[1]) if h.any() else 0.0
        out.append((mean, P, nis, loglik))
    return out


def lg_data(rng, x0, P0, steps, heard, model=LG):
    """One truth trajectory of the linear-Gaussian model and its measurements (steps, B)."""
    x = x0 + np.linalg.cholesky(P0) @ rng.standard_normal(3)
    zs = []
    for _ in range(steps):
        x = model.F @ x + model.g * LG_OMEGA + np.sqrt(np.diag(model.Q)) * rng.standard_normal(3)
        zs.append(model.H(LG_BEACONS) @ x + math.sqrt(model.r) * rng.standard_normal(len(LG_BEACONS)))
    return np.array(zs), np.broadcast_to(heard, (steps, len(LG_BEACONS)))


def run_estimator(est, mean0, P0, zs, heard, rngs, model=LG, beacons=LG_BEACONS, omega=LG_OMEGA):
    """Run ``est`` on N runs (mean0 (N, 3)) over zs (N, steps, B): list of StepOutputs."""
    N = mean0.shape[0]
    state, first = est.init_state(mean0, P0, rngs, model)
    outs = [first]
    for k in range(zs.shape[1]):
        state, o = est.step(state, np.full(N, omega), zs[:, k], heard[:, k],
                            np.broadcast_to(beacons, (N,) + beacons.shape), model)
        outs.append(o)
    return outs


P0_LG = np.array([[1.0, 0.3, 0.1], [0.3, 2.0, -0.2], [0.1, -0.2, 0.5]])
HEARD_LG = np.array([[True, True, True], [True, False, True], [False, False, False],
                     [False, True, False]] * 5)


# ----------------------------------------------------------------------------- UKF
def test_ukf_estimator_equals_kalman_filter_on_linear_gaussian_model():
    rng = np.random.default_rng(1)
    zs, heard = lg_data(rng, np.zeros(3), P0_LG, len(HEARD_LG), HEARD_LG)
    heard = np.asarray(HEARD_LG)
    outs = run_estimator(UKFEstimator(), np.zeros((1, 3)), P0_LG, zs[None], heard[None], [None])
    ref = kf(np.zeros(3), P0_LG, zs, heard)
    for o, (m, P, nis, _) in zip(outs[1:], ref):
        assert np.allclose(o.mean[0], m, rtol=0, atol=1e-12)
        assert np.allclose(o.cov[0], P, rtol=1e-11, atol=1e-13)
        assert (np.isnan(o.nis[0]) and np.isnan(nis)) or math.isclose(o.nis[0], nis, rel_tol=1e-10)
    assert [int(o.nis_dof[0]) for o in outs[1:]] == list(heard.sum(axis=1))


def test_nis_has_its_chi_square_mean_on_the_linear_gaussian_model():
    # An exact filter's innovations are white: the NIS of N runs x K steps with 3 heard
    # beacons are independent chi2(3) samples, so their mean has standard deviation
    # sqrt(2 * 3 / (N K)) = 0.0173 for N K = 20000; accept 4 standard deviations.
    N, K = 400, 50
    rng = np.random.default_rng(5)
    data = [lg_data(rng, np.zeros(3), P0_LG, K, np.ones(3, bool)) for _ in range(N)]
    zs = np.stack([d[0] for d in data])
    heard = np.ones((N, K, 3), dtype=bool)
    # the filters start at the prior mean 0 while each truth starts at x0 ~ N(0, P0)
    outs = run_estimator(UKFEstimator(), np.zeros((N, 3)), P0_LG, zs, heard, [None] * N)
    nis = np.stack([o.nis for o in outs[1:]])
    sd = math.sqrt(2 * 3 / nis.size)
    assert abs(nis.mean() - 3.0) < 4 * sd
    assert np.all(np.stack([o.nis_dof for o in outs[1:]]) == 3)


def test_innovation_statistics_equal_the_heard_subset():
    rng = np.random.default_rng(3)
    for _ in range(20):
        mean = np.array([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)])
        P = np.diag(rng.uniform(0.01, 0.5, 3))
        beacons = rng.uniform(-5, 5, (4, 2))
        heard = rng.random(4) < 0.6
        z = wrap(bearings(mean, beacons) + rng.normal(0, 0.1, 4))
        m, Pu, nu, S = update_with_innovation(mean, P, np.where(heard, z, np.nan), heard,
                                              beacons, MODEL, UKFParams())
        m2, P2 = update(mean, P, z, heard, beacons, MODEL, UKFParams())
        assert np.array_equal(m, m2) and np.array_equal(Pu, P2)
        nis, logdet, dof = innovation_statistics(nu, S, heard)
        assert dof == heard.sum()
        Sh = S[np.ix_(heard, heard)]
        if heard.any():
            assert math.isclose(nis, nu[heard] @ np.linalg.solve(Sh, nu[heard]), rel_tol=1e-12)
            assert math.isclose(logdet, np.linalg.slogdet(Sh)[1], rel_tol=1e-12, abs_tol=1e-12)
            # the residuals are wrapped: |nu| <= pi even for bearings near the seam
            assert np.all(np.abs(nu) <= np.pi)
        else:
            assert np.isnan(nis) and logdet == 0.0


def scenario_s2(duration=40.0):
    """Scenario 2 of the paper (10 km square) shortened."""
    return Scenario(MODEL, duration, [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                    RandomWaypointBeacons(3, 10.0, 0.050), name="s2")


def old_closed_loop(scenario, planner, ukf, seed, runs):
    """The closed loop's filter as it was before estimators: predict + update per step."""
    from aoa_ipp.beacons import active_mask
    from aoa_ipp.model import kinematics, measurement_variance
    from aoa_ipp.planners.base import Belief
    from aoa_ipp.simulate import _draw_run
    from aoa_ipp.ukf import cholesky3

    model, K, B, N = scenario.model, scenario.n_steps, scenario.beacons.count, len(runs)
    streams = [run_streams(seed, r) for r in runs]
    draws = [_draw_run(scenario, s) for s in streams]
    beacons = np.stack([d["beacons"] for d in draws])
    vel = np.stack([d["beacon_velocity"] for d in draws])
    active = np.broadcast_to(active_mask(scenario.loss, B, scenario.times), (N, K + 1, B))
    truth = np.broadcast_to(scenario.x0, (N, 3)).copy()
    truth[:, 2] = wrap(truth[:, 2])
    mean = scenario.x0 + np.stack([d["initial_error"] for d in draws])
    mean[:, 2] = wrap(mean[:, 2])
    cov = np.broadcast_to(scenario.P0, (N, 3, 3)).copy()
    est, covs = [mean], [cov]
    state = planner.init_state([s["planner"] for s in streams], model)
    failed = np.zeros(N, bool)
    for k in range(K):
        dec, state = planner.decide(state, Belief(mean, cov, beacons[:, k], vel[:, k], active[:, k]),
                                    model, ukf)
        truth = kinematics(truth, dec.omega, model) + np.stack([d["process"][k] for d in draws])
        truth[:, 2] = wrap(truth[:, 2])
        b = beacons[:, k + 1]
        noise = np.stack([d["measurement"][k + 1] for d in draws])
        z = wrap(bearings(truth, b) + np.sqrt(measurement_variance(truth, b, model)) * noise)
        mp, Pp, pts = predict(mean, cov, dec.omega, model, ukf, check=False)
        m, P = update(mp, Pp, z, active[:, k + 1], b, model, ukf, points=pts, check=False)
        failed |= ~(cholesky3(P)[1] & np.all(np.isfinite(m), axis=-1))
        mean = np.where(failed[:, None], mean, m)
        cov = np.where(failed[:, None, None], cov, P)
        est.append(mean)
        covs.append(cov)
    return np.stack(est, axis=1), np.stack(covs, axis=1)


def test_ukf_estimator_reproduces_the_closed_loop_before_estimators_bit_for_bit():
    sc = scenario_s2(40.0)
    runs = [8, 9, 10, 11, 12]  # run 11: the prior spans a beacon and the UKF diverges
    for ukf in (UKFParams(), UKFParams(alpha=0.5, kappa=1.0, redraw=False)):
        planner = make_planner("lsla", l=2, m=3)
        est, covs = old_closed_loop(sc, planner, ukf, 0, runs)
        for estimator in (ukf, UKFEstimator(ukf)):
            tr = simulate(sc, planner, estimator, 0, runs)
            assert np.array_equal(tr.estimate, est) and np.array_equal(tr.covariance, covs)


def test_simulate_records_nis_and_its_degrees_of_freedom():
    sc = scenario_s2(30.0)
    tr = simulate(sc, make_planner("straight"), UKFParams(), 0, range(4))
    assert np.isnan(tr.nis[:, 0]).all() and np.all(tr.nis_dof[:, 0] == 0)
    assert np.array_equal(tr.nis_dof[:, 1:], tr.heard[:, 1:].sum(axis=-1))
    assert np.all(tr.nis[:, 1:] >= 0)


def test_estimator_stream_is_appended_and_leaves_the_others_unchanged():
    assert STREAMS[:5] == ("initial", "beacons", "process", "measurement", "planner")
    assert STREAMS[5] == "estimator"
    children5 = np.random.SeedSequence(4, spawn_key=(7,)).spawn(5)
    streams = run_streams(4, 7)
    for name, child in zip(STREAMS[:5], children5):
        assert np.array_equal(streams[name].standard_normal(3),
                              np.random.default_rng(child).standard_normal(3))


def test_keep_where_keeps_old_runs_and_passes_lists():
    old = {"a": np.zeros((3, 2)), "r": ["x"]}
    new = {"a": np.ones((3, 2)), "r": ["y"]}
    out = keep_where(np.array([True, False, True]), old, new)
    assert np.array_equal(out["a"], [[0, 0], [1, 1], [0, 0]]) and out["r"] == ["y"]


def test_registry_builds_each_estimator():
    assert {"ukf", "pf", "gsukf"} <= set(estimators.names())
    for name, cls in (("ukf", UKFEstimator), ("pf", ParticleFilter), ("gsukf", GaussianSumUKF)):
        spec = estimators.get(name)
        assert isinstance(spec.build(spec.params()), cls)


# ------------------------------------------------------------------ Gaussian-sum UKF
@pytest.mark.parametrize("grid,spread", [(1, 0.5), (2, 0.3), (3, 0.5), (5, 0.8), (4, 1.0)])
def test_split_prior_keeps_the_prior_moments(grid, spread):
    mean0 = np.array([[0.5, -1.0, 3.0]])
    P0 = np.array([[2.0, 0.4, 0.05], [0.4, 1.0, -0.03], [0.05, -0.03, 0.01]])
    means, covs, w = split_prior(mean0, P0, grid, spread, LG)
    assert means.shape == (1, grid * grid, 3) and math.isclose(w.sum(), 1.0)
    mean = (w[:, None] * means[0]).sum(axis=0)
    d = means[0] - mean
    cov = (w[:, None, None] * (covs + d[:, :, None] * d[:, None, :])).sum(axis=0)
    assert np.allclose(mean, mean0[0], atol=1e-14) and np.allclose(cov, P0, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(covs) > 0)
    expected = spread if grid > 1 else 1.0  # one component is the prior itself
    assert np.allclose(np.sqrt(covs[0, [0, 1], [0, 1]]), expected * np.sqrt(np.diag(P0)[:2]))


@pytest.mark.parametrize("grid,spread", [(2, 0.3), (3, 0.5), (5, 0.7)])
def test_gaussian_sum_equals_a_bank_of_kalman_filters_with_bayes_weights(grid, spread):
    rng = np.random.default_rng(grid)
    zs, _ = lg_data(rng, np.zeros(3), P0_LG, len(HEARD_LG), HEARD_LG)
    heard = np.asarray(HEARD_LG)
    mean0 = np.array([[0.2, -0.1, 0.3]])
    p = GSUKFParams(grid=grid, spread=spread, prune=0.0, merge=0.0)
    outs = run_estimator(GaussianSumUKF(p), mean0, P0_LG, zs[None], heard[None], [None])
    means, covs, w = split_prior(mean0, P0_LG, grid, spread, LG)
    bank = [kf(means[0, c], covs[c], zs, heard) for c in range(len(w))]
    logw = np.log(w)
    for k, o in enumerate(outs[1:]):
        logw = logw + np.array([bank[c][k][3] for c in range(len(w))])
        wk = np.exp(logw - logw.max())
        wk /= wk.sum()
        m = sum(wk[c] * bank[c][k][0] for c in range(len(w)))
        P = sum(wk[c] * (bank[c][k][1] + np.outer(bank[c][k][0] - m, bank[c][k][0] - m))
                for c in range(len(w)))
        assert np.allclose(o.mean[0], m, atol=1e-10) and np.allclose(o.cov[0], P, atol=1e-10)


def test_gaussian_sum_with_identical_components_equals_the_kalman_filter():
    # spread 1 puts every component at the prior itself: the mixture is N(mean0, P0)
    rng = np.random.default_rng(9)
    zs, _ = lg_data(rng, np.zeros(3), P0_LG, len(HEARD_LG), HEARD_LG)
    heard = np.asarray(HEARD_LG)
    outs = run_estimator(GaussianSumUKF(GSUKFParams(grid=3, spread=1.0, merge=0.0)),
                         np.zeros((1, 3)), P0_LG, zs[None], heard[None], [None])
    for o, (m, P, nis, _) in zip(outs[1:], kf(np.zeros(3), P0_LG, zs, heard)):
        assert np.allclose(o.mean[0], m, atol=1e-11) and np.allclose(o.cov[0], P, atol=1e-11)
        assert (np.isnan(o.nis[0]) and np.isnan(nis)) or math.isclose(o.nis[0], nis, rel_tol=1e-9)


def test_gaussian_sum_merges_coincident_and_prunes_unlikely_components():
    # spread 1: nine copies of the prior, merged into one at the first step, which then is
    # the Kalman filter; a split whose outer components the data rule out prunes them.
    rng = np.random.default_rng(12)
    zs, _ = lg_data(rng, np.zeros(3), P0_LG, 6, np.ones(3, bool))
    est = GaussianSumUKF(GSUKFParams(grid=3, spread=1.0))
    state, _ = est.init_state(np.zeros((1, 3)), P0_LG, [None], LG)
    ref = kf(np.zeros(3), P0_LG, zs, np.ones((6, 3), bool))
    for k in range(6):
        state, o = est.step(state, np.full(1, LG_OMEGA), zs[None, k], np.ones((1, 3), bool),
                            LG_BEACONS[None], LG)
        assert np.isfinite(state["log_weights"]).sum() == 1
        assert np.allclose(o.mean[0], ref[k][0], atol=1e-11) and np.allclose(o.cov[0], ref[k][1], atol=1e-11)
    wide = GaussianSumUKF(GSUKFParams(grid=5, spread=0.2, prune=1e-3, merge=0.0))
    state, _ = wide.init_state(np.zeros((1, 3)), 25.0 * P0_LG, [None], LG)
    state, _ = wide.step(state, np.full(1, LG_OMEGA), zs[None, 0], np.ones((1, 3), bool),
                         LG_BEACONS[None], LG)
    alive = np.isfinite(state["log_weights"][0])
    assert 0 < alive.sum() < 25
    assert np.all(np.exp(state["log_weights"][0][alive]) >= 1e-3)


def test_gsukf_with_one_component_is_the_ukf_bit_for_bit():
    sc = scenario_s2(60.0)
    runs = [8, 9, 10, 11, 12, 13]
    planner = make_planner("lsla", l=2, m=3)
    for ukf in (UKFParams(), UKFParams(alpha=0.5, kappa=1.0, redraw=False)):
        a = simulate(sc, planner, ukf, 0, runs)
        b = simulate(sc, planner, GaussianSumUKF(GSUKFParams(**ukf.to_dict(), grid=1)), 0, runs)
        for f in ("estimate", "covariance", "omega", "objective", "nis", "nis_dof", "failed_step"):
            assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f


@pytest.mark.parametrize("grid", [3, 5])
def test_gsukf_steps_a_one_gaussian_bank_alone_with_the_same_bits(grid):
    """The live components stepped alone (a run whose bank is one Gaussian as a bank of
    width 1, the others' live slots only, the compiled merge pre-filter and ok tests)
    against every slot of every bank on the numpy path, the oracle: the same bits in every
    logged array, through steps
    where every run is one Gaussian, where some are, and re-splits of a one-Gaussian bank
    (seed 3 run 54 of scenario 2 collapses onto one component at k = 1 and is re-split
    at every step for tens of steps)."""
    sc = scenario_s2(150.0)
    planner = make_planner("lsla", l=2, m=3)
    p = GSUKFParams(grid=grid)
    seen = {"all one": 0, "some one": 0, "one re-split": 0}
    for seed, runs in ((3, [53, 54, 55, 56]), (9, [93, 94]), (0, list(range(8)))):
        fast = GaussianSumUKF(p)
        bank = fast._step_bank

        def watched(state, *a, _bank=bank):
            new, out = _bank(state, *a)
            seen["one re-split"] += state["means"].shape[1] == 1 < new["means"].shape[1]
            return new, out
        fast._step_bank = watched
        step = fast.step

        def counted(state, *a, _step=step):
            one = np.isfinite(state["log_weights"]).sum(axis=-1) == 1
            seen["all one"] += one.all()
            seen["some one"] += one.any() and not one.all()
            return _step(state, *a)
        fast.step = counted
        a = simulate(sc, planner, fast, seed, runs)
        b = simulate(sc, planner, GaussianSumUKF(p, live_only=False, compiled=False), seed, runs)
        for f in ("estimate", "covariance", "omega", "objective", "nis", "nis_dof", "failed_step"):
            assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), (seed, f)
    assert min(seen.values()) > 0, seen


def test_merge_prefilter_keeps_every_run_the_merge_loop_would_merge():
    """gsukf_kernel.merge_candidates against the loop's own rule (np.linalg.solve under the
    heavier component's covariance, heading residual wrapped): every run with a pair below
    the threshold is kept, across the +-pi seam and near the threshold; runs whose closest
    pair is clearly beyond it are not; a live covariance that does not factor keeps its run."""
    from aoa_ipp.estimators import gsukf_kernel
    if not gsukf_kernel.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(5)
    N, C, thr = 4000, 9, 1.0
    A = rng.standard_normal((N, C, 3, 3)) * rng.uniform(0.01, 1.0, (N, C, 1, 3))
    covs = A @ np.swapaxes(A, -1, -2) + 1e-6 * np.eye(3)
    means = rng.standard_normal((N, C, 3)) * rng.uniform(0.05, 3.0, (N, 1, 1))
    means[: N // 4, :, 2] = wrap(np.pi + 0.1 * rng.standard_normal((N // 4, C)))  # the seam
    alive = rng.uniform(size=(N, C)) < 0.6
    exact = np.zeros(N, dtype=bool)
    closest = np.full(N, np.inf)
    for n in range(N):
        for a in np.flatnonzero(alive[n]):
            d = wrap_residuals(means[n] - means[n, a])
            d2 = (d * np.linalg.solve(covs[n, a], d.T).T).sum(axis=-1)
            d2 = np.where(alive[n] & (np.arange(C) != a), d2, np.inf)
            closest[n] = min(closest[n], d2.min())
        exact[n] = closest[n] < thr
    got = gsukf_kernel.merge_candidates(means, covs, alive, thr, True)
    assert exact.sum() > 500 and (~exact & (closest > 1.01 * thr)).sum() > 500
    assert np.all(got[exact])
    assert not np.any(got[closest > thr * (1 + 1e-3)])
    bad = covs.copy()
    bad[0, np.flatnonzero(alive[0])[0]] = -np.eye(3)
    assert gsukf_kernel.merge_candidates(means[:1], bad[:1], alive[:1], thr, True)[0]


@pytest.mark.parametrize("B", range(2, 8))
def test_compiled_mixture_innovation_is_the_numpy_arithmetic_bit_for_bit(B):
    """gsukf_kernel.mixture_innovation against the numpy path, gsukf.mixture_innovation
    (mixture innovation, its S, innovation_statistics, the components' log-likelihoods), on
    random banks with dead slots, beacons not heard and runs hearing none."""
    from aoa_ipp.estimators import gsukf_kernel
    if not gsukf_kernel.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(B)
    for C in (1, 2, 9, 25):
        for N in (1, 2, 200):
            active = rng.uniform(size=(N, C)) < 0.5
            active[:, 0] |= ~active.any(axis=1)
            w_pred = np.where(active, np.exp(rng.normal(size=(N, C))), 0.0)
            nu = rng.normal(size=(N, C, B)) * 0.01
            A = rng.normal(size=(N, C, B, B)) * 0.01
            S = A @ np.swapaxes(A, -1, -2) + 1e-4 * np.eye(B)
            heard = rng.uniform(size=(N, B)) < 0.8
            heard[0] = False
            nis_c, logdet_c = rng.chisquare(3, size=(N, C)), rng.normal(size=(N, C))
            want = mixture_innovation(w_pred, active, nu, S, nis_c, logdet_c, heard)
            got = gsukf_kernel.mixture_innovation(w_pred, active, nu, S, nis_c, logdet_c, heard)
            for want, have in zip(want, got):
                assert np.array_equal(want, have, equal_nan=True), (C, N)
            assert np.isnan(got[0][0])


@pytest.mark.parametrize("C", [1, 2, 3, 7, 8, 9, 16, 17, 25, 49, 121, 128])
def test_compiled_moment_match_is_numpys_bit_for_bit(C):
    """gsukf_kernel.moment_match against gsukf.moment_match on random banks with dead slots,
    headings across the +-pi seam and every size of numpy's pairwise sum (below 8 terms, one
    block, a remainder), for the angle and the plain heading."""
    from aoa_ipp.estimators import gsukf_kernel
    if not gsukf_kernel.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(C)
    for N in (1, 3, 50):
        means = rng.normal(size=(N, C, 3)) * [1.0, 1.0, 0.5]
        means[: N // 2 + 1, :, 2] = wrap(np.pi + 0.2 * rng.normal(size=(N // 2 + 1, C)))
        A = rng.normal(size=(N, C, 3, 3)) * 0.1
        covs = A @ np.swapaxes(A, -1, -2)
        weights = np.where(rng.uniform(size=(N, C)) < 0.6, rng.uniform(size=(N, C)), 0.0)
        weights[:, 0] = np.maximum(weights[:, 0], 0.1)
        covs[weights == 0] = np.nan  # a dead slot's values are never read
        ref = means[np.arange(N), np.argmax(weights, axis=-1)]
        for model in (MODEL, LG):
            want = moment_match(means, covs, weights, model, ref)
            got = gsukf_kernel.moment_match(means, covs, weights, ref, model.heading_is_angle)
            for a, b in zip(want, got):
                assert np.array_equal(a, b), (N, model.heading_is_angle)


def wrap_residuals(d):
    d = d.copy()
    d[..., 2] = wrap(d[..., 2])
    return d


def test_gsukf_converges_where_the_ukf_diverges():
    from analysis.metrics import errors, nees
    sc = scenario_s2(150.0)
    planner = make_planner("lsla", l=2, m=3)
    ukf = simulate(sc, planner, UKFParams(), 0, [11])
    gs = simulate(sc, planner, GaussianSumUKF(GSUKFParams()), 0, [11])
    q_ukf = nees(errors(ukf.truth, ukf.estimate), ukf.covariance)[0, -50:].mean()
    q_gs = nees(errors(gs.truth, gs.estimate), gs.covariance)[0, -50:].mean()
    assert q_ukf > 100 and q_gs < 10


def test_gsukf_resplit_removes_the_start_up_overconfidence_of_scenario_2_seed_9_run_94():
    """Run 94 of seed 9 starts 3.45 prior standard deviations off in position, beyond the
    3x3 split: without the re-split its first update collapses the bank onto the wrong
    place (NIS 668 on 3 dof at k = 1, NEES ~8000 at k = 10); with it the filter recovers."""
    from analysis.metrics import errors, nees
    sc = scenario_s2(150.0)
    planner = make_planner("lsla", l=3, m=3)
    runs = []
    for resplit in (0.0, GSUKFParams().resplit):
        tr = simulate(sc, planner, GaussianSumUKF(GSUKFParams(grid=3, resplit=resplit)), 9, [94])
        runs.append(nees(errors(tr.truth, tr.estimate), tr.covariance)[0])
        assert tr.nis[0, 1] > 600  # the same contradicted bank at k = 1 either way
    old, new = runs
    assert old[1:101].mean() > 1000 and old[10] > 7000
    assert new[1:101].mean() < 20 and new[50:].mean() < 6


def test_gsukf_default_5x5_split_recovers_the_run_the_3x3_split_loses():
    """Seed 3 run 54 of scenario 2 starts 1.95, 1.40 and 1.34 prior standard deviations off;
    the 3x3 split's first update collapses the bank onto one component 18 of its standard
    deviations off, and no re-split brings it back (docs/RESULTS.md). The 5x5 split, the
    default, has a component whose first update lands near the truth."""
    from analysis.metrics import errors, nees
    assert GSUKFParams().grid == 5
    sc = scenario_s2(150.0)
    planner = make_planner("lsla", l=2, m=3)
    last = {}
    for grid in (3, 5):
        tr = simulate(sc, planner, GaussianSumUKF(GSUKFParams(grid=grid)), 3, [54])
        last[grid] = nees(errors(tr.truth, tr.estimate), tr.covariance)[0, -50:].mean()
    assert last[3] > 1000 and last[5] < 6, last


def test_moment_match_across_the_heading_seam():
    rng = np.random.default_rng(2)
    heads = np.pi + rng.normal(0, 0.05, 6)  # straddles +-pi
    means = np.stack([rng.normal(0, 1, 6), rng.normal(0, 1, 6), wrap(heads)], axis=-1)
    covs = np.broadcast_to(np.diag([0.1, 0.2, 0.001]), (6, 3, 3))
    w = rng.uniform(0.1, 1.0, 6)
    m, P = moment_match(means, covs, w, MODEL, means[np.argmax(w)])
    unwrapped = np.stack([means[:, 0], means[:, 1], heads], axis=-1)
    wn = w / w.sum()
    m_ref = (wn[:, None] * unwrapped).sum(axis=0)
    d = unwrapped - m_ref
    P_ref = (wn[:, None, None] * (covs + d[:, :, None] * d[:, None, :])).sum(axis=0)
    assert np.allclose(m[:2], m_ref[:2]) and math.isclose(m[2], wrap(m_ref[2]), abs_tol=1e-12)
    assert np.allclose(P, P_ref, atol=1e-12)


def rotate(state_or_beacons, angle, heading=True):
    """Rotate positions (..., 2 or 3) about the origin by ``angle``; shift headings by it."""
    a = np.array(state_or_beacons, dtype=float)
    c, s = math.cos(angle), math.sin(angle)
    x, y = a[..., 0].copy(), a[..., 1].copy()
    a[..., 0], a[..., 1] = c * x - s * y, s * x + c * y
    if heading:
        a[..., 2] = wrap(a[..., 2] + angle)
    return a


@pytest.mark.parametrize("estimator", [UKFEstimator(), GaussianSumUKF(GSUKFParams())])
def test_rotating_the_world_by_pi_moves_the_heading_across_the_seam(estimator):
    # Bearings relative to the heading do not change when the world rotates by pi about
    # the origin (positions negated, heading + pi), and with D = diag(-1, -1, 1) the
    # Cholesky factor of D P D is D L D, so the sigma points (and the split of the prior)
    # map onto each other: the rotated filter's estimate is the rotated estimate. The
    # heading 0.001 becomes -pi + 0.001, its sigma points straddling the +-pi seam.
    rng = np.random.default_rng(4)
    model = ModelParams()
    beacons = rng.uniform(-4, 4, (3, 2))
    mean0 = np.array([[0.3, -0.2, 0.001]])
    P0 = np.array([[0.5, 0.1, 0.01], [0.1, 0.4, -0.02], [0.01, -0.02, 0.01]])
    x, zs = mean0[0], np.empty((1, 10, 3))
    for k in range(10):  # bearings of a vehicle turning slowly
        x = model.transition(x, -0.01)
        zs[0, k] = wrap(bearings(x, beacons) + rng.normal(0, 0.01, 3))
    heard = np.ones((1, 10, 3), bool)
    heard[0, 3:5, 1] = False
    D = np.diag([-1.0, -1.0, 1.0])
    flip = lambda m: np.concatenate([-m[..., :2], wrap(m[..., 2:] + np.pi)], axis=-1)  # noqa: E731
    a = run_estimator(estimator, mean0, P0, zs, heard, [None], model, beacons, -0.01)
    b = run_estimator(estimator, flip(mean0), D @ P0 @ D, zs, heard, [None], model, -beacons, -0.01)
    for oa, ob in zip(a, b):
        assert np.allclose(wrap(flip(oa.mean) - ob.mean), 0.0, atol=1e-10)
        assert np.allclose(D @ oa.cov[0] @ D, ob.cov[0], atol=1e-12, rtol=1e-9)
        assert (np.isnan(oa.nis) & np.isnan(ob.nis)).all() or np.allclose(oa.nis, ob.nis, rtol=1e-9)
    heads = np.array([o.mean[0, 2] for o in b])
    assert np.all(np.abs(heads) > 3.0)  # near the seam throughout


# --------------------------------------------------------------------- particle filter
def test_particle_filter_matches_the_kalman_filter_within_its_monte_carlo_error():
    # R independent replicates (each run its own stream) filter the same data; the update
    # at step 1 (all beacons heard, prior 10x wider than the likelihood) goes through the
    # progressive correction. The replicates' average must lie within 5 standard errors
    # (their spread / sqrt(R)) of the Kalman filter, for the mean and the covariance, at
    # every step. Their spread measures the filter's Monte Carlo efficiency: at the first
    # update the likelihood covers ~1/30 of the prior, and the spread is that of ~M/35
    # independent draws (later ~M/10); it must stay above M/50.
    R, M = 24, 2000
    rng = np.random.default_rng(11)
    zs, _ = lg_data(rng, np.zeros(3), P0_LG, len(HEARD_LG), HEARD_LG)
    heard = np.asarray(HEARD_LG)
    rngs = [np.random.default_rng([11, r]) for r in range(R)]
    outs = run_estimator(ParticleFilter(PFParams(particles=M)), np.zeros((R, 3)), P0_LG,
                         np.broadcast_to(zs, (R,) + zs.shape), np.broadcast_to(heard, (R,) + heard.shape),
                         rngs)
    ref = kf(np.zeros(3), P0_LG, zs, heard)
    for o, (m, P, nis, _) in zip(outs[1:], ref):
        se_m = o.mean.std(axis=0, ddof=1) / math.sqrt(R)
        assert np.all(np.abs(o.mean.mean(axis=0) - m) < 5 * se_m + 1e-12)
        se_P = o.cov.std(axis=0, ddof=1) / math.sqrt(R)
        assert np.all(np.abs(o.cov.mean(axis=0) - P) < 5 * se_P + 1e-12)
        assert np.all(o.mean.std(axis=0, ddof=1) < np.sqrt(np.diag(P) / (M / 50)))
    nis = np.stack([o.nis for o in outs[1:]])
    kf_nis = np.array([r[2] for r in ref])
    has = heard.any(axis=1)
    # The NIS uses the particles' predictive moments: their Monte Carlo error (zhat off by
    # ~sqrt(S / 60) with ~60 effective particles) moves it by up to ~0.05 absolute and
    # ~10 % relative (seen: 0.02 and 5 %).
    assert np.all(np.isnan(nis[~has]))
    assert np.allclose(nis[has].mean(axis=1), kf_nis[has], rtol=0.1, atol=0.05)


def test_particle_filter_is_deterministic_across_batch_splits():
    sc = scenario_s2(25.0)
    planner = make_planner("lsla", l=1, m=3)
    pf = ParticleFilter(PFParams(particles=200))
    whole = simulate(sc, planner, pf, 3, range(10))
    parts = [simulate(sc, planner, pf, 3, range(0, 5)), simulate(sc, planner, pf, 3, range(5, 10))]
    alone = simulate(sc, planner, pf, 3, [7])
    for f in ("estimate", "covariance", "nis", "omega"):
        joined = np.concatenate([getattr(p, f) for p in parts])
        assert np.array_equal(getattr(whole, f), joined, equal_nan=True), f
        assert np.array_equal(getattr(whole, f)[7], getattr(alone, f)[0], equal_nan=True), f


def test_particle_summary_across_the_heading_seam():
    rng = np.random.default_rng(8)
    heads = np.pi + rng.normal(0, 0.1, (2, 500))
    X = np.stack([rng.normal(0, 1, (2, 500)), rng.normal(0, 1, (2, 500)), wrap(heads)], axis=-1)
    w = rng.uniform(0, 1, (2, 500))
    w /= w.sum(axis=1, keepdims=True)
    m, P = weighted_summary(X, w, MODEL)
    U = np.concatenate([X[..., :2], heads[..., None]], axis=-1)
    for i in range(2):
        ref_m = (w[i, :, None] * U[i]).sum(axis=0)
        d = U[i] - ref_m
        ref_P = (w[i, :, None, None] * d[:, :, None] * d[:, None, :]).sum(axis=0)
        assert np.allclose(m[i, :2], ref_m[:2], atol=1e-12)
        # the resultant direction and the plain mean differ by O(var^2): 1e-4 here
        assert abs(wrap(m[i, 2] - ref_m[2])) < 1e-3
        assert np.allclose(P[i], ref_P, atol=1e-5)


def test_systematic_resampling_counts():
    # every particle j is copied floor(M w_j) or ceil(M w_j) times
    rng = np.random.default_rng(0)
    for _ in range(50):
        w = rng.dirichlet(np.ones(40) * 0.3)
        idx = systematic_indices(w, rng.random())
        counts = np.bincount(idx, minlength=40)
        assert counts.sum() == 40
        assert np.all(counts >= np.floor(40 * w) - 1e-9) and np.all(counts <= np.ceil(40 * w) + 1e-9)


def test_particle_filter_converges_where_the_ukf_diverges():
    from analysis.metrics import errors, nees
    sc = scenario_s2(120.0)
    tr = simulate(sc, make_planner("lsla", l=2, m=3), ParticleFilter(PFParams(particles=500)), 0, [11])
    q = nees(errors(tr.truth, tr.estimate), tr.covariance)[0]
    assert tr.failed_step[0] == -1 and q[-50:].mean() < 10 and np.nanmax(q) < 100


def test_compiled_particle_filter_equals_its_numpy_path(monkeypatch):
    # first update from the scenario-2 prior (tempered in many parts) and a later one
    import aoa_ipp.estimators.pf as pf_mod
    rng = np.random.default_rng(6)
    N, M = 4, 300
    beacons = rng.uniform(-5, 5, (N, 3, 2))
    truth = np.array([0.0, 0.0, -np.pi + 0.01])
    z = wrap(bearings(truth, beacons) + rng.normal(0, 0.02, (N, 3)))
    heard = np.array([[True, True, True], [True, False, True], [False, False, False], [True, True, False]])
    mean0 = truth + rng.normal(0, 0.5, (N, 3)) * [1, 1, 0.05]
    results = []
    for compiled in (True, False):
        monkeypatch.setattr(pf_mod, "USE_KERNEL", compiled)
        est = ParticleFilter(PFParams(particles=M))
        rngs = [np.random.default_rng([6, i]) for i in range(N)]
        state, _ = est.init_state(mean0, np.diag([2.25, 2.25, 0.0076]), rngs, MODEL)
        outs = []
        for _ in range(3):
            state, o = est.step(state, np.full(N, 0.05), z, heard, beacons, MODEL)
            outs.append(o)
        results.append((outs, state))
    (a, sa), (b, sb) = results
    for oa, ob in zip(a, b):
        assert np.allclose(oa.mean, ob.mean, rtol=0, atol=1e-10)
        assert np.allclose(oa.cov, ob.cov, rtol=1e-8, atol=1e-14)
        assert np.allclose(oa.nis, ob.nis, rtol=1e-9, equal_nan=True)
    assert np.allclose(sa["particles"], sb["particles"], atol=1e-10)


def test_regularisation_bandwidth_decides_whether_the_cloud_survives_the_far_approach():
    """Scenario 4, run 14 of seed 0, first 1000 s: the 900 s approach from 30 km, then a pass
    within 0.15 km of a beacon at ~930 s. With the default bandwidth h = 0.2 the resample-move
    steps of the long approach leave a cloud far narrower than the posterior, and at the pass
    its NEES exceeds the divergence threshold 100 by orders of magnitude (measured: 7.7e5 at
    step 930); with h = 0.5 every step's NEES stays below 100 (measured: at most 22).
    docs/RESULTS.md, "Beyond the paper: estimators that stay consistent" (the particle filter's shortfall)."""
    from analysis.metrics import DIVERGENCE_NEES, errors, nees
    from pipeline.build import build_estimator, build_planner, build_scenario
    from pipeline.precheck import precheck

    worst = {}
    for bandwidth in (0.5, 0.2):
        (cfg,) = precheck(["scenario=s4", "scenario.duration=1000", "estimator=pf",
                           f"estimator.bandwidth={bandwidth}"])
        tr = simulate(build_scenario(cfg), build_planner(cfg), build_estimator(cfg), 0, [14])
        assert tr.failed_step[0] == -1
        worst[bandwidth] = np.nanmax(nees(errors(tr.truth, tr.estimate), tr.covariance)[0])
    assert worst[0.5] < DIVERGENCE_NEES < worst[0.2]
