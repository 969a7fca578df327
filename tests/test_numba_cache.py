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
