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
import os
import sys
from pathlib import Path

import numpy as np

from . import metrics as M
from .load import CellError, describe, find_cells, label, load_cell
from .replications import group_cells, replicated_row, replication_key

PROG = "aoa-analyze"
SERIES_COLUMNS = ("t", "A", "Jbar", "pcrlb", "nees")


def default_window_s(config: dict) -> float:
    """``scenario.window_s`` if set, else 200 s for runs up to 500 s and 500 s beyond."""
    sc = (config or {}).get("scenario") or {}
    if sc.get("window_s") is not None:
        return float(sc["window_s"])
    duration = float(sc.get("duration", 500.0))
    return 200.0 if duration <= 500.0 else 500.0


def _pcrlb(cell, per_run: bool = False):
    """(series (K+1,), None) or (None, reason); the series of each run (N, K+1) with ``per_run``."""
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
        series = M.pcrlb_det(a["truth"], a["omega"], a["beacons"], a["heard"], P0, model,
                             per_run=per_run)
    except Exception as exc:  # noqa: BLE001 - the bound is an extra; report, do not abort
        return None, f"PCRLB failed: {type(exc).__name__}: {exc}"
    series = np.asarray(series, dtype=float)
    if series.shape[-1:] != cell.t.shape:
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


def summarize_cell(cell, window_s: float | None = None, band: float = M.DEFAULT_BAND,
                   n_boot: int = M.DEFAULT_BOOTSTRAP, seed: int = M.DEFAULT_SEED,
                   settling: str = M.DEFAULT_SETTLING):
    """Every metric of a loaded :class:`analysis.load.Cell` (:func:`analysis.metrics.summarize`
    with its PCRLB) -> (CellMetrics, the final window in s used)."""
    w = float(window_s) if window_s is not None else default_window_s(cell.config)
    pc, pc_reason = _pcrlb(cell)
    a = cell.arrays
    cm = M.summarize(cell.t, a["truth"], a["estimate"], a["covariance"],
                     decision_time_s=a.get("decision_time_s"), pcrlb_series=pc,
                     window_s=w, band=band, n_boot=n_boot, seed=seed, pcrlb_reason=pc_reason,
                     arrays=a, settling=settling)
    return cm, w


def analyze_cell(cell_dir, window_s: float | None = None, band: float = M.DEFAULT_BAND,
                 n_boot: int = M.DEFAULT_BOOTSTRAP, seed: int = M.DEFAULT_SEED,
                 figures: bool = True, settling: str = M.DEFAULT_SETTLING) -> tuple[dict, object]:
    """Analyse one cell: write metrics.json, series.csv (and figures); return (metrics, cell).

    Raises :class:`analysis.load.CellError` when the cell has nothing to analyse.
    """
    cell = load_cell(cell_dir)
    desc = describe(cell.config)
    cm, w = summarize_cell(cell, window_s, band, n_boot, seed, settling)
    failed = [p for p in cell.problems if p.kind == "failed"]
    covered = {p.file for p in cell.problems}
    failed_list = [{"file": p.file, "error": p.problem} for p in failed]
    failed_list += [{"file": f"run_{i:04d}.mcap", "error": msg} for i, msg in sorted(cell.failed_runs.items())
                    if f"run_{i:04d}.mcap" not in covered]
    out = dict(desc)
    out["runs"] = cell.runs_expected if cell.runs_expected is not None else cell.n_runs
    out["steps"] = cell.n_steps
    out["duration_s"] = float(cell.t[-1] - cell.t[0]) if cell.n_steps else None
    out["window_s"] = w
    out["band"] = float(band)
    out["settling"] = settling
    out["seed"] = (cell.config or {}).get("seed")
    _put_metrics(out, "main", cm, cell)
    out["runs_used"] = cell.n_runs
    out["runs_failed"] = len(failed_list)
    out["damaged_files"] = [p.to_dict() for p in cell.problems if p.kind != "failed"]
    out["failed_runs"] = failed_list
    _put_metrics(out, "divergence", cm, cell)
    out["missing"] = cm.missing
    _put_metrics(out, "reference", cm, cell)
    br = cm.bootstrap
    out["bootstrap"] = {"resamples": int(n_boot), "seed": int(seed),
                        "avg_objective_method": "bootstrap over runs, log-basic interval "
                                                "about the plug-in value",
                        "settling_time_method": "delete-d jackknife over runs (Shao & Wu 1989), "
                                                f"d = {br.jackknife_delete if br else None}, 500 subsets",
                        "settling_unsettled_fraction": br.unsettled_fraction if br else None}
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


def _analyze_one(cell_dir: Path, opts: dict, keep_cell: bool = False) -> tuple:
    """:func:`analyze_cell` for one cell of a sweep, never raising: (metrics or None, the
    error for summary.csv, the error as printed, the replication key, lines to print under
    the cell's progress line, the loaded cell if ``keep_cell``)."""
    from pipeline.allocator import retain_freed_memory

    retain_freed_memory()  # as in aoa-run's workers: freed arrays reused, not faulted in again
    try:
        m, cell = analyze_cell(cell_dir, **opts)
    except CellError as exc:
        return None, str(exc), str(exc), None, [], None
    except Exception as exc:  # noqa: BLE001 - one bad cell must not hide the others
        return (None, f"{cell_dir}: {type(exc).__name__}: {exc}", f"{type(exc).__name__}: {exc}",
                None, [], None)
    notes = ([cell.mixed_code] if cell.mixed_code else []) + [f"skipped {p}" for p in cell.problems]
    return m, None, None, replication_key(cell.config), notes, cell if keep_cell else None


def _analyze_cells(cells: list[Path], opts: dict, jobs: int, keep_cell: bool = False):
    """Yield (cell directory, :func:`_analyze_one` outcome) as cells finish: in order in this
    process with ``jobs == 1``, else from a pool of ``jobs`` spawned processes (cells are
    independent and each one's bootstrap is seeded by ``opts``, so the numbers do not depend
    on ``jobs``). The caller restores the cells' order."""
    if jobs <= 1:
        for cdir in cells:
            yield cdir, _analyze_one(cdir, opts, keep_cell)
        return
    import concurrent.futures as cf
    import multiprocessing

    # The metrics table as this process has it: a metric registered at run time
    # (analysis.metrics.register_metric) is computed by the workers too.
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                initializer=_use_metrics, initargs=(dict(M.METRICS),)) as pool:
        futures = {pool.submit(_analyze_one, cdir, opts, keep_cell): cdir for cdir in cells}
        for fut in cf.as_completed(futures):
            yield futures[fut], fut.result()


def _use_metrics(table: dict) -> None:
    """Worker initializer: make :data:`analysis.metrics.METRICS` (in place, for every module
    holding it) the parent's table."""
    M.METRICS.clear()
    M.METRICS.update(table)


def _metrics_picklable() -> str | None:
    """None if the metrics table can be sent to worker processes, else why not."""
    import pickle

    for key, metric in M.METRICS.items():
        try:
            pickle.dumps(metric)
        except Exception as exc:  # noqa: BLE001 - a lambda, a local function, ...
            return f"metric {key!r} cannot be sent to worker processes ({type(exc).__name__}: {exc})"
    return None


def _put_metrics(out: dict, group: str, cm, cell) -> None:
    """Add the values of the table's metrics of ``group`` to the metrics.json dict ``out``
    (a ``runs`` metric lists run indices, not positions among the stacked runs)."""
    for metric in M.metrics_in(group):
        key = metric.key
        if key in out:
            raise ValueError(f"metric {key!r} clashes with a metrics.json field of the cell")
        value = cm.scalars.get(key)
        if metric.kind == "runs" and value is not None:
            value = [int(cell.run_index[i]) for i in value]
        out[key] = value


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


def _description_columns() -> tuple[str, ...]:
    """summary.csv columns before the metrics: the cell, what it ran (the report keys of every
    registered planner), how much of it was read."""
    from aoa_ipp.registry import planners

    report = dict.fromkeys(k for _, spec in planners.items() for k in spec.report_keys)
    return ("cell", "label", "scenario", "planner", *report, "runs", "runs_used",
            "runs_failed", "damaged_files", "steps", "window_s", "band")


def summary_columns() -> tuple[str, ...]:
    """summary.csv header: the description, the table's metric columns, ``error``."""
    return (_description_columns() + tuple(c for m in _summary_metrics() for c in m.csv_columns())
            + ("error",))


def _summary_metrics() -> list:
    """The table's rows with summary.csv columns, in the order metrics.json has them."""
    return [m for group in M.GROUPS for m in M.metrics_in(group) if m.csv_columns()]


def _summary_row(rel: str, m: dict | None, error: str | None) -> list:
    m = m or {}
    row = [rel] + [len(m[k]) if k == "damaged_files" and k in m else m.get(k)
                   for k in _description_columns()[1:]]
    for metric in _summary_metrics():
        row += metric.csv_values(m.get(metric.key))
    return [_fmt_csv(v) for v in row] + [error or ""]


def _brief(m: dict) -> str:
    """One line per analysed cell: runs, the table's ``brief`` metrics, divergent runs."""
    rough = " (rough look)" if m["runs_used"] < M.ROUGH_LOOK_RUNS else ""
    parts = [f"{m['runs_used']}/{m['runs']} runs{rough}"]
    parts += [metric.brief.format(metric.format(m.get(key)))
              for key, metric in M.METRICS.items() if metric.brief]
    text = ", ".join(parts)
    div = m.get("divergent_runs") or []
    if div:
        shown = ", ".join(str(r) for r in div[:5]) + (", ..." if len(div) > 5 else "")
        g = {key: M.METRICS[key].format(m.get(key))
             for key in ("avg_objective_without_divergent", "nees_mean_without_divergent")}
        text += (f"; {len(div)} divergent run(s) (final-window NEES > {M.DIVERGENCE_NEES:g}: "
                 f"{shown}), without them avg objective {g['avg_objective_without_divergent']}, "
                 f"NEES {g['nees_mean_without_divergent']}")
    over = m.get("overconfident_runs") or []
    if over:
        shown = ", ".join(str(r) for r in over[:5]) + (", ..." if len(over) > 5 else "")
        text += (f"; {len(over)} transiently overconfident run(s) (NEES > "
                 f"{M.OVERCONFIDENCE_NEES:g} over {M.OVERCONFIDENCE_STEPS} steps: {shown})")
    return text


def _print_cell(m: dict, rel: str) -> None:
    """The single-cell listing: what was read, then the table's ``main`` metrics with units."""
    print(f"{rel}: {m['label']}")
    units = {metric.key: metric.unit for metric in M.metrics_in("main")}
    for key in ("runs", "runs_used", "runs_failed", "steps", "window_s", *units):
        v = m.get(key)
        unit = f" {units[key]}" if units.get(key) else ""
        text = "n/a (" + m["missing"].get(key, "not computed") + ")" if v is None else f"{v}{unit}"
        print(f"  {key:30s} {text}")
    for p in m["damaged_files"]:
        lost = "" if p["steps_lost"] is None else f" ({p['steps_lost']} steps lost)"
        print(f"  skipped {p['file']}: {p['problem']}{lost}")
    if m["runs_used"] < M.ROUGH_LOOK_RUNS:
        print(f"  rough look: {m['runs_used']} runs (below {M.ROUGH_LOOK_RUNS} the intervals are "
              "wide and rest on few runs)")
    print("  [lo, hi]: 95 % interval over runs (docs/MODEL.md §Metrics / Intervals)")


def _closing_lines(root: Path, cells: list[tuple[str, dict]], figures: bool) -> list[str]:
    """Where the figures are and how to view a run: the last lines aoa-analyze prints."""
    import shlex

    def at(rel: str) -> Path:
        return root if rel == "." else root / rel

    lines = []
    if figures:
        names = ("avg_objective.png", "decision_time.png", "table2_heatmap.png",
                 "table3_heatmap.png")
        sweep = [str(root / n) for n in names if (root / n).is_file()] if len(cells) > 1 else []
        per_cell = [n for n in ("objective.png", "trajectory.png", "nees.png")
                    if (at(cells[0][0]) / n).is_file()] if cells else []
        if sweep:
            lines.append("figures: " + ", ".join(sweep))
        if per_cell:
            where = ("in each cell directory, e.g. " if len(cells) > 1 else "in ")
            lines.append(("figures of a cell: " if len(cells) > 1 else "figures: ")
                         + ", ".join(per_cell) + f" {where}{at(cells[0][0])}")
    else:
        lines.append("figures: none (--no-figures)")
    if cells:
        rel, m = cells[0]
        run = (m.get("run_index") or [0])[0]
        path = shlex.quote(str(at(rel) / f"run_{int(run):04d}.mcap"))
        lines.append(f"view a run: aoa-view {path} (without a display: add --save run.rrd)")
    return lines


def _metrics_help() -> str:
    """The metrics table for ``--help``: key, unit, baseline tolerance, what it is."""
    lines = ["metrics (metrics.json keys; tolerance: how make check compares them):"]
    for key, m in M.METRICS.items():
        unit = f" [{m.unit}]" if m.unit else ""
        tol = f" ({m.tolerance.text()})" if m.tolerance else ""
        lines.append(f"  {key}{unit}{tol}: {m.doc}")
    return "\n".join(lines)


#: The subcommands of ``aoa-analyze``: name -> (module, its arguments); --help lists them.
SUBCOMMANDS = {"compare": ("analysis.compare", "A B")}


def _subcommands_help() -> str:
    """The subcommand list of ``--help``: usage and the first line of each module's doc."""
    import importlib

    lines = ["commands:"]
    for name, (module, args) in SUBCOMMANDS.items():
        doc = (importlib.import_module(module).__doc__ or "").strip().split("\n\n")[0]
        first = " ".join(doc.split()).split(": ", 1)[-1].rstrip(".")
        lines.append(f"  {PROG} {name} {args}: {first}; {PROG} {name} --help for its options")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                usage=f"%(prog)s PATH [options]\n       " + "\n       ".join(
                                    f"%(prog)s {n} {a} [options]"
                                    for n, (_, a) in SUBCOMMANDS.items()),
                                epilog=_subcommands_help() + "\n\n" + _metrics_help(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", help="a cell directory or a sweep directory of cells")
    p.add_argument("--window-s", type=float, default=None,
                   help="final window in s (default: scenario.window_s, else 200 s for <=500 s runs, 500 s beyond)")
    p.add_argument("--band", type=float, default=M.DEFAULT_BAND,
                   help="settling band as a fraction of the log10 excursion (default 0.05)")
    p.add_argument("--settling", choices=M.SETTLING_DEFINITIONS, default=M.DEFAULT_SETTLING,
                   help="settling time: the step after the last exit from the band, or the "
                        "first entry into it (default last-exit)")
    p.add_argument("--bootstrap", type=int, default=M.DEFAULT_BOOTSTRAP,
                   help="bootstrap resamples for the 95%% intervals (0 disables; default 1000)")
    p.add_argument("--seed", type=int, default=M.DEFAULT_SEED, help="bootstrap seed (default 0)")
    p.add_argument("--no-figures", action="store_true", help="do not write PNG figures")
    p.add_argument("--jobs", "-j", type=int, default=default_jobs(),
                   help="cells analysed at once, in as many processes (default: the CPUs this "
                        f"process may use, here {default_jobs()}; 1: in this process)")
    p.add_argument("--export", choices=("parquet",), default=None,
                   help="also write PATH/steps.parquet (one row per cell, run and step) and "
                        "PATH/cells.parquet (one row per cell); see analysis/export.py")
    return p


def default_jobs() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def _fail(msg: str, code: int = 2) -> int:
    print(f"{PROG}: {msg}", file=sys.stderr)
    return code


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] and argv[0] in SUBCOMMANDS:  # aoa-analyze compare A B (analysis/compare.py)
        import importlib
        return importlib.import_module(SUBCOMMANDS[argv[0]][0]).main(argv[1:])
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
    if args.jobs < 1:
        return _fail(f"--jobs must be >= 1, got {args.jobs}")
    cells = find_cells(root)
    if not cells:
        return _fail(f"{root}: no cells found (no cell.json or run_*.mcap below it)")
    single = cells == [root]
    results: list[tuple[str, dict | None, str | None]] = []
    replication_keys: dict[str, str] = {}
    n = len(cells)
    export = None
    if args.export == "parquet":
        from .export import ParquetExport
        export = ParquetExport(root)
    # Figures are drawn in the worker processes too: matplotlib's Agg backend, no display.
    opts = dict(window_s=args.window_s, band=args.band, n_boot=args.bootstrap, seed=args.seed,
                figures=not args.no_figures, settling=args.settling)
    jobs = 1 if export is not None else min(args.jobs, n)  # an export reads the cells here
    if jobs > 1 and (why := _metrics_picklable()):
        print(f"{PROG}: analysing in this process: {why}", file=sys.stderr)
        jobs = 1
    def rel_of(cdir: Path) -> str:
        return "." if cdir == root else str(cdir.relative_to(root))

    for i, (cdir, outcome) in enumerate(_analyze_cells(cells, opts, jobs, keep_cell=export is not None), 1):
        rel = rel_of(cdir)
        m, error, shown, key, notes, cell = outcome
        if m is None:
            results.append((rel, None, error))
            print(f"[{i}/{n}] {rel}: FAILED - {shown}", file=sys.stderr)
            continue
        results.append((rel, m, None))
        replication_keys[rel] = key
        print(f"[{i}/{n}] {rel}: {_brief(m)}", file=sys.stderr)
        for note in notes:
            print(f"    {note}", file=sys.stderr)
        if export is not None:
            for name, steps in export.add(rel, cell, m):
                print(f"    exported the {steps} recovered steps of {name}", file=sys.stderr)
    order = {rel_of(cdir): i for i, cdir in enumerate(cells)}
    results.sort(key=lambda r: order[r[0]])  # cells finish out of order with --jobs > 1
    if export is not None:
        written = export.close() if export.parts else []
        for f in written:
            print(f"wrote {f}")

    ok = [(rel, m) for rel, m, err in results if m is not None]
    if single:
        if not ok:
            return _fail(results[0][2], 1)
        _print_cell(ok[0][1], str(root))
        print("\n".join(_closing_lines(root, ok, not args.no_figures)))
        return 0

    with open(root / "summary.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(summary_columns())
        for rel, m, err in results:
            w.writerow(_summary_row(rel, m, err))
    print(f"wrote {root / 'summary.csv'} ({len(results)} cells, {len(ok)} analysed)")

    table_rows = [m for _, m in ok]
    groups = group_cells([(rel, m, replication_keys[rel]) for rel, m in ok])
    if any(len(rows) > 1 for _, rows in groups):
        table_rows = [replicated_row(rows) if len(rows) > 1 else rows[0] for _, rows in groups]
        _write_replications(root, groups)

    from .tables import to_terminal, write_tables
    tables = write_tables(table_rows, root)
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
    print("\n" + "\n".join(_closing_lines(root, ok, not args.no_figures)))
    if failed:
        print(f"{PROG}: {len(failed)} of {n} cells could not be analysed: "
              + ", ".join(rel for rel, _ in failed), file=sys.stderr)
        return 1
    return 1 if figure_error else 0


def _write_replications(root: Path, groups: list) -> None:
    """replications.csv and replications.json (the groups of cells that differ only in
    seed, :mod:`analysis.replications`), one line per group on the terminal."""
    from . import replications as R

    summaries = []
    with open(root / "replications.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(R.csv_columns())
        for paths, rows in groups:
            s = R.summarize_group(rows)
            summaries.append({"cells": paths, "label": rows[0].get("label"), **s})
            w.writerow([_fmt_csv(v) for v in R.csv_row(paths, rows, s)])
            if len(rows) > 1:
                print(R.terminal_line(rows, s))
    (root / "replications.json").write_text(
        json.dumps(_json_clean(summaries), indent=2, allow_nan=False) + "\n")
    print(f"wrote {root / 'replications.csv'} ({len(groups)} groups of cells that differ only in seed)")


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


if __name__ == "__main__":
    sys.exit(main())
