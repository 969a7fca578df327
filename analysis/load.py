"""Loading a cell directory (run_0000.mcap ... + cell.json) into stacked arrays.

Only complete runs of equal length are stacked (N, K+1, ...). Every file that is not
stacked is reported by name with what is wrong and how many steps were lost, so every
number the analysis prints can say how many runs it rests on.

Reads files through :mod:`pipeline.log_reader` (``read_run``, ``LogError``) and
:func:`pipeline.log_format.iter_run_files`; analysis never re-runs a simulation. The
stacked arrays are the run fields of :data:`aoa_ipp.trajectory.STEP_FIELDS`.
"""
from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aoa_ipp.trajectory import STEP_FIELDS, StepField, run_arrays
from pipeline.log_format import iter_run_files
from pipeline.log_reader import LogError, read_run

#: Config sections that must agree between a run file and its cell (the science).
SCIENCE_KEYS = ("scenario", "planner", "estimator")


class CellError(ValueError):
    """A directory that cannot be analysed as a cell (message starts with its path)."""


@dataclass
class FileProblem:
    """One run file that was not stacked: ``file`` name, ``problem``, ``steps_lost``
    (None when unknown)."""

    file: str
    problem: str
    steps_lost: int | None = None
    kind: str = "damaged"  # unreadable, damaged, incomplete, foreign, duplicate, length, failed, missing

    def __str__(self):
        lost = "" if self.steps_lost is None else f" ({self.steps_lost} steps lost)"
        return f"{self.file}: {self.problem}{lost}"

    def to_dict(self):
        return {"file": self.file, "problem": self.problem, "steps_lost": self.steps_lost,
                "kind": self.kind}


@dataclass
class Cell:
    """Stacked complete runs of one cell.

    path: the cell directory; config: the resolved experiment config (dict);
    meta: cell.json (None if absent); run_index (N,) and seeds (N,) of the stacked runs;
    t (K+1,); arrays: name -> (N, K+1, ...), one per run field of the declaration that every
    stacked run holds (:data:`aoa_ipp.trajectory.STEP_FIELDS`); model: the first stacked run's
    model metadata; problems: files not stacked; runs_expected: runs the cell was asked for;
    failed_runs: {run index: message} of runs the pipeline recorded as failed;
    code_versions: {code hash (None: not recorded): stacked run indices} — more than one
    entry means the runs come from different versions of the code.
    """

    path: Path
    config: dict
    meta: dict | None
    run_index: np.ndarray
    seeds: np.ndarray
    t: np.ndarray
    arrays: dict
    model: dict
    problems: list = field(default_factory=list)
    runs_expected: int | None = None
    failed_runs: dict = field(default_factory=dict)
    code_versions: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return int(self.run_index.shape[0])

    @property
    def n_steps(self) -> int:
        """K + 1, the number of logged time steps of the stacked runs."""
        return int(self.t.shape[0])

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def mixed_code(self) -> str | None:
        """``runs from 2 code versions: 1a2b3c4d5e6f (runs 0-3), ...`` when the stacked runs
        were computed by more than one version of the code, else None."""
        if len(self.code_versions) < 2:
            return None
        parts = [f"{'unrecorded' if h is None else h[:12]} (runs {_runs_text(rs)})"
                 for h, rs in sorted(self.code_versions.items(), key=lambda kv: kv[1])]
        return f"runs from {len(self.code_versions)} code versions: " + ", ".join(parts)

    def report(self) -> str:
        """Human-readable account of what was loaded and what was left out."""
        exp = "?" if self.runs_expected is None else str(self.runs_expected)
        lines = [f"{self.path}: {self.n_runs} of {exp} runs stacked "
                 f"({self.n_steps} steps each); every metric rests on {self.n_runs} runs"]
        if self.mixed_code:
            lines.append(f"  {self.mixed_code}")
        for p in self.problems:
            lines.append(f"  skipped {p}")
        covered = {p.file for p in self.problems}
        for i, msg in sorted(self.failed_runs.items()):
            if f"run_{i:04d}.mcap" not in covered:
                lines.append(f"  run {i} failed in the pipeline: {msg}")
        return "\n".join(lines)


def _runs_text(runs: list[int]) -> str:
    """``0-3, 7`` for the run indices [0, 1, 2, 3, 7]."""
    spans, start = [], None
    for i, r in enumerate(runs):
        if start is None:
            start = r
        if i + 1 == len(runs) or runs[i + 1] != r + 1:
            spans.append(str(start) if start == r else f"{start}-{r}")
            start = None
    return ", ".join(spans)


def is_cell_dir(path) -> bool:
    """A directory with a cell.json or at least one run file."""
    path = Path(path)
    if not path.is_dir():
        return False
    if (path / "cell.json").is_file():
        return True
    return any(path.glob("run_*.mcap"))


def find_cells(path) -> list[Path]:
    """Cell directories at or under ``path`` (any depth), sorted; ``[path]`` if it is one."""
    path = Path(path)
    if is_cell_dir(path):
        return [path]
    found = set()
    for marker in ("cell.json", "run_*.mcap"):
        for f in path.rglob(marker):
            if f.is_file():
                found.add(f.parent)
    return sorted(found)


def _science(config: dict) -> dict:
    return {k: config.get(k) for k in SCIENCE_KEYS if k in config}


def expected_steps_from(config: dict) -> int | None:
    """K + 1 from ``scenario.duration / scenario.T`` (None if the config lacks them)."""
    sc = (config or {}).get("scenario") or {}
    try:
        return int(round(float(sc["duration"]) / float(sc.get("T", 1.0)))) + 1
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None


def load_cell(path, fields: Iterable[StepField] = STEP_FIELDS) -> Cell:
    """Read every run file of the cell at ``path`` and stack the complete ones.

    Raises :class:`CellError` (message starting with the path) if the directory does not
    exist, holds no run files, or no run can be stacked; per-file problems go to
    ``Cell.problems``. ``fields`` is the declaration the files are read by.
    """
    fields = tuple(fields)
    path = Path(path)
    if not path.exists():
        raise CellError(f"{path}: no such file or directory")
    if not path.is_dir():
        raise CellError(f"{path}: not a directory")
    meta = None
    meta_file = path / "cell.json"
    if meta_file.is_file():
        try:
            meta = json.loads(meta_file.read_text())
        except (OSError, ValueError) as exc:
            raise CellError(f"{meta_file}: unreadable cell.json ({exc})") from exc
    config = (meta or {}).get("config") or {}
    runs_expected = (meta or {}).get("runs", config.get("runs"))
    failed_runs = {}
    for key, st in ((meta or {}).get("runs_status") or {}).items():
        if isinstance(st, dict) and st.get("status") == "failed":
            failed_runs[int(key)] = st.get("error") or "failed (no message)"

    files = list(iter_run_files(path))
    if not files:
        raise CellError(f"{path}: no run files (run_*.mcap)")
    expected = expected_steps_from(config)
    problems: list[FileProblem] = []
    logs = []
    for f in files:
        try:
            log = read_run(f, fields)
        except LogError as exc:
            msg = str(exc)
            prefix = str(f)
            if msg.startswith(prefix):
                msg = msg[len(prefix):].lstrip(": ")
            problems.append(FileProblem(f.name, f"unreadable: {msg}", expected, "unreadable"))
            continue
        except Exception as exc:  # a reader bug must not hide the other files
            problems.append(FileProblem(f.name, f"unreadable: {type(exc).__name__}: {exc}", expected, "unreadable"))
            continue
        logs.append(log)

    if not config and logs:
        config = logs[0].config or {}
        if expected is None:
            expected = expected_steps_from(config)
    if runs_expected is None:
        runs_expected = config.get("runs")

    cell_science = _science(config) if config else None
    cell_hash = (meta or {}).get("config_hash")
    from pipeline.build import config_hash as hash_of

    complete = []
    seen: dict[int, str] = {}
    hashes: dict = {}  # config text of a run's metadata -> its config_hash
    for log in logs:
        name = Path(log.path).name
        n_steps = int(log.n_steps)
        exp = int(log.expected_steps) if getattr(log, "expected_steps", None) else expected
        lost = None if exp is None else max(exp - n_steps, 0)
        foreign = None
        # A damaged file's metadata is not covered by an intact CRC: its config may differ
        # from the cell's because of the damage itself, so it is reported as damaged below.
        if log.damage:
            pass
        elif cell_hash and hash_of is not None and log.config:
            # the runs of a cell carry the same config text: hash each distinct text once
            text = log.metadata.get("config")
            try:
                if text not in hashes:
                    hashes[text] = hash_of(log.config)
                if hashes[text] != cell_hash:
                    foreign = "its config hash differs from cell.json's"
            except Exception:  # noqa: BLE001 - fall back to comparing the science sections
                hash_of = None
        if foreign is None and not log.damage and cell_science is not None and log.config \
                and _science(log.config) != cell_science:
            diff = [k for k in SCIENCE_KEYS if log.config.get(k) != cell_science.get(k)]
            foreign = "its config differs from the cell's in " + ", ".join(diff)
        if foreign:
            problems.append(FileProblem(name, f"foreign: {foreign}", None, "foreign"))
            continue
        status = getattr(log, "status", "ok") or "ok"
        if status != "ok":
            fs = getattr(log, "failed_step", -1)
            at = f" at step {fs}" if fs is not None and fs >= 0 else ""
            err = getattr(log, "error", None) or "no message"
            lost_f = lost if fs is None or fs < 0 or exp is None else max(exp - fs, 0)
            problems.append(FileProblem(name, f"run {status}{at} in the simulation: {err}", lost_f, "failed"))
            continue
        if log.damage:
            problems.append(FileProblem(name, f"damaged: {log.damage}", lost, "damaged"))
            continue
        if exp is not None and n_steps != exp:
            problems.append(FileProblem(name, f"incomplete: {n_steps} of {exp} steps", lost, "incomplete"))
            continue
        if int(log.run_index) in seen:
            problems.append(FileProblem(name, f"duplicate run index {log.run_index} "
                                        f"(also in {seen[int(log.run_index)]})", None, "duplicate"))
            continue
        seen[int(log.run_index)] = name
        complete.append(log)

    if complete:
        # stack runs of the most common length; report the rest
        length, _ = Counter(int(l.n_steps) for l in complete).most_common(1)[0]
        kept = []
        for log in complete:
            if int(log.n_steps) != length:
                problems.append(FileProblem(Path(log.path).name,
                                            f"length {log.n_steps} differs from the "
                                            f"{length} steps of the other runs", None, "length"))
            else:
                kept.append(log)
        complete = kept
    present = {Path(f).name for f in files}
    if isinstance(runs_expected, int):
        status_of = (meta or {}).get("runs_status") or {}
        for i in range(runs_expected):
            fname = f"run_{i:04d}.mcap"
            if fname not in present and i not in failed_runs:
                st = (status_of.get(str(i)) or {}).get("status", "no record")
                problems.append(FileProblem(fname, f"missing (cell.json status: {st})", expected, "missing"))
    if not complete:
        detail = "; ".join(str(p) for p in problems) or "no readable runs"
        raise CellError(f"{path}: no complete run to analyse ({detail})")

    complete.sort(key=lambda l: int(l.run_index))
    problems.sort(key=lambda p: p.file)
    arrays = {}
    for name in run_arrays(fields):
        if all(name in l.arrays for l in complete):
            arrays[name] = np.stack([np.asarray(l.arrays[name]) for l in complete])
    t = np.asarray(complete[0].arrays["t"], dtype=float)
    code_versions: dict = {}
    for log in complete:
        code_versions.setdefault((log.code or {}).get("code_hash"), []).append(
            int(log.run_index))
    return Cell(code_versions=code_versions, path=path, config=config, meta=meta,
                run_index=np.array([int(l.run_index) for l in complete]),
                seeds=np.array([l.seed if l.seed is not None else -1 for l in complete]),
                t=t, arrays=arrays, model=dict(complete[0].model or {}),
                problems=problems, runs_expected=runs_expected, failed_runs=failed_runs)


def report_keys(planner: str | None) -> tuple[str, ...]:
    """The parameters a planner reports (its registered spec's ``report_keys``); none for a
    planner this installation does not know (e.g. a plugin that is not installed here)."""
    from aoa_ipp.registry import planners

    return planners.get(planner).report_keys if planner in planners else ()


def describe(config: dict) -> dict:
    """scenario name, planner name and the planner's reported parameters of a config."""
    sc = (config or {}).get("scenario") or {}
    pl = (config or {}).get("planner") or {}
    name = pl.get("name")
    out = {"scenario": sc.get("name"), "planner": name}
    for key in report_keys(name):
        out[key] = pl.get(key)
    return out


def label(desc: dict) -> str:
    """Short human label of a cell, e.g. ``s1 lsla l=3 m=3 branch=all``."""
    parts = [str(desc.get("scenario") or "?"), str(desc.get("planner") or "?")]
    for key in report_keys(desc.get("planner")):
        value = desc.get(key)
        if value is None or (key == "objective" and value == "posterior"):
            continue  # the default objective goes unsaid
        parts.append(f"{key}={value}")
    return " ".join(parts)
