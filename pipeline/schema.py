"""The config schema: Hydra structured configs derived from the science's parameter classes,
and the resolution of a composed config into the validated plain dict stored with every run.

Nothing here restates a parameter of the science. The schemas Hydra composes over
(registered in its ConfigStore by :func:`register_configs`) are generated from the
:class:`aoa_ipp.schema.Params` classes: ``scenario`` from
:class:`aoa_ipp.simulate.ScenarioParams`, ``scenario.beacons`` from every registered beacon
model, each option of the groups ``planner`` and ``estimator`` from its registered spec (so a
plugin planner is ``planner=NAME`` with no YAML). Only the pipeline's own settings
(:class:`RunnerParams`, :class:`JobParams`) are declared here.

:func:`resolve` checks a composed config in two passes: OmegaConf against the derived
schemas (unknown keys, types, missing values), then the science's own classes (ranges and
consistency, each rule written once, next to its parameter). Any violation raises
:class:`ConfigError`, whose ``str()`` is the one line ``"<key>: <rule>"`` with the full
config key. Configs are never instantiated from ``_target_``: a config naming code is refused.
"""
from __future__ import annotations

import copy
import dataclasses
import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Mapping, Optional

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf import errors as oc_errors

from aoa_ipp.registry import RegistryError, beacon_models, estimators, planners
from aoa_ipp.schema import (ParamError, Params, field_info, param, plain, rules,
                            unwrap_optional)
from aoa_ipp.simulate import ScenarioParams

SCHEMA_NAME = "aoa_schema"
TOP_KEYS = ("scenario", "planner", "estimator", "runner", "runs", "seed", "out", "experiment")
#: the groups whose option is chosen by a ``name`` key, and their registries
CHOSEN_BY_NAME = {"planner": planners, "estimator": estimators}
#: the option of a group when a plain config (e.g. written before the group had options)
#: names none; config.yaml's defaults list says the same for composed configs
DEFAULT_OPTION = {"estimator": "ukf"}


# ---------------------------------------------------------------------------------------
# The pipeline's own settings


#: Largest batch of ``runner.batch_size: null``. A batch's simulation costs a fixed ~2 ms
#: of Python per step plus its runs' share, so batches of tens of runs amortize it; larger
#: ones gain little and hold a worker's whole batch back from cell.json and the progress.
MAX_AUTO_BATCH = 50


@dataclass(frozen=True)
class RunnerParams(Params):
    """How a cell's runs are executed; none of it changes the results."""

    kind: str = param("local", rules.one_of("local", "dask"),
                      doc="local processes, or a Dask cluster at runner.address")
    workers: int | None = param(None, rules.optional(rules.at_least(1)),
                                doc="worker processes; null = the number of cores")
    address: str | None = param(None, doc="Dask scheduler address (required with kind=dask); "
                                "the runner never starts a cluster")
    batch_size: int | None = param(None, rules.optional(rules.at_least(1)), unit="runs",
                                   doc="consecutive runs simulated in one vectorized call; "
                                   "null = the cell's runs split evenly over the workers, "
                                   f"at most {MAX_AUTO_BATCH}")
    progress: str = param("auto", rules.one_of("auto", "bar", "log", "none"),
                          doc="progress bar on a terminal (auto), bar, log lines, or none")
    log_every_s: float = param(10.0, rules.positive(), unit="s",
                               doc="interval of the progress log lines")

    def check(self):
        if self.address is not None and not self.address.strip():
            raise ParamError("address", "must be null or a scheduler address")
        if self.kind == "dask" and not self.address:
            raise ParamError("address", "required for runner=dask (the scheduler's address, "
                             "e.g. runner.address=tcp://HOST:8786)")


#: Fewest runs of a cell: the actual objective is the determinant of the 3x3 sample covariance
#: of the errors across runs, which is singular for fewer than 4 runs. The schema's rule on
#: ``runs`` and the metrics (analysis.metrics) use this one constant.
MIN_RUNS = 4


@dataclass(frozen=True)
class JobParams(Params):
    """The top-level keys: how many runs, which seed, where the results go."""

    runs: int = param(100, rules.at_least(MIN_RUNS), doc="Monte Carlo runs per cell (the "
                      f"3x3 sample covariance of the errors across runs needs {MIN_RUNS})")
    seed: int = param(0, rules.at_least(0), doc="root seed; run i owns the i-th child stream")
    out: str = param("results/single", doc="a single run's cell directory, or a sweep's root")
    experiment: str | None = param(None, doc="the experiment file that set this config")

    def check(self):
        if not self.out.strip():
            raise ParamError("out", "must be a non-empty path")


#: the parts of a resolved config that determine the results (see pipeline.build.config_hash)
HASHED_KEYS = ("scenario", "planner", "estimator", "seed")


# ---------------------------------------------------------------------------------------
# Structured configs derived from the parameter classes

_SCALARS = (int, float, bool, str)
_DERIVED: dict = {}
#: derived planner/estimator schema class -> (group, registered name)
_OPTION_OF: dict = {}


def _omegaconf_type(tp):
    """The OmegaConf annotation of a parameter type (tuples are lists; nested number lists
    are ``List[Any]`` because OmegaConf 2.3 rejects ints in nested float lists)."""
    tp, optional = unwrap_optional(tp)
    if tp in _SCALARS or tp is Any:
        out = tp
    elif isinstance(tp, type) and issubclass(tp, Params):
        out = structured(tp)
    elif typing.get_origin(tp) is tuple:
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        elem = args[0] if args and all(a == args[0] for a in args) else Any
        if isinstance(elem, type) and issubclass(elem, Params):
            out = List[structured(elem)]
        else:
            out = List[elem if elem in _SCALARS else Any]
    else:
        raise TypeError(f"pipeline.schema: no config type for {tp!r}")
    return Optional[out] if optional else out


def _config_default(value):
    if isinstance(value, Params):
        return dataclasses.field(default_factory=lambda: structured(type(value))(**value.to_dict()))
    if isinstance(value, tuple):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(list(plain(value))))
    return dataclasses.field(default=value)


def _derived_fields(cls, overrides: Mapping | None = None) -> list:
    hints = cls.type_hints()
    out = []
    for f in dataclasses.fields(cls):
        if overrides and f.name in overrides:
            out.append((f.name,) + tuple(overrides[f.name]))
            continue
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            default = dataclasses.field(default=MISSING)
        else:
            default = _config_default(f.default)
        out.append((f.name, _omegaconf_type(hints[f.name]), default))
    return out


def structured(cls, *, name: str | None = None, key: str = "name"):
    """The OmegaConf dataclass of a :class:`Params` class (cached); with ``name``, a first
    field ``key: str = name`` (the option's name, as ``planner.name``)."""
    cache_key = (cls, name, key)
    if cache_key not in _DERIVED:
        fields = _derived_fields(cls)
        if name is not None:
            fields.insert(0, (key, str, dataclasses.field(default=name)))
        _DERIVED[cache_key] = dataclasses.make_dataclass(f"{cls.__name__}Config", fields)
    return _DERIVED[cache_key]


def beacons_union():
    """The schema of ``scenario.beacons``: ``kind`` and the fields of every registered beacon
    model (the first model to declare a field gives its default). A config sets the fields
    of its kind; :func:`resolve` keeps only those."""
    key = ("beacons", tuple(beacon_models.names()))
    if key not in _DERIVED:
        fields, seen = [("kind", str, dataclasses.field(default="random_waypoint"))], {"kind"}
        for _, spec in beacon_models.items():
            hints = spec.params.type_hints()
            for f in dataclasses.fields(spec.params):
                if f.name in seen:
                    continue
                seen.add(f.name)
                default = (dataclasses.field(default=None) if f.default is dataclasses.MISSING
                           else _config_default(f.default))
                tp = _omegaconf_type(hints[f.name])
                fields.append((f.name, Optional[tp], default))
        # the default kind's fields first, so the union's defaults are that kind's
        _DERIVED[key] = dataclasses.make_dataclass("BeaconsConfig", _ordered(fields))
    return _DERIVED[key]


def _ordered(fields: list) -> list:
    default_kind = beacon_models.get("random_waypoint").params
    names = [f.name for f in dataclasses.fields(default_kind)]
    return sorted(fields, key=lambda f: (f[0] != "kind", f[0] not in names))


def scenario_schema():
    if "scenario" not in _DERIVED:
        _DERIVED["scenario"] = dataclasses.make_dataclass("ScenarioConfig", _derived_fields(
            ScenarioParams, {"beacons": (beacons_union(), dataclasses.field(
                default_factory=beacons_union()))}))
    return _DERIVED["scenario"]


def root_schema():
    if "root" not in _DERIVED:
        fields = [("scenario", scenario_schema(), dataclasses.field(default_factory=scenario_schema())),
                  ("planner", Any, dataclasses.field(default=MISSING)),
                  ("estimator", Any, dataclasses.field(default=MISSING)),
                  ("runner", structured(RunnerParams),
                   dataclasses.field(default_factory=structured(RunnerParams)))]
        fields += _derived_fields(JobParams)
        _DERIVED["root"] = dataclasses.make_dataclass("Config", fields)
    return _DERIVED["root"]


def option_schema(group: str, name: str):
    """The derived schema of option ``name`` of ``planner`` or ``estimator``."""
    registry = CHOSEN_BY_NAME[group]
    spec = registry.get(name)
    schema = structured(spec.params, name=name)
    _OPTION_OF[schema] = (group, name)
    return schema


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent; storing again replaces):
    ``aoa_schema`` (the primary schema, first in ``config.yaml``'s defaults), one option
    per registered planner and estimator in the groups ``planner`` and ``estimator``, and
    the study sweeper's ``hydra/sweeper=optuna_study`` (:mod:`pipeline.tune`)."""
    from hydra.core.config_store import ConfigStore

    from pipeline.tune import SWEEPER_OPTION, sweeper_schema

    cs = ConfigStore.instance()
    cs.store(name=SCHEMA_NAME, node=root_schema())
    cs.store(group="hydra/sweeper", name=SWEEPER_OPTION, node=sweeper_schema())
    for group, registry in CHOSEN_BY_NAME.items():
        for name in registry.names():
            try:
                cs.store(group=group, name=name, node=option_schema(group, name))
            except RegistryError:  # a broken plugin: named when it is chosen
                continue


def conf_dir() -> str:
    """Absolute path of the repository's ``conf/`` directory."""
    return str(Path(__file__).resolve().parent.parent / "conf")


# ---------------------------------------------------------------------------------------
# Errors


class ConfigError(ValueError):
    """An invalid configuration: ``key`` is the full dotted key, ``rule`` what is wrong.

    ``str(err)`` is the one line ``"<key>: <rule>"``. ``overrides`` (when raised by
    :func:`pipeline.precheck.precheck`) lists the overrides of the sweep cell that failed.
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

    @classmethod
    def from_param(cls, err: ParamError, prefix: str) -> "ConfigError":
        e = err.within(prefix)
        return cls(e.key, e.rule)

    def with_suggestions(self, planner: Optional[str] = None, estimator: Optional[str] = None,
                         beacons: Optional[str] = None) -> "ConfigError":
        """This error, an unknown key's rule naming the nearest keys of a config with these
        options (``"unknown key; did you mean planner.l?"``, :mod:`pipeline.reference`)."""
        if self.rule != "unknown key" or self.key.startswith("hydra."):
            return self
        from pipeline.reference import unknown_key_rule, valid_keys

        keys = valid_keys(planner=planner, estimator=estimator, beacons=beacons)
        return ConfigError(self.key, unknown_key_rule(self.key, keys), self.overrides)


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
        if m.group(2) in {c.__name__ for c in _DERIVED.values() if isinstance(c, type)}:
            return f"must be a mapping of its parameters (got {getattr(exc, 'value', None)!r})"
        return f"must be a {m.group(2)} (got a {m.group(1)})"
    return msg or type(exc).__name__


def _omegaconf_key(exc: oc_errors.OmegaConfBaseException, prefix: str = "") -> str:
    key = getattr(exc, "full_key", None) or getattr(exc, "key", None) or ""
    key = str(key)
    if prefix and not key.startswith(prefix):
        key = f"{prefix}.{key}" if key else prefix
    return key or prefix or "config"


def from_omegaconf(exc: oc_errors.OmegaConfBaseException, prefix: str = "") -> ConfigError:
    """An OmegaConf error as a :class:`ConfigError` naming the key."""
    return ConfigError(_omegaconf_key(exc, prefix), _omegaconf_rule(exc))


# ---------------------------------------------------------------------------------------
# resolve


def find_target(node: Any, path: str) -> Optional[str]:
    """Full key of the first ``_target_`` key in a (Dict|List)Config or container."""
    if isinstance(node, (DictConfig, Mapping)):
        for k in node.keys():
            sub = f"{path}.{k}" if path else str(k)
            if str(k) == "_target_":
                return sub
            try:
                child = node._get_node(k) if isinstance(node, DictConfig) else node[k]
            except Exception:  # noqa: BLE001 - a node we cannot reach has no _target_ to find
                continue
            if isinstance(child, (DictConfig, ListConfig, Mapping, list)):
                found = find_target(child, sub)
                if found:
                    return found
    elif isinstance(node, (ListConfig, list)):
        for i in range(len(node)):
            child = node._get_node(i) if isinstance(node, ListConfig) else node[i]
            if isinstance(child, (DictConfig, ListConfig, Mapping, list)):
                found = find_target(child, f"{path}[{i}]")
                if found:
                    return found
    return None


def _no_target(node, path="") -> None:
    target = find_target(node, path)
    if target:
        raise ConfigError(target, "_target_ is not allowed (configs are never instantiated)")


def _spec_of(group: str, name: Any):
    try:
        return CHOSEN_BY_NAME[group].get(name)
    except (RegistryError, TypeError) as exc:
        raise ConfigError(f"{group}.name", str(exc)) from None


#: (root schema, ((group, option schema), ...)) -> the OmegaConf node of the root schema
#: with those options: built once (OmegaConf.merge copies it, it is never changed)
_TYPED_SCHEMAS: dict = {}


def _typed_schema(root, chosen: tuple):
    """The OmegaConf node of the ``root`` schema whose groups hold the ``chosen`` option
    schemas, as :func:`_typed` merges a config into it (cached per schema classes)."""
    key = (root, chosen)
    schema = _TYPED_SCHEMAS.get(key)
    if schema is None:
        schema = OmegaConf.structured(root)
        for group, option in chosen:
            schema[group] = OmegaConf.structured(option)
        _TYPED_SCHEMAS[key] = schema
    return schema


def _typed(container: dict) -> dict:
    """Merge a plain container into the schemas: unknown keys, types and missing values are
    checked, values normalized (ints in float fields become floats), defaults filled in."""
    for key in container:
        if key not in TOP_KEYS:
            raise ConfigError(str(key), f"unknown key (expected one of {', '.join(TOP_KEYS)})")
    chosen = []
    for group in CHOSEN_BY_NAME:
        node = container.get(group)
        if isinstance(node, Mapping) and "name" not in node and group in DEFAULT_OPTION:
            node = container[group] = {"name": DEFAULT_OPTION[group], **node}
        if not isinstance(node, Mapping):
            names = ", ".join(CHOSEN_BY_NAME[group].names())
            raise ConfigError(group, f"must be a {group} config (choose one with {group}=<name>: "
                              f"{names})")
        _spec_of(group, node.get("name"))
        chosen.append((group, option_schema(group, node["name"])))
    try:
        typed = OmegaConf.merge(_typed_schema(root_schema(), tuple(chosen)), container)
        return OmegaConf.to_container(typed, resolve=True, throw_on_missing=True,
                                      enum_to_str=True)
    except oc_errors.OmegaConfBaseException as exc:
        beacons = (container.get("scenario") or {}).get("beacons") or {}
        raise from_omegaconf(exc).with_suggestions(
            container["planner"]["name"], container["estimator"]["name"],
            beacons.get("kind") if isinstance(beacons, Mapping) else None) from None


def _beacons_of_kind(beacons: dict) -> dict:
    """``scenario.beacons`` with only its kind's fields: a field of another kind is dropped
    when it holds the union's default (it was never set), refused otherwise."""
    kind = beacons.get("kind")
    if kind not in beacon_models:
        raise ConfigError("scenario.beacons.kind", f"must be one of "
                          f"{', '.join(beacon_models.names())} (got {kind!r})")
    own = beacon_models.get(kind).params.__dataclass_fields__
    defaults = OmegaConf.to_container(OmegaConf.structured(beacons_union()))
    out = {"kind": kind}
    for key, value in beacons.items():
        if key == "kind":
            continue
        if key in own:
            out[key] = value
        elif value != defaults.get(key):
            raise ConfigError(f"scenario.beacons.{key}", f"is not a parameter of {kind} "
                              f"beacons; leave it unset (got {value!r})")
    return out


#: The planners that command their turn rates within ``ModelParams.turn_limit`` and so
#: honour ``scenario.turn_reading`` (docs/MODEL.md §Choices the paper leaves open); a config
#: with another planner and a reading other than ``eq1`` is refused.
TURN_READING_PLANNERS = ("lsla", "rig", "straight", "loiter", "tree", "cem")


def validated(container: dict) -> dict:
    """The science's own checks on a typed container; returns the resolved dict."""
    scenario = dict(container["scenario"])
    scenario["beacons"] = _beacons_of_kind(scenario["beacons"])
    try:
        sc = ScenarioParams.from_dict(scenario)
    except ParamError as err:
        raise ConfigError.from_param(err, "scenario") from None
    out = {"scenario": sc.to_dict()}
    for group in CHOSEN_BY_NAME:
        values = dict(container[group])
        name = values.pop("name")
        spec = _spec_of(group, name)
        try:
            params = spec.params.from_dict(values)
            params.check_model(sc)
        except ParamError as err:
            raise ConfigError.from_param(err, group) from None
        out[group] = {"name": name, **params.to_dict()}
    if sc.first_bearing and out["estimator"]["name"] != "ukf":
        raise ConfigError("scenario.first_bearing", "is implemented for estimator=ukf only "
                          f"(got estimator={out['estimator']['name']})")
    planner = out["planner"]["name"]
    if sc.turn_reading != "eq1" and planner not in TURN_READING_PLANNERS:
        raise ConfigError("scenario.turn_reading", f"{sc.turn_reading} is honoured by the "
                          f"planners {', '.join(TURN_READING_PLANNERS)} only (got "
                          f"planner={planner})")
    try:
        out["runner"] = RunnerParams.from_dict(container["runner"]).to_dict()
    except ParamError as err:
        raise ConfigError.from_param(err, "runner") from None
    try:
        job = JobParams.from_dict({k: container[k] for k in JobParams.__dataclass_fields__})
    except ParamError as err:
        raise ConfigError(err.key, err.rule) from None
    out.update(job.to_dict())
    return {k: out[k] for k in TOP_KEYS}


def resolve(cfg: DictConfig | Mapping) -> dict:
    """The validated plain dict of a composed config (its ``hydra`` node is dropped).

    Interpolations are resolved (``${hydra:...}`` needs a set HydraConfig, as inside a
    Hydra job or :func:`pipeline.precheck.precheck`). Raises :class:`ConfigError` for the
    first violation: a ``_target_`` key, unknown keys, wrong types, missing values, an
    unknown planner or estimator, and the range and consistency rules of the science's
    parameter classes.
    """
    if isinstance(cfg, DictConfig):
        keys = [k for k in cfg.keys() if k != "hydra"]
        for k in keys:
            _no_target({k: cfg._get_node(k)})
        for group in CHOSEN_BY_NAME:
            node = cfg._get_node(group) if group in keys else None
            if isinstance(node, DictConfig) and not node._is_missing() and not node._is_none():
                chosen = _OPTION_OF.get(OmegaConf.get_type(node))
                name = node.get("name")
                if chosen is not None and chosen[1] != name:
                    raise ConfigError(f"{group}.name", f"is {name!r} but the selected {group} is "
                                      f"{chosen[1]!r}; choose a {group} with {group}=<name>")
        try:
            container = {k: OmegaConf.to_container(cfg._get_node(k), resolve=True,
                                                   throw_on_missing=True, enum_to_str=True)
                         if isinstance(cfg._get_node(k), (DictConfig, ListConfig))
                         else cfg[k] for k in keys}
        except oc_errors.OmegaConfBaseException as exc:
            raise from_omegaconf(exc) from None
    elif isinstance(cfg, Mapping):
        container = {k: copy.deepcopy(v) for k, v in cfg.items() if k != "hydra"}
        _no_target(container)
        # plain data (e.g. a cell.json's config) may hold interpolations
        try:
            container = OmegaConf.to_container(OmegaConf.create(container), resolve=True,
                                               throw_on_missing=True, enum_to_str=True)
        except oc_errors.OmegaConfBaseException as exc:
            raise from_omegaconf(exc) from None
    else:
        raise TypeError(f"resolve() needs a DictConfig or a mapping, got {type(cfg).__name__}")
    return validated(_typed(container))


def type_text(tp, inner: bool = False) -> str:
    """A parameter type as the reference writes it: ``int``, ``float or null``,
    ``list of 3 float``, ``list of [float, float]``, ``list of {beacon, time}``."""
    tp, optional = unwrap_optional(tp)
    if tp in _SCALARS:
        out = tp.__name__
    elif tp is Any:
        out = "mapping"
    elif isinstance(tp, type) and issubclass(tp, Params):
        out = "{" + ", ".join(f.name for f in dataclasses.fields(tp)) + "}"
    elif typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            out = f"list of {type_text(args[0], inner=True)}"
        elif not inner and args and all(a == args[0] for a in args) and args[0] in _SCALARS:
            out = f"list of {len(args)} {args[0].__name__}"
        else:
            out = "[" + ", ".join(type_text(a, inner=True) for a in args) + "]"
    else:
        out = str(tp).replace("typing.", "")
    return f"{out} or null" if optional else out


def parameter_table(params_class, prefix: str = "", values: Optional[Mapping] = None
                    ) -> list[dict]:
    """One row per config key of a :class:`Params` class: ``key`` (dotted under
    ``prefix``), ``name``, ``type`` (:func:`type_text`), ``default`` (plain data;
    :data:`dataclasses.MISSING` for a required field), ``unit``, ``rule`` (the texts of
    its rules), ``doc`` (its meaning), ``depth`` (0 for the class's own fields).

    A nested parameter set (``planner.lookahead_ukf``) has its own row, then one row per
    field (``planner.lookahead_ukf.alpha``), whose defaults are the nested default's values
    (``values`` overrides the defaults of the class's own fields); the entries of a list of
    parameter sets (``scenario.loss``) are the rows ``scenario.loss[i].beacon``, ...
    The reference (:mod:`pipeline.reference`), ``aoa-run --help`` and the key suggestions
    of an unknown key are built from these rows."""
    hints = params_class.type_hints()
    rows = []
    for f in dataclasses.fields(params_class):
        info = field_info(f)
        key = f"{prefix}.{f.name}" if prefix else f.name
        if values is not None and f.name in values:
            default = values[f.name]
        else:
            default = dataclasses.MISSING if f.default is dataclasses.MISSING else plain(f.default)
        tp = hints[f.name]
        rows.append({"key": key, "name": f.name, "type": type_text(tp), "default": default,
                     "unit": info.unit, "rule": ", ".join(r.text for r in info.rules),
                     "doc": info.doc, "depth": 0})
        inner, _ = unwrap_optional(tp)
        nested, sub_key, sub_values = None, key, None
        if isinstance(inner, type) and issubclass(inner, Params):
            nested, sub_values = inner, default if isinstance(default, Mapping) else None
        elif typing.get_origin(inner) is tuple:
            args = typing.get_args(inner)
            if (len(args) == 2 and args[1] is Ellipsis and isinstance(args[0], type)
                    and issubclass(args[0], Params)):
                nested, sub_key = args[0], f"{key}[i]"
        if nested is not None:
            for row in parameter_table(nested, sub_key, sub_values):
                rows.append({**row, "depth": row["depth"] + 1})
    return rows
