"""Consistency and cost of the estimators (issue 12 "Measured"), calling aoa_ipp.simulate directly.

For each scenario and each estimator (both built from the real conf through
pipeline.precheck / pipeline.build, estimator=ukf|gsukf|pf), one batch of RUNS runs,
LSLA(l=3, m=3), seed 0:

- divergent runs: final-window mean NEES > 100 (analysis.metrics.divergent_runs);
- mean NEES over the whole run and over the final window (of the per-step mean over
  runs), against the 95 % band of the mean of N chi2(3) variables;
- NIS: mean per degree of freedom over every update with a beacon heard (1 when
  consistent), the per-step mean over runs against its 95 % band (all steps hear 3
  beacons in scenarios 1-2), and the fraction of updates above their chi2(dof) 99 %
  bound (1 % when consistent);
- position and heading RMSE over all runs and steps, and over the final window;
- the average actual objective A over the final window with its 95 % bootstrap
  percentile interval (and the log-basic one aoa-analyze reports), with every run and without the divergent ones;
- wall time and process CPU time per run (the whole simulate call divided by the runs),
  and their ratios to the UKF's (the machine is shared: CPU time is the steadier measure):
  the least of ``--repeats`` timed batches, the estimators of a scenario taking turns.

Usage: python bench/estimators.py [--runs 100] [--repeats 5] [--scenarios s1 s2 s3a s3b s5 s4] [--particles 500 1000]
       [--estimators ukf gsukf pf] [--pf-set estimator.bandwidth=0.5 ...] [--out bench/results/estimators.json]
(the UKF is always run first: the time ratios are against it, measured in the same process)

**The table over replications** (``--table DIR``): DIR holds the cells of
``aoa-run -m experiment=estimators`` (every scenario x {ukf, gsukf, pf} x seeds 0-9, through
the replication machinery of Tables 2-3) analysed by ``aoa-analyze DIR``. Per scenario and
estimator, over the seeds whose cell is complete: the share of seeds whose whole-run mean
NEES lies in its 95 % band; the transiently overconfident and the divergent runs of all the
seeds (analysis.metrics.overconfident_runs, divergent_runs) and the runs the truth-free NIS
alarm flags; the median over seeds of NIS/dof, final-window position RMSE and average
objective, each with the order-statistic interval of its median
(analysis.replications.median_interval); CPU time per run relative to the UKF's from
``--timing`` (a measurement of this script's default mode). Writes ``--table-out``
(.json and .md).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from analysis import metrics as A  # noqa: E402
from aoa_ipp.simulate import simulate  # noqa: E402
from pipeline.build import build_estimator, build_planner, build_scenario  # noqa: E402
from pipeline.precheck import precheck  # noqa: E402


def cell_metrics(tr, window_s: float) -> dict:
    t = tr.t
    e = A.errors(tr.truth, tr.estimate)
    q = A.nees(e, tr.covariance)
    n = q.shape[0]
    lo, hi = A.nees_band(n)
    series = np.nanmean(q, axis=0)[1:]  # k = 0 is the prior (the initial draw)
    win = A.final_window(t, window_s)[1:]
    div = A.divergent_runs(q, t, window_s)

    heard = tr.nis_dof > 0
    nis = tr.nis[heard]
    dof = tr.nis_dof[heard]
    nis_series = np.nanmean(np.where(heard, tr.nis, np.nan)[:, 1:], axis=0)
    nis_lo, nis_hi = A.nees_band(n, dof=3)
    all_three = bool(np.all(tr.nis_dof[:, 1:] == 3))

    pos2 = e[..., 0] ** 2 + e[..., 1] ** 2
    fw = A.final_window(t, window_s)
    Ak = A.actual_objective(e)
    avg = float(A.window_mean(Ak, t, window_s))
    boot = A.window_mean(A.bootstrap_objective(e, n_boot=1000), t, window_s)
    keep = ~div
    out = {
        "runs": int(n),
        "divergent_runs": [int(r) for r in tr.run_index[div]],
        "failed_runs": [int(r) for r in tr.run_index[tr.failed_step >= 0]],
        "nees_band_95": [lo, hi],
        "nees_mean_whole": float(np.mean(series)),
        "nees_mean_final_window": float(np.mean(series[win])),
        "nees_whole_in_band": bool(lo <= np.mean(series) <= hi),
        "nees_fraction_of_steps_in_band": float(np.mean((series >= lo) & (series <= hi))),
        "nees_mean_whole_without_divergent": float(np.mean(np.nanmean(q[keep], axis=0)[1:])) if keep.any() else None,
        "nees_median_final_window_per_run": float(np.median(np.nanmean(q[:, fw], axis=1))),
        "nis_mean_per_dof": float(np.mean(nis / dof)),
        "nis_mean": float(np.mean(nis)),
        "nis_dof_mean": float(np.mean(dof)),
        "nis_fraction_above_99": float(np.mean(nis > stats.chi2.ppf(0.99, dof))),
        "nis_series_band_95": [nis_lo, nis_hi] if all_three else None,
        "nis_fraction_of_steps_in_band": (float(np.mean((nis_series >= nis_lo) & (nis_series <= nis_hi)))
                                          if all_three else None),
        "position_rmse_km": float(np.sqrt(np.mean(pos2[:, 1:]))),
        "position_rmse_final_window_km": float(np.sqrt(np.mean(pos2[:, fw]))),
        "heading_rmse_rad": float(np.sqrt(np.mean(e[:, 1:, 2] ** 2))),
        "heading_rmse_final_window_rad": float(np.sqrt(np.mean(e[:, fw, 2] ** 2))),
        "avg_objective": avg,
        # percentile interval, as in the first measurement (bench/results/estimators*.json)
        "avg_objective_ci95": [float(v) for v in np.percentile(boot[np.isfinite(boot)], [2.5, 97.5])],
        "avg_objective_ci95_log_basic": list(A.objective_interval(boot, avg, int(n))),
    }
    if keep.sum() >= A.MIN_RUNS_FOR_A and div.any():
        out["avg_objective_without_divergent"] = float(A.window_mean(A.actual_objective(e[keep]), t, window_s))
    return out


def replicated_table(root, timing=None) -> list[dict]:
    """One row per (scenario, estimator) of the analysed cells under ``root`` (module docstring)."""
    from analysis.load import find_cells
    from analysis.replications import median_interval

    groups: dict = {}
    for cdir in find_cells(root):
        mf, cf = cdir / "metrics.json", cdir / "cell.json"
        if not (mf.is_file() and cf.is_file()):
            continue
        m, c = json.loads(mf.read_text()), json.loads(cf.read_text())
        cfg = c.get("config") or {}
        if m.get("runs_used") != m.get("runs"):
            continue  # an incomplete cell (still running): left out
        key = (cfg["scenario"]["name"], cfg["estimator"]["name"])
        groups.setdefault(key, []).append(m)
    cpu = {}
    for t in timing or []:          # the first file that has a (scenario, estimator) wins
        for cell in t.get("cells", []):
            if cell["estimator"] != "pf" or cell["params"].get("particles") == 1000:
                cpu.setdefault((cell["scenario"], cell["estimator"]), cell["cpu_time_vs_ukf"])
    order = {"s1": 0, "s2": 1, "s3a": 2, "s3b": 3, "s4": 4, "s5": 5}
    est_order = {"ukf": 0, "gsukf": 1, "pf": 2}
    rows = []
    for (scen, est), ms in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0], 9),
                                                                   est_order.get(kv[0][1], 9))):
        def med(key):
            v = np.array([x[key] for x in ms if isinstance(x.get(key), (int, float))], dtype=float)
            if v.size == 0:
                return None
            lo, hi, cov = median_interval(v) if v.size >= 2 else (float("nan"),) * 3
            return {"median": float(np.median(v)), "median_ci": [lo, hi], "coverage": cov, "n": int(v.size)}
        in_band = [x["nees_band"][0] <= x["nees_mean"] <= x["nees_band"][1] for x in ms
                   if x.get("nees_mean") is not None and x.get("nees_band")]
        n_runs = sum(x["runs_used"] for x in ms)
        rows.append({
            "scenario": scen, "estimator": est, "seeds": sorted(x["seed"] for x in ms),
            "runs": n_runs,
            "seeds_in_band": int(sum(in_band)), "seeds_with_nees": len(in_band),
            "nees_mean": med("nees_mean"),
            "overconfident_runs": int(sum(len(x.get("overconfident_runs") or []) for x in ms)),
            "divergent_runs": int(sum(len(x.get("divergent_runs") or []) for x in ms)),
            "nis_alarm_runs": int(sum(len(x.get("nis_alarm_runs") or []) for x in ms)),
            "flagged": {str(x["seed"]): {k: x.get(k) or [] for k in ("overconfident_runs", "divergent_runs")}
                        for x in ms if x.get("overconfident_runs") or x.get("divergent_runs")},
            "nis_per_dof": med("nis_per_dof"),
            "position_rmse_km": med("position_rmse_km"),
            "avg_objective": med("avg_objective"),
            "cpu_time_vs_ukf": cpu.get((scen, est)),
        })
    return rows


def table_markdown(rows) -> str:
    def g(e, fmt):
        if not e:
            return "n/a"
        lo, hi = e["median_ci"]
        iv = "" if not np.isfinite(lo) else f" [{format(lo, fmt)}, {format(hi, fmt)}]"
        return format(e["median"], fmt) + iv
    out = ["| scenario | estimator | seeds (coverage of the intervals) | NEES in band (seeds) | transiently overconfident / divergent runs "
           "(of all) | NIS alarm runs | NIS/dof | position RMSE, final window (km) | avg objective | "
           "CPU time vs UKF |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cpu = "n/a" if r["cpu_time_vs_ukf"] is None else f"{r['cpu_time_vs_ukf']:.2f}"
        cov = (r["nees_mean"] or {}).get("coverage")
        seeds = f"{len(r['seeds'])}" + (f" ({100 * cov:.0f} %)" if cov and np.isfinite(cov) else "")
        out.append(f"| {r['scenario']} | {r['estimator']} | {seeds} | "
                   f"{r['seeds_in_band']}/{r['seeds_with_nees']} | "
                   f"{r['overconfident_runs']} / {r['divergent_runs']} (of {r['runs']}) | "
                   f"{r['nis_alarm_runs']} | {g(r['nis_per_dof'], '.3f')} | "
                   f"{g(r['position_rmse_km'], '.3g')} | {g(r['avg_objective'], '.3g')} | {cpu} |")
    return "\n".join(out) + "\n"


def summary_markdown(rows) -> str:
    """The README's summary of :func:`replicated_table`'s rows: per estimator, the
    (scenario, seed) pairs in band, the transiently overconfident and divergent runs, and
    the range of CPU time against the UKF's over the scenarios."""
    out = ["| estimator | NEES in band, (scenario, seed) pairs | overconfident / divergent runs "
           "| CPU vs UKF |", "|---|---|---|---|"]
    for est in dict.fromkeys(r["estimator"] for r in rows):
        rs = [r for r in rows if r["estimator"] == est]
        cpu = [r["cpu_time_vs_ukf"] for r in rs if r["cpu_time_vs_ukf"] is not None]
        span = ("n/a" if not cpu else "1" if est == "ukf" else
                f"{min(cpu):.1f}-{max(cpu):.1f}" if f"{min(cpu):.1f}" != f"{max(cpu):.1f}"
                else f"{min(cpu):.1f}")
        out.append(f"| `{est}` | {sum(r['seeds_in_band'] for r in rs)}/"
                   f"{sum(r['seeds_with_nees'] for r in rs)} | "
                   f"{sum(r['overconfident_runs'] for r in rs)} / "
                   f"{sum(r['divergent_runs'] for r in rs)} of {sum(r['runs'] for r in rs)} | {span} |")
    return "\n".join(out) + "\n"


#: where --update writes the table (docs/RESULTS.md) and its summary (README.md)
DOCS = {"table": (ROOT / "docs" / "RESULTS.md", "<!-- estimators-table:begin -->",
                  "<!-- estimators-table:end -->"),
        "summary": (ROOT / "README.md", "<!-- estimators-summary:begin -->",
                    "<!-- estimators-summary:end -->")}


def update_docs(rows, docs=None) -> list[Path]:
    """Splice :func:`table_markdown` and :func:`summary_markdown` of ``rows`` into their
    documents (``docs``: :data:`DOCS`'s shape); the paths rewritten."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_report", ROOT / "bench" / "report.py")
    report = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, report)
    spec.loader.exec_module(report)
    changed = []
    for key, (path, begin, end) in (docs or DOCS).items():
        body = (table_markdown if key == "table" else summary_markdown)(rows).rstrip("\n")
        old = path.read_text()
        new = report.splice(old, body, str(path), begin, end)
        if new != old:
            path.write_text(new)
            changed.append(path)
    return changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenarios", nargs="+", default=["s1", "s2", "s3a", "s3b", "s5", "s4"])
    ap.add_argument("--particles", nargs="*", type=int, default=[500, 1000])
    ap.add_argument("--estimators", nargs="+", default=["ukf", "gsukf", "pf"],
                    choices=["ukf", "gsukf", "pf"])
    ap.add_argument("--pf-set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides of the particle filter's cells (estimator.bandwidth=0.5)")
    ap.add_argument("--repeats", type=int, default=5, help="timed batches of each estimator, "
                    "taking turns; the least time is reported")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "estimators.json"))
    ap.add_argument("--table", metavar="DIR", help="the table over replications of the analysed "
                    "cells of experiment=estimators under DIR (module docstring); runs nothing")
    ap.add_argument("--timing", nargs="+", default=[str(ROOT / "bench" / "results" / f) for f in (
                        "estimators_timing.json", "estimators.json", "estimators_s3_s5.json")],
                    help="CPU times for --table (this script's default mode), the first file "
                         "with a scenario and estimator wins")
    ap.add_argument("--table-out", default=str(ROOT / "bench" / "results" / "estimators_table"),
                    help="--table writes this .json and .md")
    ap.add_argument("--update", action="store_true", help="with --table: rewrite the table "
                    "in docs/RESULTS.md and its summary in README.md")
    args = ap.parse_args(argv)
    if args.table:
        timing = [json.loads(Path(f).read_text()) for f in args.timing if Path(f).is_file()]
        rows = replicated_table(args.table, timing)
        if not rows:
            print(f"bench/estimators.py: {args.table}: no analysed complete cell (run aoa-analyze "
                  "first)", file=sys.stderr)
            return 1
        md = table_markdown(rows)
        out = Path(args.table_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps({"root": str(args.table), "rows": rows},
                                                       indent=1) + "\n")
        out.with_suffix(".md").write_text(md)
        print(md, end="")
        print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.md')}")
        if args.update:
            for path in update_docs(rows):
                print(f"rewrote {path}")
        return 0

    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "numpy": np.__version__},
              "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
              "planner": "lsla l=3 m=3", "runs": args.runs, "seed": args.seed, "cells": []}
    for name in args.scenarios:
        base = [f"scenario={name}", "planner=lsla", "planner.l=3", "planner.m=3"]
        choices = [["estimator=ukf"]] + ([["estimator=gsukf"]] if "gsukf" in args.estimators else [])
        if "pf" in args.estimators:
            choices += [["estimator=pf", f"estimator.particles={m}", *args.pf_set]
                        for m in args.particles]
        built = []
        for choice in choices:
            (cfg,) = precheck(base + choice)
            scenario, planner, est = build_scenario(cfg), build_planner(cfg), build_estimator(cfg)
            simulate(scenario, planner, est, args.seed, [0])  # compile and warm up
            built.append({"cfg": cfg, "sim": (scenario, planner, est), "wall": [], "cpu": []})
        # the estimators of a scenario take turns, and each keeps its least time: the
        # machine is shared, and what it adds is never less than nothing
        for _ in range(args.repeats):
            for b in built:
                t0, c0 = time.perf_counter(), time.process_time()
                b["trace"] = simulate(*b["sim"], args.seed, range(args.runs))
                b["wall"].append((time.perf_counter() - t0) / args.runs)
                b["cpu"].append((time.process_time() - c0) / args.runs)
        ukf_time = (min(built[0]["wall"]), min(built[0]["cpu"]))
        for b in built:
            cfg, tr, cpus = b["cfg"], b["trace"], b["cpu"]
            window_s = float(cfg["scenario"]["window_s"])
            est_name, params = cfg["estimator"]["name"], dict(cfg["estimator"])
            wall, cpu = min(b["wall"]), min(cpus)
            cell = {"scenario": name, "estimator": est_name, "params": params,
                    "wall_time_per_run_s": wall, "wall_time_vs_ukf": wall / ukf_time[0],
                    "cpu_time_per_run_s": cpu, "cpu_time_vs_ukf": cpu / ukf_time[1],
                    "repeats": args.repeats, "cpu_time_per_run_s_all": cpus}
            cell.update(cell_metrics(tr, window_s))
            result["cells"].append(cell)
            print(json.dumps({k: cell[k] for k in ("scenario", "estimator", "wall_time_per_run_s",
                                                   "divergent_runs", "nees_mean_whole",
                                                   "nees_mean_final_window", "nis_mean_per_dof")}
                             | {"M": params.get("particles")}), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
