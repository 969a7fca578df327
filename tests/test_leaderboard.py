"""``python -m analysis.leaderboard`` end to end on a tiny leaderboard.

The real ``aoa-run`` runs two of the three leaderboard experiments shortened (scenarios s1 and
s4, 30 s, 10 runs; planners straight, LSLA l=3 m=3, cem, and LSLA l=1), the real
``aoa-analyze`` analyses them, and the document is checked against oracles read
independently: every number of a table against the cell's ``metrics.json``, every paired
ratio against ``aoa-analyze compare --json`` on the same pair, the wall time against the
cells' ``cell.json`` sessions. A cell the leaderboard expects but that never ran (tree) is
reported, and only ``--require-complete`` turns it into a non-zero exit.
"""
from __future__ import annotations

import datetime as dt
import json
import re
from pathlib import Path

import pytest

from analysis import cli, leaderboard
from tests.test_pipeline_e2e import aoa_run

COMMON = ["runs=10", "scenario=s1,s4", "scenario.duration=30", "scenario.window_s=10"]
RUN_ONLY = ["runner.workers=1", "runner.progress=log"]
MAIN = ["leaderboard", "planner=straight,lsla,cem"]
SCENARIOS = ("s1", "s4")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    base = tmp_path_factory.mktemp("leaderboard")
    root = base / "lb"
    for exp, *own in (MAIN, ["leaderboard_lsla1"]):
        res = aoa_run("-m", f"experiment={exp}", *COMMON, *own, *RUN_ONLY, f"out={root}", cwd=base)
        assert res.returncode == 0, res.stderr
    assert cli.main([str(root), "--no-figures"]) == 0
    doc, figs = base / "docs" / "LEADERBOARD.md", base / "docs" / "figures"
    rc = leaderboard.main([str(root), *COMMON, "--experiment", *MAIN, "--experiment",
                           "leaderboard_lsla1", "--doc", str(doc), "--figures", str(figs),
                           "--machine", "2 cores, shared", "--require-complete"])
    board = json.loads((root / "leaderboard.json").read_text())
    return {"root": root, "rc": rc, "doc": doc, "text": doc.read_text(), "figs": figs,
            "board": board, "base": base}


def cells(root: Path) -> dict[str, dict]:
    """metrics.json of every cell, by directory name, read directly."""
    return {p.parent.name: json.loads(p.read_text()) for p in root.glob("*/metrics.json")}


def section(text: str, scenario: str) -> str:
    return text.split(f"## Scenario {scenario}\n", 1)[1].split("\n## ", 1)[0]


def table(text: str, scenario: str) -> dict[str, list[str]]:
    """The scenario's table: planner label -> its cells."""
    rows = [l for l in section(text, scenario).splitlines() if l.startswith("| ")]
    return {r[0]: r[1:] for r in ([c.strip() for c in row.strip("|").split("|")] for row in rows[1:])}


def numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)]


def close(shown: float, value: float, digits: int = 3) -> bool:
    """``shown`` is ``value`` to ``digits`` significant digits."""
    return abs(shown - value) <= 0.5 * 10 ** (1 - digits) * abs(value) * 1.0001


def test_complete_board_exits_zero_with_require_complete(tiny):
    assert tiny["rc"] == 0
    assert "Missing or incomplete cells" not in tiny["text"]
    assert "- **Cells**: 8 of 8 on the board." in tiny["text"]


def test_tables_equal_the_cells_metrics(tiny):
    ms = cells(tiny["root"])
    assert len(ms) == 8
    for s in SCENARIOS:
        rows = table(tiny["text"], s)
        mine = {n: m for n, m in ms.items() if m["scenario"] == s}
        assert len(rows) == len(mine) == 4
        for name, m in mine.items():
            row = rows[m["label"].split(" ", 1)[1]]
            avg, lo, hi = numbers(row[0])
            assert close(avg, m["avg_objective"])
            assert close(lo, m["avg_objective_ci"][0]) and close(hi, m["avg_objective_ci"][1])
            assert close(numbers(row[1])[0], m["avg_objective_theoretical"])
            assert close(numbers(row[2])[0], m["avg_pcrlb"])
            assert close(numbers(row[3])[0], m["avg_objective_theoretical"] / m["avg_pcrlb"], digits=4)
            if m["settling_time_s"] is None:
                assert row[4] == "n/a"
            else:
                assert abs(numbers(row[4])[0] - m["settling_time_s"]) <= 0.5
            nees, nlo, nhi = numbers(row[5])
            assert abs(nees - m["nees_mean"]) <= 0.005
            assert abs(nlo - m["nees_band"][0]) <= 0.005 and abs(nhi - m["nees_band"][1]) <= 0.005
            assert int(row[6].split()[0]) == len(m["divergent_runs"])
            med, p95 = numbers(row[7])
            assert close(med, m["decision_time_ms_median"]) and close(p95, m["decision_time_ms_p95"])
        # ranked by the average objective, lowest first
        order = [ms[n]["avg_objective"] for n in sorted(mine, key=lambda n: list(rows).index(
            ms[n]["label"].split(" ", 1)[1]))]
        assert order == sorted(order)


def test_paired_ratios_equal_aoa_analyze_compare(tiny, capsys):
    root = tiny["root"]
    ms = cells(root)
    by_cell = {c["cell"]: c for c in tiny["board"]["cells"]}
    for s in SCENARIOS:
        ref = next(n for n, m in ms.items() if m["scenario"] == s and m["planner"] == "lsla"
                   and m["l"] == 3 and m["m"] == 3)
        rows = table(tiny["text"], s)
        for name, m in ms.items():
            if m["scenario"] != s or name == ref:
                continue
            capsys.readouterr()
            assert cli.main(["compare", str(root / name), str(root / ref), "--json"]) == 0
            (want,) = json.loads(capsys.readouterr().out)
            got = by_cell[name]["comparison"]
            assert got == {k: v for k, v in want.items() if k != "cell"}
            row = rows[m["label"].split(" ", 1)[1]]
            for text, stat in ((row[8], want["actual"]), (row[9], want["theoretical"])):
                r, lo, hi = numbers(text)[:3]
                assert close(r, stat["ratio"]) and close(lo, stat["ci"][0]) and close(hi, stat["ci"][1])
                assert text.endswith(stat["verdict"])
        assert rows[ms[ref]["label"].split(" ", 1)[1]][8] == "(reference)"


def test_goal_sentence_follows_the_best_new_planner(tiny, capsys):
    # only cem is a new planner here; the goal: its A_k ratio <= 1/1.5, interval below 1
    board = tiny["board"]
    for s in SCENARIOS:
        (cem,) = [c for c in board["cells"] if c["scenario"] == s and c["planner"].startswith("cem")]
        act = cem["comparison"]["actual"]
        met = act["verdict"] == "A better" and act["ratio"] <= 1 / 1.5
        want = f"**{s}: goal {'met' if met else 'not met'}**"
        assert want in section(tiny["text"], s)
        assert f"the best new planner, {cem['planner']}, has {act['ratio']:.3g}x" in section(tiny["text"], s)


def test_header_states_wall_time_code_and_machine(tiny):
    walls, commits = [], set()
    for p in tiny["root"].glob("*/cell.json"):
        meta = json.loads(p.read_text())
        walls.append(sum((dt.datetime.fromisoformat(x["finished"]) -
                          dt.datetime.fromisoformat(x["started"])).total_seconds()
                         for x in meta["sessions"]))
        commits.add(meta["code"]["git_commit"])
    head = tiny["text"].split("## Scenario", 1)[0]
    (line,) = [l for l in head.splitlines() if l.startswith("- **Wall time**")]
    assert f"{sum(walls) / 60:.1f} min" in line and "8 of 8 cells" in line
    assert "Machine: 2 cores, shared." in line
    for c in commits:
        assert f"`{c}`" in head
    assert "aoa-run -m experiment=leaderboard runs=10 scenario=s1,s4" in head


def test_a_section_of_few_runs_says_it_is_a_rough_look(tiny):
    from analysis.metrics import ROUGH_LOOK_RUNS

    assert 10 < ROUGH_LOOK_RUNS
    for s in SCENARIOS:
        assert ("10 runs per cell, final window 10 s. A rough look: 10 runs (below "
                f"{ROUGH_LOOK_RUNS} runs per cell the intervals are wide and rest on few "
                "runs).") in section(tiny["text"], s)


def test_one_figure_per_scenario(tiny):
    for s in SCENARIOS:
        png = tiny["figs"] / f"leaderboard_{s}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"](figures/leaderboard_{s}.png)" in section(tiny["text"], s)


def test_missing_cell_is_reported_and_fails_only_on_request(tiny):
    root, base = tiny["root"], tiny["base"]
    args = [str(root), "runs=10", "scenario=s1", "scenario.duration=30", "scenario.window_s=10",
            "--experiment", "leaderboard", "planner=lsla,tree", "--figures", str(base / "f2")]
    doc = base / "partial.md"
    assert leaderboard.main(args + ["--doc", str(doc)]) == 0
    text = doc.read_text()
    missing = "planner=tree,scenario.duration=30,scenario.window_s=10,scenario=s1"
    tail = text.split("## Missing or incomplete cells", 1)[1]
    assert f"| `{missing}` | s1 | tree " in tail and "not run yet" in tail
    assert "1 of 2 on the board" in text and "**s1: undecided**" in text
    assert leaderboard.main(args + ["--doc", str(base / "partial2.md"), "--require-complete"]) == 1
    assert (base / "partial2.md").read_text().replace("partial2.md", "partial.md") == text


def test_header_names_no_directory_of_the_machine_and_says_when_a_tree_was_dirty(tiny):
    head = tiny["text"].split("## Scenario", 1)[0]
    absolute = [line for line in tiny["text"].splitlines() if str(tiny["base"]) in line]
    assert not absolute, absolute
    assert "from `lb`;" in head.splitlines()[2]
    dirty = [json.loads(p.read_text())["code"]["git_dirty"]
             for p in tiny["root"].glob("*/cell.json")]
    note = leaderboard.DIRTY_NOTE.format(n=sum(bool(d) for d in dirty))
    assert (note in head) == any(dirty)


def test_doc_root_is_relative_or_a_name(tmp_path):
    assert leaderboard.doc_root("results/leaderboard") == "results/leaderboard"
    assert leaderboard.doc_root(tmp_path / "a" / "lb", cwd=tmp_path) == "a/lb"
    assert leaderboard.doc_root(tmp_path / "lb", cwd=tmp_path / "elsewhere") == "lb"
