"""Code provenance, ``aoa-run --dry-run`` and ``--recompute``, through the real console script.

Oracles: the code hash recomputed here from its definition with ``os.walk`` and
``hashlib`` (not the module's own file listing); ``git rev-parse`` / ``git status`` run by
the test; the tree of a cell directory (names, inodes, mtimes, bytes) before and after a
command that must write nothing; the runs of an uninterrupted cell.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import aoa_ipp
from analysis.load import load_cell
from pipeline.build import build_estimator, build_scenario, config_hash
from pipeline.cell import write_json_atomic
from pipeline.log_format import run_file_name
from pipeline.log_reader import read_run, step_messages_equal
from pipeline.log_writer import write_run
from pipeline.precheck import precheck_cells
from pipeline.provenance import code_hash, code_version, git_state, hash_sources, short

from .reliability._util import TINY, aoa_run, record, run_main

ARGS = [*TINY, "runner.workers=1", "runner.progress=none"]


def definition_hash(package: Path) -> str:
    """sha256 over sorted (relative path, bytes) of package/**/*.py, as docs/RUNNING.md
    defines it: path, NUL, decimal length, NUL, bytes per file."""
    entries = []
    for root, _, files in os.walk(package):
        for name in files:
            if name.endswith(".py"):
                full = Path(root, name)
                entries.append((full.relative_to(package).as_posix(), full.read_bytes()))
    h = hashlib.sha256()
    for rel, data in sorted(entries):
        h.update(rel.encode() + b"\0" + str(len(data)).encode() + b"\0" + data)
    return h.hexdigest()


def tree(path: Path) -> dict:
    """Every file under ``path``: (inode, mtime, bytes)."""
    return {str(p.relative_to(path)): (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(path.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------- the code hash

def test_code_hash_follows_its_definition(tmp_path):
    package = Path(aoa_ipp.__file__).resolve().parent
    assert code_hash() == hash_sources(package) == definition_hash(package)

    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_bytes(b"")
    (pkg / "sub" / "m.py").write_bytes(b"x = 1\n")
    (pkg / "notes.txt").write_bytes(b"not source")
    first = hash_sources(pkg)
    assert first == definition_hash(pkg)
    expected = hashlib.sha256(b"__init__.py\x000\x00" + b"sub/m.py\x006\x00x = 1\n").hexdigest()
    assert first == expected
    (pkg / "notes.txt").write_bytes(b"other text")  # not a .py file: same version
    moved = shutil.copytree(pkg, tmp_path / "elsewhere" / "pkg")  # another place, new mtimes
    assert hash_sources(pkg) == hash_sources(moved) == first
    (moved / "sub" / "m.py").write_bytes(b"x = 2\n")  # one byte of the science
    assert hash_sources(moved) != first
    (moved / "sub" / "m.py").write_bytes(b"x = 1\n")
    (moved / "sub" / "m.py").rename(moved / "sub" / "n.py")  # a renamed module
    assert hash_sources(moved) != first


def test_git_state_of_this_checkout_and_of_a_copy(tmp_path):
    package = Path(aoa_ipp.__file__).resolve().parent
    top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=package,
                         capture_output=True, text=True)
    if top.returncode == 0 and (Path(top.stdout.strip()) / "aoa_ipp").resolve() == package:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=package, capture_output=True,
                              text=True, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain"], cwd=package,
                                capture_output=True, text=True, check=True).stdout
        assert git_state(package) == (head, bool(status.strip()))
        assert code_version()["git_commit"] == head
    # a copy of the package that is no checkout's aoa_ipp/, even inside a repository
    repo = tmp_path / "repo"
    shutil.copytree(package, repo / "vendored" / "aoa_ipp",
                    ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    assert git_state(repo / "vendored" / "aoa_ipp") == (None, None)
    assert hash_sources(repo / "vendored" / "aoa_ipp") == code_hash()


# --------------------------------------------------------------- dry run through aoa-run

def test_dry_run_lists_cells_and_writes_nothing(tmp_path):
    out = tmp_path / "sweep"
    sweep = ["-m", *ARGS, "planner.m=3,4", "runs=5", f"out={out}"]
    res = aoa_run("--dry-run", *sweep, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert os.listdir(tmp_path) == []  # not even the sweep directory
    cells = {m: out / f"planner.l=1,planner.m={m},scenario.duration=20,scenario.window_s=10"
             for m in (3, 4)}
    hashes = {m: config_hash(c.config)[:12] for m, c in zip((3, 4), precheck_cells(sweep))}
    assert res.stdout.splitlines() == [
        f"{cells[3]}: config {hashes[3]}, 0 kept, 5 to compute",
        f"{cells[4]}: config {hashes[4]}, 0 kept, 5 to compute",
        "aoa-run: dry run: 2 cells, 0 runs kept, 10 to compute; nothing written"]

    # nearly done: 4 of 5 runs, then one file damaged, one stale .part
    res = aoa_run(*sweep[:-2], "runs=4", f"out={out}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    for m in (3, 4):
        assert record(cells[m])["config_hash"][:12] == hashes[m]
    damaged = cells[4] / run_file_name(1)
    damaged.write_bytes(damaged.read_bytes()[:200])
    (cells[4] / "run_0004.mcap.part").write_bytes(b"\x89MCAP0\r\n partial")
    before = tree(out)
    res = aoa_run("--dry-run", *sweep, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == [
        f"{cells[3]}: config {hashes[3]}, 4 kept, 1 to compute",
        f"{cells[4]}: config {hashes[4]}, 3 kept, 2 to compute",
        "aoa-run: dry run: 2 cells, 7 runs kept, 3 to compute; nothing written"]
    assert tree(out) == before  # nothing written, nothing removed (the .part stays)

    # the run does what the dry run said
    res = aoa_run(*sweep, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "5/5 runs ok, 0 failed (4 kept, 1 computed)" in res.stdout
    assert "5/5 runs ok, 0 failed (3 kept, 2 computed)" in res.stdout

    # a bad config: exit 2, one line, as without --dry-run
    res = aoa_run("--dry-run", "-m", *ARGS, "planner.m=3,4", "runs=1", f"out={out}",
                  cwd=tmp_path)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.strip().splitlines() == ["aoa-run: error: runs: must be >= 4 (got 1)"]


# --------------------------------------------------------- other code: refused, --recompute

def test_a_cell_of_other_code_is_refused_unless_recomputed(tmp_path):
    out = tmp_path / "c"
    res = aoa_run(*ARGS, "runs=4", f"out={out}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    reference = {r: read_run(out / run_file_name(r)) for r in range(4)}
    rec = record(out)
    old = dict(rec["code"], code_hash="cd" * 32, git_commit="0123456789" * 4, git_dirty=False)
    rec["code"] = old
    write_json_atomic(out / "cell.json", rec)
    before = tree(out)

    for extra in ([], ["--dry-run"]):
        res = aoa_run(*extra, *ARGS, "runs=5", f"out={out}", cwd=tmp_path)
        assert res.returncode == 2 and res.stdout == ""
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith(f"aoa-run: error: {out}: computed by {short(old)}, this is "
                               f"code {code_hash()[:12]}")
        assert line.endswith("; refusing to mix versions of the science (aoa-run --recompute "
                             "... computes it again from scratch)")
        assert tree(out) == before

    res = aoa_run("--dry-run", "--recompute", *ARGS, "runs=5", f"out={out}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[0].endswith(
        "0 kept, 5 to compute (runs of other code: recomputed from scratch)")
    assert tree(out) == before

    res = aoa_run(*ARGS, "runs=5", f"out={out}", "--recompute", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert f"aoa-run: --recompute: {out}: removed 5 files of other code" in res.stdout
    assert "5/5 runs ok, 0 failed (0 kept, 5 computed)" in res.stdout
    rec = record(out)
    assert rec["code"]["code_hash"] == code_hash() and len(rec["sessions"]) == 1
    for r in range(4):
        assert step_messages_equal(read_run(out / run_file_name(r)), reference[r])
        assert read_run(out / run_file_name(r)).code == rec["code"]


# ------------------------------------------------------------------ the analysis names it

def test_analysis_names_a_cell_of_mixed_code(tmp_path):
    from analysis.cli import main as analyze_main

    out = tmp_path / "c"
    res = aoa_run(*ARGS, "runs=4", f"out={out}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert load_cell(out).code_versions == {code_hash(): [0, 1, 2, 3]}
    assert load_cell(out).mixed_code is None
    cfg = record(out)["config"]
    for r in (2, 3):  # what a resume by other code would have left, before this check
        log = read_run(out / run_file_name(r))
        write_run(out / run_file_name(r), log.arrays, config=cfg, seed=0, run_index=r,
                  model=build_scenario(cfg).model, ukf=build_estimator(cfg).lookahead_ukf,
                  code={"code_hash": "ef" * 32, "git_commit": None, "git_dirty": None})
    cell = load_cell(out)
    assert cell.code_versions == {code_hash(): [0, 1], "ef" * 32: [2, 3]}
    line = (f"runs from 2 code versions: {code_hash()[:12]} (runs 0-1), "
            f"efefefefefef (runs 2-3)")
    assert cell.mixed_code == line and f"  {line}" in cell.report().splitlines()
    np.testing.assert_array_equal(cell.run_index, [0, 1, 2, 3])
    code, _, err = run_main(analyze_main, [str(tmp_path), "--no-figures"])
    assert code == 0, err
    assert f"    {line}" in err.splitlines()
