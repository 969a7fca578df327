"""PNG figures in the style of the paper's Figs. 4-8, and Table 2-3 heatmaps.

Matplotlib's object API with the Agg canvas (no pyplot, no global backend switch, nothing
is shown). Every function takes its data and an output path, writes one PNG, and returns
the path. Per cell: :func:`objective_figure` (Fig. 6b/7b), :func:`trajectory_figure`
(Fig. 6a/7a), :func:`nees_figure`. Per scenario of the leaderboard:
:func:`objective_bands_figure`. Per sweep: :func:`decision_time_figure` (Fig. 8),
:func:`avg_objective_bars` (Figs. 4-5), :func:`table_heatmap` (Tables 2-3).
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 110


def _new(figsize=(7.0, 4.5)):
    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig, path) -> Path:
    import warnings

    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # tight_layout with long tick labels
        fig.tight_layout()
    fig.savefig(path, format="png", bbox_inches="tight")
    return path


def _positive(y):
    y = np.asarray(y, dtype=float)
    return np.where(np.isfinite(y) & (y > 0), y, np.nan)


def objective_figure(series: dict, title: str, path) -> Path:
    """A_k (actual), Jbar_k (theoretical) and the PCRLB det(J_k^-1) vs time, log y axis.

    ``series``: t (K+1,) s and A, Jbar, pcrlb (K+1,); non-positive or missing values are
    not drawn.
    """
    fig, ax = _new()
    t = np.asarray(series["t"], dtype=float)
    for key, lab, style in (("A", "actual  det cov(e_k)", "-"),
                            ("Jbar", "theoretical  mean det P_k|k", "--"),
                            ("pcrlb", "PCRLB  mean det J_k^-1", ":")):
        y = series.get(key)
        if y is None:
            continue
        y = _positive(y)
        if np.isfinite(y).any():
            ax.plot(t, y, style, label=lab, lw=1.4)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("objective  det (km$^2$ rad$^2$)")
    ax.set_title(f"Objective vs time - {title}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def objective_bands_figure(curves: list, title: str, path, window_s: float | None = None) -> Path:
    """A_k against time with its pointwise 95 % band, one line per cell, log y axis.

    ``curves``: (label, {t, A, lo, hi}) per cell, each array (K+1,) (the band from
    ``analysis.leaderboard.objective_curve``); non-positive or missing values are not drawn.
    ``window_s``: the final window, shaded.
    """
    fig, ax = _new((8.0, 5.0))
    if window_s and curves:
        t_end = float(np.asarray(curves[0][1]["t"])[-1])
        ax.axvspan(t_end - window_s, t_end, color="0.92", lw=0, label=f"final {window_s:g} s")
    for i, (lab, c) in enumerate(curves):
        t = np.asarray(c["t"], dtype=float)
        A = _positive(c["A"])
        if not np.isfinite(A).any():
            continue
        color = f"C{i % 10}"
        ax.plot(t, A, color=color, lw=1.3, label=lab)
        lo, hi = _positive(c["lo"]), _positive(c["hi"])
        ok = np.isfinite(lo) & np.isfinite(hi)
        if ok.any():
            ax.fill_between(t, np.where(ok, lo, np.nan), np.where(ok, hi, np.nan),
                            color=color, alpha=0.18, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("average objective A_k = det cov(e_k)  (km$^2$ rad$^2$)")
    ax.set_title(f"{title}\n(lines: A_k; bands: pointwise 95 % bootstrap interval)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def _ellipse(center, cov, n=60):
    """Points (n, 2) of the 1-sigma ellipse of a 2x2 covariance around ``center``."""
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0, None)
    a = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(a), np.sin(a)], axis=-1)
    return center + (circle * np.sqrt(vals)) @ vecs.T


def trajectory_figure(t, truth, estimate, beacons, title: str, path, every_s: float = 100.0,
                      n_individual: int = 10) -> Path:
    """Average true trajectory with 1-sigma position-error ellipses every ``every_s`` s,
    ``n_individual`` individual true trajectories, and the beacons (Fig. 6a/7a).

    Shapes: t (K+1,), truth/estimate (N, K+1, 3), beacons (N, K+1, B, 2). The ellipses are
    the sample covariance across runs of the position error ``x - xhat`` (the actual
    objective's position block). Stationary beacons are drawn as markers; mobile beacons as
    the paths of the first run.
    """
    from .metrics import errors

    t = np.asarray(t, dtype=float)
    truth = np.asarray(truth, dtype=float)
    beacons = np.asarray(beacons, dtype=float)
    e = errors(truth, estimate)[..., :2]
    fig, ax = _new((6.5, 6.0))
    for i in range(min(n_individual, truth.shape[0])):
        ax.plot(truth[i, :, 0], truth[i, :, 1], color="0.6", lw=0.6,
                label="individual runs" if i == 0 else None)
    mean = truth[..., :2].mean(axis=0)
    ax.plot(mean[:, 0], mean[:, 1], color="C0", lw=1.8, label="average trajectory")
    ks = [int(np.argmin(np.abs(t - s))) for s in np.arange(t[0], t[-1] + 1e-9, every_s)]
    n = truth.shape[0]
    for j, k in enumerate(sorted(set(ks))):
        if n >= 3:
            d = e[:, k] - e[:, k].mean(axis=0)
            cov = d.T @ d / (n - 1)
            if np.isfinite(cov).all():
                pts = _ellipse(mean[k], cov)
                ax.plot(pts[:, 0], pts[:, 1], color="C3", lw=1.0,
                        label="1-sigma position error" if j == 0 else None)
        ax.plot(*mean[k], "o", color="C0", ms=3)
    static = np.allclose(beacons, beacons[:1, :1], equal_nan=True)
    if static:
        ax.plot(beacons[0, 0, :, 0], beacons[0, 0, :, 1], "^", color="C2", ms=8, label="beacons")
    else:
        for b in range(beacons.shape[2]):
            ax.plot(beacons[0, :, b, 0], beacons[0, :, b, 1], color="C2", lw=0.8,
                    label="beacon paths (run 0)" if b == 0 else None)
            ax.plot(*beacons[0, 0, b], "^", color="C2", ms=6)
    ax.plot(*mean[0], "s", color="k", ms=5, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.set_title(f"Trajectories - {title}\n(ellipses every {every_s:g} s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def nees_figure(t, nees_mean, band: tuple[float, float], n_runs: int, title: str, path) -> Path:
    """Mean NEES over runs vs time with its 95 % chi-square band (3 dof, ``n_runs`` runs)."""
    fig, ax = _new()
    t = np.asarray(t, dtype=float)
    y = np.asarray(nees_mean, dtype=float)
    ax.plot(t, y, lw=1.0, label=f"mean NEES over {n_runs} runs")
    ax.axhline(3.0, color="k", lw=0.8, ls="--", label="expected (3 dof)")
    ax.fill_between(t, band[0], band[1], color="C2", alpha=0.25, label="95 % band")
    if np.isfinite(y).any() and np.nanmax(y) > 30:
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NEES  e$^T$ P$^{-1}$ e (dimensionless)")
    ax.set_title(f"Filter consistency - {title}")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, path)


def _planner_spec(row: dict):
    from aoa_ipp.registry import planners

    name = row.get("planner")
    return planners.get(name) if name in planners else None


def tree_size(row: dict):
    """Covariance evaluations per decision of a summary row's planner (its registered
    ``nodes_per_decision`` at the row's reported parameters), else None."""
    spec = _planner_spec(row)
    if spec is None or spec.nodes_per_decision is None:
        return None
    try:
        params = spec.params.from_dict({k: row[k] for k in spec.report_keys
                                        if row.get(k) is not None})
    except (ValueError, TypeError):
        return None
    return spec.nodes(params)


def _group(row: dict) -> str:
    spec = _planner_spec(row)
    if spec is not None and spec.group_key:
        return f"{spec.name.upper()} {spec.group_key}={row.get(spec.group_key)}"
    return str(row.get("planner"))


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def decision_time_figure(rows: list[dict], path, title: str = "") -> Path | None:
    """Median decision time (bars: to p95) vs number of waypoints per decision (Fig. 8).

    One line per planner family (LSLA by branch, RIG by r_near); log-log axes. Returns None
    when no row has both a tree size and a decision time.
    """
    groups: dict[str, list] = {}
    for r in rows:
        x = tree_size(r)
        y = r.get("decision_time_ms_median")
        if x is None or not _finite(y):
            continue
        p95 = r.get("decision_time_ms_p95")
        groups.setdefault(_group(r), []).append((x, y, p95 if _finite(p95) else y))
    if not groups:
        return None
    fig, ax = _new()
    for name, pts in sorted(groups.items()):
        pts.sort()
        x, y, p = (np.array(v, dtype=float) for v in zip(*pts))
        ax.errorbar(x, y, yerr=[np.zeros_like(y), np.maximum(p - y, 0)], marker="o",
                    capsize=3, label=name)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("waypoints per decision (LSLA: m + ... + m^l; RIG: samples)")
    ax.set_ylabel("decision time (ms), median; bar to p95")
    ax.set_title("Decision time vs tree size" + (f" - {title}" if title else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def avg_objective_bars(rows: list[dict], labels: list[str], path, title: str = "") -> Path | None:
    """Average objective per cell as bars on a log axis with 95 % bootstrap intervals
    (Figs. 4-5 style); cells without a value are listed as 'n/a' under the axis."""
    vals, lo, hi, names = [], [], [], []
    for r, lab in zip(rows, labels):
        v = r.get("avg_objective")
        names.append(lab)
        vals.append(v if _finite(v) and v > 0 else np.nan)
        ci = r.get("avg_objective_ci")
        ok = isinstance(ci, (list, tuple)) and len(ci) == 2 and all(_finite(c) for c in ci)
        lo.append(ci[0] if ok else np.nan)
        hi.append(ci[1] if ok else np.nan)
    if not names:
        return None
    vals, lo, hi = (np.array(v, dtype=float) for v in (vals, lo, hi))
    fig, ax = _new((max(6.0, 0.45 * len(names) + 2), 4.8))
    x = np.arange(len(names))
    good = np.isfinite(vals)
    ax.bar(x[good], vals[good], color="C0", alpha=0.8, label="average objective")
    err_ok = good & np.isfinite(lo) & np.isfinite(hi)
    ax.errorbar(x[err_ok], vals[err_ok],
                yerr=[np.maximum(vals[err_ok] - lo[err_ok], 0), np.maximum(hi[err_ok] - vals[err_ok], 0)],
                fmt="none", ecolor="k", capsize=3, label="95 % bootstrap interval")
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels([n if g else f"{n} (n/a)" for n, g in zip(names, good)],
                       rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("average objective  det (km$^2$ rad$^2$)")
    ax.set_title("Average objective by cell" + (f" - {title}" if title else ""))
    ax.grid(True, axis="y", which="both", alpha=0.3)
    if good.any():
        ax.legend(fontsize=8)
    return _save(fig, path)


def table_heatmap(table: dict, path) -> Path:
    """Heatmap of one of Tables 2-3 (built by :func:`analysis.tables.build_table`): colour =
    ours on a scale spanning ours and the paper's values; text = ours over the paper's
    value; missing cells grey with 'n/a'."""
    rows, cols, ent = table["rows"], table["cols"], table["entries"]
    Z = np.full((len(rows), len(cols)), np.nan)
    for i, l in enumerate(rows):
        for j, m in enumerate(cols):
            if ent[(l, m)]["ours"] is not None:
                Z[i, j] = ent[(l, m)]["ours"]
    fig, ax = _new((1.3 * len(cols) + 2.5, 0.9 * len(rows) + 1.8))
    masked = np.ma.masked_invalid(Z)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
    fmt = table["fmt"]
    # one colour scale for ours and the paper's values, so colours compare with the paper
    both = [v for v in Z[np.isfinite(Z)]] + [e["paper"] for e in ent.values() if e["paper"] is not None]
    vmin, vmax = (min(both), max(both)) if both else (0.0, 1.0)
    if vmax <= vmin:
        vmax = vmin + 1.0
    im = ax.imshow(masked, cmap=cmap, aspect="auto", vmin=vmin, vmax=vmax)
    for i, l in enumerate(rows):
        for j, m in enumerate(cols):
            e = ent[(l, m)]
            ours = "n/a" if e["ours"] is None else fmt(e["ours"])
            paper = "-" if e["paper"] is None else fmt(e["paper"])
            bright = e["ours"] is None or (e["ours"] - vmin) / (vmax - vmin) > 0.6
            ax.text(j, i, f"{ours}\n(paper {paper})", ha="center", va="center", fontsize=7,
                    color="k" if bright else "w")
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels([str(m) for m in cols])
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([str(l) for l in rows])
    ax.set_xlabel("m (branches per node)")
    ax.set_ylabel("l (look-ahead depth)")
    ax.set_title(table["title"], fontsize=9)
    if np.isfinite(Z).any():
        fig.colorbar(im, ax=ax)
    return _save(fig, path)
