"""Bad configs: overrides drawn from the config schema, valid or not, of any type.

The keys come from the dataclasses of :mod:`pipeline.schema` (every scalar and list field
of the scenario, beacons, LSLA and RIG planners, estimator, runner and top level), the
values from strategies for the field's type: in range, out of range, non-finite, of the
wrong type (string, bool, list, mapping, null). Each override line goes through
:func:`pipeline.precheck.precheck` — what ``aoa-run`` does before anything else — and the
outcome must be one of:

- accepted: every cell ``build_scenario``/``build_planner``/``build_estimator`` (and the runner
  check) accept, without exception;
- refused: one :class:`ConfigError` line ``<key>: <rule>`` whose key is a real config key
  (or the very key the override named, when that key does not exist).

A handful of drawn cases also go through the real ``aoa-run`` subprocess: exit status 2,
one ``aoa-run: error: <key>: <rule>`` line, nothing written — or, valid, it runs.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import typing
from enum import Enum

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import build as B
from pipeline import precheck as P
from pipeline import schema as S
from pipeline.execution import check_runner

from ._util import TINY, aoa_run

FAULT_CLASS = "bad configs"


def schema_fields(cls, prefix: str) -> dict[str, typing.Any]:
    """Dotted key -> type hint of every leaf field of a config dataclass."""
    out = {}
    for f in dataclasses.fields(cls):
        hint = typing.get_type_hints(cls)[f.name]
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hint):
            out.update(schema_fields(hint, key + "."))
        else:
            out[key] = hint
    return out


COMMON = {**schema_fields(S.scenario_schema(), "scenario."),
          **schema_fields(S.option_schema("estimator", "ukf"), "estimator."),
          **schema_fields(S.structured(S.RunnerParams), "runner."),
          **{k: v for k, v in schema_fields(S.root_schema(), "").items()
             if k.split(".")[0] in ("runs", "seed", "experiment")}}
LSLA = {**COMMON, **schema_fields(S.option_schema("planner", "lsla"), "planner.")}
RIG = {**COMMON, **schema_fields(S.option_schema("planner", "rig"), "planner.")}
#: every key a ConfigError may name: leaves, their list entries' fields, groups, parents
KNOWN = set(LSLA) | set(RIG) | {"scenario.loss.beacon", "scenario.loss.time", "out"}
KNOWN |= {k.rsplit(".", 1)[0] for k in KNOWN if "." in k}
KNOWN |= {"scenario", "planner", "estimator", "runner", "experiment"}


def base_key(key: str) -> str:
    return re.sub(r"\[\d+\]", "", key)


# ------------------------------------------------------------------------- strategies

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
small = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
numbers = st.one_of(finite, small, st.integers(-10**6, 10**6),
                    st.sampled_from([0.0, -0.0, 1e-300, 1e300, math.inf, -math.inf, math.nan,
                                     0.1, 0.5, 1.0, 2.0, 3.0, 20.0, 200.0]))
words = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", min_size=0, max_size=8)
wrong = st.one_of(words, st.booleans(), st.none(), st.lists(numbers, max_size=3),
                  st.dictionaries(st.sampled_from(["a", "beacon", "time", "_target_"]),
                                  numbers, max_size=2))


def values_for(hint):
    """A strategy for a field of type ``hint``: mostly the right type, sometimes wrong."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:  # Optional[X]
        inner = [a for a in args if a is not type(None)][0]
        return st.one_of(st.none(), values_for(inner))
    if isinstance(hint, type) and issubclass(hint, Enum):
        right = st.sampled_from([e.name for e in hint])
    elif hint is bool:
        right = st.booleans()
    elif hint is int:
        right = st.one_of(st.integers(-3, 12), st.integers(-2**70, 2**70))
    elif hint is float:
        right = numbers
    elif hint is str:
        right = words
    elif origin in (list, typing.List):
        item = args[0] if args else float
        if item is typing.Any:  # beacons.positions: [[x, y], ...]
            right = st.lists(st.lists(numbers, min_size=1, max_size=3), max_size=4)
        elif dataclasses.is_dataclass(item):  # loss events
            right = st.lists(st.fixed_dictionaries(
                {"beacon": st.integers(-2, 4), "time": numbers}), max_size=3)
        else:
            right = st.lists(numbers, min_size=0, max_size=5)
    else:
        right = st.just(None)
    return st.one_of(right, right, right, wrong)


def fmt(v) -> str:
    """A Python value in Hydra's override grammar."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return "'" + v + "'"
    if isinstance(v, list):
        return "[" + ",".join(fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{fmt(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def overrides(fields: dict, planner: str | None):
    """One to three override lines of real keys (or an unknown one), planner first."""
    known = sorted(fields)
    line = st.one_of(
        st.sampled_from(known).flatmap(lambda k: values_for(fields[k]).map(lambda v: f"{k}={fmt(v)}")),
        st.sampled_from(known).map(lambda k: f"{k}=" + "{_target_:os.system}"),
        st.tuples(st.sampled_from(["scenario", "planner", "estimator", "runner"]), words)
        .map(lambda t: f"+{t[0]}.bogus{t[1]}=1"),
        st.text(alphabet="=,[]{}'\"$:~+ abc.", max_size=10),  # syntax noise
    )
    pre = [f"planner={planner}"] if planner else []
    return st.lists(line, min_size=1, max_size=3).map(lambda ls: pre + ls)


def check_outcome(argv: list[str]) -> str:
    """precheck ``argv``; assert the accepted/refused contract; return which it was."""
    try:
        cells = P.precheck(argv)
    except S.ConfigError as err:
        text = str(err)
        assert "\n" not in text and text == f"{err.key}: {err.rule}" and err.rule
        assert err.key.strip() == err.key and err.key, text
        # a real key, or the key (the line, for a line that has none) the override named
        named = {P._override_key(a) for a in argv} | {"argv", "overrides"}
        assert base_key(err.key) in KNOWN or err.key in named, text
        return "refused"
    for cell in cells:
        try:
            check_runner(cell["runner"])
        except ValueError as exc:  # aoa-run refuses these before anything runs, one line
            assert re.fullmatch(r"runner\.\w+: .+", str(exc)), str(exc)
            return "refused"
        scenario = B.build_scenario(cell)
        B.build_planner(cell, scenario)
        B.build_estimator(cell)
    return "accepted"


OUTCOMES = {"accepted": 0, "refused": 0}


@settings(deadline=None, max_examples=100, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(lines=overrides(LSLA, None))
def test_lsla_overrides_are_validated_or_refused(lines, cases):
    with cases("precheck " + " ".join(lines)):
        OUTCOMES[check_outcome([*TINY, *lines])] += 1


@settings(deadline=None, max_examples=50, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(lines=overrides(RIG, "rig"))
def test_rig_overrides_are_validated_or_refused(lines, cases):
    with cases("precheck " + " ".join(lines)):
        OUTCOMES[check_outcome(["scenario.duration=20", "scenario.window_s=10", *lines])] += 1


def test_both_outcomes_were_exercised():
    """The property tests above must have seen accepted and refused configs both."""
    if sum(OUTCOMES.values()) == 0:
        pytest.skip("the property tests did not run in this session")
    assert OUTCOMES["accepted"] > 0 and OUTCOMES["refused"] > 0, OUTCOMES


# Drawn from the same schema, fixed so the subprocess cases stay few and fast.
SUBPROCESS = [
    (["scenario.V=-0.5"], "scenario.V"),
    (["planner.m='three'"], "planner.m"),
    (["scenario.beacons.kind=mobile"], "scenario.beacons.kind"),
    (["scenario.P0=[1.0,nan,1.0]"], "scenario.P0[1]"),
    (["runner.batch_size=[1,2]"], "runner.batch_size"),
    (["+scenario.bogus=1"], "scenario.bogus"),
    (["scenario.loss=[{beacon:7,time:1.0}]"], "scenario.loss[0].beacon"),
    (["estimator.kappa=-4"], "estimator.kappa"),
]


@pytest.mark.parametrize("lines, key", SUBPROCESS, ids=[" ".join(c[0]) for c in SUBPROCESS])
def test_aoa_run_refuses_with_one_line_and_writes_nothing(tmp_path, cases, lines, key):
    with cases("aoa-run " + " ".join(lines)):
        cwd = tmp_path / "cwd"
        cwd.mkdir()
        out = tmp_path / "never"
        res = aoa_run(*TINY, *lines, f"out={out}", cwd=cwd, timeout=120)
        assert res.returncode == 2, res.stderr
        line, = res.stderr.strip().splitlines()
        assert re.fullmatch(rf"aoa-run: error: {re.escape(key)}: \S.*", line), line
        assert "Traceback" not in res.stderr and res.stdout == ""
        assert not out.exists() and os.listdir(cwd) == []


def test_aoa_run_runs_a_drawn_valid_config(tmp_path, cases):
    with cases("aoa-run with valid drawn values (d_min, q, beta, kappa, P0)"):
        out = tmp_path / "cell"
        res = aoa_run(*TINY, "runs=4", "scenario.d_min=0.0", "scenario.q=[0,1e-4,0]",
                      "estimator.beta=0.0", "estimator.kappa=1", "scenario.P0=[1e-6,1e3,2]",
                      "runner.workers=1", "runner.progress=none", f"out={out}", cwd=tmp_path)
        assert res.returncode == 0, res.stderr
        assert "4/4 runs ok, 0 failed" in res.stdout


@pytest.mark.soak
@pytest.mark.slow
@settings(deadline=None, max_examples=1500, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(lines=st.one_of(overrides(LSLA, None), overrides(RIG, "rig")))
def test_soak_many_overrides(lines, cases):
    with cases("soak precheck " + " ".join(lines)):
        check_outcome([*TINY, *lines] if lines[0] != "planner=rig"
                      else ["scenario.duration=20", "scenario.window_s=10", *lines])
