"""`make bench`: decision latency, the node-by-node filterpy comparison, batched throughput,
RIG vs LSLA decision time, and the full Tables 2-3 sweep split into its stages.

Writes ``bench/results/bench.json`` (and ``decision_time.png``); never part of `make test`.
Each section is merged into the file as soon as it is measured, with its date and load: the
sections a run does not measure keep theirs (a ``--only`` section, a measured
``REPLICATIONS=10``, which the full run's one-sweep projection does not replace).
All timings are medians over repeats after warm-up, measured side by side in one process, so
ratios are meaningful on a shared, noisy machine; the spread (25th-75th percentile) is
reported with each median.

    python bench/bench.py                 # everything, the sweep with 100 runs
    python bench/bench.py --sweep-runs 10 # a smaller sweep
    python bench/bench.py --skip-sweep    # decision timings only (a few minutes)
    python bench/bench.py --speed-runs 0  # without the old-vs-new sweep CPU comparison
                                          # (bench/sweep_speed.py, runs 0-49 of every cell)
    python bench/bench.py --only engine   # only the look-ahead engine against its slow path
                                          # (bench/engine.py), merged into the existing bench.json
    python bench/bench.py --only engine --engine-against REV  # and the engine of git revision
                                          # REV, side by side on four kinds of level
    python bench/bench.py --only deep     # only the deep planners (tree, cem), merged into
                                          # the existing bench.json
    python bench/bench.py --only replications  # batched throughput, the sweep, and what they
                                          # imply for `make sweep REPLICATIONS=10`, merged
    python bench/bench.py --only replications --replications 10  # the same, measuring
                                          # REPLICATIONS=10 itself (--reps: the same flag)
    python bench/bench.py --only analysis  # read_run per file (compiled vs Python record
                                          # scan) and aoa-analyze CPU s of a 100-run cell
                                          # (old vs new code, with and without figures), merged
    python bench/bench.py --only analysis --analysis-cell results/try  # on an existing cell
    python bench/bench.py --only rl_env   # the Gymnasium vector environment against
                                          # SyncVectorEnv, N = 1, 64, 1024 (bench/rl_env.py)
    python bench/bench.py --only rig      # only RIG's replan time against its samples, merged
    python bench/bench.py --only leaderboard  # `make leaderboard` itself, timed (about an
                                          # hour; it rewrites docs/LEADERBOARD.md and its
                                          # figures, as make does), merged
    python bench/bench.py --only ci       # `make test` and `.ci/run` on a fresh clone of
                                          # HEAD, then `make test` again (bench/ci_speed.py;
                                          # about 20 minutes), merged
    python bench/bench.py --skip-ci       # everything but that
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from filterpy_reference import lsla_decide as filterpy_lsla_decide  # noqa: E402

from aoa_ipp.beacons import RandomWaypointBeacons  # noqa: E402
from aoa_ipp.model import ModelParams  # noqa: E402
from aoa_ipp.planners import Belief, make_planner  # noqa: E402
from aoa_ipp.planners.lsla import LSLA  # noqa: E402
from aoa_ipp.simulate import Scenario, simulate  # noqa: E402
from aoa_ipp.ukf import UKFParams  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODEL = ModelParams()
UKF = UKFParams()


def tree_nodes(l: int, m: int) -> int:
    return sum(m**j for j in range(1, l + 1))


def timed(fn, min_repeats=7, min_seconds=0.3, warmup=2, max_repeats=200):
    """Median and 25/75th percentiles of fn()'s wall time, after warm-up."""
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while len(times) < min_repeats or (time.perf_counter() - start < min_seconds and len(times) < max_repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    q25, q50, q75 = np.percentile(times, [25, 50, 75])
    return {"median_s": float(q50), "p25_s": float(q25), "p75_s": float(q75), "repeats": len(times)}


def realistic_beliefs(n_runs: int, step: int = 250):
    """Mid-run beliefs from a scenario-1 simulation with LSLA(3, 3): covariance shrunk by
    hundreds of bearings, beacons a few km away, as the planner sees them in a sweep."""
    sc = Scenario(MODEL, float(step), [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                  RandomWaypointBeacons(3, 20.0, 0.050), name="s1")
    tr = simulate(sc, make_planner("lsla", l=3, m=3), UKF, seed=2022, runs=range(n_runs))
    return Belief(mean=tr.estimate[:, -1].copy(), cov=tr.covariance[:, -1].copy(),
                  beacons=tr.beacons[:, -1].copy(), beacon_velocity=np.zeros_like(tr.beacons[:, -1]),
                  heard=np.ones(tr.beacons.shape[::2][:1] + (tr.beacons.shape[2],), dtype=bool))


def one(belief: Belief, i: int = 0) -> Belief:
    return Belief(*(getattr(belief, f)[i:i + 1] for f in ("mean", "cov", "beacons", "beacon_velocity", "heard")))


def bench_lsla_latency(beliefs):
    b1 = one(beliefs)
    rows = []
    for l in range(1, 5):
        for m in range(3, 8):
            planner = make_planner("lsla", l=l, m=m)
            stats = timed(lambda: planner.decide(None, b1, MODEL, UKF))
            rows.append({"l": l, "m": m, "nodes": tree_nodes(l, m), **stats})
            print(f"  LSLA l={l} m={m} nodes={tree_nodes(l, m):5d}: {1e3 * stats['median_s']:.3f} ms", flush=True)
    return rows


def bench_filterpy(beliefs):
    b1 = one(beliefs)
    rows = []
    for l, m in ((3, 3), (3, 5), (4, 7)):
        ours = make_planner("lsla", l=l, m=m)
        numpy_backend = LSLA(l=l, m=m, backend="numpy")
        args = (b1.mean[0], b1.cov[0], b1.beacons[0], MODEL, l, m)
        ref_omega, ref_cost = filterpy_lsla_decide(*args)
        decision, _ = ours.decide(None, b1, MODEL, UKF)
        np_decision, _ = numpy_backend.decide(None, b1, MODEL, UKF)
        t_ref = timed(lambda: filterpy_lsla_decide(*args), min_repeats=3, min_seconds=0.0, warmup=1)
        t_ours = timed(lambda: ours.decide(None, b1, MODEL, UKF))
        t_np = timed(lambda: numpy_backend.decide(None, b1, MODEL, UKF))
        row = {"l": l, "m": m, "nodes": tree_nodes(l, m),
               "filterpy_median_s": t_ref["median_s"], "ours_median_s": t_ours["median_s"],
               "numpy_backend_median_s": t_np["median_s"],
               "speedup_vs_filterpy": t_ref["median_s"] / t_ours["median_s"],
               "speedup_numpy_backend_vs_filterpy": t_ref["median_s"] / t_np["median_s"],
               "same_turn_rate": bool(ref_omega == decision.omega[0] == np_decision.omega[0]),
               "cost_rel_diff": float(abs(decision.cost[0] - ref_cost) / ref_cost)}
        rows.append(row)
        print(f"  filterpy l={l} m={m}: {row['filterpy_median_s'] * 1e3:.1f} ms vs ours "
              f"{row['ours_median_s'] * 1e3:.3f} ms -> x{row['speedup_vs_filterpy']:.0f}; "
              f"same turn rate: {row['same_turn_rate']}", flush=True)
        if not row["same_turn_rate"]:
            raise SystemExit(f"bench: filterpy and ours chose different turn rates for l={l} m={m}")
    return rows


def bench_batched(beliefs):
    rows = []
    n = beliefs.mean.shape[0]
    for l, m in ((3, 3), (4, 7)):
        planner = make_planner("lsla", l=l, m=m)
        stats = timed(lambda: planner.decide(None, beliefs, MODEL, UKF), min_repeats=5, min_seconds=1.0)
        nodes = n * tree_nodes(l, m)
        rows.append({"l": l, "m": m, "runs": n, "nodes": nodes, **stats,
                     "node_evaluations_per_s": nodes / stats["median_s"]})
        print(f"  batched l={l} m={m} runs={n}: {nodes / stats['median_s']:.3g} node evaluations/s", flush=True)
    return rows


def sweep_grid() -> tuple[list[tuple[int, int]], int]:
    """The (l, m) cells of the Tables 2-3 sweep (conf/experiment/table2_3.yaml) and the
    decisions per run (steps K + 1 of scenario 1, the schema's defaults)."""
    from omegaconf import OmegaConf

    from aoa_ipp.simulate import ScenarioParams

    params = OmegaConf.load(ROOT / "conf" / "experiment" / "table2_3.yaml").hydra.sweeper.params
    ls = [int(v) for v in str(params["planner.l"]).split(",")]
    ms = [int(v) for v in str(params["planner.m"]).split(",")]
    sc = ScenarioParams()
    return [(l, m) for l in ls for m in ms], int(round(sc.duration / sc.T)) + 1


def replications_projection(batched: list[dict], sweep: dict, reps: int = 10,
                            target_s: float = 900.0) -> dict:
    """What the measured sweep (``sweep["reps"]`` replications) implies for ``make sweep
    REPLICATIONS=reps`` on this machine.

    ``projected_s``: the measured sweep (runs + analysis, wall) scaled to ``reps``
    replications (``measured_reps == reps``: it was that sweep itself). ``kernel_bound_s``:
    the LSLA level kernel's node evaluations alone (every node of every decision of every
    run of every cell, sum_j m^j per decision) at the batched l=4, m=7 throughput measured in
    the same bench run, spread perfectly over all cores: no schedule of the unchanged
    arithmetic can be faster than this.
    """
    grid, decisions = sweep_grid()
    rate = {(r["l"], r["m"]): r["node_evaluations_per_s"] for r in batched}[(4, 7)]
    nodes = reps * sweep["runs"] * decisions * sum(tree_nodes(l, m) for l, m in grid)
    cores = os.cpu_count() or 1
    measured_reps = sweep.get("reps", 1)
    projected = reps / measured_reps * sweep["wall_total_s"]
    bound = nodes / rate / cores
    return {"reps": reps, "runs_per_cell": sweep["runs"], "cells": reps * len(grid),
            "decisions_per_run": decisions, "node_evaluations": nodes,
            "node_evaluations_per_s": rate, "cores": cores, "target_s": target_s,
            "projected_s": projected, "measured_reps": measured_reps,
            "kernel_bound_s": bound,
            "kernel_share_of_projection": bound / projected,
            "load_average": list(os.getloadavg()),
            "measured": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def bench_rig(beliefs, samples=(9, 27, 45, 81), radii=(4.0, 10.0), seeds=5):
    rows = []
    b1 = one(beliefs)
    for r_near in radii:
        for n in samples:
            planner = make_planner("rig", n_samples=n, r_near=r_near, bounds=(-10.0, 10.0, -10.0, 10.0))
            times = []
            for seed in range(seeds):  # a fresh state forces a replan at every decision
                state = planner.init_state([np.random.default_rng(seed)], MODEL)
                t0 = time.perf_counter()
                planner.decide(state, b1, MODEL, UKF)
                times.append(time.perf_counter() - t0)
            rows.append({"r_near": r_near, "n_samples": n, "median_s": float(np.median(times)),
                         "p25_s": float(np.percentile(times, 25)), "p75_s": float(np.percentile(times, 75)),
                         "repeats": seeds})
            print(f"  RIG r_near={r_near:g} n_samples={n}: {1e3 * np.median(times):.1f} ms per replan", flush=True)
    return rows


def bench_deep(beliefs, n_beliefs=20, repeats=5):
    """Deep planners at their defaults (and LSLA l=3 m=3 beside them, the same process and
    load): one vehicle, each of ``n_beliefs`` mid-run beliefs decided ``repeats`` times after
    a warm-up; median and p95 over all those decisions, nodes = filter-step node evaluations
    per decision (mean)."""
    from aoa_ipp.registry import planners

    rows = []
    for name in ("lsla", "tree", "cem"):
        spec = planners.get(name)
        params = spec.params()
        planner = spec.build(params, None)
        times, nodes = [], []
        for i in range(n_beliefs):
            b1 = one(beliefs, i)
            state = planner.init_state([np.random.default_rng(i)], MODEL)
            planner.decide(state, b1, MODEL, UKF)  # warm-up (compilation, caches)
            for _ in range(repeats):
                t0 = time.perf_counter()
                if name == "lsla":
                    planner.decide(state, b1, MODEL, UKF)
                    nodes.append(spec.nodes(params))
                elif name == "tree":
                    nodes.append(planner.search(b1, MODEL, UKF)[1])
                else:
                    _, state, n, _ = planner.search(state, b1, MODEL, UKF)
                    nodes.append(n)
                times.append(time.perf_counter() - t0)
        med, p95 = np.percentile(times, [50, 95])
        rows.append({"planner": name, "params": params.to_dict(), "median_s": float(med),
                     "p95_s": float(p95), "decisions": len(times),
                     "nodes_per_decision": float(np.mean(nodes))})
        print(f"  {name}: median {1e3 * med:.2f} ms, p95 {1e3 * p95:.2f} ms, "
              f"{np.mean(nodes):.0f} nodes per decision", flush=True)
    return rows


def decision_time_figure(lsla_rows, rig_rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for m in range(3, 8):
        pts = sorted((r["nodes"], r["median_s"]) for r in lsla_rows if r["m"] == m)
        ax.plot(*zip(*pts), "o-", label=f"LSLA m={m} (l=1..4)")
    for r_near in sorted({r["r_near"] for r in rig_rows}):
        pts = sorted((r["n_samples"], r["median_s"]) for r in rig_rows if r["r_near"] == r_near)
        ax.plot(*zip(*pts), "s--", label=f"RIG r_near={r_near:g} km (replan)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of waypoints (LSLA: tree nodes m+...+m^l; RIG: samples)")
    ax.set_ylabel("decision time per vehicle [s]")
    ax.set_title("Decision time vs number of waypoints (paper Fig. 8), one vehicle")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


class PeakMemory:
    """Peak summed RSS of a process and its children, sampled every 0.2 s (psutil)."""

    def __init__(self, pid):
        import psutil

        self.proc = psutil.Process(pid)
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        import psutil

        while not self._stop.is_set():
            try:
                procs = [self.proc] + self.proc.children(recursive=True)
                total = 0
                for p in procs:
                    try:
                        total += p.memory_info().rss
                    except psutil.Error:
                        pass
                self.peak = max(self.peak, total)
            except psutil.Error:
                pass
            time.sleep(0.2)

    def stop(self):
        self._stop.set()
        self._thread.join()
        return self.peak


def run_measured(cmd, env=None):
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env)
    mem = PeakMemory(proc.pid)
    rc = proc.wait()
    peak = mem.stop()
    if rc != 0:
        raise SystemExit(f"bench: {' '.join(map(str, cmd))} exited {rc}")
    return time.perf_counter() - t0, peak


def cell_seconds(root: Path) -> tuple[float, float, int, int]:
    """Worker seconds simulating and writing, summed over the cells under ``root`` (their
    cell.json ``timing``), the number of cells and the runs their sessions computed."""
    sim_s = write_s = 0.0
    cells = computed = 0
    for cell_json in root.rglob("cell.json"):
        record = json.loads(cell_json.read_text())
        cells += 1
        timing = record.get("timing", {})
        sim_s += timing.get("simulate_s", 0.0)
        write_s += timing.get("write_s", 0.0)
        computed += sum(s.get("computed", 0) for s in record.get("sessions", []))
    return sim_s, write_s, cells, computed


def bench_sweep(runs: int, workdir: Path, reps: int = 1):
    """The Tables 2-3 sweep through the real console scripts, then its analysis — what
    ``make sweep RUNS=runs REPLICATIONS=reps`` runs (``reps`` > 1: a sweep over
    seed=0..reps-1 too)."""
    bin_dir = Path(sys.executable).parent
    out = workdir / ("table2_3" if reps == 1 else f"table2_3_x{reps}")
    env = dict(os.environ, RERUN_ANALYTICS="0")
    seeds = [f"seed={','.join(str(s) for s in range(reps))}"] if reps > 1 else []
    wall_run, peak_run = run_measured([str(bin_dir / "aoa-run"), "-m", "experiment=table2_3",
                                       f"runs={runs}", f"out={out}", "runner.progress=log",
                                       *seeds], env)
    wall_an, peak_an = run_measured([str(bin_dir / "aoa-analyze"), str(out)], env)
    sim_s, write_s, _, _ = cell_seconds(out)
    total = wall_run + wall_an
    cpu = sim_s + write_s
    result = {
        "runs": runs, "reps": reps, "cells": len(sweep_grid()[0]) * reps, "wall_run_s": wall_run, "wall_analysis_s": wall_an,
        "wall_total_s": total, "peak_rss_run_bytes": peak_run, "peak_rss_analysis_bytes": peak_an,
        "worker_simulate_cpu_s": sim_s, "worker_write_cpu_s": write_s,
        # worker seconds are summed over both workers; their shares apply to the run's wall time
        "simulation_wall_s_est": wall_run * (sim_s / cpu) if cpu else None,
        "writing_wall_s_est": wall_run * (write_s / cpu) if cpu else None,
        "writing_fraction_of_total": (wall_run * (write_s / cpu) / total) if cpu else None,
    }
    print(f"  sweep: run {wall_run:.0f} s + analysis {wall_an:.0f} s = {total:.0f} s; "
          f"peak RSS {max(peak_run, peak_an) / 2**30:.2f} GiB", flush=True)
    return result


def bench_leaderboard(runs: int) -> dict:
    """``make leaderboard RUNS=runs`` itself, timed: every planner on every scenario through
    the real console scripts, the analysis, and docs/LEADERBOARD.md with its figures, written
    where make writes them (so run it in a checkout whose documents may change). Refuses a
    ``results/leaderboard`` that already holds cells: they would be resumed, not computed,
    and the time would not be the board's. The load average is sampled every 30 s while it
    runs."""
    board = ROOT / "results" / "leaderboard"
    if board.is_dir() and any(board.rglob("cell.json")):
        raise SystemExit(f"bench: {board} already holds cells, which make leaderboard would "
                         "resume instead of computing; move it away first")
    from ci_speed import load_sampler, load_summary

    loads, stop = load_sampler(last_sample=False)
    env = dict(os.environ, RERUN_ANALYTICS="0")
    try:
        wall, peak = run_measured(["make", "-C", str(ROOT), "leaderboard", f"RUNS={runs}"], env)
    finally:
        stop()
    sim_s, write_s, cells, computed = cell_seconds(board)
    result = {"runs": runs, "cells": cells, "runs_computed": computed, "wall_s": wall,
              "peak_rss_bytes": peak, "worker_simulate_s": sim_s, "worker_write_s": write_s,
              "load_average_while_running": load_summary(loads)}
    print(f"  leaderboard: {cells} cells, {computed} runs computed, {wall / 60:.1f} min wall", flush=True)
    return result


def sweep_and_projection(result: dict, runs: int, workdir: Path | None, reps: int = 1,
                         projection: bool = True) -> None:
    """``result["sweep"]`` (:func:`bench_sweep`, in ``workdir`` or a temporary directory;
    with ``reps`` > 1 ``result["sweep_replications"]``, the sweep over that many seeds) and,
    unless not ``projection``, ``result["replications"]`` from it and ``result["batched"]``."""
    print(f"bench: full Tables 2-3 sweep with {runs} runs per cell, {reps} replication(s)",
          flush=True)
    where = workdir or Path(tempfile.mkdtemp(prefix="aoa-bench-"))
    try:
        key = "sweep" if reps == 1 else "sweep_replications"
        result[key] = bench_sweep(runs, where, reps)
    finally:
        if workdir is None:
            shutil.rmtree(where, ignore_errors=True)
    if projection:
        result["replications"] = replications_projection(result["batched"], result[key])


#: what pipeline.allocator.retain_freed_memory did in this process (set by main): the
#: benchmarks measure with the malloc setting of aoa-run's workers
ALLOCATOR = {"this process": None}


def stamp(result: dict, *sections: str) -> None:
    """Record when (and at what load) ``sections`` of ``result`` were measured, in
    ``result["dates"]``: a merged section keeps its own date (``bench/report.py`` prints it)."""
    dates = result.setdefault("dates", {})
    for s in sections:
        dates[s] = {"measured": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    "load_average": list(os.getloadavg()), "allocator": ALLOCATOR["this process"]}


def bench_analysis(cell: Path | None, workdir: Path | None, repeats: int = 5) -> dict:
    """Reading and analysing one 100-run cell (scenario 1, LSLA at its defaults, made with
    the real ``aoa-run`` unless ``cell`` is given): ``read_run`` ms per file with the
    compiled and the Python record scan (bench/read_speed.py) and the CPU s of
    ``aoa-analyze CELL --jobs 1`` by the old code and this tree's, with and without figures
    (bench/analysis_speed.py), each side by side in one run."""
    import analysis_speed
    import read_speed

    where = None
    if cell is None:
        where = workdir or Path(tempfile.mkdtemp(prefix="aoa-bench-analysis-"))
        cell = where / "s1_lsla_100"
        print(f"  making the cell {cell} (aoa-run scenario=s1 planner=lsla runs=100)", flush=True)
        run_measured([str(Path(sys.executable).parent / "aoa-run"), "scenario=s1", "planner=lsla",
                      "runs=100", f"out={cell}", "runner.progress=log"],
                     dict(os.environ, RERUN_ANALYTICS="0"))
    try:
        reading = read_speed.measure(cell, repeats)
        ms = reading["ms_per_file"]
        print(f"  read_run: {ms['read']['median']:.2f} ms per file ({ms['read']['min']:.2f}-"
              f"{ms['read']['max']:.2f}), with the Python scan {ms['read, python scan']['median']:.2f} "
              f"(x{reading['speedup']['read']:.2f}); scan_file alone x{reading['speedup']['scan']:.2f}",
              flush=True)
        analysis = analysis_speed.measure(cell, analysis_speed.BASELINE, repeats)
        analysis_speed.print_result(analysis)
    finally:
        if where is not None and workdir is None:
            shutil.rmtree(where, ignore_errors=True)
    return {"reading": reading, "analysis": analysis}


def bench_ci(result: dict) -> None:
    """``result["ci"]``: `make test` and `.ci/run` on a fresh clone of HEAD, then `make test`
    again (bench/ci_speed.py); a step that fails ends the run with its output."""
    import ci_speed

    print("bench: make test and .ci/run on a fresh clone of HEAD, then make test again "
          "(about 20 minutes)", flush=True)
    result["ci"] = ci_speed.measure()
    if not result["ci"]["complete"]:
        failed = result["ci"]["steps"][-1]
        raise SystemExit(f"bench: {failed['command']} failed on the fresh clone "
                         f"(exit {failed['exit_status']}):\n{failed.get('output_tail', '')}")


def merge_into(path: Path, fresh: dict, what: str, measure) -> None:
    """One section of ``--only``: ``measure(result)`` adds it to bench.json's contents (``fresh``
    where there is no bench.json yet), which are written back."""
    result = json.loads(path.read_text()) if path.is_file() else fresh
    measure(result)
    path.write_text(json.dumps(result, indent=2))
    print(f"bench: wrote {path} ({what})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    ap.add_argument("--sweep-runs", type=int, default=100)
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--speed-runs", type=int, default=50,
                    help="runs per cell of the old-vs-new CPU comparison (bench/sweep_speed.py); 0: skip")
    ap.add_argument("--workdir", type=Path, default=None, help="where the sweep is written (default: a temp dir)")
    ap.add_argument("--replications", "--reps", dest="reps", type=int, default=1,
                    help="with --only replications: measure the sweep with this many replications "
                         "(10: `make sweep REPLICATIONS=10` itself) instead of projecting from one")
    ap.add_argument("--only", choices=("deep", "replications", "engine", "analysis", "rl_env", "leaderboard",
                                       "rig", "ci"),
                    default=None,
                    help="run only this section and merge it into the existing bench.json")
    ap.add_argument("--engine-against", metavar="REV", default=None,
                    help="with --only engine: also time the engine of git revision REV side by side")
    ap.add_argument("--analysis-cell", type=Path, default=None,
                    help="the 100-run cell the analysis section reads (default: made afresh)")
    ap.add_argument("--analysis-repeats", type=int, default=5,
                    help="repeats of the analysis section's measurements")
    ap.add_argument("--skip-ci", action="store_true",
                    help="without `make test` and `.ci/run` on a fresh clone (bench/ci_speed.py)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    import numba

    from pipeline.allocator import retain_freed_memory

    ALLOCATOR["this process"] = retain_freed_memory()

    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "numpy": np.__version__, "numba": numba.__version__,
                          "allocator": ALLOCATOR["this process"]},
              "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    path = args.out / "bench.json"
    import engine

    if args.only == "engine":
        def measure(result):
            print("bench: the look-ahead engine against its slow path (LSLA l=4, m=7, 50 vehicles)", flush=True)
            result["engine"] = engine.measure()
            result["engine"]["allocator"] = ALLOCATOR["this process"]
            if args.engine_against:
                print(f"bench: the engine against revision {args.engine_against}'s, side by side", flush=True)
                result["engine_against"] = engine.against(args.engine_against)
        return merge_into(path, result, "section engine", measure)
    if args.only == "rl_env":
        import rl_env

        def measure(result):
            print("bench: the Gymnasium vector environment against SyncVectorEnv", flush=True)
            result["rl_env"] = rl_env.measure()
            stamp(result, "rl_env")
        return merge_into(path, result, "section rl_env", measure)
    if args.only == "leaderboard":
        def measure(result):
            print(f"bench: make leaderboard RUNS={args.sweep_runs} itself", flush=True)
            result["leaderboard"] = bench_leaderboard(args.sweep_runs)
            stamp(result, "leaderboard")
        return merge_into(path, result, "section leaderboard", measure)
    if args.only == "ci":
        def measure(result):
            bench_ci(result)
            stamp(result, "ci")
        return merge_into(path, result, "section ci", measure)
    if args.only == "analysis":
        def measure(result):
            print("bench: reading and analysing a 100-run cell, old and new side by side", flush=True)
            result["analysis_speed"] = bench_analysis(args.analysis_cell, args.workdir,
                                                      args.analysis_repeats)
            stamp(result, "analysis_speed")
        return merge_into(path, result, "section analysis_speed", measure)
    print("bench: preparing mid-run beliefs (scenario 1, LSLA 3x3, 250 s, 100 runs)", flush=True)
    beliefs = realistic_beliefs(100)
    if args.only == "deep":
        def measure(result):
            print("bench: deep planners (tree, cem) at their defaults, one vehicle", flush=True)
            result["deep"] = {"machine": result.get("machine"), "load_average": os.getloadavg(),
                              "allocator": ALLOCATOR["this process"],
                              "measured": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                              "rows": bench_deep(beliefs)}
        return merge_into(path, result, "section deep", measure)
    if args.only == "rig":
        def measure(result):
            print("bench: RIG replan time vs samples", flush=True)
            result["rig"] = bench_rig(beliefs)
            stamp(result, "rig")
        return merge_into(path, result, "section rig", measure)
    if args.only == "replications":
        def measure(result):
            print("bench: batched throughput (100 runs deciding together)", flush=True)
            result["batched"] = bench_batched(beliefs)
            stamp(result, "batched")
            sweep_and_projection(result, args.sweep_runs, args.workdir, args.reps)
            stamp(result, "sweep" if args.reps == 1 else "sweep_replications")
        return merge_into(path, result, "sections batched, sweep, replications", measure)
    # Everything: each section is merged into bench.json as soon as it is measured, so the
    # sections this run does not measure (--only ones) keep their own dates, and an
    # interrupted run keeps what it measured.
    merged = json.loads(path.read_text()) if path.is_file() else {}
    merged.update(machine=result["machine"], started=result["started"])
    merged.pop("finished", None)

    def save(*sections: str) -> None:
        stamp(merged, *sections)
        path.write_text(json.dumps(merged, indent=2))

    print("bench: LSLA single-vehicle decision latency", flush=True)
    merged["lsla_latency"] = bench_lsla_latency(beliefs)
    save("lsla_latency")
    print("bench: node-by-node filterpy 2.0.0 vs ours", flush=True)
    merged["filterpy_comparison"] = bench_filterpy(beliefs)
    save("filterpy_comparison")
    print("bench: batched throughput (100 runs deciding together)", flush=True)
    merged["batched"] = bench_batched(beliefs)
    save("batched")
    print("bench: the look-ahead engine against its slow path (LSLA l=4, m=7, 50 vehicles)", flush=True)
    merged["engine"] = engine.measure()
    merged["engine"]["allocator"] = ALLOCATOR["this process"]
    save("engine")
    print("bench: RIG replan time vs samples", flush=True)
    merged["rig"] = bench_rig(beliefs)
    save("rig")
    decision_time_figure(merged["lsla_latency"], merged["rig"], args.out / "decision_time.png")
    if not args.skip_sweep:
        measured = merged.get("replications") or {}
        keep = measured.get("measured_reps", 1) > 1  # a measured REPLICATIONS=10 stays
        sweep_and_projection(merged, args.sweep_runs, args.workdir,
                             projection=not keep)
        save("sweep")
    if args.speed_runs:
        import sweep_speed

        print(f"bench: sweep CPU per run, old ({sweep_speed.BASELINE}) and new side by side", flush=True)
        merged["sweep_speed"] = sweep_speed.measure(args.speed_runs, 1, sweep_speed.BASELINE)
        save("sweep_speed")
    print("bench: reading and analysing a 100-run cell, old and new side by side", flush=True)
    merged["analysis_speed"] = bench_analysis(args.analysis_cell, args.workdir,
                                              args.analysis_repeats)
    save("analysis_speed")
    if not args.skip_ci:
        bench_ci(merged)
        save("ci")
    merged["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    path.write_text(json.dumps(merged, indent=2))
    print(f"bench: wrote {path}")
    result = merged
    from report import markdown

    print(markdown(result))


if __name__ == "__main__":
    main()
