"""The joint study of the paper's readings, scored on every quantitative claim at once
(docs/REPRODUCTION.md, "Readings of the paper, tested together").

    python -m analysis.reading_study run results/readings --seeds 0 1   # the aoa-run cells
    python -m analysis.reading_study table results/readings            # the scored table

The grid: metric reading {``A``: across runs at each step, the default;
``W``: each run's error covariance over the window, analysis.run_window} x turn reading
{``eq1``, ``arc_over_T``: ``scenario.turn_reading``} x Eq. 7 form {``given``: the
scenario's sigma2; ``sigma2=0``: no range term; ``linear``: ``scenario.range_law=linear``,
R = sigma2 d + sigma2_min with the scenario's sigma2} x settling definition {last exit,
first entry}. The metric reading and the settling definition are analysis choices on the same
logs; the turn reading and the Eq. 7 form are runs.

Cells per run configuration and seed (LSLA l=3 m=3, RIG with its defaults; runner.workers=1):
s1 LSLA (Tables 2-3), s2 LSLA and RIG (Fig. 4), s4 LSLA and RIG (Fig. 6), s5 LSLA and RIG
(Fig. 7). Every claim of :data:`CLAIMS` gets a distance ``d = |log10(ours / paper)|`` (0
inside a stated range or on the stated side of a one-sided claim); a combination's score
is its largest distance, taken on the median over the seeds of each claim's value. The
ratios LSLA / RIG are taken on the same runs (LSLA's first runs, as many as the RIG cell's).
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from . import metrics as M
from . import run_window as R

#: aoa-run of the Python that runs this module (the project's venv)
AOA_RUN = str(Path(sys.executable).with_name("aoa-run"))
TURNS = ("eq1", "arc_over_T")
EQ7 = ("given", "sigma2=0", "linear")
#: the aoa-run overrides of each Eq. 7 form
EQ7_OVERRIDES = {"given": [], "sigma2=0": ["scenario.sigma2=0"],
                 "linear": ["scenario.range_law=linear"]}
METRIC_READINGS = ("A", "W")
#: (scenario, planners, runs per cell by planner)
CELLS = (("s1", ("lsla",), {"lsla": 100}),
         ("s4", ("lsla", "rig"), {"lsla": 100, "rig": 30}),
         ("s5", ("lsla", "rig"), {"lsla": 100, "rig": 30}),
         ("s2", ("lsla", "rig"), {"lsla": 100, "rig": 30}))

#: The claims, each ``(key, text, paper, kind)``; kind ``point`` (distance to the value),
#: ``range`` (to the interval), ``at_most`` (0 when at or below).
CLAIMS = (
    ("table2", "Table 2: s1 LSLA 3x3 average objective", 3.07e-11, "point"),
    ("table3", "Table 3: s1 settling time, s", (164.0, 230.0), "range"),
    ("s4_lsla", "Fig. 6b: s4 LSLA final level", 6.8e-14, "point"),
    ("s4_rig", "Fig. 6b: s4 RIG final level", 1.0e-13, "point"),
    ("s4_settling", "Fig. 6b: s4 LSLA settling, s", 954.0, "point"),
    ("s5_ratio", "Fig. 7: s5 LSLA / RIG (several orders: <= 1e-2)", 1e-2, "at_most"),
    ("fig4_ratio", "Fig. 4: s2 LSLA / RIG (LSLA better: <= 1)", 1.0, "at_most"),
)


def cell_dir(root: Path, seed: int, scenario: str, planner: str, turn: str, eq7: str) -> Path:
    tag = eq7.replace("=", "_")
    return Path(root) / f"seed{seed}" / scenario / planner / f"{turn}_{tag}"


def commands(root: Path, seeds, scenarios=None, planners_only=None, eq7_only=None,
             runs_override: dict | None = None, turns_only=None) -> list[list[str]]:
    """The aoa-run command lines of the grid (one cell each), optionally only some
    scenarios, planners, Eq. 7 forms or turn readings, and with other run counts by planner."""
    out = []
    for seed, (sc, planners, runs), turn, eq7 in itertools.product(seeds, CELLS, TURNS, EQ7):
        if ((scenarios and sc not in scenarios) or (eq7_only and eq7 not in eq7_only)
                or (turns_only and turn not in turns_only)):
            continue
        for planner in planners:
            if planners_only and planner not in planners_only:
                continue
            n = (runs_override or {}).get(planner, runs[planner])
            cmd = [AOA_RUN, f"scenario={sc}", f"planner={planner}", f"runs={n}",
                   f"seed={seed}", f"scenario.turn_reading={turn}", "runner.workers=1",
                   f"out={cell_dir(root, seed, sc, planner, turn, eq7)}"]
            # the scenario's own Eq. 7 first, LSLA (cheap) before RIG, seed by seed
            out.append(((seed, eq7 != "given", planner == "rig"), cmd + EQ7_OVERRIDES[eq7]))
    return [cmd for _, cmd in sorted(out, key=lambda kc: kc[0])]


def distance(value: float, paper, kind: str) -> float:
    """``|log10(value / paper)|`` (point), to the nearer end outside a range, or above an
    upper bound (at_most); NaN if the value is missing or not positive."""
    if not (isinstance(value, float) and value > 0 and math.isfinite(value)):
        return float("nan")
    lv = math.log10(value)
    if kind == "point":
        return abs(lv - math.log10(paper))
    if kind == "range":
        lo, hi = (math.log10(p) for p in paper)
        return max(0.0, lo - lv, lv - hi)
    return max(0.0, lv - math.log10(paper))


def cell_values(path: Path, slide_s: float = R.DEFAULT_SLIDE_S, first: int | None = None) -> dict | None:
    """Both metric readings of one cell: final-window levels (divergent runs left out, with
    their number) and settling times by both definitions; of its first ``first`` runs only
    when given (to pair an LSLA cell with a smaller RIG cell of the same seed)."""
    from .cli import default_window_s
    from .load import CellError, load_cell

    try:
        cell = load_cell(path)
    except (CellError, FileNotFoundError) as exc:
        print(f"skipped {path}: {exc}", file=sys.stderr)
        return None
    a = cell.arrays if first is None else {k: v[:first] for k, v in cell.arrays.items()}
    e = M.errors(a["truth"], a["estimate"])
    w = default_window_s(cell.config)
    keep = ~M.divergent_runs(M.nees(e, a["covariance"]), cell.t, w)
    e = e[keep]
    A = M.actual_objective(e)
    out = {"runs": int(keep.size), "divergent": int((~keep).sum()),
           "A": float(M.window_mean(A, cell.t, w)),
           "W": R.final_run_window_objective(e, cell.t, w)}
    out["loiter_km"] = loiter_radius(a, cell.t, w)
    for d in M.SETTLING_DEFINITIONS:
        out[f"A settling {d}"] = float(M.settling_time(A, cell.t, w, M.DEFAULT_BAND, d))
        out[f"W settling {d}"] = R.run_window_settling(e, cell.t, w, slide_s, M.DEFAULT_BAND, d)
    return out


def loiter_radius(arrays, t, window_s: float) -> float:
    """Median over runs of the true distance to the nearest beacon, averaged over the final
    window, km (how tightly the vehicle circles a beacon in s4-s5)."""
    mask = M.final_window(t, window_s)
    p = np.asarray(arrays["truth"])[:, mask, None, :2]
    d = np.linalg.norm(np.asarray(arrays["beacons"])[:, mask] - p, axis=-1).min(axis=-1)
    return float(np.median(d.mean(axis=1)))


def claim_values(root: Path, seed: int, turn: str, eq7: str, metric: str, settling: str) -> dict:
    """Each claim's value of one combination and seed (NaN where a cell is missing)."""
    def get(sc, planner, key):
        v = VALUES.get((seed, sc, planner, turn, eq7))
        return float("nan") if v is None else v[key]

    lvl, st = metric, f"{metric} settling {settling}"
    return {"table2": get("s1", "lsla", lvl), "table3": get("s1", "lsla", st),
            "s4_lsla": get("s4", "lsla", lvl), "s4_rig": get("s4", "rig", lvl),
            "s4_settling": get("s4", "lsla", st),
            "s5_ratio": get("s5", "lsla_paired", lvl) / get("s5", "rig", lvl),
            "fig4_ratio": get("s2", "lsla_paired", lvl) / get("s2", "rig", lvl)}


VALUES: dict = {}


def load_values(root: Path, slide_s: float) -> list[int]:
    """Fill :data:`VALUES` from the cells under ``root``; the seeds found."""
    seeds = sorted(int(p.name[4:]) for p in Path(root).glob("seed[0-9]*"))
    for seed, (sc, planners, _), turn, eq7 in itertools.product(seeds, CELLS, TURNS, EQ7):
        for planner in planners:
            p = cell_dir(root, seed, sc, planner, turn, eq7)
            if (p / "cell.json").exists():
                VALUES[(seed, sc, planner, turn, eq7)] = cell_values(p, slide_s)
        rig = VALUES.get((seed, sc, "rig", turn, eq7))
        if rig and "lsla" in planners:  # LSLA on the RIG cell's runs: a paired ratio
            VALUES[(seed, sc, "lsla_paired", turn, eq7)] = cell_values(
                cell_dir(root, seed, sc, "lsla", turn, eq7), slide_s, first=rig["runs"])
    return seeds


def table(root: Path, slide_s: float = R.DEFAULT_SLIDE_S, eq7_forms=None, turns=None) -> list[dict]:
    """One row per combination (only the Eq. 7 forms ``eq7_forms`` and turn readings
    ``turns`` if given): the median over seeds of each claim's value, its distance, and the
    score (largest distance over the claims with a value)."""
    seeds = load_values(root, slide_s)
    rows = []
    for metric, turn, eq7, settling in itertools.product(METRIC_READINGS, turns or TURNS,
                                                         eq7_forms or EQ7, M.SETTLING_DEFINITIONS):
        per_seed = [claim_values(root, s, turn, eq7, metric, settling) for s in seeds]
        row = {"metric": metric, "turn": turn, "eq7": eq7, "settling": settling,
               "seeds": len(seeds), "values": {}, "distances": {}}
        for key, _, paper, kind in CLAIMS:
            vals = np.array([p[key] for p in per_seed], dtype=float)
            n = int(np.isfinite(vals).sum())
            med = float(np.median(vals[np.isfinite(vals)])) if n else float("nan")
            row["values"][key] = med
            row["values"][key + "_n"] = n
            row["distances"][key] = distance(med, paper, kind)
        rest = [v for k, v in row["distances"].items() if k != "s5_ratio" and v == v]
        row["score_without_s5"] = max(rest) if rest else float("nan")
        d = [v for v in row["distances"].values() if v == v]
        row["score"] = max(d) if len(d) == len(CLAIMS) else float("nan")
        row["score_partial"] = max(d) if d else float("nan")
        rows.append(row)
    inf = float("inf")
    rows.sort(key=lambda r: (r["score"] != r["score"], r["score"] if r["score"] == r["score"]
                             else inf, r["score_partial"] if r["score_partial"] == r["score_partial"]
                             else inf))
    return rows


def _fmt(key, v):
    if v != v:
        return "n/a"
    return f"{v:.0f}" if "settling" in key or key == "table3" else f"{v:.3g}"


def to_markdown(rows: list[dict]) -> str:
    head = (["metric", "turn", "Eq. 7", "settling"] + [k for k, *_ in CLAIMS]
            + ["score (max |log10|)", "factor", "score without s5_ratio"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"{_fmt(k, r['values'][k])} ({r['distances'][k]:.2f}; {r['values'][k + '_n']})"
                 for k, *_ in CLAIMS]
        s = r["score"] if r["score"] == r["score"] else r["score_partial"]
        tag = "" if r["score"] == r["score"] else " (partial)"
        lines.append(f"| {r['metric']} | {r['turn']} | {r['eq7']} | {r['settling']} | "
                     + " | ".join(cells) + f" | {s:.2f}{tag} | {10 ** s:.2f}x | "
                     f"{r['score_without_s5']:.2f} ({10 ** r['score_without_s5']:.2f}x) |")
    paper = "; ".join(f"{k}: {text}, paper {p}" for k, text, p, _ in CLAIMS)
    return ("Each claim: the median over the seeds (its distance |log10(ours / paper)|; the "
            "number of seeds).\n\n" + "\n".join(lines) + f"\n\nClaims: {paper}.\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.reading_study",
                                description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run", help="run the grid's cells (skips cells already complete)")
    r.add_argument("root")
    r.add_argument("--seeds", type=int, nargs="+", default=[0])
    r.add_argument("--scenarios", nargs="+", help="only these scenarios")
    r.add_argument("--planners", nargs="+", help="only these planners")
    r.add_argument("--eq7", nargs="+", choices=EQ7, help="only these Eq. 7 forms")
    r.add_argument("--turns", nargs="+", choices=TURNS, help="only these turn readings")
    r.add_argument("--rig-runs", type=int, help="runs per RIG cell (default: CELLS)")
    r.add_argument("--lsla-runs", type=int, help="runs per LSLA cell (default: CELLS)")
    r.add_argument("--dry-run", action="store_true", help="print the command lines only")
    t = sub.add_parser("table", help="score every combination (markdown; --json for numbers)")
    t.add_argument("root")
    t.add_argument("--slide-s", type=float, default=R.DEFAULT_SLIDE_S,
                   help="sliding window of the W reading's settling time, s")
    t.add_argument("--json", metavar="PATH")
    t.add_argument("--eq7", nargs="+", choices=EQ7, help="only the rows of these Eq. 7 forms")
    t.add_argument("--turns", nargs="+", choices=TURNS, help="only the rows of these turn readings")
    args = p.parse_args(argv)
    if args.what == "run":
        override = {k: n for k, n in (("rig", args.rig_runs), ("lsla", args.lsla_runs)) if n}
        for cmd in commands(Path(args.root), args.seeds, args.scenarios, args.planners,
                            args.eq7, override, args.turns):
            print(shlex.join(cmd), flush=True)
            if not args.dry_run:
                subprocess.run(cmd, check=False)
        return 0
    rows = table(Path(args.root), args.slide_s, args.eq7, args.turns)
    print(to_markdown(rows), end="")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
