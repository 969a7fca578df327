"""Per-run CPU cost of the Tables 2-3 sweep, old code against new, side by side.

    python bench/sweep_speed.py                      # runs 0-49 of all 20 cells, 1 repeat
    python bench/sweep_speed.py --runs 50 --repeats 2 --baseline 9eba622

The baseline commit's package is unpacked (``git archive``) into a temporary directory. For
every cell of ``experiment=table2_3`` (scenario 1, LSLA l=1..4 x m=3..7), one child process
of the old tree and one of the new compute the same runs ``0..runs-1`` through
:func:`pipeline.execution.run_batch` — simulation and one MCAP file per run, exactly the
worker's job — in the batches each code's runner makes of a 100-run cell on 2 workers (the
old default 10 runs per batch; the new default from
:func:`pipeline.execution.batch_size_for`). The child reports its process CPU time for the
cell, after an untimed warm-up run (imports, numba's cache). Old and new alternate cell by
cell, so both see the same machine load. Results merge into ``bench/results/bench.json``
under ``sweep_speed``; the metrics and run files of both are compared elsewhere (``make
check``, tests/test_beacon_walk.py, tests/test_lsla_kernel.py).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The last commit of main before the speed work of issue 11 (item 2).
BASELINE = "9eba622"
SWEEP_RUNS = 100  # runs per cell of the sweep whose batching is reproduced
WORKERS = 2


def _child() -> None:
    """Serve cells of the code tree on sys.path: read ``cell runs batch_size out`` lines on
    stdin, answer each with one JSON line (its process CPU seconds and more)."""
    import aoa_ipp
    from pipeline.execution import run_batch
    from pipeline.precheck import precheck

    overrides = json.loads(sys.stdin.readline())
    configs = precheck(["-m", "experiment=table2_3", f"runs={SWEEP_RUNS}", *overrides])
    warm = set()
    for line in sys.stdin:
        cell, runs, size, out = line.split()
        cell, runs, size, out = int(cell), int(runs), int(size), Path(out)
        config = configs[cell]
        if cell not in warm:  # untimed: the planner's numba kernels for this m, caches
            run_batch(config, str(out / "warmup"), [SWEEP_RUNS - 1])
            warm.add(cell)
        t0, w0 = time.process_time(), time.perf_counter()
        sim = write = 0.0
        for start in range(0, runs, size):
            for _, st in run_batch(config, str(out / "cell"), list(range(start, min(runs, start + size)))):
                assert st["status"] == "ok", st
                sim += st["simulate_s"]
                write += st["write_s"]
        cpu, wall = time.process_time() - t0, time.perf_counter() - w0
        print(json.dumps({"cell": cell, "l": config["planner"]["l"], "m": config["planner"]["m"],
                          "cpu_s": cpu, "wall_s": wall, "simulate_wall_s": sim,
                          "write_wall_s": write, "package": str(Path(aoa_ipp.__file__).parent)}),
              flush=True)


def _unpack(ref: str, into: Path, name: str) -> Path:
    archive = into / f"{name}.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), ref], check=True)
    tree = into / name
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    return tree


class _Child:
    """A child process serving the cells of one code tree (:func:`_child`)."""

    def __init__(self, tree: Path, overrides: list[str]):
        env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1",
                   OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.tree = tree
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--child"],
                                     env=env, cwd=tree, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        self.proc.stdin.write(json.dumps(overrides) + "\n")

    def cell(self, cell: int, runs: int, batch_size: int, out: Path) -> dict:
        self.proc.stdin.write(f"{cell} {runs} {batch_size} {out}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"sweep_speed: the child of {self.tree} died at cell {cell}")
        res = json.loads(line)
        if Path(res["package"]).resolve() != (self.tree / "aoa_ipp").resolve():
            raise SystemExit(f"sweep_speed: child imported {res['package']}, not {self.tree}")
        return res

    def close(self):
        self.proc.stdin.close()
        self.proc.wait()


def measure(runs: int, repeats: int, baseline: str, new: str | None = None, report=None,
            overrides: tuple[str, ...] = ()) -> dict:
    """The measurement; ``report(result)`` is called with the summary so far after every
    cell (a long measurement interrupted still leaves its complete cells)."""
    from pipeline.execution import batch_size_for

    new_batch = min(runs, batch_size_for({"batch_size": None}, SWEEP_RUNS, WORKERS))
    old_batch = 10  # runner.batch_size's default before
    with tempfile.TemporaryDirectory(prefix="aoa-sweep-speed-") as tmp:
        tmp = Path(tmp)
        trees = {"old": _unpack(baseline, tmp, "old"),
                 "new": ROOT if new is None else _unpack(new, tmp, "new")}
        batch = {"old": old_batch, "new": new_batch}
        per_cell = {"old": {}, "new": {}}
        children = {name: _Child(tree, list(overrides)) for name, tree in trees.items()}
        for rep in range(repeats):
            for cell in range(20):
                order = ("old", "new") if (cell + rep) % 2 == 0 else ("new", "old")
                for name in order:
                    out = tmp / f"{name}-{rep}-{cell}"
                    res = children[name].cell(cell, runs, batch[name], out)
                    per_cell[name].setdefault(cell, []).append(res)
                    subprocess.run(["rm", "-rf", str(out)], check=True)
                o, n = per_cell["old"][cell][-1], per_cell["new"][cell][-1]
                print(f"  cell l={o['l']} m={o['m']}: old {1e3 * o['cpu_s'] / runs:.1f} ms/run, "
                      f"new {1e3 * n['cpu_s'] / runs:.1f} ms/run (x{o['cpu_s'] / n['cpu_s']:.2f})",
                      flush=True)
                result = summarize(per_cell, runs, rep + 1 if cell == 19 else rep, batch)
                result.update(baseline_commit=baseline, new_commit=new or "working tree",
                              overrides=list(overrides))
                result = project(result)
                if report is not None:
                    report(result)
        for child in children.values():
            child.close()
    return result


def summarize(per_cell: dict, runs: int, repeats: int, batch: dict) -> dict:
    """Medians and spreads over the complete repeats (all 20 cells); per-cell rows of all."""
    import numpy as np

    def sweep_cpu_per_run(name, rep):
        """CPU seconds per run of the sweep: the 20 cells' CPU over their runs."""
        return sum(per_cell[name][c][rep]["cpu_s"] for c in range(20)) / (20 * runs)

    done = sorted(per_cell["new"])
    totals = {name: [sweep_cpu_per_run(name, r) for r in range(repeats)] for name in ("old", "new")}
    ratios = [o / n for o, n in zip(totals["old"], totals["new"])]
    cell_ratios = [o["cpu_s"] / n["cpu_s"] for c in done
                   for o, n in zip(per_cell["old"][c], per_cell["new"][c])]

    def spread(xs):
        if not xs:
            return None
        q25, q50, q75 = np.percentile(xs, [25, 50, 75])
        return {"median": float(q50), "p25": float(q25), "p75": float(q75), "n": len(xs)}

    rows = [(c, r) for c in done for r in range(len(per_cell["new"][c]))]
    write_share = {name: sum(per_cell[name][c][r]["write_wall_s"] for c, r in rows)
                   / sum(per_cell[name][c][r]["wall_s"] for c, r in rows) for name in ("old", "new")}
    return {
        "measured": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "load_average": os.getloadavg(),
        "runs_per_cell": runs, "cells_measured": len(done), "complete_repeats": repeats,
        "batch_size": batch,
        "cpu_s_per_run": {name: spread(v) for name, v in totals.items()},
        "speedup_cpu": spread(ratios), "speedup_cpu_per_cell": spread(cell_ratios),
        "writing_share_of_worker_time": write_share,
        "per_cell": {name: [{k: per_cell[name][c][r][k] for k in ("l", "m", "cpu_s", "wall_s",
                                                                     "simulate_wall_s", "write_wall_s")}
                            for c, r in rows] for name in ("old", "new")},
    }


def project(result: dict) -> dict:
    """``make sweep REPLICATIONS=10`` (20 000 runs of the full scenario on 2 cores, simulation and
    writing): the new CPU per run, scaled by the full run's steps over the measured ones when
    ``scenario.duration`` was shortened (per-step costs dominate a run's)."""
    from aoa_ipp.simulate import ScenarioParams

    full = ScenarioParams().duration
    measured = full
    for item in result.get("overrides", []):
        key, _, value = item.partition("=")
        if key == "scenario.duration":
            measured = float(value)
    cpu = result["cpu_s_per_run"]
    if not cpu.get("new"):
        return result
    scale = full / measured
    result["full_run_scale"] = scale
    result["projected_cpu_s_per_full_run"] = {name: cpu[name]["median"] * scale for name in cpu}
    result["projected_reps10_simulation_s_on_2_cores"] = {
        name: 20 * SWEEP_RUNS * 10 * cpu[name]["median"] * scale / WORKERS for name in cpu}
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=50, help="runs 0..runs-1 of every cell")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--baseline", default=BASELINE, help="git commit of the old code")
    ap.add_argument("--new", default=None, help="git commit of the new code (default: this "
                    "working tree)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "bench.json")
    ap.add_argument("overrides", nargs="*", help="aoa-run overrides of every cell, e.g. "
                    "scenario.duration=100 scenario.window_s=50 (a shorter run: a fraction of "
                    "each run's steps)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return _child()
    print(f"sweep_speed: runs 0-{args.runs - 1} of the 20 table2_3 cells {' '.join(args.overrides)}, "
          f"old ({args.baseline}) and new side by side, {args.repeats} repeat(s)", flush=True)

    def report(result):
        data = json.loads(args.out.read_text()) if args.out.is_file() else {}
        data["sweep_speed"] = result
        args.out.write_text(json.dumps(data, indent=2))

    result = measure(args.runs, args.repeats, args.baseline, args.new, report, tuple(args.overrides))
    c = result["cpu_s_per_run"]
    print(f"sweep_speed: CPU per run old {1e3 * c['old']['median']:.1f} ms, new "
          f"{1e3 * c['new']['median']:.1f} ms: x{result['speedup_cpu']['median']:.2f}; "
          f"REPLICATIONS=10 simulation on 2 cores ~{result['projected_reps10_simulation_s_on_2_cores']['new'] / 60:.1f} min; "
          f"wrote {args.out}")


if __name__ == "__main__":
    main()
