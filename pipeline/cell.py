"""A cell directory: its run files, its ``cell.json`` record, and what a resumed run keeps.

A *cell* is one resolved experiment config (one point of a sweep). Its directory holds
``run_0000.mcap``, ``run_0001.mcap``, ... and ``cell.json`` (format ``aoa_ipp.cell/1``),
which records the config, its hash, the software versions and the status of every run
(:func:`new_record`, :func:`run_status`).

Resume (:func:`plan_cell`): a directory whose ``cell.json`` carries another ``config_hash``
is refused (:class:`CellConflict`); stale ``*.part`` files are removed; a run is kept when
its final file exists, ``cell.json`` says ``ok`` and the file reads back without damage;
every other run index below ``runs`` is (re)computed.
"""
from __future__ import annotations

import datetime as _dt
import json
import platform
import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write
from pipeline.log_format import run_file_name

CELL_FORMAT = "aoa_ipp.cell/1"
CELL_FILE = "cell.json"
RUN_FILE_RE = re.compile(r"^run_(\d{4,})\.mcap$")
VERSION_PACKAGES = ("numpy", "scipy", "hydra-core", "mcap", "rerun-sdk", "aoa-ipp")


class CellConflict(Exception):
    """A cell directory that holds runs of another resolved config (never mixed)."""


def timestamp() -> str:
    """Local time with its UTC offset, to the second (the times recorded in cell.json)."""
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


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


def run_status(status: str, run: int, error: str | None = None) -> dict:
    """One run's entry of ``cell.json``'s ``runs_status``: ``{"status", "file", "error"}``."""
    return {"status": status, "file": run_file_name(run) if status == "ok" else None,
            "error": error}


def new_record(config: dict, config_hash: str, runs: int, previous: dict | None) -> dict:
    """The ``cell.json`` record of a new session on the cell (``previous``: the old record)."""
    started = timestamp()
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
    from pipeline.log_reader import LogError, read_run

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
            keep[r] = run_status("ok", r)
        else:
            todo.append(r)
    # runs of a previous, larger `runs` stay recorded as they were (never deleted)
    for key, st in old_status.items():
        if key.isdigit() and int(key) >= int(runs):
            keep[int(key)] = st
    return CellPlan(keep=keep, todo=todo, previous=previous, removed_parts=removed)
