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
  and their ratios to the UKF's (the machine is shared: CPU time is the steadier measure).

Usage: python bench/estimators.py [--runs 100] [--scenarios s1 s2 s3a s3b s5 s4] [--particles 500 1000]
       [--estimators ukf gsukf pf] [--pf-set estimator.bandwidth=0.5 ...] [--out bench/results/estimators.json]
(the UKF is always run first: the time ratios are against it, measured in the same process)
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
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "estimators.json"))
    args = ap.parse_args(argv)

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
        ukf_time = None
        for choice in choices:
            (cfg,) = precheck(base + choice)
            scenario, planner, est = build_scenario(cfg), build_planner(cfg), build_estimator(cfg)
            window_s = float(cfg["scenario"]["window_s"])
            est_name, params = cfg["estimator"]["name"], dict(cfg["estimator"])
            simulate(scenario, planner, est, args.seed, [0])  # compile and warm up
            t0, c0 = time.perf_counter(), time.process_time()
            tr = simulate(scenario, planner, est, args.seed, range(args.runs))
            wall = (time.perf_counter() - t0) / args.runs
            cpu = (time.process_time() - c0) / args.runs
            ukf_time = (wall, cpu) if est_name == "ukf" else ukf_time
            cell = {"scenario": name, "estimator": est_name, "params": params,
                    "wall_time_per_run_s": wall, "wall_time_vs_ukf": wall / ukf_time[0],
                    "cpu_time_per_run_s": cpu, "cpu_time_vs_ukf": cpu / ukf_time[1]}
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
