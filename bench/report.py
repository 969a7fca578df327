"""Render ``bench/results/bench.json`` as performance tables (against the targets).

    python bench/report.py                 # every row, with the date and load of each
    python bench/report.py --update        # rewrite the tables of README.md and docs/PERFORMANCE.md
    python bench/report.py --check         # exit 1 when either differs from bench.json

README.md holds the rows with a target of one date (the most recent in bench.json), so that
its numbers were measured on the same host on the same day, met or missed, each by a short
name and its headline number; docs/PERFORMANCE.md holds every row with its details and the
date and load average it was measured at. Both tables sit between the marker comments
``<!-- bench-table:begin -->`` and ``<!-- bench-table:end -->`` and are written only here.

A section's date and load come from ``bench.json``: the section's own ``measured`` and
``load_average`` (``deep``, ``sweep_speed``, ``replications``), else ``dates[section]``, else
the file's ``started`` (the run of ``make bench`` that wrote the section).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH_JSON = ROOT / "bench" / "results" / "bench.json"
README = ROOT / "README.md"
PERFORMANCE = ROOT / "docs" / "PERFORMANCE.md"
BEGIN, END = "<!-- bench-table:begin -->", "<!-- bench-table:end -->"


@dataclass(frozen=True)
class Row:
    section: str
    measure: str
    target: str
    measured: str
    verdict: str
    #: False for a row only docs/PERFORMANCE.md shows (a detail of the row above it)
    readme: bool = True
    #: README's shorter name of the measure (the full one, with its details, is in
    #: docs/PERFORMANCE.md); None: the same
    short: str | None = None


def _ms(s):
    return f"{1e3 * s:.2f} ms"


def _verdict(ok: bool) -> str:
    return "met" if ok else "missed"


def _outputs(a: dict, kind: str) -> str:
    """How the analysis outputs of the new code compare with the baseline's."""
    differing = (a.get("outputs_differing") or {}).get(kind)
    if differing is None:
        return f"outputs identical: {a['outputs_identical']}"
    if not differing:
        return "outputs identical: True"
    d = a.get("metrics_json_difference") or {}
    others = [f for f in differing if f != "metrics.json"]
    what = ", ".join(others) + (" differs" if len(others) == 1 else " differ")
    metrics = (f"metrics.json: {', '.join(d.get('changed', [])) or 'no value'} changed, "
               f"{len(d.get('new', []))} new keys" if "metrics.json" in differing else "")
    return "; ".join(x for x in (what if others else "", metrics) if x) + \
        " (results changed since the baseline)"


def rows(result: dict) -> list[Row]:
    """Every row of the performance table, in a reader's order: one decision, many decisions
    together, the sweep, its replications, the deep planners."""
    out = []
    lat = {(r["l"], r["m"]): r for r in result.get("lsla_latency", [])}
    if (4, 7) in lat:
        r = lat[(4, 7)]
        out.append(Row("lsla_latency", "LSLA l=4, m=7 decision, one vehicle (median, p25-p75)",
                       "<= 3 ms", f"{_ms(r['median_s'])} ({_ms(r['p25_s'])}-{_ms(r['p75_s'])})",
                       _verdict(r["median_s"] <= 3e-3)))
    for r in result.get("filterpy_comparison", []):
        target = ">= 300x" if (r["l"], r["m"]) == (4, 7) else "-"
        out.append(Row("filterpy_comparison",
                       f"speed-up vs node-by-node filterpy, l={r['l']}, m={r['m']} (filterpy "
                       f"{_ms(r['filterpy_median_s'])}, ours {_ms(r['ours_median_s'])}, numpy "
                       f"backend {_ms(r['numpy_backend_median_s'])}; same turn rate: "
                       f"{r['same_turn_rate']})", target, f"{r['speedup_vs_filterpy']:.0f}x",
                       _verdict(r["speedup_vs_filterpy"] >= 300) if target != "-" else "-",
                       short=f"speed-up vs node-by-node filterpy, l={r['l']}, m={r['m']}"))
    for r in result.get("rig", []):
        if r["n_samples"] == 81:
            out.append(Row("rig", f"RIG replan, r_near={r['r_near']:g} km, {r['n_samples']} "
                           "samples, one vehicle (median)", "-", _ms(r["median_s"]), "-"))
    for r in (result.get("deep") or {}).get("rows", []):
        if r["planner"] == "lsla":
            out.append(Row("deep", "LSLA l=3, m=3 decision, one vehicle (median, p95; "
                           f"{r['nodes_per_decision']:.0f} node evaluations)", "-",
                           f"{_ms(r['median_s'])}, {_ms(r['p95_s'])}", "-"))
        else:
            out.append(Row("deep", f"{r['planner']} decision at its defaults, one vehicle "
                           f"(median, p95; {r['nodes_per_decision']:.0f} node evaluations)",
                           "<= 20 ms", f"{_ms(r['median_s'])}, {_ms(r['p95_s'])}",
                           _verdict(r["p95_s"] <= 20e-3)))
    eng = result.get("engine")
    if eng:
        leaf, roof = eng["leaf_level"], eng["roofline"]
        ns = leaf["ns_per_node"]
        exact = (f"planner.exact=true {ns['engine_exact']:.0f} ns, x{leaf['speedup_of_the_atan2']:.2f}; "
                 if "engine_exact" in ns else "")
        out.append(Row("engine", f"look-ahead engine, LSLA l=4, m=7 leaf level, {leaf['vehicles']} "
                       f"vehicles deciding together, per node ({exact}slow path "
                       f"{ns['slow_path']:.0f} ns, x{leaf['speedup']:.2f}; exact path bit-identical: "
                       f"{leaf['bit_identical']})",
                       "<= 200 ns", f"{ns['engine']:.0f} ns", _verdict(ns["engine"] <= 200),
                       short=f"look-ahead engine, LSLA l=4, m=7 leaf level, {leaf['vehicles']} "
                             "vehicles together, per node"))
        if roof.get("floor_ns_per_node"):
            out.append(Row("engine", f"the same against the floor: {roof['flops_per_node']['total']:.0f} "
                           f"flops per node at {roof['flops_per_cycle']} flops/cycle and "
                           f"{roof['clock_ghz']:.2f} GHz = {roof['floor_ns_per_node']:.0f} ns (bench/engine.py)",
                           "-", f"{roof['ratio_to_floor']:.0f}x the floor", "-", readme=False))
        ag = result.get("engine_against")
        if ag:
            cases = "; ".join(f"{r['case']}: {r['ns_per_node']['before']:.0f} -> "
                              f"{r['ns_per_node']['engine']:.0f} ns, x{r['speedup']:.2f}"
                              for r in ag["rows"])
            out.append(Row("engine_against", f"the engine against revision {ag['revision']}'s, side by side "
                           f"({cases}; the same bits: {all(r['same_bits'] for r in ag['rows'])})",
                           "-", f"x{ag['rows'][0]['speedup']:.2f}", "-"))
        for r in eng["decisions"]:
            if r["case"] == "one vehicle":
                ms = r["ms_per_decision"]
                exact = f"planner.exact=true {ms['engine_exact']:.2f} ms; " if "engine_exact" in ms else ""
                out.append(Row("engine", f"LSLA l=4, m=7 decision, one vehicle, engine ({exact}slow "
                               f"path {ms['slow_path']:.2f} ms, x{r['speedup']:.2f}; same decision: "
                               f"{r['same_decision']})", "<= 0.6 ms", f"{ms['engine']:.2f} ms",
                               _verdict(ms["engine"] <= 0.6),
                               short="LSLA l=4, m=7 decision, one vehicle, engine"))
        for r in eng.get("deep", []):
            ms = r["ms_per_decision"]
            out.append(Row("engine", f"{r['planner']} decision at its defaults, one vehicle, engine "
                           f"(slow path {ms['slow_path']:.2f} ms, x{r['speedup']:.2f}; same "
                           f"decisions: {r['same_decisions']})", "<= 1.5 ms", f"{ms['engine']:.2f} ms",
                           _verdict(ms["engine"] <= 1.5),
                           short=f"{r['planner']} decision at its defaults, one vehicle"))
    an = result.get("analysis_speed")
    if an:
        rd, a = an["reading"], an["analysis"]
        ms = rd["ms_per_file"]
        out.append(Row("analysis_speed", "`read_run` per file of a 100-run cell (median, min-max; "
                       f"Python record scan {ms['read, python scan']['median']:.2f} ms, "
                       f"x{rd['speedup']['read']:.2f})", "-",
                       f"{ms['read']['median']:.2f} ms ({ms['read']['min']:.2f}-{ms['read']['max']:.2f})", "-"))
        for kind in ("no figures", "figures"):
            new, old = a["cpu_s"][f"new, {kind}"], a["cpu_s"][f"old, {kind}"]
            out.append(Row("analysis_speed", f"`aoa-analyze` CPU of a {a['runs']}-run cell, {kind} "
                           f"(median, min-max; code of {a['baseline']} {old['median_s']:.2f} s, "
                           f"x{a['speedup'][kind]:.2f}; {_outputs(a, kind)})",
                           "<= 1 s", f"{new['median_s']:.2f} s ({new['min_s']:.2f}-{new['max_s']:.2f})",
                           _verdict(new["median_s"] <= 1.0),
                           short=f"`aoa-analyze` CPU of a {a['runs']}-run cell in a new process, "
                                 f"{kind}"))
            warm = a["cpu_s"].get(f"new, {kind}, warm process")
            if warm:
                old = a["cpu_s"][f"old, {kind}, warm process"]
                out.append(Row("analysis_speed", f"the same, one more cell in a process that analysed "
                               f"one (a sweep's worker; code of {a['baseline']} {old['median_s']:.2f} s, "
                               f"x{a['speedup'][kind + ', warm process']:.2f})", "-",
                               f"{warm['median_s']:.2f} s ({warm['min_s']:.2f}-{warm['max_s']:.2f})", "-"))
        fixed = a["cpu_s"].get("new, fixed cost of a process")  # bench/analysis_speed.py
        if fixed:
            out.append(Row("analysis_speed", "the fixed cost of any new `aoa-analyze` process: "
                           "Python, numpy, scipy.special and one run file read by the compiled "
                           "reader (median, min-max)", "-",
                           f"{fixed['median_s']:.2f} s ({fixed['min_s']:.2f}-{fixed['max_s']:.2f})",
                           "-"))
    for r in (result.get("rl_env") or {}).get("rows", []):
        out.append(Row("rl_env", f"Gymnasium vector environment, scenario 1, N = {r['n']}: native "
                       f"(SyncVectorEnv of {r['n']} copies {r['sync']['steps_per_s']:.0f} steps/s)",
                       ">= 50x SyncVectorEnv" if r["n"] == 1024 else "-",
                       f"{r['native']['steps_per_s']:.0f} steps/s, x{r['speedup']:.1f}",
                       _verdict(r["speedup"] >= 50) if r["n"] == 1024 else "-"))
    for r in result.get("batched", []):
        out.append(Row("batched", f"batched look-ahead, l={r['l']}, m={r['m']}, {r['runs']} runs "
                       "deciding together", "-",
                       f"{r['node_evaluations_per_s']:.3g} node evaluations/s", "-"))
    sw = result.get("sweep")
    if sw:
        total = sw["wall_total_s"]
        out.append(Row("sweep", f"`make sweep`: Tables 2-3 ({sw['runs']} runs x {sw['cells']} "
                       "cells) and their analysis, wall", "<= 90 s",
                       f"{total:.0f} s (runs {sw['wall_run_s']:.0f} s, analysis "
                       f"{sw['wall_analysis_s']:.0f} s)", _verdict(total <= 90)))
        if sw.get("writing_fraction_of_total") is not None:
            f = sw["writing_fraction_of_total"]
            out.append(Row("sweep", "MCAP writing, share of the sweep's wall time", "<= 15 %",
                           f"{100 * f:.1f} %", _verdict(f <= 0.15)))
        peak = max(sw["peak_rss_run_bytes"], sw["peak_rss_analysis_bytes"]) / 2**30
        out.append(Row("sweep", "peak memory of the sweep (RSS of all processes)", "<= 2 GiB",
                       f"{peak:.2f} GiB", _verdict(peak <= 2)))
    sp = result.get("sweep_speed")
    if sp and sp.get("cpu_s_per_run", {}).get("new"):
        c, x = sp["cpu_s_per_run"], sp["speedup_cpu"]
        fraction = f"runs 0-{sp['runs_per_cell'] - 1} of each cell" + (
            f", {' '.join(sp['overrides'])}" if sp.get("overrides") else "")
        out.append(Row("sweep_speed", f"sweep CPU per run, code of {sp['baseline_commit']} "
                       f"(batches of {sp['batch_size']['old']}) against {sp['new_commit']} "
                       f"(batches of {sp['batch_size']['new']}); {fraction}", ">= 2x",
                       f"{1e3 * c['old']['median']:.1f} ms -> {1e3 * c['new']['median']:.1f} ms: "
                       f"{x['median']:.2f}x (cells {sp['speedup_cpu_per_cell']['p25']:.2f}x-"
                       f"{sp['speedup_cpu_per_cell']['p75']:.2f}x)", _verdict(x["median"] >= 2)))
    rp = result.get("replications")
    if rp:
        how = ("measured: the real console scripts, runs and analysis"
               if rp.get("measured_reps") == rp["reps"]
               else f"projected: {rp['reps']} x the sweep above" if rp.get("measured_reps", 1) == 1
               else f"projected from a measured sweep of {rp['measured_reps']} replications")
        out.append(Row("replications", f"`make sweep REPLICATIONS={rp['reps']}` on "
                       f"{rp['cores']} cores, {how}", f"<= {rp['target_s'] / 60:.0f} min",
                       f"{rp['projected_s'] / 60:.1f} min",
                       _verdict(rp["projected_s"] <= rp["target_s"])))
        out.append(Row("replications", "the same, its LSLA look-ahead alone: "
                       f"{rp['node_evaluations']:.3g} node evaluations at "
                       f"{rp['node_evaluations_per_s']:.3g}/s over {rp['cores']} cores (a lower "
                       "bound)", f"<= {rp['target_s'] / 60:.0f} min",
                       f"{rp['kernel_bound_s'] / 60:.1f} min",
                       _verdict(rp["kernel_bound_s"] <= rp["target_s"]), readme=False))
    lb = result.get("leaderboard")
    if lb:
        band = lb.get("load_average_while_running")
        spread = f", load {band['min']:.1f}-{band['max']:.1f} while it ran" if band else ""
        out.append(Row("leaderboard", f"`make leaderboard` ({lb['cells']} cells x {lb['runs']} runs, "
                       "analysis, document), wall", "<= 60 min",
                       f"{lb['wall_s'] / 60:.1f} min ({lb['runs_computed']} runs{spread})",
                       _verdict(lb["wall_s"] <= 3600)))
    ci = result.get("ci")
    if ci and ci.get("complete"):
        out.extend(ci_rows(ci))
    return out


def ci_rows(ci: dict) -> list[Row]:
    """`.ci/run` and `make test` on a fresh clone, and `make test` again (bench/ci_speed.py)."""
    steps = {s["step"]: s for s in ci["steps"]}
    fresh, check, again = (steps["make test, fresh clone"], steps["make check"],
                           steps["make test, again"])

    def load(*ss):
        lo, hi = min(s["load_average"]["min"] for s in ss), max(s["load_average"]["max"] for s in ss)
        return f"load {lo:.1f}-{hi:.1f} while it ran"

    def pytest(s):
        return f"pytest {s['pytest_s'] / 60:.1f} min, " if s.get("pytest_s") else ""

    cpus = ci.get("cpus") or 1

    def work(s):
        # CPU seconds over the cores: the least wall time that work can take (ci_speed.py)
        cpu = s.get("cpu_s")
        return (f"{cpu:,.0f} CPU-s, at least {cpu / cpus / 60:.1f} min on {cpus} cores; "
                if cpu else "")

    rev = ci["rev"][:7]
    return [
        Row("ci", f"`.ci/run` on a fresh clone of {rev} (`make test`, then `make check`), wall",
            "<= 10 min", f"{ci['ci_run_s'] / 60:.1f} min (make check {check['wall_s'] / 60:.1f} "
            f"min; {load(fresh, check)})", _verdict(ci["ci_run_s"] <= 600),
            short="`.ci/run` on a fresh clone, wall"),
        Row("ci", "`make test` on a fresh clone (creating .venv, compiling, the suite), wall",
            "<= 6 min", f"{fresh['wall_s'] / 60:.1f} min ({pytest(fresh)}{work(fresh)}{load(fresh)})",
            _verdict(fresh["wall_s"] <= 360), short="`make test` on a fresh clone, wall"),
        Row("ci", "`make test` again in that clone (.venv and compiled code in place), wall",
            "<= 6 min", f"{again['wall_s'] / 60:.1f} min ({pytest(again)}{work(again)}{load(again)})",
            _verdict(again["wall_s"] <= 360), short="`make test` again, wall"),
    ]


def when(result: dict, section: str) -> tuple[str, str]:
    """(date as YYYY-MM-DD HH:MM UTC, load average as text) of a section of bench.json."""
    own = result.get(section)
    stamp = own if isinstance(own, dict) and "measured" in own else \
        (result.get("dates") or {}).get(section) or {"measured": result.get("started")}
    measured = stamp.get("measured") or ""
    date = f"{measured[:10]} {measured[11:16]} UTC" if len(measured) >= 16 else "unknown"
    load = stamp.get("load_average")
    return date, (f"{load[0]:.1f}" if load else "not recorded")


def _day(result: dict, section: str) -> str:
    return when(result, section)[0][:10]


#: sections README leaves to docs/PERFORMANCE.md: a comparison of two versions of the code,
#: the deep planners against their older 20 ms target (the engine's rows give their decision
#: times against today's), the Gymnasium environment's throughput
NOT_IN_README = {"sweep_speed", "deep", "rl_env", "engine_against"}


def readme_table(result: dict) -> str:
    """The rows of the most recent day in bench.json, with that one date."""
    all_rows = [r for r in rows(result)
                if r.readme and r.target != "-" and r.section not in NOT_IN_README]
    day = max(_day(result, r.section) for r in all_rows)
    lines = ["| measure | target | measured | verdict | load |", "|---|---|---|---|---|"]
    lines += [f"| {r.short or r.measure} | {r.target} | {_brief(r)} | {r.verdict} | "
              f"{when(result, r.section)[1]} |" for r in all_rows if _day(result, r.section) == day]
    cpus = (result.get("machine") or {}).get("cpus")
    return "\n".join([f"Measured on {day} on {cpus} cores (`bench/results/bench.json`; load: the "
                      "1-minute load average when the measurement ended, which includes the "
                      "measurement itself). Every row and its date: "
                      "[docs/PERFORMANCE.md](docs/PERFORMANCE.md).", "", *lines])


def _brief(r: Row) -> str:
    """The measured value without its parenthesised details, for a row README shortens."""
    return r.measured.split(" (")[0] if r.short else r.measured


def full_table(result: dict) -> str:
    """Every row with its date and load."""
    lines = ["| measure | target | measured | verdict | measured on | load |",
             "|---|---|---|---|---|---|"]
    for r in rows(result):
        date, load = when(result, r.section)
        lines.append(f"| {r.measure} | {r.target} | {r.measured} | {r.verdict} | {date} | {load} |")
    rig = result.get("rig", [])
    if rig:
        lines += ["", f"RIG replan time per vehicle (median, {when(result, 'rig')[0]}): " + ", ".join(
            f"r_near={r['r_near']:g} n={r['n_samples']}: {_ms(r['median_s'])}" for r in rig) + "."]
    return "\n".join(lines)


def markdown(result: dict) -> str:
    """Every row (what ``make bench`` prints when it ends)."""
    return full_table(result)


def splice(text: str, table: str, name: str = "document", begin: str = BEGIN,
           end: str = END) -> str:
    """``text`` with the part between the markers ``begin`` and ``end`` replaced by ``table``."""
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{name}: needs one {begin} ... {end} pair")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return f"{head}{begin}\n{table}\n{end}{tail}"


def targets(result: dict) -> dict[Path, str]:
    """What each document's table must be."""
    return {README: readme_table(result), PERFORMANCE: full_table(result)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bench_json", nargs="?", type=Path, default=BENCH_JSON)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--update", action="store_true", help="rewrite the documents' tables")
    mode.add_argument("--check", action="store_true", help="exit 1 when a table is stale")
    args = ap.parse_args(argv)
    result = json.loads(args.bench_json.read_text())
    if not (args.update or args.check):
        print(markdown(result))
        return 0
    stale = []
    for path, table in targets(result).items():
        text = path.read_text(encoding="utf-8")
        new = splice(text, table, path.name)
        if new != text:
            stale.append(path)
            if args.update:
                path.write_text(new, encoding="utf-8")
    for path in stale:
        print(f"{'rewrote' if args.update else 'stale'}: {path.relative_to(ROOT)}",
              file=sys.stdout if args.update else sys.stderr)
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
