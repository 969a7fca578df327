"""Tables 2-3 of the paper (scenario 1, LSLA l x m grid) beside the project's values.

Each cell of a table shows ours with its 95 % interval over runs (bootstrap for the average
objective, delete-d jackknife for the settling time) and the paper's value, labelled with the
paper's setup where the cell's runs, duration or window differ from it (:data:`PAPER_SETUP`).
Above the grid a legend says what the brackets, the parentheses and the unit are; below
:data:`analysis.metrics.ROUGH_LOOK_RUNS` runs per cell the title says ``rough look: N runs``.
Table 2 is the average objective in units of 1e-11, Table 3 the settling time in s.
A value that could not be computed is shown as ``n/a`` with a numbered note saying why;
NaN or Inf is never written as a number.

Inputs are the per-cell ``metrics.json`` dicts written by ``aoa-analyze``.
"""
from __future__ import annotations

import csv
import io
import math

from analysis.metrics import DET_UNIT, METRICS, ROUGH_LOOK_RUNS

L_VALUES = (1, 2, 3, 4)
M_VALUES = (3, 4, 5, 6, 7)

#: Paper Table 2 — average objective, units of 1e-11 (scenario 1), keyed (l, m).
PAPER_TABLE2 = {
    (1, 3): 2.89, (1, 4): 2.73, (1, 5): 3.27, (1, 6): 2.97, (1, 7): 2.71,
    (2, 3): 2.60, (2, 4): 2.50, (2, 5): 2.98, (2, 6): 2.97, (2, 7): 2.48,
    (3, 3): 3.07, (3, 4): 3.02, (3, 5): 2.80, (3, 6): 2.62, (3, 7): 2.22,
    (4, 3): 3.26, (4, 4): 2.48, (4, 5): 2.81, (4, 6): 2.77, (4, 7): 2.42,
}
#: Paper Table 3 — settling time of the objective, s (scenario 1), keyed (l, m).
PAPER_TABLE3 = {
    (1, 3): 184, (1, 4): 190, (1, 5): 200, (1, 6): 194, (1, 7): 214,
    (2, 3): 187, (2, 4): 164, (2, 5): 214, (2, 6): 230, (2, 7): 174,
    (3, 3): 166, (3, 4): 188, (3, 5): 165, (3, 6): 173, (3, 7): 171,
    (4, 3): 183, (4, 4): 201, (4, 5): 173, (4, 6): 170, (4, 7): 185,
}

#: The setup of the paper's Tables 2-3: runs per cell, the runs' duration and the final
#: window (the paper does not state its window; 200 s is this project's reading, docs/MODEL.md
#: §Choices the paper leaves open). A cell of another setup shows the paper's value with the
#: setup it is for.
PAPER_SETUP = {"runs": 100, "duration_s": 500.0, "window_s": 200.0}


def paper_setup_difference(row: dict) -> str | None:
    """None when the cell ``row`` (a metrics dict) ran the paper's setup
    (:data:`PAPER_SETUP`), else what the paper's value is for: the paper's values of the
    settings that differ (or are unknown), e.g. ``"100 runs"`` or ``"100 runs x 500 s"``."""
    def same(key):
        v = row.get(key)
        return isinstance(v, (int, float)) and not isinstance(v, bool) and \
            math.isclose(float(v), PAPER_SETUP[key])

    parts = []
    if not same("runs"):
        parts.append(f"{PAPER_SETUP['runs']} runs")
    if not same("duration_s"):
        parts.append(f"{PAPER_SETUP['duration_s']:g} s")
    text = " x ".join(parts)
    if not same("window_s"):
        text += (", " if text else "") + f"window {PAPER_SETUP['window_s']:g} s"
    return text or None


def _objective_text(v: float) -> str:
    """Two decimals in the paper's range (0.1 to 100, units of 1e-11), else 3 significant
    digits, so a value orders of magnitude off the paper's still shows."""
    return f"{v:.2f}" if 0.1 <= abs(v) < 100 else f"{v:.3g}"


TABLES = {
    "table2": {"title": "Table 2 - average objective (units of 1e-11), scenario 1",
               "metric": "avg_objective", "ci": "avg_objective_ci", "scale": 1e-11,
               "paper": PAPER_TABLE2, "fmt": _objective_text,
               "unit": f"1e-11 {DET_UNIT} (det of the covariance of the "
                       "errors in x, y (km) and heading (rad) across runs, averaged over the "
                       "final window; lower is better)",
               "interval": "bootstrap, log-basic"},
    "table3": {"title": "Table 3 - settling time of the objective (s), scenario 1",
               "metric": "settling_time_s", "ci": "settling_time_ci", "scale": 1.0,
               "paper": PAPER_TABLE3, "fmt": METRICS["settling_time_s"].format,
               "unit": "seconds from the start until log10 of the objective stays within 5 % "
                       "of its excursion from its final-window mean",
               "interval": "delete-d jackknife"},
}


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def table23_cells(rows: list[dict]) -> dict:
    """The cells of ``rows`` (metrics dicts) that form the Tables 2-3 experiment.

    Those with scenario ``s1`` and planner ``lsla``, keyed (l, m). Returns {} unless at
    least two distinct (l, m) pairs are present and no pair occurs twice (a sweep that also
    varies, e.g., the branch cost is not the paper's grid; tabulate it by hand).
    """
    sel = [r for r in rows if r.get("scenario") == "s1" and r.get("planner") == "lsla"
           and r.get("l") is not None and r.get("m") is not None]
    keys = [(int(r["l"]), int(r["m"])) for r in sel]
    if len(set(keys)) < 2 or len(set(keys)) != len(keys):
        return {}
    return dict(zip(keys, sel))


def build_table(cells: dict, which: str) -> dict:
    """Grid of one table: {"title", "rows" (l values), "cols" (m values), "entries"}.

    ``entries[(l, m)]`` = {"ours", "lo", "hi" (scaled, or None), "paper" (or None),
    "runs", "reason" (why ours is missing, or None)}. Rows/columns are the paper's plus
    any extra l or m the sweep ran.
    """
    spec = TABLES[which]
    ls = sorted(set(L_VALUES) | {k[0] for k in cells})
    ms = sorted(set(M_VALUES) | {k[1] for k in cells})
    entries = {}
    for l in ls:
        for m in ms:
            e = {"ours": None, "lo": None, "hi": None, "paper": spec["paper"].get((l, m)),
                 "runs": None, "reason": None, "paper_for": None}
            r = cells.get((l, m))
            if r is None:
                e["reason"] = "not run"
            else:
                e["runs"] = r.get("runs_used", r.get("runs"))
                e["paper_for"] = paper_setup_difference(r)
                v = r.get(spec["metric"])
                if _finite(v):
                    e["ours"] = v / spec["scale"]
                else:
                    e["reason"] = ((r.get("missing") or {}).get(spec["metric"])
                                   or "not computed")
                ci = r.get(spec["ci"])
                if isinstance(ci, (list, tuple)) and len(ci) == 2 and all(_finite(c) for c in ci):
                    e["lo"], e["hi"] = ci[0] / spec["scale"], ci[1] / spec["scale"]
            entries[(l, m)] = e
    # a cell not run is labelled as the cells that were (the sweep's setup)
    ran = [e["paper_for"] for e in entries.values() if e["runs"] is not None]
    if ran:
        common = max(set(ran), key=lambda v: (ran.count(v), v or ""))
        for e in entries.values():
            if e["runs"] is None:
                e["paper_for"] = common
    reps = {r.get("replications") for r in cells.values() if r.get("replications")}
    interval = spec["interval"] + " over runs"
    if reps:
        interval = ("median over replications (seeds) with the order-statistic interval of "
                    "the median, its exact coverage in replications.csv (>= 95 % from 6 "
                    "replications on); a cell of one seed shows its interval over runs")
    return {"which": which, "title": spec["title"], "rows": ls, "cols": ms,
            "entries": entries, "fmt": spec["fmt"], "interval": interval,
            "unit": spec["unit"], "replications": sorted(reps)}


def rough_look(table: dict) -> str | None:
    """``"rough look: N runs"`` when a cell of the table rests on fewer than
    :data:`analysis.metrics.ROUGH_LOOK_RUNS` runs (N the fewest), else None."""
    counts = [e["runs"] for e in table["entries"].values() if e["runs"] is not None]
    if counts and min(counts) < ROUGH_LOOK_RUNS:
        return f"rough look: {min(counts)} runs"
    return None


def title(table: dict) -> str:
    """The table's title, with ``rough look: N runs`` when it is one."""
    rough = rough_look(table)
    return table["title"] + (f" - {rough}" if rough else "")


def legend(table: dict) -> list[str]:
    """What the brackets, the parentheses and the unit of a table's cells mean."""
    paper_for = {e["paper_for"] for e in table["entries"].values() if e["runs"] is not None}
    if paper_for <= {None}:
        paper = "(paper X): the paper's value, same setup"
    else:
        paper = (f"(paper, S: X): the paper's value X for its setup S where this sweep's "
                 f"differs (the paper: {PAPER_SETUP['runs']} runs x "
                 f"{PAPER_SETUP['duration_s']:g} s, final window {PAPER_SETUP['window_s']:g} s)")
    lines = [f"Each cell: ours [95 % interval: {table.get('interval', 'bootstrap over runs')}] "
             f"{paper}; n/a [i]: not computed, note [i] says why.",
             f"Unit: {table['unit']}." if table.get("unit") else ""]
    rough = rough_look(table)
    if rough:
        lines.append(f"A {rough}: below {ROUGH_LOOK_RUNS} runs per cell the intervals are wide "
                     "and rest on few runs (docs/MODEL.md §Metrics / Intervals).")
    return [x for x in lines if x]


def _cell_text(e: dict, fmt, notes: list) -> str:
    if e["ours"] is None:
        if e["reason"] not in notes:
            notes.append(e["reason"])
        ours = f"n/a [{notes.index(e['reason']) + 1}]"
    else:
        ours = fmt(e["ours"])
        if e["lo"] is not None:
            ours += f" [{fmt(e['lo'])}, {fmt(e['hi'])}]"
    paper = "-" if e["paper"] is None else fmt(e["paper"])
    if e.get("paper_for") and e["paper"] is not None:
        return f"{ours} (paper, {e['paper_for']}: {paper})"
    return f"{ours} (paper {paper})"


def _runs_line(table: dict) -> str:
    counts = [e["runs"] for e in table["entries"].values() if e["runs"] is not None]
    if not counts:
        return "No cell of this table was run."
    common = max(set(counts), key=counts.count)
    reps = table.get("replications") or []
    if reps:
        each = " or ".join(str(r) for r in reps)
        return (f"Each value is the median of {each} replications of {common} runs"
                + ("." if len(set(counts)) == 1 else " (runs per replication differ)."))
    if len(set(counts)) == 1:
        return f"Each value rests on {common} runs."
    other = ", ".join(f"l={l} m={m}: {e['runs']}" for (l, m), e in table["entries"].items()
                      if e["runs"] is not None and e["runs"] != common)
    return f"Runs per cell differ: {common} runs except {other}."


def to_markdown(table: dict) -> str:
    """Markdown: rows l, columns m; each cell 'ours [95% CI] (paper X)', notes below."""
    notes: list = []
    fmt = table["fmt"]
    head = "| l \\ m | " + " | ".join(str(m) for m in table["cols"]) + " |"
    sep = "|---|" + "---|" * len(table["cols"])
    lines = [f"### {title(table)}", "", *legend(table), "", head, sep]
    for l in table["rows"]:
        cells = [_cell_text(table["entries"][(l, m)], fmt, notes) for m in table["cols"]]
        lines.append(f"| {l} | " + " | ".join(cells) + " |")
    lines += ["", _runs_line(table)]
    for i, n in enumerate(notes, 1):
        lines.append(f"[{i}] {n}")
    return "\n".join(lines) + "\n"


def to_csv(table: dict) -> str:
    """Long CSV: l, m, ours, ci_low, ci_high, paper, runs, missing_reason (empty = missing)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["l", "m", "ours", "ci_low", "ci_high", "paper", "runs", "missing_reason"])
    for (l, m), e in table["entries"].items():
        w.writerow([l, m] + ["" if e[k] is None else repr(float(e[k])) if k != "runs" else e[k]
                             for k in ("ours", "lo", "hi", "paper", "runs")]
                   + ["" if e["ours"] is not None else e["reason"]])
    return buf.getvalue()


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#",
        "$": r"\$", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}"}


def _tex_escape(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in s)


def to_tex(table: dict) -> str:
    """LaTeX tabular (booktabs): each cell 'ours [lo, hi] (paper)', notes as a footnote list."""
    notes: list = []
    fmt = table["fmt"]
    cols = table["cols"]
    lines = [f"% {title(table)}", *(f"% {x}" for x in legend(table)), r"\begin{tabular}{r" + "c" * len(cols) + "}", r"\toprule",
             r"$l \backslash m$ & " + " & ".join(str(m) for m in cols) + r" \\", r"\midrule"]
    for l in table["rows"]:
        cells = [_tex_escape(_cell_text(table["entries"][(l, m)], fmt, notes)) for m in cols]
        lines.append(f"{l} & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", f"% {_runs_line(table)}"]
    for i, n in enumerate(notes, 1):
        lines.append(f"% [{i}] {n}")
    return "\n".join(lines) + "\n"


def to_terminal(table: dict) -> str:
    """Fixed-width text for the terminal (same content as the markdown)."""
    notes: list = []
    fmt = table["fmt"]
    rows = [["l \\ m"] + [str(m) for m in table["cols"]]]
    for l in table["rows"]:
        rows.append([str(l)] + [_cell_text(table["entries"][(l, m)], fmt, notes)
                                for m in table["cols"]])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    out = [title(table), *legend(table)]
    for r in rows:
        out.append("  ".join(c.rjust(w) for c, w in zip(r, widths)))
    out.append(_runs_line(table))
    out += [f"[{i}] {n}" for i, n in enumerate(notes, 1)]
    return "\n".join(out) + "\n"


def write_tables(rows: list[dict], out_dir) -> list:
    """Write table2/table3 .md/.csv/.tex into ``out_dir`` if ``rows`` form the Tables 2-3
    experiment; returns the built tables (empty list otherwise)."""
    from pathlib import Path

    cells = table23_cells(rows)
    if not cells:
        return []
    out_dir = Path(out_dir)
    built = []
    for which in ("table2", "table3"):
        table = build_table(cells, which)
        (out_dir / f"{which}.md").write_text(to_markdown(table))
        (out_dir / f"{which}.csv").write_text(to_csv(table))
        (out_dir / f"{which}.tex").write_text(to_tex(table))
        built.append(table)
    return built
