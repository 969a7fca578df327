"""Numerical stress: degenerate geometry, extreme priors and noises, lost and stacked beacons.

Each case is a tiny cell (4 runs, 20 s) run through the real pipeline in-process —
:func:`pipeline.runner.run_cell` on a spawn pool for what a config can express, or
:func:`aoa_ipp.simulate.simulate` + :func:`pipeline.log_writer.write_trajectory` for what the
config refuses (two beacons at one point) — then analysed (``analysis.cli.analyze_cell``)
and all the cells together as a sweep (``aoa-analyze`` main: summary.csv and Tables 2-3).
Oracles and invariants:

- every value in every run file is finite, except the bearings of unheard beacons, which
  are NaN exactly where ``heard`` is false (docs/LOG_FORMAT.md);
- a run whose filter fails is the run ``simulate`` (called directly, the oracle) reports in
  ``Trajectory.error``: ``failed`` in cell.json with that message and ``failed_step``, its
  log written; the others are ``ok``;
- metrics.json parses without NaN/Infinity, series.csv, summary.csv and the tables hold no
  ``nan``/``inf`` token; a metric that cannot be computed is null with a reason.
"""
from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from aoa_ipp.beacons import StationaryBeacons
from aoa_ipp.simulate import simulate
from pipeline.build import build_estimator, build_planner, build_scenario
from pipeline.log_format import run_file_name
from pipeline.log_reader import read_run
from pipeline.log_writer import write_trajectory
from pipeline.runner import run_cell

from ._util import analyze, metrics, resolved_config

FAULT_CLASS = "numerical stress"
RUNS = 4
P0 = [2.25, 2.25, 0.0076]
FAR = [[2.2, -3.084], [1.374, 3.006], [-4.75, 4.552]]  # scenario 4's beacons


def stationary(positions, **scenario):
    return {"beacons": {"kind": "stationary", "count": len(positions), "positions": positions},
            **scenario}


ang = np.linspace(0.0, 2 * np.pi, 4)[:3]
#: name -> (scenario overrides, planner, estimator); LSLA l = 2, each case its own m, so the sweep
#: of all cases forms a Tables 2-3 grid (scenario s1, LSLA, distinct (l, m)).
CONFIG_CASES = {
    "collinear beacons, vehicle on their line": (
        stationary([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]], x0=[0.0, 0.0, 0.0]), None, None),
    "collinear beacons, vehicle across": (
        stationary([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]], x0=[0.0, 0.0, 0.0]), None, None),
    "cocircular beacons around the vehicle": (
        stationary((2.0 * np.c_[np.cos(ang), np.sin(ang)]).tolist()), None, None),
    "vehicle at d_min from a beacon": (stationary([[0.1, 0.0], [5.0, 5.0], [-5.0, 5.0]]), None, None),
    "vehicle on top of a beacon": (stationary([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]]), None, None),
    "every candidate infeasible (d_min 5 km)": (
        stationary([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0]], d_min=5.0), None, None),
    "P0 a million times too large": ({"P0": [v * 1e6 for v in P0]}, None, None),
    "P0 a million times too small": ({"P0": [v * 1e-6 for v in P0]}, None, None),
    "measurement noise near zero (sigma2_min 1e-20)": (
        stationary(FAR, sigma2=0.0, sigma2_min=1e-20), None, None),
    "all beacons lost from t = 0": (
        {"loss": [{"beacon": b, "time": 0.0} for b in range(3)]}, None, None),
    "all beacons lost at t = 7 s": (
        {"loss": [{"beacon": b, "time": 7.0} for b in range(3)]}, None, None),
    "no process noise (q = 0)": ({"q": [0.0, 0.0, 0.0]}, None, None),
    "filter failing in some runs (beta = -5)": ({}, None, {"beta": -5.0}),
    "RIG, P0 a million times too large": (
        {"P0": [v * 1e6 for v in P0]}, {"name": "rig", "n_samples": 8, "replan_every": 5}, None),
    "RIG, all beacons lost": (
        {"loss": [{"beacon": b, "time": 0.0} for b in range(3)]},
        {"name": "rig", "n_samples": 8, "replan_every": 5}, None),
    "RIG, near-zero noise": (stationary(FAR, sigma2=0.0, sigma2_min=1e-20),
                             {"name": "rig", "n_samples": 8, "replan_every": 5}, None),
}
#: beacon layouts the config refuses (duplicate positions) but the science must survive
SCIENCE_CASES = {
    "a beacon on top of another": [[2.2, -3.084], [2.2, -3.084], [-4.75, 4.552]],
    "all three beacons at one point": [[2.2, -3.084]] * 3,
    "vehicle on top of two stacked beacons": [[0.0, 0.0], [0.0, 0.0], [-4.75, 4.552]],
}
ALL = list(CONFIG_CASES) + list(SCIENCE_CASES)
NAN_TOKEN = re.compile(r"(?i)\b(nan|inf|infinity)\b")


def case_config(out, name, index):
    if name in CONFIG_CASES:
        scenario, planner, estimator = CONFIG_CASES[name]
    else:
        scenario, planner, estimator = stationary([[7.0, 7.0], [9.0, 9.0], [-9.0, 9.0]]), None, None
    planner = planner or {"name": "lsla", "l": 2, "m": 2 + index}
    return resolved_config(out, runs=RUNS, planner=planner, estimator=estimator,
                           scenario=scenario)


def assert_files_finite(cell, failed_expected: dict) -> list:
    """Check every run file; returns the runs whose plan holds NaN (must be none: a steered-away
    branch below a broken candidate covariance gets the Eq. 1 path as its waypoints)."""
    nan_plan = []
    for r in range(RUNS):
        log = read_run(cell / run_file_name(r))
        assert log.damage is None
        a = log.arrays
        for key, value in a.items():
            if key == "bearings":
                np.testing.assert_array_equal(np.isnan(value), ~a["heard"])
                assert np.isfinite(value[a["heard"]]).all()
            elif key == "plan" and not np.isfinite(value).all():
                nan_plan.append(r)
            elif key == "nis":  # documented NaN: steps without a heard beacon (k = 0)
                np.testing.assert_array_equal(np.isnan(value), a["nis_dof"] == 0)
            elif key != "heard":
                assert np.isfinite(value).all(), (r, key)
        if r in failed_expected:
            assert (log.status, log.error, log.failed_step) == ("failed", *failed_expected[r])
        else:
            assert log.status == "ok" and log.error is None and log.failed_step == -1
    return nan_plan


def assert_no_nan_text(path):
    text = path.read_text()
    assert not NAN_TOKEN.search(text), (path, NAN_TOKEN.search(text))


def stacked(positions) -> StationaryBeacons:
    """Stationary beacons at ``positions`` with the duplicates the schema refuses: built
    without its validation, to stress the filter with a geometry no config can ask for."""
    beacons = object.__new__(StationaryBeacons)
    object.__setattr__(beacons, "positions", tuple(tuple(map(float, p)) for p in positions))
    return beacons


@pytest.fixture(scope="module")
def stress_sweep(shared_session, tmp_path_factory):
    """Every case as one cell of a sweep directory; {name: (cell, direct Trajectory)}."""
    root = tmp_path_factory.mktemp("stress") / "sweep"
    out = {}
    for i, name in enumerate(ALL):
        cell = root / f"case_{i:02d}"
        cfg = case_config(root, name, i)
        scenario = build_scenario(cfg)
        if name in SCIENCE_CASES:
            # the config refuses stacked beacons; the log's config tells what was simulated
            cfg["scenario"]["beacons"]["positions"] = SCIENCE_CASES[name]
            scenario = type(scenario)(**{**scenario.__dict__, "beacons": stacked(SCIENCE_CASES[name])})
        direct = simulate(scenario, build_planner(cfg, scenario), build_estimator(cfg), 0, range(RUNS))
        if name in CONFIG_CASES:
            result = run_cell(cfg, cell, session=shared_session)
            out[name] = (cell, direct, result)
        else:
            cell.mkdir(parents=True)
            write_trajectory(cell, direct, config=cfg, seed=0, model=scenario.model,
                             ukf=build_estimator(cfg).lookahead_ukf)
            out[name] = (cell, direct, None)
    return root, out


@pytest.mark.parametrize("name", ALL)
def test_stress_case(stress_sweep, cases, name):
    from analysis.cli import analyze_cell

    _, got = stress_sweep
    cell, direct, result = got[name]
    with cases(name):
        failed = {r: (direct.error[r], int(direct.failed_step[r]))
                  for r in range(RUNS) if direct.error[r] is not None}
        for r, (msg, step) in failed.items():
            assert "not positive definite" in msg and step >= 1
        if result is not None:
            # the pipeline reports exactly the runs the science reports, the others go on
            assert sorted(result.errors) == sorted(failed) and result.ok == RUNS - len(failed)
            rec = json.loads((cell / "cell.json").read_text())
            for r in range(RUNS):
                st = rec["runs_status"][str(r)]
                if r in failed:
                    assert (st["status"], st["error"], st["file"]) == ("failed", failed[r][0],
                                                                       run_file_name(r))
                else:
                    assert st["status"] == "ok"
        nan_plan = assert_files_finite(cell, failed)
        if len(failed) == RUNS:
            from analysis.load import CellError

            with pytest.raises(CellError, match="no complete run"):
                analyze_cell(cell, n_boot=100, figures=False)
        else:
            check_analysis(cell, failed)
        assert not nan_plan, f"non-finite plan waypoints in runs {nan_plan}"


def check_analysis(cell, failed):
    from analysis.cli import analyze_cell

    m, _ = analyze_cell(cell, n_boot=100, figures=False)
    assert m["runs_used"] == RUNS - len(failed) and m["runs_failed"] == len(failed)
    assert sorted(f["file"] for f in m["failed_runs"]) == [run_file_name(r) for r in failed]
    back = metrics(cell)  # raises on NaN / Infinity
    for key, value in back.items():
        if value is None and key not in ("experiment",):
            assert key in back["missing"] or key in ("nees_band",), key
    assert_no_nan_text(cell / "series.csv")


def test_stress_sweep_tables_hold_no_nan(stress_sweep, cases):
    root, got = stress_sweep
    with cases("aoa-analyze of every stress cell as one sweep: summary.csv and Tables 2-3"):
        code, stdout, err = analyze(root)
        assert "Traceback" not in err
        all_failed = [n for n, (_, d, _) in got.items() if all(e is not None for e in d.error)]
        # cells whose runs all failed cannot be analysed: named, exit status 1
        assert code == (1 if all_failed else 0), err
        for name in all_failed:
            assert f"{got[name][0].name}: FAILED" in err
        with open(root / "summary.csv") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == len(got)
        assert_no_nan_text(root / "summary.csv")
        tables = sorted(root.glob("table[23].*"))
        assert {p.suffix for p in tables} == {".md", ".csv", ".tex"}
        for p in tables:
            assert_no_nan_text(p)
        assert not NAN_TOKEN.search(stdout)
