"""A cell directory: its run files, its ``cell.json`` record, and what a resumed run keeps.

A *cell* is one resolved experiment config (one point of a sweep). Its directory holds
``run_0000.mcap``, ``run_0001.mcap``, ... and ``cell.json`` (format ``aoa_ipp.cell/1``),
which records the config, its hash, the software versions and the status of every run
(:func:`new_record`, :func:`run_status`).

Resume (:func:`plan_cell`): a directory whose ``cell.json`` carries another ``config_hash``
is refused (:class:`CellConflict`), and so is one whose ``cell.json`` records another code
version (``code.code_hash``, :mod:`pipeline.provenance`; :class:`CodeChanged`) — unless
it is discarded first (:func:`discard_cell`, ``aoa-run --recompute``). Stale ``*.part``
files are removed; a run is kept when its final file ``run_NNNN.mcap`` exists and reads
back intact as an ``ok`` run of this cell's config hash, code hash, seed and run index —
recorded in ``cell.json`` or not (a run whose file was renamed just before a kill is not
computed again); every other run index below ``runs`` is (re)computed.
"""
from __future__ import annotations

import datetime as _dt
import json
import platform
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write
from pipeline.log_format import run_file_name
from pipeline.provenance import code_version, short

CELL_FORMAT = "aoa_ipp.cell/1"
CELL_FILE = "cell.json"
RUN_FILE_RE = re.compile(r"^run_(\d{4,})\.mcap$")
VERSION_PACKAGES = ("numpy", "scipy", "hydra-core", "mcap", "rerun-sdk", "aoa-ipp")


class CellConflict(Exception):
    """A cell directory that holds runs of another resolved config (never mixed)."""


class CodeChanged(CellConflict):
    """A cell directory whose runs were computed by other code than the running one
    (``aoa-run --recompute`` computes it again from scratch)."""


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
        "code": code_version(),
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


def _run_file_ok(path: Path, run: int, config_hash: str, code_hash: str, seed: int) -> bool:
    """True for an intact, complete ``ok`` log of run ``run`` of the config ``config_hash``,
    computed by the code ``code_hash`` with the base seed ``seed``."""
    from pipeline.build import config_hash as _hash
    from pipeline.log_reader import LogError, read_run

    try:
        log = read_run(path)
    except (LogError, OSError):
        return False
    return (log.damage is None and log.status == "ok" and log.run_index == run
            and log.seed == seed and (log.code or {}).get("code_hash") == code_hash
            and _hash(log.config) == config_hash)


def check_cell(cell_dir: Path, config_hash: str, code_hash: str) -> dict | None:
    """The cell's previous ``cell.json`` (None for a new cell) if this config and code may
    resume it; reads only.

    Raises :class:`CellConflict` if the directory holds another config's cell.json, or run
    files without a cell.json (their origin is unknown); :class:`CodeChanged` if the
    cell.json records another code version (or none: written before versions were) and
    run files are there (a cell without runs has nothing to mix).
    """
    cell_dir = Path(cell_dir)
    previous = read_cell_json(cell_dir)
    n_runs = sum(1 for p in cell_dir.glob("run_*.mcap") if RUN_FILE_RE.match(p.name))
    if previous is None:
        if n_runs:
            raise CellConflict(f"{cell_dir}: holds {n_runs} run files but no {CELL_FILE}; "
                               "refusing to mix runs of unknown origin (use another out=)")
        return None
    if previous.get("config_hash") != config_hash:
        raise CellConflict(
            f"{cell_dir}: holds runs of a different configuration (config_hash "
            f"{str(previous.get('config_hash'))[:12]} != {config_hash[:12]}); "
            "refusing to mix them (use another out= or remove that directory)")
    recorded = previous.get("code") if isinstance(previous.get("code"), dict) else None
    if n_runs and (recorded or {}).get("code_hash") != code_hash:
        raise CodeChanged(
            f"{cell_dir}: computed by {short(recorded)}, this is {short(code_version())}; "
            "refusing to mix versions of the science (aoa-run --recompute ... computes "
            "it again from scratch)")
    return previous


def discard_cell(cell_dir: Path) -> list[str]:
    """Delete what the runner wrote in ``cell_dir`` — ``run_*.mcap``, ``*.part`` and
    ``cell.json`` — so the cell is computed from scratch; returns the names removed.
    Other files (an analysis's ``metrics.json``, figures) are left."""
    removed = []
    cell_dir = Path(cell_dir)
    if not cell_dir.is_dir():
        return removed
    for p in sorted(cell_dir.iterdir()):
        if RUN_FILE_RE.match(p.name) or p.name.endswith(".part") or p.name == CELL_FILE:
            p.unlink()
            removed.append(p.name)
    return removed


def plan_cell(cell_dir: Path, config_hash: str, runs: int, *, seed: int, code_hash: str,
              dry_run: bool = False) -> CellPlan:
    """Decide what to keep and what to compute in ``cell_dir`` (see module docstring).

    Raises what :func:`check_cell` raises. ``dry_run``: remove nothing (stale ``*.part``
    files stay; :attr:`CellPlan.removed_parts` lists them).
    """
    cell_dir = Path(cell_dir)
    previous = check_cell(cell_dir, config_hash, code_hash)
    removed = []
    for part in cell_dir.glob("*.part"):
        try:
            if not dry_run:
                part.unlink()
            removed.append(part.name)
        except FileNotFoundError:
            pass

    old_status = (previous or {}).get("runs_status", {}) or {}
    keep: dict[int, dict] = {}
    todo: list[int] = []
    for r in range(int(runs)):
        path = cell_dir / run_file_name(r)
        if path.exists() and _run_file_ok(path, r, config_hash, code_hash, seed):
            keep[r] = run_status("ok", r)
        else:
            todo.append(r)
    # runs of a previous, larger `runs` stay recorded as they were (never deleted)
    for key, st in old_status.items():
        if key.isdigit() and int(key) >= int(runs):
            keep[int(key)] = st
    return CellPlan(keep=keep, todo=todo, previous=previous, removed_parts=removed)
