"""Code provenance: which version of the science computed a run.

:func:`code_version` is recorded in ``cell.json`` (key ``code``) and in every run's
metadata (key ``code``, the same object as JSON):

- ``code_hash``: :func:`code_hash` of the ``aoa_ipp`` package this process imports —
  always present, whether it runs from a checkout, an editable or a wheel install;
- ``git_commit``: HEAD of the git checkout the package is imported from, and
  ``git_dirty``: whether that checkout has uncommitted changes (``git status --porcelain``
  not empty); both None when there is no such checkout (a wheel, no git).

A cell is only resumed by the code that computed its runs (:func:`pipeline.cell.plan_cell`
compares ``code_hash``); ``aoa-run --recompute`` computes such a cell again from scratch.
"""
from __future__ import annotations

import functools
import hashlib
import re
import subprocess
from pathlib import Path

import aoa_ipp

#: The package directory whose sources :func:`code_hash` covers.
PACKAGE_DIR = Path(aoa_ipp.__file__).resolve().parent


def source_files(package_dir: Path = PACKAGE_DIR) -> list[tuple[str, Path]]:
    """``(relative posix path, path)`` of every ``*.py`` file under ``package_dir``
    (any depth, ``__pycache__`` never holds any), sorted by the relative path."""
    files = [(p.relative_to(package_dir).as_posix(), p) for p in package_dir.rglob("*.py")
             if p.is_file()]
    return sorted(files)


def hash_sources(package_dir: Path = PACKAGE_DIR) -> str:
    """sha256 (hex) over the sources of :func:`source_files`, in that order: for each file
    the UTF-8 relative path, a NUL byte, the byte length in decimal, a NUL byte and the
    file's bytes. Independent of where the package lives and of file times."""
    h = hashlib.sha256()
    for rel, path in source_files(package_dir):
        data = path.read_bytes()
        h.update(rel.encode("utf-8") + b"\0" + str(len(data)).encode("ascii") + b"\0")
        h.update(data)
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def code_hash() -> str:
    """:func:`hash_sources` of the imported ``aoa_ipp`` (once per process: the code a
    process runs does not change under it)."""
    return hash_sources(PACKAGE_DIR)


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        res = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True,
                             timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout if res.returncode == 0 else None


def git_state(package_dir: Path = PACKAGE_DIR) -> tuple[str | None, bool | None]:
    """``(commit, dirty)`` of the git checkout whose top level holds ``package_dir`` as
    ``aoa_ipp/``; ``(None, None)`` otherwise (no git, an installed wheel — even one inside
    some other repository)."""
    out = _git(["rev-parse", "--show-toplevel", "HEAD"], package_dir)
    lines = (out or "").split("\n")
    if len(lines) < 2:
        return None, None
    top, sha = Path(lines[0].strip()), lines[1].strip()
    if (top / "aoa_ipp").resolve() != package_dir.resolve() or \
            not re.fullmatch(r"[0-9a-f]{40}", sha):
        return None, None
    status = _git(["status", "--porcelain"], top)
    return sha, (None if status is None else bool(status.strip()))


@functools.lru_cache(maxsize=None)
def code_version() -> dict:
    """``{"code_hash", "git_commit", "git_dirty"}`` of the running code (see module doc)."""
    commit, dirty = git_state()
    return {"code_hash": code_hash(), "git_commit": commit, "git_dirty": dirty}


def short(version: dict | None) -> str:
    """One-line name of a code version: ``code 1a2b3c4d5e6f (git 0123abcd, dirty)``, or
    ``unknown code`` for a record without one."""
    if not version or not version.get("code_hash"):
        return "unknown code (recorded before code versions were)"
    text = f"code {str(version['code_hash'])[:12]}"
    if version.get("git_commit"):
        dirty = ", dirty" if version.get("git_dirty") else ""
        text += f" (git {str(version['git_commit'])[:10]}{dirty})"
    return text
