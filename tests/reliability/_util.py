"""Shared helpers of the reliability suite: drive the real console scripts, read records.

Every helper runs the project's own code paths (``aoa-run`` as a subprocess in its own
process group, ``aoa-analyze``/``aoa-view`` in-process through their ``main`` or as
subprocesses); nothing under test is mocked.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from pipeline.execution import FAULT_ENV
from pipeline.log_format import run_file_name
from pipeline.log_reader import step_messages_equal

#: The tiny cell every test uses: scenario s1 shortened to 20 s, LSLA l=1 (the default).
TINY = ["scenario.duration=20", "scenario.window_s=10", "planner.l=1"]
#: The sweep of the suite: two cells (m = 3 and 4) of RUNS runs each.
RUNS = 6
SWEEP = ["-m", *TINY, "planner.m=3,4", f"runs={RUNS}"]
CELL_NAMES = {m: f"planner.l=1,planner.m={m},scenario.duration=20,scenario.window_s=10"
              for m in (3, 4)}
#: metrics.json fields that hold wall-clock timing (they differ between identical runs).
TIMING_METRICS = ("decision_time_ms_median", "decision_time_ms_p95")


def aoa_run_cmd() -> list[str]:
    script = Path(sys.executable).with_name("aoa-run")
    return [str(script)] if script.exists() else [sys.executable, "-m", "pipeline.app"]


def script(name: str, module: str) -> list[str]:
    path = Path(sys.executable).with_name(name)
    return [str(path)] if path.exists() else [sys.executable, "-m", module]


def clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (FAULT_ENV, "HYDRA_FULL_ERROR")}
    env["RERUN_ANALYTICS"] = "0"
    env.update(extra)
    return env


def aoa_run(*args, cwd, env=None, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run(aoa_run_cmd() + [str(a) for a in args], cwd=cwd,
                          env=env or clean_env(), capture_output=True, text=True,
                          timeout=timeout)


def start_aoa_run(*args, cwd, env) -> subprocess.Popen:
    """``aoa-run`` in a new session (its own process group: the test kills the group)."""
    return subprocess.Popen(aoa_run_cmd() + [str(a) for a in args], cwd=cwd, env=env,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def kill_group(proc: subprocess.Popen, timeout: float = 30.0) -> None:
    """SIGKILL the whole process group of ``proc`` (aoa-run and its workers) and wait
    until none of them is left, so no test leaves a process behind."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.communicate()
    deadline = time.monotonic() + timeout
    while True:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        if time.monotonic() > deadline:
            raise AssertionError("processes of the killed aoa-run outlived SIGKILL")
        time.sleep(0.02)


def run_like_aoa_run(argv, session=None):
    """The one cell of the ``aoa-run`` command line ``argv`` (overrides, no ``-m``) as
    aoa-run runs it, in this process: composed and resolved by aoa-run's precheck
    (:func:`pipeline.precheck.precheck_cells`), then run by :func:`pipeline.runner.run_cell`
    in the cell's directory with the cell's overrides recorded, as aoa-run's Hydra task
    does; on ``session``'s pool (a :class:`pipeline.runner.Session`, so that several cells
    share one) or a pool of its own. Saves a process start, a Hydra start and, with a
    shared session, a pool start per cell; for tests whose subject is the cells, not the
    console script. Returns the :class:`pipeline.runner.CellResult`."""
    from pipeline.precheck import precheck_cells
    from pipeline.runner import run_cell

    cell, = precheck_cells([str(a) for a in argv], whole_sweeps=True)
    return run_cell(cell.config, cell.directory, session=session,
                    overrides=list(cell.overrides))


def record(cell: Path) -> dict:
    return json.loads((Path(cell) / "cell.json").read_text())


def read_record(cell: Path) -> dict | None:
    """cell.json, or None while it does not exist yet (it is written atomically)."""
    try:
        return record(cell)
    except FileNotFoundError:
        return None


def ok_runs(cell: Path) -> list[int]:
    rec = read_record(cell)
    if rec is None:
        return []
    return sorted(int(r) for r, st in rec["runs_status"].items() if st["status"] == "ok")


def wait_until(proc: subprocess.Popen, predicate, what: str, timeout: float = 120) -> None:
    """Poll ``predicate()`` until true; the process must stay alive meanwhile."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"aoa-run ended (status {proc.returncode}) before {what}:"
                                 f"\n{out}\n{err}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def identity(path: Path) -> tuple[int, int, int]:
    st = Path(path).stat()
    return st.st_ino, st.st_mtime_ns, st.st_size


def identities(cell: Path) -> dict[str, tuple[int, int, int]]:
    return {p.name: identity(p) for p in sorted(Path(cell).glob("run_*.mcap"))}


def same_runs(a: Path, b: Path, runs=RUNS) -> list[int]:
    """Run indices (of ``range(runs)``, or the list ``runs``) whose step messages differ
    between cells a and b (timing aside)."""
    indices = range(runs) if isinstance(runs, int) else runs
    return [r for r in indices
            if not step_messages_equal(Path(a) / run_file_name(r), Path(b) / run_file_name(r))]


def metrics(cell: Path) -> dict:
    return json.loads((Path(cell) / "metrics.json").read_text(),
                      parse_constant=_no_constant)


def _no_constant(name):
    raise AssertionError(f"metrics.json holds {name}")


def metrics_core(m: dict) -> dict:
    """metrics.json without its wall-clock timing fields."""
    return {k: v for k, v in m.items() if k not in TIMING_METRICS}


def run_main(main, argv) -> tuple[int, str, str]:
    """Call a console script's ``main(argv)`` in-process; (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def analyze(path, *extra) -> tuple[int, str, str]:
    from analysis.cli import main

    return run_main(main, [path, "--no-figures", "--bootstrap", "200", *extra])


def copy_cell(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    for name in ("metrics.json", "series.csv"):
        (dst / name).unlink(missing_ok=True)
    return dst


def resolved_config(out, runs=RUNS, duration=20.0, window_s=10.0, planner=None, estimator=None,
                    scenario=None, **runner):
    """A resolved config of a tiny cell (what ``aoa-run`` would resolve), for run_cell."""
    from pipeline.schema import resolve

    runner = {"workers": 2, "batch_size": 2, "progress": "none", **runner}
    return resolve({"scenario": {"duration": duration, "window_s": window_s, **(scenario or {})},
                    "planner": planner or {"name": "lsla", "l": 1, "m": 3},
                    "estimator": estimator or {}, "runs": runs, "seed": 0, "out": str(out),
                    "runner": runner})
