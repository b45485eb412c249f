"""Filter construction by name: ``make_filter(env, name, **options)``.

Option precedence (lowest first): the builder's defaults, the scenario's
``config["filters"][name]`` (its thesis values), then ``**options``. Unknown options are errors.
Builders are imported lazily, so listing names imports nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from safe_envs.errors import UnknownNameError

#: name → ("module:builder", one-line description). Builders: (env, **options) -> gym.Env.
_FILTERS: dict[str, tuple[str, str]] = {
    "none": ("wrappers.builders:build_none", "no safety conditions: the nominal action, bounded to 𝒰"),
    "cbf": ("wrappers.builders:build_cbf", "standard CBF-QP (2.4) [relaxed rows (3.60e), FxT-CLF row (3.60d)]"),
    "blr": ("wrappers.builders:build_blr", "purely robust CBF-QP, worst case over Θ (Black et al. [189], §3.4.1)"),
}


def filter_names() -> tuple[str, ...]:
    return tuple(_FILTERS)


def describe_filters() -> dict[str, str]:
    return {name: desc for name, (_, desc) in _FILTERS.items()}


def _builder(name: str):
    if name not in _FILTERS:
        raise UnknownNameError(f"unknown filter {name!r}; available: {', '.join(_FILTERS)}")
    module, _, attr = _FILTERS[name][0].partition(":")
    return getattr(importlib.import_module(module), attr)


def make_filter(env: Any, name: str, **options: Any) -> Any:
    """Wrap ``env`` with the filter called ``name``.

    For a Gymnasium env this returns a :class:`~wrappers.filter.SafetyFilter` (or a subclass).
    A name that does not apply to the env raises a clear error saying why.
    """
    builder = _builder(name)
    if not isinstance(env, gym.Env) and hasattr(env, "possible_agents"):
        from wrappers.multi_agent import make_parallel_filter

        return make_parallel_filter(env, name, builder, **options)
    return builder(env, **options)
