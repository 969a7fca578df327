"""The Monte Carlo runner: run (or resume) a cell, one MCAP file per run, and record it.

A *cell* is one resolved experiment config (one point of a sweep); its directory and its
``cell.json`` record are described in :mod:`pipeline.cell`. How a cell is run
(:func:`run_cell`):

1. *Plan / resume* (:func:`pipeline.cell.plan_cell`): what to keep and what to (re)compute.
2. *Batch* and *execute* (:mod:`pipeline.execution`): the runs to compute, in batches of
   ``runner.batch_size``, on a local process pool or a Dask cluster, failures isolated.
3. *Record*: ``cell.json`` is rewritten atomically after every batch; progress is shown by
   :class:`pipeline.progress.Progress`.

:attr:`CellResult.failed` > 0 makes ``aoa-run`` exit with status 3. Nothing scientific is
computed here.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.cell import (CELL_FILE, new_record, plan_cell, run_status, timestamp,
                           write_json_atomic)
from pipeline.execution import (FAULT_ENV, ExecutorHandle, batch_size_for, batches, check_runner,
                                execute, executor_key, parse_faults)
from pipeline.progress import Progress
from pipeline.provenance import code_hash


@dataclass
class CellResult:
    """Outcome of :func:`run_cell`: counts over run indices ``0..runs-1``."""

    cell_dir: Path
    runs: int
    ok: int
    failed: int
    kept: int
    computed: int
    wall_s: float
    errors: dict[int, str]


class Session:
    """Executor and progress shared by the cells of one ``aoa-run`` invocation.

    The executor is created on first use and reused by the following cells (re-created
    only if a cell asks for another runner); :meth:`close` shuts it down. ``failed``
    counts the failed runs of all cells run so far.
    """

    def __init__(self, *, sweep_runs: int | None = None, sweep_cells: int | None = None,
                 stream=None):
        self.sweep_runs = sweep_runs
        self.sweep_cells = sweep_cells
        self.stream = stream
        self.failed = 0
        self.results: list[CellResult] = []
        self._handle: ExecutorHandle | None = None
        self._key: tuple | None = None
        self._progress: Progress | None = None

    def executor(self, runner: dict) -> ExecutorHandle:
        key = executor_key(runner)
        if self._handle is not None and key != self._key:
            self._handle.close()
            self._handle = None
        if self._handle is None:
            self._handle = ExecutorHandle(runner)
            self._key = key
        return self._handle

    def progress(self, runner: dict) -> Progress:
        if self._progress is None:
            self._progress = Progress(runner.get("progress", "auto"),
                                      runner.get("log_every_s", 10.0),
                                      sweep_runs=self.sweep_runs, sweep_cells=self.sweep_cells,
                                      stream=self.stream)
        return self._progress

    def close(self, wait: bool = True) -> None:
        """Close the progress display and shut the executor down (``wait=False``: do not
        wait for running batches, e.g. after Ctrl-C)."""
        if self._progress is not None:
            self._progress.close()
        if self._handle is not None:
            handle, self._handle = self._handle, None
            handle.close(wait=wait)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run_cell(config: dict, cell_dir: str | os.PathLike, *, session: Session | None = None,
             label: str = "", overrides: list[str] | None = None) -> CellResult:
    """Run (or resume) the cell of the resolved ``config`` in ``cell_dir``.

    ``config`` is the plain dict of :func:`pipeline.schema.resolve` (keys scenario, planner,
    estimator, runner, runs, seed, ...); ``overrides`` (the Hydra task overrides, if any) are
    recorded in cell.json. Raises :class:`pipeline.cell.CellConflict` for a directory of another
    config (:class:`pipeline.cell.CodeChanged`: of other code), ValueError for a bad runner setting or fault spec,
    :class:`pipeline.execution.RunnerError` when the
    executor cannot start — all before any file is written; never raises for a failed run
    (it is recorded). Prints the cell summary line to stdout at the end.
    """
    from pipeline.build import config_hash as _hash

    own_session = session is None
    session = session or Session()
    t0 = time.monotonic()
    cell = Path(cell_dir)
    runner = dict(config.get("runner") or {})
    runs = int(config["runs"])
    check_runner(runner)
    parse_faults(os.environ.get(FAULT_ENV))  # fail early on a malformed testing hook
    chash = _hash(config)
    code = code_hash()

    cell.mkdir(parents=True, exist_ok=True)
    plan = plan_cell(cell, chash, runs, seed=int(config["seed"]), code_hash=code)
    handle = session.executor(runner) if plan.todo else None
    record = new_record(config, chash, runs, plan.previous)
    if overrides is not None:
        record["overrides"] = list(overrides)
    status: dict[int, dict] = dict(plan.keep)
    for r in plan.todo:
        status[r] = run_status("pending", r)
    sess_rec = record["sessions"][-1]
    sess_rec["kept"] = sum(1 for r in plan.keep if r < runs)

    def save(finished: bool = False) -> None:
        record["runs_status"] = {str(r): status[r] for r in sorted(status)}
        record["timing"] = {key: sum(float(st.get(key, 0.0)) for st in status.values())
                            for key in ("simulate_s", "write_s")}
        if finished:
            record["finished"] = sess_rec["finished"] = timestamp()
        write_json_atomic(cell / CELL_FILE, record)

    save()
    progress = session.progress(runner)
    progress.start_cell(label, runs, sess_rec["kept"])
    errors: dict[int, str] = {}
    interrupted = True
    try:
        if plan.todo:
            batch_size = batch_size_for(runner, runs, handle.workers)
            for res in execute(handle, config, cell, batches(plan.todo, batch_size), progress,
                               code_hash=code):
                status.update(res)
                sess_rec["computed"] += len(res)
                save()
        interrupted = False
    finally:
        # on Ctrl-C or a crash the record stays consistent: unfinished runs are "pending"
        sess_rec["failed"] = sum(1 for r in plan.todo if status[r]["status"] == "failed")
        done_all = all(status[r]["status"] != "pending" for r in range(runs))
        save(finished=done_all and not interrupted)
        progress.end_cell()
        if own_session:
            session.close()

    for r in range(runs):
        if status[r]["status"] == "failed":
            errors[r] = status[r]["error"]
    n_ok = sum(1 for r in range(runs) if status[r]["status"] == "ok")
    result = CellResult(cell_dir=cell, runs=runs, ok=n_ok, failed=len(errors),
                        kept=sess_rec["kept"], computed=sess_rec["computed"],
                        wall_s=time.monotonic() - t0, errors=errors)
    session.failed += result.failed
    session.results.append(result)
    progress.write(f"aoa-run: cell {cell}: {result.ok}/{runs} runs ok, {result.failed} failed "
                   f"({result.kept} kept, {result.computed} computed) in {result.wall_s:.1f} s")
    for r, err in list(errors.items())[:10]:
        progress.write(f"aoa-run:   run {r} failed: {err}", file=sys.stderr)
    if len(errors) > 10:
        progress.write(f"aoa-run:   ... and {len(errors) - 10} more failed runs "
                       f"(see {cell / CELL_FILE})", file=sys.stderr)
    return result
