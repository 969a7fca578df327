"""``aoa-analyze PATH --export parquet`` (analysis/export.py) on run files written by the
real log writer: every value of steps.parquet is compared with the arrays that were
written, a damaged file's recovered steps are there and named, cells.parquet holds the
metrics.json keys, and the pandas lines of docs/RESULTS.md reproduce a cell's avg_objective."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aoa_ipp.trajectory import STEP_FIELDS
from analysis.export import step_columns
from pipeline.log_format import run_file_name
from pipeline.log_reader import read_run
from tests.test_analyze_cli import _cli, make_cell

ROOT = Path(__file__).resolve().parents[1]
K = 300
DAMAGED = 4  # run index of the truncated file in cell l1_m3


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    a = make_cell(root / "l1_m3", runs=8, K=K, l=1, m=3)
    b = make_cell(root / "l2_m3", runs=5, K=K, l=2, m=3)
    f = root / "l1_m3" / run_file_name(DAMAGED)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.5)])
    recovered = read_run(f).n_steps
    res = _cli(root, "--export", "parquet", "--no-figures", "--bootstrap", "0")
    return root, {"l1_m3": a, "l2_m3": b}, recovered, res


def test_steps_parquet_holds_every_written_value(exported):
    root, written, recovered, res = exported
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"wrote {root / 'steps.parquet'}" in res.stdout
    s = pd.read_parquet(root / "steps.parquet")
    assert 0 < recovered < K + 1
    assert len(s) == 7 * (K + 1) + recovered + 5 * (K + 1)
    # a column per field component, named after the declaration
    for name in ("k", "t", "truth_x", "truth_y", "truth_phi", "estimate_phi", "cov_00", "cov_12",
                 "cov_22", "omega", "bearing_0", "bearing_2", "heard_1", "beacon_2_y",
                 "objective", "decision_time_s", "plan_0_x", "planner.l", "scenario.sigma2",
                 "scenario.P0", "cell", "file", "run", "problem"):
        assert name in s.columns, name
    for cell, runs in written.items():
        for r, arrays in enumerate(runs):
            rows = s[(s.cell == cell) & (s.run == r)].sort_values("k")
            n = recovered if (cell, r) == ("l1_m3", DAMAGED) else K + 1
            assert len(rows) == n and (rows.k.to_numpy() == np.arange(n)).all()
            for f in STEP_FIELDS:
                if f.scope != "run":
                    continue
                a = np.asarray(arrays[f.name])[:n]
                for col, idx in step_columns(f, a.shape[1:]):
                    got = rows[col].to_numpy()
                    want = a[(slice(None),) + idx]
                    np.testing.assert_array_equal(got.astype(want.dtype), want, err_msg=col)
            assert (rows["planner.l"] == (1 if cell == "l1_m3" else 2)).all()
            assert np.array_equal(rows.t.to_numpy(), np.arange(n, dtype=float))
    # the damaged file is named: in its rows and on stderr
    is_bad = (s.cell == "l1_m3") & (s.file == run_file_name(DAMAGED))
    assert s[is_bad].problem.str.contains("damaged").all() and s[~is_bad].problem.isna().all()
    assert f"exported the {recovered} recovered steps of {run_file_name(DAMAGED)}" in res.stderr
    assert json.loads(s["scenario.P0"].iloc[0]) == [2.25, 2.25, 0.0076]


def test_cells_parquet_has_the_metrics(exported):
    root, written, recovered, res = exported
    c = pd.read_parquet(root / "cells.parquet").set_index("cell")
    assert list(c.index) == ["l1_m3", "l2_m3"]
    for cell in c.index:
        m = json.loads((root / cell / "metrics.json").read_text())
        for key, value in m.items():
            got = c.loc[cell, key]
            if isinstance(value, dict) or key == "damaged_files":
                assert json.loads(got) == value, key  # structured: JSON text
            elif isinstance(value, list):
                assert list(got) == value, key
            elif value is None:
                assert got is None or pd.isna(got), key
            else:
                assert got == value, key
    assert c.loc["l1_m3", "config.runs"] == 8 and c.loc["l2_m3", "planner.l"] == 2


def test_results_pandas_example_reproduces_avg_objective(exported, capsys):
    root, written, recovered, res = exported
    doc = (ROOT / "docs" / "RESULTS.md").read_text(encoding="utf-8")
    block = re.search(r"<!-- steps-parquet-example.*?```python\n(.*?)```", doc, re.S).group(1)
    lines = [line.strip() for line in block.splitlines() if line.strip()]
    assert len(lines) == 4  # the import and three lines
    # the same lines on this sweep: its path, and its final window of 100 s (t > 200)
    code = "\n".join(lines).replace("results/table2_3", str(root)).replace("t > 300", "t > 200")
    exec(compile(code, "docs/RESULTS.md example", "exec"), {})
    value = float(capsys.readouterr().out.strip())
    m = json.loads((root / "l1_m3" / "metrics.json").read_text())
    assert m["window_s"] == 100.0 and m["runs_used"] == 7
    assert value == pytest.approx(m["avg_objective"], rel=1e-9)
