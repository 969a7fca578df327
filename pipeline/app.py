"""``aoa-run``: the Hydra entry point of the experiment pipeline.

    aoa-run -m experiment=fig6 runs=100
    aoa-run scenario=s4 planner=rig planner.r_near=10
    aoa-run -m experiment=table2_3 planner.l=1,2,3,4 planner.m=3,4,5,6,7
    aoa-run runner=dask runner.address=tcp://127.0.0.1:8786 ...
    aoa-run --dry-run -m experiment=table2_3     # what the sweep would do; writes nothing
    aoa-run --recompute -m experiment=table2_3   # cells of other code: from scratch

:func:`main` first validates every cell of the run or sweep
(:func:`pipeline.precheck.precheck_cells`), so a bad value fails before anything runs or any
file is written: one line ``aoa-run: error: <key>: <rule>`` on stderr, exit status 2 (set
``HYDRA_FULL_ERROR=1`` for the traceback). Every cell directory is checked the same way
(:func:`pipeline.cell.check_cell`): one that holds another config's runs, or runs of other
code (:mod:`pipeline.provenance`), is refused, exit 2, nothing written or removed.

``aoa-run [ARGS] --help`` (or ``-h``) prints aoa-run's flags, the config groups and every
key of the options ARGS chooses, with its value, type, unit, rule and meaning
(:func:`pipeline.reference.help_text`; docs/CONFIG.md has every option's). Without ``-m``,
an experiment that declares a sweep is refused (exit 2) rather than run as one cell.

aoa-run's own flags (anywhere on the command line, never passed to Hydra):
``--dry-run`` prints one line per cell (directory, config hash, runs kept / to compute)
and a total, writes nothing and exits 0; ``--recompute`` lets a cell whose runs come from
other code be computed again from scratch: its ``run_*.mcap``, ``*.part`` and
``cell.json`` are deleted before the sweep starts (cells of this code resume as usual).

It then hands the command line to the ``hydra.main`` task, which runs one
cell per resolved config with :func:`pipeline.runner.run_cell` in the cell's Hydra output
directory. The executor and the progress display live in one :class:`pipeline.runner.Session`
shared by the cells of the invocation.

Exit status: 0 all runs ok; 2 invalid config, or an output directory that holds another
config's runs; 3 some runs failed (listed in each cell's ``cell.json``); 130 interrupted
(Ctrl-C; the same command resumes); 1 anything else (Hydra's own errors, no Dask scheduler).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path

from omegaconf import DictConfig

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_FAILED_RUNS, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 3, 130, 143

#: Hydra flags that print something and run no job: no precheck for them.
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--info", "-i", "--cfg", "-c", "--version",
               "--shell-completion", "-sc", "--resolve", "-p", "--package"}

#: aoa-run's own flags, taken off the command line before Hydra sees it.
DRY_RUN_FLAG, RECOMPUTE_FLAG = "--dry-run", "--recompute"
#: ``aoa-run --help`` (pipeline/reference.py) instead of Hydra's.
HELP_FLAGS = ("-h", "--help")

#: The flags ``aoa-run --help`` lists: aoa-run's own, then the Hydra flags it relies on.
OWN_FLAGS = (
    ("-m, --multirun", "run every cell of a sweep: KEY=a,b,... or an experiment that declares "
                       "one (without -m such a command is refused)"),
    (DRY_RUN_FLAG, "print each cell's directory, config hash and runs kept / to compute, "
                   "and a total; write nothing"),
    (RECOMPUTE_FLAG, "compute a cell whose runs come from other code again from scratch "
                     "(its files are deleted first); other cells resume"),
    ("-h, --help", "this text, for the options the command line chooses"),
    ("--cfg job", "print the composed config and exit (Hydra)"),
    ("--hydra-help", "Hydra's own flags (-cd/--config-dir, launchers, sweepers, ...)"),
)
#: ``aoa-run``'s exit status (``--help`` lists them).
EXIT_STATUS = {
    EXIT_OK: "every run ok (or a dry run)",
    EXIT_ERROR: "anything else (Hydra's own errors, no Dask scheduler at runner.address)",
    EXIT_USAGE: "invalid config or command line, or an output directory that holds another "
                "config's runs or runs of other code; nothing written",
    EXIT_FAILED_RUNS: "some runs failed (listed in each cell's cell.json); the same command "
                      "recomputes only those",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C); the same command resumes",
    EXIT_TERMINATED: "terminated (SIGTERM: kill, a batch scheduler's cancel or time limit); "
                     "aoa-run stops its workers first, and the same command resumes",
}

#: The session of the current ``aoa-run`` process; None when the task runs elsewhere
#: (e.g. a Slurm job started by the submitit launcher).
_SESSION = None


def _error(message: str) -> None:
    print(f"aoa-run: error: {message}", file=sys.stderr, flush=True)


def task(cfg: DictConfig):
    """The Hydra task: run (or resume) one cell in the job's output directory."""
    from hydra.core.hydra_config import HydraConfig

    from pipeline.cell import CellConflict
    from pipeline.execution import RunnerError
    from pipeline.runner import Session, run_cell
    from pipeline.schema import ConfigError, resolve
    from pipeline.tune import is_optuna, trial_value

    hc = HydraConfig.get()
    cell_dir = hc.runtime.output_dir
    label = hc.job.override_dirname or ""
    try:
        config = resolve(cfg)
        session = _SESSION if _SESSION is not None else Session()
        try:
            result = run_cell(config, cell_dir, session=session, label=label,
                              overrides=list(hc.overrides.task))
        finally:
            if session is not _SESSION:
                session.close()
    except (ConfigError, CellConflict, ValueError, RunnerError) as exc:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _error(str(exc))
        # SystemExit passes through Hydra's job wrapper and stops a sweep here.
        raise SystemExit(EXIT_ERROR if isinstance(exc, RunnerError) else EXIT_USAGE) from None
    if _SESSION is None and result.failed:
        # No aoa-run process to turn this into exit status 3 (submitit/Slurm): fail the job.
        raise RuntimeError(f"{cell_dir}: {result.failed} of {result.runs} runs failed "
                           "(see cell.json)")
    if is_optuna(hc):
        return trial_value(cell_dir)  # the study's value of the trial (pipeline/tune.py)
    return {"cell_dir": str(result.cell_dir), "ok": result.ok, "failed": result.failed}


def main(argv: list[str] | None = None) -> int:
    """Console script ``aoa-run``: precheck, then the Hydra app; returns the exit status."""
    global _SESSION

    import hydra

    from pipeline.cell import CellConflict, discard_cell
    from pipeline.execution import FAULT_ENV, check_runner, parse_faults
    from pipeline.precheck import precheck_cells
    from pipeline.runner import Session
    from pipeline.schema import ConfigError, conf_dir, register_configs

    argv = list(sys.argv[1:] if argv is None else argv)
    dry_run, recompute = DRY_RUN_FLAG in argv, RECOMPUTE_FLAG in argv
    argv = [a for a in argv if a not in (DRY_RUN_FLAG, RECOMPUTE_FLAG)]
    if any(a in HELP_FLAGS for a in argv):
        return _help([a for a in argv if a not in HELP_FLAGS])
    cells = None
    if not any(a.split("=", 1)[0] in _INFO_FLAGS for a in argv):
        try:
            checked = precheck_cells(argv, whole_sweeps=True)
            cells = [c.config for c in checked]
            for cell in cells:
                check_runner(cell["runner"])
            parse_faults(os.environ.get(FAULT_ENV))
            if dry_run:
                return _dry_run(checked, recompute)
            stale = _check_directories(checked, recompute)
            if checked and checked[0].study is not None:
                cells = None  # the study chooses the cells: no sweep total
        except (ValueError, CellConflict) as exc:  # ConfigError is a ValueError
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            _error(str(exc))
            return EXIT_USAGE
        for directory in stale:
            removed = discard_cell(Path(directory))
            print(f"aoa-run: --recompute: {directory}: removed {len(removed)} files of "
                  "other code; computing it from scratch", flush=True)
        if not any(a.startswith("hydra.output_subdir=") for a in argv):
            # Hydra would write <cell>/.hydra/*.yaml before the task can refuse a directory
            # that holds another config's runs; cell.json records the config and overrides.
            argv.append("hydra.output_subdir=null")
    register_configs()

    hydra_main = hydra.main(config_path=str(conf_dir()), config_name="config",
                            version_base="1.3")(task)
    _SESSION = Session(sweep_runs=sum(int(c["runs"]) for c in cells) if cells else None,
                       sweep_cells=len(cells) if cells else None)
    saved_argv = sys.argv
    sys.argv = [saved_argv[0] if saved_argv else "aoa-run"] + argv  # hydra.main parses sys.argv
    session = _SESSION
    interrupted = []

    def on_signal(signum, frame):
        # Remember the Ctrl-C (or SIGTERM) even if the KeyboardInterrupt lands where a
        # library swallows it (on Ctrl-C the workers exit on the same signal, and their
        # broken pool can be seen first).
        interrupted.append(signum)
        raise KeyboardInterrupt

    previous_handlers = _install_handlers(on_signal)
    try:
        hydra_main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_ERROR)
        if code != 0 and not interrupted:
            return code
    except KeyboardInterrupt:
        interrupted.append(signal.SIGINT)
    finally:
        _install_handlers(previous_handlers)
        sys.argv = saved_argv
        _SESSION = None
        if interrupted:
            _stop_workers()
            session.close(wait=False)
        session.close()
    if signal.SIGTERM in interrupted:
        _error("terminated; run the same command again to resume")
        return EXIT_TERMINATED
    if interrupted:
        _error("interrupted; run the same command again to resume")
        return EXIT_INTERRUPTED
    return EXIT_FAILED_RUNS if session.failed else EXIT_OK


def _help(argv: list[str]) -> int:
    """``aoa-run [ARGS] --help``: :func:`pipeline.reference.help_text` on stdout."""
    from pipeline.reference import help_text
    from pipeline.schema import ConfigError

    try:
        text = help_text(argv)
    except (ConfigError, ValueError) as exc:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _error(str(exc))
        return EXIT_USAGE
    sys.stdout.write(text)
    sys.stdout.flush()
    return EXIT_OK


def _check_directories(checked, recompute: bool) -> list[str]:
    """Check every cell directory (:func:`pipeline.cell.check_cell`, reads only) before
    anything runs; return the directories ``--recompute`` is to discard (runs of other
    code). Raises :class:`pipeline.cell.CellConflict` for the first refused cell."""
    from pipeline.build import config_hash
    from pipeline.cell import CodeChanged, check_cell
    from pipeline.provenance import code_hash

    stale = []
    for cell in checked:
        if cell.directory is None:  # named by the job only: its task checks it
            continue
        try:
            check_cell(Path(cell.directory), config_hash(cell.config), code_hash())
        except CodeChanged:
            if not recompute:
                raise
            stale.append(cell.directory)
    return stale


def _dry_run(checked, recompute: bool) -> int:
    """``aoa-run --dry-run``: per cell its directory, config hash and runs kept / to
    compute (as :func:`pipeline.cell.plan_cell` decides on resume), then a total; reads
    only. Raises :class:`pipeline.cell.CellConflict` for a cell the run would refuse."""
    from pipeline.build import config_hash
    from pipeline.cell import CodeChanged, plan_cell
    from pipeline.provenance import code_hash

    total_kept = total_todo = 0
    for cell in checked:
        chash, runs, note = config_hash(cell.config), int(cell.config["runs"]), ""
        if cell.directory is None:
            print(f"(directory named by the job): config {chash[:12]}, {runs} to compute at most")
            total_todo += runs
            continue
        try:
            plan = plan_cell(Path(cell.directory), chash, runs, seed=int(cell.config["seed"]),
                             code_hash=code_hash(), dry_run=True)
            kept = sum(1 for r in plan.keep if r < runs)
        except CodeChanged:
            if not recompute:
                raise
            kept, note = 0, " (runs of other code: recomputed from scratch)"
        total_kept += kept
        total_todo += runs - kept
        print(f"{cell.directory}: config {chash[:12]}, {kept} kept, {runs - kept} to compute"
              f"{note}")
    print(f"aoa-run: dry run: {len(checked)} cells, {total_kept} runs kept, {total_todo} to "
          "compute; nothing written", flush=True)
    return EXIT_OK


#: the signals that stop a sweep: Ctrl-C, and SIGTERM (``kill``, a batch scheduler's cancel
#: or time limit)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _install_handlers(handler):
    """Install ``handler`` for every signal of :data:`STOP_SIGNALS` (main thread only; a
    dict from signal to handler installs each its own); returns the previous handlers."""
    if handler is None or threading.current_thread() is not threading.main_thread():
        return None
    own = handler if isinstance(handler, dict) else dict.fromkeys(STOP_SIGNALS, handler)
    return {sig: signal.signal(sig, h) for sig, h in own.items() if h is not None}


def _stop_workers() -> None:
    """Terminate this process's worker processes after an interruption. Ctrl-C in a terminal
    reaches them too (and they exit quietly); a signal to aoa-run alone (``kill PID``,
    SIGTERM from a scheduler) does not, and a worker would finish its batch, or hang in it,
    after aoa-run stopped — and hold up aoa-run's own exit, which waits for its pool."""
    import multiprocessing

    for child in multiprocessing.active_children():
        child.terminate()
    for child in multiprocessing.active_children():
        child.join(timeout=10)


if __name__ == "__main__":
    sys.exit(main())
