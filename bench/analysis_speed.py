"""CPU seconds of ``aoa-analyze CELL --jobs 1`` on one cell, old code against new, side by
side, with and without figures.

    python bench/analysis_speed.py CELL [--baseline 4ea2c1f] [--repeats 5]

The baseline commit's tree is unpacked (``git archive``) into a temporary directory and put
first on ``PYTHONPATH`` of its child processes (the same interpreter and packages as the
new code's). Each measurement is one child process ``python -m analysis.cli COPY --jobs 1
[--no-figures]`` on its own copy of the cell (run files hard-linked), its CPU time (user +
system, from the OS's accounting of waited-for children) whole: interpreter start,
imports, reading, metrics, writing, figures. Beside it (``..., warm process``) the CPU time
of ``analysis.cli.analyze_cell`` on a second copy in a process that has analysed a first
one: what each further cell costs a worker of a sweep's analysis, without the fixed costs
of a process (imports, numba's first call, matplotlib's mathtext parser). And (``new,
fixed cost of a process``) the CPU time of a child that does only what every new
``aoa-analyze`` process of this code must do before its analysis: start Python, import
numpy and scipy.special (the metrics' quantiles) and read one run file by the compiled
reader (importing numba, its start-up, loading its cached machine code). Old and new
alternate, so both see the same machine load; medians with the lowest and highest. The
outputs of the last round (stdout, metrics.json, series.csv, the figures) are compared
byte for byte; where they differ, the keys of metrics.json whose values differ and the
keys only the new code writes are recorded (changes of the results since the baseline,
which the speed-ups did not make).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: main before the compiled record scan and the analysis speed-ups.
BASELINE = "4ea2c1f"
OUTPUTS = ("metrics.json", "series.csv", "objective.png", "trajectory.png", "nees.png")
#: the key of ``cpu_s`` that holds the fixed cost of a new process (this tree's code)
FIXED_KEY = "new, fixed cost of a process"


def _unpack(ref: str, into: Path) -> Path:
    archive = into / "baseline.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), ref], check=True)
    tree = into / "baseline"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    return tree


def _copy_cell(cell: Path, to: Path) -> Path:
    """The cell's run files hard-linked (copied where links fail) and its cell.json copied."""
    to.mkdir(parents=True)
    for f in cell.iterdir():
        if f.suffix == ".mcap":
            try:
                os.link(f, to / f.name)
            except OSError:
                shutil.copy2(f, to / f.name)
        elif f.name == "cell.json":
            shutil.copy2(f, to / f.name)
    return to


def _child(tree: Path, cmd: list[str], cwd: Path) -> tuple[float, str]:
    """CPU seconds (user + system, the OS's accounting of the waited-for child) of ``cmd``
    run with ``tree``'s code first on its path, and its stdout; a failure ends the bench."""
    env = dict(os.environ, PYTHONPATH=str(tree), RERUN_ANALYTICS="0")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"analysis_speed: {' '.join(cmd)} exited {proc.returncode}:\n"
                         f"{proc.stderr}")
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), proc.stdout


def _analyze(tree: Path, cell: Path, figures: bool) -> tuple[float, str]:
    """CPU seconds (user + system) of one aoa-analyze child on ``cell``, and its stdout."""
    cmd = [sys.executable, "-m", "analysis.cli", str(cell), "--jobs", "1"]
    cpu, stdout = _child(tree, cmd + ([] if figures else ["--no-figures"]), cell.parent)
    return cpu, stdout.replace(str(cell), "CELL")


#: A child that analyses one copy of the cell (warm-up: imports, numba's caches, matplotlib's
#: mathtext parser) and prints the CPU seconds of analysing a second copy: the cost of one
#: more cell in a process that has analysed one, as a worker of a sweep's analysis pays it.
_WARM = """
import resource, sys
from analysis.cli import analyze_cell
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
figures = sys.argv[3] == "1"
analyze_cell(sys.argv[1], figures=figures)
t0 = cpu()
analyze_cell(sys.argv[2], figures=figures)
print(cpu() - t0)
"""


#: A child that does only what every new aoa-analyze process pays before its analysis.
_FIXED = """
import sys
import numpy, scipy.special
from pipeline.log_reader import read_run
read_run(sys.argv[1])
"""


def _fixed_cost(tree: Path, run_file: Path) -> float:
    """CPU seconds of a child that imports what the analysis needs and reads ``run_file``:
    the least a new aoa-analyze process of ``tree`` costs."""
    return _child(tree, [sys.executable, "-c", _FIXED, str(run_file)], run_file.parent)[0]


def _analyze_warm(tree: Path, first: Path, second: Path, figures: bool) -> float:
    cmd = [sys.executable, "-c", _WARM, str(first), str(second), "1" if figures else "0"]
    return float(_child(tree, cmd, first.parent)[1].split()[-1])


def measure(cell, baseline: str = BASELINE, repeats: int = 5) -> dict:
    """CPU seconds of aoa-analyze on ``cell`` by the baseline's code and this tree's,
    with and without figures (module docstring): medians, lowest, highest, the ratio of
    the medians, whether every output was byte-identical, the load averages."""
    cell = Path(cell)
    runs = sum(1 for f in cell.glob("run_*.mcap"))
    trees = {}
    cpu: dict[str, list[float]] = {}
    differing: dict[str, list[str]] = {}
    metrics_diff: dict[str, list[str]] = {}
    load = list(os.getloadavg())
    with tempfile.TemporaryDirectory(prefix="aoa-analysis-speed-") as tmp:
        tmp = Path(tmp)
        trees = {"old": _unpack(baseline, tmp), "new": ROOT}
        for repeat in range(repeats + 1):  # round 0 warms up (numba's caches, page cache)
            outputs = {}
            for figures in (True, False):
                for name, tree in trees.items():
                    key = f"{name}, {'figures' if figures else 'no figures'}"
                    copy = _copy_cell(cell, tmp / f"r{repeat}" / key.replace(", ", "_").replace(" ", "_") / cell.name)
                    seconds, stdout = _analyze(tree, copy, figures)
                    if repeat:
                        cpu.setdefault(key, []).append(seconds)
                        warm = _analyze_warm(tree, _copy_cell(cell, copy.parent / "warm1" / cell.name),
                                             _copy_cell(cell, copy.parent / "warm2" / cell.name),
                                             figures)
                        cpu.setdefault(f"{key}, warm process", []).append(warm)
                        if name == "new" and not figures:
                            cpu.setdefault(FIXED_KEY, []).append(
                                _fixed_cost(tree, min(copy.glob("run_*.mcap"))))
                    outputs[key] = {"stdout": stdout.encode(), **{
                        f: (copy / f).read_bytes() if (copy / f).exists() else None
                        for f in OUTPUTS if figures or f.endswith((".json", ".csv"))}}
            for kind in ("figures", "no figures"):
                old, new = outputs[f"old, {kind}"], outputs[f"new, {kind}"]
                for f in old:
                    if old[f] != new[f] and f not in differing.setdefault(kind, []):
                        differing[kind].append(f)
                if old["metrics.json"] != new["metrics.json"]:
                    m_old, m_new = (json.loads(x) for x in (old["metrics.json"], new["metrics.json"]))
                    metrics_diff = {"changed": sorted(k for k in m_old if m_old[k] != m_new.get(k)),
                                    "new": sorted(k for k in m_new if k not in m_old)}
            shutil.rmtree(tmp / f"r{repeat}")
    stats = {key: {"median_s": statistics.median(v), "min_s": min(v), "max_s": max(v),
                   "values_s": v} for key, v in cpu.items()}
    return {"cell": cell.name, "runs": runs, "baseline": baseline, "repeats": repeats,
            "cpu_s": stats,
            "speedup": {kind: stats[f"old, {kind}"]["median_s"] / stats[f"new, {kind}"]["median_s"]
                        for kind in ("figures", "no figures", "figures, warm process",
                                     "no figures, warm process")},
            "outputs_identical": not any(differing.values()),
            "outputs_differing": differing, "metrics_json_difference": metrics_diff,
            "load_average": load + list(os.getloadavg()),
            "measured": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def print_result(result: dict) -> None:
    print(f"  aoa-analyze --jobs 1, {result['runs']}-run cell, {result['repeats']} repeats, "
          f"CPU s median (min-max):")
    for key, v in result["cpu_s"].items():
        print(f"    {key:<28} {v['median_s']:.2f} ({v['min_s']:.2f}-{v['max_s']:.2f})")
    print("    old / new: " + ", ".join(f"{kind} x{v:.2f}" for kind, v in result["speedup"].items())
          + "; outputs identical: "
          f"{result['outputs_identical']}; load {result['load_average'][0]:.2f} before, "
          f"{result['load_average'][3]:.2f} after")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", type=Path, help="a cell directory (run_*.mcap, cell.json)")
    parser.add_argument("--baseline", default=BASELINE)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    result = measure(args.cell, args.baseline, args.repeats)
    print_result(result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
