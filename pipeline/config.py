"""Structured configs (Hydra 1.3 ConfigStore), validation with one-line errors, builders.

The YAML tree lives in ``conf/`` (:func:`conf_dir`): ``config.yaml`` composes the groups
``scenario/``, ``planner/``, ``estimator/``, ``runner/`` over the schemas registered here by
:func:`register_configs`, and ``experiment/`` files reproduce one table or figure each.

- :func:`resolve` turns a composed config into the plain dict that is stored with every
  run and checks every rule of the science: types, unknown
  keys, ranges, consistency between keys. A violation raises :class:`ConfigError`, whose
  ``str()`` is one line ``"<key>: <rule>"``.
- :func:`precheck` does what ``aoa-run`` will do with a command line — compose, expand the
  sweep (command-line sweeps and the experiment's ``hydra.sweeper.params``, exactly like
  Hydra's basic sweeper) — and resolves every cell before anything is written.
- :func:`build_scenario`, :func:`build_planner`, :func:`build_ukf` turn a resolved dict
  into ``aoa_ipp`` objects; :func:`config_hash` identifies the results a config determines.

Configs are never instantiated from ``_target_`` (a config naming code to import is
rejected), so a config file cannot run arbitrary code.
"""
from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, List, Mapping, Optional

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf import errors as oc_errors

# ---------------------------------------------------------------------------------------
# Enums (OmegaConf validates them; typing.Literal is not supported by OmegaConf 2.3)


class BeaconKind(Enum):
    random_waypoint = "random_waypoint"
    stationary = "stationary"


class Objective(Enum):
    posterior = "posterior"
    predicted = "predicted"
    trace = "trace"
    logdet = "logdet"


class Branch(Enum):
    all = "all"
    leaf = "leaf"


class RunnerKind(Enum):
    local = "local"
    dask = "dask"


class Progress(Enum):
    auto = "auto"
    bar = "bar"
    log = "log"
    none = "none"


# ---------------------------------------------------------------------------------------
# Schemas. Scenario defaults are scenario 1's (docs/MODEL.md §Scenarios / s1); units km, s, rad.



#: Most time steps a run may have (duration / T): every step is simulated and logged.
MAX_STEPS = 1_000_000

@dataclass
class BeaconsConfig:
    """Beacons: ``random_waypoint`` (count, area = side of the square centred on the origin,
    km, speed km/s) or ``stationary`` (positions [[x, y], ...] km; count must match)."""

    kind: BeaconKind = BeaconKind.random_waypoint
    count: int = 3
    area: float = 20.0
    speed: float = 0.050
    #: [[x, y], ...] km; typed Any because OmegaConf 2.3 rejects ints in nested float
    #: lists ([[0, 1]]); :func:`validate` checks the entries and converts them to float
    positions: Optional[List[Any]] = None


@dataclass
class LossEvent:
    """Beacon ``beacon`` (0-based) is no longer heard from ``time`` s on."""

    beacon: int = MISSING
    time: float = MISSING


@dataclass
class ScenarioConfig:
    name: str = "s1"
    duration: float = 500.0
    T: float = 1.0
    V: float = 0.030
    omega_max: float = 0.1
    q: List[float] = field(default_factory=lambda: [1e-4, 1e-4, 1e-4])
    sigma2: float = 6.8e-6
    sigma2_min: float = 3.04e-4
    d_min: float = 0.1
    x0: List[float] = field(default_factory=lambda: [0.0, 0.0, math.pi])
    #: diagonal of the prior covariance P0
    P0: List[float] = field(default_factory=lambda: [2.25, 2.25, 0.0076])
    beacons: BeaconsConfig = field(default_factory=BeaconsConfig)
    loss: List[LossEvent] = field(default_factory=list)
    #: final window of the average objective and settling time, s
    window_s: float = 200.0


@dataclass
class LSLAConfig:
    name: str = "lsla"
    l: int = 3  # noqa: E741 (the paper's symbol)
    m: int = 3
    objective: Objective = Objective.posterior
    branch: Branch = Branch.all
    predict_beacons: bool = False


@dataclass
class RIGConfig:
    """Defaults mirror :class:`aoa_ipp.planners.rig.RIGTree` (its docstring says why)."""

    name: str = "rig"
    n_samples: int = 81
    r_near: float = 10.0
    step: float = 1.0
    budget: float = 3.0
    prune_radius: float = 1.0
    replan_every: int = 30
    objective: Objective = Objective.posterior
    #: sampling box (xmin, xmax, ymin, ymax) km; null = the scenario's box (Scenario.box)
    bounds: Optional[List[float]] = None


@dataclass
class StraightConfig:
    name: str = "straight"


@dataclass
class LoiterConfig:
    name: str = "loiter"


@dataclass
class EstimatorConfig:
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    redraw: bool = True


@dataclass
class RunnerConfig:
    kind: RunnerKind = RunnerKind.local
    #: worker processes; null = the number of cores
    workers: Optional[int] = None
    #: Dask scheduler address (kind=dask, required there); the runner never starts a cluster
    address: Optional[str] = None
    batch_size: int = 10
    progress: Progress = Progress.auto
    log_every_s: float = 10.0


@dataclass
class Config:
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    # Any: the planner group swaps between differently-typed schemas (PLANNER_SCHEMAS)
    planner: Any = MISSING
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    runs: int = 100
    seed: int = 0
    out: str = "results/single"
    experiment: Optional[str] = None


PLANNER_SCHEMAS = {"lsla": LSLAConfig, "rig": RIGConfig, "straight": StraightConfig,
                   "loiter": LoiterConfig}
TOP_KEYS = ("scenario", "planner", "estimator", "runner", "runs", "seed", "out", "experiment")
#: the parts of a resolved config that determine the results (see :func:`config_hash`)
HASHED_KEYS = ("scenario", "planner", "estimator", "seed")

SCHEMA_NAME = "aoa_schema"


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent; storing again replaces).

    ``aoa_schema`` is the primary schema (``config.yaml`` lists it first in its defaults);
    ``schema/planner/<name>`` are the planner schemas each ``conf/planner/<name>.yaml``
    extends with ``- /schema/planner/<name>@_here_``.
    """
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name=SCHEMA_NAME, node=Config)
    for name, schema in PLANNER_SCHEMAS.items():
        cs.store(group="schema/planner", name=name, node=schema)


def conf_dir() -> str:
    """Absolute path of the repository's ``conf/`` directory."""
    return str(Path(__file__).resolve().parent.parent / "conf")


# ---------------------------------------------------------------------------------------
# Errors


class ConfigError(ValueError):
    """An invalid configuration: ``key`` is the full dotted key, ``rule`` what is wrong.

    ``str(err)`` is the one line ``"<key>: <rule>"``. ``overrides`` (when raised by
    :func:`precheck`) lists the overrides of the sweep cell that failed.
    """

    def __init__(self, key: str, rule: str, overrides: Optional[list[str]] = None):
        self.key = str(key)
        self.rule = " ".join(str(rule).split())  # one line, whatever the source said
        self.overrides = list(overrides) if overrides is not None else None
        super().__init__(f"{self.key}: {self.rule}")

    def __str__(self) -> str:
        return f"{self.key}: {self.rule}"

    def __reduce__(self):
        return (ConfigError, (self.key, self.rule, self.overrides))


_ARTICLES = {"Integer": "an integer", "Float": "a number", "Boolean": "a boolean (true/false)",
             "String": "a string"}


def _omegaconf_rule(exc: oc_errors.OmegaConfBaseException) -> str:
    msg = (getattr(exc, "msg", None) or str(exc)).strip().splitlines()[0] if str(exc) else ""
    if isinstance(exc, oc_errors.MissingMandatoryValue):
        return "is required but missing (???)"
    if isinstance(exc, (oc_errors.ConfigKeyError, oc_errors.ConfigAttributeError)):
        if "not in struct" in msg or "not in '" in msg or "Key '" in msg:
            return "unknown key"
    if isinstance(exc, oc_errors.InterpolationResolutionError):
        return f"cannot resolve interpolation ({msg})"
    m = re.match(r"Value '(.*?)' (?:of type '[^']*' )?could not be converted to (\w+)", msg)
    if m:
        what = _ARTICLES.get(m.group(2), m.group(2))
        return f"must be {what} (got {m.group(1)!r})"
    m = re.match(r"Value '(.*?)' is not a valid bool", msg)
    if m:
        return f"must be a boolean (true/false) (got {m.group(1)!r})"
    m = re.match(r"Invalid value '(.*?)', expected one of \[(.*)\]", msg)
    if m:
        return f"must be one of {m.group(2)} (got {m.group(1)!r})"
    m = re.match(r"Invalid value assigned: (\w+) is not a (ListConfig|DictConfig)", msg)
    if m:
        what = "a list" if m.group(2) == "ListConfig" else "a mapping"
        return f"must be {what} (got {getattr(exc, 'value', None)!r})"
    if ("cannot be assigned None" in msg or "is not Optional" in msg
            or "field cannot be None" in msg.lower()):
        return "must not be null"
    if "does not support deletion" in msg:
        return "cannot be deleted"
    m = re.match(r"Invalid type assigned: (\w+) is not a subclass of (\w+)", msg)
    if m:
        return f"must be a {m.group(2)} (got a {m.group(1)})"
    return msg or type(exc).__name__


def _omegaconf_key(exc: oc_errors.OmegaConfBaseException, prefix: str = "") -> str:
    key = getattr(exc, "full_key", None) or getattr(exc, "key", None) or ""
    key = str(key)
    if prefix and not key.startswith(prefix):
        key = f"{prefix}.{key}" if key else prefix
    return key or prefix or "config"


def _from_omegaconf(exc: oc_errors.OmegaConfBaseException, prefix: str = "") -> ConfigError:
    return ConfigError(_omegaconf_key(exc, prefix), _omegaconf_rule(exc))


# ---------------------------------------------------------------------------------------
# resolve


def _find_target(node: Any, path: str) -> Optional[str]:
    """Full key of the first ``_target_`` key in a (Dict|List)Config or container."""
    if isinstance(node, (DictConfig, Mapping)):
        keys = node.keys()
        for k in keys:
            sub = f"{path}.{k}" if path else str(k)
            if str(k) == "_target_":
                return sub
            try:
                child = node._get_node(k) if isinstance(node, DictConfig) else node[k]
            except Exception:  # noqa: BLE001 - a node we cannot reach has no _target_ to find
                continue
            if isinstance(child, (DictConfig, ListConfig, Mapping, list)):
                found = _find_target(child, sub)
                if found:
                    return found
    elif isinstance(node, (ListConfig, list)):
        for i in range(len(node)):
            child = node._get_node(i) if isinstance(node, ListConfig) else node[i]
            if isinstance(child, (DictConfig, ListConfig, Mapping, list)):
                found = _find_target(child, f"{path}[{i}]")
                if found:
                    return found
    return None


#: The only code-naming keys allowed in the ``hydra`` node: Hydra itself only instantiates
#: registered launcher and sweeper plugins from them (hydra.core.plugins.Plugins).
_HYDRA_PLUGIN_TARGETS = ("hydra.launcher._target_", "hydra.sweeper._target_")


def _hydra_code_key(hydra_node: Any) -> Optional[str]:
    """Full key of the first entry of the composed ``hydra`` node that would make Hydra run
    code named by a config: a ``_target_`` (``hydra.callbacks.*`` are instantiated
    unchecked, and nested targets under the launcher/sweeper recursively) other than the
    plugin targets, or a ``()`` factory key (``logging.config.dictConfig`` in
    ``hydra.job_logging``/``hydra_logging``)."""
    stack = [("hydra", hydra_node)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, (DictConfig, Mapping)):
            for k in list(node.keys()):
                sub = f"{path}.{k}"
                if str(k) in ("_target_", "()") and sub not in _HYDRA_PLUGIN_TARGETS:
                    return sub
                try:
                    child = node._get_node(k) if isinstance(node, DictConfig) else node[k]
                except Exception:  # noqa: BLE001 - a node we cannot reach names no code
                    continue
                stack.append((sub, child))
        elif isinstance(node, (ListConfig, list)):
            for i in range(len(node)):
                stack.append((f"{path}[{i}]", node._get_node(i) if isinstance(node, ListConfig)
                              else node[i]))
    return None


def _planner_schema(name: Any) -> type:
    if not isinstance(name, str) or name not in PLANNER_SCHEMAS:
        raise ConfigError("planner.name", f"unknown planner {name!r} (choose from "
                          f"{', '.join(sorted(PLANNER_SCHEMAS))})")
    return PLANNER_SCHEMAS[name]


def _typed(container: dict) -> dict:
    """Merge a plain container into the schemas: unknown keys, types and enums are checked,
    values normalized (ints in float fields become floats), defaults filled in."""
    for key in container:
        if key not in TOP_KEYS:
            raise ConfigError(str(key), f"unknown key (expected one of {', '.join(TOP_KEYS)})")
    planner = container.get("planner")
    if not isinstance(planner, Mapping):
        raise ConfigError("planner", "must be a planner config (choose one with planner=<name>: "
                          f"{', '.join(sorted(PLANNER_SCHEMAS))})")
    schema = OmegaConf.structured(Config)
    schema.planner = OmegaConf.structured(_planner_schema(planner.get("name")))
    try:
        typed = OmegaConf.merge(schema, container)
        return OmegaConf.to_container(typed, resolve=True, throw_on_missing=True,
                                      enum_to_str=True)
    except oc_errors.OmegaConfBaseException as exc:
        raise _from_omegaconf(exc) from None


def resolve(cfg: DictConfig | Mapping) -> dict:
    """The validated plain dict of a composed config (its ``hydra`` node is dropped).

    Interpolations are resolved (``${hydra:...}`` needs a set HydraConfig, as inside a
    Hydra job or :func:`precheck`). Raises :class:`ConfigError` for the first violation:
    a ``_target_`` key, unknown keys, wrong types or enum values, missing values, and the
    range and consistency rules of :func:`validate`.
    """
    if isinstance(cfg, DictConfig):
        keys = [k for k in cfg.keys() if k != "hydra"]
        for k in keys:
            target = _find_target({k: cfg._get_node(k)}, "")
            if target:
                raise ConfigError(target, "_target_ is not allowed (configs are never "
                                  "instantiated)")
        planner = cfg._get_node("planner") if "planner" in keys else None
        if isinstance(planner, DictConfig) and not planner._is_missing() \
                and not planner._is_none():
            schema = OmegaConf.get_type(planner)
            name = planner.get("name")
            if schema in PLANNER_SCHEMAS.values() and PLANNER_SCHEMAS.get(name) is not schema:
                chosen = schema.name  # the dataclass default: the selected group option
                raise ConfigError("planner.name", f"is {name!r} but the selected planner is "
                                  f"{chosen!r}; choose a planner with planner=<name>")
        try:
            container = {k: OmegaConf.to_container(cfg._get_node(k), resolve=True,
                                                   throw_on_missing=True, enum_to_str=True)
                         if isinstance(cfg._get_node(k), (DictConfig, ListConfig))
                         else cfg[k] for k in keys}
        except oc_errors.OmegaConfBaseException as exc:
            raise _from_omegaconf(exc) from None
    elif isinstance(cfg, Mapping):
        container = {k: copy.deepcopy(v) for k, v in cfg.items() if k != "hydra"}
        target = _find_target(container, "")
        if target:
            raise ConfigError(target, "_target_ is not allowed (configs are never instantiated)")
        # plain data (e.g. a cell.json's config) may hold enum names and interpolations
        try:
            container = OmegaConf.to_container(OmegaConf.create(container), resolve=True,
                                               throw_on_missing=True, enum_to_str=True)
        except oc_errors.OmegaConfBaseException as exc:
            raise _from_omegaconf(exc) from None
    else:
        raise TypeError(f"resolve() needs a DictConfig or a mapping, got {type(cfg).__name__}")
    resolved = _typed(container)
    validate(resolved)
    return {k: resolved[k] for k in TOP_KEYS}


# ---------------------------------------------------------------------------------------
# Range and consistency rules (on the typed plain dict)


def _finite(key: str, value) -> float:
    if not math.isfinite(value):
        raise ConfigError(key, f"must be finite (got {value!r})")
    return value


def _positive(key: str, value) -> None:
    _finite(key, value)
    if not value > 0:
        raise ConfigError(key, f"must be > 0 (got {value!r})")


def _non_negative(key: str, value) -> None:
    _finite(key, value)
    if not value >= 0:
        raise ConfigError(key, f"must be >= 0 (got {value!r})")


def _at_least(key: str, value: int, minimum: int) -> None:
    if value < minimum:
        raise ConfigError(key, f"must be >= {minimum} (got {value!r})")


def _length(key: str, values: list, n: int) -> None:
    if len(values) != n:
        raise ConfigError(key, f"must have {n} entries (got {len(values)})")


def validate(config: dict) -> None:
    """Range and consistency rules of a typed resolved config; raises :class:`ConfigError`.

    Scenario: T, V, omega_max, sigma2_min, duration > 0; sigma2, q, d_min >= 0; duration a
    multiple of T (K = duration / T steps, to 1e-9 relative); x0 finite (3,); P0 a positive
    diagonal (3,); window_s in (0, duration]; beacons: count >= 1, random_waypoint needs
    area > 0, speed > 0 and no positions; stationary needs count distinct finite [x, y]
    positions; loss: beacon index in [0, count), each beacon at most once, time in
    [0, duration]. Planner: LSLA l >= 1, m >= 2; RIG n_samples >= 1, r_near, step, budget >
    0, step >= V*T, prune_radius >= 0, replan_every >= 1, bounds null or xmin<xmax, ymin<ymax.
    Estimator: alpha > 0, beta finite, kappa > -3 (n + lambda = alpha^2 (3 + kappa) > 0).
    Runner: workers null or >= 1, batch_size >= 1, log_every_s > 0, address null or non-empty.
    Top level: runs >= 2 (a sample covariance across runs needs two), seed >= 0, out non-empty.
    """
    s = config["scenario"]
    for name in ("T", "V", "omega_max", "sigma2_min", "duration"):
        _positive(f"scenario.{name}", s[name])
    for name in ("sigma2", "d_min"):
        _non_negative(f"scenario.{name}", s[name])
    _length("scenario.q", s["q"], 3)
    for i, v in enumerate(s["q"]):
        _non_negative(f"scenario.q[{i}]", v)
    steps = s["duration"] / s["T"]
    if steps < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise ConfigError("scenario.duration", f"must be a positive multiple of scenario.T = "
                          f"{s['T']!r} (got {s['duration']!r})")
    if steps > MAX_STEPS:
        raise ConfigError("scenario.duration", f"duration / T = {steps:.3g} steps per run; at most "
                          f"{MAX_STEPS:.0e} (every step of every run is logged)")
    _length("scenario.x0", s["x0"], 3)
    for i, v in enumerate(s["x0"]):
        _finite(f"scenario.x0[{i}]", v)
    _length("scenario.P0", s["P0"], 3)
    for i, v in enumerate(s["P0"]):
        _finite(f"scenario.P0[{i}]", v)
        if not v > 0:
            raise ConfigError(f"scenario.P0[{i}]", "P0 must be positive definite: every diagonal "
                              f"entry must be > 0 (got {v!r})")
    _positive("scenario.window_s", s["window_s"])
    if s["window_s"] > s["duration"]:
        raise ConfigError("scenario.window_s", f"must be <= scenario.duration = "
                          f"{s['duration']!r} (got {s['window_s']!r})")

    b = s["beacons"]
    _at_least("scenario.beacons.count", b["count"], 1)
    if b["kind"] == "random_waypoint":
        _positive("scenario.beacons.area", b["area"])
        _positive("scenario.beacons.speed", b["speed"])
        if b["area"] < b["speed"] * s["T"]:
            raise ConfigError("scenario.beacons.area", "must be >= beacons.speed * T = "
                              f"{b['speed'] * s['T']!r} km: a beacon would cross its square more "
                              f"than once per step (got {b['area']!r})")
        if b["positions"] is not None:
            raise ConfigError("scenario.beacons.positions", "must be null for random_waypoint "
                              "beacons (their start is drawn per run)")
    else:
        pos = b["positions"]
        if pos is None:
            raise ConfigError("scenario.beacons.positions", "stationary beacons need positions "
                              "[[x, y], ...]")
        if len(pos) != b["count"]:
            raise ConfigError("scenario.beacons.count", f"must equal the number of positions "
                              f"({len(pos)}) (got {b['count']})")
        seen = {}
        for i, p in enumerate(pos):
            key = f"scenario.beacons.positions[{i}]"
            if not isinstance(p, (list, tuple)) or len(p) != 2:
                raise ConfigError(key, f"must be [x, y] (got {p!r})")
            try:
                if any(isinstance(v, bool) for v in p):
                    raise TypeError
                p = pos[i] = [float(v) for v in p]
            except (TypeError, ValueError):
                raise ConfigError(key, f"must be two numbers [x, y] (got {p!r})") from None
            if not all(math.isfinite(v) for v in p):
                raise ConfigError(key, f"must be finite (got {p!r})")
            if tuple(p) in seen:
                raise ConfigError(key, f"duplicates beacon {seen[tuple(p)]} at {p!r}")
            seen[tuple(p)] = i

    lost = {}
    for i, event in enumerate(s["loss"]):
        key = f"scenario.loss[{i}]"
        beacon, time = event["beacon"], event["time"]
        if not 0 <= beacon < b["count"]:
            raise ConfigError(f"{key}.beacon", f"beacon index out of range: {beacon} but there "
                              f"are {b['count']} beacons (0..{b['count'] - 1})")
        if beacon in lost:
            raise ConfigError(f"{key}.beacon", f"beacon {beacon} is already lost by "
                              f"scenario.loss[{lost[beacon]}]")
        lost[beacon] = i
        _finite(f"{key}.time", time)
        if not 0 <= time <= s["duration"]:
            raise ConfigError(f"{key}.time", f"must be in [0, scenario.duration = "
                              f"{s['duration']!r}] (got {time!r})")

    p = config["planner"]
    if p["name"] == "lsla":
        _at_least("planner.l", p["l"], 1)
        _at_least("planner.m", p["m"], 2)
    elif p["name"] == "rig":
        _at_least("planner.n_samples", p["n_samples"], 1)
        for name in ("r_near", "step", "budget"):
            _positive(f"planner.{name}", p[name])
        if p["step"] < s["V"] * s["T"]:
            raise ConfigError("planner.step", f"must be >= one step of flight V*T = "
                              f"{s['V'] * s['T']!r} km (got {p['step']!r})")
        _non_negative("planner.prune_radius", p["prune_radius"])
        _at_least("planner.replan_every", p["replan_every"], 1)
        if p["bounds"] is not None:
            bb = p["bounds"]
            _length("planner.bounds", bb, 4)
            for i, v in enumerate(bb):
                _finite(f"planner.bounds[{i}]", v)
            if not (bb[0] < bb[1] and bb[2] < bb[3]):
                raise ConfigError("planner.bounds", f"must be [xmin, xmax, ymin, ymax] with "
                                  f"xmin < xmax and ymin < ymax (got {bb!r})")

    e = config["estimator"]
    _positive("estimator.alpha", e["alpha"])
    _finite("estimator.beta", e["beta"])
    _finite("estimator.kappa", e["kappa"])
    if not e["kappa"] > -3:
        raise ConfigError("estimator.kappa", f"must be > -3 so that n + lambda = alpha^2 (3 + "
                          f"kappa) > 0 (got {e['kappa']!r})")

    r = config["runner"]
    if r["workers"] is not None:
        _at_least("runner.workers", r["workers"], 1)
    _at_least("runner.batch_size", r["batch_size"], 1)
    _positive("runner.log_every_s", r["log_every_s"])
    if r["address"] is not None and not r["address"].strip():
        raise ConfigError("runner.address", "must be null or a scheduler address")

    _at_least("runs", config["runs"], 2)
    _at_least("seed", config["seed"], 0)
    if not config["out"].strip():
        raise ConfigError("out", "must be a non-empty path")


# ---------------------------------------------------------------------------------------
# precheck: what aoa-run will compose, cell by cell


class _ArgvError(Exception):
    pass


def _args_parser() -> argparse.ArgumentParser:
    from hydra._internal.utils import get_args_parser

    parser = get_args_parser()

    def error(message):  # argparse would print usage and exit; we want one line
        raise _ArgvError(message)

    parser.error = error
    return parser


def _override_key(line: str) -> str:
    key = line.split("=", 1)[0].strip().lstrip("+~").strip()
    # a line without a key (empty, "+~", " ") is named by itself: never an empty key
    return key.split("@", 1)[0] or line.strip() or "overrides"


def _translate_hydra(exc: BaseException, overrides: list[str]) -> ConfigError:
    """A Hydra composition failure as a ConfigError naming the offending key."""
    from hydra.errors import MissingConfigException, OverrideParseException

    if isinstance(exc, ConfigError):
        return exc
    if isinstance(exc, MissingConfigException):
        missing = exc.missing_cfg_file or ""
        group, _, option = missing.rpartition("/")
        if group:
            options = ", ".join(o for o in (exc.options or []))
            rule = f"unknown option {option!r}"
            if options:
                rule += f" (choose from {options})"
            where = re.match(r"In '([^']+)': Could not (?:find|load)", str(exc))
            if where and where.group(1) != "config":  # named by a config file, not by you
                rule += f" (named in {where.group(1)}.yaml's defaults)"
            return ConfigError(group.replace("/", "."), rule)
        return ConfigError("config", f"cannot find config {missing!r}")
    if isinstance(exc, OverrideParseException):
        line = getattr(exc, "override", None) or ""
        return ConfigError(_override_key(line) if line else "overrides",
                           f"cannot parse override {line!r}: {exc.message}")
    cause = exc
    while cause is not None:
        if isinstance(cause, oc_errors.OmegaConfBaseException):
            err = _from_omegaconf(cause)
            if err.key == "config":  # no key on the OmegaConf error: name the override
                err = ConfigError(_key_in_message(str(exc), overrides), err.rule)
            if err.key.endswith("_target_"):
                key = err.key
                if "." not in key:  # e.g. inside a list entry: OmegaConf has no full key
                    key = next((_override_key(o) for o in overrides if "_target_" in o), key)
                err = ConfigError(key, "_target_ is not allowed (configs are never "
                                  "instantiated)")
            return err
        # Hydra re-raises a config file's composition error inside its except block
        # (ConfigCompositionException without `from`): the OmegaConf error is the context.
        cause = cause.__cause__ or cause.__context__
    msg = str(exc).strip()
    first = msg.splitlines()[0] if msg else type(exc).__name__
    m = re.search(r"Could not find '([^']+)'", msg)
    if m:  # a defaults-list entry naming a missing option (not from a command-line override)
        group, _, option = m.group(1).rpartition("/")
        return ConfigError(group.replace("/", ".") or "config", f"unknown option {option!r}")
    return ConfigError(_key_in_message(msg, overrides), first)


def _key_in_message(msg: str, overrides: list[str]) -> str:
    for line in overrides:
        if line and line in msg:
            return _override_key(line)
    for line in overrides:
        key = _override_key(line)
        if key and f"'{key}'" in msg:
            return key
    return "overrides"


class _Composer:
    """Hydra's config loader over ``conf/`` (GlobalHydra state is restored on exit)."""

    def __init__(self, config_dir: Optional[str] = None, extra_dir: Optional[str] = None):
        self.config_dir = config_dir or conf_dir()
        self.extra_dir = extra_dir

    def __enter__(self):
        from hydra._internal.hydra import Hydra
        from hydra._internal.utils import create_config_search_path
        from hydra.core.global_hydra import GlobalHydra
        from hydra.core.hydra_config import HydraConfig
        from hydra.initialize import get_gh_backup
        from hydra.core.config_search_path import SearchPathQuery

        register_configs()
        self._gh_backup = get_gh_backup()
        self._hc_backup = HydraConfig.instance().cfg
        GlobalHydra.instance().clear()
        csp = create_config_search_path(search_path_dir=self.config_dir)
        if self.extra_dir:
            csp.prepend(provider="command-line", path=f"file://{self.extra_dir}",
                        anchor=SearchPathQuery(provider="schema"))
        self.hydra = Hydra.create_main_hydra2(task_name="app", config_search_path=csp)
        return self

    def __exit__(self, *exc):
        from hydra.core.hydra_config import HydraConfig
        from hydra.initialize import restore_gh_from_backup

        restore_gh_from_backup(self._gh_backup)
        HydraConfig.instance().cfg = self._hc_backup
        return False

    def compose(self, config_name: str, overrides: list[str], run_mode, **kw) -> DictConfig:
        return self.hydra.compose_config(config_name=config_name, overrides=list(overrides),
                                         run_mode=run_mode, with_log_configuration=False, **kw)


def precheck(argv: list[str]) -> list[dict]:
    """Validate an ``aoa-run`` command line before anything runs or is written.

    ``argv`` is what follows the program name: Hydra flags (``-m/--multirun``,
    ``-cn/--config-name``, ``-cd/--config-dir``, ...) and overrides. The config is composed
    as Hydra will (``hydra.mode`` from the config counts like ``-m``); in multirun mode the
    sweep is expanded exactly like Hydra's basic sweeper does it — the selected
    experiment's ``hydra.sweeper.params`` first, then the command line (which replaces a
    parameter of the same key), cartesian product in that key order, values by
    ``sweep_string_iterator`` (so ranges and ``choice(...)`` work) — and each cell is
    composed with its overrides and :func:`resolve`-d.

    Returns the resolved config of every cell, in Hydra's job order (one for a single
    run). Raises :class:`ConfigError` for the first bad cell, naming the key; its
    ``overrides`` attribute lists that cell's overrides.
    """
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from hydra.types import RunMode

    try:
        args = _args_parser().parse_args(list(argv))
    except _ArgvError as exc:
        raise ConfigError("argv", str(exc)) from None
    overrides = list(args.overrides)
    config_name = args.config_name or "config"
    config_dir = None
    if args.config_path is not None:
        cp = args.config_path
        config_dir = cp if os.path.isabs(cp) else str(Path(__file__).resolve().parent / cp)
    extra = os.path.abspath(args.config_dir) if args.config_dir else None
    if extra and not os.path.isdir(extra):
        raise ConfigError("argv", f"--config-dir {args.config_dir!r} is not a directory")

    parser = OverridesParser.create()
    for line in overrides:  # parse one by one to name the bad one
        try:
            parser.parse_override(line)
        except HydraException as exc:
            raise ConfigError(_override_key(line), f"cannot parse override {line!r}: "
                              f"{str(exc).splitlines()[0]}") from None
    parsed = parser.parse_overrides(overrides)

    with _Composer(config_dir, extra) as composer:
        try:
            base = composer.compose(config_name, overrides, RunMode.MULTIRUN,
                                    validate_sweep_overrides=False)
            mode = base.hydra.mode
        except Exception:  # noqa: BLE001 - like Hydra's get_mode; the real error comes below
            base, mode = None, None
        multirun = args.multirun or mode == RunMode.MULTIRUN
        if not multirun:
            for o in parsed:
                if o.is_sweep_override():
                    raise ConfigError(o.get_key_element(), f"{o.input_line!r} is a sweep: add "
                                      "-m (--multirun), or write a list as key=[a,b]")
            cells = [overrides]
        else:
            try:
                ConfigLoaderImpl.validate_sweep_overrides_legal(parsed, RunMode.MULTIRUN, True)
                if base is None:
                    base = composer.compose(config_name, overrides, RunMode.MULTIRUN)
            except Exception as exc:  # noqa: BLE001 - every Hydra failure becomes one line
                raise _translate_hydra(exc, overrides) from None
            # as Hydra.multirun + BasicSweeper.sweep: the sweeper's params, then the task
            # overrides (a same-key override replaces the param); hydra.* overrides are
            # prepended to every cell (ConfigLoaderImpl.load_sweep_config)
            params = base.hydra.sweeper.get("params") or {}
            lines = [f"{k}={v}" for k, v in params.items()] + list(base.hydra.overrides.task)
            try:
                # with the config loader, so that glob(...) over a group expands too
                swept = OverridesParser.create(config_loader=composer.hydra.config_loader) \
                    .parse_overrides(lines)
                batches = BasicSweeper.split_arguments(swept, None)[0]
            except HydraException as exc:
                raise ConfigError("hydra.sweeper.params", str(exc).splitlines()[0]) from None
            hydra_overrides = list(base.hydra.overrides.hydra)
            cells = [hydra_overrides + list(batch) for batch in batches]

        # Compose once per distinct set of group overrides, then apply each cell's value
        # overrides with Hydra's own function, as its config loader does after composing the
        # defaults list: the same config as one full compose per cell, ~20x faster.
        repo = composer.hydra.config_loader.repository
        bases: dict = {}
        results = []
        for cell in cells:
            try:
                parsed_cell = parser.parse_overrides(cell)
                groups, values = [], []
                for o in parsed_cell:
                    is_dict = isinstance(o.value(), dict)
                    (values if is_dict or not repo.group_exists(o.key_or_group)
                     else groups).append(o)
                key = tuple(o.input_line for o in groups)
                if key not in bases:
                    bases[key] = composer.compose(config_name, list(key), RunMode.RUN)
                cfg = copy.deepcopy(bases[key])
                ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
            except Exception as exc:  # noqa: BLE001
                err = _translate_hydra(exc, cell)
                raise ConfigError(err.key, err.rule, cell) from None
            code_key = _hydra_code_key(cfg._get_node("hydra")) if "hydra" in cfg else None
            if code_key:
                what = "a () factory" if code_key.endswith("()") else "_target_"
                raise ConfigError(code_key, f"{what} is not allowed (configs are never "
                                  "instantiated; Hydra would import and call it)", cell)
            HydraConfig.instance().set_config(cfg)
            try:
                results.append(resolve(cfg))
            except ConfigError as err:
                raise ConfigError(err.key, err.rule, cell) from None
        return results


# ---------------------------------------------------------------------------------------
# Builders


def build_model(config: dict):
    """:class:`aoa_ipp.model.ModelParams` of a resolved config's scenario."""
    from aoa_ipp.model import ModelParams

    s = config["scenario"]
    return ModelParams(V=s["V"], T=s["T"], omega_max=s["omega_max"], q=tuple(s["q"]),
                       sigma2=s["sigma2"], sigma2_min=s["sigma2_min"], d_min=s["d_min"])


def build_scenario(config: dict):
    """:class:`aoa_ipp.simulate.Scenario` of a resolved config (P0 = diag(scenario.P0))."""
    import numpy as np

    from aoa_ipp.beacons import RandomWaypointBeacons, StationaryBeacons
    from aoa_ipp.simulate import Scenario

    s = config["scenario"]
    b = s["beacons"]
    if b["kind"] == "stationary":
        beacons = StationaryBeacons(positions=tuple(tuple(p) for p in b["positions"]))
    else:
        beacons = RandomWaypointBeacons(count=b["count"], area=b["area"], speed=b["speed"])
    return Scenario(model=build_model(config), duration=s["duration"],
                    x0=np.asarray(s["x0"], dtype=float), P0=np.diag(np.asarray(s["P0"], float)),
                    beacons=beacons,
                    loss=tuple((e["beacon"], e["time"]) for e in s["loss"]), name=s["name"])


def build_planner(config: dict, scenario=None):
    """The planner of a resolved config via :func:`aoa_ipp.planners.make_planner`.

    RIG with ``bounds: null`` samples in ``scenario.box`` (``scenario`` is built from the
    config when not given).
    """
    from aoa_ipp.planners import make_planner

    params = dict(config["planner"])
    name = params.pop("name")
    if name == "rig" and params.get("bounds") is None:
        scenario = scenario if scenario is not None else build_scenario(config)
        params["bounds"] = tuple(scenario.box)
    elif name == "rig":
        params["bounds"] = tuple(params["bounds"])
    return make_planner(name, **params)


def build_ukf(config: dict):
    """:class:`aoa_ipp.ukf.UKFParams` of a resolved config's estimator."""
    from aoa_ipp.ukf import UKFParams

    e = config["estimator"]
    return UKFParams(alpha=e["alpha"], beta=e["beta"], kappa=e["kappa"], redraw=e["redraw"])


def _canonical(value):
    """Numbers that are integral compare equal as ints (200 == 200.0), others by repr."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"config_hash: non-finite number {value!r}")
        if float(value).is_integer() and abs(value) < 2**63:
            return int(value)
        return float(value)
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    raise TypeError(f"config_hash: unsupported value {value!r}")


def config_hash(config: dict) -> str:
    """sha256 (hex) of the canonical JSON of the parts that determine the results:
    ``scenario``, ``planner``, ``estimator``, ``seed`` — not runs, runner, out, experiment.

    Canonical: sorted keys, no whitespace, integral numbers written as integers (so a
    config read back from JSON hashes the same as the resolved one).
    """
    if isinstance(config, DictConfig):
        config = resolve(config)
    part = {k: _canonical(config[k]) for k in HASHED_KEYS}
    text = json.dumps(part, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


register_configs()

__all__ = [
    "BeaconKind", "Objective", "Branch", "RunnerKind", "Progress",
    "BeaconsConfig", "LossEvent", "ScenarioConfig", "LSLAConfig", "RIGConfig",
    "StraightConfig", "LoiterConfig", "EstimatorConfig", "RunnerConfig", "Config",
    "PLANNER_SCHEMAS", "HASHED_KEYS", "register_configs", "conf_dir", "ConfigError",
    "resolve", "validate", "precheck", "build_model", "build_scenario", "build_planner",
    "build_ukf", "config_hash",
]
