"""The Slurm path, tested locally: a two-cell sweep through Hydra's submitit launcher.

``hydra/launcher=submitit_local`` is the same plugin (``hydra-submitit-launcher``, the
``slurm`` extra that ``make venv`` installs) and the same job code as
``hydra/launcher=slurm`` (conf/hydra/launcher/slurm.yaml), with submitit's local executor
in place of sbatch: every cell is a separate job process that unpickles the Hydra task and
runs the cell with its own pool, as on a cluster node. Oracles: the same sweep through
Hydra's basic launcher (every run's step messages equal), the cell records, and a resume
of the submitit cells (what a requeued job does) that keeps every run.
"""
from __future__ import annotations

from pipeline.log_format import iter_run_files, run_file_name
from pipeline.log_reader import read_run
from pipeline.precheck import precheck_cells
from pipeline.provenance import code_hash

from .reliability._util import TINY, aoa_run, record, same_runs

RUNS = 4  # the fewest runs a config accepts (pipeline.schema.MIN_RUNS)
SWEEP = ["-m", *TINY, "planner.m=3,4", f"runs={RUNS}", "runner.workers=1",
         "runner.progress=none"]
NAMES = [f"planner.l=1,planner.m={m},scenario.duration=20,scenario.window_s=10" for m in (3, 4)]


def test_the_slurm_launcher_config_passes_the_precheck():
    import hydra_plugins.hydra_submitit_launcher  # noqa: F401 - the slurm extra is installed

    for launcher in ("submitit_local", "slurm"):
        cells = precheck_cells([*SWEEP, f"hydra/launcher={launcher}", "out=/shared/sweep"])
        assert [c.directory for c in cells] == [f"/shared/sweep/{n}" for n in NAMES]


def test_a_sweep_through_submitit_local_equals_the_basic_launcher(tmp_path):
    out, ref = tmp_path / "submitit", tmp_path / "basic"
    res = aoa_run(*SWEEP, "hydra/launcher=submitit_local", f"out={out}", cwd=tmp_path,
                  timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    assert (out / ".submitit").is_dir()  # the jobs ran through submitit
    res = aoa_run(*SWEEP, f"out={ref}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr

    for name in NAMES:
        cell = out / name
        rec = record(cell)
        assert rec["finished"] is not None and rec["code"]["code_hash"] == code_hash()
        assert [(s["kept"], s["computed"], s["failed"]) for s in rec["sessions"]] == [
            (0, RUNS, 0)]
        assert [p.name for p in iter_run_files(cell)] == [run_file_name(r) for r in range(RUNS)]
        for r in range(RUNS):
            log = read_run(cell / run_file_name(r))
            assert (log.status, log.damage, log.run_index) == ("ok", None, r)
            assert log.config == rec["config"]
        assert rec["config_hash"] == record(ref / name)["config_hash"]
        assert same_runs(cell, ref / name, RUNS) == []

    # a requeued job runs the same task on the same cell directory: it resumes the runs
    # the submitit jobs wrote (here through the basic launcher, with one run more)
    res = aoa_run(*SWEEP[:-3], f"runs={RUNS + 1}", *SWEEP[-2:], f"out={out}", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.count(f"{RUNS + 1}/{RUNS + 1} runs ok, 0 failed ({RUNS} kept, "
                            "1 computed)") == 2
