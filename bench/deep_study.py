"""A small study of the deep planners against LSLA l=3 m=3 (issue 10), cells written by the
real pipeline (:func:`pipeline.runner.run_cell`) so that ``aoa-analyze compare`` reads them.

    python bench/deep_study.py OUT --scenario s1 --runs 100 --duration 500 --window 200
    aoa-analyze compare OUT/s1/tree OUT/s1/lsla

Cells: ``OUT/<scenario>/<label>`` for LSLA l=3 m=3 and every planner given with
``--planner label:name:key=value,...`` (default: tree and cem at their defaults). The
config is the scenario file's with ``duration`` and ``window_s`` replaced, seed 0. Cells
resume like every cell of the pipeline.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aoa_ipp.registry import planners  # noqa: E402
from pipeline.config import resolve  # noqa: E402
from pipeline.runner import run_cell  # noqa: E402

DEFAULT_PLANNERS = ("lsla:lsla:l=3,m=3", "tree:tree:", "cem:cem:")


def planner_config(text: str) -> tuple[str, dict]:
    """``label:name:key=value,...`` -> (label, the planner's resolved config dict)."""
    parts = text.split(":", 2)
    label, name, rest = parts[0], parts[1], parts[2] if len(parts) > 2 else ""
    spec = planners.get(name)
    values = {}
    for item in filter(None, rest.split(",")):
        key, value = item.split("=", 1)
        values[key] = yaml.safe_load(value)
    return label, {"name": name, **spec.params.from_dict(values).to_dict()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--scenario", default="s1")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument("--window", type=float, default=None, help="final window s (default: the scenario's)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--planner", action="append", default=None, help="label:name:key=value,...")
    args = ap.parse_args(argv)
    scenario = yaml.safe_load((ROOT / "conf" / "scenario" / f"{args.scenario}.yaml").read_text())
    if args.duration is not None:
        scenario["duration"] = args.duration
    if args.window is not None:
        scenario["window_s"] = args.window
    for text in args.planner or DEFAULT_PLANNERS:
        label, planner = planner_config(text)
        cell = args.out / args.scenario / label
        # the pipeline's checks on everything but the planner, whose parameters were checked
        # by its own Params class above
        config = resolve({"scenario": scenario, "planner": {"name": "lsla"}, "runs": args.runs,
                          "seed": 0, "out": str(cell),
                          "runner": {"workers": args.workers, "batch_size": 10, "progress": "log"}})
        config["planner"] = planner
        run_cell(config, cell, label=label)
    return 0


if __name__ == "__main__":
    sys.exit(main())
