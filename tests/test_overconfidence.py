"""The transient-overconfidence monitor (analysis.metrics.overconfident_runs, nis_alarm_runs):
closed-form answers on synthetic NEES and NIS series, and a real logged cell."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from analysis import metrics as M


def _nees_with_block(n_steps, start, length, value, base=3.0):
    q = np.full(n_steps + 1, base)
    q[start:start + length] = value
    return q


def test_stretch_means_equal_a_brute_force_loop():
    rng = np.random.default_rng(0)
    x = rng.exponential(3.0, size=(4, 57))
    w = rng.integers(0, 4, size=(4, 57)).astype(float)
    for steps in (1, 5, 20, 57):
        got = M.stretch_means(x, steps)
        brute = np.array([[x[i, j:j + steps].mean() for j in range(57 - steps + 1)] for i in range(4)])
        np.testing.assert_allclose(got, brute, rtol=1e-12)
        got_w = M.stretch_means(x, steps, weights=w)
        brute_w = np.array([[x[i, j:j + steps].sum() / w[i, j:j + steps].sum()
                             if w[i, j:j + steps].sum() > 0 else np.nan
                             for j in range(57 - steps + 1)] for i in range(4)])
        np.testing.assert_allclose(got_w, brute_w, rtol=1e-12)
    assert M.stretch_means(x, 58).shape == (4, 0)


@pytest.mark.parametrize("length,value", [(10, 180.0), (10, 169.0), (10, 167.0), (50, 36.0),
                                          (50, 35.0), (100, 20.5), (100, 19.9), (150, 21.0)])
def test_a_block_of_high_nees_is_flagged_exactly_when_its_stretch_mean_exceeds_the_threshold(length, value):
    """NEES 3 everywhere but a block of ``length`` steps at ``value``: the largest mean over
    w = 100 consecutive steps is (min(L, w) value + (w - min(L, w)) 3) / w."""
    w, thr = M.OVERCONFIDENCE_STEPS, M.OVERCONFIDENCE_NEES
    t = np.arange(301, dtype=float)
    q = _nees_with_block(300, 30, length, value)[None]
    m = min(length, w)
    expect = (m * value + (w - m) * 3.0) / w > thr
    assert bool(M.overconfident_runs(q, t, 100.0)[0]) == expect
    # the same block inside the final window with a mean above 100 there is divergence instead
    q2 = _nees_with_block(300, 150, 151, 1e4)[None]
    assert M.divergent_runs(q2, t, 100.0)[0] and not M.overconfident_runs(q2, t, 100.0)[0]


def test_the_prior_step_is_not_a_stretch_and_nan_is_not_a_flag():
    t = np.arange(101, dtype=float)
    q = np.full((2, 101), 3.0)
    q[0, 0] = 1e6           # k = 0 is the initial draw, not a filter output
    q[1, 40:45] = np.nan    # singular covariance mid-run, not in the final window
    assert not M.overconfident_runs(q, t, 20.0).any()


def test_a_consistent_filter_is_never_flagged():
    """chi2(3) NEES and NIS: P(chi2(300)/100 > 20) and P(chi2(300)/300 > 3) are below 1e-30."""
    rng = np.random.default_rng(5)
    t = np.arange(2001, dtype=float)
    q = rng.chisquare(3, size=(200, 2001))
    assert not M.overconfident_runs(q, t, 500.0).any()
    dof = np.full((200, 2001), 3)
    assert not M.nis_alarm_runs(rng.chisquare(3, size=(200, 2001)), dof).any()


@pytest.mark.parametrize("length,value", [(10, 63.1), (10, 62.0), (40, 17.5), (100, 9.1), (100, 8.9)])
def test_the_nis_alarm_is_sum_nis_over_sum_dof_of_a_stretch(length, value):
    """NIS 3 on 3 dof everywhere but a block; steps without a beacon add nothing. Over
    w = 100 steps with 3 dof: (L value + (w - L) 3) / (3 w) against the threshold."""
    w, thr = M.OVERCONFIDENCE_STEPS, M.NIS_ALARM_PER_DOF
    k1 = 401
    nis = np.full((2, k1), 3.0)
    dof = np.full((2, k1), 3)
    nis[:, 50:50 + length] = value
    nis[:, 0], dof[:, 0] = np.nan, 0        # the prior: no update
    # run 1: 30 steps after the block hear no beacon (dof 0, NIS NaN): they add nothing, so
    # the stretches over them hold fewer dof
    nis[1, 50 + length:80 + length], dof[1, 50 + length:80 + length] = np.nan, 0
    got = M.nis_alarm_runs(nis, dof)
    m = min(length, w)
    assert bool(got[0]) == ((m * value + (w - m) * 3.0) / (3.0 * w) > thr)
    brute = max(np.nansum(nis[1, j:j + w]) / dof[1, j:j + w].sum()
                for j in range(1, k1 - w + 1) if dof[1, j:j + w].sum() > 0)
    assert bool(got[1]) == (brute > thr)
    if length == 40:
        assert not got[0] and got[1]     # the same block alarms only with the silent steps


def test_summarize_lists_the_flagged_runs():
    """metrics.json lists them beside divergent_runs (run positions, as divergent_runs)."""
    rng = np.random.default_rng(9)
    n, K = 30, 300
    t = np.arange(K + 1, dtype=float)
    P = np.broadcast_to(np.diag([1e-4, 1e-4, 1e-6]), (n, K + 1, 3, 3)).copy()
    e = rng.standard_normal((n, K + 1, 3)) * np.sqrt(np.diag(P[0, 0]))
    e[4, 5:40] *= 10.0      # NEES ~300 for 35 steps, then consistent: transient
    e[20, 5:40] *= 2.0      # NEES ~12 for 35 steps: not far enough out
    e[11, 200:] *= 30.0     # divergent
    nis = rng.chisquare(3, size=(n, K + 1))
    nis[4, 5:40] *= 10.0
    dof = np.full((n, K + 1), 3)
    cm = M.summarize(t, np.zeros_like(e), -e, P, window_s=80.0, n_boot=0,
                     arrays={"nis": nis, "nis_dof": dof})
    assert cm.scalars["divergent_runs"] == [11]
    assert cm.scalars["overconfident_runs"] == [4]
    assert cm.scalars["nis_alarm_runs"] == [4]
    bare = M.summarize(t, np.zeros_like(e), -e, P, window_s=80.0, n_boot=0)
    assert bare.scalars["nis_alarm_runs"] is None and "nis" in bare.missing["nis_alarm_runs"]


# ------------------------------------------------------------------------------------------
# a real logged cell: scenario 2, seed 476, runs 0-3 through aoa-run and aoa-analyze. Run 2's
# initial error is 4.4 prior standard deviations in position, beyond any component of the
# 5x5 split of the prior (the outermost lie 1.73 out); without the re-split (estimator.resplit=0) the Gaussian-sum UKF is transiently
# overconfident there, with its default it is not.

@pytest.fixture(scope="module")
def tail_cells(tmp_path_factory):
    import subprocess
    import sys

    from tests.test_pipeline_e2e import aoa_run

    root = tmp_path_factory.mktemp("tail")
    for name, extra in (("no_resplit", ["estimator.resplit=0"]), ("default", [])):
        res = aoa_run("scenario=s2", "estimator=gsukf", "seed=476", "runs=4", "runner.workers=1",
                      f"out={root / name}", *extra, cwd=root)
        assert res.returncode == 0, res.stderr
    res = subprocess.run([sys.executable, "-m", "analysis.cli", str(root), "--no-figures",
                          "--bootstrap", "0"], capture_output=True, text=True, timeout=300,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stdout + res.stderr
    return root


def _logged_nees(cell):
    """Per run, the NEES of every step from the MCAP files, by a plain loop (an oracle
    independent of analysis.metrics.nees)."""
    from pipeline.log_format import iter_run_files
    from pipeline.log_reader import read_run

    out = {}
    for f in iter_run_files(cell):
        run = read_run(f)
        a = run.arrays
        e = a["truth"] - a["estimate"]
        e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
        out[int(run.run_index)] = np.array([e[k] @ np.linalg.solve(a["covariance"][k], e[k])
                                            for k in range(len(e))])
    return out


def test_a_real_cell_lists_its_transiently_overconfident_run(tail_cells):
    import json

    w, thr = M.OVERCONFIDENCE_STEPS, M.OVERCONFIDENCE_NEES
    for name, expect in (("no_resplit", [2]), ("default", [])):
        m = json.loads((tail_cells / name / "metrics.json").read_text())
        q = _logged_nees(tail_cells / name)
        brute = [r for r, v in sorted(q.items())
                 if max(v[j:j + w].mean() for j in range(1, len(v) - w + 1)) > thr
                 and v[-int(m["window_s"]):].mean() <= M.DIVERGENCE_NEES]
        assert m["overconfident_runs"] == brute == expect, name
        assert m["divergent_runs"] == []
        assert m["nis_alarm_runs"] == expect, name
    # without the re-split run 2's whole-run mean NEES is far out; with it, inside 2x of 3
    q_old = _logged_nees(tail_cells / "no_resplit")[2]
    q_new = _logged_nees(tail_cells / "default")[2]
    assert q_old[1:].mean() > 40 and q_new[1:].mean() < 6


def test_aoa_view_marks_the_flagged_run_beyond_max_runs(tail_cells, tmp_path, capsys):
    from analysis import rerun_view as rv
    from tests.test_rerun_view import read_back, series

    out = tmp_path / "cell.rrd"
    assert rv.main([str(tail_cells / "no_resplit"), "--save", str(out), "--max-runs", "1"]) == 0
    assert "showing 1 of 4 runs (--max-runs), and 1 flagged" in capsys.readouterr().err
    data = read_back(out)
    assert {p.split("/")[2] for p in data if p.startswith("/map/")} == {"run_0000", "run_0002"}
    q = _logged_nees(tail_cells / "no_resplit")[2]
    k = int(np.argmax(q[1:])) + 1
    steps, marks = series(data, "/series/nees/run_0002/flag")
    assert steps.tolist() == [k] and marks[0] == pytest.approx(q[k], rel=1e-9)
    (event,) = data["/analysis/flags"]["rows"]
    text = event["TextLog:text"][0]
    assert text.startswith("run 2: transiently overconfident, NIS alarm") and f"k = {k})" in text
    assert event["step"] == k
    assert len(data["/map/run_0002/flag"]["static"]) == 1
    assert "/series/nees/run_0000/flag" not in data
    # the unflagged cell: no marks
    out2 = tmp_path / "clean.rrd"
    assert rv.main([str(tail_cells / "default"), "--save", str(out2), "--max-runs", "1"]) == 0
    assert "/analysis/flags" not in read_back(out2)
