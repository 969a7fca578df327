"""The performance tables of README.md and docs/PERFORMANCE.md are what ``bench/report.py``
makes of ``bench/results/bench.json``: a number edited by hand, or a bench.json re-measured
without ``python bench/report.py --update``, fails here."""
from __future__ import annotations

import copy
import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_report", ROOT / "bench" / "report.py")
report = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = report  # dataclasses look their module up while the class is built
spec.loader.exec_module(report)
RESULT = json.loads((ROOT / "bench" / "results" / "bench.json").read_text())


def between_markers(text: str) -> str:
    return text.split(report.BEGIN)[1].split(report.END)[0].strip("\n")


@pytest.mark.parametrize("path", [report.README, report.PERFORMANCE], ids=lambda p: p.name)
def test_document_table_is_generated_from_bench_json(path):
    want = report.targets(RESULT)[path]
    have = between_markers(path.read_text(encoding="utf-8"))
    assert have == want, f"{path.name} is stale: run `python bench/report.py --update`"
    assert report.main(["--check"]) == 0


def test_readme_table_has_one_date_and_the_numbers_of_bench_json():
    table = report.readme_table(RESULT)
    dates = set(re.findall(r"\b20\d\d-\d\d-\d\d\b", table))
    assert len(dates) == 1, dates
    # the sweep row carries bench.json's own number, rounded as printed
    assert f"{RESULT['sweep']['wall_total_s']:.0f} s" in table
    # the rows of other days, and the rows without a target, are not in README's table but
    # are in the full one
    (day,) = dates
    aged = copy.deepcopy(RESULT)
    aged.setdefault("dates", {})["rl_env"] = {"measured": "2020-01-01T00:00:00+0000",
                                              "load_average": [1.0, 1.0, 1.0]}
    older = [r for r in report.rows(aged) if report._day(aged, r.section) != day]
    untargeted = [r for r in report.rows(RESULT) if r.target == "-"]
    assert older and untargeted
    for r in older + untargeted:
        assert f"| {r.measure} |" not in report.readme_table(aged)
        assert f"| {r.measure} |" in report.full_table(aged)
    assert all(f"| {r.measure} |" in table for r in report.rows(RESULT)
               if r.target != "-" and r.readme and r.section not in report.NOT_IN_README)


def test_a_changed_measurement_makes_the_table_stale():
    changed = copy.deepcopy(RESULT)
    changed["sweep"]["wall_total_s"] += 100.0
    readme = report.README.read_text(encoding="utf-8")
    assert report.splice(readme, report.readme_table(changed)) != readme
    assert report.splice(readme, report.readme_table(RESULT)) == readme


def test_dates_come_from_the_section_then_dates_then_started():
    assert report.when(RESULT, "deep")[0] == RESULT["deep"]["measured"][:10] + " " + \
        RESULT["deep"]["measured"][11:16] + " UTC"
    r = {"started": "2030-01-02T03:04:05+0000", "dates": {"sweep": {
        "measured": "2031-05-06T07:08:09+0000", "load_average": [1.25, 1, 1]}}}
    assert report.when(r, "sweep") == ("2031-05-06 07:08 UTC", "1.2")
    assert report.when(r, "rig") == ("2030-01-02 03:04 UTC", "not recorded")


def test_splice_needs_one_pair_of_markers():
    with pytest.raises(ValueError):
        report.splice("no markers here", "x")
    assert report.splice(f"a\n{report.BEGIN}\nold\n{report.END}\nb", "new") == \
        f"a\n{report.BEGIN}\nnew\n{report.END}\nb"


def test_the_analysis_rows_say_which_outputs_differ_from_the_baseline():
    a = {"outputs_identical": False,
         "outputs_differing": {"figures": ["stdout", "metrics.json"], "no figures": []},
         "metrics_json_difference": {"changed": ["avg_objective_ci"], "new": ["x", "y"]}}
    assert report._outputs(a, "figures") == (
        "stdout differs; metrics.json: avg_objective_ci changed, 2 new keys "
        "(results changed since the baseline)")
    assert report._outputs(a, "no figures") == "outputs identical: True"
    assert report._outputs({"outputs_identical": True}, "figures") == "outputs identical: True"
