"""The RIG study's machinery (docs/REPRODUCTION.md "RIG study"): ``aoa-run`` with Hydra's
optuna sweeper end to end (pipeline/tune.py), and the study's experiment files."""
from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import pytest

from pipeline import precheck as P
from pipeline.schema import ConfigError
from pipeline.tune import Study, edge_cells, resume_overrides
from tests.test_pipeline_e2e import aoa_run

# A tiny study: 20 s of scenario 2, 4 runs per trial (the fewest with an actual objective),
# 3 samples per RIG replan.
TINY = ["-m", "experiment=rig_optuna", "runs=4", "scenario.duration=20", "scenario.window_s=10",
        "planner.n_samples=3", "runner.workers=1"]


def trials_in_db(db: Path) -> list[tuple[int, str, float | None, dict]]:
    """(number, state, value, params) of every trial, read from the SQLite file with the
    standard library (optuna's own schema: trials, trial_values, trial_params)."""
    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT t.trial_id, t.number, t.state, v.value FROM trials t "
                           "LEFT JOIN trial_values v ON v.trial_id = t.trial_id "
                           "ORDER BY t.number").fetchall()
        out = []
        for trial_id, number, state, value in rows:
            params = dict(con.execute("SELECT param_name, param_value FROM trial_params "
                                      "WHERE trial_id = ?", (trial_id,)).fetchall())
            out.append((number, state, value, params))
    return out


def cells_by_overrides(root: Path) -> dict[frozenset, Path]:
    """Each trial cell under ``root`` keyed by its swept planner overrides (from cell.json)."""
    cells = {}
    for rec in root.glob("*/cell.json"):
        overrides = json.loads(rec.read_text())["overrides"]
        cells[frozenset(o for o in overrides if o.startswith("planner.")
                        and not o.startswith("planner.n_samples="))] = rec.parent
    return cells


def as_override(name: str, internal: float) -> str:
    # optuna stores a float's value as is and an int distribution's as a float
    return f"{name}={int(internal)}" if name == "planner.replan_every" else f"{name}={internal!r}"


def test_optuna_study_runs_stores_and_resumes(tmp_path):
    out = tmp_path / "study"
    first = aoa_run(*TINY, "hydra.sweeper.n_trials=2", f"out={out}", cwd=tmp_path, timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "0 of 2 trials done, 2 to run" in first.stdout
    db = out / "optuna.db"
    trials = trials_in_db(db)
    assert [(n, s) for n, s, _, _ in trials] == [(0, "COMPLETE"), (1, "COMPLETE")]
    cells = cells_by_overrides(out)
    assert len(cells) == 2
    for _, _, value, params in trials:
        assert set(params) == {"planner.step", "planner.budget", "planner.around_vehicle",
                               "planner.replan_every", "planner.prune_radius"}
        cell = cells[frozenset(as_override(k, v) for k, v in params.items())]
        metrics = json.loads((cell / "metrics.json").read_text())
        assert metrics["runs_used"] == 4
        assert value == math.log10(metrics["avg_objective"])
        lo, hi = 1.0, 8.0
        assert lo <= params["planner.around_vehicle"] <= hi
    best = min(v for _, _, v, _ in trials)
    assert f"best_value: {best!r}" in (out / "optimization_results.yaml").read_text()

    # The same command again: the study is complete, nothing runs, nothing is added.
    again = aoa_run(*TINY, "hydra.sweeper.n_trials=2", f"out={out}", cwd=tmp_path, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "2 of 2 trials done, 0 to run" in again.stdout
    assert trials_in_db(db) == trials

    # One trial more: exactly one new trial, at parameters the study has not tried (the
    # sampler is reseeded, so it does not draw the first session's startup points again).
    more = aoa_run(*TINY, "hydra.sweeper.n_trials=3", f"out={out}", cwd=tmp_path, timeout=600)
    assert more.returncode == 0, more.stderr[-3000:]
    assert "2 of 3 trials done, 1 to run" in more.stdout
    after = trials_in_db(db)
    assert after[:2] == trials and len(after) == 3 and after[2][1] == "COMPLETE"
    assert after[2][3] not in [p for _, _, _, p in trials]
    assert len(cells_by_overrides(out)) == 3


def test_resume_overrides_count_completed_trials_only(tmp_path):
    optuna = pytest.importorskip("optuna")  # the tune extra; installed by make venv
    storage = f"sqlite:///{tmp_path}/s.db"
    study = optuna.create_study(study_name="s", storage=storage)
    for x in (1.0, 2.0):
        t = study.ask()
        study.tell(t, x)
    study.ask()  # an interrupted trial: RUNNING, does not count
    t = study.ask()
    study.tell(t, state=optuna.trial.TrialState.FAIL)
    assert resume_overrides(Study(storage, "s", 5, seed=7)) == [
        "hydra.sweeper.n_trials=3", "hydra.sweeper.sampler.seed=9"]
    assert resume_overrides(Study(storage, "s", 1)) == ["hydra.sweeper.n_trials=0"]
    fresh = tmp_path / "new" / "dir" / "f.db"
    assert resume_overrides(Study(f"sqlite:///{fresh}", "s", 4, seed=0)) == [
        "hydra.sweeper.n_trials=4", "hydra.sweeper.sampler.seed=0"]
    assert fresh.parent.is_dir() and not fresh.exists()


def test_edge_cells_cover_every_range_end():
    from hydra.core.override_parser.overrides_parser import OverridesParser

    swept = OverridesParser.create().parse_overrides(
        ["a=interval(0.5, 4.0)", "b=choice(1, 2, 3)", "c=int(interval(5, 100))", "d=7",
         "a=interval(0.5, 2.0)"])
    assert edge_cells(swept) == [
        ["a=0.5", "b=1", "c=5", "d=7"],
        ["a=2.0", "b=1", "c=5", "d=7"],
        ["a=0.5", "b=2", "c=5", "d=7"],
        ["a=0.5", "b=3", "c=5", "d=7"],
        ["a=0.5", "b=1", "c=100", "d=7"],
    ]


def test_precheck_of_the_optuna_experiment():
    cells = P.precheck_cells(["-m", "experiment=rig_optuna"])
    assert len(cells) == 6 and all(c.directory is None for c in cells)
    assert cells[0].study == Study("sqlite:///results/rig_optuna/optuna.db", "rig_optuna", 12, 0)
    steps = sorted({c.config["planner"]["step"] for c in cells})
    assert steps == [0.5, 4.0]
    assert {c.config["planner"]["r_near"] for c in cells} == {10.0}


@pytest.mark.parametrize("override, key", [
    # a range end the planner refuses fails before anything runs
    # (on the command line, a range replaces the experiment's over the same key)
    ("planner.step=interval(0.001, 1.0)", "planner.step"),
    ("planner.around_vehicle=interval(-1.0, 1.0)", "planner.around_vehicle"),
    # code named by a config
    ("hydra.sweeper.custom_search_space=os.system", "hydra.sweeper.custom_search_space"),
    ("hydra.sweeper.sampler._target_=os.system", "hydra.sweeper.sampler._target_"),
    # no storage: the study would not resume
    ("hydra.sweeper.storage=null", "hydra.sweeper.storage"),
])
def test_precheck_refuses(override, key):
    with pytest.raises(ConfigError) as err:
        P.precheck_cells(["-m", "experiment=rig_optuna", override])
    assert err.value.key == key


def test_refused_study_writes_nothing(tmp_path):
    out = tmp_path / "study"
    res = aoa_run(*TINY, "planner.step=interval(0.001, 1.0)", f"out={out}",
                  cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.startswith("aoa-run: error: planner.step: ")
    assert not out.exists()
