"""``python -m analysis.leaderboard ROOT``: every planner on every scenario as a markdown
document.

ROOT holds the cells of the leaderboard experiments (``conf/experiment/leaderboard*.yaml``, one
root for all three), analysed by ``aoa-analyze ROOT``. The cells the leaderboard should have
are those ``aoa-run -m experiment=E out=ROOT OVERRIDES`` names for each experiment E
(:func:`pipeline.precheck.precheck_cells`, so a shortened test leaderboard names its cells the
same way). Per scenario the document has one table: each planner's average objective A_k over
the final window with its 95 % interval, mean det P and the PCRLB along the flown path, the
settling time, mean NEES with its 95 % chi-square band, the decision time per vehicle, and
the paired comparison against LSLA l=3, m=3 (:func:`analysis.compare.compare_cells`, what
``aoa-analyze compare --json`` prints for the pair); a sentence answers the project's goal
for that scenario, and one figure shows A_k against time with a pointwise 95 % band per planner.

Every value is read from the cells' ``metrics.json`` (written by ``aoa-analyze`` from
:data:`analysis.metrics.METRICS`) or recomputed by the analysis functions; nothing here is a
metric of its own. A cell that is missing, not analysed, out of date or incomplete is listed
under "Missing or incomplete cells" and the document is still written; ``--require-complete`` makes
that exit 1. ``ROOT/leaderboard.json`` holds every number of the document at full precision.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import metrics as M
from .cli import _json_clean, default_window_s
from .compare import CompareError, compare_cells
from .load import CellError, describe, label, load_cell

PROG = "python -m analysis.leaderboard"
#: The experiments of ``make leaderboard``, all into one root.
EXPERIMENTS = ("leaderboard", "leaderboard_lsla1", "leaderboard_rig")
#: The planner every other one is compared with (a subset of :func:`analysis.load.describe`).
REFERENCE = {"planner": "lsla", "l": 3, "m": 3}
#: The planners beyond the paper whose best must beat the reference (the project's goal).
NEW_PLANNERS = ("tree", "cem")
#: The goal: the final-window average objective lowered by this factor, significantly...
GOAL_FACTOR = 1.5
#: ...in at least this many scenarios.
GOAL_SCENARIOS = 2


@dataclass
class Entry:
    """One cell the leaderboard should have: ``name`` (its directory relative to the root),
    the ``config`` aoa-run resolves for it, what it ``desc``-ribes (scenario, planner, the
    planner's reported parameters), its ``metrics`` (metrics.json, None when not analysed),
    ``problem`` (why it is not fully on the board, None when it is), its cell.json ``meta``."""

    name: str
    path: Path
    config: dict
    desc: dict
    metrics: dict | None = None
    problem: str | None = None
    meta: dict | None = None
    comparison: dict | None = None
    comparison_problem: str | None = None
    curve: dict | None = None

    @property
    def planner_label(self) -> str:
        """The cell's label without its scenario, e.g. ``lsla l=3 m=3 branch=all``."""
        return label(self.desc).split(" ", 1)[1]

    @property
    def is_reference(self) -> bool:
        return all(self.desc.get(k) == v for k, v in REFERENCE.items())


def expected_cells(root: Path, experiments: list[tuple[str, list[str]]],
                   overrides: list[str]) -> list[Entry]:
    """The cells ``aoa-run -m experiment=E out=ROOT <overrides> <E's overrides>`` writes for
    each (E, E's overrides) of ``experiments``, in aoa-run's order."""
    from pipeline.precheck import precheck_cells

    entries, seen = [], set()
    for name, own in experiments:
        argv = ["-m", f"experiment={name}", f"out={root}", *overrides, *own]
        for cell in precheck_cells(argv):
            path = Path(cell.directory)
            rel = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
            if rel in seen:
                continue
            seen.add(rel)
            entries.append(Entry(rel, path, cell.config, describe(cell.config)))
    return entries


def _time(text: str) -> dt.datetime:
    return dt.datetime.fromisoformat(text)


def cell_wall_s(meta: dict | None) -> float | None:
    """Wall time of a cell: the sum over its cell.json ``sessions`` of finished - started
    (a resumed cell has several sessions), None when no session finished."""
    total, any_ = 0.0, False
    for s in (meta or {}).get("sessions") or []:
        if s.get("started") and s.get("finished"):
            total += (_time(s["finished"]) - _time(s["started"])).total_seconds()
            any_ = True
    return total if any_ else None


def _read(entry: Entry) -> None:
    """Fill ``entry.meta``, ``entry.metrics`` and ``entry.problem`` from its directory."""
    path = entry.path
    if not path.is_dir():
        entry.problem = "not run yet"
        return
    meta_file, metrics_file = path / "cell.json", path / "metrics.json"
    if meta_file.is_file():
        try:
            entry.meta = json.loads(meta_file.read_text())
        except (OSError, ValueError) as exc:
            entry.problem = f"cell.json unreadable ({exc})"
            return
    if not metrics_file.is_file():
        entry.problem = "not analysed (run aoa-analyze on the root)"
        return
    entry.metrics = json.loads(metrics_file.read_text())
    newest_run = max((f.stat().st_mtime for f in path.glob("run_*.mcap")), default=0.0)
    if newest_run > metrics_file.stat().st_mtime:
        entry.problem = "metrics.json is older than a run file (run aoa-analyze again)"
        return
    m, runs = entry.metrics, int(entry.config["runs"])
    if m.get("runs") != runs or m.get("runs_used") != runs:
        entry.problem = (f"{m.get('runs_used')} of {runs} runs analysed"
                         + (f" ({m.get('runs_failed')} failed)" if m.get("runs_failed") else ""))


def objective_curve(cell, n_boot: int = M.DEFAULT_BOOTSTRAP, seed: int = M.DEFAULT_SEED) -> dict:
    """A_k of a loaded cell with a pointwise 95 % interval: {t, A, lo, hi} (K+1,) each.

    The interval at step k is the bootstrap interval of the average objective's method
    (:func:`analysis.metrics.objective_interval`) of A_k from the replicates of
    :func:`analysis.metrics.bootstrap_objective` (the resamples behind the cell's
    ``avg_objective_ci``); NaN where A_k is undefined.
    """
    a = cell.arrays
    e = M.errors(a["truth"], a["estimate"])
    K1 = cell.n_steps
    nan = np.full(K1, np.nan)
    if cell.n_runs < M.MIN_RUNS_FOR_A or not np.isfinite(e).all():
        return {"t": cell.t, "A": nan, "lo": nan, "hi": nan}
    A = M.actual_objective(e)
    reps = M.bootstrap_objective(e, n_boot=n_boot, seed=seed)
    lo, hi = np.full(K1, np.nan), np.full(K1, np.nan)
    for k in range(K1):
        lo[k], hi[k] = M.objective_interval(reps[:, k], A[k], cell.n_runs)
    return {"t": cell.t, "A": A, "lo": lo, "hi": hi}


def _scenarios(entries: list[Entry]) -> list[str]:
    return list(dict.fromkeys(e.desc["scenario"] for e in entries))


def _compare_scenario(entries: list[Entry], curves: bool) -> None:
    """Load the scenario's analysed cells once each: the paired comparison of every planner
    with the reference (``entry.comparison``) and, with ``curves``, A_k with its band."""
    ref = next((e for e in entries if e.is_reference), None)
    ref_cell = None
    if ref is not None and ref.metrics is not None:
        try:
            ref_cell = load_cell(ref.path)
        except CellError as exc:
            ref.comparison_problem = str(exc)
    for e in entries:
        if e.metrics is None:
            continue
        try:
            cell = ref_cell if e is ref else load_cell(e.path)
        except CellError as exc:
            e.comparison_problem = str(exc)
            continue
        if cell is None:
            continue
        if curves:
            e.curve = objective_curve(cell)
        if e is ref:
            continue
        if ref_cell is None:
            e.comparison_problem = ("the reference cell is not analysed yet" if ref is None
                                    or ref.metrics is None else ref.comparison_problem)
            continue
        try:
            e.comparison = compare_cells(cell, ref_cell)
        except CompareError as exc:
            e.comparison_problem = str(exc)


def goal_verdict(entries: list[Entry]) -> dict:
    """The issue's goal in one scenario: is a new planner's final-window average of A_k
    >= GOAL_FACTOR lower than the reference's, significantly by the paired comparison?
    ``best``: the one that meets it with the lowest ratio, else the lowest ratio of all;
    ``status``: met / not met / undecided (cells or comparisons missing)."""
    new = [e for e in entries if e.desc["planner"] in NEW_PLANNERS]
    done = [e for e in new if e.comparison is not None]
    out = {"best": None, "status": "undecided", "ratio": None, "ci": None, "verdict": None,
           "pending": [e.planner_label for e in new if e.comparison is None]}
    if not done:
        return out
    def meets(e):
        act = e.comparison["actual"]
        return act["verdict"] == "A better" and act["ratio"] <= 1.0 / GOAL_FACTOR

    meeting = [e for e in done if meets(e)]
    best = min(meeting or done, key=lambda e: e.comparison["actual"]["ratio"])
    act, theo = best.comparison["actual"], best.comparison["theoretical"]
    out.update(best=best.planner_label, ratio=act["ratio"], ci=act["ci"], verdict=act["verdict"],
               whole_interval_below=bool(act["ci"][1] <= 1.0 / GOAL_FACTOR),
               det_p=_ratio_text(theo))
    if meeting:
        out["status"] = "met"
    elif not out["pending"]:
        out["status"] = "not met"
    return out


@dataclass
class Board:
    """Everything the document shows (:func:`build`)."""

    root: Path
    entries: list[Entry]
    scenarios: list[str]
    goals: dict = field(default_factory=dict)


def build(root, experiments=None, overrides=(), curves: bool = True) -> Board:
    """Read, compare and (with ``curves``) compute the A_k bands of the leaderboard at ``root``."""
    root = Path(root)
    experiments = experiments or [(e, []) for e in EXPERIMENTS]
    entries = expected_cells(root, experiments, list(overrides))
    for e in entries:
        _read(e)
    scenarios = _scenarios(entries)
    board = Board(root, entries, scenarios)
    for s in scenarios:
        rows = [e for e in entries if e.desc["scenario"] == s]
        _compare_scenario(rows, curves)
        board.goals[s] = goal_verdict(rows)
    return board


# --------------------------------------------------------------------------- the document
def _fmt(key: str, value) -> str:
    return M.METRICS[key].format(value)


def _ci_text(ci) -> str:
    """``[lo, hi]`` of a ratio's interval, ``[n/a]`` when an end is not finite (as
    ``aoa-analyze compare`` prints it)."""
    lo, hi = ci
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return "[n/a]"
    return f"[{lo:.3g}, {hi:.3g}]"


def _ratio_text(stat: dict | None) -> str:
    if stat is None:
        return "n/a"
    return f"{stat['ratio']:.3g} {_ci_text(stat['ci'])} {stat['verdict']}"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "n/a"
    minutes = seconds / 60.0
    if minutes < 90:
        return f"{minutes:.1f} min"
    return f"{int(minutes // 60)} h {minutes % 60:02.0f} min"


def _with_ci(m: dict, key: str, ci_key: str) -> str:
    v = _fmt(key, m.get(key))
    ci = m.get(ci_key)
    return v if ci is None or m.get(key) is None else f"{v} {_fmt(ci_key, ci)}"


def _row(e: Entry) -> list[str]:
    m = e.metrics or {}
    ref = "(reference)" if e.is_reference else None
    if e.metrics is None:
        return [e.planner_label, e.problem or "n/a"] + [""] * 9
    nees = _fmt("nees_mean", m.get("nees_mean"))
    if m.get("nees_band"):
        nees += f" {_fmt('nees_band', m['nees_band'])}"
    P, B = m.get("avg_objective_theoretical"), m.get("avg_pcrlb")
    eff = f"{P / B:.4g}" if P and B else "n/a"
    dec = (f"{_fmt('decision_time_ms_median', m.get('decision_time_ms_median'))} / "
           f"{_fmt('decision_time_ms_p95', m.get('decision_time_ms_p95'))}")
    c = e.comparison
    vs_a = ref or (_ratio_text(c["actual"]) if c else f"n/a ({e.comparison_problem})")
    vs_p = ref or (_ratio_text(c["theoretical"]) if c else "n/a")
    div = m.get("divergent_runs") or []
    div_text = str(len(div))
    if div:
        shown = ", ".join(map(str, div[:5])) + (", ..." if len(div) > 5 else "")
        div_text += (f" (run {shown}; A_k without: "
                     f"{_fmt('avg_objective_without_divergent', m.get('avg_objective_without_divergent'))})")
    return [e.planner_label, _with_ci(m, "avg_objective", "avg_objective_ci"),
            _fmt("avg_objective_theoretical", P), _fmt("avg_pcrlb", B), eff,
            _with_ci(m, "settling_time_s", "settling_time_ci"), nees, div_text, dec, vs_a, vs_p]


HEADER = ["planner", "average objective A_k, final window [95 %]", "mean det P",
          "PCRLB (flown path)", "det P / PCRLB", "settling time s [95 %]",
          "mean NEES [95 % band]", "divergent runs", "decision time ms, median / p95",
          "A_k vs LSLA l=3 m=3: ratio [95 %]", "det P vs LSLA l=3 m=3: ratio [95 %]"]


def _goal_sentence(scenario: str, g: dict) -> str:
    target = 1.0 / GOAL_FACTOR
    if g["best"] is None:
        return (f"**{scenario}: undecided** - no new planner ({', '.join(NEW_PLANNERS)}) is "
                f"compared with LSLA l=3 m=3 yet.")
    r, ci = g["ratio"], _ci_text(g["ci"])
    sig = {"A better": "significantly lower", "B better": "significantly higher",
           "not significant": "not significantly different"}[g["verdict"]]
    text = (f"the best new planner, {g['best']}, has {r:.3g}x the average objective of LSLA "
            f"l=3 m=3 {ci} ({f'{1 / r:.2f}x lower, ' if r < 1 else ''}{sig}; mean det P: "
            f"{g['det_p']})")
    if g["status"] == "met":
        extra = ("; the whole interval lies below" if g.get("whole_interval_below")
                 else "; its interval reaches above")
        return f"**{scenario}: goal met** - {text}{extra} 1/{GOAL_FACTOR:g} = {target:.3g}."
    if g["status"] == "not met":
        return f"**{scenario}: goal not met** - {text}; the goal is <= {target:.3g}, significantly."
    return (f"**{scenario}: undecided** - so far {text}; still to come: "
            f"{', '.join(g['pending'])}.")


def _bound_sentence(rows: list[Entry]) -> str | None:
    """Why det P cannot go much lower: det P over the PCRLB along each planner's flown path,
    and the best new planner's bound against the reference's."""
    have = [e for e in rows if e.metrics and e.metrics.get("avg_pcrlb")
            and e.metrics.get("avg_objective_theoretical")]
    if not have:
        return None
    effs = [e.metrics["avg_objective_theoretical"] / e.metrics["avg_pcrlb"] for e in have]
    divergent = sum(1 for e in have if e.metrics.get("divergent_runs"))
    text = (f"Mean det P over the PCRLB along the flown path (final window): "
            f"{min(effs):.4g}-{max(effs):.4g} across the {len(have)} planners"
            + (f" (divergent runs included: {divergent} of these cells have one)" if divergent
               else "") + (
        ", so the filter sits on the bound of whatever path is flown: det P can only fall by "
        "flying a path with a lower bound." if max(effs) < 1.1 else
        f", so the filter is above the bound (up to {max(effs):.3g}x): part of det P is the "
        "filter's, not the path's."))
    ref = next((e for e in have if e.is_reference), None)
    new = [e for e in have if e.desc["planner"] in NEW_PLANNERS]
    if ref is not None and new:
        best = min(new, key=lambda e: e.metrics["avg_pcrlb"])
        r = best.metrics["avg_pcrlb"] / ref.metrics["avg_pcrlb"]
        text += (f" The lowest bound of a new planner's path ({best.planner_label}) is "
                 f"{r:.3g}x LSLA l=3 m=3's ({_fmt('avg_pcrlb', best.metrics['avg_pcrlb'])} vs "
                 f"{_fmt('avg_pcrlb', ref.metrics['avg_pcrlb'])} {M.DET_UNIT}).")
    return text


def doc_root(root: str | Path, cwd: Path | None = None) -> str:
    """The leaderboard's root as the document names it: the path given when it is relative,
    an absolute one relative to ``cwd`` when inside it, else the directory's name alone (the
    document never names a directory of one machine)."""
    p = Path(root)
    if not p.is_absolute():
        return p.as_posix()
    try:
        return p.resolve().relative_to((cwd or Path.cwd()).resolve()).as_posix()
    except ValueError:
        return p.name


DIRTY_NOTE = ("**Not from a clean tree**: {n} of the cells ran in a work tree with uncommitted "
              "changes (`git_dirty` in their `cell.json`), so the commit named above does not "
              "by itself reproduce them; regenerate the leaderboard from a clean checkout "
              "(`make leaderboard`) before quoting its numbers as that commit's.")


def _dirty_cells(entries: list[Entry]) -> int:
    return sum(1 for e in entries if e.meta and (e.meta.get("code") or {}).get("git_dirty"))


def _codes(entries: list[Entry]) -> list[str]:
    codes: dict = {}
    for e in entries:
        if e.meta:
            c = e.meta.get("code") or {}
            key = (c.get("git_commit"), c.get("code_hash"), c.get("git_dirty"))
            codes.setdefault(key, []).append(e.name)
    lines = []
    for (commit, chash, dirty), names in codes.items():
        lines.append(f"git commit `{commit}`{' (uncommitted changes)' if dirty else ''}, code hash "
                     f"`{chash}` ({len(names)} cells)")
    return lines


def _commands(experiments, overrides) -> list[str]:
    extra = " ".join(overrides)
    return [" ".join(filter(None, ["aoa-run -m", f"experiment={name}", extra, " ".join(own),
                                   "out=ROOT"])) for name, own in experiments]


def render(board: Board, doc: Path, figures: dict, experiments, overrides, machine: str,
           root_text: str | None = None, figures_dir: Path | None = None) -> str:
    """The markdown document; ``figures`` maps a scenario to its PNG; ``root_text``: the root
    as the document names it (default: its path); ``figures_dir`` for the command line."""
    entries = board.entries
    walls = [cell_wall_s(e.meta) for e in entries]
    done = [w for w in walls if w is not None]
    starts = [_time(s["started"]) for e in entries if e.meta for s in e.meta.get("sessions") or []
              if s.get("started")]
    ends = [_time(s["finished"]) for e in entries if e.meta for s in e.meta.get("sessions") or []
            if s.get("finished")]
    on_board = [e for e in entries if e.problem is None]
    lines = ["# Leaderboard: every planner on every scenario", "",
             f"Written by `{PROG}` from `{root_text or doc_root(board.root)}`; "
             "do not edit by hand.", ""]
    lines.append(f"- **Wall time**: {_duration(sum(done) if done else None)}, the sum over the "
                 f"{len(done)} of {len(entries)} cells that have run of their sessions' wall "
                 "times (cell.json; analysis not included; cells that ran side by side count "
                 "each)"
                 + (f"; first start {min(starts):%Y-%m-%d %H:%M} UTC, last finish "
                    f"{max(ends):%Y-%m-%d %H:%M} UTC "
                    f"({_duration((max(ends) - min(starts)).total_seconds())} apart)"
                    if starts and ends else "")
                 + f". Machine: {machine}.")
    for c in _codes(entries) or ["no cell has run yet"]:
        lines.append(f"- **Code**: {c}.")
    if _dirty_cells(entries):
        lines.append("- " + DIRTY_NOTE.format(n=_dirty_cells(entries)))
    lines.append("- **Command**: `make leaderboard`, i.e.")
    lines.append("")
    lines.append("  ```sh")
    for cmd in _commands(experiments, overrides):
        lines.append(f"  {cmd}")
    lines.append("  aoa-analyze ROOT")
    chosen = [] if experiments == [(e, []) for e in EXPERIMENTS] else \
        [" ".join(["--experiment", n, *own]) for n, own in experiments]
    figures_text = doc_root(figures_dir) if figures_dir is not None else "<dir>"
    lines.append(" ".join(filter(None, [f"  {PROG} ROOT", *overrides, *chosen,
                                        f"--doc {doc_root(doc)}", f"--figures {figures_text}"])))
    lines.append("  ```")
    lines.append("")
    lines.append(f"- **Cells**: {len(on_board)} of {len(entries)} on the board"
                 + ("." if len(on_board) == len(entries) else
                    " (the others are listed under Missing or incomplete cells)."))
    lines.append("")
    met = [s for s, g in board.goals.items() if g["status"] == "met"]
    undecided = [s for s, g in board.goals.items() if g["status"] == "undecided"]
    overall = ("met" if len(met) >= GOAL_SCENARIOS else
               "undecided" if len(met) + len(undecided) >= GOAL_SCENARIOS else "not met")
    lines.append(f"**Goal** (the best new planner, {' or '.join(NEW_PLANNERS)}, lowers the "
                 f"final-window average objective by >= {GOAL_FACTOR:g}x against LSLA l=3, "
                 f"m=3 in at least {GOAL_SCENARIOS} scenarios, significantly by the paired "
                 f"comparison): **{overall}** - met in {len(met)} of {len(board.goals)} "
                 f"scenarios" + (f" ({', '.join(met)})" if met else "")
                 + (f", undecided in {len(undecided)}" if undecided else "") + ".")
    lines.append("")
    for s in board.scenarios:
        lines.append("")
        lines += _goal_sentence(s, board.goals[s]).splitlines()
    lines += ["", "How to read the tables: rows are ranked by the average objective (lower is "
              f"better; {M.DET_UNIT}); the intervals over runs are the cells' own "
              "(bootstrap, log-basic; settling: delete-d jackknife). The ratios are paired "
              "(`aoa-analyze compare A B`: run i sees the same beacons and noises in both "
              "cells; 2000 resamples; ratio A/B below 1 with its interval below 1 is "
              "`A better`): A_k is the final-window average of the actual objective, det P "
              "the per-run final-window mean det P_k|k. Decision times are per vehicle, "
              "amortized over the runs deciding together."]
    for s in board.scenarios:
        rows = [e for e in entries if e.desc["scenario"] == s]
        ranked = sorted(rows, key=lambda e: (e.metrics is None or e.metrics.get("avg_objective") is None,
                                             (e.metrics or {}).get("avg_objective") or 0.0))
        runs = sorted({int(e.config["runs"]) for e in rows})
        window = sorted({default_window_s(e.config) for e in rows})
        rough = (f" A rough look: {runs[0]} runs (below {M.ROUGH_LOOK_RUNS} runs per cell the "
                 "intervals are wide and rest on few runs)." if runs[0] < M.ROUGH_LOOK_RUNS else "")
        lines += ["", f"## Scenario {s}", "",
                  f"{', '.join(map(str, runs))} runs per cell, final window "
                  f"{', '.join(f'{w:g}' for w in window)} s.{rough}", ""]
        lines.append("| " + " | ".join(HEADER) + " |")
        lines.append("|" + "---|" * len(HEADER))
        for e in ranked:
            lines.append("| " + " | ".join(_row(e)) + " |")
        lines.append("")
        lines += _goal_sentence(s, board.goals[s]).splitlines()
        divergent = [e for e in rows if e.metrics and e.metrics.get("divergent_runs")]
        if divergent:
            lines += ["", f"{len(divergent)} of the {len(rows)} cells have divergent runs "
                      f"(final-window NEES > {M.DIVERGENCE_NEES:g}); A_k, det P and the paired "
                      "ratios include them (one such run dominates A_k), the column "
                      "'divergent runs' gives A_k without them."]
        bound = _bound_sentence(rows)
        if bound:
            lines += ["", bound]
        if s in figures:
            rel = os.path.relpath(figures[s], doc.parent)
            lines += ["", f"![Scenario {s}: A_k against time, 95 % band per planner]({rel})"]
    missing = [e for e in entries if e.problem is not None]
    if missing:
        lines += ["", "## Missing or incomplete cells", "",
                  "| cell | scenario | planner | why |", "|---|---|---|---|"]
        for e in missing:
            lines.append(f"| `{e.name}` | {e.desc['scenario']} | {e.planner_label} | {e.problem} |")
    return "\n".join(lines) + "\n"


def scenario_figure(board: Board, scenario: str, path: Path) -> Path | None:
    """A_k against time with its pointwise 95 % band, one line per planner of ``scenario``."""
    from .figures import objective_bands_figure

    rows = [e for e in board.entries if e.desc["scenario"] == scenario and e.curve is not None]
    if not rows:
        return None
    windows = {default_window_s(e.config) for e in rows}
    return objective_bands_figure([(e.planner_label, e.curve) for e in rows],
                                  f"Scenario {scenario}: average objective A_k", path,
                                  windows.pop() if len(windows) == 1 else None)


def to_json(board: Board, figures: dict) -> dict:
    """Every number of the document at full precision (``ROOT/leaderboard.json``)."""
    cells = []
    for e in board.entries:
        cells.append({"cell": e.name, "scenario": e.desc["scenario"], "planner": e.planner_label,
                      "reference": e.is_reference, "problem": e.problem,
                      "wall_s": cell_wall_s(e.meta), "metrics": e.metrics,
                      "comparison": e.comparison, "comparison_problem": e.comparison_problem})
    return _json_clean({"root": str(board.root), "cells": cells, "goals": board.goals,
                        "figures": {s: str(p) for s, p in figures.items()}})


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("root", help="the leaderboard's root directory (aoa-run's out=)")
    p.add_argument("overrides", nargs="*", help="aoa-run overrides the leaderboard was run "
                   "with, for every experiment (e.g. runs=100)")
    p.add_argument("--experiment", action="append", nargs="+", metavar=("NAME", "OVERRIDE"),
                   help="an experiment of the leaderboard and its own overrides (repeat; "
                   f"default: {', '.join(EXPERIMENTS)})")
    p.add_argument("--doc", default="docs/LEADERBOARD.md", help="the markdown file to write")
    p.add_argument("--figures", default="docs/figures", help="directory of the figures "
                   "(leaderboard_<scenario>.png)")
    p.add_argument("--machine", default=f"{os.cpu_count()} cores",
                   help="what the doc says of the machine, e.g. '2 cores, shared with other jobs'")
    p.add_argument("--require-complete", action="store_true",
                   help="exit 1 when a cell is missing, not analysed or incomplete")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    root = Path(args.root).resolve()
    if not root.is_dir():
        print(f"{PROG}: {args.root}: not a directory", file=sys.stderr)
        return 2
    experiments = [(e[0], list(e[1:])) for e in args.experiment] if args.experiment \
        else [(e, []) for e in EXPERIMENTS]
    from pipeline.schema import ConfigError

    try:
        board = build(root, experiments, args.overrides)
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    figdir = Path(args.figures)
    figdir.mkdir(parents=True, exist_ok=True)
    figures = {}
    for s in board.scenarios:
        path = scenario_figure(board, s, figdir / f"leaderboard_{s}.png")
        if path is not None:
            figures[s] = path
    doc = Path(args.doc)
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(render(board, doc, figures, experiments, args.overrides, args.machine,
                          doc_root(args.root), figdir))
    (root / "leaderboard.json").write_text(
        json.dumps(to_json(board, figures), indent=2, allow_nan=False) + "\n")
    missing = [e for e in board.entries if e.problem is not None]
    print(f"wrote {doc} ({len(board.entries) - len(missing)} of {len(board.entries)} cells on "
          f"the board) and {len(figures)} figures in {figdir}")
    for e in missing[:5]:
        print(f"  not on the board: {e.name}: {e.problem}", file=sys.stderr)
    if len(missing) > 5:
        print(f"  ... and {len(missing) - 5} more (listed in {doc})", file=sys.stderr)
    return 1 if missing and args.require_complete else 0


if __name__ == "__main__":
    sys.exit(main())
