"""Agent construction by name: ``make_agent(name, env, **options)``.

The scenario's ``config["agent"]`` names its default nominal policy and options (thesis values).
"""

from __future__ import annotations

import importlib
from typing import Any

from safe_envs.config import merge_config
from safe_envs.errors import UnknownNameError

#: name → ("module:class", description)
_AGENTS: dict[str, tuple[str, str]] = {
    "zero": ("agents.base:ZeroPolicy", "u = 0 (minimum-norm CLF-CBF-QPs)"),
    "proportional": ("agents.base:ProportionalGoalPolicy", "u = −k(p − p_goal), saturated"),
    "bicycle-lqr": ("agents.bicycle_lqr:BicycleLQRTracker", "Appendix-A LQR goal tracking for a bicycle"),
    "sb3": ("agents.sb3:SB3Policy", "a trained Stable-Baselines3 model (path=..., algorithm=...; the 'rl' extra)"),
    "intersection-lqr": ("agents.intersection_lqr:IntersectionLQR", "Appendix-A LQR per vehicle on intersection routes / rover goals"),
    "lemniscate-tracker": ("agents.lemniscate_tracker:LemniscateTracker", "PD + feed-forward lemniscate tracker ([213] on the double integrator, §4.4.2)"),
}


def agent_names() -> tuple[str, ...]:
    return tuple(_AGENTS)


def describe_agents() -> dict[str, str]:
    return {name: desc for name, (_, desc) in _AGENTS.items()}


def make_agent(name: str | None, env, **options: Any):
    """Build and bind the named agent; ``name=None`` takes the scenario's default agent."""
    scenario = dict(env.unwrapped.config.get("agent", {}))
    default_name = scenario.pop("name", "zero")
    if name is None:
        name = default_name
    if name not in _AGENTS:
        raise UnknownNameError(f"unknown agent {name!r}; available: {', '.join(_AGENTS)}")
    if name == default_name:
        options = merge_config(scenario, options, strict=False, where="agent")
    module, _, attr = _AGENTS[name][0].partition(":")
    cls = getattr(importlib.import_module(module), attr)
    return cls(**options).bind(env)
