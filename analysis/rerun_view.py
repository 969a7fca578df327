"""Rerun recordings of runs and cells: ``aoa-view PATH [--save FILE.rrd] [--max-runs N]``.

PATH is one run file (``run_0003.mcap``) or a cell directory, whose runs are overlaid in one
recording. With ``--save`` the recording is only written to an ``.rrd`` file (headless);
otherwise it is written to a temporary ``.rrd`` that a Rerun Viewer bound to 127.0.0.1 opens.

Entity layout (``run_XXXX`` is the run index, k = 0..K the step):

- ``map/run_XXXX/beacons`` — Points2D, B beacons per step (green when heard at k, grey not);
- ``map/run_XXXX/truth/{path,position,heading}`` and ``map/run_XXXX/estimate/{path,position}``
  — the whole path as a static LineStrips2D, the position at k as a Points2D (Arrows2D for
  the true heading);
- ``map/run_XXXX/estimate/ellipse`` — the 1-sigma ellipse of the position block of
  ``P_{k|k}`` as a closed LineStrips2D of ``ELLIPSE_POINTS + 1`` points (Ellipses2D has no
  rotation);
- ``map/run_XXXX/bearings`` — the measured bearings (Eq. 6) drawn as rays from the estimate;
- ``map/run_XXXX/plan/{branch,waypoints}`` — the chosen branch of the decision at k, from the
  estimate through the predicted waypoints ``plan[k]``;
- ``series/<metric>/run_XXXX`` — Scalars: ``log10_det/run_XXXX/{det_P,pcrlb}`` (log10 of
  det P_{k|k} (Eq. 11) and of det J_k^-1, the PCRLB), ``nees`` (e^T P^-1 e, with the 95%
  chi-square band of 3 dof in ``nees/chi2_95``), ``position_error_km``, ``heading_error_rad``
  (wrapped), ``omega``, ``objective`` (log10 unless it can be <= 0, see
  :func:`objective_series`), ``decision_time_s``.

Every time-varying entity is sent with one :func:`rerun.send_columns` call on the ``step``
(sequence) and ``time`` (duration, s) timelines. Non-finite rows (a failed run after its
fault, a truncated file) are dropped, not drawn.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

# Rerun reads this before it creates any recording; the Makefile also runs
# `rerun analytics disable`, this covers direct use of the console script and the tests.
os.environ["RERUN_ANALYTICS"] = "0"

import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from aoa_ipp.angles import wrap  # noqa: E402
from aoa_ipp.model import ModelParams  # noqa: E402

APPLICATION_ID = "aoa_ipp"
ELLIPSE_POINTS = 64
DEFAULT_MAX_RUNS = 10
#: two-sided 95% interval of chi-square with 3 degrees of freedom (NEES of one run)
CHI2_3DOF_95 = (0.2157952826238981, 9.348403604496149)

SERIES = (
    ("log10_det", "log10 det P and PCRLB"),
    ("nees", "NEES"),
    ("position_error_km", "position error (km)"),
    ("heading_error_rad", "heading error (rad)"),
    ("omega", "turn rate (rad/s)"),
    ("objective", "objective of the chosen branch (log10)"),
    ("decision_time_s", "decision time (s)"),
)

_PALETTE = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
], dtype=np.uint8)
_HEARD = np.array([40, 200, 80], dtype=np.uint8)
_UNHEARD = np.array([150, 150, 150], dtype=np.uint8)


# ---------------------------------------------------------------------------------------------
# geometry and per-step metrics (pure numpy)

def covariance_ellipse(mean, cov, n_points: int = ELLIPSE_POINTS, n_sigma: float = 1.0):
    """Closed n-sigma ellipse ``{m + n_sigma * V sqrt(L) [cos t, sin t]}`` of 2x2 covariances.

    Shapes: mean (..., 2), cov (..., 2, 2) -> (..., n_points + 1, 2); the last point repeats
    the first so the strip is closed. Every point ``p`` satisfies
    ``(p - m)^T cov^-1 (p - m) = n_sigma^2``; point 0 lies on the major axis.
    """
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    lam, vec = np.linalg.eigh(cov)                       # ascending eigenvalues
    lam, vec = lam[..., ::-1], vec[..., :, ::-1]         # major axis first
    t = np.linspace(0.0, 2.0 * np.pi, n_points + 1)
    t[-1] = 0.0
    unit = np.stack([np.cos(t), np.sin(t)], axis=-1)     # (n+1, 2)
    scaled = vec * (n_sigma * np.sqrt(np.clip(lam, 0.0, None)))[..., None, :]  # (..., 2, 2)
    return mean[..., None, :] + np.einsum("...ij,nj->...ni", scaled, unit)


def state_error(truth, estimate):
    """``e = x - xhat`` with the heading difference wrapped. (..., 3) -> (..., 3)."""
    e = np.asarray(truth, dtype=float) - np.asarray(estimate, dtype=float)
    e[..., 2] = wrap(e[..., 2])
    return e


def nees(truth, estimate, covariance):
    """Normalized estimation error squared ``e^T P^-1 e`` (docs/MODEL.md §Metrics / NEES).

    Shapes: truth, estimate (..., 3), covariance (..., 3, 3) -> (...). Rows whose
    covariance is singular or non-finite give NaN.
    """
    e = state_error(truth, estimate)
    cov = np.asarray(covariance, dtype=float)
    out = np.full(e.shape[:-1], np.nan)
    ok = np.isfinite(e).all(-1) & np.isfinite(cov).all((-1, -2))
    if ok.any():
        try:
            sol = np.linalg.solve(cov[ok], e[ok][..., None])[..., 0]
        except np.linalg.LinAlgError:
            sol = np.stack([_solve_or_nan(c, v) for c, v in zip(cov[ok], e[ok])])
        out[ok] = np.einsum("...i,...i->...", e[ok], sol)
    return out


def _solve_or_nan(cov, v):
    try:
        return np.linalg.solve(cov, v)
    except np.linalg.LinAlgError:
        return np.full_like(v, np.nan)


def _log10_det(cov):
    """log10 det of (..., 3, 3); NaN where det <= 0 or not finite."""
    with np.errstate(invalid="ignore", divide="ignore"):
        sign, logdet = np.linalg.slogdet(np.where(np.isfinite(cov), cov, 0.0))
    out = logdet / np.log(10.0)
    return np.where((sign > 0) & np.isfinite(cov).all((-1, -2)), out, np.nan)


def model_params(run) -> ModelParams:
    """The run's :class:`ModelParams` from its model metadata (falling back to the config)."""
    names = [f.name for f in dataclasses.fields(ModelParams)]
    source = dict((run.config or {}).get("scenario", {}))
    source.update(run.model or {})
    return ModelParams(**{k: source[k] for k in names if k in source})


def pcrlb_log10_det(run, arrays):
    """log10 det of the PCRLB ``J_k^-1`` along the run's true path, shape (K+1,).

    Calls :func:`aoa_ipp.bounds.pcrlb` (Tichavsky et al. 1998 recursion, docs/MODEL.md §Metrics / PCRLB).
    Raises ImportError when that module is not available.
    """
    from aoa_ipp import bounds  # lazy: written by another part of the project

    p0 = np.diag(np.asarray(run.config["scenario"]["P0"], dtype=float))
    bound = bounds.pcrlb(arrays["truth"], arrays["omega"], arrays["beacons"], arrays["heard"],
                         p0, model_params(run))
    return _log10_det(np.asarray(bound, dtype=float))


def objective_series(run, objective):
    """The objective as plotted: log10 of it (it spans orders of magnitude: det, trace, or
    sums of them along the branch) unless the planner's objective is ``logdet`` or some
    value is <= 0, in which case the raw values. Returns (values (K+1,), is_log10)."""
    objective = np.asarray(objective, dtype=float)
    planner = (run.config or {}).get("planner") or {}
    finite = objective[np.isfinite(objective)]
    if planner.get("objective") == "logdet" or (finite <= 0).any():
        return objective, False
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log10(objective), True


# ---------------------------------------------------------------------------------------------
# logging into a recording

def _ui(points: float) -> float:
    """A radius in UI points (Rerun reads negative radii so)."""
    return -float(points)


def run_name(run) -> str:
    return f"run_{int(run.run_index):04d}"


def _usable_arrays(run) -> dict[str, np.ndarray]:
    """The run's arrays cut to the common number of steps (a damaged file may be ragged)."""
    a = {k: np.asarray(v) for k, v in run.arrays.items()}
    keys = [k for k in ("t", "truth", "estimate", "covariance", "omega", "bearings", "heard",
                        "beacons", "objective", "decision_time_s", "plan") if k in a]
    n = min(len(a[k]) for k in keys)
    return {k: a[k][:n] for k in keys}


def _indexes(steps, t):
    return [rr.TimeColumn("step", sequence=np.asarray(steps, dtype=np.int64)),
            rr.TimeColumn("time", duration=np.asarray(t, dtype=float))]


def _send_scalars(rec, path, steps, t, values, color, name):
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values)
    if not ok.any():
        return 0
    rec.log(path, rr.SeriesLines(colors=color, names=name), static=True)
    rr.send_columns(path, indexes=_indexes(steps[ok], t[ok]),
                    columns=rr.Scalars.columns(scalars=values[ok]), recording=rec)
    return int(ok.sum())


def _send_points(rec, path, steps, t, xy, color, radius):
    """One point per step from (K+1, 2), rows with a non-finite position dropped."""
    ok = np.isfinite(xy).all(-1)
    if ok.any():
        n = int(ok.sum())
        rr.send_columns(path, indexes=_indexes(steps[ok], t[ok]),
                        columns=rr.Points2D.columns(positions=xy[ok], colors=np.tile(color, (n, 1)),
                                                    radii=np.full(n, radius)),
                        recording=rec)


def _send_strips(rec, path, steps, t, strips, counts, color, radius):
    """Strips per row: ``strips`` is a flat list of (n_i, 2) arrays, ``counts[r]`` of them in row
    r. A row with count 0 is sent empty, so that the strips of an earlier step do not linger."""
    counts = np.asarray(counts, dtype=int)
    if counts.sum() == 0:
        return
    rr.send_columns(
        path, indexes=_indexes(steps, t),
        columns=rr.LineStrips2D.columns(strips=strips, colors=np.tile(color, (len(strips), 1)),
                                        radii=np.full(len(strips), radius)).partition(counts),
        recording=rec)


def log_run(run, rec: rr.RecordingStream, color, *, notes: list[str] | None = None) -> None:
    """Log one RunLog-like run (attributes ``run_index``, ``config``, ``model``, ``arrays``)."""
    notes = notes if notes is not None else []
    a = _usable_arrays(run)
    name = run_name(run)
    n = len(a["t"])
    steps = np.arange(n)
    t = np.asarray(a["t"], dtype=float)
    truth, est, cov = (np.asarray(a[k], dtype=float) for k in ("truth", "estimate", "covariance"))
    base = f"map/{name}"
    color = np.asarray(color, dtype=np.uint8)
    light = (0.5 * color + 0.5 * 255).astype(np.uint8)
    try:  # heading arrow: the distance flown in 10 steps
        params = model_params(run)
        arrow = 10.0 * params.V * params.T
    except (TypeError, ValueError, KeyError, AttributeError):
        arrow = 0.3
    # Radii in UI points (negative values in Rerun), so that lines and markers keep their
    # size whatever the zoom: a 1-sigma ellipse can be metres or kilometres across.
    line, thin, marker = _ui(1.5), _ui(0.75), _ui(4.0)

    # paths: static, the whole run at once
    for who, xyz, col in (("truth", truth, color), ("estimate", est, light)):
        ok = np.isfinite(xyz[:, :2]).all(-1)
        if ok.sum() >= 2:
            rec.log(f"{base}/{who}/path", rr.LineStrips2D([xyz[ok, :2]], colors=col,
                                                          radii=line), static=True)
        _send_points(rec, f"{base}/{who}/position", steps, t, xyz[:, :2], col, marker)
    ok = np.isfinite(truth).all(-1)
    if ok.any():
        vec = arrow * np.stack([np.cos(truth[ok, 2]), np.sin(truth[ok, 2])], axis=-1)
        rr.send_columns(f"{base}/truth/heading", indexes=_indexes(steps[ok], t[ok]),
                        columns=rr.Arrows2D.columns(origins=truth[ok, :2], vectors=vec,
                                                    colors=np.tile(color, (ok.sum(), 1))),
                        recording=rec)

    # 1-sigma ellipse of the position block of P_{k|k}
    ok = np.isfinite(est[:, :2]).all(-1) & np.isfinite(cov[:, :2, :2]).all((-1, -2))
    ring = covariance_ellipse(est[ok, :2], cov[ok][:, :2, :2])
    _send_strips(rec, f"{base}/estimate/ellipse", steps[ok], t[ok], list(ring),
                 np.ones(ok.sum(), dtype=int), light, line)

    # beacons (B per step), coloured by whether they were heard at k
    if "beacons" in a:
        bea = np.asarray(a["beacons"], dtype=float)
        heard = np.asarray(a.get("heard", np.zeros(bea.shape[:2], bool)), dtype=bool)
        ok = np.isfinite(bea).all((-1, -2))
        if ok.any():
            nb = bea.shape[1]
            cols = np.where(heard[ok][..., None], _HEARD, _UNHEARD).reshape(-1, 3)
            labels = np.tile([f"b{i}" for i in range(nb)], ok.sum())
            rr.send_columns(
                f"{base}/beacons", indexes=_indexes(steps[ok], t[ok]),
                columns=rr.Points2D.columns(positions=bea[ok].reshape(-1, 2), colors=cols,
                                            labels=labels,
                                            radii=np.full(cols.shape[0], _ui(6.0))
                                            ).partition(np.full(ok.sum(), nb)),
                recording=rec)

        # measured bearings (relative to heading, Eq. 6) as rays from the estimate, each as
        # long as the estimated distance to its beacon
        if "bearings" in a:
            z = np.asarray(a["bearings"], dtype=float)
            start = np.broadcast_to(est[:, None, :2], bea.shape)
            length = np.linalg.norm(bea - start, axis=-1)                        # (K+1, B)
            ang = est[:, None, 2] + z
            end = start + length[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
            ray = np.stack([start, end], axis=-2)                                # (K+1, B, 2, 2)
            mask = heard & np.isfinite(ray).all((-1, -2))
            rows = np.isfinite(est).all(-1)
            _send_strips(rec, f"{base}/bearings", steps[rows], t[rows], list(ray[rows][mask[rows]]),
                         mask[rows].sum(1), _HEARD, thin)

    # chosen branch of each decision: estimate -> plan waypoints (P per step)
    plan = np.asarray(a.get("plan", np.zeros((n, 0, 2))), dtype=float)
    if plan.ndim == 3 and plan.shape[1] > 0:
        rows = np.isfinite(est).all(-1)
        wp_ok = np.isfinite(plan[rows]).all(-1)                                  # (., P)
        if wp_ok.any():
            flat = plan[rows][wp_ok]
            rr.send_columns(
                f"{base}/plan/waypoints", indexes=_indexes(steps[rows], t[rows]),
                columns=rr.Points2D.columns(positions=flat, colors=np.tile(color, (len(flat), 1)),
                                            radii=np.full(len(flat), _ui(2.5))
                                            ).partition(wp_ok.sum(1)),
                recording=rec)
        full = wp_ok.all(1)
        branch = np.concatenate([est[rows][full, None, :2], plan[rows][full]], axis=1)
        _send_strips(rec, f"{base}/plan/branch", steps[rows], t[rows], list(branch),
                     full.astype(int), color, thin)

    # time series
    label = f"run {int(run.run_index)}"
    _send_scalars(rec, f"series/log10_det/{name}/det_P", steps, t, _log10_det(cov), color,
                  f"{label} log10 det P")
    try:
        bound = pcrlb_log10_det(run, a)
    except ImportError:
        if "PCRLB skipped: aoa_ipp.bounds is not importable" not in notes:
            notes.append("PCRLB skipped: aoa_ipp.bounds is not importable")
    except Exception as exc:  # noqa: BLE001 - a bad bound must not hide the rest of the run
        notes.append(f"{name}: PCRLB skipped ({type(exc).__name__}: {exc})")
    else:
        _send_scalars(rec, f"series/log10_det/{name}/pcrlb", steps, t, bound, light,
                      f"{label} log10 det PCRLB")
    err = state_error(truth, est)
    _send_scalars(rec, f"series/nees/{name}", steps, t, nees(truth, est, cov), color, label)
    _send_scalars(rec, f"series/position_error_km/{name}", steps, t,
                  np.linalg.norm(err[:, :2], axis=-1), color, label)
    _send_scalars(rec, f"series/heading_error_rad/{name}", steps, t, err[:, 2], color, label)
    for key in ("omega", "decision_time_s"):
        if key in a:
            _send_scalars(rec, f"series/{key}/{name}", steps, t, a[key], color, label)
    if "objective" in a:
        values, log = objective_series(run, a["objective"])
        _send_scalars(rec, f"series/objective/{name}", steps, t, values, color,
                      f"{label} log10" if log else label)


def log_runs(runs, recording: rr.RecordingStream) -> list[str]:
    """Log RunLog-like runs into ``recording``, overlaid (one colour per run).

    Each run needs ``run_index``, ``config`` (dict with ``scenario.P0``), ``model`` (dict of
    :class:`ModelParams` fields) and ``arrays`` (``t`` (K+1,), ``truth``/``estimate`` (K+1, 3),
    ``covariance`` (K+1, 3, 3), ``omega``, ``objective``, ``decision_time_s`` (K+1,),
    ``bearings`` (K+1, B), ``heard`` (K+1, B), ``beacons`` (K+1, B, 2), ``plan`` (K+1, P, 2)).
    Returns notes for the user (e.g. a series that had to be skipped).
    """
    notes: list[str] = []
    last = [0, 0.0]
    for j, run in enumerate(runs):
        log_run(run, recording, _PALETTE[j % len(_PALETTE)], notes=notes)
        t = np.asarray(run.arrays["t"], dtype=float)
        t = t[np.isfinite(t)]
        if len(t) and t[-1] >= last[1]:
            last = [len(t) - 1, float(t[-1])]
    if runs:
        # the 95% chi-square band of one run's NEES, as two flat lines over the whole time
        for bound, val in zip(("lower", "upper"), CHI2_3DOF_95):
            path = f"series/nees/chi2_95/{bound}"
            recording.log(path, rr.SeriesLines(colors=[0, 0, 0], names=f"chi2(3) 95% {bound}"),
                          static=True)
            rr.send_columns(path, indexes=_indexes(np.array([0, last[0]]),
                                                   np.array([0.0, last[1]])),
                            columns=rr.Scalars.columns(scalars=[val, val]), recording=recording)
    return notes


def make_blueprint() -> rrb.Blueprint:
    """The 2D map on the left, one time-series view per metric on the right."""
    series = [rrb.TimeSeriesView(origin=f"series/{key}", name=title) for key, title in SERIES]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="map", name="map (km)"),
            rrb.Grid(*series),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


# ---------------------------------------------------------------------------------------------
# command line

def _load(path: Path, max_runs: int | None, err) -> tuple[list, int]:
    """Read the runs under ``path``; report every unreadable or damaged file on ``err``.

    Returns (runs, number of run files found).
    """
    from pipeline import logs

    if path.is_dir():
        files = list(logs.iter_run_files(path))
    else:
        files = [path]
    total = len(files)
    if max_runs is not None and total > max_runs:
        print(f"aoa-view: {path}: showing {max_runs} of {total} runs (--max-runs)", file=err)
        files = files[:max_runs]
    runs = []
    for f in files:
        try:
            run = logs.read_run(f)
        except logs.LogError as exc:        # its message starts with the file's path
            print(f"aoa-view: unreadable: {exc}", file=err)
            continue
        except OSError as exc:
            print(f"aoa-view: unreadable: {f}: {exc.strerror or exc}", file=err)
            continue
        if getattr(run, "damage", None):
            print(f"aoa-view: damaged: {f}: {run.damage}", file=err)
        if getattr(run, "status", "ok") == "failed":
            print(f"aoa-view: {f}: the run failed at step {getattr(run, 'failed_step', -1)}"
                  f" ({getattr(run, 'error', None)}); its steps up to the fault are shown",
                  file=err)
        runs.append(run)
    return runs, total


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="aoa-view",
        description="Rerun recording of one run file (run_XXXX.mcap) or of a cell directory "
                    "(its runs overlaid).")
    p.add_argument("path", type=Path, help="run_XXXX.mcap or a cell directory")
    p.add_argument("--save", type=Path, metavar="FILE.rrd",
                   help="write the recording to FILE.rrd and exit (no viewer)")
    p.add_argument("--max-runs", type=int, default=DEFAULT_MAX_RUNS, metavar="N",
                   help=f"overlay at most N runs of a cell (default {DEFAULT_MAX_RUNS}; 0 = all)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    err = sys.stderr
    if not args.path.exists():
        print(f"aoa-view: {args.path}: no such file or directory", file=err)
        return 1
    max_runs = args.max_runs if args.max_runs and args.max_runs > 0 else None
    runs, total = _load(args.path, max_runs, err)
    if not runs:
        what = "no run files" if total == 0 else "no readable run"
        print(f"aoa-view: {args.path}: {what}; nothing to show", file=err)
        return 1

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=None, make_default=False)
    blueprint = make_blueprint()
    tmpdir = None
    if args.save is not None:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        target = args.save
    else:
        tmpdir = tempfile.TemporaryDirectory(prefix="aoa-view-")
        target = Path(tmpdir.name) / "view.rrd"
    rec.save(target, default_blueprint=blueprint)
    notes = log_runs(runs, rec)
    rec.flush()
    rec.disconnect()
    for note in notes:
        print(f"aoa-view: {note}", file=err)
    if args.save is not None:
        print(f"aoa-view: wrote {target} ({len(runs)} run(s))", file=err)
        return 0
    try:
        env = dict(os.environ, RERUN_ANALYTICS="0")
        return subprocess.call(viewer_command(target), env=env)
    finally:
        tmpdir.cleanup()


#: The only address the viewer started by ``aoa-view`` listens on.
VIEWER_BIND = "127.0.0.1"


def viewer_command(rrd_path) -> list[str]:
    """The command ``aoa-view`` runs to open ``rrd_path`` in a Rerun Viewer.

    rr.spawn() cannot choose the viewer's bind address (its default is 0.0.0.0), so the
    viewer CLI is started on the saved file with an explicit loopback bind.
    """
    return [sys.executable, "-m", "rerun_cli", "--bind", VIEWER_BIND, str(rrd_path)]


if __name__ == "__main__":
    sys.exit(main())
