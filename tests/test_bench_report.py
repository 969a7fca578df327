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
        assert f"| {r.short or r.measure} |" not in report.readme_table(aged)
        assert f"| {r.measure} |" in report.full_table(aged)
    assert all(f"| {r.short or r.measure} |" in table for r in report.rows(RESULT)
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


def test_the_fixed_cost_of_an_analysis_process_is_a_row_where_it_was_measured():
    result = copy.deepcopy(RESULT)
    cpu_s = result["analysis_speed"]["analysis"]["cpu_s"]
    cpu_s.pop("new, fixed cost of a process", None)
    assert not [r for r in report.rows(result) if "fixed cost" in r.measure]
    cpu_s["new, fixed cost of a process"] = {"median_s": 0.97, "min_s": 0.9, "max_s": 1.25,
                                             "values_s": [0.9, 0.97, 1.25]}
    (row,) = [r for r in report.rows(result) if "fixed cost" in r.measure]
    assert row.measured == "0.97 s (0.90-1.25)" and row.target == "-"
    assert f"| {row.measure} | - | 0.97 s (0.90-1.25) |" in report.full_table(result)


def _ci_step(name, wall_s, pytest_s, lo, hi, cpu_s=None):
    step = {"step": name, "command": "make x", "wall_s": wall_s, "pytest_s": pytest_s,
            "exit_status": 0, "load_average": {"min": lo, "median": lo, "max": hi, "samples": 3}}
    if cpu_s is not None:
        step["cpu_s"] = cpu_s
    return step


def test_ci_rows_show_each_target_met_or_missed_in_both_tables():
    ci = {"rev": "0123456789abcdef", "complete": True, "ci_run_s": 612.0, "steps": [
        _ci_step("make test, fresh clone", 582.0, 450.0, 1.5, 2.4),
        _ci_step("make check", 30.0, None, 1.9, 2.1),
        _ci_step("make test, again", 354.0, 340.0, 2.0, 2.2)]}
    fresh, test, again = report.ci_rows(ci)
    assert [r.verdict for r in (fresh, test, again)] == ["missed", "missed", "met"]
    assert fresh.measured == "10.2 min (make check 0.5 min; load 1.5-2.4 while it ran)"
    assert test.measured == "9.7 min (pytest 7.5 min, load 1.5-2.4 while it ran)"
    assert "0123456" in fresh.measure
    result = copy.deepcopy(RESULT)
    result["ci"] = ci
    result.setdefault("dates", {})["ci"] = {"measured": "2099-01-01T00:00:00+0000",
                                             "load_average": [2.0, 2.0, 2.0]}
    readme, full = report.readme_table(result), report.full_table(result)
    assert "| `.ci/run` on a fresh clone, wall | <= 10 min | 10.2 min | missed | 2.0 |" in readme
    assert "| `make test` again, wall | <= 6 min | 5.9 min | met | 2.0 |" in readme
    assert f"| {test.measure} | <= 6 min | {test.measured} | missed | 2099-01-01 00:00 UTC |" in full
    # with the steps' CPU seconds: the least wall time that work takes on the cores
    ci["cpus"] = 2
    ci["steps"][0] = _ci_step("make test, fresh clone", 582.0, 450.0, 1.5, 2.4, cpu_s=1110.0)
    assert report.ci_rows(ci)[1].measured == (
        "9.7 min (pytest 7.5 min, 1,110 CPU-s, at least 9.2 min on 2 cores; "
        "load 1.5-2.4 while it ran)")


def test_ci_speed_times_a_make_step_and_reads_pytests_own_clock(tmp_path):
    spec = importlib.util.spec_from_file_location("ci_speed", ROOT / "bench" / "ci_speed.py")
    ci_speed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ci_speed)
    # the test target burns CPU in a child of make's child: its seconds are the step's too
    burn = f"{sys.executable} -c 'sum(i * i for i in range(3_000_000))'"
    (tmp_path / "Makefile").write_text("test:\n\t@echo '....'\n\t@echo '3 passed, 1 skipped in "
                                       f"1.50s (0:00:01)'\n\t@sh -c \"{burn}\"\n"
                                       "bad:\n\t@echo boom >&2; exit 4\n")
    step = ci_speed._step("t", "test", tmp_path, dict(__import__("os").environ))
    assert step["exit_status"] == 0 and step["pytest_s"] == 1.5 and step["wall_s"] > 0
    assert step["cpu_s"] >= 0.05, step["cpu_s"]
    assert step["load_average"]["samples"] >= 1 and "output_tail" not in step
    bad = ci_speed._step("b", "bad", tmp_path, dict(__import__("os").environ))
    assert bad["exit_status"] != 0 and bad["pytest_s"] is None and "boom" in bad["output_tail"]
