"""Numba's cache files are checked against their own module's source only, so a cached
function that calls a compiled function of another module keeps running the old callee
after the callee's module changes; aoa_ipp._numba discards the caches of all the project's
compiled modules when any of their sources changes (invalidate_stale_caches)."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from aoa_ipp import _numba

pytestmark = pytest.mark.skipif(not _numba.HAVE_NUMBA, reason="numba not installed")


def _write(path: Path, text: str):
    path.write_text(textwrap.dedent(text), encoding="utf-8")


def test_invalidation_removes_cache_files_only_on_change(tmp_path):
    a, b = tmp_path / "mod_a.py", tmp_path / "mod_b.py"
    _write(a, "x = 1\n")
    _write(b, "y = 2\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    files = ["mod_a.f-3.py311.nbi", "mod_a.f-3.py311.nbc", "mod_b.g-1.py311.nbi", "mod_a.cpython-311.pyc",
             "other.h-2.py311.nbi"]
    marker = tmp_path / "marker"

    def fill():
        for name in files:
            (cache / name).write_bytes(b"x")

    fill()
    assert _numba.invalidate_stale_caches([a, b], marker)          # no marker yet
    assert sorted(p.name for p in cache.iterdir()) == ["mod_a.cpython-311.pyc", "other.h-2.py311.nbi"]
    fill()
    assert not _numba.invalidate_stale_caches([a, b], marker)      # the same sources
    assert len(list(cache.iterdir())) == len(files)
    _write(b, "y = 3\n")
    assert _numba.invalidate_stale_caches([a, b], marker)          # one changed: both go
    assert not (cache / "mod_a.f-3.py311.nbi").exists() and not (cache / "mod_b.g-1.py311.nbi").exists()
    assert not _numba.invalidate_stale_caches([a, b], marker)


def test_a_caller_does_not_run_a_changed_callee_from_its_cache(tmp_path):
    """Real numba caches in a fresh process each time: after the callee's module changes, the
    caller's cache alone would still return the old value; with the invalidation, the new."""
    callee, caller = tmp_path / "callee.py", tmp_path / "caller.py"
    _write(callee, """\
        from aoa_ipp._numba import njit

        @njit
        def f():
            return 1
        """)
    _write(caller, """\
        from aoa_ipp._numba import njit
        from callee import f

        @njit
        def g():
            return f()
        """)
    script = textwrap.dedent("""\
        import sys
        from pathlib import Path
        from aoa_ipp._numba import invalidate_stale_caches
        here = Path(sys.argv[1])
        if sys.argv[2] == "invalidate":
            invalidate_stale_caches([here / "callee.py", here / "caller.py"], here / "marker")
        sys.path.insert(0, str(here))
        from caller import g
        print(g())
        """)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}

    def run(mode):
        out = subprocess.run([sys.executable, "-c", script, str(tmp_path), mode], env=env,
                             capture_output=True, text=True, check=True)
        return out.stdout.strip()

    assert run("invalidate") == "1"
    assert list((tmp_path / "__pycache__").glob("caller.g-*.nbi"))  # cached
    _write(callee, callee.read_text().replace("return 1", "return 22"))
    assert run("keep") == "1", "numba itself now invalidates callers: the workaround may go"
    assert run("invalidate") == "22"
    assert run("keep") == "22"


def test_the_project_marker_matches_its_sources():
    """Importing aoa_ipp recorded the digest of the project's compiled modules (so a change
    to any of them has discarded every cache), and the modules are the expected ones."""
    names = {p.name for p in _numba.compiled_sources()}
    assert {"lsla_kernel.py", "tree.py", "cem.py", "rig.py", "kernels.py", "pf_kernel.py"} <= names
    assert not _numba.invalidate_stale_caches(_numba.compiled_sources(), _numba.MARKER)


ENGINE_SIGNATURES = """
import tempfile
from pathlib import Path

from pipeline.execution import run_batch
from pipeline.precheck import precheck_cells
from aoa_ipp import ukf_kernel
from aoa_ipp.planners import cem, lsla_kernel, tree

configs = [["planner.l=2", "planner.m=3"], ["planner=tree"], ["planner=tree", "planner.objective=predicted"],
           ["planner=cem"], ["planner=cem", "planner.objective=posterior"], ["scenario=s4", "planner=rig"]]
with tempfile.TemporaryDirectory() as tmp:
    for i, overrides in enumerate(configs):
        (cell,) = precheck_cells(["scenario.duration=20", "scenario.window_s=10", "runs=4", *overrides])
        for runs in ([0], [1, 2]):  # one vehicle (arrays broadcast from one row), then two
            out = Path(tmp) / f"{i}-{len(runs)}"
            out.mkdir()
            assert all(s["status"] == "ok" for _, s in run_batch(cell.config, str(out), runs))
for f in (lsla_kernel._expand_soa, lsla_kernel.expand_level, lsla_kernel.expand_nodes,
          tree._search_levels, cem._score_sequences, cem._rounds, ukf_kernel._predict_points,
          ukf_kernel._predict_rest, ukf_kernel._update_points, ukf_kernel._update_rest):
    print(f.__name__, len(f.signatures))
"""


@pytest.mark.slow
def test_every_caller_runs_one_compiled_engine(tmp_path):
    """LSLA, the tree search (its compiled loop and its Python loop), CEM (both), RIG and the
    UKF, each for one vehicle and for two, in a process with an empty cache of its own
    (``NUMBA_CACHE_DIR``; a cached caller does not compile its callees, so only compiling
    shows their versions): every compiled function of the engine and of the UKF step is
    compiled exactly once (aoa_ipp/_numba.py: a read-only array or a literal constant would
    make numba compile the engine again, tens of seconds on a fresh machine). Slow: it
    compiles all of them, about 1.5 min."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    done = subprocess.run([sys.executable, "-c", ENGINE_SIGNATURES], cwd=root, capture_output=True,
                          text=True, timeout=1800, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    counts = dict(line.split() for line in done.stdout.split("\n") if line)
    assert len(counts) == 10
    assert counts == {name: "1" for name in counts}, counts
