"""Coverage of the average objective's 95 % interval, by simulation with a known true value.

    python -m analysis.interval_coverage [--reps 200] [--runs 10,30,100] [--window 50]

Each replication draws the errors of ``N`` runs over a final window of ``W`` steps with a
known covariance ``Sigma`` at every step, so the true average objective is ``det Sigma``.
The errors go through the metric code of ``aoa-analyze``
(:func:`analysis.metrics.actual_objective`, :func:`analysis.metrics.bootstrap_objective`,
:func:`analysis.metrics.objective_interval`, with its 1000 resamples and seed), and the table
says how often each interval contains the true value (coverage; 95 % is the aim), how often
it contains its own estimate, how often :func:`~analysis.metrics.objective_interval` had to
extend its interval to the estimate, and the median ratio hi / lo (the interval's width).

Error models (:data:`MODELS`): Gaussian with independent steps; Gaussian AR(1) from step to
step (correlation 0.9 per step, as a filter's errors drift slowly); the same with heavy
tails (each run's errors scaled by a multivariate t with 5 degrees of freedom, so some runs
err far more than others). Beside the method ``aoa-analyze`` uses, the table shows the
log-basic interval centred at the estimate (the method before) and the percentile interval,
both from the same replicates. docs/MODEL.md §Metrics / Intervals quotes this table.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from analysis import metrics as M

#: The true covariance of the errors at every step (km, km, rad; any positive definite one
#: gives the same coverage: the determinant's ratios do not depend on it).
SIGMA = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 0.5]])


@dataclass(frozen=True)
class ErrorModel:
    """Errors of N runs over W steps with covariance :data:`SIGMA` at every step: AR(1)
    correlation ``rho`` from step to step; ``nu`` degrees of freedom of a multivariate t
    scale per run (None: Gaussian)."""

    name: str
    rho: float
    nu: float | None = None

    def draw(self, rng, n: int, steps: int):
        z = rng.normal(size=(n, steps, 3))
        x = np.empty_like(z)
        x[:, 0] = z[:, 0]
        s = np.sqrt(1.0 - self.rho ** 2)
        for k in range(1, steps):
            x[:, k] = self.rho * x[:, k - 1] + s * z[:, k]
        if self.nu is not None:  # Cov = (nu - 2) E[1/chi2_nu] Sigma = Sigma
            x = x * np.sqrt((self.nu - 2.0) / rng.chisquare(self.nu, size=(n, 1, 1)))
        return x @ np.linalg.cholesky(SIGMA).T


MODELS = (
    ErrorModel("gaussian, independent steps", 0.0),
    ErrorModel("gaussian, AR(1) 0.9", 0.9),
    ErrorModel("t5 per run, AR(1) 0.9", 0.9, nu=5.0),
)
#: The intervals compared, from the same replicates: name -> f(replicates, estimate, N).
METHODS = {
    "log-basic about the plug-in value (aoa-analyze)": M.objective_interval,
    "log-basic about the estimate (before)": lambda r, est, n: M.log_basic_interval(r, est),
    "percentile": lambda r, est, n: tuple(np.percentile(r, [2.5, 97.5])),
}


def replicate(model: ErrorModel, n: int, window: int, rng, n_boot: int = M.DEFAULT_BOOTSTRAP,
              seed: int = M.DEFAULT_SEED) -> dict:
    """One simulated cell: {method: (lo, hi)} and its estimate, through the metric code."""
    e = model.draw(rng, n, window)
    t = np.arange(window, dtype=float)
    window_s = window - 0.5  # every step of the draw is in the final window
    est = float(M.window_mean(M.actual_objective(e), t, window_s))
    reps = M.window_mean(M.bootstrap_objective(e, n_boot=n_boot, seed=seed), t, window_s)
    out = {name: tuple(float(v) for v in f(reps, est, n)) for name, f in METHODS.items()}
    # the extension of objective_interval: would the plug-in-centred interval miss the estimate?
    plug = ((n - 1) / n) ** 3 * est
    lo, hi = M.log_basic_interval(reps, est, plug_in=plug)
    return {"estimate": est, "intervals": out, "extended": not (lo <= est <= hi)}


def study(runs=(10, 30, 100), reps: int = 200, window: int = 50, models=MODELS,
          n_boot: int = M.DEFAULT_BOOTSTRAP, seed: int = 0) -> list[dict]:
    """Rows {errors, runs, method, coverage, contains_estimate, extended, width, reps}."""
    truth = float(np.linalg.det(SIGMA))
    rows = []
    for mi, model in enumerate(models):
        for n in runs:
            rng = np.random.default_rng([seed, mi, n])
            hits = {name: 0 for name in METHODS}
            contains = dict(hits)
            widths: dict = {name: [] for name in METHODS}
            extended = 0
            for _ in range(reps):
                r = replicate(model, n, window, rng, n_boot)
                extended += r["extended"]
                for name, (lo, hi) in r["intervals"].items():
                    hits[name] += lo <= truth <= hi
                    contains[name] += lo <= r["estimate"] <= hi
                    widths[name].append(hi / lo if lo > 0 else np.inf)
            for name in METHODS:
                rows.append({"errors": model.name, "runs": n, "method": name,
                             "coverage": hits[name] / reps,
                             "contains_estimate": contains[name] / reps,
                             "extended": (extended / reps if name == next(iter(METHODS))
                                          else None),
                             "width": float(np.median(widths[name])), "reps": reps})
    return rows


def format_table(rows: list[dict]) -> str:
    """Fixed-width table of :func:`study`'s rows."""
    head = ["errors", "runs", "method", "coverage", "contains est.", "extended", "hi/lo"]
    body = [[r["errors"], str(r["runs"]), r["method"], f"{100 * r['coverage']:.1f} %",
             f"{100 * r['contains_estimate']:.1f} %",
             "-" if r["extended"] is None else f"{100 * r['extended']:.1f} %",
             f"{r['width']:.2f}"] for r in rows]
    w = [max(len(x[i]) for x in [head] + body) for i in range(len(head))]
    lines = ["  ".join(c.ljust(wi) for c, wi in zip(x, w)).rstrip() for x in [head] + body]
    reps = rows[0]["reps"] if rows else 0
    se = 100 * np.sqrt(0.95 * 0.05 / reps) if reps else float("nan")
    lines.append(f"{reps} simulated cells per row (a coverage of 95 % is measured within "
                 f"+-{se:.1f} % one standard error); true value det Sigma; 95 % intervals.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.interval_coverage",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--reps", type=int, default=200, help="simulated cells per row (default 200)")
    p.add_argument("--runs", default="10,30,100", help="runs per cell, comma-separated")
    p.add_argument("--window", type=int, default=50,
                   help="steps in the final window (default 50; scenario 1 has 200)")
    p.add_argument("--bootstrap", type=int, default=M.DEFAULT_BOOTSTRAP,
                   help="bootstrap resamples per cell (default 1000, as aoa-analyze)")
    a = p.parse_args(argv)
    try:
        runs = tuple(int(v) for v in a.runs.split(","))
    except ValueError:
        p.error(f"--runs must be integers separated by commas (got {a.runs!r})")
    if a.reps < 1 or a.window < 1 or a.bootstrap < 1 or min(runs) < M.MIN_RUNS_FOR_A:
        p.error(f"--reps, --window and --bootstrap must be >= 1 and --runs >= "
                f"{M.MIN_RUNS_FOR_A}")
    print(format_table(study(runs, a.reps, a.window, n_boot=a.bootstrap)), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
