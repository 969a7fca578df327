"""Tables 2-3 beside the paper's values, from a small set of synthetic metrics."""
from __future__ import annotations

import csv
import io

import pytest

from analysis import tables as T


def _rows(skip=(), missing=()):
    rows = []
    for l in T.L_VALUES:
        for m in T.M_VALUES:
            if (l, m) in skip:
                continue
            r = {"scenario": "s1", "planner": "lsla", "l": l, "m": m, "branch": "all",
                 "runs": 100, "runs_used": 100, "duration_s": 500.0, "window_s": 200.0,
                 "avg_objective": (l + m / 10) * 1e-11,
                 "avg_objective_ci": [(l + m / 10 - 0.2) * 1e-11, (l + m / 10 + 0.3) * 1e-11],
                 "settling_time_s": 100.0 + 10 * l + m, "settling_time_ci": [90.0, 140.0],
                 "missing": {}}
            if (l, m) in missing:
                r["avg_objective"] = None
                r["avg_objective_ci"] = None
                r["missing"] = {"avg_objective": "needs >= 4 complete runs"}
            rows.append(r)
    return rows


def test_reference_values_are_the_papers():
    assert len(T.PAPER_TABLE2) == len(T.PAPER_TABLE3) == 20
    assert T.PAPER_TABLE2[(1, 3)] == 2.89 and T.PAPER_TABLE2[(3, 7)] == 2.22
    assert T.PAPER_TABLE2[(4, 4)] == 2.48 and T.PAPER_TABLE3[(2, 6)] == 230
    assert T.PAPER_TABLE3[(1, 7)] == 214 and T.PAPER_TABLE3[(4, 7)] == 185


def test_markdown_layout_values_and_paper():
    cells = T.table23_cells(_rows(skip={(4, 7)}, missing={(2, 5)}))
    tab = T.build_table(cells, "table2")
    md = T.to_markdown(tab)
    lines = md.splitlines()
    header = next(i for i, s in enumerate(lines) if s.startswith("| l \\ m"))
    assert lines[header] == "| l \\ m | 3 | 4 | 5 | 6 | 7 |"
    body = lines[header + 2: header + 6]
    assert [b.split("|")[1].strip() for b in body] == ["1", "2", "3", "4"]
    row1 = [c.strip() for c in body[0].split("|")[2:-1]]
    # ours scaled to 1e-11 with the interval, then the paper's value
    assert row1[0] == "1.30 [1.10, 1.60] (paper 2.89)"
    assert row1[4] == "1.70 [1.50, 2.00] (paper 2.71)"
    for (l, m), v in T.PAPER_TABLE2.items():
        assert f"(paper {v:.2f})" in body[l - 1].split("|")[2 + T.M_VALUES.index(m)]
    assert "n/a [1] (paper 2.98)" in body[1]
    assert "n/a [2] (paper 2.42)" in body[3]
    assert "[1] needs >= 4 complete runs" in md and "[2] not run" in md
    assert "Each value rests on 100 runs." in md
    for bad in ("nan", "inf", "None"):
        assert bad not in md.lower().replace("n/a", "")


def test_table3_csv_tex_terminal():
    rows = _rows()
    rows[0]["runs_used"] = 97
    cells = T.table23_cells(rows)
    tab = T.build_table(cells, "table3")
    parsed = list(csv.DictReader(io.StringIO(T.to_csv(tab))))
    assert len(parsed) == 20
    r = next(p for p in parsed if p["l"] == "2" and p["m"] == "6")
    assert float(r["ours"]) == 126.0 and float(r["paper"]) == 230.0
    assert float(r["ci_low"]) == 90.0 and r["missing_reason"] == ""
    tex = T.to_tex(tab)
    assert r"\begin{tabular}{rccccc}" in tex and r"\end{tabular}" in tex
    assert "113 [90, 140] (paper 184)" in tex
    term = T.to_terminal(tab)
    assert "Runs per cell differ" in term and "l=1 m=3: 97" in term
    assert "(paper 185)" in term


def test_table23_detection():
    rows = _rows()
    assert len(T.table23_cells(rows)) == 20
    other = [dict(r, scenario="s2") for r in rows]
    assert T.table23_cells(other) == {}
    assert T.table23_cells(rows[:1]) == {}
    dup = rows + [dict(rows[0], branch="leaf")]
    assert T.table23_cells(dup) == {}  # the grid varies more than l and m


def test_write_tables(tmp_path):
    built = T.write_tables(_rows(), tmp_path)
    assert [t["which"] for t in built] == ["table2", "table3"]
    for name in ("table2", "table3"):
        for ext in ("md", "csv", "tex"):
            text = (tmp_path / f"{name}.{ext}").read_text()
            assert text and "nan" not in text.lower()
    assert T.write_tables([dict(r, planner="rig") for r in _rows()], tmp_path / "none") == []


def test_extra_grid_values_add_rows():
    rows = _rows() + [dict(_rows()[0], l=5, m=3)]
    tab = T.build_table(T.table23_cells(rows), "table2")
    assert tab["rows"] == [1, 2, 3, 4, 5]
    assert tab["entries"][(5, 3)]["paper"] is None
    assert "(paper -)" in T.to_markdown(tab)


def test_legend_explains_brackets_parentheses_and_unit():
    tab = T.build_table(T.table23_cells(_rows()), "table2")
    term = T.to_terminal(tab).splitlines()
    assert term[0] == "Table 2 - average objective (units of 1e-11), scenario 1"
    assert term[1] == ("Each cell: ours [95 % interval: bootstrap, log-basic over runs] "
                       "(paper X): the paper's value, same setup; n/a [i]: not computed, "
                       "note [i] says why.")
    assert term[2].startswith("Unit: 1e-11 km^4 rad^2 (det of the covariance of the errors")
    assert "rough look" not in T.to_terminal(tab)
    md3 = T.to_markdown(T.build_table(T.table23_cells(_rows()), "table3"))
    assert "[95 % interval: delete-d jackknife over runs]" in md3 and "Unit: seconds" in md3


@pytest.mark.parametrize("change, label", [
    ({"runs": 10, "runs_used": 10}, "100 runs"),
    ({"duration_s": 1000.0}, "500 s"),
    ({"runs": 10, "runs_used": 10, "duration_s": 1000.0}, "100 runs x 500 s"),
    ({"window_s": 100.0}, "window 200 s"),
    ({"runs": 30, "runs_used": 30, "window_s": 100.0}, "100 runs, window 200 s"),
    ({"duration_s": None}, "500 s"),  # a metrics.json that does not say: not the paper's
])
def test_paper_value_says_which_setup_it_is_for(change, label):
    rows = [dict(r, **change) for r in _rows()]
    assert T.paper_setup_difference(rows[0]) == label
    tab = T.build_table(T.table23_cells(rows), "table2")
    for text in (T.to_markdown(tab), T.to_terminal(tab), T.to_tex(tab)):
        assert "(paper 2.89)" not in text and f"(paper, {label}: 2.89)" in text
        assert "for its setup S where this sweep's differs (the paper: 100 runs x 500 s, " \
               "final window 200 s)" in text
    assert T.paper_setup_difference(_rows()[0]) is None


def test_rough_look_below_the_stated_runs():
    from analysis.metrics import ROUGH_LOOK_RUNS

    rows = _rows()
    rows[3]["runs_used"] = ROUGH_LOOK_RUNS - 1
    tab = T.build_table(T.table23_cells(rows), "table3")
    for text in (T.to_markdown(tab), T.to_terminal(tab), T.to_tex(tab)):
        assert f"scenario 1 - rough look: {ROUGH_LOOK_RUNS - 1} runs" in text.splitlines()[0]
    rows[3]["runs_used"] = ROUGH_LOOK_RUNS
    assert "rough look" not in T.to_terminal(T.build_table(T.table23_cells(rows), "table3"))
