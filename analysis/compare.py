"""``aoa-analyze compare A B``: paired comparison of two cells, or of two sweeps cell by cell.

Run i of a seed sees the same beacons, initial error and noises under every planner (common
random numbers, docs/MODEL.md §Randomness), so two cells run with the same seed are compared
run by run. A and B are cell directories, or sweep directories whose cells are matched by
their path relative to the sweep (the cell name, e.g. ``planner.l=3,planner.m=3``); only runs
present in both cells (same run index, same seed) are used.

Two statistics, lower is better for both, each as a ratio A / B with a 95 % interval from
the same paired bootstrap (resample the matched runs with replacement, the same indices
for A and B; 2000 resamples, seed 0):

- ``theoretical``: the per-run final-window objective ``J_i = mean over the final window
  of det P_k|k`` of run i; the statistic is ``mean_i J_i(A) / mean_i J_i(B)`` (the ratio of
  the cells' ``avg_objective_theoretical``). Also reported: the share of runs with
  ``J_i(A) < J_i(B)``.
- ``actual``: the average over the final window of the actual objective
  ``A_k = det cov_runs(e_k)`` (docs/MODEL.md §Actual objective); the statistic is
  ``avg A(A) / avg A(B)`` (the ratio of the cells' ``avg_objective``).

Intervals are basic (pivotal) on the log scale, like the cells' own intervals
(docs/MODEL.md §Intervals): ``[r^2 / q_hi, r^2 / q_lo]`` with ``q`` the 2.5 % and 97.5 %
quantiles of the replicated ratios. Verdict: ``A better`` if the interval lies below 1,
``B better`` if above, else ``not significant``. The final window is
``scenario.window_s`` (as ``aoa-analyze``) unless ``--window-s`` is given.

Exit 0 whatever the verdict; 2 with one line on stderr for bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import metrics as M
from .load import CellError, describe, find_cells, is_cell_dir, label, load_cell

PROG = "aoa-analyze compare"
DEFAULT_RESAMPLES = 2000
LEVEL = 0.95


class CompareError(ValueError):
    """Input that cannot be compared (the message says why)."""


def _window(cell, window_s):
    if window_s is not None:
        return float(window_s)
    from .cli import default_window_s

    return default_window_s(cell.config)


def matched_runs(a, b):
    """Indices into the stacked runs of cells a and b of the runs both have: (ia, ib)."""
    pos_a = {int(r): i for i, r in enumerate(a.run_index)}
    pos_b = {int(r): i for i, r in enumerate(b.run_index)}
    common = sorted(set(pos_a) & set(pos_b))
    return (np.array([pos_a[r] for r in common], dtype=int),
            np.array([pos_b[r] for r in common], dtype=int))


def _ratio_interval(estimate, replicates):
    """Log-basic interval of a positive ratio from its bootstrap replicates. Centred at the
    estimate: the plug-in factor ``((N - 1) / N)^3`` of :func:`analysis.metrics.objective_interval`
    is the same in both cells of the N paired runs and cancels in their ratio."""
    return M.log_basic_interval(replicates, estimate, LEVEL)


def _verdict(ci) -> str:
    lo, hi = ci
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "not significant"
    if hi < 1.0:
        return "A better"
    if lo > 1.0:
        return "B better"
    return "not significant"


def compare_cells(a, b, window_s=None, n_boot: int = DEFAULT_RESAMPLES, seed: int = 0) -> dict:
    """Paired comparison of two loaded cells (:class:`analysis.load.Cell`) -> a JSON-able dict."""
    if a.n_steps != b.n_steps or not np.allclose(a.t, b.t):
        raise CompareError(f"{a.path} and {b.path} have different time grids "
                           f"({a.n_steps} and {b.n_steps} steps)")
    ia, ib = matched_runs(a, b)
    if ia.size < M.MIN_RUNS_FOR_A:
        raise CompareError(f"{a.path} and {b.path} share {ia.size} runs; a paired comparison "
                           f"needs >= {M.MIN_RUNS_FOR_A}")
    seeds_a, seeds_b = np.asarray(a.seeds)[ia], np.asarray(b.seeds)[ib]
    if not np.array_equal(seeds_a, seeds_b):
        raise CompareError(f"{a.path} and {b.path} were not run with the same seed "
                           f"({sorted(set(seeds_a.tolist()))} vs {sorted(set(seeds_b.tolist()))})")
    w = _window(a, window_s)
    wb = _window(b, window_s)
    if w != wb:
        raise CompareError(f"{a.path} and {b.path} have different final windows ({w} and {wb} s)")
    t = a.t
    mask = M.final_window(t, w)
    ea = M.errors(a.arrays["truth"][ia], a.arrays["estimate"][ia])
    eb = M.errors(b.arrays["truth"][ib], b.arrays["estimate"][ib])
    Ja = M.det3x3(a.arrays["covariance"][ia][:, mask]).mean(axis=1)  # (n,) per-run J_i
    Jb = M.det3x3(b.arrays["covariance"][ib][:, mask]).mean(axis=1)
    n = ia.size

    rng = np.random.default_rng(seed)
    counts = np.zeros((n_boot, n))
    np.add.at(counts, (np.arange(n_boot)[:, None], rng.integers(0, n, size=(n_boot, n))), 1.0)
    # theoretical: ratio of the mean per-run J over the same resampled runs
    theo = float(Ja.mean() / Jb.mean())
    theo_reps = (counts @ Ja) / (counts @ Jb)
    # actual: A_k of the same resampled runs in both cells (only the final window matters)
    ea_w, eb_w = ea[:, mask], eb[:, mask]
    chunks = np.array_split(counts, max(1, n_boot // 250))
    Aa = M._objective_from_counts(ea_w, chunks).mean(axis=1)
    Ab = M._objective_from_counts(eb_w, chunks).mean(axis=1)
    act_a = float(M.actual_objective(ea_w).mean())
    act_b = float(M.actual_objective(eb_w).mean())
    act = act_a / act_b
    with np.errstate(divide="ignore", invalid="ignore"):
        act_reps = Aa / Ab
    act_reps = np.where(np.isfinite(act_reps) & (act_reps > 0), act_reps, np.nan)
    theo_ci = _ratio_interval(theo, theo_reps)
    act_ci = _ratio_interval(act, np.nan_to_num(act_reps, nan=0.0))
    return {
        "A": str(a.path), "B": str(b.path), "label_A": label(describe(a.config)),
        "label_B": label(describe(b.config)), "runs": int(n), "window_s": w,
        "resamples": int(n_boot), "bootstrap_seed": int(seed),
        "theoretical": {"A": float(Ja.mean()), "B": float(Jb.mean()), "ratio": theo,
                        "ci": list(theo_ci), "verdict": _verdict(theo_ci),
                        "runs_A_lower": float(np.mean(Ja < Jb))},
        "actual": {"A": act_a, "B": act_b, "ratio": act, "ci": list(act_ci),
                   "verdict": _verdict(act_ci)},
    }


def pairs(path_a: Path, path_b: Path) -> list[tuple[str, Path, Path]]:
    """(name, cell A, cell B) to compare: the two cells, or matching cells of two sweeps."""
    if is_cell_dir(path_a) and is_cell_dir(path_b):
        return [(".", path_a, path_b)]
    if is_cell_dir(path_a) or is_cell_dir(path_b):
        raise CompareError(f"compare a cell with a cell or a sweep with a sweep "
                           f"({path_a} and {path_b} are not both cells)")
    cells_a = {str(c.relative_to(path_a)): c for c in find_cells(path_a)}
    cells_b = {str(c.relative_to(path_b)): c for c in find_cells(path_b)}
    names = sorted(set(cells_a) & set(cells_b))
    if not names:
        raise CompareError(f"{path_a} and {path_b} have no cell names in common")
    return [(name, cells_a[name], cells_b[name]) for name in names]


def _json_clean(x):
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _text(name: str, r: dict) -> str:
    def line(key, title):
        s = r[key]
        lo, hi = s["ci"]
        ci = "n/a" if not (math.isfinite(lo) and math.isfinite(hi)) else f"[{lo:.3g}, {hi:.3g}]"
        return (f"  {title:38s} A {s['A']:.4g}  B {s['B']:.4g}  A/B {s['ratio']:.3g} "
                f"95% {ci}  -> {s['verdict']}")
    head = f"{name}: A = {r['label_A']} ({r['A']}), B = {r['label_B']} ({r['B']}); " \
           f"{r['runs']} paired runs, final {r['window_s']:g} s"
    extra = f"  runs with J_i(A) < J_i(B): {100 * r['theoretical']['runs_A_lower']:.0f} %"
    return "\n".join([head, line("theoretical", "per-run final-window mean det P"),
                      extra, line("actual", "final-window average of A_k")])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("a", help="cell or sweep directory A")
    p.add_argument("b", help="cell or sweep directory B (same seed)")
    p.add_argument("--window-s", type=float, default=None, help="final window in s "
                   "(default: scenario.window_s, as aoa-analyze)")
    p.add_argument("--bootstrap", type=int, default=DEFAULT_RESAMPLES,
                   help=f"paired bootstrap resamples (default {DEFAULT_RESAMPLES})")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--json", action="store_true", help="print JSON (a list, one entry per pair)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    a, b = Path(args.a), Path(args.b)
    if args.bootstrap < 10:
        print(f"{PROG}: --bootstrap must be >= 10, got {args.bootstrap}", file=sys.stderr)
        return 2
    if args.window_s is not None and not args.window_s > 0:
        print(f"{PROG}: --window-s must be > 0, got {args.window_s}", file=sys.stderr)
        return 2
    for p in (a, b):
        if not p.is_dir():
            print(f"{PROG}: {p}: not a directory", file=sys.stderr)
            return 2
    try:
        results = []
        for name, ca, cb in pairs(a, b):
            r = compare_cells(load_cell(ca), load_cell(cb), args.window_s, args.bootstrap, args.seed)
            results.append((name, r))
    except (CompareError, CellError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        out = [dict(cell=name, **_json_clean(r)) for name, r in results]
        print(json.dumps(out, indent=2, allow_nan=False))
    else:
        print("\n\n".join(_text(name, r) for name, r in results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
