"""Known-answer tests of analysis.metrics (closed forms, brute-force loops, Monte Carlo oracles)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from analysis import metrics as M


def _spd(rng, shape):
    a = rng.normal(size=shape + (3, 3))
    return a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(3)


def test_heading_error_wraps_at_seam():
    truth = np.array([[1.0, 2.0, np.pi - 1e-3]])
    est = np.array([[0.5, 2.5, -np.pi + 1e-3]])
    e = M.errors(truth, est)
    np.testing.assert_allclose(e, [[0.5, -0.5, -2e-3]], atol=1e-12)


def test_actual_objective_equals_np_cov_and_true_det():
    rng = np.random.default_rng(1)
    Sigma = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 0.5]])
    N, K1 = 2000, 5
    e = rng.multivariate_normal(np.zeros(3), Sigma, size=(N, K1)) + [3.0, -1.0, 0.2]
    A = M.actual_objective(e)
    brute = np.array([np.linalg.det(np.cov(e[:, k].T)) for k in range(K1)])
    np.testing.assert_allclose(A, brute, rtol=1e-12)
    # det of a Wishart sample covariance: E = det(S) (N-2)(N-3)/(N-1)^2, rel. sd ~ sqrt(6/N)
    rel = A / np.linalg.det(Sigma) - 1
    assert np.all(np.abs(rel) < 4 * np.sqrt(6 / N))


def test_theoretical_objective_is_mean_det():
    rng = np.random.default_rng(2)
    P = _spd(rng, (7, 4))
    brute = np.array([np.mean([np.linalg.det(P[n, k]) for n in range(7)]) for k in range(4)])
    np.testing.assert_allclose(M.theoretical_objective(P), brute, rtol=1e-12)


def _decay_curve(t, L0=-2.0, Lf=-11.0, tau=50.0, t_plateau=300.0):
    """log10 decays exponentially to exactly Lf after t_plateau (so the window mean is Lf)."""
    L = Lf + (L0 - Lf) * np.exp(-t / tau)
    L[t >= t_plateau] = Lf
    return L


def test_settling_time_of_exponential_decay():
    t = np.arange(501.0)
    L = _decay_curve(t)
    # |L - Lf| = 9 exp(-t/50) <= 0.05 * 9  <=>  t >= 50 ln 20 = 149.79 -> first grid point 150
    expected = np.ceil(50 * np.log(20.0))
    assert M.settling_time(10.0**L, t, 200.0, 0.05) == expected
    # a wider band settles earlier: t >= 50 ln 10 = 115.13
    assert M.settling_time(10.0**L, t, 200.0, 0.10) == np.ceil(50 * np.log(10.0))
    # increasing curves are handled by the absolute value
    assert M.settling_time(10.0**(-13 - L), t, 200.0, 0.05) == expected


def test_settling_time_reexit_and_never_settles():
    t = np.arange(501.0)
    L = _decay_curve(t)
    L[250:261] = -11.0 + 0.2 * 9  # leaves the band during 250..260, back in at 261
    assert M.settling_time(10.0**L, t, 200.0, 0.05) == 261.0
    L2 = _decay_curve(t)
    L2[-1] = -11.0 + 0.5  # outside the band at the very end: never settles
    assert np.isnan(M.settling_time(10.0**L2, t, 200.0, 0.05))
    L3 = _decay_curve(t)
    A3 = 10.0**L3
    A3[10] = 0.0  # log undefined
    assert np.isnan(M.settling_time(A3, t, 200.0, 0.05))


def _oscillating_plateau(t):
    """The decay curve of :func:`_decay_curve` whose plateau (t >= 301) oscillates across the
    band's edge: +0.6, then -0.6 decades for 10 steps each, then 20 steps on L_f, period 40.
    The final window (301..500) holds 5 whole periods, so its mean is L_f = -11; the band
    (5 %) is 0.05 * 9 = 0.45 decades, so every excursion leaves it."""
    L = _decay_curve(t)
    phase = (t - 301) % 40
    plateau = t >= 301
    L[plateau & (phase < 10)] += 0.6
    L[plateau & (phase >= 10) & (phase < 20)] -= 0.6
    return L


def test_settling_definitions_on_an_oscillating_plateau():
    t = np.arange(501.0)
    A = 10.0 ** _oscillating_plateau(t)
    # first entry: 9 exp(-t/50) <= 0.45 <=> t >= 50 ln 20 = 149.79 -> 150
    assert M.settling_time(A, t, 200.0, 0.05, "first-entry") == np.ceil(50 * np.log(20.0))
    # last exit: the last excursion is 461..480, in the band from 481 on
    assert M.settling_time(A, t, 200.0, 0.05, "last-exit") == 481.0
    assert M.settling_time(A, t, 200.0, 0.05) == 481.0  # the default is last exit
    # a band wider than the excursions (0.6 < 0.07 * 9 = 0.63): both definitions agree
    wide = np.ceil(50 * np.log(9 / 0.63))
    assert M.settling_time(A, t, 200.0, 0.07, "last-exit") == wide
    assert M.settling_time(A, t, 200.0, 0.07, "first-entry") == wide
    # outside at the very end: never settles by last exit, still entered at 150 s
    A2 = A.copy()
    A2[-1] = 10.0 ** (-11 + 0.5)
    assert np.isnan(M.settling_time(A2, t, 200.0, 0.05, "last-exit"))
    assert M.settling_time(A2, t, 200.0, 0.05, "first-entry") == 150.0
    # never in the band: 9 decades above L_f up to 300, then +-1 decade around it
    L3 = np.full(t.shape, -2.0)
    L3[t >= 301] = -11.0 + np.where((t[t >= 301] - 301) % 2 == 0, 1.0, -1.0)
    assert np.isnan(M.settling_time(10.0**L3, t, 200.0, 0.05, "first-entry"))
    with pytest.raises(ValueError, match="first-entry"):
        M.settling_time(A, t, 200.0, 0.05, "first-exit")


def test_settling_definitions_vectorized_and_ordered():
    """Row by row equals the batched call, and first entry never comes after last exit."""
    t = np.arange(501.0)
    rows = np.stack([10.0**_decay_curve(t, tau=20.0), 10.0 ** _oscillating_plateau(t)])
    for definition in M.SETTLING_DEFINITIONS:
        vec = M.settling_time(rows, t, 200.0, 0.05, definition)
        np.testing.assert_array_equal(
            vec, [M.settling_time(r, t, 200.0, 0.05, definition) for r in rows])
    first = M.settling_time(rows, t, 200.0, 0.05, "first-entry")
    last = M.settling_time(rows, t, 200.0, 0.05, "last-exit")
    assert np.all(first <= last) and first[0] == last[0] and first[1] < last[1]


def test_jackknife_interval_with_first_entry():
    """The jackknife works for the first-entry definition: a finite interval around the
    estimate, which lies at or before the last-exit estimate."""
    rng = np.random.default_rng(2)
    t, e = _decaying_errors(rng)
    A = M.actual_objective(e)
    est = M.settling_time(A, t, 100.0, 0.05, "first-entry")
    lo, hi, d, unsettled = M.jackknife_settling_interval(e, t, 100.0, 0.05, n_subsets=100,
                                                         seed=3, definition="first-entry")
    assert np.isfinite([lo, hi]).all() and lo <= est <= hi and lo < hi and unsettled == 0.0
    assert est <= M.settling_time(A, t, 100.0, 0.05, "last-exit")
    br = M.bootstrap(e, t, 100.0, 0.05, n_boot=50, seed=3, definition="first-entry")
    assert br.settling_time_ci == M.jackknife_settling_interval(
        e, t, 100.0, 0.05, seed=3, definition="first-entry")[:2]
    cm = M.summarize(t, np.zeros_like(e), -e, np.broadcast_to(np.eye(3), e.shape + (3,)),
                     window_s=100.0, n_boot=50, settling="first-entry")
    assert cm.scalars["settling_time_s"] == est


def test_settling_time_vectorized_matches_rows():
    t = np.arange(501.0)
    rows = np.stack([10.0**_decay_curve(t, tau=tau) for tau in (20.0, 50.0, 80.0)])
    vec = M.settling_time(rows, t, 200.0, 0.05)
    np.testing.assert_array_equal(vec, [M.settling_time(r, t, 200.0, 0.05) for r in rows])
    np.testing.assert_array_equal(vec, np.ceil(np.array([20.0, 50.0, 80.0]) * np.log(20.0)))


def test_final_window_and_mean():
    t = np.arange(501.0)
    mask = M.final_window(t, 200.0)
    assert mask.sum() == 200 and mask[301] and not mask[300]
    assert M.window_mean(t, t, 200.0) == pytest.approx(np.mean(np.arange(301, 501)))


def test_bootstrap_replicates_equal_direct_resampling():
    rng = np.random.default_rng(3)
    e = rng.normal(size=(30, 6, 3))
    reps = M.bootstrap_objective(e, n_boot=20, seed=11, chunk=7)
    # reproduce the resample indices independently: same generator calls, chunk by chunk
    g = np.random.default_rng(11)
    direct = []
    for b in (7, 7, 6):
        for idx in g.integers(0, 30, size=(b, 30)):
            direct.append(M.actual_objective(e[idx]))
    np.testing.assert_allclose(reps, np.array(direct), rtol=1e-9)
    # repeatable
    np.testing.assert_array_equal(reps, M.bootstrap_objective(e, n_boot=20, seed=11, chunk=7))


def test_bootstrap_interval_coverage():
    """The average objective's interval (log-basic about the plug-in value) covers the true
    det about 95 % of the time at N = 100 runs (see objective_interval)."""
    rng = np.random.default_rng(4)
    N, K1, reps = 100, 8, 200
    Sigma = np.diag([1.0, 0.5, 0.2])
    t = np.arange(K1, dtype=float)
    truth_value = np.linalg.det(Sigma)
    chol = np.linalg.cholesky(Sigma)
    hits = 0
    for r in range(reps):
        e = rng.normal(size=(N, K1, 3)) @ chol.T
        br = M.bootstrap(e, t, window_s=2.0, n_boot=400, seed=r)
        lo, hi = br.avg_objective_ci
        hits += lo <= truth_value <= hi
    coverage = hits / reps
    assert 0.89 <= coverage <= 0.99, coverage


def test_interval_coverage_study_small():
    """The fast version of ``python -m analysis.interval_coverage``: Gaussian errors with a
    known covariance, correlated from step to step, at 10 and 30 runs. The interval
    aoa-analyze reports contains its estimate every time and covers the true det near 95 %;
    the log-basic interval centred at the estimate (the method before) misses its own
    estimate in some cells at 10 runs and covers less."""
    from analysis import interval_coverage as C

    rows = C.study(runs=(10, 30), reps=60, window=20, models=C.MODELS[1:2], n_boot=300)
    by = {(r["runs"], r["method"]): r for r in rows}
    chosen = next(iter(C.METHODS))
    for n in (10, 30):
        r = by[n, chosen]
        assert r["contains_estimate"] == 1.0 and 0.85 <= r["coverage"] <= 1.0, r
    before = by[10, "log-basic about the estimate (before)"]
    assert before["contains_estimate"] < 0.95 and before["coverage"] < by[10, chosen]["coverage"]
    assert C.format_table(rows).count("\n") == len(rows) + 2


def test_study_goes_through_the_metric_code():
    """The study's intervals are those of the cell metric (avg_objective_interval, which
    bootstrap() and so aoa-analyze call) on the same errors."""
    from analysis import interval_coverage as C

    rng = np.random.default_rng(7)
    e = C.MODELS[1].draw(np.random.default_rng(7), 12, 15)
    t = np.arange(15.0)
    r = C.replicate(C.MODELS[1], 12, 15, rng, n_boot=200)
    ci = M.avg_objective_interval(e, t, 14.5, n_boot=200)
    assert r["intervals"][next(iter(C.METHODS))] == ci
    br = M.bootstrap(e, t, 14.5, n_boot=200)
    assert br.avg_objective_ci == ci


def test_objective_interval_is_log_basic_about_the_plug_in_value():
    """Closed form: ((N-1)/N)^3 times the interval centred at the estimate, extended to the
    estimate when it lies outside; the estimate is always inside."""
    rng = np.random.default_rng(9)
    for n, shift in ((10, 0.0), (10, -1.5), (30, -0.3), (100, 0.2), (100, -3.0)):
        reps = np.exp(rng.normal(shift, 0.2, size=500))
        est = 1.0
        qlo, qhi = np.percentile(np.log(reps), [2.5, 97.5])
        c3 = ((n - 1) / n) ** 3
        lo, hi = M.objective_interval(reps, est, n)
        assert lo == pytest.approx(min(est, c3 * np.exp(-qhi)), rel=1e-12)
        assert hi == pytest.approx(max(est, c3 * np.exp(-qlo)), rel=1e-12)
        assert lo <= est <= hi
        old = M.log_basic_interval(reps, est)
        assert old == pytest.approx((np.exp(-qhi), np.exp(-qlo)), rel=1e-12)
    # replicates far below the estimate (a resample's det is biased low): the interval
    # centred at the estimate lies above it, the plug-in-centred one does not
    reps = np.exp(rng.normal(np.log(0.5), 0.05, size=1000))
    assert M.log_basic_interval(reps, 1.0)[0] > 1.0
    assert M.objective_interval(reps, 1.0, 10)[0] <= 1.0
    assert np.isnan(M.objective_interval(reps, float("nan"), 10)).all()


def test_the_minimum_runs_is_the_schemas():
    from pipeline.schema import MIN_RUNS, ConfigError, resolve

    base = {"scenario": {"duration": 20.0, "window_s": 10.0}, "planner": {"name": "straight"},
            "estimator": {}, "seed": 0, "out": "x", "runner": {}}
    assert M.MIN_RUNS_FOR_A == MIN_RUNS == 4
    assert resolve({**base, "runs": MIN_RUNS})["runs"] == MIN_RUNS
    with pytest.raises(ConfigError, match=rf"^runs: must be >= {MIN_RUNS} \(got {MIN_RUNS - 1}\)$"):
        resolve({**base, "runs": MIN_RUNS - 1})
    rng = np.random.default_rng(1)
    e = rng.normal(size=(MIN_RUNS - 1, 5, 3))
    t = np.arange(5.0)
    cm = M.summarize(t, np.zeros_like(e), -e, np.broadcast_to(np.eye(3), e.shape + (3,)),
                     window_s=2.0, n_boot=0)
    assert cm.missing["avg_objective"] == (f"needs >= {MIN_RUNS} complete runs for a 3x3 "
                                           f"sample covariance, have {MIN_RUNS - 1}")


def test_nees_matches_loop_and_consistent_filter_in_band():
    rng = np.random.default_rng(5)
    N, K1 = 100, 60
    P = _spd(rng, (N, K1))
    e = np.einsum("nkij,nkj->nki", np.linalg.cholesky(P), rng.normal(size=(N, K1, 3)))
    q = M.nees(e, P)
    n, k = 3, 7
    assert q[n, k] == pytest.approx(e[n, k] @ np.linalg.inv(P[n, k]) @ e[n, k], rel=1e-10)
    mean = q.mean(axis=0)
    assert mean.mean() == pytest.approx(3.0, abs=0.15)
    lo, hi = M.nees_band(N)
    assert np.mean((mean >= lo) & (mean <= hi)) >= 0.85
    # an overconfident filter (P four times too small) is far outside
    assert np.all(M.nees(e, P / 4).mean(axis=0) > hi)


def test_nees_band_against_monte_carlo():
    lo, hi = M.nees_band(1)
    np.testing.assert_allclose([lo, hi], stats.chi2.ppf([0.025, 0.975], 3))
    rng = np.random.default_rng(6)
    means = rng.chisquare(3, size=(200000, 10)).mean(axis=1)
    lo, hi = M.nees_band(10)
    assert np.mean(means < lo) == pytest.approx(0.025, abs=0.002)
    assert np.mean(means > hi) == pytest.approx(0.025, abs=0.002)


def test_nees_singular_covariance_is_nan_not_crash():
    e = np.ones((2, 3))
    P = np.stack([np.eye(3), np.zeros((3, 3))])
    q = M.nees(e, P)
    assert q[0] == pytest.approx(3.0) and np.isnan(q[1])


def test_decision_time_ms():
    d = np.arange(1, 101, dtype=float).reshape(4, 25) * 1e-3  # 1..100 ms
    d[0, 0] = np.nan
    med, p95 = M.decision_time_ms(d)
    vals = np.arange(2, 101, dtype=float)
    assert med == pytest.approx(np.percentile(vals, 50))
    assert p95 == pytest.approx(np.percentile(vals, 95))


def _synthetic_cell(rng, N=40, K1=101):
    t = np.arange(K1, dtype=float)
    scale = 1e-3 + np.exp(-t / 10.0)  # decaying error std
    P = np.einsum("k,ij->kij", scale**2, np.eye(3))[None].repeat(N, 0)
    e = rng.normal(size=(N, K1, 3)) * scale[None, :, None]
    truth = np.zeros((N, K1, 3))
    truth[..., 2] = np.pi - 1e-4  # errors straddle the heading seam
    est = truth - e
    est[..., 2] = M.wrap(est[..., 2])
    return t, truth, est, P, e


def test_summarize_values_and_missing_reasons():
    rng = np.random.default_rng(7)
    t, truth, est, P, e = _synthetic_cell(rng)
    cm = M.summarize(t, truth, est, P, decision_time_s=np.full((40, 101), 2e-3),
                     window_s=40.0, n_boot=200, seed=1)
    s = cm.scalars
    A = M.actual_objective(e)
    np.testing.assert_allclose(cm.series["A"], A, rtol=1e-9)
    assert s["avg_objective"] == pytest.approx(A[61:].mean(), rel=1e-9)
    lo, hi = s["avg_objective_ci"]
    assert lo < s["avg_objective"] < hi
    assert s["avg_objective_theoretical"] == pytest.approx(1e-18, rel=1e-6)
    assert s["decision_time_ms_median"] == pytest.approx(2.0)
    assert s["avg_pcrlb"] is None and "avg_pcrlb" in cm.missing
    assert 2.0 < s["nees_mean"] < 4.0
    # too few runs and a window as long as the run: None with reasons, never NaN
    cm2 = M.summarize(t, truth[:3], est[:3], P[:3], window_s=500.0, n_boot=10)
    for key in ("avg_objective", "settling_time_s", "avg_objective_ci", "avg_objective_theoretical"):
        assert cm2.scalars[key] is None and cm2.missing[key]
    assert "4 complete runs" in cm2.missing["avg_objective"]
    for v in cm2.scalars.values():
        assert not (isinstance(v, float) and not np.isfinite(v))


def _decaying_errors(rng, n_runs=100, K=300, rho=0.9):
    """Errors e_k ~ N(0, diag(s(t))) with AR(1) correlation in time and a known decay."""
    t = np.arange(K + 1, dtype=float)
    # per-axis variance decays ~2.8 decades, det ~8.5 decades, as in scenario 1
    s = 1e-3 * (np.exp(-t / 25.0) * 700.0 + 1.0)
    z = np.empty((n_runs, K + 1, 3))
    z[:, 0] = rng.standard_normal((n_runs, 3))
    for k in range(1, K + 1):
        z[:, k] = rho * z[:, k - 1] + np.sqrt(1 - rho**2) * rng.standard_normal((n_runs, 3))
    return t, z * np.sqrt(s)[None, :, None]


def test_jackknife_settling_interval_matches_the_estimators_spread():
    """The delete-d jackknife half-width must match the sampling spread of the settling
    time across independent experiments (its whole point), and cover the mean estimate."""
    rng = np.random.default_rng(5)
    estimates, halves, covered = [], [], 0
    for _ in range(24):
        t, e = _decaying_errors(rng)
        est = M.settling_time(M.actual_objective(e), t, 100.0, 0.05)
        lo, hi, d, unsettled = M.jackknife_settling_interval(e, t, 100.0, 0.05, n_subsets=200, seed=1)
        assert d == 10 and unsettled <= 0.5
        assert lo <= est <= hi
        estimates.append(est)
        halves.append((hi - lo) / 2)
    estimates = np.array(estimates)
    sd_true = estimates.std(ddof=1)
    sd_jack = np.median(halves) / 1.96
    assert sd_true > 0
    assert 0.4 < sd_jack / sd_true < 2.5, (sd_jack, sd_true)
    centre = estimates.mean()
    covered = np.mean([abs(x - centre) <= h for x, h in zip(estimates, halves)])
    assert covered >= 0.8


def test_jackknife_interval_is_repeatable_and_needs_enough_runs():
    rng = np.random.default_rng(2)
    t, e = _decaying_errors(rng)
    a = M.jackknife_settling_interval(e, t, 100.0, 0.05, n_subsets=100, seed=3)
    b = M.jackknife_settling_interval(e, t, 100.0, 0.05, n_subsets=100, seed=3)
    assert np.all(np.isfinite(a)) and a == b
    lo, hi, d, _ = M.jackknife_settling_interval(e[:7], t, 100.0, 0.05, n_subsets=50)
    assert np.isnan(lo) and np.isnan(hi) and d == 3  # subsets of 4 runs: too few


def test_a_divergent_run_is_named_and_reported_without():
    """One run whose errors are ~30 sigma of its covariance dominates A_k and the mean NEES;
    summarize names it and gives both numbers."""
    rng = np.random.default_rng(9)
    n, K = 40, 60
    t = np.arange(K + 1, dtype=float)
    P = np.broadcast_to(np.diag([1e-4, 1e-4, 1e-6]), (n, K + 1, 3, 3)).copy()
    e = rng.standard_normal((n, K + 1, 3)) * np.sqrt(np.diag(P[0, 0]))
    e[7, 10:] *= 30.0
    truth = np.zeros_like(e)
    est = truth - e
    cm = M.summarize(t, truth, est, P, window_s=20.0, n_boot=0)
    assert cm.scalars["divergent_runs"] == [7]
    keep = np.arange(n) != 7
    expect = M.window_mean(M.actual_objective(e[keep]), t, 20.0)
    assert cm.scalars["avg_objective_without_divergent"] == pytest.approx(expect, rel=1e-12)
    assert cm.scalars["avg_objective"] > 10 * expect
    assert cm.scalars["nees_mean_without_divergent"] == pytest.approx(3.0, abs=0.5)
    clean = M.summarize(t, truth[keep], est[keep], P[keep],
                        window_s=20.0, n_boot=0)
    assert clean.scalars["divergent_runs"] == []
    assert clean.scalars["avg_objective_without_divergent"] is None


def _cell_with_nis(nis, dof, n=6, k1=101):
    rng = np.random.default_rng(3)
    t = np.arange(k1, dtype=float)
    truth = rng.normal(size=(n, k1, 3))
    estimate = truth + 0.1 * rng.normal(size=(n, k1, 3))
    cov = np.broadcast_to(0.01 * np.eye(3), (n, k1, 3, 3)).copy()
    return M.CellData(t, truth, estimate, cov, window_s=20.0,
                      arrays={"nis": nis, "nis_dof": dof})


def test_nis_metrics_of_a_consistent_filter_against_chi_square():
    """NIS drawn from its chi-square law with 1-3 dof: the per-dof mean lies in its band, and
    the share above the 99 % point is 0.01 within its binomial error."""
    rng = np.random.default_rng(7)
    dof = rng.integers(1, 4, size=(6, 101))
    dof[:, 0] = 0                                      # k = 0: no measurement
    nis = np.where(dof > 0, stats.chi2.rvs(np.maximum(dof, 1), random_state=rng), np.nan)
    c = _cell_with_nis(nis, dof)
    per_dof = M.METRICS["nis_per_dof"].compute(c)
    lo, hi = M.METRICS["nis_band"].compute(c)
    assert lo < per_dof < hi and lo < 1 < hi
    assert per_dof == pytest.approx(np.nansum(nis) / dof.sum())
    n = int((dof > 0).sum())
    assert abs(M.METRICS["nis_outside_99_fraction"].compute(c) - 0.01) < 4 * np.sqrt(0.01 * 0.99 / n)
    measured = dof > 0  # and exactly scipy's 99 % point of every measured step's own dof
    assert M.METRICS["nis_outside_99_fraction"].compute(c) == np.mean(
        nis[measured] > stats.chi2.ppf(0.99, dof[measured]))
    # an overconfident filter (innovations twice as large as it thinks) leaves the band
    assert M.METRICS["nis_per_dof"].compute(_cell_with_nis(4 * nis, dof)) > hi


def test_nis_metrics_missing_for_logs_without_the_field_and_rmse_closed_form():
    c = M.CellData(np.arange(11.0), np.zeros((4, 11, 3)), np.full((4, 11, 3), 0.3),
                   np.broadcast_to(np.eye(3), (4, 11, 3, 3)).copy(), window_s=5.0)
    with pytest.raises(M.Missing, match="no nis field"):
        M.METRICS["nis_per_dof"].compute(c)
    # errors of -0.3 in x, y and heading: position RMSE sqrt(0.18), heading RMSE 0.3
    assert M.METRICS["position_rmse_km"].compute(c) == pytest.approx(np.sqrt(0.18))
    assert M.METRICS["heading_rmse_rad"].compute(c) == pytest.approx(0.3)
    assert M.METRICS["nees_mean_final_window"].compute(c) == pytest.approx(0.27)


# ------------------------------------------------------------ quantiles without scipy.stats

QS = [0.0, 5e-324, 1e-300, 1e-10, 0.005, 0.025, 0.5, 0.975, 0.99, 1 - 1e-16, 1.0,
      -0.1, 1.1, np.nan, np.inf]


@pytest.mark.parametrize("df", [1, 2, 3, 3.5, 7.0, 300, 1503, 301_503, 3e7, 0, -1, 0.5,
                                np.nan, np.inf])
def test_chi2_ppf_is_scipy_stats_value_for_value(df):
    """metrics.chi2_ppf (scipy.special, no scipy.stats import) against scipy.stats.chi2.ppf,
    bit for bit, over tail, central and edge quantiles and degrees of freedom, as scalars,
    arrays and broadcast arrays."""
    want = stats.chi2.ppf(QS, df)
    got = M.chi2_ppf(QS, df)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()
    for q in QS:
        g, w = M.chi2_ppf(q, df), stats.chi2.ppf(q, df)
        assert np.ndim(g) == np.ndim(w) == 0
        assert np.float64(g).tobytes() == np.float64(w).tobytes(), q
    dfs = np.array([1.0, 3.0, df, 17.0])
    grid = np.array(QS)[:, None]
    assert M.chi2_ppf(grid, dfs).tobytes() == stats.chi2.ppf(grid, dfs).tobytes()


def test_chi2_ppf_at_the_callers_arguments():
    """The bands of metrics.json: nees_band over many run counts and the NIS sums."""
    for n in (1, 2, 3, 4, 10, 50, 99, 100, 101, 1000, 10_000):
        a = 0.05
        want = stats.chi2.ppf([a / 2, 1 - a / 2], 3 * n) / n
        assert (M.chi2_ppf([a / 2, 1 - a / 2], 3 * n) / n).tobytes() == want.tobytes()
    rng = np.random.default_rng(5)
    dof = rng.integers(1, 4, size=5000).astype(float)
    assert M.chi2_ppf(0.99, dof).tobytes() == stats.chi2.ppf(0.99, dof).tobytes()
    total = dof.sum()
    for q in (0.025, 0.975):
        assert float(M.chi2_ppf(q, total) / total) == float(stats.chi2.ppf(q, total) / total)


def test_norm_ppf_is_scipy_stats_value_for_value():
    want = stats.norm.ppf(QS)
    assert M.norm_ppf(QS).tobytes() == want.tobytes()
    for q in QS + [0.5 + 0.95 / 2, 0.5 + 0.9 / 2, 0.5 + 0.99 / 2]:
        assert np.float64(M.norm_ppf(q)).tobytes() == np.float64(stats.norm.ppf(q)).tobytes()


def test_analysis_does_not_import_scipy_stats():
    """What the quantiles are for: analysing a cell imports no scipy.stats (a second of CPU
    per process). Checked in a fresh interpreter."""
    import subprocess
    import sys

    code = ("import sys, analysis.cli, analysis.load, analysis.metrics; "
            "print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def test_bootstrap_replicates_of_some_steps_are_those_of_all_steps():
    """bootstrap_objective(..., steps=mask) is the full replicates' mask columns, bit for
    bit, and bootstrap()'s interval is the one of the full replicates' window means."""
    rng = np.random.default_rng(6)
    e = rng.normal(size=(40, 30, 3)) * [0.1, 0.2, 0.01]
    t = np.arange(30.0)
    full = M.bootstrap_objective(e, n_boot=300, seed=3, chunk=70)
    for mask in (M.final_window(t, 12.0), t % 3 == 0, np.zeros(30, bool), np.ones(30, bool)):
        part = M.bootstrap_objective(e, n_boot=300, seed=3, chunk=70, steps=mask)
        assert part.shape == (300, mask.sum())
        assert part.tobytes() == np.ascontiguousarray(full[:, mask]).tobytes()
    res = M.bootstrap(e, t, 12.0, n_boot=300, seed=3)
    est = M.window_mean(M.actual_objective(e), t, 12.0)
    want = M.objective_interval(M.window_mean(M.bootstrap_objective(e, n_boot=300, seed=3),
                                              t, 12.0), est, 40)
    assert res.avg_objective_ci == want
