"""``python -m analysis.settling PATH``: the settling time of every cell below PATH by both
definitions (last exit, first entry; analysis.metrics.settling_time) and several bands, of
the actual objective A_k and the theoretical objective Jbar_k, as a markdown table.

For choosing a settling definition (docs/MODEL.md §Metrics / Settling time); the window is
aoa-analyze's default for the cell (analysis.cli.default_window_s).
"""
from __future__ import annotations

import argparse
import sys

from . import metrics as M
from .cli import default_window_s
from .load import CellError, describe, find_cells, label, load_cell

BANDS = (0.02, 0.05, 0.10)


def settling_rows(path, bands=BANDS) -> list[dict]:
    """One dict per cell: label, runs, window and ``{(series, definition, band): seconds}``
    (NaN: never settles) for series ``A`` and ``Jbar``."""
    rows = []
    for cdir in find_cells(path):
        try:
            cell = load_cell(cdir)
        except CellError as exc:
            print(f"skipped {exc}", file=sys.stderr)
            continue
        a = cell.arrays
        series = {"A": M.actual_objective(M.errors(a["truth"], a["estimate"])),
                  "Jbar": M.theoretical_objective(a["covariance"])}
        w = default_window_s(cell.config)
        values = {(name, d, b): float(M.settling_time(s, cell.t, w, b, d))
                  for name, s in series.items() for d in M.SETTLING_DEFINITIONS for b in bands}
        rows.append({"label": label(describe(cell.config)), "runs": cell.n_runs,
                     "window_s": w, "values": values})
    return rows


def to_markdown(rows: list[dict], bands=BANDS) -> str:
    head = ["cell", "runs", "series"] + [f"{d} {100 * b:g} %" for d in M.SETTLING_DEFINITIONS
                                         for b in bands]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        for name in ("A", "Jbar"):
            vals = [r["values"][(name, d, b)] for d in M.SETTLING_DEFINITIONS for b in bands]
            cells = ["never" if v != v else f"{v:.0f}" for v in vals]
            lines.append(f"| {r['label']} | {r['runs']} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.settling", description=__doc__.split("\n\n")[0])
    p.add_argument("path", help="a cell or sweep directory")
    args = p.parse_args(argv)
    print(to_markdown(settling_rows(args.path)), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
