"""Installing an example plugin into a temporary site directory, as a user's ``pip install``
would, and the environment in which subprocesses see it (tests/test_plugin.py,
tests/test_policy_plugin.py)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def install_plugin(plugin: Path, target: Path) -> dict:
    """``pip install`` ``plugin`` (no index, no dependencies) into ``target``; returns the
    environment with ``target`` first on PYTHONPATH (and without HYDRA_FULL_ERROR)."""
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--no-index", "--target", str(target), str(plugin)],
                   check=True, capture_output=True, text=True, timeout=300)
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env
