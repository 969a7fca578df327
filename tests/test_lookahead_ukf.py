"""``planner.lookahead_ukf``: which UKF parameters the planners' look-ahead runs with.

Every config here is composed and validated by the real Hydra path (:func:`pipeline.precheck.
precheck`) and built by :mod:`pipeline.build`. Oracles: the closed loop with the look-ahead
UKF given explicitly to :func:`aoa_ipp.simulate.simulate` (``lookahead_ukf=``, bypassing the
planner setting), and LSLA built directly and handed those UKF parameters.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aoa_ipp.planners.base import Belief, LookaheadUKFParams
from aoa_ipp.planners.lsla import LSLA
from aoa_ipp.simulate import simulate
from aoa_ipp.trajectory import run_arrays
from aoa_ipp.ukf import UKFParams
from pipeline import build as B
from pipeline import precheck as P
from pipeline import schema as S
from pipeline.log_reader import read_run

SHORT = ["scenario.duration=40", "scenario.window_s=20", "runs=4"]
RUNS = [0, 1]
LOOKAHEAD_PLANNERS = ("lsla", "rig", "tree", "cem")


def config(*overrides) -> dict:
    (cfg,) = P.precheck([*SHORT, *overrides])
    return cfg


def closed_loop(cfg: dict, **kw):
    return simulate(B.build_scenario(cfg), B.build_planner(cfg), B.build_estimator(cfg),
                    seed=cfg["seed"], runs=RUNS, **kw)


def assert_same(a, b):
    for name in run_arrays():
        if name == "decision_time_s":
            continue
        u, v = getattr(a, name), getattr(b, name)
        assert u.dtype == v.dtype and u.shape == v.shape and u.tobytes() == v.tobytes(), name


@pytest.mark.parametrize("planner", LOOKAHEAD_PLANNERS)
def test_default_is_the_estimators_ukf_itself(planner):
    cfg = config(f"planner={planner}", "estimator.alpha=0.5", "estimator.redraw=false")
    assert cfg["planner"]["lookahead_ukf"] == {"alpha": None, "beta": None, "kappa": None,
                                               "redraw": None}
    estimator = B.build_estimator(cfg)
    assert estimator.lookahead_ukf == UKFParams(alpha=0.5, redraw=False)
    assert B.build_planner(cfg).lookahead_ukf(estimator.lookahead_ukf) is estimator.lookahead_ukf


@pytest.mark.parametrize("estimator", ["ukf", "gsukf"])
def test_default_closed_loop_is_todays_bit_for_bit(estimator):
    """The default setting plans with the estimator's UKF: the same trajectories as
    simulate() handed the estimator's look-ahead UKF explicitly (the path before the setting)."""
    cfg = config(f"estimator={estimator}", "estimator.alpha=0.7")
    todays = closed_loop(cfg, lookahead_ukf=B.build_estimator(cfg).lookahead_ukf)
    assert_same(closed_loop(cfg), todays)


def test_setting_changes_the_lookahead_to_lsla_with_those_parameters():
    """Oracle: LSLA built directly, handed UKFParams(alpha=0.3, kappa=1, redraw=False), decides
    as the configured planner on every belief of the configured closed loop; and the closed
    loop equals simulate() given those parameters explicitly. The setting does matter: the
    default look-ahead decides otherwise on some of those beliefs."""
    cfg = config("planner.lookahead_ukf.alpha=0.3", "planner.lookahead_ukf.kappa=1",
                 "planner.lookahead_ukf.redraw=false")
    chosen = UKFParams(alpha=0.3, kappa=1.0, redraw=False)
    assert B.build_planner(cfg).lookahead_ukf(UKFParams()) == chosen
    got = closed_loop(cfg)
    assert_same(got, closed_loop(config(), lookahead_ukf=chosen))

    planner, oracle = B.build_planner(cfg), LSLA(3, 3)
    model = B.build_model(cfg)
    ukf = planner.lookahead_ukf(B.build_estimator(cfg).lookahead_ukf)
    differs = 0
    for k in range(got.omega.shape[1]):  # s1 loses no beacon: all are active
        belief = Belief(got.estimate[:, k], got.covariance[:, k], got.beacons[:, k],
                        np.zeros_like(got.beacons[:, k]), np.ones_like(got.heard[:, k]))
        decision, _ = planner.decide(None, belief, model, ukf)
        expected, _ = oracle.decide(None, belief, model, chosen)
        default, _ = oracle.decide(None, belief, model, UKFParams())
        np.testing.assert_array_equal(decision.omega, expected.omega)
        np.testing.assert_array_equal(decision.cost, expected.cost)
        np.testing.assert_array_equal(decision.omega, got.omega[:, k])
        differs += int(np.any(default.omega != expected.omega))
    assert differs > 0
    assert np.any(got.omega != closed_loop(config()).omega)


@pytest.mark.parametrize("planner", ["rig", "tree", "cem"])
def test_other_planners_plan_with_the_setting(planner):
    """The closed loop equals simulate() given the chosen parameters explicitly, and its
    planned costs differ from the default look-ahead's."""
    base = [f"planner={planner}"] + (["planner.n_samples=9"] if planner == "rig" else [])
    cfg = config(*base, "planner.lookahead_ukf.beta=0")
    chosen = UKFParams(beta=0.0)
    assert B.build_planner(cfg).lookahead_ukf(UKFParams()) == chosen
    got = closed_loop(cfg)
    assert_same(got, closed_loop(config(*base), lookahead_ukf=chosen))
    assert np.any(got.objective != closed_loop(config(*base)).objective)


def test_first_bearing_update_stays_the_estimators():
    """With scenario.first_bearing the prior is updated by the filter, not the look-ahead:
    the step-0 estimate does not depend on the look-ahead setting."""
    a = closed_loop(config("scenario.first_bearing=true", "planner.lookahead_ukf.alpha=0.3"))
    b = closed_loop(config("scenario.first_bearing=true"))
    assert a.estimate[:, 0].tobytes() == b.estimate[:, 0].tobytes()
    assert a.covariance[:, 0].tobytes() == b.covariance[:, 0].tobytes()


def test_fields_over_the_estimators():
    est = UKFParams(alpha=0.5, beta=1.0, kappa=2.0, redraw=False)
    assert LookaheadUKFParams().over(est) is est
    assert LookaheadUKFParams(kappa=0.0).over(est) == UKFParams(alpha=0.5, beta=1.0, kappa=0.0,
                                                                redraw=False)
    assert LookaheadUKFParams(alpha=1.0, beta=2.0, kappa=0.0, redraw=True).over(est) == UKFParams()


BAD = [
    (["planner.lookahead_ukf.alpha=0"], "planner.lookahead_ukf.alpha", "must be > 0 (got 0.0)"),
    (["planner.lookahead_ukf.alpha=abc"], "planner.lookahead_ukf.alpha", "must be a number"),
    (["planner.lookahead_ukf.kappa=-3"], "planner.lookahead_ukf.kappa", "must be > -3"),
    (["planner.lookahead_ukf.beta=nan"], "planner.lookahead_ukf.beta", "must be finite"),
    (["planner.lookahead_ukf.redraw=maybe"], "planner.lookahead_ukf.redraw", "must be a boolean"),
    (["planner.lookahead_ukf.gamma=1"], "planner.lookahead_ukf.gamma", "unknown key"),
    (["planner.lookahead_ukf=3"], "planner.lookahead_ukf", "must be a mapping"),
    (["planner=rig", "planner.lookahead_ukf.alpha=-1"], "planner.lookahead_ukf.alpha", "must be > 0"),
    (["planner=tree", "planner.lookahead_ukf.kappa=-4"], "planner.lookahead_ukf.kappa", "must be > -3"),
    (["planner=cem", "planner.lookahead_ukf.alpha=inf"], "planner.lookahead_ukf.alpha", "finite"),
    (["planner=straight", "planner.lookahead_ukf.alpha=0.5"], "planner.lookahead_ukf", "unknown key"),
    (["planner=loiter", "planner.lookahead_ukf.alpha=0.5"], "planner.lookahead_ukf", "unknown key"),
]


@pytest.mark.parametrize("argv,key,rule", BAD, ids=[" ".join(c[0]) for c in BAD])
def test_bad_values_are_refused(argv, key, rule):
    with pytest.raises(S.ConfigError) as info:
        P.precheck(argv)
    assert info.value.key == key, str(info.value)
    assert rule in info.value.rule, str(info.value)


def test_aoa_run_records_the_setting(tmp_path):
    """Through the console script: a bad value is one line; a good one is recorded in
    cell.json's config and the logs carry the look-ahead UKF the planner used."""
    script = Path(sys.executable).with_name("aoa-run")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "pipeline.app"]
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    bad = subprocess.run(cmd + ["planner.lookahead_ukf.alpha=-1", f"out={tmp_path / 'bad'}"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert bad.returncode == 2
    assert bad.stderr.strip() == ("aoa-run: error: planner.lookahead_ukf.alpha: must be > 0 "
                                  "(got -1.0)")
    out = tmp_path / "good"
    good = subprocess.run(cmd + [*SHORT, "planner.lookahead_ukf.alpha=0.3", "estimator.beta=1",
                                 "runner.workers=1", "runner.progress=none", f"out={out}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert good.returncode == 0, good.stderr
    cell = json.loads((out / "cell.json").read_text())
    assert cell["config"]["planner"]["lookahead_ukf"] == {"alpha": 0.3, "beta": None,
                                                          "kappa": None, "redraw": None}
    log = read_run(out / "run_0000.mcap")
    assert (log.model["alpha"], log.model["beta"], log.model["kappa"], log.model["redraw"]) == (
        0.3, 1.0, 0.0, True)
    expected = closed_loop(cell["config"], lookahead_ukf=UKFParams(alpha=0.3, beta=1.0))
    np.testing.assert_array_equal(log.arrays["omega"], expected.omega[0])
