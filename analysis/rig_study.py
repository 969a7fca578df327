"""The RIG study's tables (issue 11 item 5; docs/REPRODUCTION.md "RIG study").

    python -m analysis.rig_study claim6 results/rig_claim6
    python -m analysis.rig_study claim9 results/rig_claim9 --lsla results/rig_claim9/lsla
    python -m analysis.rig_study optuna results/rig_optuna

``claim6``: every r_near = 4 cell of the sweep against the r_near = 10 cell of the same other
parameters (the cell directory's name with ``planner.r_near=4.0`` replaced by ``10.0``), paired
run by run (:func:`analysis.compare.compare_cells`: the theoretical and the actual objective's
ratio r_near 4 / r_near 10 with its 95 % paired-bootstrap interval). ``claim9``: every RIG cell
under the sweep against the LSLA cell (ratio RIG / LSLA). A claim's verdict per setting:
``holds`` when the interval of the ratio lies above :data:`ORDERS` (the claim's size: 10^2
for "about two orders of magnitude", 10^2 for "several orders"), ``direction`` when it lies
above 1 only, ``no`` otherwise. ``optuna``: the trials of the study in ``<sweep>/optuna.db``
sorted by value (log10 of the cell's average objective), with their parameters.
Markdown on stdout, ``--json`` for the numbers.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .compare import compare_cells
from .load import CellError, find_cells, load_cell

#: The size of each claim: the ratio its interval must exceed for ``holds``.
ORDERS = {"claim6": 100.0, "claim9": 100.0}
PARTNER = ("planner.r_near=4.0", "planner.r_near=10.0")


def verdict(ci, size: float) -> str:
    """``holds`` if the interval lies above ``size``, ``direction`` if above 1, else ``no``."""
    return "holds" if ci[0] > size else "direction" if ci[0] > 1.0 else "no"


def _row(setting: str, result: dict, size: float) -> dict:
    th, ac = result["theoretical"], result["actual"]
    return {"setting": setting, "runs": result["runs"], "theoretical_ratio": th["ratio"],
            "theoretical_ci": th["ci"], "actual_ratio": ac["ratio"], "actual_ci": ac["ci"],
            "A_first": ac["A"], "A_second": ac["B"],
            "verdict_theoretical": verdict(th["ci"], size),
            "verdict_actual": verdict(ac["ci"], size)}


def claim6(root: Path) -> list[dict]:
    """r_near = 4 against r_near = 10, per setting of the other swept parameters."""
    rows = []
    for cell in find_cells(root):
        if PARTNER[0] not in cell.name:
            continue
        other = cell.with_name(cell.name.replace(*PARTNER))
        if not other.is_dir():
            continue
        setting = cell.name.replace(PARTNER[0], "").replace(",,", ",").strip(",")
        try:
            pair = load_cell(cell), load_cell(other)
        except CellError as exc:
            print(f"rig_study: skipped: {exc}", file=sys.stderr)
            continue
        rows.append(_row(setting, compare_cells(*pair), ORDERS["claim6"]))
    return rows


def claim9(root: Path, lsla: Path) -> list[dict]:
    """Every RIG cell under ``root`` against the LSLA cell ``lsla``."""
    base = load_cell(lsla)
    rows = []
    for cell in find_cells(root):
        if cell.resolve() == lsla.resolve():
            continue
        try:
            c = load_cell(cell)
        except CellError as exc:
            print(f"rig_study: skipped: {exc}", file=sys.stderr)
            continue
        if (c.config or {}).get("planner", {}).get("name") != "rig":
            continue
        rows.append(_row(str(cell.relative_to(root)), compare_cells(c, base), ORDERS["claim9"]))
    return rows


def optuna_trials(root: Path) -> list[dict]:
    """The completed trials of the study stored in ``root/optuna.db``, best first."""
    import optuna

    from pipeline.tune import storage_url

    storage = storage_url(root)
    (summary,) = optuna.get_all_study_summaries(storage)
    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    return [{"number": t.number, "value": t.value, "avg_objective": 10.0 ** t.value,
             "params": t.params} for t in sorted(done, key=lambda t: t.value)]


def _ci(ci) -> str:
    return f"[{ci[0]:.3g}, {ci[1]:.3g}]"


def markdown(kind: str, rows: list[dict]) -> str:
    if kind == "optuna":
        keys = sorted({k for r in rows for k in r["params"]})
        head = ["trial", "avg objective"] + [k.removeprefix("planner.") for k in keys]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in rows:
            vals = [f"{r['params'][k]:.3g}" for k in keys]
            lines.append(f"| {r['number']} | {r['avg_objective']:.3g} | " + " | ".join(vals) + " |")
        return "\n".join(lines)
    first, second = ("r_near 4", "r_near 10") if kind == "claim6" else ("RIG", "LSLA")
    lines = [f"| setting | runs | theoretical {first} / {second} | actual {first} / {second} | "
             f"A ({first}) | A ({second}) | verdict (theor. / actual) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['runs']} | {r['theoretical_ratio']:.3g} "
                     f"{_ci(r['theoretical_ci'])} | {r['actual_ratio']:.3g} {_ci(r['actual_ci'])} "
                     f"| {r['A_first']:.3g} | {r['A_second']:.3g} | {r['verdict_theoretical']} / "
                     f"{r['verdict_actual']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.rig_study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=("claim6", "claim9", "optuna"))
    p.add_argument("root", type=Path, help="the sweep directory")
    p.add_argument("--lsla", type=Path, help="claim9: the LSLA cell")
    p.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    a = p.parse_args(argv)
    if a.kind == "claim9" and a.lsla is None:
        p.error("claim9 needs --lsla CELL")
    rows = (claim6(a.root) if a.kind == "claim6" else claim9(a.root, a.lsla)
            if a.kind == "claim9" else optuna_trials(a.root))
    print(json.dumps(rows, indent=2) if a.json else markdown(a.kind, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
