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
    from scipy import stats  # here: importing scipy.stats costs about a second of CPU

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


def paired_effects(base: dict[int, dict], option: dict[int, dict], level: float = 0.95) -> dict:
    """Effect of an option against a baseline, paired by seed (the same beacons and noises):
    per seed the factor ``avg_objective(option) / avg_objective(base)`` and the shift
    ``settling_time_s(option) - settling_time_s(base)``; per effect the median over the
    seeds, its order-statistic interval and coverage (:func:`median_interval`) and ``n``.
    ``base``/``option``: metrics.json dicts by seed."""
    seeds = sorted(set(base) & set(option))
    out = {"seeds": seeds}
    for name, key, op in (("factor", "avg_objective", lambda a, b: a / b),
                          ("shift_s", "settling_time_s", lambda a, b: a - b),
                          ("nees_shift", "nees_mean", lambda a, b: a - b)):
        vals = np.array([op(option[s][key], base[s][key]) for s in seeds
                         if _finite(option[s].get(key)) and _finite(base[s].get(key))])
        lo, hi, cov = median_interval(vals, level)
        out[name] = {"median": float(np.median(vals)) if vals.size else float("nan"),
                     "median_ci": [lo, hi], "coverage": cov, "n": int(vals.size),
                     "values": vals.tolist()}
    return out


def _by_seed(path) -> dict[int, dict]:
    from pathlib import Path

    rows = [json.loads(p.read_text()) for p in sorted(Path(path).rglob("metrics.json"))]
    return {int(r["seed"]): r for r in rows if r.get("seed") is not None}


def main(argv=None) -> int:
    """``python -m analysis.replications BASELINE OPTION...``: the paired effects of each
    option sweep against the baseline sweep (directories analysed by aoa-analyze, one cell
    per seed), as a markdown table."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m analysis.replications", description=main.__doc__)
    p.add_argument("baseline")
    p.add_argument("options", nargs="+")
    args = p.parse_args(argv)
    base = _by_seed(args.baseline)
    print("| option | seeds | runs | factor on avg objective | settling shift, s | NEES shift |")
    print("|---|---|---|---|---|---|")
    for path in args.options:
        opt = _by_seed(path)
        e = paired_effects(base, opt)
        runs = sorted({opt[s].get("runs_used") for s in e["seeds"]})

        def text(x, fmt):
            lo, hi = x["median_ci"]
            return (f"{format(x['median'], fmt)} [{format(lo, fmt)}, {format(hi, fmt)}] "
                    f"({100 * x['coverage']:.1f} %, n={x['n']})")
        print(f"| {path} | {len(e['seeds'])} | {'/'.join(map(str, runs))} | "
              f"{text(e['factor'], '.2f')} | {text(e['shift_s'], '+.0f')} | "
              f"{text(e['nees_shift'], '+.2f')} |")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
