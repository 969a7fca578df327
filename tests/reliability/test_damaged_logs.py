"""Damaged logs: truncated, bit-flipped, emptied and foreign run files under the analysis.

The cell is a copy of the reference sweep's m=3 cell (6 runs). For each case one (or more)
run files are damaged, then ``aoa-analyze`` (in-process ``main``; a few as subprocesses)
and ``aoa-view --save`` read the cell. Oracles:

- the reader: a damaged file either raises ``LogError`` or carries a ``damage`` note — or,
  if neither, its steps and metadata are bit-identical to the original (nothing silently
  wrong); a truncated file keeps exactly the steps of its complete chunks, a prefix of the
  original run;
- the analysis names every flagged file on stderr with its damage, lists it in
  ``metrics.json`` ``damaged_files``, reports ``runs_used`` = the intact runs (also in the
  printed report), and its numbers equal those of the same cell with the damaged files
  deleted (so no byte of a damaged file reached a number);
- no traceback, ever; a cell with no intact run is one line on stderr and exit status 1.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pipeline.log_format import run_file_name
from pipeline.log_reader import LogError, read_run, step_messages_equal

from ._util import (RUNS, analyze, clean_env, copy_cell, metrics, resolved_config, run_main,
                    script)

FAULT_CLASS = "damaged logs"
RNG_SEED = 20220811
SCALARS = ("avg_objective", "avg_objective_ci", "avg_objective_theoretical", "settling_time_s",
           "settling_time_ci", "settling_time_theoretical_s", "avg_pcrlb", "nees_mean",
           "nees_in_band_fraction", "decision_time_ms_median", "decision_time_ms_p95")


STEPS = 151  # 150 s at T = 1 s: a run file of several chunks, so truncation keeps a prefix


@pytest.fixture(scope="module")
def base(shared_session, tmp_path_factory):
    from pipeline.runner import run_cell

    cell = tmp_path_factory.mktemp("damage") / "cell"
    result = run_cell(resolved_config(cell, duration=150.0, window_s=50.0), cell,
                      session=shared_session)
    assert result.ok == RUNS
    return cell


@pytest.fixture(scope="module")
def oracle(base, tmp_path_factory):
    """metrics.json of the cell with the given run files deleted (cached per set)."""
    root = tmp_path_factory.mktemp("oracle")
    cache = {}

    def get(removed: frozenset) -> dict:
        if removed not in cache:
            cell = copy_cell(base, root / f"without_{'_'.join(map(str, sorted(removed)))}")
            for r in removed:
                (cell / run_file_name(r)).unlink()
            code, _, err = analyze(cell)
            assert code == 0, err
            cache[removed] = metrics(cell)
        return cache[removed]

    return get


# ------------------------------------------------------------------------------ damages

def truncate(offset):
    return lambda data: data[:offset]


def flip(pos, bit):
    def f(data):
        b = bytearray(data)
        b[pos] ^= 1 << bit
        return bytes(b)
    return f


def other_mcap(_data):
    """A valid MCAP file that is not a run log (no aoa_ipp.run metadata, no /aoa/step)."""
    import io

    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/other", message_encoding="json", schema_id=sid)
    w.add_message(cid, log_time=0, data=b"{}", publish_time=0)
    w.finish()
    return buf.getvalue()


FIXED = {
    "emptied": lambda data: b"",
    "magic only": lambda data: data[:8],
    "text file": lambda data: b"this is not a log\n",
    "PNG header": lambda data: b"\x89PNG\r\n\x1a\n" + data[8:200],
    "JSON": lambda data: json.dumps({"format": "aoa_ipp.run/1"}).encode(),
    "random bytes": lambda data: np.random.default_rng(1).bytes(len(data)),
    "zeroed middle": lambda data: data[:len(data) // 2] + bytes(len(data) - len(data) // 2),
    "another MCAP": other_mcap,
    "doubled": lambda data: data + data,
}


def random_cases(n_trunc, n_flip, seed=RNG_SEED):
    """(name, damage, victim run) with offsets spread over the whole file."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_trunc):
        frac = (i + rng.random()) / n_trunc
        out.append((f"truncated at {frac:.3f} of the file", ("trunc", frac), int(rng.integers(RUNS))))
    for i in range(n_flip):
        frac = (i + rng.random()) / n_flip
        out.append((f"bit {int(rng.integers(8))} flipped at {frac:.3f} of the file",
                    ("flip", frac, int(rng.integers(8))), int(rng.integers(RUNS))))
    return out


def make_damage(spec, size):
    if spec[0] == "trunc":
        return truncate(int(spec[1] * size))
    if spec[0] == "flip":
        return flip(min(int(spec[1] * size), size - 1), spec[2])
    return FIXED[spec[1]]


CASES = random_cases(14, 18) + [(name, ("fixed", name), i % RUNS) for i, name in enumerate(FIXED)]


def check_case(tmp_path, base, oracle, damages: dict, label: str):
    """Damage ``damages`` = {run: (spec)} in a copy of ``base``; check reader and analysis."""
    cell = copy_cell(base, tmp_path / "cell")
    flagged = {}
    for r, spec in damages.items():
        path = cell / run_file_name(r)
        original = path.read_bytes()
        path.write_bytes(make_damage(spec, len(original))(original))
        try:
            log = read_run(path)
        except LogError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc)
            flagged[r] = str(exc)[len(str(path)):].lstrip(": ")
            continue
        ref = read_run(base / run_file_name(r))
        if log.damage is None:
            # undetected: then nothing that matters changed
            assert step_messages_equal(log, ref), label
            assert log.metadata == ref.metadata and log.config == ref.config, label
        else:
            assert "\n" not in log.damage
            flagged[r] = log.damage
            # what was recovered is a prefix of the original run, bit for bit
            n = log.n_steps
            for key, value in ref.arrays.items():
                np.testing.assert_array_equal(log.arrays[key], value[:n], err_msg=key)

    code, stdout, err = analyze(cell)
    assert "Traceback" not in err
    intact = RUNS - len(flagged)
    if intact == 0:
        assert code == 1
        lines = err.strip().splitlines()
        assert lines[-1].startswith("aoa-analyze: ") and "no complete run" in lines[-1]
        return flagged
    assert code == 0, err
    got = metrics(cell)
    assert got["runs"] == RUNS and got["runs_used"] == intact
    named = {p["file"]: p for p in got["damaged_files"]}
    assert set(named) == {run_file_name(r) for r in flagged}
    for r, damage in flagged.items():
        name = run_file_name(r)
        # the file and its damage on stderr, in the printed report and in metrics.json
        assert any(name in line and damage in line for line in err.splitlines()), (name, err)
        assert f"skipped {name}: " in stdout
        assert damage in named[name]["problem"]
    assert f"runs_used                      {intact}" in stdout
    want = oracle(frozenset(flagged))
    for key in SCALARS:
        assert got[key] == want[key], key
    return flagged


@pytest.mark.parametrize("name, spec, victim", CASES, ids=[c[0] for c in CASES])
def test_one_damaged_file(tmp_path, base, oracle, cases, name, spec, victim):
    with cases(f"{name} (run {victim})"):
        flagged = check_case(tmp_path, base, oracle, {victim: spec}, name)
        if spec[0] in ("trunc",) or spec[0] == "fixed":
            assert victim in flagged  # these are always detected


def test_several_damaged_files_and_all_damaged(tmp_path, base, oracle, cases):
    with cases("runs 1 and 4 truncated, run 2 emptied"):
        assert set(check_case(tmp_path / "a", base, oracle,
                              {1: ("trunc", 0.5), 4: ("trunc", 0.9), 2: ("fixed", "emptied")},
                              "three")) == {1, 2, 4}
    with cases("every run file damaged"):
        specs = {r: ("trunc", 0.2 + 0.1 * r) for r in range(RUNS)}
        assert set(check_case(tmp_path / "b", base, oracle, specs, "all")) == set(range(RUNS))


def test_a_foreign_file_is_named(tmp_path, base, shared_session, oracle, cases):
    """A run of another config (m = 4) copied into the cell: not stacked, named."""
    from pipeline.runner import run_cell

    other = tmp_path / "other"
    run_cell(resolved_config(other, runs=4, duration=150.0, window_s=50.0,
                             planner={"name": "lsla", "l": 1, "m": 4}), other,
             session=shared_session)
    with cases("run_0002.mcap replaced by run 2 of an m=4 cell"):
        cell = copy_cell(base, tmp_path / "cell")
        shutil.copyfile(other / run_file_name(2), cell / run_file_name(2))
        code, stdout, err = analyze(cell)
        assert code == 0, err
        got = metrics(cell)
        assert got["runs_used"] == RUNS - 1
        assert [p["kind"] for p in got["damaged_files"]] == ["foreign"]
        assert "run_0002.mcap: foreign" in err and "skipped run_0002.mcap: foreign" in stdout
        want = oracle(frozenset({2}))
        assert {k: got[k] for k in SCALARS} == {k: want[k] for k in SCALARS}


VIEW_CASES = [("truncated at 0.6", {1: ("trunc", 0.6)}), ("bit flipped at 0.3", {2: ("flip", 0.3, 5)}),
              ("emptied", {3: ("fixed", "emptied")}), ("not MCAP", {0: ("fixed", "text file")})]


@pytest.mark.parametrize("name, damages", VIEW_CASES, ids=[c[0] for c in VIEW_CASES])
def test_aoa_view_names_the_damage_and_shows_what_is_left(tmp_path, base, cases, name, damages):
    from rerun.chunk import RrdReader

    from analysis.rerun_view import main as view_main

    with cases(f"aoa-view --save, {name}"):
        cell = copy_cell(base, tmp_path / "cell")
        (r, spec), = damages.items()
        path = cell / run_file_name(r)
        data = path.read_bytes()
        path.write_bytes(make_damage(spec, len(data))(data))
        try:
            log, unreadable = read_run(path), None
        except LogError as exc:
            log, unreadable = None, str(exc)
        rrd = tmp_path / "view.rrd"
        code, _, err = run_main(view_main, [cell, "--save", rrd])
        assert code == 0 and "Traceback" not in err
        if unreadable is not None:
            assert f"aoa-view: unreadable: {unreadable}" in err
            shown = RUNS - 1
        else:
            assert log.damage is not None  # both cases here are detected
            assert f"aoa-view: damaged: {path}: {log.damage}" in err
            shown = RUNS
        assert f"({shown} run(s)" in err
        # the recording holds the readable runs, a damaged one with its recovered steps
        rows: dict = {}
        for chunk in RrdReader(rrd).stream():
            entity = chunk.entity_path
            if entity.endswith("/truth/position"):
                rows[entity] = rows.get(entity, 0) + chunk.num_rows
        expect = {f"/map/run_{i:04d}/truth/position": STEPS for i in range(RUNS)}
        if unreadable is not None:
            del expect[f"/map/run_{r:04d}/truth/position"]
        else:
            expect[f"/map/run_{r:04d}/truth/position"] = log.n_steps
        assert {k.lstrip("/"): v for k, v in rows.items()} == {k.lstrip("/"): v for k, v in expect.items()}


def test_console_scripts_never_print_a_traceback(tmp_path, base, cases):
    """The real console scripts as subprocesses: damaged cell, all-damaged cell."""
    cell = copy_cell(base, tmp_path / "cell")
    path = cell / run_file_name(1)
    data = path.read_bytes()
    path.write_bytes(data[: int(0.6 * len(data))])
    (cell / run_file_name(4)).write_bytes(b"")
    env = clean_env()
    with cases("aoa-analyze subprocess on a cell with a truncated and an empty file"):
        res = subprocess.run(script("aoa-analyze", "analysis.cli") + [str(cell), "--no-figures"],
                             capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 0 and "Traceback" not in res.stderr
        assert "run_0001.mcap: damaged: truncated" in res.stderr
        assert "run_0004.mcap: unreadable: empty file" in res.stderr
        assert f"{RUNS - 2}/{RUNS} runs" in res.stderr
        assert metrics(cell)["runs_used"] == RUNS - 2
    with cases("aoa-view --save subprocess on the same cell"):
        res = subprocess.run(script("aoa-view", "analysis.rerun_view") +
                             [str(cell), "--save", str(tmp_path / "v.rrd")],
                             capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 0 and "Traceback" not in res.stderr
        assert f"aoa-view: damaged: {path}: truncated" in res.stderr
        assert f"aoa-view: unreadable: {cell / run_file_name(4)}: empty file" in res.stderr
    for r in range(RUNS):
        (cell / run_file_name(r)).write_bytes(b"\x89MCAP0\r\n")
    with cases("aoa-analyze and aoa-view subprocesses on a cell with no readable run"):
        res = subprocess.run(script("aoa-analyze", "analysis.cli") + [str(cell), "--no-figures"],
                             capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 1 and "Traceback" not in res.stderr
        assert res.stderr.strip().splitlines()[-1].startswith(f"aoa-analyze: {cell}: no complete run")
        res = subprocess.run(script("aoa-view", "analysis.rerun_view") +
                             [str(cell), "--save", str(tmp_path / "w.rrd")],
                             capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 1 and "Traceback" not in res.stderr
        assert res.stderr.strip().splitlines()[-1] == f"aoa-view: {cell}: no readable run; nothing to show"


@pytest.mark.soak
@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_soak_random_damage(tmp_path, base, oracle, cases, seed):
    rng = np.random.default_rng(seed)
    for i, (name, spec, victim) in enumerate(random_cases(40, 60, seed=seed)):
        with cases(f"soak seed={seed}: {name} (run {victim})"):
            check_case(tmp_path / str(i), base, oracle, {victim: spec}, name)
    for i in range(20):  # two or three files at once
        victims = rng.choice(RUNS, size=int(rng.integers(2, 4)), replace=False)
        specs = {int(r): ("trunc", float(rng.random())) if rng.random() < 0.5
                 else ("flip", float(rng.random()), int(rng.integers(8))) for r in victims}
        with cases(f"soak seed={seed}: several files {specs}"):
            check_case(tmp_path / f"multi{i}", base, oracle, specs, "several")
