"""Regression check of results against stored baselines, paired over runs.

    python -m analysis.baselines write RESULTS_DIR BASELINE_DIR
    python -m analysis.baselines check RESULTS_DIR BASELINE_DIR

``write`` copies every cell's ``metrics.json`` under RESULTS_DIR to the same relative path
under BASELINE_DIR and stores beside it ``runs.npz``: each run's final-window values
(:data:`PAIRED`, :func:`run_values`).

``check`` compares each baseline cell with the result of the same relative path. Run i of
a CI cell sees the same beacons and noises every time (its random streams come from the
seed and the run index), so a metric built from per-run values is compared *paired*: the
runs are resampled with replacement (the same resamples for baseline and now), and the
95 % percentile interval of the replicates' relative shift ``now / baseline - 1`` says
whether the shift is significant. A metric fails when its shift is significant and its
size exceeds :data:`SHIFT_THRESHOLD` (5 %). The statistical reasoning:

- a change of the science (a noise variance, the filter's spread) moves every run the
  same way, so the paired shift has an interval far narrower than one cell's sampling
  interval (which is what the tolerances of the metrics table are as wide as);
- a change confined to k runs (trajectories that flipped at a last-bit tie on another
  numpy build) is never significant for k <= 3 with N >= 30 runs: a resample leaves all k
  out with probability ``(1 - k/N)^N`` (>= 4.3 % for k = 3, N = 32; about e^-k for large
  N), and such a resample's shift is exactly 0, so at least 2.5 % of the replicates sit at
  0 and the 95 % interval contains it; more flipped runs are stopped by the threshold;
- below the threshold a significant shift passes: rounding-level changes of every run
  (another BLAS) are significant and tiny.

The metrics without per-run values (settling times, the share of NEES in its band: they
rest on whole series, not on a final window) and cells without ``runs.npz`` are compared
within the tolerances of the metrics table (:data:`analysis.metrics.METRICS`,
:func:`tolerances`). Per metric ``check`` prints the baseline, now, the paired shift with
its interval, and the verdict: ``identical`` when every value (metrics and per-run values)
equals the baseline bit for bit, as on the platform that wrote it. Exit 1 on a
regression or a missing cell, 2 on bad input. Decision times are not compared: they
measure the machine, not the method.
"""
from __future__ import annotations

import argparse
import io
import json
import math
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np

from analysis import metrics as M

PROG = "python -m analysis.baselines"
#: The per-run values of a baseline cell, beside its metrics.json.
RUNS_FILE = "runs.npz"
#: A significant paired shift larger than this (relative) fails the check.
SHIFT_THRESHOLD = 0.05
#: Paired resamples of the runs and their seed (the check is repeatable).
PAIRED_RESAMPLES = 2000
PAIRED_SEED = 0
PAIRED_LEVEL = 0.95

#: Metric key -> the per-run value of :func:`run_values` it is compared on. ``errors`` are
#: each run's final-window errors (N, W, 3), the metric their A_k averaged over the window
#: (:func:`analysis.metrics.actual_objective`); the others are (N,) per-run values whose
#: mean over runs is the metric.
PAIRED = {
    "avg_objective": "errors",
    "avg_objective_theoretical": "det_p",
    "avg_pcrlb": "pcrlb",
    "nees_mean": "nees",
}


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
    """(verdict, tolerance text) of one metric within its tolerance: ok, REGRESSION, or new."""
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


# --------------------------------------------------------------------------- per-run values
def run_values(cell_dir, window_s: float) -> dict[str, np.ndarray]:
    """Each stacked run's final-window values of the cell at ``cell_dir``.

    ``run_index`` (N,); ``errors`` (N, W, 3) the errors ``x - xhat`` over the W steps of the
    final window; ``det_p`` (N,) each run's window mean of ``det P_k|k``; ``pcrlb`` (N,) its
    window mean of ``det J_k^-1`` (absent when the bound cannot be had); ``nees`` (N,) its
    NEES averaged over all steps (what ``nees_mean`` averages over runs).
    """
    from analysis.cli import _pcrlb
    from analysis.load import load_cell

    cell = load_cell(cell_dir)
    a, t = cell.arrays, cell.t
    e = M.errors(a["truth"], a["estimate"])
    out = {"run_index": np.asarray(cell.run_index, dtype=np.int64),
           "errors": e[:, M.final_window(t, window_s)],
           "det_p": M.window_mean(M.det3x3(a["covariance"]), t, window_s),
           "nees": M.nees(e, a["covariance"]).mean(axis=1)}
    bound, _ = _pcrlb(cell, per_run=True)
    if bound is not None:
        out["pcrlb"] = M.window_mean(bound, t, window_s)
    return out


def save_values(path: Path, values: dict[str, np.ndarray]) -> None:
    """Write ``values`` as an .npz (a zip of .npy arrays) whose bytes depend only on the
    values: fixed member dates, so an unchanged baseline rewrites to the same file."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name in sorted(values):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(values[name]), allow_pickle=False)
            z.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)),
                       buf.getvalue(), compress_type=zipfile.ZIP_DEFLATED)


def load_values(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {name: z[name] for name in z.files}


# --------------------------------------------------------------------------- paired shift
def _window_objective(e):
    """The average objective of final-window errors: (..., N, W, 3) -> mean_k A_k."""
    return M.actual_objective(e).mean(axis=-1)


def paired_shift(kind: str, base, now, n_boot: int = PAIRED_RESAMPLES, seed: int = PAIRED_SEED,
                 level: float = PAIRED_LEVEL) -> tuple[float, float, float]:
    """Relative shift ``now / base - 1`` of a metric of paired runs and its percentile
    interval over resamples of the runs -> (shift, lo, hi).

    ``base``, ``now``: the per-run values of the same runs in the same order, (N, W, 3)
    errors for ``kind = "errors"`` (the metric is the window mean of A_k,
    :func:`analysis.metrics.bootstrap_objective` draws the resamples) or (N,) values whose
    mean is the metric. Both sides use the same resamples (same seed and N), which is what
    pairs them. Replicates with a non-positive or non-finite baseline are left out.
    """
    base, now = np.asarray(base, dtype=float), np.asarray(now, dtype=float)
    if kind == "errors":
        point = _window_objective(now) / _window_objective(base) - 1.0
        rb = M.bootstrap_objective(base, n_boot=n_boot, seed=seed).mean(axis=1)
        rn = M.bootstrap_objective(now, n_boot=n_boot, seed=seed).mean(axis=1)
    else:
        point = now.mean() / base.mean() - 1.0
        n = base.shape[0]
        idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
        rb, rn = base[idx].mean(axis=1), now[idx].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        reps = rn / rb - 1.0
    reps = reps[np.isfinite(reps) & (rb > 0)]
    if reps.size == 0 or not np.isfinite(point):
        return float(point), float("nan"), float("nan")
    alpha = 1.0 - level
    lo, hi = np.percentile(reps, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(point), float(lo), float(hi)


def paired_verdict(shift: float, lo: float, hi: float,
                   threshold: float = SHIFT_THRESHOLD) -> str:
    """REGRESSION when the interval excludes 0 and ``|shift| > threshold``, else ok (why)."""
    if not (np.isfinite(lo) and np.isfinite(hi) and np.isfinite(shift)):
        return "REGRESSION (paired shift undefined)"
    significant = lo > 0 or hi < 0
    if significant and abs(shift) > threshold:
        return f"REGRESSION (significant, |shift| > {100 * threshold:g} %)"
    if significant:
        return f"ok (significant, |shift| <= {100 * threshold:g} %)"
    return "ok (not significant)"


def _pair(base: dict, now: dict) -> tuple[np.ndarray, np.ndarray]:
    """Positions in ``base`` and ``now`` of their common run indices, in run order."""
    common, ib, i_n = np.intersect1d(base["run_index"], now["run_index"], return_indices=True)
    return ib, i_n


def _identical(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and bool(
            np.all((a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b))
    return a == b


# --------------------------------------------------------------------------- the check
def compare_cell(rel: str, bm: dict, nm: dict, bvals: dict | None, nvals: dict | None,
                 threshold: float = SHIFT_THRESHOLD) -> list[list[str]]:
    """Rows (cell, metric, baseline, now, shift, interval, verdict) of one cell.

    ``bm``/``nm``: the baseline's and the result's metrics.json; ``bvals``/``nvals``: their
    per-run values (:func:`run_values`), or None to compare within tolerances only.
    """
    rows = []
    paired = bvals is not None and nvals is not None
    if paired:
        ib, i_n = _pair(bvals, nvals)
        same_values = all(_identical(bvals[k], nvals.get(k)) for k in bvals) and \
            set(bvals) == set(nvals)
    for metric in tolerances():
        b, n = bm.get(metric), nm.get(metric)
        head = [rel, metric, _fmt(b), _fmt(n)]
        key = PAIRED.get(metric)
        if paired and key in bvals and key in nvals and len(ib) >= M.MIN_RUNS_FOR_A:
            if same_values and _identical(b, n):
                rows.append(head + ["0", "-", "identical"])
                continue
            shift, lo, hi = paired_shift(key, bvals[key][ib], nvals[key][i_n])
            verdict = paired_verdict(shift, lo, hi, threshold)
            interval = f"[{100 * lo:+.2f}, {100 * hi:+.2f}] %"
            if len(ib) < len(bvals["run_index"]):
                verdict += f" ({len(ib)} of {len(bvals['run_index'])} runs paired)"
            rows.append(head + [f"{100 * shift:+.2f} %", interval, verdict])
            continue
        if paired and same_values and _identical(b, n):
            rows.append(head + ["0" if _num(b) is not None else "-", "-", "identical"])
            continue
        verdict, tol = compare_metric(metric, b, n)
        kind = M.METRICS[metric].tolerance.kind
        if _num(b) is None or _num(n) is None:
            shift = "-"
        elif kind == "log10" and b > 0 and n > 0:
            shift = f"{math.log10(n) - math.log10(b):+.3f} dec"
        else:
            shift = f"{n - b:+.3g}"
        rows.append(head + [shift, f"tolerance {tol}", verdict])
    return rows


def check(results: Path, baseline: Path, threshold: float = SHIFT_THRESHOLD
          ) -> tuple[list[list[str]], bool, bool]:
    """Rows (cell, metric, baseline, now, shift, interval, verdict), whether all passed and
    whether every value was identical."""
    base_cells, now_cells = _cells(baseline), _cells(results)
    rows, ok, identical = [], True, True
    for rel, bfile in base_cells.items():
        bm = json.loads(bfile.read_text())
        if rel not in now_cells:
            rows.append([rel, "-", "-", "-", "-", "-", "MISSING CELL"])
            ok = identical = False
            continue
        nm = json.loads(now_cells[rel].read_text())
        bvals = nvals = None
        if (bfile.parent / RUNS_FILE).is_file():
            from analysis.load import CellError

            bvals = load_values(bfile.parent / RUNS_FILE)
            try:
                nvals = run_values(now_cells[rel].parent,
                                   float(nm.get("window_s") or bm["window_s"]))
            except CellError as exc:
                rows.append([rel, "-", "-", "-", "-", "-", f"REGRESSION (runs unreadable: {exc})"])
                ok = identical = False
                continue
        cell_rows = compare_cell(rel, bm, nm, bvals, nvals, threshold)
        ok &= not any(r[-1].startswith("REGRESSION") for r in cell_rows)
        identical &= all(r[-1] == "identical" for r in cell_rows)
        rows += cell_rows
    for rel in now_cells:
        if rel not in base_cells:
            rows.append([rel, "-", "-", "-", "-", "-", "new cell (no baseline)"])
            identical = False
    return rows, ok, identical


def _fmt(x) -> str:
    v = _num(x)
    return "n/a" if v is None else f"{v:.4g}"


def format_rows(rows: list[list[str]]) -> str:
    head = ["cell", "metric", "baseline", "now", "shift", "95% interval", "verdict"]
    allrows = [head] + rows
    w = [max(len(r[i]) for r in allrows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(wi) for c, wi in zip(r, w)).rstrip() for r in allrows) + "\n"


def write(results: Path, baseline: Path) -> int:
    """Copy each cell's metrics.json and store its per-run values; the number of cells."""
    cells = _cells(results)
    for rel, f in cells.items():
        dest = baseline / rel / "metrics.json"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest)
        window_s = float(json.loads(f.read_text())["window_s"])
        save_values(dest.parent / RUNS_FILE, run_values(f.parent, window_s))
    return len(cells)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("command", choices=("check", "write"))
    p.add_argument("results", type=Path, help="directory analysed by aoa-analyze")
    p.add_argument("baseline", type=Path, help="directory of stored baselines (metrics.json, runs.npz)")
    p.add_argument("--threshold", type=float, default=SHIFT_THRESHOLD,
                   help="relative paired shift above which a significant change fails (default 0.05)")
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
    rows, ok, identical = check(a.results, a.baseline, a.threshold)
    print(format_rows(rows), end="")
    if identical:
        print("PASS: identical (every value equals the baseline)")
    else:
        print("PASS" if ok else "FAIL: regression or missing cell")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
