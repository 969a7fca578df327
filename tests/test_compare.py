"""aoa-analyze compare on real cells written by the pipeline (pipeline.runner.run_cell).

Expected numbers come from aoa_ipp.simulate run directly on the same config (an independent
path around the MCAP round trip and the loading), and the bootstrap from a plain loop.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis import metrics as M
from analysis.compare import compare_cells, main
from analysis.load import load_cell
from aoa_ipp.simulate import simulate
from pipeline.build import build_estimator, build_planner, build_scenario
from pipeline.schema import resolve
from pipeline.runner import Session, run_cell

ROOT = Path(__file__).resolve().parents[1]
RUNS, WINDOW, DURATION = 16, 50.0, 150.0


def config(out, planner, seed=0, runs=RUNS):
    return resolve({"scenario": {"duration": DURATION, "window_s": WINDOW}, "planner": planner,
                    "estimator": {}, "runs": runs, "seed": seed, "out": str(out),
                    "runner": {"workers": 1, "batch_size": 4, "progress": "none"}})


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    made = {}
    with Session() as session:  # one pool for the three cells
        for name, planner, seed in (("lsla", {"name": "lsla", "l": 2, "m": 3}, 0),
                                    ("straight", {"name": "straight"}, 0),
                                    ("lsla_seed1", {"name": "lsla", "l": 2, "m": 3}, 1)):
            cfg = config(root / name, planner, seed)
            run_cell(cfg, root / name, session=session)
            made[name] = (root / name, cfg)
    return made


def direct(cfg):
    tr = simulate(build_scenario(cfg), build_planner(cfg), build_estimator(cfg), cfg["seed"], range(cfg["runs"]))
    return tr


def test_ratios_and_intervals_against_direct_simulation(cells):
    (pa, ca), (pb, cb) = cells["lsla"], cells["straight"]
    r = compare_cells(load_cell(pa), load_cell(pb), n_boot=400, seed=3)
    ta, tb = direct(ca), direct(cb)
    mask = M.final_window(ta.t, WINDOW)
    Ja = np.linalg.det(ta.covariance[:, mask]).mean(axis=1)
    Jb = np.linalg.det(tb.covariance[:, mask]).mean(axis=1)
    np.testing.assert_allclose(r["theoretical"]["ratio"], Ja.mean() / Jb.mean(), rtol=1e-12)
    np.testing.assert_allclose(r["theoretical"]["runs_A_lower"], np.mean(Ja < Jb))
    ea, eb = M.errors(ta.truth, ta.estimate), M.errors(tb.truth, tb.estimate)
    Aa = M.actual_objective(ea)[mask].mean()
    Ab = M.actual_objective(eb)[mask].mean()
    np.testing.assert_allclose(r["actual"]["ratio"], Aa / Ab, rtol=1e-10)
    # the paired bootstrap by a plain loop: the same resampled runs in both cells
    rng = np.random.default_rng(3)
    idx = rng.integers(0, RUNS, size=(400, RUNS))
    reps_t, reps_a = [], []
    for row in idx:
        reps_t.append(Ja[row].mean() / Jb[row].mean())
        reps_a.append(M.actual_objective(ea[row])[mask].mean() / M.actual_objective(eb[row])[mask].mean())
    for key, reps in (("theoretical", reps_t), ("actual", reps_a)):
        est = r[key]["ratio"]
        q_lo, q_hi = np.percentile(np.log(np.where(np.array(reps) > 0, reps, 1e-300)), [2.5, 97.5])
        np.testing.assert_allclose(r[key]["ci"], [est**2 / np.exp(q_hi), est**2 / np.exp(q_lo)], rtol=1e-8)
    # LSLA is far better than flying straight on scenario 1 (60x in the full-length runs)
    assert r["theoretical"]["verdict"] == "A better" and r["theoretical"]["ci"][1] < 1
    swapped = compare_cells(load_cell(pb), load_cell(pa), n_boot=400, seed=3)
    assert swapped["theoretical"]["verdict"] == "B better"
    np.testing.assert_allclose(swapped["theoretical"]["ratio"], 1 / r["theoretical"]["ratio"], rtol=1e-12)


def test_same_cell_is_not_significant(cells):
    p, _ = cells["lsla"]
    r = compare_cells(load_cell(p), load_cell(p), n_boot=200)
    for key in ("theoretical", "actual"):
        assert r[key]["ratio"] == 1.0 and r[key]["ci"] == [1.0, 1.0]
        assert r[key]["verdict"] == "not significant"


def test_cli_json_text_and_sweeps(cells, tmp_path, capsys):
    (pa, _), (pb, _) = cells["lsla"], cells["straight"]
    assert main([str(pa), str(pb), "--json", "--bootstrap", "200"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == 1 and out[0]["cell"] == "." and out[0]["runs"] == RUNS
    assert out[0]["theoretical"]["verdict"] == "A better"
    # two sweeps matched by cell name: one common cell
    for sweep, cell in (("A", pa), ("B", pb)):
        shutil.copytree(cell, tmp_path / sweep / "planner.x=1")
    shutil.copytree(pa, tmp_path / "A" / "only_in_A")
    # through the console script's dispatch: aoa-analyze compare A B
    proc = subprocess.run([sys.executable, "-m", "analysis.cli", "compare", str(tmp_path / "A"),
                           str(tmp_path / "B"), "--bootstrap", "100"], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("planner.x=1: A = s1 lsla") and "A better" in proc.stdout
    assert "only_in_A" not in proc.stdout


def test_bad_input_exits_2(cells, tmp_path, capsys):
    (pa, _), (pc, _) = cells["lsla"], cells["lsla_seed1"]
    assert main([str(pa), str(pc)]) == 2
    assert "same seed" in capsys.readouterr().err
    assert main([str(pa), str(tmp_path / "nothing")]) == 2
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), str(tmp_path / "empty")]) == 2
    assert main([str(pa), str(tmp_path / "empty")]) == 2
