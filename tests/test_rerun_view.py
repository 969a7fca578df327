"""Tests of the Rerun export (analysis/rerun_view.py): the saved .rrd is read back with
``rerun.chunk.RrdReader`` and its entities, row counts and values are checked against
numbers computed here from the input arrays. No viewer is ever spawned."""
from __future__ import annotations

import os
import subprocess
import sys
import types
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

os.environ["RERUN_ANALYTICS"] = "0"

import rerun as rr  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from analysis import metrics as M  # noqa: E402
from analysis import rerun_view as rv  # noqa: E402
from aoa_ipp import bounds  # noqa: E402
from aoa_ipp.model import ModelParams, kinematics  # noqa: E402
from aoa_ipp.trajectory import STEP_FIELDS, STEPS, StepField  # noqa: E402
from tests._step_arrays import with_every_field  # noqa: E402

K, B, P = 30, 3, 3
ROOT = Path(__file__).resolve().parents[1]

# a malformed column must fail the test, not become a warning and a missing entity
rr.set_strict_mode(True)


def synthetic_run(run_index=3, seed=0, K=K, B=B, P=P, fail_at=None):
    """A RunLog-like run: a true path from Eq. 1, an estimate and covariances that need not
    be a filter's (the export does not care), headings straddling +-pi at some steps."""
    rng = np.random.default_rng(seed)
    p = ModelParams()
    omega = rng.uniform(-p.omega_max, p.omega_max, K + 1)
    truth = np.zeros((K + 1, 3))
    truth[0] = [0.0, 0.0, np.pi - 0.01]
    for k in range(K):
        truth[k + 1] = kinematics(truth[k], omega[k], p)
    a = rng.normal(size=(K + 1, 3, 3)) * 0.2
    cov = a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(3)
    est = truth + rng.normal(size=(K + 1, 3)) * 0.1
    est[:, 2] = np.mod(est[:, 2] + np.pi, 2 * np.pi) - np.pi   # some estimates wrap to ~ -pi
    beacons = rng.uniform(-10, 10, (1, B, 2)) + 0.05 * np.arange(K + 1)[:, None, None]
    heard = rng.random((K + 1, B)) > 0.3
    heard[0] = False
    bearings = np.where(heard, rng.uniform(-np.pi, np.pi, (K + 1, B)), np.nan)
    arrays = dict(t=np.arange(K + 1) * p.T, truth=truth, estimate=est, covariance=cov,
                  omega=omega, bearings=bearings, heard=heard, beacons=beacons,
                  objective=np.linalg.det(cov), decision_time_s=rng.uniform(0, 1e-3, K + 1),
                  plan=rng.normal(size=(K + 1, P, 2)))
    if fail_at is not None:
        for name in ("truth", "estimate", "covariance", "objective", "plan"):
            arrays[name][fail_at + 1:] = np.nan
    model = {f: getattr(p, f) for f in ("V", "T", "omega_max", "q", "sigma2", "sigma2_min",
                                        "d_min")}
    config = {"scenario": {"P0": [2.25, 2.25, 0.0076], "T": p.T, "V": p.V}}
    return types.SimpleNamespace(path=None, run_index=run_index, seed=0, config=config,
                                 model=model, arrays=with_every_field(arrays, seed), damage=None)


def record(runs, path):
    rec = rr.RecordingStream("aoa_ipp_test", make_default=False)
    rec.save(path, default_blueprint=rv.make_blueprint())
    notes = rv.log_runs(runs, rec)
    rec.flush()
    rec.disconnect()
    return notes


def read_back(path):
    """entity path -> {"chunks": n temporal chunks, "rows": [...], "static": [...]}, where a
    row is a dict of its columns (python values)."""
    out = defaultdict(lambda: {"chunks": 0, "rows": [], "static": []})
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols = {name: batch.column(name).to_pylist() for name in batch.schema.names
                if name != "rerun.controls.RowId"}
        rows = [dict(zip(cols, values)) for values in zip(*cols.values())]
        entry = out[chunk.entity_path]
        if chunk.is_static:
            entry["static"].extend(rows)
        else:
            entry["chunks"] += 1
            entry["rows"].extend(rows)
    for entry in out.values():
        entry["rows"].sort(key=lambda r: r["step"])
    return out


def series(data, path):
    rows = data[path]["rows"]
    return (np.array([r["step"] for r in rows]),
            np.array([r["Scalars:scalars"][0] for r in rows]))


# ------------------------------------------------------------------------------------------

def test_ellipse_points_lie_at_one_sigma():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.01 * np.eye(2)
    mean = rng.normal(size=(5, 2)) * 10
    ring = rv.covariance_ellipse(mean, cov, n_points=64)
    assert ring.shape == (5, 65, 2)
    np.testing.assert_allclose(ring[:, 0], ring[:, -1])
    d = ring - mean[:, None]
    maha = np.einsum("rni,rij,rnj->rn", d, np.linalg.inv(cov), d)
    np.testing.assert_allclose(maha, 1.0, rtol=1e-12)
    # point 0 on the major axis, point 16 (t = pi/2) on the minor axis
    lam = np.linalg.eigvalsh(cov)
    np.testing.assert_allclose(np.linalg.norm(d[:, 0], axis=-1), np.sqrt(lam[:, 1]), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d[:, 16], axis=-1), np.sqrt(lam[:, 0]), rtol=1e-12)
    two = rv.covariance_ellipse(mean, cov, n_sigma=2.0) - mean[:, None]
    np.testing.assert_allclose(two, 2 * d, atol=1e-12)


def test_nees_of_one_run_matches_loop_with_wrapped_heading():
    """The viewer's NEES series: analysis.metrics on one run's (K+1, 3) arrays."""
    run = synthetic_run()
    a = run.arrays
    got = M.nees(M.errors(a["truth"], a["estimate"]), a["covariance"])
    for k in range(K + 1):
        e = a["truth"][k] - a["estimate"][k]
        while e[2] >= np.pi:
            e[2] -= 2 * np.pi
        while e[2] < -np.pi:
            e[2] += 2 * np.pi
        assert abs(e[2]) < 1.0   # the raw difference wrapped across +-pi at some steps
        assert got[k] == pytest.approx(e @ np.linalg.inv(a["covariance"][k]) @ e, rel=1e-10)
    assert np.isnan(M.nees(M.errors(a["truth"][:1], a["estimate"][:1]),
                           np.full((1, 3, 3), np.nan)))[0]


def test_recording_content_of_one_run(tmp_path):
    run = synthetic_run(run_index=3)
    a = run.arrays
    path = tmp_path / "one.rrd"
    notes = record([run], path)
    data = read_back(path)
    base = "/map/run_0003"
    for entity in ("beacons", "truth/position", "truth/heading", "estimate/position",
                   "estimate/ellipse", "bearings", "plan/branch", "plan/waypoints"):
        assert len(data[f"{base}/{entity}"]["rows"]) == K + 1, entity
    # bulk data went through send_columns: one temporal chunk per entity
    assert data[f"{base}/estimate/ellipse"]["chunks"] == 1
    assert data["/series/log10_det/run_0003/det_P"]["chunks"] == 1

    # timelines: step sequence and time as a duration
    rows = data[f"{base}/beacons"]["rows"]
    assert [r["step"] for r in rows] == list(range(K + 1))
    assert [r["time"].total_seconds() for r in rows] == pytest.approx(a["t"])

    # B beacons per step at the logged positions (float32), coloured by heard
    for k, r in enumerate(rows):
        np.testing.assert_allclose(np.array(r["Points2D:positions"]), a["beacons"][k], rtol=1e-6)
        colours = np.array(r["Points2D:colors"], dtype=np.uint32)
        expect = [0x28C850FF if h else 0x969696FF for h in a["heard"][k]]
        assert colours.tolist() == expect

    # the ellipse: 65 points, at Mahalanobis distance 1 from the estimate under P_xy
    for k, r in enumerate(data[f"{base}/estimate/ellipse"]["rows"]):
        (strip,) = r["LineStrips2D:strips"]
        strip = np.array(strip, dtype=float)
        assert strip.shape == (rv.ELLIPSE_POINTS + 1, 2)
        d = strip - a["estimate"][k, :2]
        maha = np.einsum("ni,ij,nj->n", d, np.linalg.inv(a["covariance"][k, :2, :2]), d)
        np.testing.assert_allclose(maha, 1.0, rtol=1e-4)
        lam_max = np.linalg.eigvalsh(a["covariance"][k, :2, :2])[1]
        assert np.abs(d).max() <= np.sqrt(lam_max) * (1 + 1e-5)

    # bearings: one ray per heard beacon, from the estimate along heading + bearing
    for k, r in enumerate(data[f"{base}/bearings"]["rows"]):
        strips = r["LineStrips2D:strips"] or []
        heard = np.flatnonzero(a["heard"][k])
        assert len(strips) == len(heard)
        for strip, i in zip(strips, heard):
            s = np.array(strip)
            ang = a["estimate"][k, 2] + a["bearings"][k, i]
            v = s[1] - s[0]
            np.testing.assert_allclose(s[0], a["estimate"][k, :2], rtol=1e-6, atol=1e-6)
            assert np.hypot(*v) == pytest.approx(
                np.hypot(*(a["beacons"][k, i] - a["estimate"][k, :2])), rel=1e-5)
            assert np.arctan2(v[1], v[0]) == pytest.approx(np.arctan2(np.sin(ang), np.cos(ang)),
                                                            abs=1e-5)

    # plan: estimate followed by the P waypoints
    for k, r in enumerate(data[f"{base}/plan/branch"]["rows"]):
        (strip,) = r["LineStrips2D:strips"]
        expect = np.vstack([a["estimate"][k, :2], a["plan"][k]])
        np.testing.assert_allclose(np.array(strip), expect, rtol=1e-5, atol=1e-6)
    # whole paths are static strips
    (path_row,) = data[f"{base}/truth/path"]["static"]
    np.testing.assert_allclose(np.array(path_row["LineStrips2D:strips"][0]), a["truth"][:, :2],
                               rtol=1e-6, atol=1e-6)

    # time series against independent computations
    steps, det = series(data, "/series/log10_det/run_0003/det_P")
    assert steps.tolist() == list(range(K + 1))
    np.testing.assert_allclose(det, np.log10(np.linalg.det(a["covariance"])), rtol=1e-10)
    e = a["truth"] - a["estimate"]
    e[:, 2] = np.angle(np.exp(1j * e[:, 2]))
    _, head = series(data, "/series/heading_error_rad/run_0003")
    np.testing.assert_allclose(head, e[:, 2], atol=1e-12)
    _, pos = series(data, "/series/position_error_km/run_0003")
    np.testing.assert_allclose(pos, np.hypot(e[:, 0], e[:, 1]), rtol=1e-12)
    _, ne = series(data, "/series/nees/run_0003")
    np.testing.assert_allclose(ne, [ek @ np.linalg.solve(pk, ek)
                                    for ek, pk in zip(e, a["covariance"])], rtol=1e-9)
    for key in ("omega", "decision_time_s"):
        _, val = series(data, f"/series/{key}/run_0003")
        np.testing.assert_allclose(val, a[key], rtol=1e-12)
    _, val = series(data, "/series/objective/run_0003")
    np.testing.assert_allclose(val, np.log10(np.linalg.det(a["covariance"])), rtol=1e-10)
    _, band = series(data, "/series/nees/chi2_95/upper")
    assert band.tolist() == pytest.approx([9.348403604496149] * 2)

    assert notes == []  # nothing skipped, the PCRLB included
    p0 = np.diag(run.config["scenario"]["P0"])
    ref = bounds.pcrlb(a["truth"], a["omega"], a["beacons"], a["heard"], p0, ModelParams())
    _, got = series(data, "/series/log10_det/run_0003/pcrlb")
    np.testing.assert_allclose(got, np.log10(np.linalg.det(ref)), rtol=1e-9)

    # a blueprint with the map and the time series is stored beside the recording
    assert RrdReader(path).blueprints()


def test_failed_run_drops_rows_after_the_fault(tmp_path):
    run = synthetic_run(run_index=5, fail_at=12)
    path = tmp_path / "failed.rrd"
    record([run], path)
    data = read_back(path)
    steps, _ = series(data, "/series/log10_det/run_0005/det_P")
    assert steps.tolist() == list(range(13))
    for entity in ("estimate/ellipse", "estimate/position", "truth/position", "truth/heading",
                   "plan/branch", "bearings"):
        assert len(data[f"/map/run_0005/{entity}"]["rows"]) == 13, entity
    assert len(data["/map/run_0005/beacons"]["rows"]) == K + 1   # beacons stay finite
    steps, _ = series(data, "/series/omega/run_0005")
    assert len(steps) == K + 1


def test_objective_is_raw_when_it_can_be_negative(tmp_path):
    run = synthetic_run(run_index=2)
    run.config["planner"] = {"name": "lsla", "objective": "logdet"}
    run.arrays["objective"] = np.log(np.linalg.det(run.arrays["covariance"]))
    record([run], tmp_path / "logdet.rrd")
    data = read_back(tmp_path / "logdet.rrd")
    _, val = series(data, "/series/objective/run_0002")
    np.testing.assert_allclose(val, run.arrays["objective"], rtol=1e-12)
    assert data["/series/objective/run_0002"]["static"][0]["SeriesLines:names"] == ["run 2"]


def test_runs_are_overlaid(tmp_path):
    runs = [synthetic_run(run_index=i, seed=i) for i in (0, 4, 11)]
    path = tmp_path / "cell.rrd"
    record(runs, path)
    data = read_back(path)
    for i in (0, 4, 11):
        name = f"run_{i:04d}"
        assert len(data[f"/map/{name}/estimate/ellipse"]["rows"]) == K + 1
        assert len(data[f"/series/nees/{name}"]["rows"]) == K + 1
        (style,) = data[f"/series/nees/{name}"]["static"]
        assert style["SeriesLines:names"] == [f"run {i}"]
    runs_on_map = {p.split("/")[2] for p in data if p.startswith("/map/")}
    assert runs_on_map == {"run_0000", "run_0004", "run_0011"}
    colours = {data[f"/series/nees/run_{i:04d}"]["static"][0]["SeriesLines:colors"][0]
               for i in (0, 4, 11)}
    assert len(colours) == 3


def test_a_declared_per_step_scalar_gets_its_time_series(tmp_path):
    extra = StepField("extra_score", (STEPS,), "float64", "–", "a float per step",
                      max(f.number for f in STEP_FIELDS) + 1, "double")
    fields = STEP_FIELDS + (extra,)
    run = synthetic_run(run_index=3)
    run.arrays["extra_score"] = np.where(np.arange(K + 1) > 0, np.arange(K + 1) ** 2.0, np.nan)
    rec = rr.RecordingStream("aoa_ipp_test", make_default=False)
    rec.save(tmp_path / "extra.rrd", default_blueprint=rv.make_blueprint(fields))
    rv.log_runs([run], rec, fields)
    rec.flush()
    rec.disconnect()
    steps, val = series(read_back(tmp_path / "extra.rrd"), "/series/extra_score/run_0003")
    assert steps.tolist() == list(range(1, K + 1))          # the NaN at k = 0 is not drawn
    np.testing.assert_array_equal(val, np.arange(1, K + 1) ** 2.0)
    assert ("extra_score", "extra_score") in rv.series_views(fields)
    assert "extra_score" not in dict(rv.series_views())
    # every per-step numeric scalar run field of the declaration has a view, in its order
    views = [key for key, _ in rv.series_views()][len(rv.DERIVED_SERIES):]
    assert views == [f.name for f in STEP_FIELDS if f.scope == "run" and f.dims == (STEPS,)
                     and f.dtype != "bool"]
    assert views[:3] == ["omega", "objective", "decision_time_s"]


def test_analytics_are_off_for_the_process():
    assert os.environ["RERUN_ANALYTICS"] == "0"


def test_missing_path_exits_nonzero(tmp_path, capsys):
    assert rv.main([str(tmp_path / "nope.mcap"), "--save", str(tmp_path / "x.rrd")]) == 1
    err = capsys.readouterr().err
    assert "nope.mcap" in err and "Traceback" not in err
    assert not (tmp_path / "x.rrd").exists()


# ------------------------------------------------------------------------------------------
# real MCAP files through pipeline.log_writer / log_reader and the command line

def write_mcap(path, run, K=K):
    from aoa_ipp.ukf import UKFParams
    from pipeline.log_writer import write_run

    config = {"scenario": {"P0": run.config["scenario"]["P0"], "T": 1.0, "duration": float(K)}}
    return write_run(path, run.arrays, config=config, seed=0, run_index=run.run_index,
                     model=ModelParams(), ukf=UKFParams())


@pytest.fixture
def cell(tmp_path):
    """A cell directory: runs 0 and 1 intact, run 2 truncated mid-file, run 3 garbage."""
    d = tmp_path / "cell"
    d.mkdir()
    write_mcap(d / "run_0000.mcap", synthetic_run(run_index=0, seed=0))
    write_mcap(d / "run_0001.mcap", synthetic_run(run_index=1, seed=1))
    long = write_mcap(tmp_path / "long.mcap", synthetic_run(run_index=2, seed=2, K=400), K=400)
    data = long.read_bytes()
    (d / "run_0002.mcap").write_bytes(data[: len(data) // 2])
    (d / "run_0003.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00garbage" * 10)
    (d / "cell.json").write_text("{}")
    return d


def test_single_mcap_run_round_trip(tmp_path, capsys):
    run = synthetic_run(run_index=7, seed=3)
    f = write_mcap(tmp_path / "run_0007.mcap", run)
    out = tmp_path / "view" / "run.rrd"
    assert rv.main([str(f), "--save", str(out)]) == 0
    assert "Traceback" not in capsys.readouterr().err
    data = read_back(out)
    steps, det = series(data, "/series/log10_det/run_0007/det_P")
    assert steps.tolist() == list(range(K + 1))
    np.testing.assert_allclose(det, np.log10(np.linalg.det(run.arrays["covariance"])),
                               rtol=1e-10)
    rows = data["/map/run_0007/beacons"]["rows"]
    assert len(rows) == K + 1 and all(len(r["Points2D:positions"]) == B for r in rows)


def test_cell_overlays_runs_and_reports_damage(cell, tmp_path, capsys):
    out = tmp_path / "cell.rrd"
    assert rv.main([str(cell), "--save", str(out), "--max-runs", "0"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    damaged = [ln for ln in lines if "run_0002.mcap" in ln]
    unreadable = [ln for ln in lines if "run_0003.mcap" in ln]
    assert len(damaged) == 1 and "damaged" in damaged[0] and "truncated" in damaged[0]
    assert len(unreadable) == 1 and "unreadable" in unreadable[0]
    data = read_back(out)
    assert {p.split("/")[2] for p in data if p.startswith("/map/")} == {
        "run_0000", "run_0001", "run_0002"}
    for i in (0, 1):
        assert len(data[f"/series/nees/run_{i:04d}"]["rows"]) == K + 1
    from pipeline.log_reader import read_run
    recovered = read_run(cell / "run_0002.mcap").n_steps
    assert 0 < recovered < 401
    assert len(data["/series/nees/run_0002"]["rows"]) == recovered
    assert len(data["/map/run_0002/estimate/ellipse"]["rows"]) == recovered


def test_max_runs_limits_the_overlay(cell, tmp_path, capsys):
    out = tmp_path / "two.rrd"
    assert rv.main([str(cell), "--save", str(out), "--max-runs", "2"]) == 0
    assert "showing 2 of 4 runs" in capsys.readouterr().err
    data = read_back(out)
    assert {p.split("/")[2] for p in data if p.startswith("/map/")} == {"run_0000", "run_0001"}


def test_nothing_readable_exits_nonzero(cell, tmp_path, capsys):
    out = tmp_path / "bad.rrd"
    assert rv.main([str(cell / "run_0003.mcap"), "--save", str(out)]) == 1
    err = capsys.readouterr().err
    assert "run_0003.mcap" in err and "Traceback" not in err
    empty = tmp_path / "empty_cell"
    empty.mkdir()
    assert rv.main([str(empty), "--save", str(out)]) == 1
    assert "no run files" in capsys.readouterr().err


def console_script_command(name="aoa-view"):
    """The installed console script when it runs the entry point pyproject.toml declares;
    else the same call pip's generated script makes (a venv installed from an older
    pyproject still has a stale script until `make venv` reinstalls)."""
    import tomllib

    target = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"][name]
    module, func = target.split(":")
    exe = Path(sys.executable).with_name(name)
    if exe.exists() and f"from {module} import {func}" in exe.read_text():
        return [str(exe)]
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())"]


def test_console_script(cell, tmp_path):
    cmd = console_script_command()
    out = tmp_path / "cli.rrd"
    env = dict(os.environ, RERUN_ANALYTICS="0")
    proc = subprocess.run([*cmd, str(cell / "run_0001.mcap"), "--save", str(out)],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    data = read_back(out)
    assert len(data["/series/log10_det/run_0001/det_P"]["rows"]) == K + 1
    proc = subprocess.run([*cmd, str(cell / "run_0003.mcap"), "--save", str(out)],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert proc.returncode == 1
    assert len(proc.stderr.strip().splitlines()) == 2 and "Traceback" not in proc.stderr


# ------------------------------------------------------------------------------------------
# the analysis of a cell and of a sweep

@pytest.fixture(scope="module")
def analysed_sweep(tmp_path_factory):
    """Two analysed cells of the Tables 2-3 grid (synthetic runs through the real log writer
    and aoa-analyze); returns (root, {cell: the arrays written})."""
    from tests.test_analyze_cli import _cli, make_cell

    root = tmp_path_factory.mktemp("view_sweep")
    written = {"l1_m3": make_cell(root / "l1_m3", runs=12, K=200, l=1, m=3),
               "l2_m3": make_cell(root / "l2_m3", runs=12, K=200, l=2, m=3)}
    res = _cli(root, "--no-figures", "--bootstrap", "100")
    assert res.returncode == 0, res.stdout + res.stderr
    return root, written


def _documents(data, path):
    return [r["TextDocument:text"][0] for r in data[path]["static"] if r.get("TextDocument:text")]


def test_cell_view_shows_the_analysis(analysed_sweep, tmp_path, capsys):
    import json

    root, written = analysed_sweep
    out = tmp_path / "cell.rrd"
    assert rv.main([str(root / "l1_m3"), "--save", str(out), "--max-runs", "2"]) == 0
    assert "the cell's analysis" in capsys.readouterr().err
    data = read_back(out)
    # A_k and Jbar_k from the written arrays (all 12 runs, not only the 2 shown)
    runs = written["l1_m3"]
    truth = np.stack([r["truth"] for r in runs])
    est = np.stack([r["estimate"] for r in runs])
    cov = np.stack([r["covariance"] for r in runs])
    e = M.errors(truth, est)
    A = M.actual_objective(e)
    steps, got = series(data, "/analysis/objective/A")
    np.testing.assert_allclose(got, np.log10(A[steps]), rtol=1e-10)
    steps, got = series(data, "/analysis/objective/Jbar")
    assert len(steps) == 201
    np.testing.assert_allclose(got, np.log10(np.linalg.det(cov).mean(0)), rtol=1e-10)
    assert len(data["/analysis/objective/pcrlb"]["rows"]) == 201
    # the settling time: one marker at that time, on A_k
    m = json.loads((root / "l1_m3" / "metrics.json").read_text())
    t = np.arange(201.0)
    settling = M.settling_time(A, t, m["window_s"], m["band"])
    assert settling == m["settling_time_s"]
    rows = data["/analysis/objective/settling"]["rows"]
    assert len(rows) == 1 and rows[0]["time"] is not None and rows[0]["step"] == int(settling)
    assert rows[0]["Scalars:scalars"][0] == pytest.approx(np.log10(A[int(settling)]))
    events = data["/analysis/events"]["rows"]
    assert len(events) == 1 and f"t = {settling:g} s" in events[0]["TextLog:text"][0]
    # mean NEES and the band of a 12-run mean
    steps, got = series(data, "/analysis/nees/mean")
    np.testing.assert_allclose(got, M.nees(e, cov).mean(0)[steps], rtol=1e-10)
    lo, hi = M.nees_band(12)
    assert series(data, "/analysis/nees/lower")[1] == pytest.approx(np.full(201, lo))
    assert series(data, "/analysis/nees/upper")[1] == pytest.approx(np.full(201, hi))
    # the metrics document: every metric of the table, values as metrics.json has them
    (doc,) = _documents(data, "/analysis/metrics")
    for key, metric in M.METRICS.items():
        assert f"| `{key}` |" in doc
    assert f"| `avg_objective` | {M.METRICS['avg_objective'].format(m['avg_objective'])} |" in doc
    assert "| `avg_objective_ci` | [" in doc  # the intervals come from metrics.json
    # the runs are still there
    assert len(data["/series/nees/run_0000"]["rows"]) == 201


def test_sweep_view_overlays_cells_and_shows_the_tables(analysed_sweep, tmp_path, capsys):
    import csv

    from analysis.tables import PAPER_TABLE2

    root, written = analysed_sweep
    out = tmp_path / "sweep.rrd"
    assert rv.main([str(root), "--save", str(out)]) == 0
    assert "2 analysed cell(s)" in capsys.readouterr().err
    data = read_back(out)
    for cell in ("l1_m3", "l2_m3"):
        with open(root / cell / "series.csv") as f:
            A = np.array([float(r["A"]) for r in csv.DictReader(f)])
        steps, got = series(data, f"/sweep/A/{cell}")
        np.testing.assert_allclose(got, np.log10(A[steps]), rtol=1e-12)
        assert len(steps) == 201
    assert not any(p.startswith("/map/") for p in data)  # the analysis only
    (t2,) = _documents(data, "/sweep/table2")
    (t3,) = _documents(data, "/sweep/table3")
    assert t2 == (root / "table2.md").read_text() and t3 == (root / "table3.md").read_text()
    assert "Table 2" in t2 and f"{PAPER_TABLE2[(1, 3)]:.2f}" in t2
    (summary,) = _documents(data, "/sweep/summary")
    assert "l1_m3" in summary and "l2_m3" in summary


def test_sweep_view_without_analysis_exits_nonzero(tmp_path, capsys):
    from tests.test_analyze_cli import make_cell

    make_cell(tmp_path / "sweep" / "a", runs=4, K=20)
    make_cell(tmp_path / "sweep" / "b", runs=4, K=20, l=2)
    assert rv.main([str(tmp_path / "sweep"), "--save", str(tmp_path / "x.rrd")]) == 1
    assert "no analysed cell" in capsys.readouterr().err
