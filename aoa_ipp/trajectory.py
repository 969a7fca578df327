"""The closed loop's output: per-step arrays for a batch of runs.

This is the one data contract between the science (:mod:`aoa_ipp.simulate`), the logs
(:mod:`pipeline.logs`) and the analysis. Shapes use N runs, K steps after the initial
state (so K + 1 time steps, k = 0 is the initial state), B beacons, P plan points.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


#: The per-step arrays of one run, in the order of the log format (``t`` aside).
RUN_ARRAYS = ("truth", "estimate", "covariance", "omega", "bearings", "heard", "beacons",
              "objective", "decision_time_s", "plan")


@dataclass
class Trajectory:
    """Arrays of a batch of closed-loop runs.

    Attributes
    ----------
    run_index : (N,) int — the Monte Carlo run numbers (seed streams) of the batch.
    t : (K+1,) float — time of step k, ``k * T`` seconds.
    truth : (N, K+1, 3) — true state ``[x, y, phi]`` (km, km, rad in [-pi, pi)).
    estimate : (N, K+1, 3) — ``xhat_{k|k}`` after the update with the bearings of step k;
        at k = 0 the initial estimate ``x0 + e`` (no measurement is taken at k = 0).
    covariance : (N, K+1, 3, 3) — ``P_{k|k}``; ``P0`` at k = 0.
    omega : (N, K+1) — turn rate decided at step k and applied from k to k+1 (the decision
        at k = K is computed and logged but not applied).
    bearings : (N, K+1, B) — measured bearings (rad, relative to heading); NaN where not
        heard (all of k = 0).
    heard : (N, K+1, B) bool — which beacons were heard at step k.
    beacons : (N, K+1, B, 2) — beacon positions at step k (km).
    objective : (N, K+1) — cost of the branch the planner chose at step k.
    decision_time_s : (N, K+1) — wall time of the decision at step k, per run (the batch's
        wall time divided by the number of runs deciding together).
    plan : (N, K+1, P, 2) — predicted positions of the chosen branch's waypoints.
    error : list of N entries, None for a run that completed, else the message of the
        fault that stopped it (e.g. :class:`aoa_ipp.ukf.CovarianceNotPositiveDefinite`);
        a failed run's arrays hold finite values only up to ``failed_step``.
    failed_step : (N,) int — step at which a run failed, -1 where it completed.
    nis : (N, K+1) float — normalized innovation squared of the update at step k over the
        beacons heard (docs/MODEL.md §Metrics); NaN where none was heard (all of k = 0)
        and from a failed run's ``failed_step`` on.
    nis_dof : (N, K+1) int — its degrees of freedom, the number of beacons heard
        (0 where ``nis`` is NaN).
    """

    run_index: np.ndarray
    t: np.ndarray
    truth: np.ndarray
    estimate: np.ndarray
    covariance: np.ndarray
    omega: np.ndarray
    bearings: np.ndarray
    heard: np.ndarray
    beacons: np.ndarray
    objective: np.ndarray
    decision_time_s: np.ndarray
    plan: np.ndarray
    error: list = field(default_factory=list)
    failed_step: np.ndarray | None = None
    nis: np.ndarray | None = None
    nis_dof: np.ndarray | None = None

    @property
    def n_runs(self) -> int:
        return int(self.truth.shape[0])

    @property
    def n_steps(self) -> int:
        """K + 1, the number of logged time steps."""
        return int(self.truth.shape[1])

    @property
    def n_beacons(self) -> int:
        return int(self.heard.shape[2])

    def run(self, i: int) -> dict[str, np.ndarray]:
        """Arrays of the batch's i-th run (leading N dimension dropped)."""
        out = {name: getattr(self, name)[i] for name in RUN_ARRAYS}
        out["t"] = self.t
        return out
