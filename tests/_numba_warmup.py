"""Compile the project's numba functions into their on-disk cache before the tests start.

``python -m tests._numba_warmup GROUP`` runs two short runs of each config of GROUP through
the worker's own path (:func:`pipeline.execution.run_batch`: simulate, write the MCAP file)
and reads the files back (:func:`pipeline.log_reader.read_run`), in a temporary directory.
Every compiled function is ``cache=True`` (aoa_ipp/_numba.py), so what it compiles is
written next to its module, and every later process loads it instead of compiling it again.

tests/conftest.py runs the groups side by side once, in the pytest-xdist controller, before
the workers start: on a fresh checkout (no cache yet) every ``aoa-run`` subprocess, every
one of its pool workers and every xdist worker would otherwise compile the same functions
at the same time, each for a minute or more. The warm-up checks nothing: the tests do.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

SHORT = ["scenario.window_s=10", "runs=4"]
#: the configs of each group (aoa-run overrides); the groups split the compile time evenly
GROUPS = {
    "lsla": [["planner.l=1", "planner.m=3", "scenario.duration=20"],
             ["planner.l=3", "planner.m=3", "scenario.duration=20"],
             ["planner=tree", "scenario.duration=20"],
             ["scenario=s4", "planner=rig", "scenario.duration=20"]],
    "other": [["planner=cem", "scenario.duration=20"],
              # straight: the estimators without a second compile of the look-ahead
              ["estimator=pf", "planner=straight", "scenario.duration=20"],
              ["estimator=gsukf", "planner=straight", "scenario.duration=20"]],
}


def warm(group: str) -> None:
    from pipeline.execution import run_batch
    from pipeline.log_format import run_file_name
    from pipeline.log_reader import read_run
    from pipeline.precheck import precheck_cells

    with tempfile.TemporaryDirectory(prefix="aoa-warmup-") as tmp:
        for i, overrides in enumerate(GROUPS[group]):
            (cell,) = precheck_cells([*SHORT, *overrides])
            cell_dir = Path(tmp) / str(i)
            cell_dir.mkdir()
            for run, status in run_batch(cell.config, str(cell_dir), [0, 1]):
                if status["status"] == "ok":
                    read_run(cell_dir / run_file_name(run))


if __name__ == "__main__":
    for name in sys.argv[1:]:
        warm(name)
