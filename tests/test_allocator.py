"""pipeline.allocator: the worker's malloc setting keeps freed blocks for reuse (fewer page
faults, counted by the OS), leaves a user's own setting alone, and changes no number of a
simulation (every logged array of a batch compared bit for bit, tuned against untuned)."""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
needs_glibc = pytest.mark.skipif(not GLIBC, reason="glibc's mallopt only")

#: 20 rounds of a decision's pattern: four 4 MiB arrays alive together, written in full, then
#: freed; the minor page faults
FAULTS = """
import json, resource, sys
import numpy as np
from pipeline.allocator import retain_freed_memory
done = retain_freed_memory() if sys.argv[1] == "tuned" else "untouched"
np.ones(2**19).sum()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    arrays = [np.empty(2**19) for _ in range(4)]
    for a in arrays:
        a[:] = 1.0
    del a, arrays
print(json.dumps({"done": done, "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before}))
"""

#: a short batch of scenario 1 at l = 4, m = 7 (levels of 1-2 MB arrays): a digest of every array of the trajectory
DIGEST = """
import hashlib, json, sys
import numpy as np
from pipeline.allocator import retain_freed_memory
if sys.argv[1] == "tuned":
    retain_freed_memory()
from aoa_ipp.beacons import RandomWaypointBeacons
from aoa_ipp.model import ModelParams
from aoa_ipp.planners import make_planner
from aoa_ipp.simulate import Scenario, simulate
from aoa_ipp.trajectory import RUN_ARRAYS
from aoa_ipp.ukf import UKFParams
scenario = Scenario(ModelParams(), 60.0, [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                    RandomWaypointBeacons(3, 20.0, 0.050))
traj = simulate(scenario, make_planner("lsla", l=4, m=7), UKFParams(), seed=0, runs=list(range(6)))
h = hashlib.sha256()
for name in sorted(set(RUN_ARRAYS) - {"decision_time_s"}):
    h.update(name.encode())
    h.update(np.ascontiguousarray(getattr(traj, name)).tobytes())
print(json.dumps({"digest": h.hexdigest()}))
"""


def _child(code: str, mode: str, **env_extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code, mode], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@needs_glibc
def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    untuned = _child(FAULTS, "untuned")
    tuned = _child(FAULTS, "tuned")
    assert tuned["done"].startswith("mallopt: mmap threshold 32 MiB")
    # untuned: blocks above glibc's (dynamic) mmap threshold, and the freed memory at the
    # top of the heap beyond its trim threshold, go back to the kernel: at least one 4 MiB
    # array (1024 pages) faulted in again each round (about 2000 pages here)
    assert untuned["faults"] >= 20 * 1024
    assert tuned["faults"] < 0.1 * untuned["faults"]


def test_a_users_own_malloc_setting_is_left_alone():
    tuned = _child(FAULTS, "tuned", MALLOC_TRIM_THRESHOLD_="1000000")
    assert tuned["done"] == "left to the user's MALLOC_TRIM_THRESHOLD_"


@needs_glibc
def test_the_setting_changes_no_number_of_a_simulation():
    assert _child(DIGEST, "tuned") == _child(DIGEST, "untuned")

