"""Killed sweeps: SIGKILL of the whole ``aoa-run`` process group, then the same command.

The sweep is the suite's tiny one (scenario s1 at 20 s, LSLA l=1, m = 3 and 4, 6 runs per
cell). Oracles: the uninterrupted sweep (``reference_sweep``) — after resuming, every run's
step messages (``pipeline.log_reader.step_messages_equal``) and every cell's ``metrics.json``
(``aoa-analyze``, timing fields aside) equal it; the cell records (sessions' kept/computed
counts add up to each run computed once, plus the runs that were in flight at the kill);
file identities (inode, mtime, size) of the runs that were complete at the kill.

Kill points and how deterministic they are:

- *during a run*: ``hang@i`` freezes the worker that takes run i before it simulates; the
  kill comes once every other run of the cell is recorded ``ok``, so the state at the kill
  is exactly known (run i in flight, nothing of it written);
- *between runs*: one worker, ``hang@3``: runs 0-2 recorded, nothing else started;
- *after files were renamed, before they were recorded*: ``hangafter@2`` stops the one
  worker of a whole-cell batch once run 2's file has its final name (cell.json records
  none of runs 0-2); the resume keeps those three and computes the rest;
- *in the second cell of the sweep, killed twice*: a first kill in cell 1 (``hang@5``),
  a resume that is killed in cell 2 (``hang@2``), a final resume;
- *while a file is being written or renamed*: no hook can stop a process between
  ``os.replace`` and the next instruction, so the on-disk states such a kill leaves are
  built exactly (a truncated ``run_0003.mcap.part``, a complete ``run_0005.mcap.part`` not yet
  renamed, a complete ``run_0004.mcap`` renamed but not yet recorded in ``cell.json``, a
  half-written ``cell.json.part``) on top of a real killed sweep;
- *anywhere* (soak only): kills at random times with random worker/batch settings until
  the sweep completes.
"""
from __future__ import annotations

import random
import shutil

import pytest

from pipeline.execution import FAULT_ENV
from pipeline.log_format import iter_run_files, run_file_name

from ._util import (CELL_NAMES, RUNS, SWEEP, aoa_run, analyze, clean_env, identities,
                    identity, kill_group, metrics, metrics_core, ok_runs, read_record,
                    record, same_runs, start_aoa_run, wait_until)

FAULT_CLASS = "killed sweeps"


def cells_of(out):
    return {m: out / name for m, name in CELL_NAMES.items()}


def kill_when(out, args, fault, predicate, what):
    """Start the sweep with ``fault``, SIGKILL its process group once ``predicate(cells)``."""
    cells = cells_of(out)
    proc = start_aoa_run(*SWEEP, *args, "runner.progress=none", f"out={out}", cwd=out.parent,
                         env=clean_env(**{FAULT_ENV: fault}))
    try:
        wait_until(proc, lambda: predicate(cells), what)
    finally:
        kill_group(proc)
    return cells


def assert_matches_reference(out, reference_sweep):
    """Every run and every cell's metrics equal the uninterrupted sweep's."""
    _, ref_cells, ref_metrics = reference_sweep
    for m, cell in cells_of(out).items():
        assert sorted(p.name for p in cell.glob("*.part")) == []
        assert [p.name for p in iter_run_files(cell)] == [run_file_name(r) for r in range(RUNS)]
        assert same_runs(cell, ref_cells[m]) == []
        rec = record(cell)
        assert rec["finished"] is not None
        assert all(st["status"] == "ok" for st in rec["runs_status"].values())
    code, _, err = analyze(out)
    assert code == 0, err
    for m, cell in cells_of(out).items():
        assert metrics_core(metrics(cell)) == metrics_core(ref_metrics[m])


def sessions(cell):
    return [(s["kept"], s["computed"], s["failed"]) for s in record(cell)["sessions"]]


def resume(out, *args):
    res = aoa_run(*SWEEP, *args, "runner.progress=none", f"out={out}", cwd=out.parent)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    return res


def resume_keeps_every_file(out, cell, reference_sweep, kept, history, *args):
    """Resume with ``args``: the ``kept`` run files on disk are kept untouched, the rest
    computed; ``sessions(cell) == history``; the sweep equals the uninterrupted one."""
    before = identities(cell)
    assert len(before) == kept
    res = resume(out, *args)
    assert f"{RUNS}/{RUNS} runs ok, 0 failed ({kept} kept, {RUNS - kept} computed)" in res.stdout
    after = identities(cell)
    assert {k: after[k] for k in before} == before
    assert sessions(cell) == history
    assert_matches_reference(out, reference_sweep)


def test_killed_during_a_run(tmp_path, reference_sweep, cases):
    with cases("SIGKILL with run 4 of cell 1 in flight (2 workers, batch 1)"):
        out = tmp_path / "sweep"
        others = [r for r in range(RUNS) if r != 4]
        cells = kill_when(out, ["runner.workers=2", "runner.batch_size=1"], "hang@4",
                          lambda c: ok_runs(c[3]) == others, "every run but 4 recorded")
        assert read_record(cells[3])["finished"] is None
        assert read_record(cells[4]) is None and not cells[4].exists()  # cell 2 not begun
        assert sorted(p.name for p in cells[3].iterdir()) == sorted(
            ["cell.json"] + [run_file_name(r) for r in others])
        before = identities(cells[3])

        res = resume(out, "runner.workers=2", "runner.batch_size=2")  # other runner: fine
        assert f"{RUNS}/{RUNS} runs ok, 0 failed ({RUNS - 1} kept, 1 computed)" in res.stdout
        after = identities(cells[3])
        assert {k: after[k] for k in before} == before  # kept runs untouched
        assert sessions(cells[3]) == [(0, RUNS - 1, 0), (RUNS - 1, 1, 0)]
        assert sessions(cells[4]) == [(0, RUNS, 0)]
        assert_matches_reference(out, reference_sweep)


def test_killed_between_runs(tmp_path, reference_sweep, cases):
    with cases("SIGKILL between runs 2 and 3 of cell 1 (1 worker)"):
        out = tmp_path / "sweep"
        cells = kill_when(out, ["runner.workers=1", "runner.batch_size=1"], "hang@3",
                          lambda c: ok_runs(c[3]) == [0, 1, 2], "runs 0-2 recorded")
        assert sorted(p.name for p in cells[3].iterdir()) == sorted(
            ["cell.json"] + [run_file_name(r) for r in range(3)])
        resume_keeps_every_file(out, cells[3], reference_sweep, 3, [(0, 3, 0), (3, 3, 0)],
                                "runner.workers=2", "runner.batch_size=1")


def test_killed_twice_the_second_time_in_the_second_cell(tmp_path, reference_sweep, cases):
    out = tmp_path / "sweep"
    with cases("SIGKILL in cell 1 (hang@5), resume killed in cell 2 (hang@2), resume"):
        cells = kill_when(out, ["runner.workers=2", "runner.batch_size=1"], "hang@5",
                          lambda c: ok_runs(c[3]) == [0, 1, 2, 3, 4], "cell 1 but run 5")
        first = identities(cells[3])
        # the resume computes run 5 of cell 1 (no hang there now) and hangs in cell 2 at run 2
        kill_when(out, ["runner.workers=2", "runner.batch_size=1"], "hang@2",
                  lambda c: ok_runs(c[4]) == [0, 1, 3, 4, 5], "cell 2 but run 2")
        rec3 = record(cells[3])
        assert rec3["finished"] is not None and sessions(cells[3]) == [(0, 5, 0), (5, 1, 0)]
        assert record(cells[4])["finished"] is None
        second = identities(cells[4])
        res = resume(out, "runner.workers=1", "runner.batch_size=2")
        assert f"{RUNS}/{RUNS} runs ok, 0 failed ({RUNS} kept, 0 computed)" in res.stdout
        assert f"{RUNS}/{RUNS} runs ok, 0 failed (5 kept, 1 computed)" in res.stdout
        assert sessions(cells[3]) == [(0, 5, 0), (5, 1, 0), (6, 0, 0)]
        assert sessions(cells[4]) == [(0, 5, 0), (5, 1, 0)]
        now3, now4 = identities(cells[3]), identities(cells[4])
        assert {k: now3[k] for k in first} == first
        assert {k: now4[k] for k in second} == second
        assert_matches_reference(out, reference_sweep)


def test_killed_after_files_renamed_but_not_recorded(tmp_path, reference_sweep, cases):
    """The worker of a whole-cell batch stops after writing run 2 (``hangafter@2``): runs
    0-2 have their final files, cell.json records none of them; only 3-5 are computed."""
    with cases("SIGKILL with runs 0-2 renamed, none recorded (1 worker, batch 6)"):
        out = tmp_path / "sweep"
        cells = kill_when(out, ["runner.workers=1", f"runner.batch_size={RUNS}"],
                          "hangafter@2", lambda c: (c[3] / run_file_name(2)).exists(),
                          "run 2's file renamed")
        assert ok_runs(cells[3]) == []
        assert sorted(p.name for p in cells[3].glob("run_*")) == [run_file_name(r)
                                                                 for r in range(3)]
        resume_keeps_every_file(out, cells[3], reference_sweep, 3, [(0, 0, 0), (3, 3, 0)],
                                "runner.workers=2", "runner.batch_size=2")


def test_kill_inside_a_write_or_rename(tmp_path, reference_sweep, cases):
    """What a kill inside ``write_run`` / ``write_json_atomic`` leaves, on a real killed sweep."""
    _, ref_cells, ref_metrics = reference_sweep
    out = tmp_path / "sweep"
    with cases("kill mid-write of run_0003.mcap.part, after fsync of run_0005.mcap.part, "
               "after rename of run_0004.mcap, mid-write of cell.json.part"):
        cells = kill_when(out, ["runner.workers=1", "runner.batch_size=1"], "hang@3",
                          lambda c: ok_runs(c[3]) == [0, 1, 2], "runs 0-2 recorded")
        cell, ref = cells[3], ref_cells[3]
        whole3 = (ref / run_file_name(3)).read_bytes()
        (cell / "run_0003.mcap.part").write_bytes(whole3[: len(whole3) // 3])
        shutil.copyfile(ref / run_file_name(4), cell / run_file_name(4))  # renamed, unrecorded
        shutil.copyfile(ref / run_file_name(5), cell / "run_0005.mcap.part")  # complete .part
        text = (cell / "cell.json").read_text()
        (cell / "cell.json.part").write_text(text[: len(text) // 2])
        kept = identities(cell)
        assert read_record(cell)["runs_status"]["4"]["status"] == "pending"

        # a *.part file is never read as a run: not by the analysis...
        assert [p.name for p in iter_run_files(cell)] == [run_file_name(r) for r in (0, 1, 2, 4)]
        code, stdout, err = analyze(cell)
        assert code == 0, err
        got = metrics(cell)
        assert got["runs_used"] == 4 and ".part" not in stdout + err
        assert {p["file"] for p in got["damaged_files"]} == {run_file_name(3), run_file_name(5)}
        assert all(p["kind"] == "missing" for p in got["damaged_files"])
        # ... nor by aoa-view
        from analysis.rerun_view import main as view_main

        from ._util import run_main
        code, _, err = run_main(view_main, [cell, "--save", tmp_path / "v.rrd"])
        assert code == 0 and "(4 run(s)" in err and ".part" not in err

        res = resume(out, "runner.workers=2", "runner.batch_size=1")
        assert f"{RUNS}/{RUNS} runs ok, 0 failed (4 kept, 2 computed)" in res.stdout
        now = identities(cell)
        # run 4 reached its final name before the kill and reads back intact with this
        # cell's config, code, seed and run index: kept although cell.json says pending
        for r in (0, 1, 2, 4):
            assert now[run_file_name(r)] == kept[run_file_name(r)]
        assert sessions(cell) == [(0, 3, 0), (4, 2, 0)]
        assert_matches_reference(out, reference_sweep)


@pytest.mark.soak
@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_soak_random_kills_until_done(tmp_path, reference_sweep, cases, seed):
    """Kill at random moments (random workers and batch sizes) until the sweep completes."""
    rng = random.Random(seed)
    out = tmp_path / "sweep"
    cells = cells_of(out)
    for attempt in range(30):
        args = [f"runner.workers={rng.choice([1, 2])}", f"runner.batch_size={rng.choice([1, 2, 3])}"]
        with cases(f"random kill seed={seed} attempt={attempt} {' '.join(args)}"):
            before = {m: (ok_runs(c), identities(c)) for m, c in cells.items()}
            proc = start_aoa_run(*SWEEP, *args, "runner.progress=none", f"out={out}",
                                 cwd=tmp_path, env=clean_env())
            delay = rng.uniform(0.3, 4.0)
            try:
                proc.wait(timeout=delay)
            except Exception:  # noqa: BLE001 - still running: kill it now
                pass
            finished = proc.poll() is not None
            kill_group(proc)
            for m, cell in cells.items():
                oks, ids = before[m]
                now = identities(cell) if cell.exists() else {}
                # a run complete before this attempt is never rewritten
                for r in oks:
                    assert now[run_file_name(r)] == ids[run_file_name(r)]
            if finished and proc.returncode == 0:
                break
    else:
        pytest.fail("the sweep did not complete in 30 attempts")
    with cases(f"random kills seed={seed}: final state equals the uninterrupted sweep"):
        for cell in cells.values():
            recs = record(cell)["sessions"]
            assert recs[-1]["kept"] + recs[-1]["computed"] == RUNS
        assert_matches_reference(out, reference_sweep)
