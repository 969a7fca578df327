"""aoa-analyze end to end on run files written with pipeline.log_writer.write_run, and the
baseline check. Expected numbers come from analysis.metrics applied to the very arrays
that were written (an independent path around the MCAP round trip, loading and stacking).
"""
from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis import metrics as M
from analysis.load import find_cells, load_cell
from aoa_ipp.model import ModelParams
from aoa_ipp.ukf import UKFParams
from pipeline.build import config_hash
from pipeline.log_format import run_file_name
from pipeline.log_writer import write_run
from tests._step_arrays import with_every_field

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = ("scenario", "planner", "l", "m", "branch", "objective", "runs", "steps", "window_s",
            "band", "avg_objective", "avg_objective_ci", "avg_objective_theoretical",
            "settling_time_s", "settling_time_ci", "settling_time_theoretical_s", "avg_pcrlb",
            "nees_mean", "nees_in_band_fraction", "decision_time_ms_median",
            "decision_time_ms_p95", "runs_used", "runs_failed", "damaged_files")
BEACONS = np.array([[2.2, -3.084], [1.374, 3.006], [-4.75, 4.552]])


def _config(runs, K, l, m, seed=0):
    return {"scenario": {"name": "s1", "duration": float(K), "T": 1.0, "V": 0.03,
                         "omega_max": 0.1, "q": [1e-4] * 3, "sigma2": 6.8e-6,
                         "sigma2_min": 3.04e-4, "d_min": 0.1, "x0": [0.0, 0.0, np.pi],
                         "P0": [2.25, 2.25, 0.0076],
                         "beacons": {"kind": "stationary", "count": 3, "area": 20.0,
                                     "speed": 0.05, "positions": BEACONS.tolist()},
                         "loss": [], "window_s": 100.0},
            "planner": {"name": "lsla", "l": l, "m": m, "objective": "posterior",
                        "branch": "all", "predict_beacons": False},
            "estimator": {"alpha": 1.0, "beta": 2.0, "kappa": 0.0, "redraw": True},
            "runner": {}, "runs": runs, "seed": seed, "out": "x", "experiment": "table2_3"}


def make_cell(d: Path, runs=14, K=300, l=1, m=3, seed=0):
    """A cell of synthetic runs: unicycle truth, errors drawn from N(0, P_k) (a consistent
    filter) with P_k decaying by 8 decades in det. Returns the per-run arrays written."""
    d.mkdir(parents=True, exist_ok=True)
    cfg = _config(runs, K, l, m, seed)
    rng = np.random.default_rng(seed + 100 * l + m)
    t = np.arange(K + 1.0)
    sd = np.sqrt([2.25, 2.25, 0.0076])[None] * (1e-4 + np.exp(-t / 5.0))[:, None]
    P = np.einsum("ki,ij->kij", sd**2, np.eye(3))
    written = []
    for r in range(runs):
        om = rng.uniform(-0.1, 0.1, K + 1)
        truth = np.zeros((K + 1, 3))
        truth[0] = [0.0, 0.0, np.pi]
        for k in range(K):
            ph = truth[k, 2] + 0.5 * om[k]
            truth[k + 1] = [truth[k, 0] + 0.03 * np.cos(ph), truth[k, 1] + 0.03 * np.sin(ph),
                            M.wrap(truth[k, 2] + om[k])]
        est = truth - rng.normal(size=(K + 1, 3)) * sd
        est[:, 2] = M.wrap(est[:, 2])
        heard = np.ones((K + 1, 3), bool)
        heard[0] = False
        bear = np.where(heard, rng.uniform(-np.pi, np.pi, (K + 1, 3)), np.nan)
        arrays = dict(t=t, truth=truth, estimate=est, covariance=P, omega=om, bearings=bear,
                      heard=heard, beacons=np.broadcast_to(BEACONS, (K + 1, 3, 2)).copy(),
                      objective=np.linalg.det(P), decision_time_s=rng.uniform(1e-3, 3e-3, K + 1),
                      plan=np.zeros((K + 1, l, 2)))
        with_every_field(arrays, r)
        write_run(d / run_file_name(r), arrays, config=cfg, seed=seed, run_index=r,
                  model=ModelParams(), ukf=UKFParams(), extras=False)
        written.append(arrays)
    meta = {"format": "aoa_ipp.cell/1", "config": cfg, "seed": seed, "runs": runs,
            "runs_status": {str(r): {"status": "ok", "file": run_file_name(r), "error": None}
                            for r in range(runs)}, "config_hash": config_hash(cfg)}
    (d / "cell.json").write_text(json.dumps(meta))
    return written


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "analysis.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    a = make_cell(root / "l1_m3", l=1, m=3)
    b = make_cell(root / "l2_m3", runs=6, l=2, m=3)
    # damage two files of the first cell: truncate one, flip bytes inside another
    f = root / "l1_m3" / run_file_name(3)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    g = root / "l1_m3" / run_file_name(7)
    data = bytearray(g.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 16] = bytes(x ^ 0xFF for x in data[mid:mid + 16])
    g.write_bytes(bytes(data))
    res = _cli(root, "--bootstrap", "200", "--seed", "3")
    return root, a, b, res


def test_sweep_end_to_end(sweep, tmp_path):
    root, a, b, res = sweep
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    # damaged files reported by name, with what is wrong and the steps lost
    assert "run_0003.mcap" in res.stderr and "run_0007.mcap" in res.stderr
    m = json.loads((root / "l1_m3" / "metrics.json").read_text())
    assert [k for k in m if k in REQUIRED] == list(REQUIRED)  # in this order, new metrics between
    assert m["runs"] == 14 and m["runs_used"] == 12 and m["steps"] == 301
    assert m["duration_s"] == 300.0
    assert m["runs_failed"] == 0
    bad = {p["file"]: p for p in m["damaged_files"]}
    assert set(bad) == {"run_0003.mcap", "run_0007.mcap"}
    for p in bad.values():
        assert p["problem"] and p["steps_lost"] is not None and 0 < p["steps_lost"] <= 301
    # numbers: the metrics of the 12 intact runs computed straight from the written arrays
    keep = [i for i in range(14) if i not in (3, 7)]
    truth = np.stack([a[i]["truth"] for i in keep])
    est = np.stack([a[i]["estimate"] for i in keep])
    P = np.stack([a[i]["covariance"] for i in keep])
    t = a[0]["t"]
    A = M.actual_objective(M.errors(truth, est))
    assert m["window_s"] == 100.0
    assert m["avg_objective"] == pytest.approx(A[t > 200].mean(), rel=1e-12)
    assert m["settling_time_s"] == M.settling_time(A, t, 100.0, 0.05)
    assert m["settling_time_s"] is not None and 0 < m["settling_time_s"] < 150
    Jbar = M.theoretical_objective(P)
    assert m["avg_objective_theoretical"] == pytest.approx(Jbar[t > 200].mean(), rel=1e-12)
    assert m["settling_time_theoretical_s"] == M.settling_time(Jbar, t, 100.0, 0.05)
    assert m["settling"] == "last-exit"
    # --settling first-entry: the same series, the other definition (on a copy of the cell,
    # so the fixture's analysis stays as it is for the other tests)
    other = shutil.copytree(root / "l1_m3", tmp_path / "l1_m3")
    res2 = _cli(other, "--settling", "first-entry", "--bootstrap", "0", "--no-figures")
    assert res2.returncode == 0, res2.stderr
    m2 = json.loads((other / "metrics.json").read_text())
    assert m2["settling"] == "first-entry"
    assert m2["settling_time_s"] == M.settling_time(A, t, 100.0, 0.05, "first-entry")
    assert m2["settling_time_theoretical_s"] == M.settling_time(Jbar, t, 100.0, 0.05, "first-entry")
    # the errors are drawn from N(0, P_k), so the population value of A_k is det P_k:
    # the interval must cover it (it need not cover the sample value, which det biases low)
    lo, hi = m["avg_objective_ci"]
    assert lo < m["avg_objective_theoretical"] < hi
    assert m["nees_mean"] == pytest.approx(M.nees(M.errors(truth, est), P).mean(), rel=1e-9)
    assert m["avg_pcrlb"] is None or m["avg_pcrlb"] > 0
    dts = np.concatenate([a[i]["decision_time_s"] for i in keep]) * 1e3
    assert m["decision_time_ms_median"] == pytest.approx(np.median(dts), rel=1e-9)
    # series, figures
    rows = list(csv.DictReader(open(root / "l1_m3" / "series.csv")))
    assert len(rows) == 301 and float(rows[10]["A"]) == pytest.approx(A[10], rel=1e-12)
    for name in ("objective.png", "trajectory.png", "nees.png"):
        assert (root / "l1_m3" / name).stat().st_size > 5000
    # sweep outputs
    summary = list(csv.DictReader(open(root / "summary.csv")))
    assert [r["cell"] for r in summary] == ["l1_m3", "l2_m3"]
    assert summary[0]["runs_used"] == "12" and summary[1]["runs_used"] == "6"
    md = (root / "table2.md").read_text()
    # 12 and 6 runs of 300 s, window 100 s: not the paper's setup, and a rough look
    assert "(paper, 100 runs x 500 s, window 200 s: 2.89)" in md and "not run" in md
    assert "(paper 2.89)" not in md and "(paper 2.60)" not in md
    assert md.startswith("### Table 2 - average objective (units of 1e-11), scenario 1 - "
                         "rough look: 6 runs\n")
    assert "[95 % interval: bootstrap, log-basic over runs]" in md and "km^4 rad^2" in md
    for name in ("table2", "table3"):
        for ext in ("md", "csv", "tex"):
            text = (root / f"{name}.{ext}").read_text()
            assert "nan" not in text.lower() and "inf" not in text.lower().replace("info", "")
    assert "Table 2" in res.stdout and "Table 3" in res.stdout
    for name in ("avg_objective.png", "decision_time.png", "table2_heatmap.png"):
        assert (root / name).stat().st_size > 5000
    # the output ends with where the figures are and how to view a run
    tail = res.stdout.rstrip().splitlines()[-3:]
    assert tail[0] == "figures: " + ", ".join(
        str(root / n) for n in ("avg_objective.png", "decision_time.png", "table2_heatmap.png",
                                "table3_heatmap.png"))
    assert tail[1] == ("figures of a cell: objective.png, trajectory.png, nees.png in each cell "
                       f"directory, e.g. {root / 'l1_m3'}")
    run = root / "l1_m3" / run_file_name(m["run_index"][0])
    assert tail[2] == f"view a run: aoa-view {run} (without a display: add --save run.rrd)"
    assert run.is_file()
    assert "[1/2]" in res.stderr and "[2/2]" in res.stderr


def test_jobs_change_no_output(sweep, tmp_path):
    """--jobs 1 (in-process) and --jobs 2 (a process pool, cells finishing out of order)
    write the same bytes: every metrics.json, series.csv, summary.csv and table file; a cell
    that cannot be analysed is reported alike in both."""
    outputs = {}
    for jobs in (1, 2):
        root = tmp_path / f"j{jobs}"
        shutil.copytree(sweep[0], root)
        bad = root / "l3_m3"
        make_cell(bad, runs=2, K=20, l=3)
        for f in bad.glob("run_*.mcap"):
            f.write_bytes(f.read_bytes()[:100])
        res = _cli(root, "--bootstrap", "200", "--seed", "3", "--no-figures", "--jobs", jobs)
        assert res.returncode == 1 and "Traceback" not in res.stderr
        assert "l3_m3: FAILED - " in res.stderr and "1 of 3 cells could not be analysed: l3_m3" in res.stderr
        outputs[jobs] = {str(f.relative_to(root)): f.read_bytes().replace(bytes(root), b"ROOT")
                         for f in sorted(root.rglob("*")) if f.suffix in (".json", ".csv", ".md", ".tex")}
    assert outputs[1] == outputs[2]
    assert {"summary.csv", "l1_m3/metrics.json", "l2_m3/series.csv"} <= set(outputs[1])
    res = _cli(sweep[0], "--jobs", "0")
    assert res.returncode == 2 and res.stderr.strip() == "aoa-analyze: --jobs must be >= 1, got 0"


def test_load_cell_report(sweep):
    root = sweep[0]
    cell = load_cell(root / "l1_m3")
    assert cell.n_runs == 12 and list(cell.run_index) == [0, 1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13]
    assert cell.arrays["covariance"].shape == (12, 301, 3, 3)
    rep = cell.report()
    assert "12 of 14 runs" in rep and "run_0003.mcap" in rep and "run_0007.mcap" in rep
    assert find_cells(root) == [root / "l1_m3", root / "l2_m3"]
    assert find_cells(root / "l2_m3") == [root / "l2_m3"]


def test_bad_inputs_one_line_no_traceback(tmp_path):
    res = _cli(tmp_path / "nope")
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert res.stderr.strip().count("\n") == 0 and "no such file" in res.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    res = _cli(empty)
    assert res.returncode != 0 and "Traceback" not in res.stderr and "no cells" in res.stderr
    # a cell whose every file is damaged
    bad = tmp_path / "bad"
    make_cell(bad, runs=2, K=20)
    for f in bad.glob("run_*.mcap"):
        f.write_bytes(f.read_bytes()[:100])
    res = _cli(bad, "--no-figures")
    assert res.returncode != 0 and "Traceback" not in res.stderr
    lines = [s for s in res.stderr.splitlines() if s.startswith("aoa-analyze:")]
    assert len(lines) == 1 and "run_0000.mcap" in lines[0]
    # too few runs: metrics missing with reasons, not NaN
    few = tmp_path / "few"
    make_cell(few, runs=3, K=20)
    res = _cli(few, "--no-figures", "--window-s", "5")
    assert res.returncode == 0, res.stderr
    m = json.loads((few / "metrics.json").read_text())
    assert m["avg_objective"] is None and "4 complete runs" in m["missing"]["avg_objective"]


def test_baselines_check_and_write(sweep, tmp_path):
    root = sweep[0]
    base = tmp_path / "base"
    py = [sys.executable, "-m", "analysis.baselines"]
    w = subprocess.run(py + ["write", str(root), str(base)], cwd=ROOT, capture_output=True, text=True)
    assert w.returncode == 0 and (base / "l1_m3" / "metrics.json").exists()
    ok = subprocess.run(py + ["check", str(root), str(base)], cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "avg_objective" in ok.stdout and "PASS: identical" in ok.stdout
    # a regression: the baseline objective 10x smaller (1 decade > 0.15) and settling +100 s,
    # in a cell without per-run values, so compared within the tolerances of the table
    (base / "l1_m3" / "runs.npz").unlink()
    f = base / "l1_m3" / "metrics.json"
    m = json.loads(f.read_text())
    m["avg_objective"] /= 10
    m["settling_time_s"] += 100
    f.write_text(json.dumps(m))
    # and a baseline cell that has no result
    (base / "gone").mkdir()
    (base / "gone" / "metrics.json").write_text(json.dumps(m))
    bad = subprocess.run(py + ["check", str(root), str(base)], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 1
    lines = bad.stdout.splitlines()
    assert any("l1_m3" in s and "avg_objective " in s and "REGRESSION" in s for s in lines)
    assert any("l1_m3" in s and "settling_time_s" in s and "REGRESSION" in s for s in lines)
    assert any(s.startswith("gone") and "MISSING CELL" in s for s in lines)
    assert any("l2_m3" in s and "avg_objective " in s and s.rstrip().endswith("identical")
               for s in lines)


def test_compare_metric_tolerances():
    from analysis.baselines import compare_metric
    assert compare_metric("avg_objective", 1e-11, 1.4e-11)[0] == "ok"  # log10 1.4 = 0.146
    assert compare_metric("avg_objective", 1e-11, 1.5e-11)[0] == "REGRESSION"
    assert compare_metric("settling_time_s", 180.0, 209.0)[0] == "ok"
    assert compare_metric("settling_time_s", 180.0, 211.0)[0] == "REGRESSION"
    assert compare_metric("settling_time_s", 180.0, None)[0].startswith("REGRESSION")
    assert compare_metric("settling_time_s", None, 180.0)[0] == "new"


def _final_position_rmse_km(c: M.CellData) -> float:
    """RMS over runs of the position error at the last step (km): a metric the table lacks."""
    return float(np.sqrt(np.mean(np.sum(c.errors[:, -1, :2] ** 2, axis=-1))))


@pytest.fixture
def extra_metric(monkeypatch):
    """A metric registered through the public function only (the table restored afterwards)."""
    monkeypatch.setattr(M, "METRICS", dict(M.METRICS))
    return M.register_metric(M.Metric(
        "final_position_rmse_km", _final_position_rmse_km, "km", M.Tolerance("abs", 1e-3), ".4g",
        "RMS position error at the last step", brief="final RMSE {} km"))


def test_a_registered_metric_reaches_every_output(tmp_path, extra_metric, capsys):
    from analysis import baselines
    from analysis.cli import build_parser, main

    key = extra_metric.key
    root = tmp_path / "sweep"
    written = {"l1_m3": make_cell(root / "l1_m3", runs=6, K=60, l=1, m=3),
               "l2_m3": make_cell(root / "l2_m3", runs=5, K=60, l=2, m=3)}
    assert main([str(root), "--no-figures", "--bootstrap", "0"]) == 0
    err = capsys.readouterr().err
    assert "6/6 runs (rough look), " in err and "5/5 runs (rough look), " in err
    summary = {r["cell"]: r for r in csv.DictReader(open(root / "summary.csv"))}
    for cell, arrays in written.items():
        # oracle: the written arrays, one loop over runs
        sq = [np.sum((a["truth"][-1, :2] - a["estimate"][-1, :2]) ** 2) for a in arrays]
        expect = float(np.sqrt(np.mean(sq)))
        m = json.loads((root / cell / "metrics.json").read_text())
        assert m[key] == pytest.approx(expect, rel=1e-12)
        keys = list(m)  # after the table's other main metrics, before the run bookkeeping
        last_main = [x.key for x in M.metrics_in("main") if x.key != key][-1]
        assert keys.index(key) == keys.index(last_main) + 1
        assert float(summary[cell][key]) == m[key]
        assert f"final RMSE {m[key]:.4g} km" in err
    header = next(csv.reader(open(root / "summary.csv")))
    assert header.index(key) == header.index(last_main) + 1
    # the single-cell listing shows it with its unit
    assert main([str(root / "l1_m3"), "--no-figures", "--bootstrap", "0"]) == 0
    out = capsys.readouterr().out.splitlines()
    line = [s for s in out if s.split()[:1] == [key]]
    assert len(line) == 1 and line[0].endswith(" km")
    # 6 runs: a rough look; the listing ends with the brackets, the figures and aoa-view
    assert out[-4:] == [
        f"  rough look: 6 runs (below {M.ROUGH_LOOK_RUNS} the intervals are wide and rest on "
        "few runs)",
        "  [lo, hi]: 95 % interval over runs (docs/MODEL.md §Metrics / Intervals)",
        "figures: none (--no-figures)",
        f"view a run: aoa-view {root / 'l1_m3' / 'run_0000.mcap'} (without a display: add "
        "--save run.rrd)"]
    assert f"{key} [km] (+-0.001): RMS position error" in build_parser().format_help()

    # make check compares it: identical on the same data, else within its tolerance
    base = tmp_path / "base"
    assert baselines.write(root, base) == 2
    rows, ok, identical = baselines.check(root, base)
    assert ok and identical and [r[4:] for r in rows if r[1] == key] == [["0", "-", "identical"]] * 2
    f = base / "l1_m3" / "metrics.json"
    old = json.loads(f.read_text())
    f.write_text(json.dumps(dict(old, **{key: old[key] + 2e-3})))
    rows, ok, identical = baselines.check(root, base)
    assert not ok and [r[5:] for r in rows if r[1] == key] == [
        ["tolerance +-0.001", "REGRESSION"], ["-", "identical"]]
    # a baseline from before the metric existed: reported as new, not a regression
    f.write_text(json.dumps({k: v for k, v in old.items() if k != key}))
    rows, ok, identical = baselines.check(root, base)
    assert ok and not identical and [r[6] for r in rows if r[1] == key] == ["new", "identical"]


def test_a_metric_workers_cannot_receive_is_computed_here(tmp_path, monkeypatch, capsys):
    """A metric registered as a lambda cannot be pickled for --jobs' worker processes: the
    cells are then analysed in this process, which says why, and the metric is computed."""
    from analysis.cli import main

    monkeypatch.setattr(M, "METRICS", dict(M.METRICS))
    M.register_metric(M.Metric("n_runs_lambda", lambda c: float(c.errors.shape[0]), "", None, ".0f",
                               "runs (a lambda)"))
    root = tmp_path / "sweep"
    make_cell(root / "a", runs=5, K=30)
    make_cell(root / "b", runs=4, K=30, l=2)
    assert main([str(root), "--no-figures", "--bootstrap", "0", "--jobs", "2"]) == 0
    err = capsys.readouterr().err
    assert "aoa-analyze: analysing in this process: metric 'n_runs_lambda' cannot be sent" in err
    assert [json.loads((root / c / "metrics.json").read_text())["n_runs_lambda"] for c in "ab"] == [5, 4]


def test_register_metric_refuses_a_key_twice(extra_metric):
    with pytest.raises(ValueError, match="already registered"):
        M.register_metric(extra_metric)
    with pytest.raises(ValueError, match="kind"):
        M.Metric("x", _final_position_rmse_km, "km", None, ".3g", "x", kind="matrix")
