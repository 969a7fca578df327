"""``aoa-run``: the Hydra entry point of the experiment pipeline.

    aoa-run experiment=fig6 runs=100
    aoa-run scenario=s4 planner=rig planner.r_near=10
    aoa-run -m experiment=table2_3 planner.l=1,2,3,4 planner.m=3,4,5,6,7
    aoa-run runner=dask runner.address=tcp://127.0.0.1:8786 ...

:func:`main` first validates every cell of the run or sweep (:func:`pipeline.precheck.precheck`),
so a bad value fails before anything runs or any file is written: one line
``aoa-run: error: <key>: <rule>`` on stderr, exit status 2 (set ``HYDRA_FULL_ERROR=1`` for
the traceback). It then hands the command line to the ``hydra.main`` task, which runs one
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

from omegaconf import DictConfig

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_FAILED_RUNS, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

#: Hydra flags that print something and run no job: no precheck for them.
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--info", "-i", "--cfg", "-c", "--version",
               "--shell-completion", "-sc", "--resolve", "-p", "--package"}

#: The session of the current ``aoa-run`` process; None when the task runs elsewhere
#: (e.g. a Slurm job started by the submitit launcher).
_SESSION = None


def _error(message: str) -> None:
    print(f"aoa-run: error: {message}", file=sys.stderr, flush=True)


def task(cfg: DictConfig):
    """The Hydra task: run (or resume) one cell in the job's output directory."""
    from hydra.core.hydra_config import HydraConfig

    from pipeline.schema import ConfigError, resolve
    from pipeline.runner import CellConflict, RunnerError, Session, run_cell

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
    return {"cell_dir": str(result.cell_dir), "ok": result.ok, "failed": result.failed}


def main(argv: list[str] | None = None) -> int:
    """Console script ``aoa-run``: precheck, then the Hydra app; returns the exit status."""
    global _SESSION

    import hydra

    from pipeline.schema import ConfigError, conf_dir, register_configs
    from pipeline.precheck import precheck
    from pipeline.runner import FAULT_ENV, Session, check_runner, parse_faults

    argv = list(sys.argv[1:] if argv is None else argv)
    cells = None
    if not any(a.split("=", 1)[0] in _INFO_FLAGS for a in argv):
        try:
            cells = precheck(argv)
            for cell in cells:
                check_runner(cell["runner"])
            parse_faults(os.environ.get(FAULT_ENV))
        except ValueError as exc:  # ConfigError is a ValueError
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            _error(str(exc))
            return EXIT_USAGE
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

    def on_sigint(signum, frame):
        # Remember the Ctrl-C even if the KeyboardInterrupt lands where a library swallows
        # it (the workers exit on the same signal, and their broken pool can be seen first).
        interrupted.append(signum)
        raise KeyboardInterrupt

    previous_handler = _install_sigint(on_sigint)
    try:
        hydra_main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_ERROR)
        if code != 0 and not interrupted:
            return code
    except KeyboardInterrupt:
        interrupted.append(signal.SIGINT)
    finally:
        _install_sigint(previous_handler)
        sys.argv = saved_argv
        _SESSION = None
        if interrupted:
            session.close(wait=False)
        session.close()
    if interrupted:
        _error("interrupted; run the same command again to resume")
        return EXIT_INTERRUPTED
    return EXIT_FAILED_RUNS if session.failed else EXIT_OK


def _install_sigint(handler):
    """Install a SIGINT handler (main thread only); returns the previous one."""
    if handler is None or threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGINT, handler)


if __name__ == "__main__":
    sys.exit(main())
