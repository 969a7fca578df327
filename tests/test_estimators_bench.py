"""``bench/estimators.py``: the estimator table over replications is what its ``--table``
mode makes of real analysed cells (aoa-run and aoa-analyze on a small estimators
experiment), its ``--update`` splices the table and its summary into their documents, and
its timing mode measures every estimator of a scenario in turns."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.test_pipeline_e2e import aoa_run

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_estimators", ROOT / "bench" / "estimators.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)

SEEDS = (0, 1)


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    root = tmp_path_factory.mktemp("estimators")
    res = aoa_run("-m", "experiment=estimators", "estimator=ukf,gsukf", "scenario=s1,s2",
                  f"seed={','.join(map(str, SEEDS))}", "runs=4", "runner.workers=1",
                  "scenario.duration=30", "scenario.window_s=10", f"out={root}", cwd=root,
                  timeout=600)
    assert res.returncode == 0, res.stderr
    res = subprocess.run([sys.executable, "-m", "analysis.cli", str(root), "--no-figures",
                          "--bootstrap", "0"], capture_output=True, text=True, timeout=600,
                         cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    return root


def test_table_over_the_seeds_of_real_cells(cells, tmp_path):
    out = tmp_path / "table"
    res = subprocess.run([sys.executable, str(ROOT / "bench" / "estimators.py"), "--table",
                          str(cells), "--table-out", str(out), "--timing",
                          str(tmp_path / "no_timing.json")],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert [(r["scenario"], r["estimator"]) for r in rows] == [
        ("s1", "ukf"), ("s1", "gsukf"), ("s2", "ukf"), ("s2", "gsukf")]
    for r in rows:
        cell_metrics = [json.loads((d / "metrics.json").read_text()) for d in cells.iterdir()
                        if d.is_dir() and f"estimator={r['estimator']}," in d.name
                        and f"scenario={r['scenario']}," in d.name]
        assert r["seeds"] == list(SEEDS) and r["runs"] == 4 * len(SEEDS)
        nees = [m["nees_mean"] for m in cell_metrics]
        assert r["nees_mean"]["median"] == pytest.approx(float(np.median(nees)), rel=1e-12)
        assert r["seeds_in_band"] == sum(m["nees_band"][0] <= m["nees_mean"] <= m["nees_band"][1]
                                         for m in cell_metrics)
        assert r["divergent_runs"] == sum(len(m["divergent_runs"] or []) for m in cell_metrics)
        assert r["cpu_time_vs_ukf"] is None  # no timing file given
    md = out.with_suffix(".md").read_text()
    assert md == bench.table_markdown(rows) and md in res.stdout
    assert md.count("\n") == 2 + len(rows)


def test_update_splices_the_table_and_its_summary(cells, tmp_path):
    rows = bench.replicated_table(cells)
    for r in rows:
        r["cpu_time_vs_ukf"] = 1.0 if r["estimator"] == "ukf" else 1.5 + 0.25 * (r["scenario"] == "s2")
    docs = {}
    for key, name in (("table", "RESULTS.md"), ("summary", "README.md")):
        path, begin, end = bench.DOCS[key]
        copy = tmp_path / name
        copy.write_text(path.read_text())
        docs[key] = (copy, begin, end)
    assert sorted(bench.update_docs(rows, docs)) == sorted(p for p, _, _ in docs.values())
    for key, make in (("table", bench.table_markdown), ("summary", bench.summary_markdown)):
        path, begin, end = docs[key]
        assert path.read_text().split(begin)[1].split(end)[0].strip("\n") == make(rows).strip("\n")
    summary = bench.summary_markdown(rows).splitlines()
    gs = [r for r in rows if r["estimator"] == "gsukf"]
    assert summary[3] == (f"| `gsukf` | {sum(r['seeds_in_band'] for r in gs)}/4 | "
                          f"{sum(r['overconfident_runs'] for r in gs)} / "
                          f"{sum(r['divergent_runs'] for r in gs)} of 16 | 1.5-1.8 |")
    assert bench.update_docs(rows, docs) == []  # nothing left to change


def test_timing_takes_turns_and_keeps_the_least(tmp_path):
    out = tmp_path / "timing.json"
    res = subprocess.run([sys.executable, str(ROOT / "bench" / "estimators.py"), "--runs", "2",
                          "--repeats", "3", "--scenarios", "s2", "--estimators", "ukf", "gsukf",
                          "--out", str(out)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    cells = json.loads(out.read_text())["cells"]
    assert [c["estimator"] for c in cells] == ["ukf", "gsukf"]
    for c in cells:
        assert len(c["cpu_time_per_run_s_all"]) == 3
        assert c["cpu_time_per_run_s"] == min(c["cpu_time_per_run_s_all"])
        assert c["cpu_time_vs_ukf"] == pytest.approx(c["cpu_time_per_run_s"] / cells[0]["cpu_time_per_run_s"])


def test_documents_show_the_committed_table():
    """docs/RESULTS.md's estimator table and README.md's summary are what ``--table
    --update`` made of bench/results/estimators_table.json: a number edited by hand, or a
    table regenerated without ``--update``, fails here."""
    rows = json.loads((ROOT / "bench" / "results" / "estimators_table.json").read_text())["rows"]
    for key, make in (("table", bench.table_markdown), ("summary", bench.summary_markdown)):
        path, begin, end = bench.DOCS[key]
        shown = path.read_text().split(begin)[1].split(end)[0].strip("\n")
        assert shown == make(rows).strip("\n"), \
            f"{path.name} is stale: run python bench/estimators.py --table DIR --update"
