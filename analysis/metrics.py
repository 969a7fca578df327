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
(:func:`bootstrap`).

The metrics of a cell are one table, :data:`METRICS` (key, function, unit, baseline
tolerance, format): ``metrics.json``, ``summary.csv`` and the terminal lines of
``aoa-analyze`` and the tolerances of ``make check`` (:mod:`analysis.baselines`) are read
from it. :func:`summarize` computes every row for one cell and says, for each metric that
cannot be computed, why (a missing metric is ``None`` plus a reason, never NaN in a table).
A new metric is a function of :class:`CellData` and a row of the table in this file, or a
:func:`register_metric` call from other code.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any

import numpy as np
from scipy import special

from aoa_ipp.angles import wrap
from aoa_ipp.bounds import pcrlb
from aoa_ipp.model import ModelParams
from pipeline.schema import MIN_RUNS

#: Default settling band: 5 % of the log10 excursion (docs/MODEL.md §Metrics / Settling time).
DEFAULT_BAND = 0.05
#: Settling-time definitions of :func:`settling_time`; the default is the first (last exit).
SETTLING_DEFINITIONS = ("last-exit", "first-entry")
DEFAULT_SETTLING = SETTLING_DEFINITIONS[0]
#: Default number of bootstrap resamples and its seed (results are repeatable).
DEFAULT_BOOTSTRAP = 1000
DEFAULT_SEED = 0
#: Minimum number of runs for a non-singular 3x3 sample covariance of the errors: the
#: schema's minimum of ``runs`` (pipeline.schema.MIN_RUNS), so a config with fewer is refused.
MIN_RUNS_FOR_A = MIN_RUNS
#: Below this many runs a cell is a rough look: its intervals are wide and their coverage
#: rests on few runs (docs/MODEL.md §Metrics / Intervals); the tables say so.
ROUGH_LOOK_RUNS = 30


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


def log10_det(M):
    """log10 det of (..., 3, 3) matrices through ``slogdet`` (no underflow for tiny
    determinants) -> (...); NaN where the determinant is <= 0 or an entry is not finite."""
    M = np.asarray(M, dtype=float)
    finite = np.isfinite(M).all((-1, -2))
    with np.errstate(invalid="ignore", divide="ignore"):
        sign, logdet = np.linalg.slogdet(np.where(np.isfinite(M), M, 0.0))
    return np.where((sign > 0) & finite, logdet / np.log(10.0), np.nan)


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
    names = [f.name for f in fields(ModelParams)]
    kwargs = {}
    for source in (scenario or {}, model or {}):  # model metadata wins
        for name in names:
            if source.get(name) is not None:
                kwargs[name] = source[name]
    if "q" in kwargs:
        kwargs["q"] = tuple(float(v) for v in kwargs["q"])
    return ModelParams(**kwargs)


def pcrlb_det(truth, omega, beacons, heard, P0, model, include_range_term=True,
              per_run=False):
    """Mean over runs of ``det(J_k^-1)`` along the true trajectories (Tichavsky et al. 1998).

    Shapes: truth (N, K+1, 3), omega (N, K+1), beacons (N, K+1, B, 2), heard (N, K+1, B),
    P0 (3, 3) -> (K+1,), or (N, K+1) before the mean with ``per_run``. Uses
    :func:`aoa_ipp.bounds.pcrlb`, which returns the bound ``J_k^-1`` (the inverse Fisher
    information) per run and step.
    """
    bound = pcrlb(truth, omega, beacons, heard, np.asarray(P0, dtype=float), model,
                  include_range_term=include_range_term)
    dets = det3x3(bound)
    return dets if per_run else dets.mean(axis=0)


# --------------------------------------------------------------------------- quantiles
def chi2_ppf(q, df):
    """``scipy.stats.chi2.ppf(q, df)`` (loc 0, scale 1), value for value: ``2
    gammaincinv(df / 2, q)`` for 0 < q < 1, 0 at q = 0, inf at q = 1, NaN elsewhere and
    where ``df`` is not > 0. The same ``scipy.special`` call as scipy.stats, without
    importing scipy.stats (about a second of CPU per process); tests/test_metrics.py
    compares the two bit for bit."""
    q, df = np.broadcast_arrays(np.asarray(q, dtype=float), np.asarray(df))
    ok = df > 0
    out = np.full(q.shape, np.nan)
    inner = ok & (0 < q) & (q < 1)
    out[inner] = 2 * special.gammaincinv(df[inner] / 2, q[inner])
    out[ok & (q == 0)] = 0.0
    out[ok & (q == 1)] = np.inf
    return out[()] if out.ndim == 0 else out


def norm_ppf(q):
    """``scipy.stats.norm.ppf(q)`` (loc 0, scale 1), value for value: ``ndtri(q)``, the
    call scipy.stats makes (see :func:`chi2_ppf`)."""
    q = np.asarray(q, dtype=float)
    out = np.full(q.shape, np.nan)
    inner = (0 < q) & (q < 1)
    out[inner] = special.ndtri(q[inner])
    out[q == 0] = -np.inf
    out[q == 1] = np.inf
    return out[()] if out.ndim == 0 else out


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
    lo, hi = chi2_ppf([alpha / 2, 1 - alpha / 2], dof * n_runs) / n_runs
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


def settling_time(series, t, window_s: float, band: float = DEFAULT_BAND,
                  definition: str = DEFAULT_SETTLING):
    """Settling time of ``log10 series`` (docs/MODEL.md §Metrics / Settling time): (..., K+1) -> (...) seconds.

    ``L = log10 series``, ``L_f`` = mean of ``L`` over the final window, the band is
    ``|L_k - L_f| <= band |L_0 - L_f|``. ``definition`` (one of :data:`SETTLING_DEFINITIONS`):

    - ``"last-exit"``: ``t[j] - t[0]`` for the first ``j`` such that every ``k >= j`` is in
      the band (the step after the last exit); NaN where the last step is outside the band;
    - ``"first-entry"``: ``t[j] - t[0]`` for the first ``j`` in the band; NaN where no step is.

    A series that oscillates across the band's edge on its plateau settles at its first
    entry by the second definition and only after its last crossing by the first. NaN too
    where the series is not positive and finite everywhere.
    """
    if definition not in SETTLING_DEFINITIONS:
        raise ValueError(f"settling definition must be one of {SETTLING_DEFINITIONS} "
                         f"(got {definition!r})")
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
    K1 = x.shape[-1]
    if definition == "first-entry":
        j = np.where(inside.any(axis=-1), np.argmax(inside, axis=-1), K1)
    else:
        # index of the last step outside the band, -1 if none; settled from the next step on
        rev_outside = ~inside[..., ::-1]
        any_out = rev_outside.any(axis=-1)
        j = np.where(any_out, K1 - 1 - np.argmax(rev_outside, axis=-1), -1) + 1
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
def _objective_from_counts(e, counts_rows, steps=None):
    """``A_k`` of weighted resamples of the runs: (N, K+1, 3) and (R, N) counts -> (R, K+1);
    with ``steps`` (a (K+1,) boolean mask) only those steps' columns, the same values (the
    sums over runs are taken for every step as without it; only the determinants of the
    other steps are not computed).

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
        if steps is not None:
            m, s2 = m[:, steps], s2[:, steps]
        S = (s2 - size[..., None] * m[..., :, None] * m[..., None, :]) / (size[..., None] - 1)
        out.append(det3x3(S))
    width = K1 if steps is None else int(np.count_nonzero(steps))
    return np.concatenate(out) if out else np.empty((0, width))


def bootstrap_objective(e, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = DEFAULT_SEED,
                        chunk: int = 250, steps=None):
    """Bootstrap replicates of ``A_k`` resampling runs with replacement: (N, K+1, 3) -> (n_boot, K+1),
    or (n_boot, steps.sum()) with a boolean mask ``steps``: the same values of those steps.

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

    return _objective_from_counts(e, chunks(), steps)


def jackknife_settling_interval(e, t, window_s: float, band: float = DEFAULT_BAND,
                                n_subsets: int = 500, seed: int = DEFAULT_SEED,
                                level: float = 0.95, delete: int | None = None,
                                definition: str = DEFAULT_SETTLING):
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
    est = float(settling_time(actual_objective(e), t, window_s, band, definition))
    if n - d < 5:
        return float("nan"), float("nan"), d, float("nan")
    rng = np.random.default_rng(seed)
    keep = np.ones((n_subsets, n))
    for s in range(n_subsets):
        keep[s, rng.choice(n, size=d, replace=False)] = 0.0
    reps = settling_time(_objective_from_counts(e, np.array_split(keep, max(1, n_subsets // 250))),
                         t, window_s, band, definition)
    unsettled = float(np.mean(~np.isfinite(reps)))
    if not np.isfinite(est) or unsettled > 0.5:
        return float("nan"), float("nan"), d, unsettled
    r = reps[np.isfinite(reps)]
    var = (n - d) / (d * r.size) * np.sum((r - r.mean()) ** 2)
    half = float(norm_ppf(0.5 + level / 2) * np.sqrt(var))
    return max(est - half, 0.0), min(est + half, float(t[-1] - t[0])), d, unsettled


def log_basic_interval(replicates, estimate, level: float = 0.95, plug_in: float | None = None):
    """Basic (pivotal) bootstrap interval on the log scale -> (lo, hi).

    For a positive scale-like statistic (a determinant of a sample covariance) the ratio
    ``theta_hat / theta`` is nearly pivotal, and the bootstrap imitates it by
    ``theta* / theta_plug``, where ``theta_plug`` is the value the replicates estimate: the
    statistic of the sample seen as the population (``plug_in``, default the estimate).
    The interval is ``[theta_hat theta_plug / q_hi, theta_hat theta_plug / q_lo]`` with ``q``
    the percentiles of the replicates. ``(nan, nan)`` if the estimate or the replicates are
    NaN; ``hi = inf`` when degenerate resamples reach the lower quantile.
    """
    r = np.asarray(replicates, dtype=float)
    est = float(estimate)
    plug = est if plug_in is None else float(plug_in)
    if (r.size == 0 or not np.isfinite(est) or est <= 0 or not np.isfinite(plug) or plug <= 0
            or np.isnan(r).any()):
        return float("nan"), float("nan")
    # A resample with 3 or fewer distinct runs has a singular covariance (det <= 0 up to
    # rounding): it sits at the bottom of the log scale. If it reaches the 2.5 % quantile
    # the upper end is unbounded -> (lo, inf), reported as missing by the caller.
    with np.errstate(divide="ignore"):
        logs = np.where(r > 0, np.log(np.where(r > 0, r, 1.0)), -1e300)
    alpha = 1.0 - level
    qlo, qhi = np.percentile(logs, [100 * alpha / 2, 100 * (1 - alpha / 2)], method="linear")
    centre = np.log(est) + np.log(plug)
    with np.errstate(over="ignore", invalid="ignore"):
        lo, hi = np.exp(centre - qhi), np.exp(centre - qlo)
    return float(lo), float(hi)


def objective_interval(replicates, estimate, n_runs: int, level: float = 0.95):
    """95 % interval of a determinant of the runs' error covariance (``A_k`` or its window
    mean, the average objective) from its bootstrap replicates over runs -> (lo, hi).

    The log-basic interval (:func:`log_basic_interval`) about the plug-in value. ``A_k``
    divides by ``N - 1``; a resample's covariance (divisor ``N - 1`` of ``N`` draws with
    replacement) estimates the covariance of the sample seen as a population, which divides
    by ``N``. The replicates therefore estimate ``((N - 1) / N)^3 A_k`` (a 3x3 determinant),
    not ``A_k``: taking ``A_k`` as their centre reads that factor as a bias of ``A_k`` and
    moves the interval up by ``(N / (N - 1))^3`` (1.37 at N = 10, 1.11 at 30, 1.03 at 100).
    Averaged over a window the replicates spread less than that shift, and the interval
    missed its own estimate (``2.20 [2.28, 15.52]`` at 10 runs). Centred at the plug-in value
    it contains the estimate; where the remaining bias estimate still exceeds the
    half-width, the interval is extended to the estimate, so it always contains it.
    Coverage of the true value by simulation: ``python -m analysis.interval_coverage``
    (docs/MODEL.md §Metrics / Intervals).
    """
    est = float(estimate)
    n = int(n_runs)
    plug = ((n - 1) / n) ** 3 * est if n > 1 else float("nan")
    lo, hi = log_basic_interval(replicates, est, level, plug_in=plug)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return lo, hi
    return min(lo, est), max(hi, est)


@dataclass
class BootstrapResult:
    """95 % intervals over runs: the average objective (bootstrap, log-basic about the plug-in
    value, :func:`objective_interval`) and the settling time (delete-d jackknife, see
    :func:`jackknife_settling_interval`)."""

    avg_objective_ci: tuple[float, float]
    settling_time_ci: tuple[float, float]
    unsettled_fraction: float  # share of jackknife subsets whose A_k never settles
    n_boot: int
    seed: int
    jackknife_delete: int = 0


def bootstrap(e, t, window_s: float, band: float = DEFAULT_BAND,
              n_boot: int = DEFAULT_BOOTSTRAP, seed: int = DEFAULT_SEED,
              level: float = 0.95, definition: str = DEFAULT_SETTLING) -> BootstrapResult:
    """95 % bootstrap intervals over runs for the average objective and the settling time
    of ``A_k``; each resample recomputes ``A_k`` from resampled runs.

    The average objective gets the log-basic interval about the plug-in value
    (:func:`avg_objective_interval`, :func:`objective_interval`);
    the settling time the delete-d jackknife interval (:func:`jackknife_settling_interval`:
    a bootstrap resample's ``A_k`` is noisier than the sample's and settles late).
    """
    lo, hi, d, unsettled = jackknife_settling_interval(e, t, window_s, band, seed=seed, level=level,
                                                   definition=definition)
    return BootstrapResult(avg_objective_interval(e, t, window_s, n_boot, seed, level), (lo, hi),
                           unsettled, int(n_boot), int(seed), d)


def avg_objective_interval(e, t, window_s: float, n_boot: int = DEFAULT_BOOTSTRAP,
                           seed: int = DEFAULT_SEED, level: float = 0.95):
    """The average objective's 95 % interval over runs (:func:`objective_interval` of the
    window means of :func:`bootstrap_objective`'s replicates): (N, K+1, 3) errors -> (lo, hi)."""
    # only the final window's determinants: the replicates enter through their window mean
    window = final_window(t, window_s)
    reps = bootstrap_objective(e, n_boot=n_boot, seed=seed, steps=window).mean(axis=-1)
    est = window_mean(actual_objective(e), t, window_s)
    return objective_interval(reps, est, np.asarray(e).shape[0], level)


# --------------------------------------------------------------------------- divergent runs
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


# --------------------------------------------------------------------------- transient overconfidence
#: A stretch is this many consecutive steps (k >= 1): a fifth of a 500 s run, so a run of
#: scenarios 1-3 whose whole-run mean NEES exceeds the threshold below has such a stretch;
#: the same length in the 2000 s runs of scenarios 4-5.
OVERCONFIDENCE_STEPS = 100
#: A run that is not divergent but whose NEES averaged over some stretch exceeds this is
#: *transiently overconfident*: its errors were ~2.6 standard deviations of its own
#: covariance (sqrt(20/3)) for a stretch, then it recovered (a consistent filter's mean over
#: 100 steps, chi2(300) / 100, exceeds 4 with probability ~1e-3 and 20 never).
OVERCONFIDENCE_NEES = 20.0
#: The truth-free alarm: sum NIS / sum dof over some stretch above this (a consistent
#: filter's is chi2(d) / d with d the stretch's degrees of freedom, 300 in scenarios 1-2:
#: above 3 with probability < 1e-30).
NIS_ALARM_PER_DOF = 3.0


def stretch_means(x, steps: int = OVERCONFIDENCE_STEPS, weights=None):
    """Means of ``x`` (N, K) over every stretch of ``steps`` consecutive steps: (N, K - steps + 1).

    With ``weights`` (N, K): ``sum x / sum weights`` over each stretch (NaN where the
    weights sum to 0), e.g. NIS over its degrees of freedom. NaN in ``x`` makes the stretches
    that contain it NaN; fewer than ``steps`` steps give an empty (N, 0) array.
    """
    x = np.asarray(x, dtype=float)
    n, k = x.shape
    if k < steps:
        return np.empty((n, 0))
    c = np.concatenate([np.zeros((n, 1)), np.cumsum(x, axis=1)], axis=1)
    num = c[:, steps:] - c[:, :-steps]
    if weights is None:
        return num / steps
    cw = np.concatenate([np.zeros((n, 1)), np.cumsum(np.asarray(weights, dtype=float), axis=1)],
                        axis=1)
    den = cw[:, steps:] - cw[:, :-steps]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def overconfident_runs(q, t, window_s: float, steps: int = OVERCONFIDENCE_STEPS,
                       threshold: float = OVERCONFIDENCE_NEES,
                       divergence: float = DIVERGENCE_NEES):
    """Transiently overconfident runs: not divergent (:func:`divergent_runs`), but their NEES
    averaged over some stretch of ``steps`` consecutive steps k >= 1 exceeds ``threshold``:
    (N, K+1) -> (N,) bool.

    Such a run passes every end-of-run check, yet for a while its covariance claimed an
    accuracy its errors did not have (e.g. a Gaussian-sum UKF whose prior split did not
    cover a 3.5-sigma initial error: NEES ~8000 at k = 10, back in its band by k ~ 80).
    """
    q = np.asarray(q, dtype=float)
    with np.errstate(invalid="ignore"):
        peak = stretch_means(q[:, 1:], steps).max(axis=1, initial=-np.inf)
    return (peak > threshold) & ~divergent_runs(q, t, window_s, divergence)


def nis_alarm_runs(nis, nis_dof, steps: int = OVERCONFIDENCE_STEPS,
                   threshold: float = NIS_ALARM_PER_DOF):
    """Runs whose NIS over its degrees of freedom, summed over some stretch of ``steps``
    consecutive steps, exceeds ``threshold``: (N, K+1), (N, K+1) -> (N,) bool. Needs no
    truth: what a user without ground truth can monitor (steps without a heard beacon add
    nothing; NaN NIS, after a fault, counts as nothing heard)."""
    dof = np.asarray(nis_dof, dtype=float)
    nis = np.asarray(nis, dtype=float)
    measured = (dof > 0) & np.isfinite(nis)
    ratio = stretch_means(np.where(measured, nis, 0.0)[:, 1:], steps,
                          weights=np.where(measured, dof, 0.0)[:, 1:])
    with np.errstate(invalid="ignore"):
        return np.nanmax(np.where(np.isnan(ratio), -np.inf, ratio), axis=1, initial=-np.inf) > threshold


# --------------------------------------------------------------------------- one cell
class Missing(Exception):
    """Raised by a metric function when the cell does not allow the metric; the message
    says why (metrics.json then holds ``null`` and the reason under ``missing``)."""


def _finite(x, reason: str) -> float:
    """``float(x)`` if it is finite, else :class:`Missing` with ``reason``."""
    x = float(x)
    if not np.isfinite(x):
        raise Missing(reason)
    return x


class CellData:
    """One cell's stacked complete runs, as the metric functions of :data:`METRICS` see it.

    Shapes: t (K+1,), truth/estimate (N, K+1, 3), covariance (N, K+1, 3, 3),
    decision_time_s (N, K+1) or None, pcrlb (K+1,) (mean det J_k^-1) or None with
    ``pcrlb_reason`` saying why; ``arrays`` holds every stacked per-run array of the cell by
    its log field name (``omega``, ``beacons``, ...), for metrics of other fields. The
    intermediate results the metrics share (errors, A_k, the bootstrap, NEES, ...) are
    computed once, on first use; the ``need_*`` methods return one of them or raise
    :class:`Missing` with the reason the cell rules it out.
    """

    def __init__(self, t, truth, estimate, covariance, decision_time_s=None, pcrlb=None,
                 pcrlb_reason: str | None = None, window_s: float = 200.0,
                 band: float = DEFAULT_BAND, n_boot: int = DEFAULT_BOOTSTRAP,
                 seed: int = DEFAULT_SEED, arrays: dict | None = None,
                 settling: str = DEFAULT_SETTLING):
        self.t = np.asarray(t, dtype=float)
        self.truth = np.asarray(truth, dtype=float)
        self.estimate = np.asarray(estimate, dtype=float)
        self.covariance = np.asarray(covariance, dtype=float)
        self.decision_time_s = decision_time_s
        self.pcrlb = None if pcrlb is None else np.asarray(pcrlb, dtype=float)
        self.pcrlb_reason = pcrlb_reason
        self.window_s, self.band = float(window_s), float(band)
        self.settling = settling  # one of SETTLING_DEFINITIONS
        self.n_boot, self.seed = n_boot, seed
        self.arrays = dict(arrays or {})
        self.n, self.K1 = self.truth.shape[:2]

    # the final window
    @cached_property
    def window_problem(self) -> str | None:
        """Why the final window does not fit in the run, or None."""
        t, K1 = self.t, self.K1
        if K1 >= 2 and 0 < self.window_s < t[-1] - t[0]:
            return None
        if K1 < 2:
            return "a run has a single time step"
        return f"window_s={self.window_s:g} s is not shorter than the run ({t[-1] - t[0]:g} s)"

    def need_window(self) -> None:
        if self.window_problem:
            raise Missing(self.window_problem)

    def window_mean(self, series) -> float:
        return window_mean(series, self.t, self.window_s)

    def settling_time(self, series) -> float:
        return settling_time(series, self.t, self.window_s, self.band, self.settling)

    def unsettled_reason(self, name: str) -> str:
        """Why the settling time of the series ``name`` is missing although it is defined."""
        return (f"{name} does not stay in the band up to the end" if self.settling == "last-exit"
                else f"{name} never enters the band")

    # errors and the actual objective
    @cached_property
    def errors(self):
        """``e = x - xhat`` (N, K+1, 3), heading wrapped."""
        return errors(self.truth, self.estimate)

    @cached_property
    def actual_problem(self) -> str | None:
        """Why A_k cannot be computed, or None."""
        if self.n < MIN_RUNS_FOR_A:
            return (f"needs >= {MIN_RUNS_FOR_A} complete runs for a 3x3 sample covariance, "
                    f"have {self.n}")
        if not np.isfinite(self.errors).all():
            return "non-finite errors in a stacked run"
        return None

    @cached_property
    def A(self):
        """Actual objective A_k (K+1,); NaN when :attr:`actual_problem` rules it out."""
        if self.actual_problem:
            return np.full(self.K1, np.nan)
        return actual_objective(self.errors)

    def need_A(self):
        """A_k (K+1,), or Missing when it or the final window cannot be had."""
        if self.actual_problem:
            raise Missing(self.actual_problem)
        self.need_window()
        return self.A

    @cached_property
    def settling_A(self) -> float:
        """Settling time of A_k (NaN: never settles or undefined); call after :meth:`need_A`."""
        return float(self.settling_time(self.A))

    @cached_property
    def bootstrap(self) -> BootstrapResult | None:
        """The intervals over runs (:func:`bootstrap`), None when A_k, the window or
        ``n_boot = 0`` rules them out."""
        if self.actual_problem or self.window_problem or not (self.n_boot and self.n_boot > 0):
            return None
        return bootstrap(self.errors, self.t, self.window_s, self.band,
                         n_boot=self.n_boot, seed=self.seed, definition=self.settling)

    def need_bootstrap(self) -> BootstrapResult:
        self.need_A()
        if self.bootstrap is None:
            raise Missing("bootstrap disabled (--bootstrap 0)")
        return self.bootstrap

    # the filter's own covariance
    @cached_property
    def Jbar(self):
        """Theoretical objective mean_runs det P_k|k (K+1,)."""
        return theoretical_objective(self.covariance)

    @cached_property
    def nees(self):
        """NEES per run and step (N, K+1); NaN where P is singular."""
        return nees(self.errors, self.covariance)

    @cached_property
    def nees_series(self):
        """NEES averaged over the runs (K+1,)."""
        return self.nees.mean(axis=0)

    @cached_property
    def nees_band(self) -> tuple[float, float]:
        """95 % band of the run-mean NEES of a consistent filter (:func:`nees_band`)."""
        return nees_band(self.n)

    # decision times
    @cached_property
    def decision_ms(self) -> tuple[float, float]:
        """(median, p95) decision time in ms; Missing when none was logged."""
        if self.decision_time_s is None:
            raise Missing("no decision times logged")
        return decision_time_ms(self.decision_time_s)

    # divergent runs
    @cached_property
    def divergent(self):
        """(N,) bool: the divergent runs (:func:`divergent_runs`); none without a final window."""
        if self.window_problem:
            return np.zeros(self.n, dtype=bool)
        return divergent_runs(self.nees, self.t, self.window_s)

    @cached_property
    def overconfident(self):
        """(N,) bool: the transiently overconfident runs (:func:`overconfident_runs`); none
        without a final window."""
        if self.window_problem:
            return np.zeros(self.n, dtype=bool)
        return overconfident_runs(self.nees, self.t, self.window_s)

    def need_non_divergent(self):
        """(N,) bool of the runs that are not divergent, or Missing when there is no
        divergent run or too few others for A_k."""
        self.need_window()
        keep = ~self.divergent
        if keep.all():
            raise Missing("no divergent run")
        if keep.sum() < MIN_RUNS_FOR_A:
            raise Missing(f"only {int(keep.sum())} runs are not divergent; a 3x3 sample "
                          f"covariance needs >= {MIN_RUNS_FOR_A}")
        if not np.isfinite(self.errors[keep]).all():
            raise Missing("non-finite errors in a stacked run")
        return keep


# The metric functions of the table: CellData -> a JSON-able value, or Missing.
def _avg_objective(c: CellData) -> float:
    return _finite(c.window_mean(c.need_A()), "A_k is not finite in the final window")


def _avg_objective_ci(c: CellData) -> list[float]:
    ci = c.need_bootstrap().avg_objective_ci
    if not np.isfinite(ci).all():
        raise Missing(f"too few runs ({c.n}): over 2.5% of bootstrap resamples have a "
                      "singular error covariance")
    return [float(v) for v in ci]


def _avg_objective_theoretical(c: CellData) -> float:
    c.need_window()
    return _finite(c.window_mean(c.Jbar), "det P_k|k is not finite in the final window")


def _settling_time(c: CellData) -> float:
    A = c.need_A()
    return _finite(c.settling_A, "log10 A_k is undefined (A_k <= 0)" if not (A > 0).all()
                   else c.unsettled_reason("A_k"))


def _settling_time_ci(c: CellData) -> list[float]:
    br = c.need_bootstrap()
    if not np.isfinite(br.settling_time_ci).all():
        raise Missing("settling time undefined" if not np.isfinite(c.settling_A) else
                      f"{100 * br.unsettled_fraction:.0f}% of jackknife subsets never settle")
    return [float(v) for v in br.settling_time_ci]


def _settling_time_theoretical(c: CellData) -> float:
    c.need_window()
    return _finite(c.settling_time(c.Jbar), "log10 Jbar_k is undefined" if not (c.Jbar > 0).all()
                   else c.unsettled_reason("Jbar_k"))


def _avg_pcrlb(c: CellData) -> float:
    if c.pcrlb is None:
        raise Missing(c.pcrlb_reason or "PCRLB not computed")
    c.need_window()
    return _finite(c.window_mean(c.pcrlb), "det J_k^-1 is not finite in the final window")


def _nees_mean(c: CellData) -> float:
    s = c.nees_series
    finite = np.isfinite(s)
    return _finite(s[finite].mean() if finite.any() else np.nan,
                   "no finite NEES (singular covariances)")


def _nees_in_band_fraction(c: CellData) -> float:
    s = c.nees_series
    if not np.isfinite(s).all():
        raise Missing("NEES not finite at every step")
    lo, hi = c.nees_band
    return float(np.mean((s >= lo) & (s <= hi)))


def _nees_band(c: CellData) -> list[float]:
    return list(c.nees_band)


def _decision_time_median(c: CellData) -> float:
    return _finite(c.decision_ms[0], "no finite decision times")


def _decision_time_p95(c: CellData) -> float:
    _decision_time_median(c)
    return _finite(c.decision_ms[1], "no finite decision times")


def _divergent_runs(c: CellData) -> list[int]:
    return [int(i) for i in np.flatnonzero(c.divergent)]


def _overconfident_runs(c: CellData) -> list[int]:
    return [int(i) for i in np.flatnonzero(c.overconfident)]


def _nis_alarm_runs(c: CellData) -> list[int]:
    if "nis" not in c.arrays or "nis_dof" not in c.arrays:
        raise Missing("the logs have no nis field (written before it was logged)")
    return [int(i) for i in np.flatnonzero(nis_alarm_runs(c.arrays["nis"], c.arrays["nis_dof"]))]


def _avg_objective_without_divergent(c: CellData) -> float:
    keep = c.need_non_divergent()
    return _finite(c.window_mean(actual_objective(c.errors[keep])),
                   "not finite without the divergent runs")


def _nees_mean_without_divergent(c: CellData) -> float:
    keep = c.need_non_divergent()
    return _finite(np.nanmean(c.nees[keep].mean(axis=0)), "not finite without the divergent runs")


def _nees_mean_final_window(c: CellData) -> float:
    c.need_window()
    return _finite(c.window_mean(c.nees_series), "NEES not finite in the final window")


def _final_window_errors(c: CellData):
    c.need_window()
    e = c.errors[:, final_window(c.t, c.window_s)]
    if not np.isfinite(e).all():
        raise Missing("non-finite errors in the final window")
    return e


def _position_rmse(c: CellData) -> float:
    e = _final_window_errors(c)
    return float(np.sqrt(np.mean(e[..., 0] ** 2 + e[..., 1] ** 2)))


def _heading_rmse(c: CellData) -> float:
    return float(np.sqrt(np.mean(_final_window_errors(c)[..., 2] ** 2)))


def _nis(c: CellData):
    """(NIS, dof) of every (run, step) with a measurement; Missing for logs without them."""
    if "nis" not in c.arrays or "nis_dof" not in c.arrays:
        raise Missing("the logs have no nis field (written before it was logged)")
    nis = np.asarray(c.arrays["nis"], dtype=float)
    dof = np.asarray(c.arrays["nis_dof"], dtype=float)
    measured = dof > 0
    if not measured.any():
        raise Missing("no step with a heard beacon")
    if not np.isfinite(nis[measured]).all():
        raise Missing("NIS not finite at a step with a heard beacon")
    return nis[measured], dof[measured]


def _nis_per_dof(c: CellData) -> float:
    """sum NIS / sum dof over every measured step: 1 for a consistent filter."""
    nis, dof = _nis(c)
    return float(nis.sum() / dof.sum())


def _nis_band(c: CellData) -> list[float]:
    """95 % band of :func:`_nis_per_dof` for a consistent filter: the innovations of a
    consistent filter are independent, so sum NIS ~ chi2(sum dof)."""
    _, dof = _nis(c)
    total = dof.sum()
    return [float(chi2_ppf(0.025, total) / total),
            float(chi2_ppf(0.975, total) / total)]


def _nis_outside_99(c: CellData) -> float:
    """Share of measured steps whose NIS exceeds its chi-square 99 % point (0.01 expected)."""
    nis, dof = _nis(c)
    # chi2_ppf of each distinct dof (a few beacon counts) instead of every step's: the same
    # values, a hundred thousand fewer gammaincinv evaluations per cell
    values, where = np.unique(dof, return_inverse=True)
    return float(np.mean(nis > chi2_ppf(0.99, values)[where.reshape(dof.shape)]))


# --------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Tolerance:
    """How ``make check`` compares a metric with its baseline: ``log10``:
    ``|log10 now - log10 base| <= value`` (for values spanning orders of magnitude; 0.15 is
    a factor 1.41); ``abs``: ``|now - base| <= value``."""

    kind: str
    value: float

    def __post_init__(self):
        if self.kind not in ("log10", "abs") or not self.value >= 0:
            raise ValueError(f"tolerance: kind must be log10 or abs and value >= 0 "
                             f"(got {self.kind!r}, {self.value!r})")

    def text(self) -> str:
        return f"log10 +-{self.value:g}" if self.kind == "log10" else f"+-{self.value:g}"


#: Where metrics.json puts a metric, and which other outputs show it.
GROUPS = {
    "main": "after the cell's window and band; in the single-cell listing and summary.csv",
    "divergence": "after the run bookkeeping (runs_used ... failed_runs); in summary.csv",
    "reference": "after missing; metrics.json only",
}
#: Kinds of value: ``value`` a number; ``interval`` [lo, hi] (summary.csv: ``<key>_low``,
#: ``<key>_high``); ``runs`` indices into the stacked runs (metrics.json: their run indices,
#: summary.csv: their count).
KINDS = ("value", "interval", "runs")


@dataclass(frozen=True)
class Metric:
    """One row of the metrics table :data:`METRICS`.

    ``key``: the metrics.json key (and summary.csv column); ``compute``: the function of a
    :class:`CellData` that returns the value or raises :class:`Missing`; ``unit`` of the
    value (``""`` for a pure number); ``tolerance``: how ``make check`` compares it with its
    baseline (None: not compared); ``fmt``: format spec of a value for the terminal and the
    markdown tables; ``brief``: the metric in aoa-analyze's one line per cell, ``{}``
    standing for the formatted value (None: not shown); ``doc``: what it is, in one line
    (``aoa-analyze --help`` lists the table); ``kind`` one of :data:`KINDS`, ``group`` one of
    :data:`GROUPS`.
    """

    key: str
    compute: Callable[[CellData], Any]
    unit: str
    tolerance: Tolerance | None
    fmt: str
    doc: str
    brief: str | None = None
    kind: str = "value"
    group: str = "main"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"metric {self.key}: kind must be one of {KINDS} (got {self.kind!r})")
        if self.group not in GROUPS:
            raise ValueError(f"metric {self.key}: group must be one of {tuple(GROUPS)} "
                             f"(got {self.group!r})")

    def format(self, value) -> str:
        """The value as the terminal and the markdown tables show it (``n/a`` if missing)."""
        if value is None:
            return "n/a"
        if self.kind == "interval":
            return "[" + ", ".join(format(v, self.fmt) for v in value) + "]"
        if self.kind == "runs":
            return str(len(value))
        return format(value, self.fmt)

    def csv_columns(self) -> tuple[str, ...]:
        """Its summary.csv columns (none for the ``reference`` group)."""
        if self.group == "reference":
            return ()
        return (f"{self.key}_low", f"{self.key}_high") if self.kind == "interval" else (self.key,)

    def csv_values(self, value) -> tuple:
        """Its summary.csv cells for one cell's metrics.json value."""
        if self.kind == "interval":
            return (None, None) if not value else tuple(value)
        if self.kind == "runs":
            return (None if value is None else len(value),)
        return (value,)


#: The metrics table: key -> :class:`Metric`. metrics.json and summary.csv follow its order
#: within each of :data:`GROUPS`. A new metric is a function above and a row here (or a
#: :func:`register_metric` call elsewhere).
METRICS: dict[str, Metric] = {}

DET_UNIT = "km^4 rad^2"  # det of a covariance of (x km, y km, heading rad)


def metrics_in(group: str) -> list[Metric]:
    """The table's rows of one of :data:`GROUPS`, in table order."""
    return [m for m in METRICS.values() if m.group == group]


def register_metric(metric: Metric) -> Metric:
    """Add ``metric`` to :data:`METRICS` (after the rows already there); its key must be new."""
    if metric.key in METRICS:
        raise ValueError(f"metric {metric.key!r} is already registered")
    METRICS[metric.key] = metric
    return metric


for _metric in (
    Metric("avg_objective", _avg_objective, DET_UNIT, Tolerance("log10", 0.15), ".3g",
           "A_k = det cov_runs(e_k) averaged over the final window (paper Sec. 5)",
           brief="avg objective {}"),
    Metric("avg_objective_ci", _avg_objective_ci, DET_UNIT, None, ".3g",
           "95 % interval of avg_objective (bootstrap over runs, log-basic about the "
           "plug-in value)", kind="interval"),
    Metric("avg_objective_theoretical", _avg_objective_theoretical, DET_UNIT,
           Tolerance("log10", 0.15), ".3g", "mean_runs det P_k|k averaged over the final window"),
    Metric("settling_time_s", _settling_time, "s", Tolerance("abs", 30.0), ".0f",
           "settling time of log10 A_k", brief="settling {} s"),
    Metric("settling_time_ci", _settling_time_ci, "s", None, ".0f",
           "95 % interval of settling_time_s (delete-d jackknife over runs)", kind="interval"),
    Metric("settling_time_theoretical_s", _settling_time_theoretical, "s",
           Tolerance("abs", 30.0), ".0f", "settling time of log10 mean_runs det P_k|k"),
    Metric("avg_pcrlb", _avg_pcrlb, DET_UNIT, Tolerance("log10", 0.15), ".3g",
           "mean_runs det J_k^-1 (PCRLB) averaged over the final window"),
    Metric("nees_mean", _nees_mean, "", Tolerance("abs", 0.5), ".2f",
           "NEES averaged over runs and steps (3 for a consistent filter)", brief="NEES {}"),
    Metric("nees_in_band_fraction", _nees_in_band_fraction, "", Tolerance("abs", 0.15), ".2f",
           "share of the steps whose run-mean NEES is inside the 95 % chi-square band"),
    Metric("decision_time_ms_median", _decision_time_median, "ms", None, ".3g",
           "median decision time (measures the machine: not compared)"),
    Metric("decision_time_ms_p95", _decision_time_p95, "ms", None, ".3g",
           "95th percentile of the decision time"),
    Metric("divergent_runs", _divergent_runs, "", None, "d",
           f"runs whose final-window NEES exceeds {DIVERGENCE_NEES:g}", kind="runs",
           group="divergence"),
    Metric("overconfident_runs", _overconfident_runs, "", None, "d",
           f"transiently overconfident runs: not divergent, but NEES averaged over "
           f"{OVERCONFIDENCE_STEPS} consecutive steps above {OVERCONFIDENCE_NEES:g} somewhere",
           kind="runs", group="divergence"),
    Metric("nis_alarm_runs", _nis_alarm_runs, "", None, "d",
           f"runs whose NIS per dof over {OVERCONFIDENCE_STEPS} consecutive steps exceeds "
           f"{NIS_ALARM_PER_DOF:g} somewhere (truth-free alarm)", kind="runs", group="divergence"),
    Metric("avg_objective_without_divergent", _avg_objective_without_divergent, DET_UNIT, None,
           ".3g", "avg_objective of the runs that are not divergent", group="divergence"),
    Metric("nees_mean_without_divergent", _nees_mean_without_divergent, "", None, ".2f",
           "nees_mean of the runs that are not divergent", group="divergence"),
    Metric("nees_mean_final_window", _nees_mean_final_window, "", None, ".2f",
           "NEES averaged over runs and the final window"),
    Metric("nis_per_dof", _nis_per_dof, "", None, ".3f",
           "sum of the normalized innovations squared over sum of their degrees of freedom "
           "(1 for a consistent filter; needs no truth)", brief="NIS/dof {}"),
    Metric("nis_outside_99_fraction", _nis_outside_99, "", None, ".4f",
           "share of measured steps whose NIS exceeds its chi-square 99 % point (0.01 "
           "expected)"),
    Metric("position_rmse_km", _position_rmse, "km", None, ".3g",
           "RMS position error over runs and the final window"),
    Metric("heading_rmse_rad", _heading_rmse, "rad", None, ".3g",
           "RMS heading error (wrapped) over runs and the final window"),
    Metric("nis_band", _nis_band, "", None, ".3f",
           "95 % band of nis_per_dof for a consistent filter", kind="interval",
           group="reference"),
    Metric("nees_band", _nees_band, "", None, ".2f",
           "95 % band of the run-mean NEES of a consistent filter", kind="interval",
           group="reference"),
):
    register_metric(_metric)
del _metric


@dataclass
class CellMetrics:
    """The table's values (JSON-able; ``None`` where missing) by key, per-step series, why
    each missing metric is missing, and the bootstrap behind the intervals (None if not run)."""

    scalars: dict
    series: dict
    missing: dict = field(default_factory=dict)
    bootstrap: BootstrapResult | None = None


def summarize(t, truth, estimate, covariance, decision_time_s=None, pcrlb_series=None,
              window_s: float = 200.0, band: float = DEFAULT_BAND,
              n_boot: int = DEFAULT_BOOTSTRAP, seed: int = DEFAULT_SEED,
              pcrlb_reason: str | None = None, arrays: dict | None = None,
              settling: str = DEFAULT_SETTLING) -> CellMetrics:
    """Every metric of :data:`METRICS` for one cell of stacked complete runs.

    Shapes: t (K+1,), truth/estimate (N, K+1, 3), covariance (N, K+1, 3, 3),
    decision_time_s (N, K+1) or None, pcrlb_series (K+1,) (mean det J^-1) or None with
    ``pcrlb_reason`` saying why, ``arrays`` the cell's other stacked arrays (see
    :class:`CellData`). ``scalars`` holds a value or None for every key of the table, in its
    order; ``missing`` the reason of each None (a non-finite value is missing too, never NaN);
    ``series`` the per-step t, A, Jbar, pcrlb and nees.
    """
    c = CellData(t, truth, estimate, covariance, decision_time_s, pcrlb_series, pcrlb_reason,
                 window_s, band, n_boot, seed, arrays, settling)
    scalars: dict = {}
    missing: dict[str, str] = {}
    for key, metric in METRICS.items():
        try:
            value = metric.compute(c)
            if isinstance(value, float) and not np.isfinite(value):
                raise Missing("not finite")
        except Missing as why:
            value = None
            missing[key] = str(why)
        scalars[key] = value
    pcrlb = np.full(c.K1, np.nan) if c.pcrlb is None else c.pcrlb
    series = {"t": c.t, "A": c.A, "Jbar": c.Jbar, "pcrlb": pcrlb, "nees": c.nees_series}
    return CellMetrics(scalars, series, missing, c.bootstrap)


# The per-run window reading of the actual objective registers its rows of the table
# (docs/MODEL.md §Metrics / Per-run window objective).
from . import run_window as _run_window  # noqa: E402,F401
