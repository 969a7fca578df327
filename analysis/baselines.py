"""Regression check of results against stored baselines.

    python -m analysis.baselines write RESULTS_DIR BASELINE_DIR
    python -m analysis.baselines check RESULTS_DIR BASELINE_DIR

``write`` copies every cell's ``metrics.json`` under RESULTS_DIR to the same relative path
under BASELINE_DIR. ``check`` compares each baseline cell with the result of the same
relative path, metric by metric within the tolerances of the metrics table
(:data:`analysis.metrics.METRICS`, :func:`tolerances`), prints a table (cell, metric,
baseline, now, tolerance, verdict) and exits 1 on a regression or a missing cell (2 on
bad input). Decision times are not compared: they measure the machine, not the method.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

from analysis import metrics as M

PROG = "python -m analysis.baselines"


def _cells(root: Path) -> dict[str, Path]:
    """relative cell path -> metrics.json, for every metrics.json under root."""
    return {("." if f.parent == root else str(f.parent.relative_to(root))): f
            for f in sorted(root.rglob("metrics.json"))}


def _num(x):
    return x if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


def tolerances() -> dict[str, M.Tolerance]:
    """metric key -> :class:`analysis.metrics.Tolerance`, for the compared rows of the table."""
    return {key: m.tolerance for key, m in M.METRICS.items() if m.tolerance is not None}


def compare_metric(metric: str, base, now) -> tuple[str, str]:
    """(verdict, tolerance text) of one metric: ok, REGRESSION, or new (baseline missing)."""
    tolerance = tolerances()[metric]
    kind, tol, tol_text = tolerance.kind, tolerance.value, tolerance.text()
    b, n = _num(base), _num(now)
    if b is None and n is None:
        return "ok (both missing)", tol_text
    if b is None:
        return "new", tol_text
    if n is None:
        return "REGRESSION (now missing)", tol_text
    if kind == "log10":
        if b <= 0 or n <= 0:
            return ("ok" if b == n else "REGRESSION"), tol_text
        d = abs(math.log10(n) - math.log10(b))
    else:
        d = abs(n - b)
    return ("ok" if d <= tol else "REGRESSION"), tol_text


def check(results: Path, baseline: Path) -> tuple[list[list[str]], bool]:
    """Rows (cell, metric, baseline, now, tolerance, verdict) and whether all passed."""
    base_cells, now_cells = _cells(baseline), _cells(results)
    rows, ok = [], True
    for rel, bfile in base_cells.items():
        bm = json.loads(bfile.read_text())
        if rel not in now_cells:
            rows.append([rel, "-", "-", "-", "-", "MISSING CELL"])
            ok = False
            continue
        nm = json.loads(now_cells[rel].read_text())
        for metric in tolerances():
            verdict, tol = compare_metric(metric, bm.get(metric), nm.get(metric))
            ok &= not verdict.startswith("REGRESSION")
            rows.append([rel, metric, _fmt(bm.get(metric)), _fmt(nm.get(metric)), tol, verdict])
    for rel in now_cells:
        if rel not in base_cells:
            rows.append([rel, "-", "-", "-", "-", "new cell (no baseline)"])
    return rows, ok


def _fmt(x) -> str:
    v = _num(x)
    return "n/a" if v is None else f"{v:.4g}"


def format_rows(rows: list[list[str]]) -> str:
    head = ["cell", "metric", "baseline", "now", "tolerance", "verdict"]
    allrows = [head] + rows
    w = [max(len(r[i]) for r in allrows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(wi) for c, wi in zip(r, w)).rstrip() for r in allrows) + "\n"


def write(results: Path, baseline: Path) -> int:
    cells = _cells(results)
    for rel, f in cells.items():
        dest = baseline / rel / "metrics.json"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest)
    return len(cells)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("command", choices=("check", "write"))
    p.add_argument("results", type=Path, help="directory analysed by aoa-analyze")
    p.add_argument("baseline", type=Path, help="directory of stored baseline metrics.json files")
    a = p.parse_args(argv)
    if not a.results.is_dir():
        print(f"{PROG}: {a.results}: not a directory", file=sys.stderr)
        return 2
    if a.command == "write":
        n = write(a.results, a.baseline)
        if n == 0:
            print(f"{PROG}: {a.results}: no metrics.json (run aoa-analyze first)", file=sys.stderr)
            return 2
        print(f"wrote {n} baseline cells to {a.baseline}")
        return 0
    if not a.baseline.is_dir() or not _cells(a.baseline):
        print(f"{PROG}: {a.baseline}: no baseline metrics.json files", file=sys.stderr)
        return 2
    rows, ok = check(a.results, a.baseline)
    print(format_rows(rows), end="")
    print("PASS" if ok else "FAIL: regression or missing cell")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
