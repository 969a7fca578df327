"""Replications (cells that differ only in seed): the order-statistic interval for the median
against its exact binomial coverage, and aoa-analyze's grouping end to end."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy import stats

from analysis.replications import median_interval, summarize_group
from tests.test_analyze_cli import _cli, make_cell


@pytest.mark.parametrize("n, j", [(6, 1), (10, 2), (20, 6), (40, 14)])
def test_median_interval_order_statistics_and_exact_coverage(n, j):
    """Closed form: [x_(j), x_(n+1-j)] with the largest j of coverage >= 95 %."""
    x = np.arange(1.0, n + 1)[::-1]  # unsorted input
    lo, hi, cov = median_interval(x)
    expected = 1 - 2 * stats.binom.cdf(j - 1, n, 0.5)
    assert (lo, hi) == (j, n + 1 - j) and cov == pytest.approx(expected, abs=1e-14)
    assert cov >= 0.95 and 1 - 2 * stats.binom.cdf(j, n, 0.5) < 0.95  # j + 1 falls short


def test_median_interval_below_six_replications_reports_its_coverage():
    lo, hi, cov = median_interval([3.0, 1.0, 5.0, 2.0, 4.0])
    assert (lo, hi) == (1.0, 5.0) and cov == pytest.approx(1 - 2 / 32)
    assert all(np.isnan(median_interval([1.0])))


@pytest.mark.parametrize("n", [5, 10, 15])
def test_median_interval_covers_the_true_median_as_stated(n):
    """Monte Carlo on skewed synthetic data (log-normal, median exp(mu) = e): the empirical
    coverage matches the stated exact coverage within 4 binomial standard errors."""
    rng = np.random.default_rng(n)
    trials = 4000
    data = np.exp(1.0 + 1.5 * rng.standard_normal((trials, n)))
    hits, stated = 0, None
    for row in data:
        lo, hi, stated = median_interval(row)
        hits += lo <= np.e <= hi
    rate = hits / trials
    se = np.sqrt(stated * (1 - stated) / trials)
    assert abs(rate - stated) <= 4 * se + 1e-3, (rate, stated)


def test_summarize_group_is_the_median_over_replications():
    rows = [{"seed": s, "avg_objective": v, "avg_objective_ci": [v / 2, 2 * v],
             "settling_time_s": st} for s, v, st in
            [(0, 1e-11, 100.0), (1, 3e-11, 180.0), (2, 2e-11, None), (3, 5e-11, 240.0)]]
    s = summarize_group(rows)
    a = s["metrics"]["avg_objective"]
    assert s["seeds"] == [0, 1, 2, 3] and a["n"] == 4
    assert a["median"] == pytest.approx(2.5e-11)
    assert (a["q25"], a["q75"]) == pytest.approx(tuple(np.percentile([1, 2, 3, 5], [25, 75]) * 1e-11))
    assert a["median_ci"] == [1e-11, 5e-11] and a["coverage"] == pytest.approx(1 - 2 / 16)
    assert a["within_ci"] == pytest.approx([1.25e-11, 5e-11])
    assert s["metrics"]["settling_time_s"]["median"] == 180.0  # the missing one left out


def test_aoa_analyze_groups_cells_that_differ_only_in_seed(tmp_path):
    root = tmp_path / "sweep"
    seeds = (0, 1, 2)
    for l in (1, 2):
        for seed in seeds:
            make_cell(root / f"planner.l={l},planner.m=3,seed={seed}", runs=6, l=l, seed=seed)
    res = _cli(root, "--bootstrap", "50", "--no-figures")
    assert res.returncode == 0, res.stderr
    cells = {}
    for path in root.glob("*/metrics.json"):
        m = json.loads(path.read_text())
        cells[path.parent.name] = m
        assert m["seed"] == int(path.parent.name[-1])
    rows = list(csv.DictReader(open(root / "replications.csv")))
    assert len(rows) == 2 and {r["replications"] for r in rows} == {"3"}
    for row in rows:
        l = row["label"].split("l=")[1].split()[0]
        own = [cells[f"planner.l={l},planner.m=3,seed={s}"] for s in seeds]
        vals = [m["avg_objective"] for m in own]
        assert float(row["avg_objective_median"]) == pytest.approx(np.median(vals), rel=1e-12)
        assert float(row["avg_objective_median_low"]) == pytest.approx(min(vals), rel=1e-12)
        assert float(row["avg_objective_coverage"]) == pytest.approx(0.75)
        assert row["seeds"] == "0 1 2"
    # Tables 2-3 show the replicated medians
    table2 = (root / "table2.md").read_text()
    assert "median of 3 replications of 6 runs" in table2
    own = [cells[f"planner.l=1,planner.m=3,seed={s}"]["avg_objective"] for s in seeds]
    assert f"{np.median(own) / 1e-11:.3g}" in table2 or f"{np.median(own) / 1e-11:.2f}" in table2
    assert "3 replications (seeds 0, 1, 2)" in res.stdout


def test_settling_report_gives_both_definitions_per_band(tmp_path):
    """analysis.settling: every (series, definition, band) of a cell equals settling_time
    on the series computed from the very arrays written."""
    from analysis import metrics as M
    from analysis.settling import BANDS, settling_rows, to_markdown

    written = make_cell(tmp_path / "c", runs=6)
    truth = np.stack([w["truth"] for w in written])
    est = np.stack([w["estimate"] for w in written])
    A = M.actual_objective(M.errors(truth, est))
    t = written[0]["t"]
    (row,) = settling_rows(tmp_path / "c")
    assert row["runs"] == 6 and row["window_s"] == 100.0
    for d in M.SETTLING_DEFINITIONS:
        for b in BANDS:
            want = M.settling_time(A, t, 100.0, b, d)
            got = row["values"][("A", d, b)]
            assert got == want or (np.isnan(got) and np.isnan(want))
    assert to_markdown([row]).count("\n") == 4  # header, rule, A, Jbar


def test_paired_effects_pair_by_seed():
    from analysis.replications import paired_effects

    base = {s: {"avg_objective": v, "settling_time_s": t, "nees_mean": 3.0}
            for s, v, t in [(0, 1.0, 100.0), (1, 2.0, 150.0), (2, 4.0, 120.0), (3, 1.0, 90.0)]}
    opt = {s: {"avg_objective": f * base[s]["avg_objective"],
               "settling_time_s": base[s]["settling_time_s"] + d, "nees_mean": 3.5}
           for s, f, d in [(0, 2.0, 10.0), (1, 3.0, -20.0), (2, 2.5, 0.0)]}
    opt[4] = {"avg_objective": 9.0, "settling_time_s": 1.0, "nees_mean": 9.0}
    e = paired_effects(base, opt)
    assert e["seeds"] == [0, 1, 2]  # seed 3 has no option, seed 4 no baseline
    assert e["factor"]["median"] == pytest.approx(2.5) and e["factor"]["median_ci"] == pytest.approx([2.0, 3.0])
    assert e["shift_s"]["values"] == [10.0, -20.0, 0.0] and e["shift_s"]["median"] == 0.0
    assert e["nees_shift"]["median"] == pytest.approx(0.5) and e["factor"]["coverage"] == 0.75
