"""The joint study of readings (analysis/reading_study.py): its distances are the stated
closed forms, and every command line of its grid is a valid aoa-run configuration."""
from __future__ import annotations

import json
import math

import pytest

from analysis import metrics as M
from analysis import reading_study as S
from pipeline.precheck import precheck


def test_distances_are_log10_factors():
    assert S.distance(3.07e-11 * 10 ** 0.5, 3.07e-11, "point") == pytest.approx(0.5)
    assert S.distance(3.07e-12, 3.07e-11, "point") == pytest.approx(1.0)
    assert S.distance(200.0, (164.0, 230.0), "range") == 0.0
    assert S.distance(100.0, (164.0, 230.0), "range") == pytest.approx(math.log10(1.64))
    assert S.distance(460.0, (164.0, 230.0), "range") == pytest.approx(math.log10(2.0))
    assert S.distance(1e-3, 1e-2, "at_most") == 0.0
    assert S.distance(0.5, 1e-2, "at_most") == pytest.approx(math.log10(50.0))
    assert math.isnan(S.distance(float("nan"), 1.0, "point"))
    assert math.isnan(S.distance(-1.0, 1.0, "point"))


def test_every_cell_of_the_grid_is_a_valid_config(tmp_path):
    cmds = S.commands(tmp_path, [0])
    n_cells = sum(len(p) for _, p, _ in S.CELLS) * len(S.TURNS) * len(S.EQ7)
    assert len(cmds) == n_cells == 42
    outs = set()
    for cmd in cmds:
        cells = precheck(cmd[1:])
        assert len(cells) == 1
        outs.add(cmd[-1] if cmd[-1].startswith("out=") else cmd[-2])
    assert len(outs) == n_cells   # one directory per cell


def test_the_cell_filters_and_the_linear_eq7_form(tmp_path):
    cmds = S.commands(tmp_path, [0, 1], scenarios=["s4"], planners_only=["lsla"],
                      eq7_only=["given", "linear"], runs_override={"lsla": 50},
                      turns_only=["eq1"])
    assert [c[1:] for c in cmds] == [
        ["scenario=s4", "planner=lsla", "runs=50", f"seed={s}", "scenario.turn_reading=eq1",
         "runner.workers=1", f"out={S.cell_dir(tmp_path, s, 's4', 'lsla', 'eq1', eq7)}", *extra]
        for s in (0, 1) for eq7, extra in (("given", []), ("linear", ["scenario.range_law=linear"]))]
    assert precheck(cmds[1][1:])[0]["scenario"]["range_law"] == "linear"


def test_table_rows_of_chosen_readings_only(tmp_path, capsys):
    """``table --eq7 --turns`` keeps the rows of those readings (every metric and settling
    definition of each), in the table and in its JSON."""
    out = tmp_path / "rows.json"
    assert S.main(["table", str(tmp_path), "--eq7", "given", "--turns", "arc_over_T",
                    "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert {(r["eq7"], r["turn"]) for r in rows} == {("given", "arc_over_T")}
    assert len(rows) == len(S.METRIC_READINGS) * len(M.SETTLING_DEFINITIONS)
    lines = [s for s in capsys.readouterr().out.splitlines() if s.startswith("| W ") or s.startswith("| A ")]
    assert len(lines) == len(rows) and all(" | arc_over_T | given | " in s for s in lines)
