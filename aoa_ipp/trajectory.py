"""The closed loop's output: per-step arrays for a batch of runs, declared once.

:data:`STEP_FIELDS` is the one data contract between the science (:mod:`aoa_ipp.simulate`),
the logs (:mod:`pipeline.log_format`, :mod:`pipeline.log_writer`, :mod:`pipeline.log_reader`)
and the analysis (:mod:`analysis.load`, :mod:`analysis.rerun_view`). Each entry names one
per-step quantity: its dimensions, dtype, unit, meaning and its field in the protobuf
message ``aoa_ipp.Step`` of the run log (``docs/LOG_FORMAT.md``, whose field table is
generated from it). The :class:`Trajectory` allocation, the message descriptor, the log
writer and reader, the analysis loader and the Rerun time series are all derived from it.

Dimensions: N runs, K steps after the initial state (so ``"K+1"`` time steps, k = 0 is the
initial state), ``"B"`` beacons, ``"P"`` plan points; integers are fixed sizes.

Adding a per-step quantity: append a :class:`StepField` with the next free protobuf field
number, and fill it in :func:`aoa_ipp.simulate.simulate`. Arrays are allocated with the
field's :attr:`StepField.fill` (NaN, False or 0), which is what k = 0 keeps when nothing
is measured there.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

#: The symbolic dimensions of the per-step arrays.
STEPS, BEACONS, PLAN_POINTS = "K+1", "B", "P"

#: Protobuf scalar types a field may use, by the numpy dtype kind each one stores.
PROTO_KINDS = {"double": "f", "bool": "b", "uint32": "u", "int32": "i", "int64": "i",
               "sint64": "i"}

#: Where a field's values come from: ``"run"`` an (N, *dims) array per run of the batch,
#: ``"batch"`` one (K+1,) array shared by the batch (the times), ``"index"`` the step
#: index k itself (in every message, never stored as an array).
SCOPES = ("run", "batch", "index")


@dataclass(frozen=True)
class StepField:
    """One per-step quantity of a run.

    ``dims`` are the dimensions of one run's array, the first always ``"K+1"`` (a
    :class:`Trajectory` adds the leading N); ``dtype`` a numpy dtype name; ``unit`` and
    ``meaning`` as documented (markdown); ``number`` and ``proto`` its protobuf field number
    and scalar type in ``aoa_ipp.Step`` (a per-step scalar is a singular field, anything
    larger a packed repeated field holding the values of step k in row-major order).
    """

    name: str
    dims: tuple
    dtype: str
    unit: str
    meaning: str
    number: int
    proto: str
    scope: str = "run"

    def __post_init__(self):
        if not self.dims or self.dims[0] != STEPS:
            raise ValueError(f"{self.name}: dims must start with {STEPS!r}, got {self.dims}")
        if self.scope not in SCOPES:
            raise ValueError(f"{self.name}: scope must be one of {SCOPES}, got {self.scope!r}")
        if PROTO_KINDS.get(self.proto) != np.dtype(self.dtype).kind:
            raise ValueError(f"{self.name}: protobuf type {self.proto!r} cannot hold "
                             f"dtype {self.dtype}")

    @property
    def scalar(self) -> bool:
        """One value per step: a singular protobuf field."""
        return self.dims == (STEPS,)

    @property
    def fill(self):
        """The value an allocated array starts with: NaN, False or 0 by dtype."""
        kind = np.dtype(self.dtype).kind
        return math.nan if kind == "f" else (False if kind == "b" else 0)

    def shape(self, sizes: Mapping[str, int]) -> tuple:
        """One run's shape with the symbolic dimensions replaced by ``sizes`` (a symbol
        without a size is left as its string)."""
        return tuple(sizes.get(d, d) if isinstance(d, str) else d for d in self.dims)

    def values_per_step(self) -> str:
        """How many values one step holds, as documented: ``1``, ``3``, ``9``, ``B``, ``2B``."""
        fixed = math.prod(d for d in self.dims[1:] if not isinstance(d, str))
        symbols = "".join(d for d in self.dims[1:] if isinstance(d, str))
        return symbols if symbols and fixed == 1 else f"{fixed}{symbols}"


_F = StepField
#: The per-step fields of a run, in protobuf field-number order.
STEP_FIELDS: tuple[StepField, ...] = (
    _F("k", (STEPS,), "uint32", "–", "step index", 1, "uint32", scope="index"),
    _F("t", (STEPS,), "float64", "s", "`k * T`", 2, "double", scope="batch"),
    _F("truth", (STEPS, 3), "float64", "km, km, rad",
       "true state `x, y, phi` (phi in [-pi, pi))", 3, "double"),
    _F("estimate", (STEPS, 3), "float64", "km, km, rad",
       "filter estimate xhat k|k, after the update with the bearings of step k; at k = 0 "
       "the initial estimate `x0 + e`", 4, "double"),
    _F("covariance", (STEPS, 3, 3), "float64", "km², km·rad, rad²",
       "P k|k, row-major; `P0` at k = 0", 5, "double"),
    _F("omega", (STEPS,), "float64", "rad/s",
       "turn rate decided at k and applied from k to k+1 (the last one is decided but not "
       "applied)", 6, "double"),
    _F("bearings", (STEPS, BEACONS), "float64", "rad",
       "measured bearing of each beacon relative to the heading, wrapped to [-pi, pi); "
       "**NaN where not heard**", 7, "double"),
    _F("heard", (STEPS, BEACONS), "bool", "–", "whether each beacon was heard at step k",
       8, "bool"),
    _F("beacons", (STEPS, BEACONS, 2), "float64", "km",
       "beacon positions at step k: `x0, y0, x1, y1, ...`", 9, "double"),
    _F("objective", (STEPS,), "float64", "–",
       "cost of the branch the planner chose at step k (docs/MODEL.md §Objective; NaN if "
       "the planner has none)", 10, "double"),
    _F("decision_time_s", (STEPS,), "float64", "s",
       "wall time of the decision at k, per run (a batch's time divided by the runs "
       "deciding together)", 11, "double"),
    _F("plan", (STEPS, PLAN_POINTS, 2), "float64", "km",
       "predicted positions of the chosen branch's waypoints: `x0, y0, x1, y1, ...` "
       "(P may be 0)", 12, "double"),
    _F("nis", (STEPS,), "float64", "–",
       "normalized innovation squared of the update at step k over the heard beacons "
       "(docs/MODEL.md §Innovation monitoring); **NaN where none was heard** (all of k = 0) "
       "and from a failed run's failed step on", 13, "double"),
    _F("nis_dof", (STEPS,), "uint32", "–",
       "degrees of freedom of `nis`: the number of beacons heard at step k (0 where `nis` "
       "is NaN)", 14, "uint32"),
)
del _F


def run_arrays(fields: Iterable[StepField] = STEP_FIELDS) -> tuple[str, ...]:
    """Names of the fields held per run, (N, *dims) in a :class:`Trajectory`."""
    return tuple(f.name for f in fields if f.scope == "run")


def logged_arrays(fields: Iterable[StepField] = STEP_FIELDS) -> tuple[str, ...]:
    """Names of the arrays of one run (``t`` and the run fields), as :meth:`Trajectory.run`
    returns them and the log reader gives them back."""
    return tuple(f.name for f in fields if f.scope != "index")


#: The per-run arrays of :data:`STEP_FIELDS`.
RUN_ARRAYS = run_arrays()


def dimension_sizes(fields: Iterable[StepField], shapes: Mapping[str, tuple]) -> dict[str, int]:
    """Sizes of the symbolic dimensions, each read off the first field (in ``fields``
    order) whose array in ``shapes`` (name -> one run's shape) has the field's rank."""
    sizes: dict[str, int] = {}
    for f in fields:
        shape = shapes.get(f.name)
        if shape is None or len(shape) != len(f.dims):
            continue
        for d, size in zip(f.dims, shape):
            if isinstance(d, str):
                sizes.setdefault(d, int(size))
    return sizes


class Trajectory:
    """Arrays of a batch of closed-loop runs: one (N, *dims) array per run field.

    Attributes
    ----------
    run_index : (N,) int — the Monte Carlo run numbers (seed streams) of the batch.
    t : (K+1,) float — time of step k, ``k * T`` seconds.
    <field> : (N, *dims) — one array per ``"run"`` field of ``fields``
        (:data:`STEP_FIELDS`: truth, estimate, covariance, omega, bearings, heard, beacons,
        objective, decision_time_s, plan; see each field's meaning there).
    arrays : dict — the same arrays by name.
    error : list of N entries, None for a run that completed, else the message of the
        fault that stopped it (e.g. :class:`aoa_ipp.ukf.CovarianceNotPositiveDefinite`);
        a failed run's arrays hold finite values only up to ``failed_step``.
    failed_step : (N,) int — step at which a run failed, -1 where it completed.
    fields : the declaration the arrays follow.
    """

    def __init__(self, run_index, t, *, error=None, failed_step=None,
                 fields: Iterable[StepField] = STEP_FIELDS, **arrays):
        self.fields = tuple(fields)
        names = run_arrays(self.fields)
        if set(arrays) != set(names):
            raise TypeError(f"Trajectory needs the arrays {sorted(names)}, got {sorted(arrays)}")
        self.run_index = np.asarray(run_index)
        self.t = np.asarray(t)
        n = self.run_index.shape[0]
        self.arrays = {name: np.asarray(arrays[name]) for name in names}
        sizes = dimension_sizes(self.fields, {name: a.shape[1:] for name, a in self.arrays.items()})
        sizes[STEPS] = self.t.shape[0]
        for f in self.fields:
            if f.scope == "run" and self.arrays[f.name].shape != (n,) + f.shape(sizes):
                raise ValueError(f"Trajectory.{f.name} has shape {self.arrays[f.name].shape}, "
                                 f"expected {(n,) + f.shape(sizes)}")
        self.error = [None] * n if error is None else list(error)
        self.failed_step = (np.full(n, -1, dtype=int) if failed_step is None
                            else np.asarray(failed_step))

    @classmethod
    def allocate(cls, run_index, t, *, n_beacons: int, plan_points: int,
                 fields: Iterable[StepField] = STEP_FIELDS) -> Trajectory:
        """A batch of N = len(run_index) runs with every array filled with its field's
        :attr:`StepField.fill`, no run failed."""
        run_index, t = np.asarray(run_index), np.asarray(t)
        sizes = {STEPS: t.shape[0], BEACONS: int(n_beacons), PLAN_POINTS: int(plan_points)}
        n = run_index.shape[0]
        fields = tuple(fields)
        arrays = {f.name: np.full((n,) + f.shape(sizes), f.fill, dtype=f.dtype)
                  for f in fields if f.scope == "run"}
        return cls(run_index, t, fields=fields, **arrays)

    def __getattr__(self, name):
        # Only called when normal lookup fails: the field arrays by name (traj.truth).
        try:
            return self.__dict__["arrays"][name]
        except KeyError:
            raise AttributeError(f"Trajectory has no attribute {name!r}") from None

    def __dir__(self):
        return [*super().__dir__(), *self.arrays]

    @property
    def n_runs(self) -> int:
        return int(self.run_index.shape[0])

    @property
    def n_steps(self) -> int:
        """K + 1, the number of logged time steps."""
        return int(self.t.shape[0])

    @property
    def n_beacons(self) -> int:
        return int(self.heard.shape[2])

    def run(self, i: int) -> dict[str, np.ndarray]:
        """Arrays of the batch's i-th run (leading N dimension dropped), plus ``t``."""
        out = {"t": self.t}
        out.update((name, a[i]) for name, a in self.arrays.items())
        return out
