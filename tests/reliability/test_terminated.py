"""``aoa-run`` stopped by SIGTERM sent to its own process only — what ``kill PID``, Slurm's
``scancel`` or a job's time limit do, unlike Ctrl-C, which signals the whole process group:
it exits with status 143 and a one-line message, leaves no worker process behind (not even
one hung in a batch, which nothing else would ever stop), records the runs in flight as
pending, and the same command resumes the cell to the result of an uninterrupted one.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time

from pipeline.execution import FAULT_ENV
from tests.test_pipeline_e2e import (TINY, aoa_run, aoa_run_cmd, clean_env, record, same_runs,
                                     wait_for_ok_runs)

FAULT_CLASS = "killed sweeps"


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigterm_to_aoa_run_alone_stops_its_workers_and_resumes(tmp_path, cases):
    with cases("SIGTERM to aoa-run alone during a run (hang@1)"):
        _sigterm_case(tmp_path)


def _sigterm_case(tmp_path):
    cell = tmp_path / "c"
    args = [*TINY, "planner.m=3", "runs=4", "runner.workers=2", "runner.batch_size=1"]
    proc = subprocess.Popen(aoa_run_cmd() + args + [f"out={cell}"], cwd=tmp_path,
                            env=clean_env(**{FAULT_ENV: "hang@1"}), start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_ok_runs(proc, cell, 3)  # runs 0, 2, 3; run 1 hangs its worker for good
        os.kill(proc.pid, signal.SIGTERM)  # aoa-run alone, not its process group
        _, err = proc.communicate(timeout=60)
        deadline = time.monotonic() + 30
        while _group_alive(proc.pid):  # the workers (same process group) are gone too
            assert time.monotonic() < deadline, "worker processes outlived aoa-run"
            time.sleep(0.05)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.communicate()
    assert proc.returncode == 143, err
    assert "aoa-run: error: terminated; run the same command again to resume" in err
    assert "Traceback" not in err
    rec = record(cell)
    assert rec["finished"] is None
    assert {r: st["status"] for r, st in rec["runs_status"].items()} == {
        "0": "ok", "1": "pending", "2": "ok", "3": "ok"}

    res = aoa_run(*args, f"out={cell}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "4/4 runs ok, 0 failed (3 kept, 1 computed)" in res.stdout
    ref = tmp_path / "uninterrupted"
    res = aoa_run(*args, f"out={ref}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert same_runs(cell, ref, 4)
