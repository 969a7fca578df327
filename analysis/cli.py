"""``aoa-analyze PATH``: metrics, series, tables and figures for a cell or a sweep.

PATH is a cell directory (run_0000.mcap ... + cell.json) or a sweep directory whose
sub-directories (any depth) are cells. Per cell it writes ``metrics.json``,
``series.csv`` (t, A, Jbar, pcrlb, nees per step; empty field = not computable) and,
unless ``--no-figures``, ``objective.png``, ``trajectory.png``, ``nees.png``. For a sweep
it writes ``summary.csv`` (one row per cell) in PATH, the Tables 2-3 files when the cells
form that experiment (``table2.md/.csv/.tex``, ``table3.*``, printed too) and sweep figures.

Bad input (missing path, no runs, every file damaged) gives one line on stderr and a
non-zero exit, never a traceback. A metric that cannot be computed is ``null`` in
metrics.json with its reason under ``missing``; NaN/Inf are never written as numbers.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import metrics as M
from .load import CellError, describe, find_cells, label, load_cell

PROG = "aoa-analyze"
#: metrics.json keys, in order (the planner's parameters follow "planner").
SCALAR_KEYS = ("avg_objective", "avg_objective_ci", "avg_objective_theoretical",
               "settling_time_s", "settling_time_ci", "settling_time_theoretical_s",
               "avg_pcrlb", "nees_mean", "nees_in_band_fraction",
               "decision_time_ms_median", "decision_time_ms_p95")
SERIES_COLUMNS = ("t", "A", "Jbar", "pcrlb", "nees")


def default_window_s(config: dict) -> float:
    """``scenario.window_s`` if set, else 200 s for runs up to 500 s and 500 s beyond."""
    sc = (config or {}).get("scenario") or {}
    if sc.get("window_s") is not None:
        return float(sc["window_s"])
    duration = float(sc.get("duration", 500.0))
    return 200.0 if duration <= 500.0 else 500.0


def _pcrlb(cell):
    """(series (K+1,), None) or (None, reason)."""
    a = cell.arrays
    need = [k for k in ("truth", "omega", "beacons", "heard") if k not in a]
    if need:
        return None, f"runs lack {need}"
    sc = (cell.config or {}).get("scenario") or {}
    if sc.get("P0") is None:
        return None, "the config has no scenario.P0"
    try:
        model = M.model_params_from(cell.model, sc)
        P0 = np.diag(np.asarray(sc["P0"], dtype=float).reshape(3))
        series = M.pcrlb_det(a["truth"], a["omega"], a["beacons"], a["heard"], P0, model)
    except ImportError as exc:
        return None, f"aoa_ipp.bounds.pcrlb is not available ({exc})"
    except Exception as exc:  # noqa: BLE001 - the bound is an extra; report, do not abort
        return None, f"PCRLB failed: {type(exc).__name__}: {exc}"
    series = np.asarray(series, dtype=float)
    if series.shape != cell.t.shape:
        return None, f"PCRLB has shape {series.shape}, expected {cell.t.shape}"
    return series, None


def _json_clean(x):
    """Replace non-finite floats by None recursively (metrics.json never holds NaN/Inf)."""
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def analyze_cell(cell_dir, window_s: float | None = None, band: float = M.DEFAULT_BAND,
                 n_boot: int = M.DEFAULT_BOOTSTRAP, seed: int = M.DEFAULT_SEED,
                 figures: bool = True) -> tuple[dict, object]:
    """Analyse one cell: write metrics.json, series.csv (and figures); return (metrics, cell).

    Raises :class:`analysis.load.CellError` when the cell has nothing to analyse.
    """
    cell = load_cell(cell_dir)
    desc = describe(cell.config)
    w = float(window_s) if window_s is not None else default_window_s(cell.config)
    pc, pc_reason = _pcrlb(cell)
    a = cell.arrays
    cm = M.summarize(cell.t, a["truth"], a["estimate"], a["covariance"],
                     decision_time_s=a.get("decision_time_s"), pcrlb_series=pc,
                     window_s=w, band=band, n_boot=n_boot, seed=seed, pcrlb_reason=pc_reason)
    failed = [p for p in cell.problems if p.kind == "failed"]
    covered = {p.file for p in cell.problems}
    failed_list = [{"file": p.file, "error": p.problem} for p in failed]
    failed_list += [{"file": f"run_{i:04d}.mcap", "error": msg} for i, msg in sorted(cell.failed_runs.items())
                    if f"run_{i:04d}.mcap" not in covered]
    out = dict(desc)
    out["runs"] = cell.runs_expected if cell.runs_expected is not None else cell.n_runs
    out["steps"] = cell.n_steps
    out["window_s"] = w
    out["band"] = float(band)
    for key in SCALAR_KEYS:
        out[key] = cm.scalars.get(key)
    out["runs_used"] = cell.n_runs
    out["runs_failed"] = len(failed_list)
    out["damaged_files"] = [p.to_dict() for p in cell.problems if p.kind != "failed"]
    out["failed_runs"] = failed_list
    out["divergent_runs"] = [int(cell.run_index[i]) for i in cm.scalars.get("divergent_runs", [])]
    out["avg_objective_without_divergent"] = cm.scalars.get("avg_objective_without_divergent")
    out["nees_mean_without_divergent"] = cm.scalars.get("nees_mean_without_divergent")
    out["missing"] = cm.missing
    out["nees_band"] = cm.scalars.get("nees_band")
    out["bootstrap"] = {"resamples": int(n_boot), "seed": int(seed),
                        "avg_objective_method": "bootstrap over runs, log-basic interval",
                        "settling_time_method": "delete-d jackknife over runs (Shao & Wu 1989), "
                                                f"d = {cm.scalars.get('jackknife_delete')}, 500 subsets",
                        "settling_unsettled_fraction": cm.scalars.get("jackknife_unsettled_fraction")}
    out["pcrlb_range_term"] = True
    out["steps_note"] = "steps = K+1 logged time steps per run (k = 0 is the initial state)"
    out["label"] = label(desc)
    out["run_index"] = [int(i) for i in cell.run_index]
    out = _json_clean(out)
    path = Path(cell_dir)
    (path / "metrics.json").write_text(json.dumps(out, indent=2, allow_nan=False) + "\n")
    _write_series(path / "series.csv", cm.series)
    if figures:
        try:
            _cell_figures(path, cell, cm, out)
        except Exception as exc:  # noqa: BLE001 - figures must not cost the numbers
            print(f"{PROG}: {path}: figures failed: {type(exc).__name__}: {exc}", file=sys.stderr)
    return out, cell


def _fmt_csv(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _write_series(path: Path, series: dict) -> None:
    cols = [np.asarray(series[c], dtype=float) for c in SERIES_COLUMNS]
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(SERIES_COLUMNS)
        for row in zip(*(c.tolist() for c in cols)):
            w.writerow([_fmt_csv(v) for v in row])


def _cell_figures(path: Path, cell, cm, out) -> None:
    from . import figures as F

    title = out["label"] + f" ({cell.n_runs} runs)"
    F.objective_figure(cm.series, title, path / "objective.png")
    a = cell.arrays
    F.trajectory_figure(cell.t, a["truth"], a["estimate"], a["beacons"], title,
                        path / "trajectory.png")
    F.nees_figure(cell.t, cm.series["nees"], tuple(out["nees_band"]), cell.n_runs, title,
                  path / "nees.png")


SUMMARY_COLUMNS = ("cell", "label", "scenario", "planner", "l", "m", "branch", "objective",
                   "r_near", "n_samples", "runs", "runs_used", "runs_failed", "damaged_files",
                   "steps", "window_s", "band", "avg_objective", "avg_objective_ci_low",
                   "avg_objective_ci_high", "avg_objective_theoretical", "settling_time_s",
                   "settling_time_ci_low", "settling_time_ci_high", "settling_time_theoretical_s",
                   "avg_pcrlb", "nees_mean", "nees_in_band_fraction", "decision_time_ms_median",
                   "decision_time_ms_p95", "divergent_runs", "avg_objective_without_divergent",
                   "nees_mean_without_divergent", "error")


def _summary_row(rel: str, m: dict | None, error: str | None) -> list:
    m = m or {}
    row = {"cell": rel, "error": error or ""}
    for k in SUMMARY_COLUMNS:
        if k in ("cell", "error"):
            continue
        if k.endswith("_ci_low") or k.endswith("_ci_high"):
            base = k.rsplit("_", 2)[0] + "_ci"
            ci = m.get(base)
            row[k] = None if not ci else ci[0 if k.endswith("low") else 1]
        elif k in ("damaged_files", "divergent_runs"):
            row[k] = len(m[k]) if k in m else None
        else:
            row[k] = m.get(k)
    return [_fmt_csv(row[k]) for k in SUMMARY_COLUMNS]


def _brief(m: dict) -> str:
    def g(key, fmt):
        v = m.get(key)
        return "n/a" if v is None else fmt.format(v)
    text = (f"{m['runs_used']}/{m['runs']} runs, avg objective {g('avg_objective', '{:.3g}')}, "
            f"settling {g('settling_time_s', '{:.0f}')} s, NEES {g('nees_mean', '{:.2f}')}")
    div = m.get("divergent_runs") or []
    if div:
        shown = ", ".join(str(r) for r in div[:5]) + (", ..." if len(div) > 5 else "")
        text += (f"; {len(div)} divergent run(s) (final-window NEES > {M.DIVERGENCE_NEES:g}: "
                 f"{shown}), without them avg objective "
                 f"{g('avg_objective_without_divergent', '{:.3g}')}, NEES "
                 f"{g('nees_mean_without_divergent', '{:.2f}')}")
    return text


def _print_cell(m: dict, rel: str) -> None:
    print(f"{rel}: {m['label']}")
    for key in ("runs", "runs_used", "runs_failed", "steps", "window_s") + SCALAR_KEYS:
        v = m.get(key)
        text = "n/a (" + m["missing"].get(key, "not computed") + ")" if v is None else v
        print(f"  {key:30s} {text}")
    for p in m["damaged_files"]:
        lost = "" if p["steps_lost"] is None else f" ({p['steps_lost']} steps lost)"
        print(f"  skipped {p['file']}: {p['problem']}{lost}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("path", help="a cell directory or a sweep directory of cells")
    p.add_argument("--window-s", type=float, default=None,
                   help="final window in s (default: scenario.window_s, else 200 s for <=500 s runs, 500 s beyond)")
    p.add_argument("--band", type=float, default=M.DEFAULT_BAND,
                   help="settling band as a fraction of the log10 excursion (default 0.05)")
    p.add_argument("--bootstrap", type=int, default=M.DEFAULT_BOOTSTRAP,
                   help="bootstrap resamples for the 95%% intervals (0 disables; default 1000)")
    p.add_argument("--seed", type=int, default=M.DEFAULT_SEED, help="bootstrap seed (default 0)")
    p.add_argument("--no-figures", action="store_true", help="do not write PNG figures")
    return p


def _fail(msg: str, code: int = 2) -> int:
    print(f"{PROG}: {msg}", file=sys.stderr)
    return code


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["compare"]:  # aoa-analyze compare A B (analysis/compare.py)
        from .compare import main as compare_main
        return compare_main(argv[1:])
    args = build_parser().parse_args(argv)
    root = Path(args.path)
    if not root.exists():
        return _fail(f"{root}: no such file or directory")
    if not root.is_dir():
        return _fail(f"{root}: not a directory (give a cell or sweep directory)")
    if not (0 < args.band < 1):
        return _fail(f"--band must be in (0, 1), got {args.band}")
    if args.window_s is not None and not (args.window_s > 0):
        return _fail(f"--window-s must be > 0, got {args.window_s}")
    if args.bootstrap < 0:
        return _fail(f"--bootstrap must be >= 0, got {args.bootstrap}")
    cells = find_cells(root)
    if not cells:
        return _fail(f"{root}: no cells found (no cell.json or run_*.mcap below it)")
    single = cells == [root]
    results: list[tuple[str, dict | None, str | None]] = []
    n = len(cells)
    for i, cdir in enumerate(cells, 1):
        rel = "." if cdir == root else str(cdir.relative_to(root))
        try:
            m, cell = analyze_cell(cdir, args.window_s, args.band, args.bootstrap, args.seed,
                                   figures=not args.no_figures)
        except CellError as exc:
            results.append((rel, None, str(exc)))
            print(f"[{i}/{n}] {rel}: FAILED - {exc}", file=sys.stderr)
            continue
        except Exception as exc:  # noqa: BLE001 - one bad cell must not hide the others
            results.append((rel, None, f"{cdir}: {type(exc).__name__}: {exc}"))
            print(f"[{i}/{n}] {rel}: FAILED - {type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        results.append((rel, m, None))
        print(f"[{i}/{n}] {rel}: {_brief(m)}", file=sys.stderr)
        for p in cell.problems:
            print(f"    skipped {p}", file=sys.stderr)

    ok = [(rel, m) for rel, m, err in results if m is not None]
    if single:
        if not ok:
            return _fail(results[0][2], 1)
        _print_cell(ok[0][1], str(root))
        return 0

    with open(root / "summary.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(SUMMARY_COLUMNS)
        for rel, m, err in results:
            w.writerow(_summary_row(rel, m, err))
    print(f"wrote {root / 'summary.csv'} ({len(results)} cells, {len(ok)} analysed)")

    from .tables import to_terminal, write_tables
    tables = write_tables([m for _, m in ok], root)
    for t in tables:
        print()
        print(to_terminal(t), end="")
    if tables:
        print(f"\nwrote {root}/table2.{{md,csv,tex}} and table3.{{md,csv,tex}}")
    figure_error = None
    if not args.no_figures and ok:
        try:
            _sweep_figures(root, ok, tables)
        except Exception as exc:  # noqa: BLE001 - figures must not cost the numbers
            figure_error = f"{root}: sweep figures failed: {type(exc).__name__}: {exc}"
            print(f"{PROG}: {figure_error}", file=sys.stderr)
    failed = [(rel, err) for rel, m, err in results if m is None]
    if not ok:
        return _fail(f"{root}: none of the {n} cells could be analysed", 1)
    if failed:
        print(f"{PROG}: {len(failed)} of {n} cells could not be analysed: "
              + ", ".join(rel for rel, _ in failed), file=sys.stderr)
        return 1
    return 1 if figure_error else 0


def _sweep_figures(root: Path, ok: list, tables: list) -> None:
    from . import figures as F

    rows = [m for _, m in ok]
    labels = [m["label"] for m in rows]
    if len(set(labels)) < len(labels):  # cells differ in more than the planner
        labels = [rel for rel, _ in ok]
    F.avg_objective_bars(rows, labels, root / "avg_objective.png", root.name)
    F.decision_time_figure(rows, root / "decision_time.png", root.name)
    for t in tables:
        F.table_heatmap(t, root / f"{t['which']}_heatmap.png")


#: Alias: an older pyproject named the console script ``analysis.cli:analyze_main``, and a
#: venv installed from it keeps that entry point until ``pip install -e .`` is re-run.
analyze_main = main


if __name__ == "__main__":
    sys.exit(main())
