"""The RIG study's machinery (docs/REPRODUCTION.md "RIG study"): ``aoa-run`` driving an Optuna
study end to end (pipeline/tune.py, hydra/sweeper=optuna_study), and the study's experiment
files."""
from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import pytest

from pipeline import precheck as P
from pipeline.schema import ConfigError
from pipeline.tune import (Study, StudyParams, edge_cells, remaining_trials, run_study,
                           search_space)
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


def test_remaining_trials_count_completed_trials_only(tmp_path):
    optuna = pytest.importorskip("optuna")  # the tune extra; installed by make venv
    storage = f"sqlite:///{tmp_path}/s.db"
    study = optuna.create_study(study_name="s", storage=storage)
    for x in (1.0, 2.0):
        t = study.ask()
        study.tell(t, x)
    study.ask()  # an interrupted trial: RUNNING, does not count
    t = study.ask()
    study.tell(t, state=optuna.trial.TrialState.FAIL)
    assert remaining_trials(Study(storage, StudyParams(study_name="s", n_trials=5))) == 3
    assert remaining_trials(Study(storage, StudyParams(study_name="s", n_trials=1))) == 0
    assert remaining_trials(Study(storage, StudyParams(study_name="other", n_trials=4))) == 4
    fresh = tmp_path / "new" / "f.db"
    assert remaining_trials(Study(f"sqlite:///{fresh}", StudyParams(n_trials=4))) == 4
    assert not fresh.parent.exists()  # counting writes nothing


def parsed(lines):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create().parse_overrides(lines)


def test_search_space_maps_hydra_sweeps_to_optuna():
    optuna = pytest.importorskip("optuna")
    d = optuna.distributions
    searched, fixed = search_space(parsed([
        "a=interval(0.5, 4.0)", "b=int(interval(5, 100))", "c=tag(log, interval(0.01, 1.0))",
        "e=range(5, 50, 5)", "f=choice(x, 'y z', 3)", "g=7", "a=interval(1.0, 2.0)",
        "h=range(0.5, 2.0, 0.5)"]))
    assert fixed == {"g": "g=7"}
    assert searched["a"].distribution == d.FloatDistribution(1.0, 2.0)
    assert searched["b"].distribution == d.IntDistribution(5, 100)
    assert searched["c"].distribution == d.FloatDistribution(0.01, 1.0, log=True)
    # Hydra's range excludes its stop: 5, 10, ..., 45
    assert searched["e"].distribution == d.IntDistribution(5, 45, step=5)
    assert searched["f"].distribution == d.CategoricalDistribution(("x", "y z", 3))
    # an override Hydra parses back to the chosen value
    assert [o.value() for o in parsed([searched["f"].override("f", v) for v in ("x", "y z", 3)])
            ] == ["x", "y z", 3]
    assert searched["h"].distribution == d.CategoricalDistribution((0.5, 1.0, 1.5))
    assert searched["b"].override("b", 17) == "b=17"
    assert searched["a"].override("a", 1.25) == "a=1.25"
    with pytest.raises(ConfigError) as err:
        search_space(parsed(["a=interval(2.0, 1.0)"]))
    assert err.value.key == "a"
    with pytest.raises(ConfigError) as err:
        search_space(parsed(["a=1"]))
    assert err.value.key == "hydra.sweeper.params"


def test_run_study_tells_values_resumes_and_stores_failures(tmp_path):
    """run_study against a launch that computes the value of its overrides (a known
    function): each session runs only the trials missing, never asks twice for a point, and
    a failed trial is stored as FAIL and stops the session."""
    optuna = pytest.importorskip("optuna")
    from hydra.core.utils import JobReturn, JobStatus

    swept = parsed(["x=interval(-2.0, 2.0)", "k=choice(1, 2)", "runs=4"])
    launched = []

    def launch(overrides, job):
        launched.append((job, overrides))
        kv = dict(o.split("=", 1) for o in overrides)
        ret = JobReturn(status=JobStatus.COMPLETED)
        ret.return_value = (float(kv["x"]) - 1.0) ** 2 + int(kv["k"])
        return ret

    def study(n):
        return Study(f"sqlite:///{tmp_path / 'optuna.db'}",
                     StudyParams(study_name="q", n_trials=n, seed=3, n_startup_trials=2))

    run_study(study(3), swept, launch, tmp_path)
    assert [j for j, _ in launched] == [0, 1, 2]
    assert all(o[-1] == "runs=4" and len(o) == 3 for _, o in launched)
    run_study(study(3), swept, launch, tmp_path)  # complete: nothing launched
    run_study(study(5), swept, launch, tmp_path)
    assert [j for j, _ in launched] == [0, 1, 2, 3, 4]
    points = [tuple(o[:2]) for _, o in launched]
    assert len(set(points)) == 5
    stored = optuna.load_study(study_name="q", storage=study(5).storage)
    for t, (_, o) in zip(stored.trials, launched):
        kv = dict(s.split("=", 1) for s in o)
        assert t.state.name == "COMPLETE" and t.params == {"x": float(kv["x"]), "k": int(kv["k"])}
        assert t.value == (float(kv["x"]) - 1.0) ** 2 + int(kv["k"])
    best = min(stored.trials, key=lambda t: t.value)
    results = (tmp_path / "optimization_results.yaml").read_text()
    assert f"best_value: {best.value!r}" in results

    def failing(overrides, job):
        ret = JobReturn(status=JobStatus.FAILED)
        ret.return_value = ValueError("no avg_objective")
        return ret

    with pytest.raises(ValueError, match="no avg_objective"):
        run_study(study(7), swept, failing, tmp_path)
    stored = optuna.load_study(study_name="q", storage=study(7).storage)
    assert [t.state.name for t in stored.trials] == ["COMPLETE"] * 5 + ["FAIL"]
    assert remaining_trials(study(7)) == 2

    # the stored study keeps its direction
    other = Study(study(7).storage, StudyParams(study_name="q", n_trials=7, direction="maximize"))
    with pytest.raises(ValueError, match="is to minimize"):
        run_study(other, swept, launch, tmp_path)
    assert len(launched) == 5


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
    assert cells[0].study == Study("sqlite:///results/rig_optuna/optuna.db", StudyParams(
        study_name="rig_optuna", direction="minimize", n_trials=12, sampler="tpe", seed=0,
        n_startup_trials=6))
    steps = sorted({c.config["planner"]["step"] for c in cells})
    assert steps == [0.5, 4.0]
    assert {c.config["planner"]["r_near"] for c in cells} == {10.0}


@pytest.mark.parametrize("override, key", [
    # a range end the planner refuses fails before anything runs
    # (on the command line, a range replaces the experiment's over the same key)
    ("planner.step=interval(0.001, 1.0)", "planner.step"),
    ("planner.around_vehicle=interval(-1.0, 1.0)", "planner.around_vehicle"),
    ("planner.step=interval(4.0, 0.5)", "planner.step"),
    ("planner.replan_every=range(5, 5)", "planner.replan_every"),
    # the study's settings (pipeline.tune.StudyParams)
    ("hydra.sweeper.n_trials=0", "hydra.sweeper.n_trials"),
    ("hydra.sweeper.sampler=cmaes", "hydra.sweeper.sampler"),
    ("hydra.sweeper.direction=up", "hydra.sweeper.direction"),
    ("hydra.sweeper.seed=-1", "hydra.sweeper.seed"),
    # code named by a config: no such key (the sampler is chosen by name)
    ("+hydra.sweeper.custom_search_space=os.system", "hydra.sweeper.custom_search_space"),
    ("hydra.sweeper.sampler._target_=os.system", "hydra.sweeper.sampler"),
    # the study lives in <out>/optuna.db: no other storage
    ("hydra.sweeper.storage=sqlite:///elsewhere.db", "hydra.sweeper.storage"),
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
