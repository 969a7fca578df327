"""The Monte Carlo runner: a cell's runs -> batches -> an Executor -> one MCAP file per run.

A *cell* is one resolved experiment config (one point of a sweep). Its directory holds
``run_0000.mcap``, ``run_0001.mcap``, ... and ``cell.json`` (format ``aoa_ipp.cell/1``),
which records the config, its hash, the software versions and the status of every run.

How a cell is run (:func:`run_cell`):

1. *Plan / resume* (:func:`plan_cell`): a directory whose ``cell.json`` carries another
   ``config_hash`` is refused (:class:`CellConflict`); stale ``*.part`` files are removed;
   a run is kept when its final file exists, ``cell.json`` says ``ok`` and the file reads
   back without damage; every other run index below ``runs`` is (re)computed.
2. *Batch*: the runs to compute are grouped into batches of ``runner.batch_size``
   consecutive run indices, aligned to multiples of the batch size (so a resumed batch is a
   subset of the batch it belonged to).
3. *Execute*: each batch is one call of :func:`run_batch` on a
   :class:`concurrent.futures.Executor` — a local ``ProcessPoolExecutor`` (``runner=local``)
   or ``distributed.Client(address).get_executor()`` (``runner=dask``). The worker calls
   :func:`aoa_ipp.simulate.simulate` once for the batch and writes each run to its own file
   (``.part`` + rename, see :mod:`pipeline.logs`). Results depend only on
   (config, seed, run index): every run has its own seed streams, so neither the executor
   nor the worker count changes a number.
4. *Record*: ``cell.json`` is rewritten atomically after every batch.

Failures: a run whose filter fails (``Trajectory.error``) or whose simulation raises is
marked ``failed`` with its message, the others finish. A worker process that dies
(``BrokenProcessPool``) takes the pool down; the pool is recreated, the batches that were
in flight are re-run one at a time, and a batch that kills its worker again on its own is
marked failed. :attr:`CellResult.failed` > 0 makes ``aoa-run`` exit with status 3.

Testing hook: the environment variable ``AOA_IPP_INJECT_FAULT`` (read by the worker) is a
comma-separated list of ``raise@<run>`` (the simulation of that run raises
``RuntimeError``), ``exit@<run>`` (the worker process that simulates that run calls
``os._exit(1)`` before simulating its batch) and ``hang@<run>`` (that worker sleeps until
it is killed — lets a test kill ``aoa-run`` at a known point). Example:
``AOA_IPP_INJECT_FAULT=raise@3,exit@5``. Never set it outside tests.

Nothing scientific is computed here.
"""
from __future__ import annotations

import concurrent.futures as cf
import datetime as _dt
import json
import multiprocessing
import os
import platform
import re
import subprocess
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write

CELL_FORMAT = "aoa_ipp.cell/1"
CELL_FILE = "cell.json"
FAULT_ENV = "AOA_IPP_INJECT_FAULT"
RUN_FILE_RE = re.compile(r"^run_(\d{4,})\.mcap$")
VERSION_PACKAGES = ("numpy", "scipy", "hydra-core", "mcap", "rerun-sdk", "aoa-ipp")

#: Multiprocessing start method of the local pool. "spawn", not "fork": the parent is a
#: Hydra app that may hold threads (tqdm's monitor, a Dask client's event loop, logging
#: handlers), and forking a threaded process can copy a held lock into the child and
#: deadlock it (Python 3.12 warns about exactly this; macOS and Windows do not fork by
#: default). A spawned worker starts from a fresh interpreter, like a Dask worker: no
#: inherited Hydra singletons, open files or RNG state, so a run's result depends on
#: nothing but (config, seed, run index). Its start-up cost (~1 s per worker) is paid once
#: per sweep because the pool is reused across cells.
MP_START_METHOD = "spawn"


class CellConflict(Exception):
    """A cell directory that holds runs of another resolved config (never mixed)."""


class RunnerError(RuntimeError):
    """The executor could not be started (e.g. no Dask scheduler at runner.address)."""


# ----------------------------------------------------------------------------- helpers

def run_file_name(run: int) -> str:
    """``run_0007.mcap`` for run 7."""
    return f"run_{int(run):04d}.mcap"


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def _one_line(exc: BaseException) -> str:
    """``Type: message (at file:line in func)`` of an exception, on one line."""
    msg = " ".join(str(exc).split()) or "(no message)"
    text = f"{type(exc).__name__}: {msg}"
    tb = traceback.extract_tb(exc.__traceback__) if exc.__traceback__ else None
    if tb:
        last = tb[-1]
        text += f" (at {Path(last.filename).name}:{last.lineno} in {last.name})"
    return text


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON atomically (:func:`pipeline.atomic.atomic_write`); NaN is refused."""
    text = json.dumps(obj, indent=1, allow_nan=False) + "\n"  # fails before touching a file
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def versions() -> dict[str, str | None]:
    """Python and package versions recorded in cell.json (None when not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSION_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def git_commit() -> str | None:
    """HEAD commit of the checkout this module runs from, or None (no git, not a checkout —
    e.g. an installed wheel, even one inside some other repository)."""
    here = Path(__file__).resolve()
    try:
        res = subprocess.run(["git", "rev-parse", "--show-toplevel", "HEAD"], cwd=here.parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    lines = res.stdout.split("\n")
    if res.returncode != 0 or len(lines) < 2:
        return None
    top, sha = Path(lines[0].strip()), lines[1].strip()
    if (top / "pipeline" / here.name).resolve() != here:
        return None
    return sha if re.fullmatch(r"[0-9a-f]{40}", sha) else None


def parse_faults(spec: str | None) -> dict[int, str]:
    """Parse ``AOA_IPP_INJECT_FAULT`` (e.g. ``"raise@3,exit@5"``) to ``{run: kind}``.

    A testing hook only. ``raise@i``: simulating run i raises RuntimeError; ``exit@i``: the
    worker that simulates run i's batch calls ``os._exit(1)``; ``hang@i``: that worker
    sleeps until killed. Raises ValueError on syntax.
    """
    faults: dict[int, str] = {}
    for item in (spec or "").split(","):
        item = item.strip()
        if not item:
            continue
        m = re.fullmatch(r"(raise|exit|hang)@(\d+)", item)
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


def _runs_text(batch: list[int]) -> str:
    return f"run {batch[0]}" if len(batch) == 1 else f"runs {batch[0]}-{batch[-1]}"


def _status(status: str, run: int, error: str | None = None) -> dict:
    return {"status": status, "file": run_file_name(run) if status == "ok" else None,
            "error": error}


# ------------------------------------------------------------------------------ worker

def _simulate_batch(scenario, planner, estimator, seed: int, runs: list[int], faults: dict[int, str]):
    from aoa_ipp.simulate import simulate

    for r in runs:
        if faults.get(r) == "raise":
            raise RuntimeError(f"injected fault in run {r} ({FAULT_ENV})")
    return simulate(scenario, planner, estimator, seed=seed, runs=runs)


def run_batch(config: dict, cell_dir: str, runs: list[int]) -> list[tuple[int, dict]]:
    """Worker function: simulate ``runs`` in one batch and write one MCAP file per run.

    Runs in a worker process (local pool or Dask worker; the cell directory must be on a
    file system the worker sees). Returns ``[(run, status), ...]`` with status
    ``{"status": "ok"|"failed", "file", "error"}``. A simulation that raises for the batch
    is retried run by run, so only the runs that raise on their own are marked failed (the
    per-run seed streams make a run's result the same alone or in a batch).
    """
    from pipeline.build import build_estimator, build_planner, build_scenario
    from pipeline.logs import write_run

    runs = [int(r) for r in runs]
    faults = parse_faults(os.environ.get(FAULT_ENV))
    if any(faults.get(r) == "exit" for r in runs):
        os._exit(1)  # testing hook: the worker dies without a word, like an OOM kill
    if any(faults.get(r) == "hang" for r in runs):
        while True:  # testing hook: stuck until killed
            time.sleep(3600)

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
                out.append((r, _status("failed", r, err)))
                continue
            t_write = time.perf_counter()
            err_j = traj.error[j]
            failed_step = -1 if traj.failed_step is None else int(traj.failed_step[j])
            try:
                # A filter fault is a result too: its log (finite up to failed_step) is
                # written with status "failed" so it can be inspected.
                write_run(cell / run_file_name(r), traj.run(j), config=config, seed=seed,
                          run_index=r, model=scenario.model, ukf=estimator.lookahead_ukf,
                          status="ok" if err_j is None else "failed", error=err_j,
                          failed_step=failed_step)
            except Exception as exc:  # noqa: BLE001
                out.append((r, _status("failed", r, "writing the log failed: " + _one_line(exc))))
                continue
            st = _status("ok", r) if err_j is None else _status("failed", r, str(err_j))
            if err_j is not None:
                st["file"] = run_file_name(r)
            # worker seconds spent on this run: its share of the batch simulation, its write
            st["simulate_s"] = sim_share
            st["write_s"] = time.perf_counter() - t_write
            out.append((r, st))
    return out


# ------------------------------------------------------------------------------ resume

@dataclass
class CellPlan:
    """What :func:`plan_cell` found: the runs kept, the runs to compute, the old record."""

    keep: dict[int, dict]
    todo: list[int]
    previous: dict | None
    removed_parts: list[str] = field(default_factory=list)


def read_cell_json(cell_dir: Path) -> dict | None:
    """The cell's cell.json, None if absent; raises CellConflict if unreadable."""
    path = Path(cell_dir) / CELL_FILE
    if not path.exists():
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise CellConflict(f"{path}: unreadable ({exc}); refusing to overwrite it") from None
    if not isinstance(data, dict) or data.get("format") != CELL_FORMAT:
        raise CellConflict(f"{path}: not an {CELL_FORMAT} record; refusing to overwrite it")
    return data


def _run_file_ok(path: Path, run: int, config_hash: str) -> bool:
    """True for an intact, complete ``ok`` log of run ``run`` of the config ``config_hash``."""
    from pipeline.build import config_hash as _hash
    from pipeline.logs import LogError, read_run

    try:
        log = read_run(path)
    except (LogError, OSError):
        return False
    return (log.damage is None and log.status == "ok" and log.run_index == run
            and _hash(log.config) == config_hash)


def plan_cell(cell_dir: Path, config_hash: str, runs: int) -> CellPlan:
    """Decide what to keep and what to compute in ``cell_dir`` (see module docstring).

    Raises :class:`CellConflict` if the directory holds another config's cell.json, or run
    files without a cell.json (their origin is unknown).
    """
    cell_dir = Path(cell_dir)
    previous = read_cell_json(cell_dir)
    run_files = sorted(p.name for p in cell_dir.glob("run_*.mcap") if RUN_FILE_RE.match(p.name))
    if previous is None and run_files:
        raise CellConflict(f"{cell_dir}: holds {len(run_files)} run files but no {CELL_FILE}; "
                           "refusing to mix runs of unknown origin (use another out=)")
    if previous is not None and previous.get("config_hash") != config_hash:
        raise CellConflict(
            f"{cell_dir}: holds runs of a different configuration (config_hash "
            f"{str(previous.get('config_hash'))[:12]} != {config_hash[:12]}); "
            "refusing to mix them (use another out= or remove that directory)")

    removed = []
    for part in cell_dir.glob("*.part"):
        try:
            part.unlink()
            removed.append(part.name)
        except FileNotFoundError:
            pass

    old_status = (previous or {}).get("runs_status", {}) or {}
    keep: dict[int, dict] = {}
    todo: list[int] = []
    for r in range(int(runs)):
        st = old_status.get(str(r)) or {}
        path = cell_dir / run_file_name(r)
        if st.get("status") == "ok" and path.exists() and _run_file_ok(path, r, config_hash):
            keep[r] = _status("ok", r)
        else:
            todo.append(r)
    # runs of a previous, larger `runs` stay recorded as they were (never deleted)
    for key, st in old_status.items():
        if key.isdigit() and int(key) >= int(runs):
            keep[int(key)] = st
    return CellPlan(keep=keep, todo=todo, previous=previous, removed_parts=removed)


# ---------------------------------------------------------------------------- progress

def _hms(seconds: float) -> str:
    s = int(max(seconds, 0) + 0.5)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Runs done / total with an ETA, per cell and across a sweep.

    ``mode``: ``bar`` (tqdm bars on stderr), ``log`` (a plain line on stderr every
    ``log_every_s`` seconds and at the end of each cell), ``none``, or ``auto`` (``bar``
    when stderr is a TTY, else ``log``).
    """

    def __init__(self, mode: str = "auto", log_every_s: float = 10.0, *,
                 sweep_runs: int | None = None, sweep_cells: int | None = None, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        if mode == "auto":
            isatty = getattr(self.stream, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "log"
        if mode not in ("bar", "log", "none"):
            raise ValueError(f"runner.progress: must be auto, bar, log or none, got {mode!r}")
        self.mode = mode
        self.log_every_s = float(log_every_s)
        self.sweep_runs = sweep_runs
        self.sweep_cells = sweep_cells
        self.sweep_done = 0          # runs done (kept or computed or failed) across the sweep
        self.cell_index = 0
        self._computed = 0           # runs computed in this process, for the sweep rate
        self._t0 = time.monotonic()
        self._sweep_bar = None
        self._bar = None

    def start_cell(self, label: str, total: int, done: int) -> None:
        self.cell_index += 1
        self.label, self.total, self.done, self.failed = label, int(total), int(done), 0
        self.cell_t0 = self._last_log = time.monotonic()
        self.cell_computed = 0
        self.sweep_done += done
        if self.mode == "bar":
            from tqdm import tqdm

            multi = self.sweep_runs is not None and (self.sweep_cells or 0) > 1
            if multi and self._sweep_bar is None:
                self._sweep_bar = tqdm(total=self.sweep_runs, initial=0, desc="sweep", unit="run",
                                       file=self.stream, position=0, dynamic_ncols=True)
            if self._sweep_bar is not None:
                self._sweep_bar.update(done)
            desc = self._cell_desc()
            desc = desc if len(desc) <= 60 else desc[:59] + "…"
            self._bar = tqdm(total=self.total, initial=done, desc=desc, unit="run",
                             file=self.stream, position=1 if multi else 0, leave=False,
                             dynamic_ncols=True)

    def _cell_desc(self) -> str:
        n = f"cell {self.cell_index}/{self.sweep_cells}" if self.sweep_cells else "cell"
        return f"{n} {self.label}" if self.label else n

    def advance(self, ok: int, failed: int) -> None:
        n = ok + failed
        self.done += n
        self.failed += failed
        self.cell_computed += n
        self._computed += n
        self.sweep_done += n
        if self.mode == "bar":
            self._bar.update(n)
            if failed:
                self._bar.set_postfix(failed=self.failed)
            if self._sweep_bar is not None:
                self._sweep_bar.update(n)
        elif self.mode == "log" and time.monotonic() - self._last_log >= self.log_every_s:
            self._log_line()

    def _log_line(self) -> None:
        now = time.monotonic()
        self._last_log = now
        el = now - self.cell_t0
        rate = self.cell_computed / el if el > 0 else 0.0
        left = self.total - self.done
        eta = _hms(left / rate) if rate > 0 else "?"
        msg = (f"aoa-run: {self._cell_desc()}: {self.done}/{self.total} runs"
               f" ({self.failed} failed), elapsed {_hms(el)}, ETA {eta}")
        if self.sweep_runs is not None and (self.sweep_cells or 0) > 1:
            sel = now - self._t0
            srate = self._computed / sel if sel > 0 else 0.0
            sleft = self.sweep_runs - self.sweep_done
            seta = _hms(sleft / srate) if srate > 0 else "?"
            msg += f" | sweep {self.sweep_done}/{self.sweep_runs} runs, ETA {seta}"
        print(msg, file=self.stream, flush=True)

    def write(self, message: str, file=None) -> None:
        """Print a line without tearing the bars (tqdm.write clears and redraws them)."""
        file = file if file is not None else sys.stdout
        if self.mode == "bar":
            from tqdm import tqdm

            tqdm.write(message, file=file)
            file.flush()
        else:
            print(message, file=file, flush=True)

    def end_cell(self) -> None:
        if self.mode == "bar" and self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.mode == "log":
            self._log_line()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._sweep_bar is not None:
            self._sweep_bar.close()
            self._sweep_bar = None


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


class _ExecutorHandle:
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


def _executor_key(runner: dict) -> tuple:
    kind = runner.get("kind", "local")
    if kind == "local":
        return (kind, int(runner.get("workers") or default_workers()))
    return (kind, runner.get("address"))


# --------------------------------------------------------------------------- the cell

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
        self._handle: _ExecutorHandle | None = None
        self._key: tuple | None = None
        self._progress: Progress | None = None

    def executor(self, runner: dict) -> _ExecutorHandle:
        key = _executor_key(runner)
        if self._handle is not None and key != self._key:
            self._handle.close()
            self._handle = None
        if self._handle is None:
            self._handle = _ExecutorHandle(runner)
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


def _new_record(config: dict, config_hash: str, runs: int, previous: dict | None) -> dict:
    started = _now()
    return {
        "format": CELL_FORMAT,
        "config": config,
        "config_hash": config_hash,
        "seed": int(config["seed"]),
        "runs": max(int(runs), int((previous or {}).get("runs", 0))),
        "versions": versions(),
        "git_commit": git_commit(),
        "started": (previous or {}).get("started") or started,
        "finished": None,
        "runs_status": {},
        "sessions": list((previous or {}).get("sessions", [])) + [
            {"started": started, "finished": None, "kept": 0, "computed": 0, "failed": 0}],
    }


def run_cell(config: dict, cell_dir: str | os.PathLike, *, session: Session | None = None,
             label: str = "", overrides: list[str] | None = None) -> CellResult:
    """Run (or resume) the cell of the resolved ``config`` in ``cell_dir``.

    ``config`` is the plain dict of :func:`pipeline.schema.resolve` (keys scenario, planner,
    estimator, runner, runs, seed, ...); ``overrides`` (the Hydra task overrides, if any) are
    recorded in cell.json. Raises :class:`CellConflict` for a directory of another config,
    ValueError for a bad runner setting or fault spec, :class:`RunnerError` when the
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

    cell.mkdir(parents=True, exist_ok=True)
    plan = plan_cell(cell, chash, runs)
    handle = session.executor(runner) if plan.todo else None
    record = _new_record(config, chash, runs, plan.previous)
    if overrides is not None:
        record["overrides"] = list(overrides)
    status: dict[int, dict] = dict(plan.keep)
    for r in plan.todo:
        status[r] = _status("pending", r)
    sess_rec = record["sessions"][-1]
    sess_rec["kept"] = sum(1 for r in plan.keep if r < runs)

    def save(finished: bool = False) -> None:
        record["runs_status"] = {str(r): status[r] for r in sorted(status)}
        record["timing"] = {key: sum(float(st.get(key, 0.0)) for st in status.values())
                            for key in ("simulate_s", "write_s")}
        if finished:
            record["finished"] = sess_rec["finished"] = _now()
        write_json_atomic(cell / CELL_FILE, record)

    save()
    progress = session.progress(runner)
    progress.start_cell(label, runs, sess_rec["kept"])
    errors: dict[int, str] = {}
    interrupted = True
    try:
        if plan.todo:
            batch_size = int(runner.get("batch_size") or 10)
            for res in _execute(handle, config, cell, batches(plan.todo, batch_size), progress):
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


def _execute(handle: _ExecutorHandle, config: dict, cell: Path, todo: list[list[int]],
             progress: Progress):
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
            fut = handle.executor.submit(run_batch, config, cell_s, batch)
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
        return {r: _status("failed", r, msg) for r in batch}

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
                progress.advance(0, len(batch))
                msg = f"batch of {_runs_text(batch)} lost: {_one_line(exc)}"
                yield {r: _status("failed", r, msg) for r in batch}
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
