"""Every bad input becomes one ConfigError naming the key, before anything runs or is written.

Cases go through :func:`pipeline.precheck.precheck` (the path ``aoa-run`` takes) and
:func:`pipeline.schema.resolve`; a handful also go through the real console script
``aoa-run`` as subprocesses.
"""
from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import precheck as P
from pipeline import schema as S

REPO = Path(__file__).resolve().parent.parent
AOA_RUN = Path(sys.executable).parent / "aoa-run"

# (argv, key, a fragment of the rule)
CASES = [
    # unknown keys, unknown group options, wrong types (Hydra/OmegaConf errors translated)
    (["scenario.foo=1"], "scenario.foo", "unknown key"),
    (["+scenario.foo=1"], "scenario.foo", "unknown key"),
    (["+foo=1"], "foo", "unknown key"),
    (["planner=straight", "planner.l=3"], "planner.l", "unknown key"),
    (["planner=nope"], "planner", "unknown option 'nope'"),
    (["scenario=s9"], "scenario", "unknown option 's9'"),
    (["experiment=nope"], "experiment", "unknown option 'nope'"),
    (["planner.l=abc"], "planner.l", "must be an integer (got 'abc')"),
    (["planner.l=1.5"], "planner.l", "must be an integer"),
    (["runs=many"], "runs", "must be an integer"),
    (["scenario.T=fast"], "scenario.T", "must be a number"),
    (["estimator.redraw=maybe"], "estimator.redraw", "must be a boolean"),
    (["planner.objective=foo"], "planner.objective", "must be one of posterior, predicted, trace, logdet"),
    (["planner.branch=root"], "planner.branch", "must be one of all, leaf"),
    (["scenario.beacons.kind=mobile"], "scenario.beacons.kind", "must be one of random_waypoint, stationary"),
    (["runner.kind=slurm"], "runner.kind", "must be one of local, dask"),
    (["runner.progress=loud"], "runner.progress", "must be one of auto, bar, log, none"),
    (["scenario.loss=5"], "scenario.loss", "must be a list"),
    (["scenario.beacons=null"], "scenario.beacons", "must not be null"),
    (["scenario.loss=[{beacon:0}]"], "scenario.loss[0].time", "missing"),
    (["planner.name=rig"], "planner.name", "selected planner is 'lsla'"),
    (["+planner._target_=os.system"], "planner._target_", "_target_ is not allowed"),
    (["out=${nope}"], "out", "cannot resolve interpolation"),
    (["planner.l=[1,"], "planner.l", "cannot parse override"),
    (["planner.l=1,2"], "planner.l", "add -m (--multirun)"),
    (["--bogus"], "argv", "unrecognized arguments"),
    # ranges
    (["planner.l=0"], "planner.l", "must be >= 1 (got 0)"),
    (["planner.m=1"], "planner.m", "must be >= 2 (got 1)"),
    (["runs=3"], "runs", "must be >= 4 (got 3)"),
    (["seed=-1"], "seed", "must be >= 0"),
    (["scenario.T=0"], "scenario.T", "must be > 0 (got 0.0)"),
    (["scenario.V=-0.03"], "scenario.V", "must be > 0"),
    (["scenario.omega_max=0"], "scenario.omega_max", "must be > 0"),
    (["scenario.sigma2_min=0"], "scenario.sigma2_min", "must be > 0"),
    (["scenario.duration=0"], "scenario.duration", "must be > 0"),
    (["scenario.duration=-5"], "scenario.duration", "must be > 0"),
    (["scenario.T=inf"], "scenario.T", "must be finite"),
    (["scenario.sigma2=-1e-6"], "scenario.sigma2", "must be >= 0"),
    (["scenario.q=[1e-4,-1e-4,1e-4]"], "scenario.q[1]", "must be >= 0"),
    (["scenario.q=[1e-4,1e-4]"], "scenario.q", "must have 3 entries"),
    (["scenario.d_min=-0.1"], "scenario.d_min", "must be >= 0"),
    (["scenario.x0=[0,0]"], "scenario.x0", "must have 3 entries"),
    (["scenario.x0=[0,nan,0]"], "scenario.x0[1]", "must be finite"),
    (["scenario.P0=[2.25,0,0.0076]"], "scenario.P0[1]", "positive definite"),
    (["scenario.P0=[2.25,2.25,-1]"], "scenario.P0[2]", "positive definite"),
    (["scenario.duration=500.5"], "scenario.duration", "multiple of scenario.T"),
    (["scenario.T=0.3"], "scenario.duration", "multiple of scenario.T"),
    (["scenario.T=1e-4"], "scenario.duration", "at most 1e+06"),
    (["scenario.beacons.area=1e-9"], "scenario.beacons.area", "more than once per step"),
    (["scenario.window_s=0"], "scenario.window_s", "must be > 0"),
    (["scenario.window_s=501"], "scenario.window_s", "<= scenario.duration"),
    (["scenario=s4", "scenario.beacons.positions=[[0,0],[nan,1],[2,2]]"],
     "scenario.beacons.positions[1]", "must be finite"),
    (["scenario=s4", "scenario.beacons.positions=[[0,0],[1,inf],[2,2]]"],
     "scenario.beacons.positions[1]", "must be finite"),
    (["scenario=s4", "scenario.beacons.positions=[[0,0],[2,2],[0,0]]"],
     "scenario.beacons.positions[2]", "duplicates beacon 0"),
    (["scenario=s4", "scenario.beacons.positions=[[0,0],[1],[2,2]]"],
     "scenario.beacons.positions[1]", "must have 2 entries"),
    (["scenario=s4", "scenario.beacons.count=4"], "scenario.beacons.count",
     "is not a parameter of stationary beacons"),
    (["scenario=s4", "scenario.beacons.positions=null"], "scenario.beacons.positions",
     "stationary beacons need positions"),
    (["scenario.beacons.positions=[[0,0],[1,1],[2,2]]"], "scenario.beacons.positions",
     "is not a parameter of random_waypoint beacons"),
    (["scenario.beacons.count=0"], "scenario.beacons.count", "must be >= 1"),
    (["scenario.beacons.area=0"], "scenario.beacons.area", "must be > 0"),
    (["scenario=s3b", "scenario.beacons.count=1"], "scenario.loss[1].beacon",
     "beacon index out of range"),
    (["scenario.loss=[{beacon:-1,time:10}]"], "scenario.loss[0].beacon", "out of range"),
    (["scenario.loss=[{beacon:0,time:10},{beacon:0,time:20}]"], "scenario.loss[1].beacon",
     "already lost"),
    (["scenario=s3a", "scenario.loss.0.time=600"], "scenario.loss[0].time",
     "must be in [0, scenario.duration = 500.0] (got 600.0)"),
    (["scenario=s3a", "scenario.loss.0.time=-1"], "scenario.loss[0].time", "must be in [0"),
    (["planner=rig", "planner.n_samples=0"], "planner.n_samples", "must be >= 1"),
    (["planner=rig", "planner.r_near=0"], "planner.r_near", "must be > 0"),
    (["planner=rig", "planner.step=-1"], "planner.step", "must be > 0"),
    (["planner=rig", "planner.step=0.01"], "planner.step", "V*T"),
    (["planner=rig", "planner.budget=0"], "planner.budget", "must be > 0"),
    (["planner=rig", "planner.prune_radius=-1"], "planner.prune_radius", "must be >= 0"),
    (["planner=rig", "planner.replan_every=0"], "planner.replan_every", "must be >= 1"),
    (["planner=rig", "planner.bounds=[1,0,0,1]"], "planner.bounds", "xmin < xmax"),
    (["planner=rig", "planner.bounds=[0,1,0]"], "planner.bounds", "must have 4 entries"),
    (["estimator.alpha=0"], "estimator.alpha", "must be > 0"),
    (["estimator.alpha=-1"], "estimator.alpha", "must be > 0"),
    (["estimator.kappa=-3"], "estimator.kappa", "must be > -3"),
    (["estimator.beta=nan"], "estimator.beta", "must be finite"),
    (["runner.workers=0"], "runner.workers", "must be >= 1"),
    (["runner.batch_size=0"], "runner.batch_size", "must be >= 1"),
    (["runner.log_every_s=0"], "runner.log_every_s", "must be > 0"),
    (["out="], "out", "non-empty"),
    # a bad cell inside a sweep
    (["-m", "experiment=table2_3", "planner.l=0,1"], "planner.l", "must be >= 1 (got 0)"),
    (["-m", "experiment=table2_3", "planner.m=7,1"], "planner.m", "must be >= 2 (got 1)"),
    (["-m", "planner=lsla,straight", "planner.l=2"], "planner.l", "unknown key"),
]


@pytest.mark.parametrize("argv,key,rule", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_precheck_names_the_key(argv, key, rule):
    with pytest.raises(S.ConfigError) as info:
        P.precheck(argv)
    err = info.value
    assert err.key == key, str(err)
    assert rule in err.rule, str(err)
    assert str(err) == f"{err.key}: {err.rule}" and "\n" not in str(err)
    assert isinstance(err, ValueError)


def test_bad_sweep_cell_is_reported_with_its_overrides():
    with pytest.raises(S.ConfigError) as info:
        P.precheck(["-m", "experiment=table2_3", "planner.m=3,4,1"])
    assert "planner.m=1" in info.value.overrides and "planner.l=1" in info.value.overrides


def test_config_error_format_and_pickling():
    err = S.ConfigError("planner.l", "must be >= 1\n(got 0)")
    assert str(err) == "planner.l: must be >= 1 (got 0)"
    back = pickle.loads(pickle.dumps(err))
    assert (back.key, back.rule, str(back)) == (err.key, err.rule, str(err))


# --- resolve on plain data (e.g. a config read back from cell.json) ----------------------

@pytest.fixture(scope="module")
def good():
    return P.precheck([])[0]


def edited(config, path, value):
    config = json.loads(json.dumps(config))
    node = config
    parts = path.split(".")
    for part in parts[:-1]:
        node = node[part]
    if value is KeyError:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return config


@pytest.mark.parametrize("path,value,key,rule", [
    ("planner.l", 0, "planner.l", "must be >= 1"),
    ("planner.name", "dijkstra", "planner.name", "unknown planner 'dijkstra'"),
    ("planner._target_", "os.system", "planner._target_", "not allowed"),
    ("scenario.beacons._target_", "os.system", "scenario.beacons._target_", "not allowed"),
    ("scenario.extra", 1, "scenario.extra", "unknown key"),
    ("bogus", 1, "bogus", "unknown key"),
    ("runs", "ten", "runs", "must be an integer"),
    ("scenario.beacons.kind", "mobile", "scenario.beacons.kind", "must be one of"),
    ("planner", None, "planner", "must be a planner config"),
    ("scenario.P0", [1.0, 1.0, 0.0], "scenario.P0[2]", "positive definite"),
])
def test_resolve_plain_data(good, path, value, key, rule):
    with pytest.raises(S.ConfigError) as info:
        S.resolve(edited(good, path, value))
    assert info.value.key == key and rule in info.value.rule, str(info.value)


def test_resolve_fills_defaults_of_missing_keys(good):
    """A stored config without a key that has a schema default resolves with the default."""
    assert S.resolve(edited(good, "runner.progress", KeyError)) == good


def test_target_in_a_config_file_is_rejected(tmp_path):
    """A planner file from --config-dir naming code to import is refused, not instantiated."""
    (tmp_path / "planner").mkdir()
    (tmp_path / "planner" / "evil.yaml").write_text("name: lsla\n_target_: os.system\n")
    with pytest.raises(S.ConfigError) as info:
        P.precheck(["--config-dir", str(tmp_path), "planner=evil"])
    assert info.value.key == "planner._target_"


# --- through the real console script ---------------------------------------------------

SCRIPT_CASES = [
    (["scenario.foo=1"], "scenario.foo"),
    (["planner=nope"], "planner"),
    (["planner.l=abc"], "planner.l"),
    (["planner.l=0"], "planner.l"),
    (["-m", "experiment=table2_3", "planner.m=3,1"], "planner.m"),
    (["scenario=s3a", "scenario.loss.0.time=900"], "scenario.loss[0].time"),
]


@pytest.mark.skipif(not (REPO / "pipeline" / "app.py").exists() or not AOA_RUN.exists(),
                    reason="pipeline/app.py or the aoa-run console script is not there yet")
@pytest.mark.parametrize("argv,key", SCRIPT_CASES, ids=[" ".join(c[0]) for c in SCRIPT_CASES])
def test_aoa_run_exits_with_one_line(tmp_path, argv, key):
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    res = subprocess.run([str(AOA_RUN), *argv, f"out={out}"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"aoa-run: error: {key}: "), lines[0]
    assert "Traceback" not in res.stderr + res.stdout
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written in cwd either
