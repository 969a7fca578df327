"""The Monte Carlo runner in-process: batching, cell records, resume, failures, progress.

Everything here runs the real pipeline (pipeline.build builders, aoa_ipp.simulate, MCAP
logs) on a real spawn process pool; the oracles are direct simulate() calls, file
identities (inode, mtime) and the records' own invariants. Tiny cells (scenario s1, 20 s).
"""
from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from aoa_ipp.simulate import simulate
from pipeline.build import build_estimator, build_planner, build_scenario, config_hash
from pipeline.cell import (CELL_FORMAT, CellConflict, CodeChanged, plan_cell,
                           write_json_atomic)
from pipeline.execution import (FAULT_ENV, MAX_AUTO_BATCH, MP_START_METHOD, batch_size_for, batches,
                                check_runner, parse_faults)
from pipeline.log_format import TIMING_FIELDS, run_file_name
from pipeline.log_reader import read_run, step_messages_equal
from pipeline.log_writer import write_run
from pipeline.provenance import code_hash, code_version
from pipeline.progress import Progress
from pipeline.runner import Session, run_cell
from pipeline.schema import resolve

VERSION_KEYS = {"python", "numpy", "scipy", "hydra-core", "mcap", "rerun-sdk", "aoa-ipp"}


def core(status: dict) -> dict:
    """A run's status without its timing fields (simulate_s, write_s)."""
    return {k: status[k] for k in ("status", "file", "error")}


def make_config(out, runs=4, planner=None, estimator=None, **runner):
    runner = {"workers": 2, "batch_size": 2, "progress": "none", **runner}
    return resolve({"scenario": {"duration": 20.0, "window_s": 10.0},
                    "planner": planner or {"name": "lsla", "l": 1, "m": 3},
                    "estimator": estimator or {}, "runs": runs, "seed": 0, "out": str(out),
                    "runner": runner})


@pytest.fixture(scope="module")
def session():
    """One process pool for the tests that do not inject faults (workers are reused)."""
    with Session() as s:
        yield s


def identity(path: Path) -> tuple[int, int, int]:
    st = path.stat()
    return st.st_ino, st.st_mtime_ns, st.st_size


def record(cell: Path) -> dict:
    return json.loads((cell / "cell.json").read_text())


# ---------------------------------------------------------------------------- pure helpers

@pytest.mark.parametrize("size", [1, 2, 3, 10])
def test_batches_are_aligned_blocks_of_consecutive_runs(size):
    rng = np.random.default_rng(size)
    for _ in range(20):
        runs = sorted(set(rng.integers(0, 40, rng.integers(1, 30)).tolist()))
        got = batches(runs, size)
        # brute force: the runs of block b are those r with r // size == b, in order
        want = [[r for r in runs if r // size == b] for b in range(40 // size + 1)]
        assert got == [w for w in want if w]
        assert all(len(b) <= size for b in got)
    with pytest.raises(ValueError, match="runner.batch_size"):
        batches([0], 0)


@pytest.mark.parametrize("runs, workers, expected", [
    (100, 2, 50), (101, 2, 50), (100, 4, 25), (7, 2, 4), (1, 8, 1), (1000, 2, MAX_AUTO_BATCH)])
def test_default_batch_size_splits_a_cell_over_the_workers(runs, workers, expected):
    size = batch_size_for({"batch_size": None}, runs, workers)
    assert size == expected
    n_batches = len(batches(list(range(runs)), size))
    assert n_batches >= min(workers, runs)  # no worker is left idle by the split ...
    assert n_batches <= max(workers, -(-runs // MAX_AUTO_BATCH))  # ... nor given many small ones
    assert batch_size_for({"batch_size": 3}, runs, workers) == 3  # a setting is kept


def test_run_file_names_agree_with_the_log_module():
    from pipeline import log_format

    runs = (0, 7, 123, 12345)
    assert [run_file_name(r) for r in runs] == [log_format.run_file_name(r) for r in runs]
    assert run_file_name(7) == "run_0007.mcap"


def test_parse_faults():
    assert parse_faults(None) == {}
    assert parse_faults("") == {}
    assert parse_faults("raise@3, exit@5,hang@12") == {3: "raise", 5: "exit", 12: "hang"}
    assert parse_faults("hangafter@2") == {2: "hangafter"}
    for bad in ("raise3", "boom@1", "raise@-1", "exit@x"):
        with pytest.raises(ValueError, match=FAULT_ENV):
            parse_faults(bad)


def test_write_json_atomic_replaces_whole_files_only(tmp_path):
    path = tmp_path / "cell.json"
    write_json_atomic(path, {"a": 1})
    write_json_atomic(path, {"a": [1, 2.5, None]})
    assert json.loads(path.read_text()) == {"a": [1, 2.5, None]}
    with pytest.raises(ValueError):
        write_json_atomic(path, {"a": float("nan")})  # not JSON: the old file stays
    assert json.loads(path.read_text()) == {"a": [1, 2.5, None]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.json"]


def test_check_runner():
    check_runner({"kind": "local", "workers": None})
    check_runner({"kind": "dask", "address": "tcp://127.0.0.1:8786"})
    with pytest.raises(ValueError, match=r"^runner.address: required for runner=dask"):
        check_runner({"kind": "dask", "address": None})
    with pytest.raises(ValueError, match=r"^runner.kind: "):
        check_runner({"kind": "ray"})


# ---------------------------------------------------------------------------- one cell

def test_cell_holds_what_simulate_computes_and_a_complete_record(tmp_path, session):
    cfg = make_config(tmp_path, runs=5, batch_size=2)
    cell = tmp_path / "cell"
    result = run_cell(cfg, cell, session=session, label="t", overrides=["runs=5"])
    assert (result.ok, result.failed, result.kept, result.computed) == (5, 0, 0, 5)
    assert session._handle.executor._mp_context.get_start_method() == MP_START_METHOD == "spawn"

    rec = record(cell)
    assert set(rec) == {"format", "config", "config_hash", "seed", "runs", "versions",
                        "code", "started", "finished", "runs_status", "sessions", "timing",
                        "overrides"}
    assert rec["format"] == CELL_FORMAT
    assert rec["config"] == cfg and rec["config_hash"] == config_hash(cfg)
    assert (rec["seed"], rec["runs"], rec["overrides"]) == (0, 5, ["runs=5"])
    assert set(rec["versions"]) == VERSION_KEYS and rec["versions"]["numpy"] == np.__version__
    assert rec["code"] == code_version() and rec["code"]["code_hash"] == code_hash()
    assert re.fullmatch(r"[0-9a-f]{64}", rec["code"]["code_hash"])
    assert rec["started"] <= rec["finished"]
    assert {r: core(st) for r, st in rec["runs_status"].items()} == {
        str(r): {"status": "ok", "file": run_file_name(r), "error": None} for r in range(5)}
    assert all(st["simulate_s"] > 0 and st["write_s"] > 0 for st in rec["runs_status"].values())
    assert rec["timing"]["simulate_s"] > 0 and rec["timing"]["write_s"] > 0
    assert sorted(p.name for p in cell.iterdir()) == ["cell.json"] + [run_file_name(r)
                                                                      for r in range(5)]

    # oracle: the science called directly, one run at a time (the runner batched by 2)
    scenario, planner, ukf = build_scenario(cfg), build_planner(cfg), build_estimator(cfg)
    for r in range(5):
        log = read_run(cell / run_file_name(r))
        assert (log.run_index, log.seed, log.status, log.damage) == (r, 0, "ok", None)
        assert log.config == cfg and log.code == rec["code"]  # the worker's own version
        direct = simulate(scenario, planner, ukf, seed=0, runs=[r]).run(0)
        for key, value in direct.items():
            if key not in TIMING_FIELDS:
                np.testing.assert_array_equal(log.arrays[key], value, err_msg=key)


def test_resume_keeps_complete_runs_and_redoes_the_rest(tmp_path, session):
    cfg = make_config(tmp_path, runs=5)
    cell = tmp_path / "cell"
    run_cell(cfg, cell, session=session)
    originals = {r: read_run(cell / run_file_name(r)) for r in range(5)}
    before = {r: identity(cell / run_file_name(r)) for r in range(5)}

    # what an interrupted cell can look like: a damaged file, a file the record does not
    # vouch for (killed between rename and record: intact, so kept), a missing file, stale
    # parts, and a file of this run index, config and seed written by other code
    damaged = cell / run_file_name(1)
    damaged.write_bytes(damaged.read_bytes()[: damaged.stat().st_size // 2])
    rec = record(cell)
    rec["runs_status"]["2"] = {"status": "pending", "file": None, "error": None}
    write_json_atomic(cell / "cell.json", rec)
    (cell / run_file_name(3)).unlink()
    (cell / "run_0004.mcap.part").write_bytes(b"\x89MCAP0\r\n half a file")
    (cell / "cell.json.part").write_text("{")
    other_code = dict(code_version(), code_hash="0" * 64)
    log0 = originals[0]
    write_run(cell / run_file_name(0), log0.arrays, config=cfg, seed=0, run_index=0,
              model=build_scenario(cfg).model, ukf=build_estimator(cfg).lookahead_ukf, code=other_code)
    before[0] = identity(cell / run_file_name(0))

    plan = plan_cell(cell, config_hash(cfg), 5, seed=0, code_hash=code_hash())
    assert sorted(plan.keep) == [2, 4] and plan.todo == [0, 1, 3]
    assert sorted(plan.removed_parts) == ["cell.json.part", "run_0004.mcap.part"]
    # another seed or code hash vouches for none of them
    assert plan_cell(cell, config_hash(cfg), 5, seed=1, code_hash=code_hash()).keep == {}

    result = run_cell(cfg, cell, session=session)
    assert (result.ok, result.kept, result.computed) == (5, 2, 3)
    for r in (2, 4):
        assert identity(cell / run_file_name(r)) == before[r]  # not recomputed, not rewritten
    for r in (0, 1):
        assert identity(cell / run_file_name(r))[0] != before[r][0]  # a new file
    assert read_run(cell / run_file_name(0)).code == code_version()
    for r in range(5):
        assert step_messages_equal(read_run(cell / run_file_name(r)), originals[r])
    assert not list(cell.glob("*.part"))
    rec = record(cell)
    assert [(s["kept"], s["computed"], s["failed"]) for s in rec["sessions"]] == [(0, 5, 0),
                                                                                  (2, 3, 0)]
    assert rec["code"] == code_version()
    assert all(s["status"] == "ok" for s in rec["runs_status"].values())


def test_more_runs_extend_the_cell_fewer_runs_keep_it(tmp_path, session):
    cell = tmp_path / "cell"
    run_cell(make_config(tmp_path, runs=4), cell, session=session)
    before = {r: identity(cell / run_file_name(r)) for r in range(4)}
    result = run_cell(make_config(tmp_path, runs=7), cell, session=session)
    assert (result.ok, result.kept, result.computed) == (7, 4, 3)
    assert all(identity(cell / run_file_name(r)) == before[r] for r in range(4))
    assert record(cell)["runs"] == 7

    # a smaller `runs` computes nothing and deletes nothing: the record keeps all seven
    result = run_cell(make_config(tmp_path, runs=5), cell, session=session)
    assert (result.ok, result.kept, result.computed) == (5, 5, 0)
    rec = record(cell)
    assert rec["runs"] == 7 and sorted(rec["runs_status"], key=int) == [str(r) for r in range(7)]
    assert len(list(cell.glob("run_*.mcap"))) == 7


def test_a_directory_of_another_config_is_refused_untouched(tmp_path, session):
    cell = tmp_path / "cell"
    run_cell(make_config(tmp_path, runs=4), cell, session=session)
    snapshot = {p.name: identity(p) for p in cell.iterdir()}
    other = make_config(tmp_path, runs=4, planner={"name": "lsla", "l": 1, "m": 5})
    with pytest.raises(CellConflict, match="holds runs of a different configuration"):
        run_cell(other, cell, session=session)
    assert {p.name: identity(p) for p in cell.iterdir()} == snapshot

    # the runner settings, runs and out are not part of the identity of the results
    same = make_config(tmp_path / "elsewhere", runs=4, workers=1, batch_size=5)
    assert run_cell(same, cell, session=session).kept == 4

    orphan = tmp_path / "orphan"
    orphan.mkdir()
    (orphan / run_file_name(0)).write_bytes((cell / run_file_name(0)).read_bytes())
    with pytest.raises(CellConflict, match="no cell.json"):
        run_cell(make_config(tmp_path, runs=4), orphan, session=session)
    (orphan / "cell.json").write_text("{not json")
    with pytest.raises(CellConflict, match="unreadable"):
        run_cell(make_config(tmp_path, runs=4), orphan, session=session)


def test_a_cell_of_other_code_is_refused_untouched(tmp_path, session):
    cfg = make_config(tmp_path, runs=5)
    cell = tmp_path / "cell"
    run_cell(make_config(tmp_path, runs=4), cell, session=session)
    rec = record(cell)
    rec["code"] = dict(rec["code"], code_hash="ab" * 32, git_commit=None)
    write_json_atomic(cell / "cell.json", rec)
    snapshot = {p.name: (identity(p), p.read_bytes()) for p in cell.iterdir()}
    with pytest.raises(CodeChanged) as err:
        run_cell(cfg, cell, session=session)
    msg = str(err.value)
    assert msg.startswith(f"{cell}: computed by code abababababab, this is code "
                          f"{code_hash()[:12]}") and "--recompute" in msg
    assert {p.name: (identity(p), p.read_bytes()) for p in cell.iterdir()} == snapshot
    # a record of before code versions were recorded names no version: refused too
    del rec["code"]
    write_json_atomic(cell / "cell.json", rec)
    with pytest.raises(CodeChanged, match="computed by unknown code"):
        run_cell(cfg, cell, session=session)


def test_filter_faults_are_recorded_with_their_logs(tmp_path, session):
    # beta = -5 makes the central covariance weight negative: the filter covariance of
    # some runs stops being positive definite within a few steps (simulate reports it)
    cfg = make_config(tmp_path, runs=4, planner={"name": "straight"}, estimator={"beta": -5.0})
    direct = simulate(build_scenario(cfg), build_planner(cfg), build_estimator(cfg), 0, range(4))
    bad = [r for r in range(4) if direct.error[r] is not None]
    assert 0 < len(bad) < 4  # the premise of the test
    failed_before = session.failed
    cell = tmp_path / "cell"
    result = run_cell(cfg, cell, session=session)
    assert sorted(result.errors) == bad and session.failed - failed_before == len(bad)
    rec = record(cell)
    for r in range(4):
        st = rec["runs_status"][str(r)]
        log = read_run(cell / run_file_name(r))
        if r in bad:
            assert core(st) == {"status": "failed", "file": run_file_name(r), "error": direct.error[r]}
            assert (log.status, log.error, log.failed_step) == ("failed", direct.error[r],
                                                                direct.failed_step[r])
        else:
            assert st["status"] == "ok" and log.status == "ok"


def test_raised_and_dead_worker_runs_fail_alone_and_are_redone(tmp_path, monkeypatch):
    cfg = make_config(tmp_path, runs=6, workers=2, batch_size=2)
    cell = tmp_path / "cell"
    monkeypatch.setenv(FAULT_ENV, "raise@1,exit@4")  # workers inherit it when spawned
    with Session() as s:
        result = run_cell(cfg, cell, session=s)
    assert sorted(result.errors) == [1, 4, 5] and s.failed == 3
    rec = record(cell)["runs_status"]
    assert rec["1"]["status"] == "failed" and rec["1"]["file"] is None
    assert rec["1"]["error"].startswith(f"RuntimeError: injected fault in run 1 ({FAULT_ENV})")
    for r in (4, 5):  # the batch whose worker died
        assert rec[str(r)] == {"status": "failed", "file": None, "error":
                               "worker process died while simulating runs 4-5 (BrokenProcessPool)"}
    # run 0 shares run 1's batch and run 2-3 may have shared the pool with the dead worker
    assert [r for r in range(6) if rec[str(r)]["status"] == "ok"] == [0, 2, 3]
    assert sorted(p.name for p in cell.glob("run_*")) == [run_file_name(r) for r in (0, 2, 3)]

    before = {r: identity(cell / run_file_name(r)) for r in (0, 2, 3)}
    monkeypatch.delenv(FAULT_ENV)
    with Session() as s:
        result = run_cell(cfg, cell, session=s)
    assert (result.ok, result.failed, result.kept, result.computed) == (6, 0, 3, 3)
    assert all(identity(cell / run_file_name(r)) == before[r] for r in (0, 2, 3))


# ---------------------------------------------------------------------------- progress

class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_log_lines_count_runs_per_cell_and_sweep():
    out = io.StringIO()
    p = Progress("auto", 0.0, sweep_runs=10, sweep_cells=2, stream=out)
    assert p.mode == "log"  # not a terminal
    p.start_cell("planner.m=3", 5, 2)   # 2 runs kept from an earlier session
    p.advance(2, 0)
    p.advance(0, 1)
    p.end_cell()
    p.start_cell("planner.m=5", 5, 0)
    p.advance(5, 0)
    p.end_cell()
    p.close()
    lines = out.getvalue().splitlines()
    assert all(line.startswith("aoa-run: cell ") for line in lines)
    assert "cell 1/2 planner.m=3: 4/5 runs (0 failed)" in lines[0]
    assert "sweep 4/10 runs" in lines[0]
    assert "5/5 runs (1 failed)" in lines[1] and "sweep 5/10 runs" in lines[1]
    assert "cell 2/2 planner.m=5: 5/5 runs (0 failed)" in lines[-1]
    assert "sweep 10/10 runs, ETA 0:00:00" in lines[-1]


def test_progress_bar_on_a_terminal():
    out = _Tty()
    p = Progress("auto", 10.0, sweep_runs=8, sweep_cells=2, stream=out)
    assert p.mode == "bar"
    p.start_cell("c", 4, 1)
    assert "cell 1/2 c:  25%" in out.getvalue() and "1/4" in out.getvalue()
    p.advance(2, 1)
    assert (p._bar.n, p._bar.total, p._sweep_bar.n, p._sweep_bar.total) == (4, 4, 4, 8)
    p.end_cell()
    p.start_cell("d", 4, 0)
    p.advance(4, 0)
    assert (p._bar.n, p._sweep_bar.n) == (4, 8)
    p.end_cell()
    p.close()
    assert "sweep" in out.getvalue()
    none = io.StringIO()
    q = Progress("none", stream=none)
    q.start_cell("c", 2, 0)
    q.advance(2, 0)
    q.end_cell()
    assert none.getvalue() == ""
    with pytest.raises(ValueError, match="runner.progress"):
        Progress("fancy")
