"""The paper's Monte Carlo metrics (Sec. 5) and ours, on stacked arrays of one cell.

Pure numpy, batch-first. Shapes use N runs, K + 1 time steps (k = 0 is the initial state):

- truth, estimate ``(N, K+1, 3)``; covariance ``(N, K+1, 3, 3)``; t ``(K+1,)`` seconds.

Paper metrics (docs/MODEL.md §Metrics):

- errors ``e_k = x_k - xhat_k|k`` with the heading error wrapped  -> :func:`errors`;
- actual objective ``A_k = det(cov_runs(e_k))`` (ddof = 1)         -> :func:`actual_objective`;
- theoretical objective ``Jbar_k = mean_runs det(P_k|k)``         -> :func:`theoretical_objective`;
- average objective over the final window                        -> :func:`window_mean`;
- settling time of ``log10 A_k`` (and of ``Jbar_k``)              -> :func:`settling_time`;
- decision time median / p95 in ms                               -> :func:`decision_time_ms`.

Beyond the paper: PCRLB ``mean_runs det(J_k^-1)`` (:func:`pcrlb_det`), NEES with its
chi-square band (:func:`nees`, :func:`nees_band`), bootstrap intervals over runs
(:func:`bootstrap`). :func:`summarize` computes all of them for one cell and says, for
each metric that cannot be computed, why (a missing metric is ``None`` plus a reason,
never NaN in a table).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from aoa_ipp.angles import wrap

#: Default settling band: 5 % of the log10 excursion (docs/MODEL.md §Metrics / Settling time).
DEFAULT_BAND = 0.05
#: Default number of bootstrap resamples and its seed (results are repeatable).
DEFAULT_BOOTSTRAP = 1000
DEFAULT_SEED = 0
#: Minimum number of runs for a non-singular 3x3 sample covariance of the errors.
MIN_RUNS_FOR_A = 4


# --------------------------------------------------------------------------- errors
def errors(truth, estimate):
    """Estimation errors ``e = x - xhat`` (..., 3) with the heading component wrapped to [-pi, pi)."""
    truth = np.asarray(truth, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    e = truth - estimate
    e[..., 2] = wrap(truth[..., 2] - estimate[..., 2])
    return e


def det3x3(M):
    """Determinant of (..., 3, 3) matrices (numpy's LU det; exact ties with ``np.linalg.det``)."""
    return np.linalg.det(np.asarray(M, dtype=float))


def sample_covariance(e):
    """Sample covariance across runs (axis 0, ddof = 1): (N, K+1, 3) -> (K+1, 3, 3).

    Same arithmetic as ``np.cov(e[:, k].T)`` for each k: centre, then ``X^T X / (N - 1)``.
    """
    e = np.asarray(e, dtype=float)
    n = e.shape[0]
    if n < 2:
        raise ValueError(f"sample covariance needs at least 2 runs, got {n}")
    d = e - e.mean(axis=0, keepdims=True)
    return np.einsum("nki,nkj->kij", d, d) / (n - 1)


def actual_objective(e):
    """Paper Sec. 5 actual objective ``A_k = det(cov(e_k))``, (N, K+1, 3) -> (K+1,).

    With fewer than 4 runs the 3x3 sample covariance is singular and ``A_k`` is 0 or
    rounding noise; :func:`summarize` refuses to report it then.
    """
    return det3x3(sample_covariance(e))


def theoretical_objective(covariance):
    """Paper Sec. 5 theoretical objective ``Jbar_k = mean_runs det(P_k|k)``: (N, K+1, 3, 3) -> (K+1,)."""
    return det3x3(covariance).mean(axis=0)


# --------------------------------------------------------------------------- PCRLB
def model_params_from(model: dict | None, scenario: dict | None):
    """``aoa_ipp.model.ModelParams`` from a run's ``model`` metadata, falling back to the
    scenario config for fields it lacks (both dicts may be partial or None)."""
    from dataclasses import fields

    from aoa_ipp.model import ModelParams

    names = [f.name for f in fields(ModelParams)]
    kwargs = {}
    for source in (scenario or {}, model or {}):  # model metadata wins
        for name in names:
            if source.get(name) is not None:
                kwargs[name] = source[name]
    if "q" in kwargs:
        kwargs["q"] = tuple(float(v) for v in kwargs["q"])
    return ModelParams(**kwargs)


def pcrlb_det(truth, omega, beacons, heard, P0, model, include_range_term=True):
    """Mean over runs of ``det(J_k^-1)`` along the true trajectories (Tichavsky et al. 1998).

    Shapes: truth (N, K+1, 3), omega (N, K+1), beacons (N, K+1, B, 2), heard (N, K+1, B),
    P0 (3, 3) -> (K+1,). Uses :func:`aoa_ipp.bounds.pcrlb`, which returns the bound
    ``J_k^-1`` (the inverse Fisher information) per run and step.
    """
    from aoa_ipp.bounds import pcrlb  # lazy: written by another module owner

    bound = pcrlb(truth, omega, beacons, heard, np.asarray(P0, dtype=float), model,
                  include_range_term=include_range_term)
    return det3x3(bound).mean(axis=0)


# --------------------------------------------------------------------------- NEES
def nees(e, covariance):
    """Normalized estimation error squared ``e^T P^-1 e`` per run and step: (..., 3), (..., 3, 3) -> (...).

    A covariance that cannot be solved against (singular) gives NaN for that entry.
    """
    e = np.asarray(e, dtype=float)
    P = np.asarray(covariance, dtype=float)
    out = np.full(e.shape[:-1], np.nan)
    finite = np.isfinite(e).all(-1) & np.isfinite(P).all((-1, -2))
    if finite.any():
        ef, Pf = e[finite], P[finite]
        try:
            x = np.linalg.solve(Pf, ef[..., None])[..., 0]
            out[finite] = np.einsum("...i,...i->...", ef, x)
        except np.linalg.LinAlgError:  # one singular P: fall back entry by entry
            vals = np.full(ef.shape[0], np.nan)
            for i in range(ef.shape[0]):
                try:
                    vals[i] = ef[i] @ np.linalg.solve(Pf[i], ef[i])
                except np.linalg.LinAlgError:
                    pass
            out[finite] = vals
    return out


def nees_band(n_runs: int, dof: int = 3, level: float = 0.95):
    """Two-sided ``level`` band of the mean of ``n_runs`` independent chi2(dof) variables.

    ``N * mean ~ chi2(dof * N)``, so the band is ``chi2.ppf([a/2, 1 - a/2], dof N) / N``.
    """
    alpha = 1.0 - level
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], dof * n_runs) / n_runs
    return float(lo), float(hi)


# --------------------------------------------------------------------------- windows
def final_window(t, window_s: float):
    """Boolean mask (K+1,) of the final window: the steps with ``t > t[-1] - window_s``.

    With T = 1 s and a 200 s window that is the last 200 steps (k = K-199 ... K).
    """
    t = np.asarray(t, dtype=float)
    return t > t[-1] - float(window_s) + 1e-9 * max(1.0, abs(t[-1]))


def window_mean(series, t, window_s: float):
    """Mean of ``series`` (..., K+1) over the final window -> (...) (paper's average objective)."""
    mask = final_window(t, window_s)
    return np.asarray(series, dtype=float)[..., mask].mean(axis=-1)


def settling_time(series, t, window_s: float, band: float = DEFAULT_BAND):
    """Settling time of ``log10 series`` (docs/MODEL.md §Metrics / Settling time): (..., K+1) -> (...) seconds.

    ``L = log10 series``, ``L_f`` = mean of ``L`` over the final window; the settling time
    is ``t[j] - t[0]`` for the first ``j`` such that ``|L_k - L_f| <= band |L_0 - L_f|`` for
    every ``k >= j``. NaN where the series is not positive and finite everywhere, or where
    the last step is outside the band (it never settles).
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(series, dtype=float)
    mask = final_window(t, window_s)
    # A series with a zero (a singular bootstrap resample) has log10 = -inf: the arithmetic
    # below yields NaN there, which ``ok`` discards; no RuntimeWarning for the user.
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.log10(x)
        ok = np.isfinite(L).all(axis=-1)
        Lf = L[..., mask].mean(axis=-1)
        tol = band * np.abs(L[..., 0] - Lf)
        inside = np.abs(L - Lf[..., None]) <= tol[..., None]
    # index of the last step outside the band, -1 if none; settled from the next step on
    K1 = x.shape[-1]
    rev_outside = ~inside[..., ::-1]
    any_out = rev_outside.any(axis=-1)
    last_out = np.where(any_out, K1 - 1 - np.argmax(rev_outside, axis=-1), -1)
    j = last_out + 1
    settled = ok & (j < K1)
    return np.where(settled, t[np.minimum(j, K1 - 1)] - t[0], np.nan)


# --------------------------------------------------------------------------- decision time
def decision_time_ms(decision_time_s):
    """Median and 95th percentile (ms) of the decision times over all runs and steps.

    Non-finite entries (a step without a decision) are ignored; ``(nan, nan)`` if none is left.
    """
    d = np.asarray(decision_time_s, dtype=float).ravel()
    d = d[np.isfinite(d)]
    if d.size == 0:
        return float("nan"), float("nan")
    med, p95 = np.percentile(d * 1e3, [50, 95])
    return float(med), float(p95)


# --------------------------------------------------------------------------- bootstrap
def _objective_from_counts(e, counts_rows):
    """``A_k`` of weighted resamples of the runs: (N, K+1, 3) and (R, N) counts -> (R, K+1).

    Resample r takes run n ``counts[r, n]`` times (``sum_n counts[r, n] = N_r``). With errors
    centred by their full-sample mean (the covariance is shift invariant, and the centring
    avoids cancellation), ``S_r = (sum_n c_rn d_n d_n^T - N_r mbar mbar^T) / (N_r - 1)`` with
    ``mbar = sum_n c_rn d_n / N_r``.
    """
    e = np.asarray(e, dtype=float)
    n, K1 = e.shape[0], e.shape[1]
    d = e - e.mean(axis=0, keepdims=True)
    first = d.reshape(n, K1 * 3)
    second = np.einsum("nki,nkj->nkij", d, d).reshape(n, K1 * 9)
    out = []
    for counts in counts_rows:
        b = counts.shape[0]
        size = counts.sum(axis=1)[:, None, None]
        m = (counts @ first).reshape(b, K1, 3) / size
        s2 = (counts @ second).reshape(b, K1, 3, 3)
        S = (s2 - size[..., None] * m[..., :, None] * m[..., None, :]) / (size[..., None] - 1)
        out.append(det3x3(S))
    return np.concatenate(out) if out else np.empty((0, K1))


def bootstrap_objective(e, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = DEFAULT_SEED,
                        chunk: int = 250):
    """Bootstrap replicates of ``A_k`` resampling runs with replacement: (N, K+1, 3) -> (n_boot, K+1).

    Resample b draws N run indices with replacement (``numpy.random.default_rng(seed)``),
    so results are repeatable; vectorized through the resample counts.
    """
    n = np.asarray(e).shape[0]
    rng = np.random.default_rng(seed)

    def chunks():
        for start in range(0, n_boot, chunk):
            b = min(chunk, n_boot - start)
            idx = rng.integers(0, n, size=(b, n))
            counts = np.zeros((b, n))
            np.add.at(counts, (np.arange(b)[:, None], idx), 1.0)
            yield counts

    return _objective_from_counts(e, chunks())


def jackknife_settling_interval(e, t, window_s: float, band: float = DEFAULT_BAND,
                                n_subsets: int = 500, seed: int = DEFAULT_SEED,
                                level: float = 0.95, delete: int | None = None):
    """Delete-d jackknife interval of the settling time of ``A_k`` -> (lo, hi, d, unsettled).

    Why not the bootstrap: the settling time is a threshold crossing of a *noisy* curve,
    and a bootstrap resample (about 63 % distinct runs) has a noisier ``A_k`` than the
    sample, so it leaves the band later and the replicates sit systematically late (on
    scenario 1 the estimate ~100 s lay outside the resamples' 95 % range [116, 500] s).
    Deleting ``d = round(sqrt(N))`` runs keeps the noise level nearly that of the sample;
    the delete-d jackknife variance (Shao & Wu, Ann. Stat. 1989, consistent for
    non-smooth statistics when d grows with N) is
    ``v = (N - d) / (d S) sum_s (theta_s - mean theta)^2`` over ``S`` random subsets
    (seeded, repeatable), and the interval is ``theta_hat +- z sqrt(v)`` clipped to the run.
    ``(nan, nan, d, f)`` when the estimate is undefined or over half the subsets never settle.
    """
    e = np.asarray(e, dtype=float)
    t = np.asarray(t, dtype=float)
    n = e.shape[0]
    d = int(delete) if delete else max(1, int(round(np.sqrt(n))))
    est = float(settling_time(actual_objective(e), t, window_s, band))
    if n - d < 5:
        return float("nan"), float("nan"), d, float("nan")
    rng = np.random.default_rng(seed)
    keep = np.ones((n_subsets, n))
    for s in range(n_subsets):
        keep[s, rng.choice(n, size=d, replace=False)] = 0.0
    reps = settling_time(_objective_from_counts(e, np.array_split(keep, max(1, n_subsets // 250))),
                         t, window_s, band)
    unsettled = float(np.mean(~np.isfinite(reps)))
    if not np.isfinite(est) or unsettled > 0.5:
        return float("nan"), float("nan"), d, unsettled
    r = reps[np.isfinite(reps)]
    var = (n - d) / (d * r.size) * np.sum((r - r.mean()) ** 2)
    from scipy.stats import norm

    half = float(norm.ppf(0.5 + level / 2) * np.sqrt(var))
    return max(est - half, 0.0), min(est + half, float(t[-1] - t[0])), d, unsettled


def percentile_interval(replicates, level: float = 0.95):
    """Percentile bootstrap interval of finite replicates (R,) -> (lo, hi), NaNs ignored.

    Returns ``(nan, nan)`` when fewer than half the replicates are finite (the statistic is
    then undefined too often for an interval to mean anything).
    """
    r = np.asarray(replicates, dtype=float)
    r = r[np.isfinite(r)]
    if r.size == 0 or r.size < 0.5 * np.asarray(replicates).size:
        return float("nan"), float("nan")
    alpha = 1.0 - level
    lo, hi = np.percentile(r, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def log_basic_interval(replicates, estimate, level: float = 0.95):
    """Basic (pivotal) bootstrap interval on the log scale -> (lo, hi).

    For a positive scale-like statistic (a determinant of a sample covariance) the ratio
    ``theta_hat / theta`` is nearly pivotal, and the bootstrap imitates it by
    ``theta* / theta_hat``: ``[theta_hat^2 / q_hi, theta_hat^2 / q_lo]`` with ``q`` the
    percentiles of the replicates. The plain percentile interval inherits the downward
    bias of ``det`` under resampling (ties among resampled runs shrink it) and under-covers
    (about 88 % for a nominal 95 % with N = 100 runs, as in tests/test_metrics.py); this one
    covers about 93 %. BCa was tried too: its corrected levels reach 0.999, so its upper
    end rests on the top one or two of 1000 replicates. ``(nan, nan)`` if the estimate or
    the replicates are NaN; ``hi = inf`` when degenerate resamples reach the lower quantile.
    """
    r = np.asarray(replicates, dtype=float)
    est = float(estimate)
    if r.size == 0 or not np.isfinite(est) or est <= 0 or np.isnan(r).any():
        return float("nan"), float("nan")
    # A resample with 3 or fewer distinct runs has a singular covariance (det <= 0 up to
    # rounding): it sits at the bottom of the log scale. If it reaches the 2.5 % quantile
    # the upper end is unbounded -> (lo, inf), reported as missing by the caller.
    with np.errstate(divide="ignore"):
        logs = np.where(r > 0, np.log(np.where(r > 0, r, 1.0)), -1e300)
    alpha = 1.0 - level
    qlo, qhi = np.percentile(logs, [100 * alpha / 2, 100 * (1 - alpha / 2)], method="linear")
    le = np.log(est)
    with np.errstate(over="ignore", invalid="ignore"):
        lo, hi = np.exp(2 * le - qhi), np.exp(2 * le - qlo)
    return float(lo), float(hi)


@dataclass
class BootstrapResult:
    """95 % intervals over runs: the average objective (bootstrap, log-basic) and the settling
    time (delete-d jackknife, see :func:`jackknife_settling_interval`)."""

    avg_objective_ci: tuple[float, float]
    settling_time_ci: tuple[float, float]
    unsettled_fraction: float  # share of jackknife subsets whose A_k never settles
    n_boot: int
    seed: int
    jackknife_delete: int = 0


def bootstrap(e, t, window_s: float, band: float = DEFAULT_BAND,
              n_boot: int = DEFAULT_BOOTSTRAP, seed: int = DEFAULT_SEED,
              level: float = 0.95) -> BootstrapResult:
    """95 % bootstrap intervals over runs for the average objective and the settling time
    of ``A_k``; each resample recomputes ``A_k`` from resampled runs.

    The average objective gets the log-scale basic interval (:func:`log_basic_interval`);
    the settling time the delete-d jackknife interval (:func:`jackknife_settling_interval`:
    a bootstrap resample's ``A_k`` is noisier than the sample's and settles late).
    """
    reps = bootstrap_objective(e, n_boot=n_boot, seed=seed)
    avg = window_mean(reps, t, window_s)
    est = window_mean(actual_objective(e), t, window_s)
    lo, hi, d, unsettled = jackknife_settling_interval(e, t, window_s, band, seed=seed, level=level)
    return BootstrapResult(log_basic_interval(avg, est, level), (lo, hi), unsettled,
                           int(n_boot), int(seed), d)


# --------------------------------------------------------------------------- one cell
@dataclass
class CellMetrics:
    """Scalars (JSON-able; ``None`` where missing), per-step series, and why a metric is missing."""

    scalars: dict
    series: dict
    missing: dict = field(default_factory=dict)


def _finite_or_none(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def summarize(t, truth, estimate, covariance, decision_time_s=None, pcrlb_series=None,
              window_s: float = 200.0, band: float = DEFAULT_BAND,
              n_boot: int = DEFAULT_BOOTSTRAP, seed: int = DEFAULT_SEED,
              pcrlb_reason: str | None = None) -> CellMetrics:
    """All metrics of one cell from stacked complete runs.

    Shapes: t (K+1,), truth/estimate (N, K+1, 3), covariance (N, K+1, 3, 3),
    decision_time_s (N, K+1) or None, pcrlb_series (K+1,) (mean det J^-1) or None with
    ``pcrlb_reason`` saying why. Returns :class:`CellMetrics` whose ``scalars`` has the keys
    avg_objective, avg_objective_ci, avg_objective_theoretical, settling_time_s,
    settling_time_ci, settling_time_theoretical_s, avg_pcrlb, nees_mean,
    nees_in_band_fraction, nees_band, decision_time_ms_median, decision_time_ms_p95,
    jackknife_unsettled_fraction, jackknife_delete, divergent_runs (indices into the stacked
    runs), avg_objective_without_divergent, nees_mean_without_divergent.
    """
    t = np.asarray(t, dtype=float)
    n, K1 = np.asarray(truth).shape[:2]
    missing: dict[str, str] = {}
    sc: dict = {}
    nan = np.full(K1, np.nan)

    window_ok = K1 >= 2 and float(window_s) > 0 and float(window_s) < t[-1] - t[0]
    if not window_ok:
        why = (f"window_s={window_s:g} s is not shorter than the run ({t[-1] - t[0]:g} s)"
               if K1 >= 2 else "a run has a single time step")
    e = errors(truth, estimate)

    # actual objective and its bootstrap
    A = nan.copy()
    if n < MIN_RUNS_FOR_A:
        reason_A = f"needs >= {MIN_RUNS_FOR_A} complete runs for a 3x3 sample covariance, have {n}"
    elif not np.isfinite(e).all():
        reason_A = "non-finite errors in a stacked run"
    else:
        reason_A = None
        A = actual_objective(e)
    for key in ("avg_objective", "avg_objective_ci", "settling_time_s", "settling_time_ci"):
        sc[key] = None
    if reason_A:
        for key in ("avg_objective", "avg_objective_ci", "settling_time_s", "settling_time_ci"):
            missing[key] = reason_A
    elif not window_ok:
        for key in ("avg_objective", "avg_objective_ci", "settling_time_s", "settling_time_ci"):
            missing[key] = why
    else:
        sc["avg_objective"] = _finite_or_none(window_mean(A, t, window_s))
        if sc["avg_objective"] is None:
            missing["avg_objective"] = "A_k is not finite in the final window"
        st = settling_time(A, t, window_s, band)
        sc["settling_time_s"] = _finite_or_none(st)
        if sc["settling_time_s"] is None:
            missing["settling_time_s"] = ("log10 A_k is undefined (A_k <= 0)" if not (A > 0).all()
                                          else "A_k does not stay in the band up to the end")
        if n_boot and n_boot > 0:
            br = bootstrap(e, t, window_s, band, n_boot=n_boot, seed=seed)
            ci = [_finite_or_none(v) for v in br.avg_objective_ci]
            sc["avg_objective_ci"] = ci if None not in ci else None
            if sc["avg_objective_ci"] is None:
                missing["avg_objective_ci"] = (f"too few runs ({n}): over 2.5% of bootstrap "
                                               "resamples have a singular error covariance")
            ci = [_finite_or_none(v) for v in br.settling_time_ci]
            sc["settling_time_ci"] = ci if None not in ci else None
            if sc["settling_time_ci"] is None:
                missing["settling_time_ci"] = (
                    "settling time undefined" if sc["settling_time_s"] is None else
                    f"{100 * br.unsettled_fraction:.0f}% of jackknife subsets never settle")
            sc["jackknife_unsettled_fraction"] = br.unsettled_fraction
            sc["jackknife_delete"] = br.jackknife_delete
        else:
            missing["avg_objective_ci"] = missing["settling_time_ci"] = "bootstrap disabled (--bootstrap 0)"

    # theoretical objective
    Jbar = theoretical_objective(covariance)
    sc["avg_objective_theoretical"] = sc["settling_time_theoretical_s"] = None
    if not window_ok:
        missing["avg_objective_theoretical"] = missing["settling_time_theoretical_s"] = why
    else:
        sc["avg_objective_theoretical"] = _finite_or_none(window_mean(Jbar, t, window_s))
        if sc["avg_objective_theoretical"] is None:
            missing["avg_objective_theoretical"] = "det P_k|k is not finite in the final window"
        sc["settling_time_theoretical_s"] = _finite_or_none(settling_time(Jbar, t, window_s, band))
        if sc["settling_time_theoretical_s"] is None:
            missing["settling_time_theoretical_s"] = ("log10 Jbar_k is undefined" if not (Jbar > 0).all()
                                                      else "Jbar_k does not stay in the band up to the end")

    # PCRLB
    sc["avg_pcrlb"] = None
    pc = nan.copy() if pcrlb_series is None else np.asarray(pcrlb_series, dtype=float)
    if pcrlb_series is None:
        missing["avg_pcrlb"] = pcrlb_reason or "PCRLB not computed"
    elif not window_ok:
        missing["avg_pcrlb"] = why
    else:
        sc["avg_pcrlb"] = _finite_or_none(window_mean(pc, t, window_s))
        if sc["avg_pcrlb"] is None:
            missing["avg_pcrlb"] = "det J_k^-1 is not finite in the final window"

    # NEES
    q = nees(e, covariance)
    nees_series = q.mean(axis=0)
    lo, hi = nees_band(n)
    sc["nees_band"] = [lo, hi]
    finite = np.isfinite(nees_series)
    sc["nees_mean"] = _finite_or_none(nees_series[finite].mean()) if finite.any() else None
    sc["nees_in_band_fraction"] = (float(np.mean((nees_series >= lo) & (nees_series <= hi)))
                                   if finite.all() else None)
    if sc["nees_mean"] is None:
        missing["nees_mean"] = "no finite NEES (singular covariances)"
    if sc["nees_in_band_fraction"] is None:
        missing["nees_in_band_fraction"] = "NEES not finite at every step"

    # decision time
    sc["decision_time_ms_median"] = sc["decision_time_ms_p95"] = None
    if decision_time_s is None:
        missing["decision_time_ms_median"] = missing["decision_time_ms_p95"] = "no decision times logged"
    else:
        med, p95 = decision_time_ms(decision_time_s)
        sc["decision_time_ms_median"], sc["decision_time_ms_p95"] = _finite_or_none(med), _finite_or_none(p95)
        if sc["decision_time_ms_median"] is None:
            missing["decision_time_ms_median"] = missing["decision_time_ms_p95"] = "no finite decision times"

    # divergent runs: reported, never silently dropped or silently averaged in
    div = divergent_runs(q, t, window_s) if window_ok else np.zeros(n, dtype=bool)
    sc["divergent_runs"] = [int(i) for i in np.flatnonzero(div)]
    sc["avg_objective_without_divergent"] = sc["nees_mean_without_divergent"] = None
    keep = ~div
    if not window_ok:
        reason = why
    elif not div.any():
        reason = "no divergent run"
    elif keep.sum() < MIN_RUNS_FOR_A:
        reason = (f"only {int(keep.sum())} runs are not divergent; a 3x3 sample covariance "
                  f"needs >= {MIN_RUNS_FOR_A}")
    elif not np.isfinite(e[keep]).all():
        reason = "non-finite errors in a stacked run"
    else:
        reason = None
        sc["avg_objective_without_divergent"] = _finite_or_none(
            window_mean(actual_objective(e[keep]), t, window_s))
        sc["nees_mean_without_divergent"] = _finite_or_none(np.nanmean(q[keep].mean(axis=0)))
        for key in ("avg_objective_without_divergent", "nees_mean_without_divergent"):
            if sc[key] is None:
                missing[key] = "not finite without the divergent runs"
    if reason:
        missing["avg_objective_without_divergent"] = missing["nees_mean_without_divergent"] = reason

    series = {"t": t, "A": A, "Jbar": Jbar, "pcrlb": pc, "nees": nees_series}
    return CellMetrics(sc, series, missing)


#: A run whose NEES averaged over the final window exceeds this is reported as divergent:
#: its errors are ~6 standard deviations (sqrt(100/3)) of the filter's own covariance, while a
#: consistent filter's window mean is 3 with a spread of a few tenths.
DIVERGENCE_NEES = 100.0


def divergent_runs(q, t, window_s: float, threshold: float = DIVERGENCE_NEES):
    """Runs whose mean NEES over the final window exceeds ``threshold``: (N, K+1) -> (N,) bool.

    One such run dominates A_k (a det of a sample covariance) and the mean NEES of a whole
    cell — e.g. a UKF whose first update, with the prior spanning a beacon 1.4 km away, sent
    the estimate 30 km off — so the analysis names them and reports the average objective
    without them beside the one with every run.
    """
    q = np.asarray(q, dtype=float)
    with np.errstate(invalid="ignore"):
        w = q[:, final_window(t, window_s)].mean(axis=1)
    return ~(w <= threshold)  # NaN (singular covariance) counts as divergent

