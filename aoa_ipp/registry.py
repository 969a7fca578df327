"""Registries of planners, estimators and beacon models, and their plugins.

Each kind registers itself in its own module with a spec that says everything the layers
above need to know of it: its name, its parameter class (an :class:`aoa_ipp.schema.Params`,
from which the pipeline derives its Hydra config), how to build it, and what the analysis
shows of it. ``pipeline/`` and ``analysis/`` iterate these registries and never switch on a
name.

Where entries come from, on the first look-up:

- every module of the packages :mod:`aoa_ipp.planners` and :mod:`aoa_ipp.estimators` (and
  :mod:`aoa_ipp.beacons`) is imported, and each registers what it defines with
  :func:`register_planner`, :func:`register_estimator` or :func:`register_beacons`;
- installed distributions are asked for the entry-point groups ``aoa_ipp.planners`` and
  ``aoa_ipp.estimators``; each entry point names a spec object (or a function returning one),
  e.g. in a plugin's ``pyproject.toml``::

      [project.entry-points."aoa_ipp.planners"]
      weave = "aoa_weave:SPEC"

A plugin entry that cannot be loaded, or that is not a spec of the right kind, is reported
with the distribution and entry point when its name is looked up (other names still work).
"""
from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Generic, TypeVar

from .schema import Params

__all__ = ["PlannerSpec", "EstimatorSpec", "BeaconSpec", "Registry", "RegistryError",
           "planners", "estimators", "beacon_models", "register_planner",
           "register_estimator", "register_beacons"]

PLAN_STYLES = ("branch", "waypoint", "none")


@dataclass(frozen=True)
class PlannerSpec:
    """A planner: ``build(params, scenario)`` returns an :class:`aoa_ipp.planners.Planner`.

    params : the :class:`Params` subclass of its parameters (the config ``planner.*`` keys).
    report_keys : parameters that name a cell in labels, summary tables and figures.
    nodes_per_decision : ``f(params) -> float | None``, covariance evaluations per decision
        (the x-axis of the decision-time figure, paper Fig. 8); None when not meaningful.
    plan : how to draw its :attr:`Decision.plan` — ``"branch"`` (the chosen branch's
        waypoints as a polyline), ``"waypoint"`` (one target point), ``"none"``.
    group_key : the parameter whose values make separate curves in figures over
        ``nodes_per_decision`` (e.g. LSLA's ``branch``, RIG's ``r_near``), or None.
    """

    name: str
    params: type
    build: Callable[..., Any]
    report_keys: tuple[str, ...] = ()
    nodes_per_decision: Callable[[Any], "float | None"] | None = None
    plan: str = "branch"
    group_key: str | None = None
    doc: str = ""

    def __post_init__(self):
        _check_spec(self)
        if self.plan not in PLAN_STYLES:
            raise ValueError(f"PlannerSpec {self.name!r}: plan must be one of {PLAN_STYLES}")
        for key in self.report_keys + ((self.group_key,) if self.group_key else ()):
            if key not in self.params.__dataclass_fields__:
                raise ValueError(f"PlannerSpec {self.name!r}: report key {key!r} is not a "
                                 "parameter")

    def nodes(self, params) -> "float | None":
        return None if self.nodes_per_decision is None else self.nodes_per_decision(params)


@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator: ``build(params)`` returns what :func:`aoa_ipp.simulate.simulate` runs."""

    name: str
    params: type
    build: Callable[..., Any]
    report_keys: tuple[str, ...] = ()
    doc: str = ""

    def __post_init__(self):
        _check_spec(self)


@dataclass(frozen=True)
class BeaconSpec:
    """A beacon model: its parameter class is the model itself (it has ``track``)."""

    name: str
    params: type
    doc: str = ""

    def __post_init__(self):
        _check_spec(self)

    def build(self, params):
        return params


def _check_spec(spec) -> None:
    if not isinstance(spec.name, str) or not spec.name.isidentifier():
        raise ValueError(f"registry: a name must be an identifier, got {spec.name!r}")
    if not (isinstance(spec.params, type) and issubclass(spec.params, Params)):
        raise ValueError(f"registry: {spec.name!r}.params must be a Params subclass")
    if "name" in spec.params.__dataclass_fields__ or "kind" in spec.params.__dataclass_fields__:
        raise ValueError(f"registry: {spec.name!r}.params may not have a field 'name' or "
                         "'kind' (the config uses it to choose the entry)")


class RegistryError(KeyError):
    """An unknown name, or a plugin that could not be loaded."""

    def __str__(self) -> str:
        return str(self.args[0])


S = TypeVar("S")


class Registry(Generic[S]):
    """Named specs of one kind, filled from the built-in modules and the entry points."""

    def __init__(self, kind: str, spec_type: type, modules: tuple[str, ...] = (),
                 packages: tuple[str, ...] = (), group: str | None = None):
        self.kind = kind
        self.spec_type = spec_type
        self.modules = modules
        self.packages = packages
        self.group = group
        self._specs: dict[str, S] = {}
        self._origin: dict[str, str] = {}
        self._broken: dict[str, str] = {}
        self._loaded = False
        self._loading = False

    def register(self, spec: S, origin: str = "") -> S:
        if not isinstance(spec, self.spec_type):
            raise TypeError(f"register: expected a {self.spec_type.__name__}, got {spec!r}")
        old = self._specs.get(spec.name)
        if old is not None and old is not spec and not _same_spec(old, spec):
            raise ValueError(f"{self.kind} {spec.name!r} is registered twice "
                             f"({self._origin.get(spec.name) or 'built in'} and "
                             f"{origin or spec.build!r})")
        self._specs[spec.name] = spec
        self._origin.setdefault(spec.name, origin)
        return spec

    def _load(self) -> None:
        if self._loaded or self._loading:
            return
        self._loading = True
        try:
            for name in self.modules:
                importlib.import_module(name)
            for package in self.packages:
                pkg = importlib.import_module(package)
                for info in pkgutil.iter_modules(pkg.__path__):
                    if not info.name.startswith("_"):
                        importlib.import_module(f"{package}.{info.name}")
            if self.group:
                for ep in metadata.entry_points(group=self.group):
                    self._load_entry_point(ep)
            self._loaded = True
        finally:
            self._loading = False

    def _load_entry_point(self, ep) -> None:
        dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
        where = f"entry point {ep.name} = {ep.value} of {dist} (group {self.group})"
        try:
            obj = ep.load()
            spec = obj() if callable(obj) and not isinstance(obj, self.spec_type) else obj
            if not isinstance(spec, self.spec_type):
                raise TypeError(f"it is a {type(spec).__name__}, not a "
                                f"{self.spec_type.__name__}")
            if spec.name != ep.name:
                raise ValueError(f"its spec is named {spec.name!r}, not {ep.name!r}")
            self.register(spec, origin=where)
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not hide the others
            self._broken[ep.name] = f"{where} cannot be loaded: {type(exc).__name__}: {exc}"

    def names(self) -> list[str]:
        self._load()
        return sorted(self._specs)

    def __contains__(self, name) -> bool:
        self._load()
        return name in self._specs

    def get(self, name: str) -> S:
        self._load()
        if name in self._specs:
            return self._specs[name]
        if name in self._broken:
            raise RegistryError(self._broken[name])
        raise RegistryError(f"unknown {self.kind} {name!r} (choose from "
                            f"{', '.join(self.names())})")

    __getitem__ = get

    def items(self):
        self._load()
        return sorted(self._specs.items())

    def problem(self, name: str) -> str | None:
        """Why the plugin entry ``name`` could not be loaded, or None."""
        self._load()
        return self._broken.get(name)

    def origin(self, name: str) -> str:
        """Where ``name`` came from: ``""`` for a built-in entry, else its entry point."""
        self._load()
        return self._origin.get(name, "")


def _same_spec(a, b) -> bool:
    """Re-importing a module (e.g. under another name) registers an equal spec again."""
    return (a.name == b.name and a.params.__qualname__ == b.params.__qualname__
            and a.params.__module__ == b.params.__module__)


planners: Registry[PlannerSpec] = Registry(
    "planner", PlannerSpec, packages=("aoa_ipp.planners",), group="aoa_ipp.planners")
estimators: Registry[EstimatorSpec] = Registry(
    "estimator", EstimatorSpec, packages=("aoa_ipp.estimators",), group="aoa_ipp.estimators")
beacon_models: Registry[BeaconSpec] = Registry(
    "beacon model", BeaconSpec, modules=("aoa_ipp.beacons",))


def register_planner(spec: PlannerSpec) -> PlannerSpec:
    return planners.register(spec)


def register_estimator(spec: EstimatorSpec) -> EstimatorSpec:
    return estimators.register(spec)


def register_beacons(spec: BeaconSpec) -> BeaconSpec:
    return beacon_models.register(spec)
