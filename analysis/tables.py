"""Tables 2-3 of the paper (scenario 1, LSLA l x m grid) beside the project's values.

Each cell of a table shows ours with its 95 % interval over runs (bootstrap for the average
objective, delete-d jackknife for the settling time) and the paper's value.
Table 2 is the average objective in units of 1e-11, Table 3 the settling time in s.
A value that could not be computed is shown as ``n/a`` with a numbered note saying why;
NaN or Inf is never written as a number.

Inputs are the per-cell ``metrics.json`` dicts written by ``aoa-analyze``.
"""
from __future__ import annotations

import csv
import io
import math

from analysis.metrics import METRICS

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

def _objective_text(v: float) -> str:
    """Two decimals in the paper's range (0.1 to 100, units of 1e-11), else 3 significant
    digits, so a value orders of magnitude off the paper's still shows."""
    return f"{v:.2f}" if 0.1 <= abs(v) < 100 else f"{v:.3g}"


TABLES = {
    "table2": {"title": "Table 2 - average objective (units of 1e-11), scenario 1",
               "metric": "avg_objective", "ci": "avg_objective_ci", "scale": 1e-11,
               "paper": PAPER_TABLE2, "fmt": _objective_text,
               "interval": "bootstrap, log-basic"},
    "table3": {"title": "Table 3 - settling time of the objective (s), scenario 1",
               "metric": "settling_time_s", "ci": "settling_time_ci", "scale": 1.0,
               "paper": PAPER_TABLE3, "fmt": METRICS["settling_time_s"].format,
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
                 "runs": None, "reason": None}
            r = cells.get((l, m))
            if r is None:
                e["reason"] = "not run"
            else:
                e["runs"] = r.get("runs_used", r.get("runs"))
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
    reps = {r.get("replications") for r in cells.values() if r.get("replications")}
    interval = spec["interval"] + " over runs"
    if reps:
        interval = ("median over replications (seeds) with the order-statistic interval of "
                    "the median, its exact coverage in replications.csv (>= 95 % from 6 "
                    "replications on); a cell of one seed shows its interval over runs")
    return {"which": which, "title": spec["title"], "rows": ls, "cols": ms,
            "entries": entries, "fmt": spec["fmt"], "interval": interval,
            "replications": sorted(reps)}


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
    lines = [f"### {table['title']}", "",
             f"Ours with its 95 % interval ({table.get('interval', 'bootstrap over runs')}), "
             "the paper's value in parentheses.",
             "", head, sep]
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
    lines = [f"% {table['title']}", r"\begin{tabular}{r" + "c" * len(cols) + "}", r"\toprule",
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
    out = [table["title"]]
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
