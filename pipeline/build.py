"""Building the science's objects from a resolved config, and the config's identity.

The resolved config (:func:`pipeline.schema.resolve`) is the plain dict stored with every run;
these functions turn it back into :mod:`aoa_ipp` objects through the registries, and
:func:`config_hash` names the results it determines.
"""
from __future__ import annotations

import hashlib
import json
import math
from enum import Enum
from typing import Mapping

from omegaconf import DictConfig

from aoa_ipp.registry import estimators, planners
from aoa_ipp.simulate import ScenarioParams
from pipeline.schema import HASHED_KEYS, resolve


def _options(config: dict, group: str) -> tuple[str, dict]:
    values = dict(config[group])
    return values.pop("name"), values


def build_scenario_params(config: dict) -> ScenarioParams:
    """:class:`aoa_ipp.simulate.ScenarioParams` of a resolved config's scenario."""
    return ScenarioParams.from_dict(config["scenario"], prefix="scenario")


def build_model(config: dict):
    """:class:`aoa_ipp.model.ModelParams` of a resolved config's scenario."""
    return build_scenario_params(config).model


def build_scenario(config: dict):
    """:class:`aoa_ipp.simulate.Scenario` of a resolved config (P0 = diag(scenario.P0))."""
    return build_scenario_params(config).build()


def build_planner(config: dict, scenario=None):
    """The registered planner of a resolved config, built for ``scenario`` (built from the
    config when not given; RIG with ``bounds: null`` samples in its box)."""
    name, values = _options(config, "planner")
    spec = planners.get(name)
    scenario = scenario if scenario is not None else build_scenario(config)
    return spec.build(spec.params.from_dict(values, prefix="planner"), scenario)


def build_estimator(config: dict):
    """What the registered estimator of a resolved config builds (the closed loop runs it)."""
    name, values = _options(config, "estimator")
    spec = estimators.get(name)
    return spec.build(spec.params.from_dict(values, prefix="estimator"))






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


