"""The closed loop for a batch of Monte Carlo runs (docs/MODEL.md §Scenarios, §Randomness).

Per step k = 0..K: the planner decides from the belief at k; for k < K the true vehicle
moves by Eq. 1 plus process noise, the filter predicts with the same turn rate, the
beacons heard at k+1 are measured (Eq. 4-7, noise at the true distance) and the filter
updates. k = 0 is the prior: no measurement is taken, unless ``scenario.first_bearing``
(then the beacons heard at k = 0 are measured and the prior updated before the first
decision).

Randomness: run ``i`` of seed ``s`` owns ``SeedSequence(s, spawn_key=(i,))`` — the i-th
child of ``SeedSequence(s).spawn(runs)`` — split into six streams (initial error, beacon
paths, process noise, measurement noise, planner, estimator). Streams are children by
index, so appending one leaves the others unchanged. So run i is the same whether simulated
alone or in any batch, and sees the same beacons and noises under every planner (common
random numbers).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .angles import wrap
from .beacons import RandomWaypointBeacons, StationaryBeacons, active_mask
from .model import ModelParams, bearings, kinematics, measurement_variance
from .registry import beacon_models
from .schema import ParamError, Params, param, rules
from .planners.base import Belief, Planner
from .trajectory import Trajectory
from .estimators.base import Estimator, keep_where
from .estimators.ukf import UKFEstimator, as_estimator
from .ukf import CovarianceNotPositiveDefinite, UKFParams, cholesky3, update

#: The named random streams of a run, by index (append new ones at the end only).
STREAMS = ("initial", "beacons", "process", "measurement", "planner", "estimator")


@dataclass(frozen=True)
class Scenario:
    """One experiment's world: model, duration, start, prior, beacons, beacon losses.

    x0 (3,) true start; P0 (3, 3) prior covariance (the filter starts at x0 + e,
    e ~ N(0, P0)); loss: ``(beacon, time)`` pairs; ``first_bearing``: the beacons heard
    at k = 0 are measured and the prior is updated with them before the first decision.
    """

    model: ModelParams
    duration: float
    x0: np.ndarray
    P0: np.ndarray
    beacons: StationaryBeacons | RandomWaypointBeacons
    loss: tuple[tuple[int, float], ...] = ()
    name: str = ""
    first_bearing: bool = False

    def __post_init__(self):
        x0 = np.asarray(self.x0, dtype=float).reshape(3)
        P0 = np.asarray(self.P0, dtype=float).reshape(3, 3)
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "P0", P0)
        object.__setattr__(self, "loss", tuple((int(b), float(t)) for b, t in self.loss))
        if not np.all(np.isfinite(x0)):
            raise ValueError("Scenario.x0 must be finite")
        if not np.allclose(P0, P0.T) or not cholesky3(P0)[1]:
            raise ValueError("Scenario.P0 must be symmetric positive definite")
        if not (np.isfinite(self.duration) and self.duration >= self.model.T):
            raise ValueError(f"Scenario.duration must be >= T, got {self.duration}")
        active_mask(self.loss, self.beacons.count, np.zeros(1))  # validates beacon indices
        self.beacons.check_model(self.model)

    @property
    def n_steps(self) -> int:
        """K, the number of steps after the initial state."""
        return int(round(self.duration / self.model.T))

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_steps + 1) * self.model.T

    @property
    def box(self) -> tuple[float, float, float, float]:
        """Environment box (xmin, xmax, ymin, ymax) km, where RIG samples waypoints.

        Random-waypoint beacons: their square. Stationary beacons: the bounding box of the
        beacons and the start, padded by max(2 km, 10 % of its larger side).
        """
        if isinstance(self.beacons, RandomWaypointBeacons):
            h = self.beacons.area / 2
            return (-h, h, -h, h)
        pts = np.vstack([np.asarray(self.beacons.positions), self.x0[None, :2]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = max(2.0, 0.1 * float(np.max(hi - lo)))
        return (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))


#: Most time steps a run may have (duration / T): every step is simulated and logged.
MAX_STEPS = 1_000_000


@dataclass(frozen=True)
class LossEvent(Params):
    """Beacon ``beacon`` (0-based) is no longer heard from ``time`` s on."""

    beacon: int = param(doc="index of the beacon")
    time: float = param(doc="time from which it is unheard", unit="s")


def _beacons_from(value):
    """A beacon model from ``{"kind": name, **its parameters}`` (or a model already)."""
    if isinstance(value, Params):
        return value
    if not isinstance(value, dict):
        raise ParamError("beacons", f"must be a mapping with a kind (got {value!r})")
    values = dict(value)
    kind = values.pop("kind", None)
    if kind not in beacon_models:
        raise ParamError("beacons.kind", f"must be one of {', '.join(beacon_models.names())} "
                         f"(got {kind!r})")
    return beacon_models.get(kind).params.from_dict(values, prefix="beacons")


def beacon_kind(beacons) -> str:
    """The registered name of a beacon model's class."""
    for name, spec in beacon_models.items():
        if type(beacons) is spec.params:
            return name
    raise ValueError(f"{type(beacons).__name__} is not a registered beacon model")


@dataclass(frozen=True)
class ScenarioParams(ModelParams):
    """One experiment's parameters as configured (``scenario.*``; docs/MODEL.md §Scenarios):
    the model (the fields of :class:`ModelParams`), duration, start, the diagonal of the
    prior, the beacons, the beacon losses and the final window of the analysis.

    Defaults are the paper's scenario 1. :meth:`build` gives the :class:`Scenario`.
    """

    name: str = param("s1", doc="scenario name")
    duration: float = param(500.0, rules.positive(), unit="s", doc="length of a run")
    x0: tuple[float, float, float] = param((0.0, 0.0, math.pi), rules.each(rules.finite()),
                                           unit="km, km, rad", doc="true start [x, y, phi]")
    P0: tuple[float, float, float] = param(
        (2.25, 2.25, 0.0076), rules.each(rules.finite()), unit="km^2, km^2, rad^2",
        doc="diagonal of the prior covariance; the filter starts at x0 + e, e ~ N(0, P0)")
    beacons: Any = param(RandomWaypointBeacons(), doc="beacon model: kind and its parameters")
    loss: tuple[LossEvent, ...] = param((), doc="beacon losses [{beacon, time}, ...]")
    window_s: float = param(200.0, rules.positive(), unit="s",
                            doc="final window of the average objective and settling time")
    first_bearing: bool = param(False, doc="measure the beacons at k = 0 and update the "
                                "prior before the first decision (default: k = 0 is the prior)")

    def __post_init__(self):
        object.__setattr__(self, "beacons", _beacons_from(self.beacons))
        super().__post_init__()

    def check(self):
        for i, v in enumerate(self.P0):
            if not v > 0:
                raise ParamError(f"P0[{i}]", "P0 must be positive definite: every diagonal "
                                 f"entry must be > 0 (got {v!r})")
        steps = self.duration / self.T
        if steps < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ParamError("duration", f"must be a positive multiple of scenario.T = "
                             f"{self.T!r} (got {self.duration!r})")
        if steps > MAX_STEPS:
            raise ParamError("duration", f"duration / T = {steps:.3g} steps per run; at most "
                             f"{MAX_STEPS:.0e} (every step of every run is logged)")
        if self.window_s > self.duration:
            raise ParamError("window_s", f"must be <= scenario.duration = {self.duration!r} "
                             f"(got {self.window_s!r})")
        try:
            self.beacons.check_model(self)
        except ParamError as err:
            raise err.within("beacons") from None
        count, lost = self.beacons.count, {}
        for i, event in enumerate(self.loss):
            key = f"loss[{i}]"
            if not 0 <= event.beacon < count:
                raise ParamError(f"{key}.beacon", f"beacon index out of range: {event.beacon} "
                                 f"but there are {count} beacons (0..{count - 1})")
            if event.beacon in lost:
                raise ParamError(f"{key}.beacon", f"beacon {event.beacon} is already lost by "
                                 f"scenario.loss[{lost[event.beacon]}]")
            lost[event.beacon] = i
            if not 0 <= event.time <= self.duration:
                raise ParamError(f"{key}.time", f"must be in [0, scenario.duration = "
                                 f"{self.duration!r}] (got {event.time!r})")

    def to_dict(self) -> dict:
        out = super().to_dict()
        out["beacons"] = {"kind": beacon_kind(self.beacons), **self.beacons.to_dict()}
        return out

    @property
    def model(self) -> ModelParams:
        return ModelParams(**{name: getattr(self, name)
                              for name in ModelParams.__dataclass_fields__})

    def build(self) -> "Scenario":
        return Scenario(model=self.model, duration=self.duration, x0=np.asarray(self.x0),
                        P0=np.diag(np.asarray(self.P0)), beacons=self.beacons,
                        loss=tuple((e.beacon, e.time) for e in self.loss), name=self.name,
                        first_bearing=self.first_bearing)


def run_streams(seed: int, run: int) -> dict[str, np.random.Generator]:
    """The named random streams of run ``run`` (see module docstring)."""
    children = np.random.SeedSequence(int(seed), spawn_key=(int(run),)).spawn(len(STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, children)}


def _draw_run(scenario: Scenario, streams) -> dict[str, np.ndarray]:
    """Everything random about one run, drawn up front from its own streams."""
    K, B = scenario.n_steps, scenario.beacons.count
    L0, _ = cholesky3(scenario.P0)
    beacon_pos, beacon_vel = scenario.beacons.track(K, scenario.model.T, streams["beacons"])
    return {
        "initial_error": L0 @ streams["initial"].standard_normal(3),
        "beacons": beacon_pos,
        "beacon_velocity": beacon_vel,
        "process": streams["process"].standard_normal((K, 3)) * np.sqrt(np.diag(scenario.model.Q)),
        "measurement": streams["measurement"].standard_normal((K + 1, B)),
    }


def simulate(scenario: Scenario, planner: Planner, estimator: Estimator | UKFParams, seed: int,
             runs, lookahead_ukf: UKFParams | None = None) -> Trajectory:
    """Simulate the closed loop for the runs ``runs`` (run indices) in one batch.

    ``estimator`` is any :class:`aoa_ipp.estimators.Estimator`, or a :class:`UKFParams`
    for the UKF with those parameters. The planner plans from the estimator's Gaussian
    summary with the UKF parameters ``lookahead_ukf`` (default: the planner's setting,
    :meth:`~aoa_ipp.planners.base.Planner.lookahead_ukf`, whose default is the estimator's
    :attr:`~aoa_ipp.estimators.Estimator.lookahead_ukf`).

    Returns a :class:`Trajectory` with N = len(runs). A run whose filter covariance stops
    being positive definite (or whose estimate is not finite) is stopped at that step:
    its ``error`` names the run, step and stage, ``failed_step`` records the step, and its
    arrays from that step on repeat its last good values (NIS NaN); the other runs are
    unaffected.
    """
    estimator = as_estimator(estimator)
    ukf = (planner.lookahead_ukf(estimator.lookahead_ukf) if lookahead_ukf is None
           else lookahead_ukf)
    runs = np.asarray(list(runs), dtype=int)
    if runs.ndim != 1 or runs.size == 0:
        raise ValueError("simulate needs at least one run index")
    model = scenario.model
    K, B, N = scenario.n_steps, scenario.beacons.count, runs.size
    t = scenario.times

    streams = [run_streams(seed, r) for r in runs]
    draws = [_draw_run(scenario, s) for s in streams]
    beacons = np.stack([d["beacons"] for d in draws])               # (N, K+1, B, 2)
    beacon_vel = np.stack([d["beacon_velocity"] for d in draws])    # (N, K+1, B, 2)
    process = np.stack([d["process"] for d in draws])               # (N, K, 3)
    meas_noise = np.stack([d["measurement"] for d in draws])        # (N, K+1, B)
    active = np.broadcast_to(active_mask(scenario.loss, B, t), (N, K + 1, B))
    heard = active.copy()
    heard[:, 0] = scenario.first_bearing & active[:, 0]

    out = Trajectory.allocate(runs.copy(), t, n_beacons=B, plan_points=planner.plan_points)
    out.heard[:], out.beacons[:] = heard, beacons
    out.truth[:, 0] = scenario.x0
    out.truth[:, 0, 2] = wrap(scenario.x0[2])
    mean0 = scenario.x0 + np.stack([d["initial_error"] for d in draws])
    mean0[:, 2] = wrap(mean0[:, 2])

    def measure(k, truth):
        """Bearings (N, B) at step k from the true states (N, 3); NaN where not heard."""
        b = beacons[:, k]
        z = wrap(bearings(truth, b)
                 + np.sqrt(measurement_variance(truth, b, model)) * meas_noise[:, k])
        out.bearings[:, k] = np.where(heard[:, k], z, np.nan)
        return z

    P0 = scenario.P0
    failed = np.zeros(N, dtype=bool)
    if scenario.first_bearing:
        # The bearings of k = 0 update the Gaussian prior by the UKF update and the filter
        # starts from the result: exact for the UKF, the only estimator it is allowed with.
        if not isinstance(estimator, UKFEstimator):
            raise ValueError(f"scenario.first_bearing is implemented for estimator=ukf only "
                             f"(got {estimator.name})")
        z0 = measure(0, out.truth[:, 0])
        P_prior = np.broadcast_to(P0, (N, 3, 3))
        m_new, P_new = update(mean0, P_prior, z0, heard[:, 0], beacons[:, 0], model,
                              estimator.params, check=False)
        failed = ~(cholesky3(P_new)[1] & np.all(np.isfinite(m_new), axis=-1))
        for i in np.flatnonzero(failed):
            exc = CovarianceNotPositiveDefinite("filter", (np.array([i]),), runs=[runs[i]])
            out.error[i], out.failed_step[i] = f"{exc} at step 0", 0
        mean0 = np.where(failed[:, None], mean0, m_new)
        P0 = np.where(failed[:, None, None], P_prior, P_new)
    filt, summary = estimator.init_state(mean0, P0, [s["estimator"] for s in streams], model)
    mean, cov = summary.mean, summary.cov
    out.estimate[:, 0], out.covariance[:, 0] = mean, cov

    state = planner.init_state([s["planner"] for s in streams], model)
    for k in range(K + 1):
        belief = Belief(mean=mean, cov=cov, beacons=beacons[:, k],
                        beacon_velocity=beacon_vel[:, k], heard=active[:, k])
        decision, state = planner.decide(state, belief, model, ukf)
        out.omega[:, k] = decision.omega
        out.objective[:, k] = decision.cost
        out.plan[:, k] = decision.plan
        out.decision_time_s[:, k] = decision.wall_time_s / N
        if k == K:
            break
        truth = kinematics(out.truth[:, k], decision.omega, model) + process[:, k]
        truth[:, 2] = wrap(truth[:, 2])
        out.truth[:, k + 1] = truth
        z = measure(k + 1, truth)

        new_filt, step = estimator.step(filt, decision.omega, z, heard[:, k + 1],
                                        beacons[:, k + 1], model)
        newly = ~step.ok & ~failed
        for i in np.flatnonzero(newly):
            exc = CovarianceNotPositiveDefinite("filter", (np.array([i]),), runs=[runs[i]])
            out.error[i] = f"{exc} at step {k + 1}"
            out.failed_step[i] = k + 1
        failed |= newly
        # A failed run keeps its last good belief so the batch stays well defined.
        filt = keep_where(failed, filt, new_filt)
        mean = np.where(failed[:, None], mean, step.mean)
        cov = np.where(failed[:, None, None], cov, step.cov)
        out.estimate[:, k + 1], out.covariance[:, k + 1] = mean, cov
        out.nis[:, k + 1] = np.where(failed, np.nan, step.nis)
        out.nis_dof[:, k + 1] = np.where(failed, 0, step.nis_dof)
    return out
