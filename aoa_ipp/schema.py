"""Parameter declarations: the one place where a parameter, its default, unit and range live.

Every parameter set of the science layer (the model, each beacon kind, each planner, each
estimator) is a frozen dataclass deriving from :class:`Params` whose fields are declared
with :func:`param`::

    @dataclass(frozen=True)
    class LSLAParams(Params):
        l: int = param(3, rules.at_least(1), unit="levels", doc="look-ahead depth")

``Params.__post_init__`` coerces each value to its declared type (an ``int`` field takes an
integral number and refuses a bool, a ``float`` field takes any real number, a ``tuple``
field takes any sequence) and checks every rule of every field, then the cross-field rules
of :meth:`Params.check`. The first violation raises :class:`ParamError`, whose ``key`` is
the field's name (dotted for nested parameter sets, ``x0[1]`` for sequence entries) and
whose ``rule`` reads like ``"must be >= 1 (got 0)"``. The pipeline derives its Hydra
structured configs from these classes (``pipeline/schema.py``) and prefixes the key with the
config group, so a user sees ``planner.l: must be >= 1 (got 0)``.

Rules that need the vehicle model (a RIG edge must be at least one step of flight) go in
:meth:`Params.check_model`, called wherever the model is known.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

__all__ = ["ParamError", "Rule", "rules", "param", "Params", "field_info", "FieldInfo", "plain",
           "unwrap_optional"]


class ParamError(ValueError):
    """A parameter outside its declared type or range: ``key`` names it, ``rule`` says why.

    ``str(err)`` is ``"<key>: <rule>"``.
    """

    def __init__(self, key: str, rule: str):
        self.key = str(key)
        self.rule = " ".join(str(rule).split())
        super().__init__(f"{self.key}: {self.rule}")

    def __str__(self) -> str:
        return f"{self.key}: {self.rule}"

    def __reduce__(self):
        return (ParamError, (self.key, self.rule))

    def within(self, prefix: str) -> "ParamError":
        """The same error with its key placed under ``prefix`` (``"planner"`` -> ``planner.l``)."""
        if not prefix:
            return self
        sep = "" if self.key.startswith("[") else "."
        return ParamError(f"{prefix}{sep}{self.key}", self.rule)


@dataclass(frozen=True)
class Rule:
    """A range rule: ``check(value)`` returns None when the value passes, else what is wrong
    (without the key). ``text`` states the rule for the documentation (``">= 1"``)."""

    check: Callable[[Any], "str | None"]
    text: str


def _got(value) -> str:
    return f"(got {value!r})"


def _finite_msg(value) -> "str | None":
    if isinstance(value, numbers.Real) and not math.isfinite(value):
        return f"must be finite {_got(value)}"
    return None


class rules:  # noqa: N801 - a namespace of rule constructors, used as ``rules.positive``
    """Constructors of the common rules (each also rejects non-finite numbers)."""

    @staticmethod
    def finite() -> Rule:
        return Rule(_finite_msg, "finite")

    @staticmethod
    def positive() -> Rule:
        def check(v):
            return _finite_msg(v) or (None if v > 0 else f"must be > 0 {_got(v)}")
        return Rule(check, "> 0")

    @staticmethod
    def non_negative() -> Rule:
        def check(v):
            return _finite_msg(v) or (None if v >= 0 else f"must be >= 0 {_got(v)}")
        return Rule(check, ">= 0")

    @staticmethod
    def at_least(minimum) -> Rule:
        def check(v):
            return _finite_msg(v) or (None if v >= minimum else f"must be >= {minimum} {_got(v)}")
        return Rule(check, f">= {minimum}")

    @staticmethod
    def at_most(maximum) -> Rule:
        def check(v):
            return _finite_msg(v) or (None if v <= maximum else f"must be <= {maximum} {_got(v)}")
        return Rule(check, f"<= {maximum}")

    @staticmethod
    def greater_than(minimum, why: str = "") -> Rule:
        def check(v):
            if _finite_msg(v):
                return _finite_msg(v)
            return None if v > minimum else f"must be > {minimum}{why} {_got(v)}"
        return Rule(check, f"> {minimum}")

    @staticmethod
    def in_range(low, high) -> Rule:
        def check(v):
            if _finite_msg(v):
                return _finite_msg(v)
            return None if low <= v <= high else f"must be in [{low}, {high}] {_got(v)}"
        return Rule(check, f"in [{low}, {high}]")

    @staticmethod
    def one_of(*choices) -> Rule:
        def check(v):
            return None if v in choices else (f"must be one of {', '.join(map(str, choices))} "
                                              f"{_got(v)}")
        return Rule(check, "one of " + ", ".join(map(str, choices)))

    @staticmethod
    def length(n: int) -> Rule:
        def check(v):
            return None if len(v) == n else f"must have {n} entries (got {len(v)})"
        return Rule(check, f"{n} entries")

    @staticmethod
    def each(rule: Rule) -> Rule:
        """``rule`` for every entry; the key of a failing entry gets its index."""
        def check(v):
            for i, item in enumerate(v):
                msg = rule.check(item)
                if msg:
                    return _Indexed(i, msg)
            return None
        return Rule(check, f"each {rule.text}")

    @staticmethod
    def optional(rule: Rule) -> Rule:
        """``rule`` unless the value is None."""
        return Rule(lambda v: None if v is None else rule.check(v), f"null or {rule.text}")


class _Indexed(str):
    """A rule message that belongs to entry ``index`` of a sequence (see :func:`rules.each`)."""

    def __new__(cls, index: int, msg: str):
        obj = super().__new__(cls, msg)
        obj.entry = index
        return obj


@dataclass(frozen=True)
class FieldInfo:
    """What :func:`param` declared about a field: its rules, unit and meaning."""

    rules: tuple[Rule, ...] = ()
    unit: str = ""
    doc: str = ""


def param(default=dataclasses.MISSING, *field_rules: Rule, unit: str = "", doc: str = ""):
    """A dataclass field with a default, range rules, a unit and a one-line meaning."""
    info = FieldInfo(tuple(field_rules), unit, doc)
    return dataclasses.field(default=default, metadata={"aoa_ipp": info})


def field_info(f: dataclasses.Field) -> FieldInfo:
    return f.metadata.get("aoa_ipp", FieldInfo())


def unwrap_optional(tp) -> tuple[Any, bool]:
    """``(X, True)`` for an annotation ``X | None``, else ``(tp, False)``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _kind(value) -> str:
    return type(value).__name__


def coerce(tp, value, key: str):
    """``value`` as declared type ``tp`` (int, float, bool, str, tuple[...], a Params class,
    optional of those); raises :class:`ParamError` naming ``key``."""
    tp, optional = unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ParamError(key, "must not be null")
    if tp is Any:
        return value
    if isinstance(tp, type) and issubclass(tp, Params):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            return tp.from_dict(value, prefix=key)
        raise ParamError(key, f"must be a mapping (got {value!r})")
    if tp is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise ParamError(key, f"must be a boolean (true/false) (got {value!r})")
    if tp is int:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ParamError(key, f"must be an integer (got {value!r})")
        return int(value)
    if tp is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise ParamError(key, f"must be a number (got {value!r})")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ParamError(key, f"must be a string (got {value!r})")
        return value
    origin = typing.get_origin(tp)
    if origin is tuple:
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
            raise ParamError(key, f"must be a list (got {value!r})")
        items = list(value)
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(items))
        if len(items) != len(args):
            raise ParamError(key, f"must have {len(args)} entries (got {len(items)})")
        return tuple(coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, items)))
    raise TypeError(f"schema: unsupported field type {tp!r} for {key}")


@dataclass(frozen=True)
class Params:
    """Base of every parameter set: coerces and validates its fields on construction."""

    def __post_init__(self):
        hints = self.type_hints()
        for f in dataclasses.fields(self):
            value = coerce(hints[f.name], getattr(self, f.name), f.name)
            for rule in field_info(f).rules:
                msg = rule.check(value)
                if msg:
                    index = getattr(msg, "entry", None)
                    raise ParamError(f.name if index is None else f"{f.name}[{index}]", msg)
            object.__setattr__(self, f.name, value)
        self.check()

    @classmethod
    def type_hints(cls) -> dict:
        cache = cls.__dict__.get("_type_hints")
        if cache is None:
            import sys

            module = sys.modules.get(cls.__module__)
            cache = typing.get_type_hints(cls, vars(module) if module else None)
            cls._type_hints = cache
        return cache

    def check(self) -> None:
        """Cross-field rules (override); raise :class:`ParamError`."""

    def check_model(self, model) -> None:
        """Rules that need the vehicle model (override); raise :class:`ParamError`."""

    @classmethod
    def from_dict(cls, values: Mapping, prefix: str = ""):
        """Build from a mapping of field values; unknown keys are refused.

        Errors carry their key under ``prefix``.
        """
        names = [f.name for f in dataclasses.fields(cls)]
        for key in values:
            if key not in names:
                raise ParamError(key, f"unknown key (expected one of {', '.join(names)})"
                                 ).within(prefix)
        try:
            return cls(**{k: values[k] for k in names if k in values})
        except ParamError as err:
            raise err.within(prefix) from None

    def to_dict(self) -> dict:
        """Plain values (tuples as lists, nested parameter sets as dicts)."""
        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


def plain(value):
    """A parameter value as plain data: tuples as lists, parameter sets as dicts."""
    if isinstance(value, Params):
        return value.to_dict()
    if isinstance(value, tuple):
        return [plain(v) for v in value]
    return value
