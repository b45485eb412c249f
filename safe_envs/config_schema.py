"""One declarative place that checks every config value: type, finiteness, range, shape.

The schema of an env's config is *inferred* from its ``default_config()`` — a float default means
"a finite real number", a bool "a bool", a str "a str", a list of numbers "a finite numeric array
of that many dimensions", a non-empty dict "a mapping (or None) checked key by key" — and
*refined* by the few :class:`Rule` s a scenario declares in ``config_rules()`` (ranges, choices,
exact shapes, optional values whose default is None). :class:`safe_envs.env.SafeControlEnv`
applies it to every env at construction, so an env added later gets the generic checks without
writing any. A violation is a :class:`~safe_envs.errors.ConfigError` naming the key, the rule
and the value.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from safe_envs.errors import ConfigError

_KINDS = ("any", "number", "integer", "bool", "str", "array", "mapping")


@dataclass(frozen=True)
class Rule:
    """What one config value must be.

    ``kind``: ``"number"`` (a finite real, bools excluded), ``"integer"`` (an integral number),
    ``"bool"``, ``"str"``, ``"array"`` (finite numbers of ``ndim``/``shape``; None in ``shape`` is
    any length), ``"mapping"`` or ``"any"``. ``minimum``/``maximum`` bound numbers and every array
    entry (``exclusive_minimum`` makes the lower bound strict); ``choices`` lists the allowed values;
    ``optional`` admits None.
    """

    kind: str = "any"
    minimum: float | None = None
    exclusive_minimum: bool = False
    maximum: float | None = None
    choices: tuple | None = None
    shape: tuple[int | None, ...] | None = None
    ndim: int | None = None
    optional: bool = False

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"unknown rule kind {self.kind!r}; valid: {_KINDS}")

    def describe(self) -> str:
        what = {
            "any": "a value",
            "number": "a finite number",
            "integer": "an integer",
            "bool": "true or false",
            "str": "a string",
            "array": "an array of finite numbers",
            "mapping": "a mapping",
        }[self.kind]
        if self.shape is not None:
            dims = ["n" if s is None else str(s) for s in self.shape]
            what += " of shape (" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"
        elif self.ndim is not None and self.kind == "array":
            what += f" with {self.ndim} dimension(s)"
        if self.minimum is not None:
            what += f" {'>' if self.exclusive_minimum else '≥'} {self.minimum:g}"
        if self.maximum is not None:
            what += f"{' and' if self.minimum is not None else ''} ≤ {self.maximum:g}"
        if self.choices is not None:
            what = "one of " + ", ".join(repr(c) for c in self.choices)
        return what + (" (or null)" if self.optional else "")


def positive(kind: str = "number", **kw: Any) -> Rule:
    """A number (or array entries) > 0."""
    return Rule(kind, minimum=0.0, exclusive_minimum=True, **kw)


def nonnegative(kind: str = "number", **kw: Any) -> Rule:
    """A number (or array entries) ≥ 0."""
    return Rule(kind, minimum=0.0, **kw)


def choice(*options: Any, optional: bool = False) -> Rule:
    return Rule("any", choices=tuple(options), optional=optional)


def infer_rule(default: Any) -> Rule:
    """The rule a default value implies (see the module docstring)."""
    if default is None:
        return Rule("any")
    if isinstance(default, bool):
        return Rule("bool")
    if isinstance(default, numbers.Real):
        return Rule("number")
    if isinstance(default, str):
        return Rule("str")
    if isinstance(default, Mapping):
        return Rule("mapping", optional=True) if default else Rule("any")
    if isinstance(default, (list, tuple)):
        try:
            arr = np.asarray(default, dtype=float)
        except (TypeError, ValueError):
            return Rule("any")  # a list of names or ragged rows: the scenario checks it
        return Rule("array", ndim=arr.ndim) if arr.size else Rule("any")
    return Rule("any")


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def check_value(rule: Rule, value: Any, where: str) -> None:
    """Raise :class:`ConfigError` unless ``value`` satisfies ``rule``."""
    if value is None:
        if rule.optional or rule.kind == "any" and rule.choices is None:
            return
        raise ConfigError(f"{where} must be {rule.describe()}, got null")
    fail = ConfigError(f"{where} must be {rule.describe()}, got {value!r}")
    if rule.choices is not None:
        if not any(value == c and type(value) is type(c) for c in rule.choices):
            raise fail
        return
    if rule.kind == "bool" and not isinstance(value, (bool, np.bool_)):
        raise fail
    if rule.kind == "str" and not isinstance(value, str):
        raise fail
    if rule.kind == "mapping" and not isinstance(value, Mapping):
        raise fail
    if rule.kind in ("number", "integer"):
        if not _is_real(value) or not math.isfinite(float(value)):
            raise fail
        if rule.kind == "integer" and float(value) != int(value):
            raise fail
        _check_range(rule, np.asarray([float(value)]), fail)
    if rule.kind == "array":
        if isinstance(value, (str, bytes, Mapping)) or _contains_bool_or_str(value):
            raise fail
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise fail from None
        if rule.ndim is not None and arr.ndim != rule.ndim:
            raise fail
        if rule.shape is not None and (arr.ndim != len(rule.shape) or any(s is not None and s != a for s, a in zip(rule.shape, arr.shape))):
            raise fail
        if not np.all(np.isfinite(arr)):
            raise fail
        _check_range(rule, arr, fail)


def _contains_bool_or_str(value: Any) -> bool:
    if isinstance(value, (bool, np.bool_, str)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_contains_bool_or_str(v) for v in value)
    return False


def _check_range(rule: Rule, arr: np.ndarray, fail: ConfigError) -> None:
    if rule.minimum is not None:
        low_ok = arr > rule.minimum if rule.exclusive_minimum else arr >= rule.minimum
        if not np.all(low_ok):
            raise fail
    if rule.maximum is not None and not np.all(arr <= rule.maximum):
        raise fail


def validate_config(config: dict[str, Any], defaults: Mapping[str, Any], rules: Mapping[str, Any], where: str = "config") -> None:
    """Check every key of ``config`` against its declared rule, else the rule its default implies.

    ``rules[key]`` is a :class:`Rule` (``Rule("mapping")``: any mapping, whose keys its consumer
    checks), or a nested mapping of rules for a required mapping whose keys are checked here too
    (against their defaults). An undeclared key with a non-empty dict default is an optional
    mapping checked key by key. A number written as a string YAML 1.1 does
    not read as a float (``1e-4``: PyYAML needs ``1.0e-4``) is converted in place.
    """
    for key, value in list(config.items()):
        default = defaults.get(key)
        declared = rules.get(key)
        name = f"{where}.{key}"
        sub_rules: Mapping[str, Any] | None = None
        if isinstance(declared, Mapping):  # a required mapping whose keys are checked too
            declared, sub_rules = Rule("mapping"), declared
        elif declared is None and isinstance(default, Mapping) and default:
            declared, sub_rules = Rule("mapping", optional=True), {}
        rule = declared if declared is not None else infer_rule(default)
        value = config[key] = _numeric_string(rule, value)
        check_value(rule, value, name)
        if sub_rules is not None and isinstance(value, dict):
            validate_config(value, default if isinstance(default, Mapping) else {}, sub_rules, name)


def _numeric_string(rule: Rule, value: Any) -> Any:
    if rule.kind in ("number", "integer") and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value
