"""Failed workers: a worker process that dies (``exit@i``) or a run that raises (``raise@i``).

Through the real runner on a real spawn pool (the fault hook ``AOA_IPP_INJECT_FAULT`` is
read by the spawned workers), in-process with :func:`pipeline.runner.run_cell` and once
through the ``aoa-run`` console script for its exit status. Oracles: which runs must fail
follows from the hook's documented semantics (a raising run fails alone, its batch-mates
are re-simulated; a dead worker loses its whole batch, and a batch that was merely in
flight with it is re-run alone and completes); the other runs complete and equal the
uninterrupted reference run for run (step messages); the analysis reports the failed runs
and the number of runs it used; a re-run without the fault computes exactly the failed
runs and leaves every other file untouched (inode, mtime).
"""
from __future__ import annotations

import pytest

from pipeline.log_format import run_file_name
from pipeline.execution import FAULT_ENV
from pipeline.runner import Session, run_cell

from ._util import (RUNS, TINY, aoa_run, analyze, clean_env, identities, metrics, record,
                    resolved_config, same_runs)

FAULT_CLASS = "failed workers"

# (fault spec, batch size, runs that must fail, how each failure reads)
CASES = [
    ("exit@0", 2, {0: "died", 1: "died"}),
    ("exit@5", 1, {5: "died"}),
    ("raise@2,raise@3", 2, {2: "raised", 3: "raised"}),
    ("raise@0,exit@3", 1, {0: "raised", 3: "died"}),
    ("exit@1,exit@4", 1, {1: "died", 4: "died"}),
    ("raise@0,raise@1,raise@2,raise@3,raise@4,raise@5", 3, {r: "raised" for r in range(RUNS)}),
]


def expected_error(kind, run, batch_size):
    if kind == "raised":
        return f"RuntimeError: injected fault in run {run} ({FAULT_ENV})"
    first = run // batch_size * batch_size
    batch = list(range(first, min(first + batch_size, RUNS)))
    what = f"run {batch[0]}" if len(batch) == 1 else f"runs {batch[0]}-{batch[-1]}"
    return f"worker process died while simulating {what} (BrokenProcessPool)"


@pytest.mark.parametrize("fault, batch_size, failing", CASES, ids=[c[0] for c in CASES])
def test_failed_runs_are_recorded_and_only_they_are_redone(
        tmp_path, monkeypatch, reference_sweep, shared_session, cases, fault, batch_size, failing):
    _, ref_cells, _ = reference_sweep
    cell = tmp_path / "cell"
    cfg = resolved_config(tmp_path, batch_size=batch_size, workers=2)  # = the reference's m=3 cell
    with cases(f"{fault} with batch size {batch_size}"):
        monkeypatch.setenv(FAULT_ENV, fault)
        with Session() as s:  # a fresh pool: its workers inherit the fault
            result = run_cell(cfg, cell, session=s)
        monkeypatch.delenv(FAULT_ENV)
        assert sorted(result.errors) == sorted(failing)
        assert (result.ok, result.failed) == (RUNS - len(failing), len(failing))
        rec = record(cell)
        for r in range(RUNS):
            st = rec["runs_status"][str(r)]
            if r in failing:
                assert st["status"] == "failed" and st["file"] is None
                assert st["error"].startswith(expected_error(failing[r], r, batch_size)), st
                assert not (cell / run_file_name(r)).exists()
            else:
                assert st["status"] == "ok"
        ok = [r for r in range(RUNS) if r not in failing]
        assert same_runs(cell, ref_cells[3], ok) == []
        assert rec["finished"] is not None  # nothing pending: the cell completed the rest

        if ok:  # the analysis says how many runs its numbers rest on
            code, stdout, err = analyze(cell)
            assert code == 0, err
            m = metrics(cell)
            assert m["runs"] == RUNS and m["runs_used"] == len(ok)
            assert m["runs_failed"] == len(failing)
            assert sorted(f["file"] for f in m["failed_runs"]) == [run_file_name(r) for r in failing]
            assert f"runs_used                      {len(ok)}" in stdout
            assert f"{len(ok)}/{RUNS} runs" in err

        before = identities(cell)
        again = run_cell(cfg, cell, session=shared_session)  # no fault now
        assert (again.ok, again.failed, again.kept, again.computed) == (RUNS, 0, len(ok), len(failing))
        after = identities(cell)
        assert {k: after[k] for k in before} == before
        assert same_runs(cell, ref_cells[3]) == []
        assert [(s["kept"], s["computed"], s["failed"]) for s in record(cell)["sessions"]] == [
            (0, RUNS, len(failing)), (len(ok), len(failing), 0)]


def test_aoa_run_exit_status_3_then_0(tmp_path, reference_sweep, cases):
    _, ref_cells, _ = reference_sweep
    out = tmp_path / "cell"
    args = [*TINY, "planner.m=3", f"runs={RUNS}", "runner.workers=2", "runner.batch_size=1",
            "runner.progress=none", f"out={out}"]
    with cases("aoa-run with raise@1,exit@4: exit 3, then a clean re-run: exit 0"):
        res = aoa_run(*args, cwd=tmp_path, env=clean_env(**{FAULT_ENV: "raise@1,exit@4"}))
        assert res.returncode == 3, res.stderr
        assert "Traceback" not in res.stderr
        assert f"{RUNS - 2}/{RUNS} runs ok, 2 failed" in res.stdout
        assert "run 1 failed: RuntimeError: injected fault in run 1" in res.stderr
        assert "run 4 failed: worker process died while simulating run 4 (BrokenProcessPool)" in res.stderr
        before = identities(out)
        res = aoa_run(*args, cwd=tmp_path)
        assert res.returncode == 0, res.stderr
        assert f"{RUNS}/{RUNS} runs ok, 0 failed ({RUNS - 2} kept, 2 computed)" in res.stdout
        after = identities(out)
        assert {k: after[k] for k in before} == before
        assert same_runs(out, ref_cells[3]) == []
