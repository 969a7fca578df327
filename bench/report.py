"""Render bench/results/bench.json as the README's performance table (against the targets)."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def _ms(s):
    return f"{1e3 * s:.2f} ms"


def markdown(result: dict) -> str:
    lines = ["| measure | target | measured | verdict |", "|---|---|---|---|"]
    lat = {(r["l"], r["m"]): r for r in result.get("lsla_latency", [])}
    if (4, 7) in lat:
        r = lat[(4, 7)]
        lines.append(f"| LSLA l=4, m=7 decision, one vehicle (median, p25-p75) | <= 3 ms | "
                     f"{_ms(r['median_s'])} ({_ms(r['p25_s'])}-{_ms(r['p75_s'])}) | "
                     f"{'met' if r['median_s'] <= 3e-3 else 'missed'} |")
    for r in result.get("filterpy_comparison", []):
        target = ">= 300x" if (r["l"], r["m"]) == (4, 7) else "-"
        verdict = ("met" if r["speedup_vs_filterpy"] >= 300 else "missed") if target != "-" else "-"
        lines.append(f"| speed-up vs node-by-node filterpy, l={r['l']}, m={r['m']} "
                     f"(filterpy {_ms(r['filterpy_median_s'])}, ours {_ms(r['ours_median_s'])}, "
                     f"numpy backend {_ms(r['numpy_backend_median_s'])}; same turn rate: {r['same_turn_rate']}) | "
                     f"{target} | {r['speedup_vs_filterpy']:.0f}x | {verdict} |")
    for r in result.get("batched", []):
        lines.append(f"| batched throughput, l={r['l']}, m={r['m']}, {r['runs']} runs | - | "
                     f"{r['node_evaluations_per_s']:.3g} node evaluations/s | - |")
    sw = result.get("sweep")
    if sw:
        total = sw["wall_total_s"]
        lines.append(f"| full Tables 2-3 sweep ({sw['runs']} runs x 20 cells) + analysis, wall | <= 300 s | "
                     f"{total:.0f} s (run {sw['wall_run_s']:.0f} s, analysis {sw['wall_analysis_s']:.0f} s) | "
                     f"{'met' if total <= 300 else 'missed'} |")
        if sw.get("writing_fraction_of_total") is not None:
            f = sw["writing_fraction_of_total"]
            lines.append(f"| MCAP writing share of the sweep | <= 15 % | {100 * f:.1f} % | "
                         f"{'met' if f <= 0.15 else 'missed'} |")
        peak = max(sw["peak_rss_run_bytes"], sw["peak_rss_analysis_bytes"]) / 2**30
        lines.append(f"| peak memory (RSS of all processes) | <= 2 GiB | {peak:.2f} GiB | "
                     f"{'met' if peak <= 2 else 'missed'} |")
    sp = result.get("sweep_speed")
    if sp and sp.get("cpu_s_per_run", {}).get("new"):
        c, x = sp["cpu_s_per_run"], sp["speedup_cpu"]
        fraction = f"runs 0-{sp['runs_per_cell'] - 1} of each cell" + (
            f", {' '.join(sp['overrides'])}" if sp.get("overrides") else "")
        lines.append(f"| sweep CPU per run, old ({sp['baseline_commit']}, batches of "
                     f"{sp['batch_size']['old']}) vs new (batches of {sp['batch_size']['new']}); "
                     f"{fraction} | >= 2x | {1e3 * c['old']['median']:.1f} ms -> "
                     f"{1e3 * c['new']['median']:.1f} ms: {x['median']:.2f}x (cells "
                     f"{sp['speedup_cpu_per_cell']['p25']:.2f}x-{sp['speedup_cpu_per_cell']['p75']:.2f}x) | "
                     f"{'met' if x['median'] >= 2 else 'missed'} |")
        proj = sp.get("projected_reps10_simulation_s_on_2_cores")
        if isinstance(proj, dict):
            lines.append(f"| `make sweep REPS=10` simulation + writing on 2 cores, projected from "
                         f"the new CPU per run (this load) | <= 15 min | {proj['new'] / 60:.1f} min "
                         f"(old {proj['old'] / 60:.1f} min), analysis not included | "
                         f"{'met' if proj['new'] <= 900 else 'missed'} |")
    rp = result.get("replications")
    if rp:
        how = ("measured (`python bench/bench.py --only replications --reps "
               f"{rp['reps']}`, runs and analysis)" if rp.get("measured_reps") == rp["reps"]
               else f"projected: {rp['reps']} x the sweep above" if rp.get("measured_reps", 1) == 1
               else f"projected from a measured sweep of {rp['measured_reps']} replications")
        lines.append(f"| `make sweep REPS={rp['reps']}` on {rp['cores']} cores, {how} | "
                     f"<= {rp['target_s'] / 60:.0f} min | {rp['projected_s'] / 60:.1f} min | "
                     f"{'met' if rp['projected_s'] <= rp['target_s'] else 'missed'} |")
        lines.append(f"| the same, its LSLA look-ahead alone: {rp['node_evaluations']:.3g} node evaluations at "
                     f"{rp['node_evaluations_per_s']:.3g}/s over {rp['cores']} cores (l=4, m=7 batched, the fastest per node: a lower bound) | "
                     f"<= {rp['target_s'] / 60:.0f} min | {rp['kernel_bound_s'] / 60:.1f} min | "
                     f"{'met' if rp['kernel_bound_s'] <= rp['target_s'] else 'missed'} |")
    for r in (result.get("deep") or {}).get("rows", []):
        if r["planner"] == "lsla":
            continue
        lines.append(f"| {r['planner']} decision at its defaults, one vehicle (median, p95; "
                     f"{r['nodes_per_decision']:.0f} node evaluations) | <= 20 ms | "
                     f"{_ms(r['median_s'])}, {_ms(r['p95_s'])} | "
                     f"{'met' if r['p95_s'] <= 20e-3 else 'missed'} |")
    an = result.get("analysis_speed")
    if an:
        rd, a = an["reading"], an["analysis"]
        ms = rd["ms_per_file"]
        lines.append(f"| `read_run` per file of a 100-run cell (median, min-max; Python record scan "
                     f"{ms['read, python scan']['median']:.2f} ms, x{rd['speedup']['read']:.2f}) | - | "
                     f"{ms['read']['median']:.2f} ms ({ms['read']['min']:.2f}-{ms['read']['max']:.2f}) | - |")
        for kind in ("no figures", "figures"):
            new, old = a["cpu_s"][f"new, {kind}"], a["cpu_s"][f"old, {kind}"]
            lines.append(f"| `aoa-analyze` CPU of a {a['runs']}-run cell, {kind} (median, min-max; "
                         f"old {a['baseline']} {old['median_s']:.2f} s, x{a['speedup'][kind]:.2f}; "
                         f"outputs identical: {a['outputs_identical']}) | <= 1 s | "
                         f"{new['median_s']:.2f} s ({new['min_s']:.2f}-{new['max_s']:.2f}) | "
                         f"{'met' if new['median_s'] <= 1.0 else 'missed'} |")
            warm = a["cpu_s"].get(f"new, {kind}, warm process")
            if warm:
                old = a["cpu_s"][f"old, {kind}, warm process"]
                lines.append(f"| the same, one more cell in a process that analysed one (a sweep's "
                             f"worker; old {old['median_s']:.2f} s, x{a['speedup'][kind + ', warm process']:.2f}) | - | "
                             f"{warm['median_s']:.2f} s ({warm['min_s']:.2f}-{warm['max_s']:.2f}) | - |")
    rig = result.get("rig", [])
    if rig:
        lines.append("")
        lines.append("RIG replan time per vehicle (median): " + ", ".join(
            f"r_near={r['r_near']:g} n={r['n_samples']}: {_ms(r['median_s'])}" for r in rig))
    return "\n".join(lines)


if __name__ == "__main__":
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "results" / "bench.json"
    print(markdown(json.loads(path.read_text())))
