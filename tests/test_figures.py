"""Figures are written as real, non-trivial PNGs; tree sizes on the Fig. 8 axis are exact."""
from __future__ import annotations

import numpy as np
import pytest

from analysis import figures as F
from analysis import tables as T

PNG = b"\x89PNG\r\n\x1a\n"


def _is_png(path, min_kb=8):
    data = path.read_bytes()
    return data[:8] == PNG and len(data) > min_kb * 1024


@pytest.fixture
def cell_arrays():
    rng = np.random.default_rng(0)
    N, K1 = 12, 301
    t = np.arange(K1, dtype=float)
    ang = np.pi + 0.01 * t
    truth = np.zeros((N, K1, 3))
    truth[..., 0] = 5 * np.cos(ang) + rng.normal(0, 0.1, (N, 1))
    truth[..., 1] = 5 * np.sin(ang)
    truth[..., 2] = np.mod(ang + np.pi / 2 + np.pi, 2 * np.pi) - np.pi
    est = truth + rng.normal(0, 0.05, truth.shape)
    beacons = np.broadcast_to(np.array([[1.0, 2.0], [-1.0, 0.5], [0.0, -2.0]]), (N, K1, 3, 2))
    return t, truth, est, beacons


def test_cell_figures(tmp_path, cell_arrays):
    t, truth, est, beacons = cell_arrays
    series = {"t": t, "A": 1e-2 * np.exp(-t / 30) + 1e-9, "Jbar": 2e-2 * np.exp(-t / 30) + 2e-9,
              "pcrlb": np.where(t > 5, 1e-2 * np.exp(-t / 25) + 5e-10, np.nan)}
    assert _is_png(F.objective_figure(series, "s4 lsla l=3 m=3", tmp_path / "obj.png"))
    assert _is_png(F.trajectory_figure(t, truth, est, beacons, "s4 lsla", tmp_path / "traj.png"))
    moving = beacons + t[None, :, None, None] * 0.01
    assert _is_png(F.trajectory_figure(t, truth, est, moving, "s1 lsla", tmp_path / "traj2.png"))
    nees = 3 + np.random.default_rng(1).normal(0, 0.3, t.size)
    assert _is_png(F.nees_figure(t, nees, (2.1, 4.0), 12, "s4", tmp_path / "nees.png"))


def test_tree_size():
    assert F.tree_size({"planner": "lsla", "l": 3, "m": 3}) == 3 + 9 + 27
    assert F.tree_size({"planner": "lsla", "l": 1, "m": 7}) == 7
    assert F.tree_size({"planner": "lsla", "l": 4, "m": 5}) == 5 + 25 + 125 + 625
    assert F.tree_size({"planner": "rig", "n_samples": 81, "r_near": 10}) == 81
    assert F.tree_size({"planner": "straight"}) is None


def test_sweep_figures(tmp_path):
    rows = []
    for l in (1, 2, 3):
        rows.append({"planner": "lsla", "l": l, "m": 3, "branch": "all", "avg_objective": 10.0**-(10 + l),
                     "avg_objective_ci": [0.5 * 10.0**-(10 + l), 2 * 10.0**-(10 + l)],
                     "decision_time_ms_median": 0.5 * 3**l, "decision_time_ms_p95": 0.8 * 3**l})
    for n in (9, 27, 81):
        rows.append({"planner": "rig", "n_samples": n, "r_near": 10.0, "avg_objective": None,
                     "avg_objective_ci": None, "decision_time_ms_median": 2.0 * n,
                     "decision_time_ms_p95": float("nan")})
    labels = [f"cell{i}" for i in range(len(rows))]
    assert _is_png(F.avg_objective_bars(rows, labels, tmp_path / "bars.png", "sweep"))
    assert _is_png(F.decision_time_figure(rows, tmp_path / "dt.png", "sweep"))
    assert F.decision_time_figure([{"planner": "straight"}], tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_table_heatmap(tmp_path):
    cells = {(l, m): {"scenario": "s1", "planner": "lsla", "l": l, "m": m, "runs_used": 50,
                      "avg_objective": (2 + 0.1 * l * m) * 1e-11, "avg_objective_ci": None,
                      "settling_time_s": None, "missing": {"settling_time_s": "never settles"}}
             for l in (1, 2) for m in (3, 4, 5)}
    for which in ("table2", "table3"):
        tab = T.build_table(cells, which)
        assert _is_png(F.table_heatmap(tab, tmp_path / f"{which}.png"))
