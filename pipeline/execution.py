"""Execution of a cell's runs: batches -> an Executor -> worker processes -> one MCAP file per run.

*Batch* (:func:`batches`): the runs to compute are grouped into batches of
``runner.batch_size`` consecutive run indices, aligned to multiples of the batch size (so a
resumed batch is a subset of the batch it belonged to).

*Execute* (:func:`execute`): each batch is one call of :func:`run_batch` on a
:class:`concurrent.futures.Executor` — a local ``ProcessPoolExecutor`` (``runner=local``)
or ``distributed.Client(address).get_executor()`` (``runner=dask``), held by an
:class:`ExecutorHandle`. The worker calls :func:`aoa_ipp.simulate.simulate` once for the
batch and writes each run to its own file (``.part`` + rename, see :mod:`pipeline.log_writer`).
Results depend only on (config, seed, run index): every run has its own seed streams, so
neither the executor nor the worker count changes a number.

Failures: a run whose filter fails (``Trajectory.error``) or whose simulation raises is
marked ``failed`` with its message, the others finish. A worker process that dies
(``BrokenProcessPool``) takes the pool down; the pool is recreated, the batches that were
in flight are re-run one at a time, and a batch that kills its worker again on its own is
marked failed.

Testing hook: the environment variable ``AOA_IPP_INJECT_FAULT`` (read by the worker) is a
comma-separated list of ``raise@<run>`` (the simulation of that run raises
``RuntimeError``), ``exit@<run>`` (the worker process that simulates that run calls
``os._exit(1)`` before simulating its batch), ``hang@<run>`` (that worker sleeps until
it is killed — lets a test kill ``aoa-run`` at a known point) and ``hangafter@<run>`` (the
worker sleeps once it has written that run's file: the batch's earlier files are final but
not yet recorded in ``cell.json``). Example:
``AOA_IPP_INJECT_FAULT=raise@3,exit@5``. Never set it outside tests.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import re
import time
import traceback
from collections import deque
from pathlib import Path
from typing import Any

from pipeline.cell import run_status
from pipeline.log_format import run_file_name
from pipeline.progress import Progress
from pipeline.schema import MAX_AUTO_BATCH

FAULT_ENV = "AOA_IPP_INJECT_FAULT"

#: Multiprocessing start method of the local pool. "spawn", not "fork": the parent is a
#: Hydra app that may hold threads (tqdm's monitor, a Dask client's event loop, logging
#: handlers), and forking a threaded process can copy a held lock into the child and
#: deadlock it (Python 3.12 warns about exactly this; macOS and Windows do not fork by
#: default). A spawned worker starts from a fresh interpreter, like a Dask worker: no
#: inherited Hydra singletons, open files or RNG state, so a run's result depends on
#: nothing but (config, seed, run index). Its start-up cost (~1 s per worker) is paid once
#: per sweep because the pool is reused across cells.
MP_START_METHOD = "spawn"


class RunnerError(RuntimeError):
    """The executor could not be started (e.g. no Dask scheduler at runner.address)."""


def _one_line(exc: BaseException) -> str:
    """``Type: message (at file:line in func)`` of an exception, on one line."""
    msg = " ".join(str(exc).split()) or "(no message)"
    text = f"{type(exc).__name__}: {msg}"
    tb = traceback.extract_tb(exc.__traceback__) if exc.__traceback__ else None
    if tb:
        last = tb[-1]
        text += f" (at {Path(last.filename).name}:{last.lineno} in {last.name})"
    return text


def parse_faults(spec: str | None) -> dict[int, str]:
    """Parse ``AOA_IPP_INJECT_FAULT`` (e.g. ``"raise@3,exit@5"``) to ``{run: kind}``.

    A testing hook only. ``raise@i``: simulating run i raises RuntimeError; ``exit@i``: the
    worker that simulates run i's batch calls ``os._exit(1)``; ``hang@i``: that worker
    sleeps until killed; ``hangafter@i``: the worker sleeps once run i's file is written.
    Raises ValueError on syntax.
    """
    faults: dict[int, str] = {}
    for item in (spec or "").split(","):
        item = item.strip()
        if not item:
            continue
        m = re.fullmatch(r"(raise|exit|hang|hangafter)@(\d+)", item)
        if not m:
            raise ValueError(f"{FAULT_ENV}: expected items like raise@3, exit@5 or hang@7 "
                             f"(got {item!r})")
        faults[int(m.group(2))] = m.group(1)
    return faults


def batches(runs: list[int], batch_size: int) -> list[list[int]]:
    """Group run indices into batches of consecutive indices aligned to ``batch_size``.

    Run r belongs to block ``r // batch_size``; each non-empty block is one batch, so a
    batch never spans two blocks and a resumed cell re-runs subsets of the same blocks.
    """
    if batch_size < 1:
        raise ValueError(f"runner.batch_size: must be >= 1, got {batch_size}")
    out: dict[int, list[int]] = {}
    for r in sorted(set(int(r) for r in runs)):
        out.setdefault(r // batch_size, []).append(r)
    return [out[b] for b in sorted(out)]


def batch_size_for(runner: dict, runs: int, workers: int) -> int:
    """``runner.batch_size``, or for ``null`` the ``runs`` of a cell split evenly over
    ``workers`` (every worker busy on one batch), at most :data:`MAX_AUTO_BATCH`."""
    if runner.get("batch_size"):
        return int(runner["batch_size"])
    return max(1, min(MAX_AUTO_BATCH, -(-int(runs) // max(1, int(workers)))))


def _runs_text(batch: list[int]) -> str:
    return f"run {batch[0]}" if len(batch) == 1 else f"runs {batch[0]}-{batch[-1]}"


# ------------------------------------------------------------------------------ worker

def _simulate_batch(scenario, planner, estimator, seed: int, runs: list[int],
                    faults: dict[int, str]):
    from aoa_ipp.simulate import simulate

    for r in runs:
        if faults.get(r) == "raise":
            raise RuntimeError(f"injected fault in run {r} ({FAULT_ENV})")
    return simulate(scenario, planner, estimator, seed=seed, runs=runs)


def run_batch(config: dict, cell_dir: str, runs: list[int], code_hash: str | None = None
              ) -> list[tuple[int, dict]]:
    """Worker function: simulate ``runs`` in one batch and write one MCAP file per run.

    Runs in a worker process (local pool or Dask worker; the cell directory must be on a
    file system the worker sees). Returns ``[(run, status), ...]`` with status
    ``{"status": "ok"|"failed", "file", "error"}``. A simulation that raises for the batch
    is retried run by run, so only the runs that raise on their own are marked failed (the
    per-run seed streams make a run's result the same alone or in a batch). ``code_hash``:
    the cell's code version; a worker that imports other code (a Dask worker with another
    install) simulates nothing and marks the batch failed.
    """
    from pipeline.allocator import retain_freed_memory
    from pipeline.build import build_estimator, build_planner, build_scenario
    from pipeline.log_writer import write_run

    retain_freed_memory()
    runs = [int(r) for r in runs]
    faults = parse_faults(os.environ.get(FAULT_ENV))
    if any(faults.get(r) == "exit" for r in runs):
        os._exit(1)  # testing hook: the worker dies without a word, like an OOM kill
    if any(faults.get(r) == "hang" for r in runs):
        while True:  # testing hook: stuck until killed
            time.sleep(3600)

    from pipeline.provenance import code_version, short

    here = code_version()
    if code_hash is not None and here["code_hash"] != code_hash:
        msg = (f"worker runs {short(here)}, the cell {code_hash[:12]}: install the same "
               "aoa_ipp on every worker")
        return [(r, run_status("failed", r, msg)) for r in runs]

    cell = Path(cell_dir)
    seed = int(config["seed"])
    scenario = build_scenario(config)
    planner = build_planner(config)
    estimator = build_estimator(config)

    # (list of runs, Trajectory or None, error) per simulate() call
    parts: list[tuple[list[int], Any, str | None]] = []
    t_sim = time.perf_counter()
    try:
        parts.append((runs, _simulate_batch(scenario, planner, estimator, seed, runs, faults), None))
    except Exception as exc:  # noqa: BLE001 — isolate the culprit, the others must finish
        if len(runs) == 1:
            parts.append((runs, None, _one_line(exc)))
        else:
            for r in runs:
                try:
                    parts.append(([r], _simulate_batch(scenario, planner, estimator, seed, [r], faults),
                                  None))
                except Exception as exc_r:  # noqa: BLE001
                    parts.append(([r], None, _one_line(exc_r)))
    sim_share = (time.perf_counter() - t_sim) / len(runs)

    out: list[tuple[int, dict]] = []
    for part_runs, traj, err in parts:
        for j, r in enumerate(part_runs):
            if traj is None:
                out.append((r, run_status("failed", r, err)))
                continue
            t_write = time.perf_counter()
            err_j = traj.error[j]
            failed_step = -1 if traj.failed_step is None else int(traj.failed_step[j])
            try:
                # A filter fault is a result too: its log (finite up to failed_step) is
                # written with status "failed" so it can be inspected.
                write_run(cell / run_file_name(r), traj.run(j), config=config, seed=seed,
                          run_index=r, model=scenario.model,
                          ukf=planner.lookahead_ukf(estimator.lookahead_ukf),
                          status="ok" if err_j is None else "failed", error=err_j,
                          failed_step=failed_step, code=here)
            except Exception as exc:  # noqa: BLE001
                msg = "writing the log failed: " + _one_line(exc)
                out.append((r, run_status("failed", r, msg)))
                continue
            st = run_status("ok", r) if err_j is None else run_status("failed", r, str(err_j))
            if err_j is not None:
                st["file"] = run_file_name(r)
            # worker seconds spent on this run: its share of the batch simulation, its write
            st["simulate_s"] = sim_share
            st["write_s"] = time.perf_counter() - t_write
            out.append((r, st))
            while faults.get(r) == "hangafter":  # testing hook: stuck after the rename
                time.sleep(3600)
    return out


# ---------------------------------------------------------------------------- executors

def default_workers() -> int:
    """Worker count for ``runner.workers: null``: the CPUs this process may run on.

    ``os.cpu_count()`` on an unrestricted machine; inside a Slurm job or a container with a
    CPU set it is the allocation (``os.sched_getaffinity``), not the whole node.
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _quiet_interrupt(signum, frame):  # pragma: no cover - runs in a worker on Ctrl-C
    os._exit(130)


def _init_local_worker() -> None:
    """Local pool initializer: on Ctrl-C (SIGINT to the process group) a worker exits at
    once and quietly instead of printing a KeyboardInterrupt traceback; aoa-run itself
    records the interrupted runs as pending."""
    import signal

    signal.signal(signal.SIGINT, _quiet_interrupt)


def _limit_worker_threads() -> None:
    # One level of parallelism: the pool's processes, not BLAS threads inside each of them.
    # Set before the workers are spawned (they inherit the environment).
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


class ExecutorHandle:
    """An executor plus what the runner needs to know about it."""

    def __init__(self, runner: dict):
        check_runner(runner)
        self.kind = runner.get("kind", "local")
        self.client = None
        if self.kind == "local":
            self.workers = int(runner.get("workers") or default_workers())
            self.recreatable = True
            self.in_flight = self.workers  # one batch per worker: a dead worker names its suspects
            self.executor = self._new_pool()
        elif self.kind == "dask":
            address = runner["address"]
            from distributed import Client

            try:
                self.client = Client(address, timeout=30, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise RunnerError(f"runner.address: no Dask scheduler reachable at {address} "
                                  f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
            threads = sum(self.client.nthreads().values()) or 1
            self.workers = int(threads)
            self.recreatable = False  # Dask reschedules a dead worker's task itself
            self.in_flight = 2 * self.workers
            # pure=False: a re-submitted batch gets a new key instead of a cached result
            self.executor = self.client.get_executor(pure=False)

    def _new_pool(self):
        _limit_worker_threads()
        return cf.ProcessPoolExecutor(max_workers=self.workers,
                                      mp_context=multiprocessing.get_context(MP_START_METHOD),
                                      initializer=_init_local_worker)

    def recreate(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = self._new_pool()

    def close(self, wait: bool = True) -> None:
        try:
            if self.client is None:
                self.executor.shutdown(wait=wait, cancel_futures=True)
            else:  # ClientExecutor.shutdown has no cancel_futures; closing the client cancels
                self.executor.shutdown(wait=False)
        finally:
            if self.client is not None:
                self.client.close()
                self.client = None


def check_runner(runner: dict) -> None:
    """Raise ValueError (``"runner.<key>: <rule>"``) for runner settings no executor accepts
    (the rules of :class:`pipeline.schema.RunnerParams`)."""
    from aoa_ipp.schema import ParamError
    from pipeline.schema import RunnerParams

    try:
        RunnerParams.from_dict(runner)
    except ParamError as err:
        raise ValueError(str(err.within("runner"))) from None


def executor_key(runner: dict) -> tuple:
    """What identifies the executor a runner setting asks for (a new key: a new executor)."""
    kind = runner.get("kind", "local")
    if kind == "local":
        return (kind, int(runner.get("workers") or default_workers()))
    return (kind, runner.get("address"))


def execute(handle: ExecutorHandle, config: dict, cell: Path, todo: list[list[int]],
            progress: Progress, code_hash: str | None = None):
    """Yield ``{run: status}`` per finished batch, surviving dead workers.

    Normal mode keeps ``handle.in_flight`` batches submitted. When the pool breaks, every
    batch in flight becomes a suspect: after the pool is recreated the suspects run one at
    a time, alone, so a batch that breaks the pool again is the culprit and is marked failed
    while the innocent ones complete.
    """
    queue: deque[list[int]] = deque(todo)
    suspects: deque[list[int]] = deque()
    in_flight: dict[cf.Future, tuple[list[int], bool]] = {}  # future -> (batch, isolated)
    cell_s = str(cell)

    def submit(batch: list[int], isolated: bool) -> bool:
        try:
            fut = handle.executor.submit(run_batch, config, cell_s, batch, code_hash)
        except cf.BrokenExecutor:
            # the pool died since the last wait: this batch never ran; the futures in
            # flight report the break below
            (suspects if isolated else queue).appendleft(batch)
            return False
        in_flight[fut] = (batch, isolated)
        return True

    def lost(batch: list[int], exc: BaseException) -> dict[int, dict]:
        msg = f"worker process died while simulating {_runs_text(batch)} ({type(exc).__name__})"
        progress.advance(0, len(batch))
        return {r: run_status("failed", r, msg) for r in batch}

    def finished(results) -> dict[int, dict]:
        res = {int(r): st for r, st in results}
        n_fail = sum(1 for st in res.values() if st["status"] != "ok")
        progress.advance(len(res) - n_fail, n_fail)
        return res

    while queue or suspects or in_flight:
        if suspects:
            if not in_flight:
                submit(suspects.popleft(), True)
        else:
            while queue and len(in_flight) < handle.in_flight:
                if not submit(queue.popleft(), False):
                    break
        if not in_flight:  # broken before anything could be submitted
            handle.recreate()
            continue
        done, _ = cf.wait(list(in_flight), return_when=cf.FIRST_COMPLETED)
        broken: list[tuple[list[int], bool, BaseException]] = []
        for fut in done:
            batch, isolated = in_flight.pop(fut)
            try:
                results = fut.result()
            except cf.BrokenExecutor as exc:
                broken.append((batch, isolated, exc))
                continue
            except Exception as exc:  # noqa: BLE001 — infrastructure: Dask KilledWorker, pickling
                if type(exc).__name__ == "KilledWorker" and not isolated:
                    # Dask gives up on every task that was on a worker when it died often
                    # enough, the innocent ones queued beside the culprit too: run it again
                    # alone, so that only a batch that kills its workers by itself fails
                    suspects.append(batch)
                    continue
                progress.advance(0, len(batch))
                msg = f"batch of {_runs_text(batch)} lost: {_one_line(exc)}"
                yield {r: run_status("failed", r, msg) for r in batch}
                continue
            yield finished(results)
        if not broken:
            continue
        if handle.recreatable:
            # every other future of the dead pool fails too: collect them all
            for fut in list(in_flight):
                batch, isolated = in_flight.pop(fut)
                try:
                    results = fut.result()
                except Exception as exc:  # noqa: BLE001
                    broken.append((batch, isolated, exc))
                    continue
                yield finished(results)
            handle.recreate()
        if len(broken) == 1 or not handle.recreatable:
            # alone in flight (or Dask, which already retried elsewhere): the culprit
            for batch, _, exc in broken:
                yield lost(batch, exc)
        else:
            for batch, _, _ in broken:
                suspects.append(batch)
