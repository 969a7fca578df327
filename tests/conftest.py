"""Suite-wide set-up: the numba cache is filled once before pytest-xdist's workers start.

With ``-n`` (``make test``), the controller runs :mod:`tests._numba_warmup`'s groups side by
side (one process each) before it starts the workers, so the workers, the ``aoa-run``
subprocesses and their pool workers load the compiled functions from the cache instead of
each compiling them at the same time on a fresh checkout. With a warm cache it costs a few
seconds. A single-process run (no ``-n``) compiles as it goes, as before.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def pytest_sessionstart(session):
    config = session.config
    if hasattr(config, "workerinput"):  # an xdist worker: the controller did it
        return
    if not getattr(config.option, "numprocesses", None) or getattr(config.option, "collectonly", False):
        return
    from pipeline.execution import FAULT_ENV
    from tests._numba_warmup import GROUPS

    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}  # no injected faults
    procs = [subprocess.Popen([sys.executable, "-m", "tests._numba_warmup", group], cwd=ROOT,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
             for group in GROUPS]
    for proc in procs:
        out, _ = proc.communicate()
        if proc.returncode != 0:  # the tests will show what is wrong; say it once here
            sys.stderr.write(f"numba warm-up failed (exit {proc.returncode}):\n{out[-2000:]}\n")
