"""The paired baseline check (analysis/baselines.py) on cells written by the real pipeline.

Small scenario-1 cells (32 runs of 80 s, final window 30 s, LSLA l = 1, m = 3) are written
by the pipeline (one worker: the cells are what matters here, not the pool), analysed by
``aoa-analyze`` and written as a baseline by the real ``write``; the analysis and the
baseline commands are called through their ``main`` in this process (``make check`` runs the
same ``main`` as a script). The baseline's cell is run by the ``aoa-run`` console script;
the other cells by what ``aoa-run`` does for a cell, in this process and on one shared pool
(its precheck composes and resolves the command line, :func:`pipeline.runner.run_cell` runs
it), which saves a process start, a Hydra start and a pool start per cell. The same
command line run both ways must give identical cells: the "again" cell, run in-process,
is checked as identical to the baseline written from the console script's cell.
A change of the science moves every run the same way; run i sees the same beacons and
noises in every cell of the same seed, so the paired shift is measured with an interval
much narrower than a cell's sampling spread: sigma2 +47 %, q x1.2 and the UKF's alpha =
1e-3 fail (the last through the NEES of every run). The same code run again is identical. A change confined to one run (a run of
another seed in its place: a trajectory that flipped at a tie) passes for every run, and so
does one confined to three runs, because a resample leaves them all out with probability
(29/32)^32 = 4.3 % > 2.5 % and its shift is exactly 0 (the module docstring has the
reasoning). The paired statistic itself is checked against closed forms: scaling every
run's errors by c scales each A_k by c^6.
"""
from __future__ import annotations

import json
from collections import namedtuple

import numpy as np
import pytest

from analysis import baselines as BL
from analysis import metrics as M
from analysis.cli import main as analyze_main
from tests.reliability._util import run_like_aoa_run, run_main
from tests.test_pipeline_e2e import aoa_run

RUNS = 32
CELL = ["scenario=s1", "scenario.duration=80", "scenario.window_s=30", "planner.l=1",
        "planner.m=3", f"runs={RUNS}", "runner.workers=1"]
VARIANTS = {
    "base": [],
    "again": [],                                    # the same code and config once more
    "sigma2": ["scenario.sigma2=1.0e-5"],           # +47 %
    "q": ["scenario.q=[1.2e-4,1.2e-4,1.2e-4]"],     # x1.2
    "alpha": ["estimator.alpha=1e-3"],
    "seed1": ["seed=1"],                            # other noises: donor of flipped runs
}


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    """variant -> its results root (one cell, ``cell``, analysed); and the baseline dir."""
    from pipeline.runner import Session

    top = tmp_path_factory.mktemp("paired")
    roots = {}
    with Session() as session:
        for name, extra in VARIANTS.items():
            root = top / name
            argv = [*CELL, *extra, f"out={root / 'cell'}"]
            if name == "base":  # through the console script
                res = aoa_run(*argv, cwd=top, timeout=600)
                assert res.returncode == 0, res.stdout + res.stderr
            else:
                result = run_like_aoa_run(argv, session)
                assert result.ok == RUNS and result.failed == 0, result
            roots[name] = root
    for name, root in roots.items():
        code, out, err = run_main(analyze_main, [root, "--no-figures", "--bootstrap", "0"])
        assert code == 0, out + err
    base = top / "baselines"
    code, out, err = run_main(BL.main, ["write", roots["base"], base])
    assert code == 0, out + err
    return roots, base


#: what ``analysis.baselines check`` returned and printed
Checked = namedtuple("Checked", "returncode stdout stderr")


def _check(root, base):
    return Checked(*run_main(BL.main, ["check", root, base]))


def _row(stdout: str, metric: str) -> str:
    return next(s for s in stdout.splitlines() if s.split()[1:2] == [metric])


def test_unchanged_code_is_identical(cells):
    roots, base = cells
    stored = BL.load_values(base / "cell" / BL.RUNS_FILE)
    assert stored["errors"].shape == (RUNS, 30, 3) and stored["det_p"].shape == (RUNS,)
    res = _check(roots["again"], base)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "PASS: identical" in res.stdout
    for metric in BL.tolerances():
        assert _row(res.stdout, metric).rstrip().endswith("identical")
    # rewriting an unchanged baseline gives the same bytes (fixed zip member dates)
    again = base.parent / "rewritten"
    BL.write(roots["again"], again)
    assert (again / "cell" / BL.RUNS_FILE).read_bytes() == (base / "cell" / BL.RUNS_FILE).read_bytes()


@pytest.mark.parametrize("variant, metric", [
    ("sigma2", "avg_objective"), ("q", "avg_objective"),
    # alpha = 1e-3 sends a few runs far off (their NEES in the hundreds): A_k grows ~5x but
    # from those runs alone, which the paired interval of A_k does not call significant
    # (as for flipped runs); every run's NEES moves, and that is significant
    ("alpha", "nees_mean")])
def test_a_change_of_the_science_fails(cells, variant, metric):
    roots, base = cells
    res = _check(roots[variant], base)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "REGRESSION (significant" in _row(res.stdout, metric), res.stdout
    row = _row(res.stdout, "avg_objective")
    # the printed shift is the relative change of the metric, from the stored run values
    bm = json.loads((base / "cell" / "metrics.json").read_text())
    nm = json.loads((roots[variant] / "cell" / "metrics.json").read_text())
    shift = float(row.split()[4]) / 100
    assert shift == pytest.approx(nm["avg_objective"] / bm["avg_objective"] - 1, abs=5e-5)
    assert abs(shift) > BL.SHIFT_THRESHOLD


def _flip(base_vals, donor_vals, runs):
    """The baseline's per-run values with ``runs`` replaced by the donor's."""
    now = {k: v.copy() for k, v in base_vals.items()}
    for k in now:
        if k != "run_index":
            now[k][runs] = donor_vals[k][runs]
    return now


def test_one_or_three_flipped_runs_pass(cells):
    roots, base = cells
    window = json.loads((base / "cell" / "metrics.json").read_text())["window_s"]
    bvals = BL.load_values(base / "cell" / BL.RUNS_FILE)
    donor = BL.run_values(roots["seed1"] / "cell", window)
    shifts = []
    for j in range(RUNS):  # every single run, one at a time
        now = _flip(bvals, donor, [j])
        for metric, key in BL.PAIRED.items():
            shift, lo, hi = BL.paired_shift(key, bvals[key], now[key])
            assert lo <= 0 <= hi, (j, metric, shift, lo, hi)
            assert BL.paired_verdict(shift, lo, hi).startswith("ok")
            if key == "errors":
                shifts.append(shift)
    # some single runs move the objective by more than the threshold: the interval, not
    # the threshold, lets them pass
    assert max(np.abs(shifts)) > BL.SHIFT_THRESHOLD
    rng = np.random.default_rng(3)
    for _ in range(10):
        three = rng.choice(RUNS, 3, replace=False)
        now = _flip(bvals, donor, three)
        shift, lo, hi = BL.paired_shift("errors", bvals["errors"], now["errors"])
        assert lo <= 0 <= hi
    # through the whole cell comparison too: the most influential run flipped passes
    j = int(np.argmax(np.abs(shifts)))
    bm = json.loads((base / "cell" / "metrics.json").read_text())
    rows = BL.compare_cell("cell", bm, bm, bvals, _flip(bvals, donor, [j]))
    assert all(r[-1].startswith("ok") for r in rows), rows


def test_paired_shift_closed_forms():
    rng = np.random.default_rng(0)
    e = rng.normal(size=(40, 25, 3))
    c = 1.1
    shift, lo, hi = BL.paired_shift("errors", e, c * e, n_boot=200)
    assert shift == pytest.approx(c**6 - 1, rel=1e-12)  # det of a 3x3 covariance: c^6
    assert lo == pytest.approx(c**6 - 1, rel=1e-9) and hi == pytest.approx(c**6 - 1, rel=1e-9)
    assert BL.paired_verdict(shift, lo, hi).startswith("REGRESSION")
    assert BL.paired_verdict(0.04, 0.03, 0.05).startswith("ok (significant")
    assert BL.paired_verdict(0.2, -0.01, 0.4) == "ok (not significant)"
    # per-run values: ratio of means, and the interval of a paired shift
    x = rng.lognormal(size=40)
    assert BL.paired_shift("det_p", x, x * 1.03, n_boot=200)[0] == pytest.approx(0.03)
    noisy = x * (1.1 + 0.01 * rng.normal(size=40))
    s, lo, hi = BL.paired_shift("det_p", x, noisy)
    assert s == pytest.approx(noisy.mean() / x.mean() - 1) and lo < s < hi and lo > 0.05
    # the window objective of the stored errors is the metric's A_k over the window
    t = np.arange(60.0)
    full = rng.normal(size=(40, 60, 3))
    w = M.final_window(t, 25.0)
    assert BL._window_objective(full[:, w]) == pytest.approx(
        M.window_mean(M.actual_objective(full), t, 25.0), rel=1e-12)
