"""Independent replications: cells that differ only in ``seed`` (docs/MODEL.md §Metrics / Intervals).

Every cell of one seed shares run i's beacons and noises with the other cells (common
random numbers), so one sweep is one draw of the experiment. A sweep over ``seed``
(``seed=0,1,...``) repeats it independently; this module groups the cells of such a sweep
and gives, per group and per metric, the median over the replications, its interquartile
range and a distribution-free interval for the median, beside the within-replication
interval (over runs) that each cell reports.

The interval for the median of ``n`` replications is the pair of order statistics
``[x_(j), x_(n+1-j)]`` with the largest ``j`` whose coverage
``P(j <= B <= n - j)``, ``B ~ Binomial(n, 1/2)``, is at least ``level`` (exact for any
continuous distribution). Below 6 replications no pair reaches 95 %; the interval is then
``[min, max]`` and its coverage (e.g. 93.75 % for 5) is reported with it.
"""
from __future__ import annotations

import json
import math

import numpy as np
from scipy import stats

from .load import SCIENCE_KEYS
from .metrics import METRICS, metrics_in

#: The within-replication (over runs) interval of a metric, where the table has one.
WITHIN_INTERVAL = {"avg_objective": "avg_objective_ci", "settling_time_s": "settling_time_ci"}


def median_interval(values, level: float = 0.95) -> tuple[float, float, float]:
    """Order-statistic interval for the median of ``values`` (n,) -> (lo, hi, coverage).

    ``lo = x_(j)``, ``hi = x_(n+1-j)`` (1-based order statistics) with the largest ``j``
    such that ``1 - 2 P(B <= j - 1) >= level``, ``B ~ Binomial(n, 1/2)``; if even ``j = 1``
    falls short, ``[x_(1), x_(n)]`` with its coverage ``1 - 2^(1-n)``. NaN for n < 2.
    """
    x = np.sort(np.asarray(values, dtype=float))
    n = x.size
    if n < 2:
        return float("nan"), float("nan"), float("nan")
    j = np.arange(1, n // 2 + 1)
    coverage = 1.0 - 2.0 * stats.binom.cdf(j - 1, n, 0.5)
    ok = np.flatnonzero(coverage >= level - 1e-12)
    i = int(ok[-1]) if ok.size else 0
    return float(x[j[i] - 1]), float(x[n - j[i]]), float(coverage[i])


def replication_key(config: dict) -> str:
    """What the cells of one group share: the science sections of the config (scenario,
    planner, estimator), as canonical JSON; the seed, the runner and ``out`` stay out."""
    return json.dumps({k: (config or {}).get(k) for k in SCIENCE_KEYS}, sort_keys=True)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def summarize_group(rows: list[dict], level: float = 0.95) -> dict:
    """One group's replicated values from its cells' metrics.json dicts.

    Per ``value`` metric of the table's main group: ``{"median", "q25", "q75", "median_ci"
    [lo, hi], "coverage", "n"}`` over the replications where it is finite, and, where the
    metric has a within-replication interval, ``"within_ci"``: the medians of its ends over
    the replications. Metrics finite in fewer than 2 replications are left out.
    """
    out = {"seeds": sorted(r.get("seed") for r in rows if r.get("seed") is not None),
           "replications": len(rows), "metrics": {}}
    for metric in metrics_in("main"):
        if metric.kind != "value":
            continue
        vals = np.array([r[metric.key] for r in rows if _finite(r.get(metric.key))])
        if vals.size < 2:
            continue
        lo, hi, cov = median_interval(vals, level)
        q25, med, q75 = np.percentile(vals, [25, 50, 75])
        entry = {"median": float(med), "q25": float(q25), "q75": float(q75),
                 "median_ci": [lo, hi], "coverage": cov, "n": int(vals.size)}
        within = [r.get(WITHIN_INTERVAL.get(metric.key)) for r in rows]
        within = np.array([w for w in within if isinstance(w, list) and len(w) == 2
                           and all(_finite(v) for v in w)])
        if within.size:
            entry["within_ci"] = [float(v) for v in np.median(within, axis=0)]
        out["metrics"][metric.key] = entry
    return out


def group_cells(results: list[tuple[str, dict, str]]) -> list[tuple[list[str], list[dict]]]:
    """Groups of cells that differ only in seed: ``results`` holds (cell path, metrics
    dict, replication key); returns [(paths, rows)] in first-seen order, groups of one too."""
    groups: dict[str, tuple[list, list]] = {}
    for rel, m, key in results:
        paths, rows = groups.setdefault(key, ([], []))
        paths.append(rel)
        rows.append(m)
    return list(groups.values())


def replicated_row(rows: list[dict], level: float = 0.95) -> dict:
    """A metrics dict standing for the whole group in Tables 2-3: each replicated metric's
    value is the median over the replications and its interval the median's interval
    (``<key>_ci``); ``replications`` the count, ``runs_used`` the runs of one replication
    (the most common count)."""
    base = dict(rows[0])
    s = summarize_group(rows, level)
    runs = [r.get("runs_used") for r in rows]
    base["runs_used"] = max(set(runs), key=runs.count)
    base["replications"] = len(rows)
    base["missing"] = {}
    for key, ci_key in WITHIN_INTERVAL.items():
        e = s["metrics"].get(key)
        base[key] = e["median"] if e else None
        base[ci_key] = e["median_ci"] if e else None
        if not e:
            base["missing"][key] = "finite in fewer than 2 replications"
    return base


def csv_columns() -> list[str]:
    """replications.csv header: the group, then per replicated metric its columns."""
    cols = ["cells", "label", "scenario", "planner", "replications", "seeds", "runs"]
    for metric in metrics_in("main"):
        if metric.kind != "value":
            continue
        k = metric.key
        cols += [f"{k}_median", f"{k}_q25", f"{k}_q75", f"{k}_median_low", f"{k}_median_high",
                 f"{k}_coverage"]
        if k in WITHIN_INTERVAL:
            cols += [f"{k}_within_low", f"{k}_within_high"]
    return cols


def csv_row(paths: list[str], rows: list[dict], summary: dict) -> list:
    """One replications.csv row of a group (empty cells where a metric is left out)."""
    runs = sorted({r.get("runs_used") for r in rows})
    row = [" ".join(paths), rows[0].get("label"), rows[0].get("scenario"),
           rows[0].get("planner"), summary["replications"],
           " ".join(str(s) for s in summary["seeds"]), " ".join(str(r) for r in runs)]
    for metric in metrics_in("main"):
        if metric.kind != "value":
            continue
        e = summary["metrics"].get(metric.key)
        vals = [None] * 6 if e is None else [e["median"], e["q25"], e["q75"], *e["median_ci"],
                                             e["coverage"]]
        if metric.key in WITHIN_INTERVAL:
            vals += (e or {}).get("within_ci") or [None, None]
        row += vals
    return row


def terminal_line(rows: list[dict], summary: dict) -> str:
    """One line per group: the median with its IQR and interval for the table's brief metrics."""
    parts = []
    for key, metric in METRICS.items():
        e = summary["metrics"].get(key)
        if not metric.brief or e is None:
            continue
        f = metric.format
        within = e.get("within_ci")
        text = (f"{f(e['median'])} (IQR {f(e['q25'])}-{f(e['q75'])}, median in "
                f"[{f(e['median_ci'][0])}, {f(e['median_ci'][1])}] {100 * e['coverage']:.1f} %")
        if within:
            text += f"; within a replication [{f(within[0])}, {f(within[1])}]"
        parts.append(metric.brief.format(text + ")"))
    return (f"{rows[0].get('label')}: {summary['replications']} replications (seeds "
            f"{', '.join(str(s) for s in summary['seeds'])}): " + ", ".join(parts))
