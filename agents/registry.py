"""Agent construction by name: ``make_agent(name, env, **options)``.

The scenario's ``config["agent"]`` names its default nominal policy and options (thesis values).
"""

from __future__ import annotations

from typing import Any

from safe_envs.config import merge_config
from safe_envs.registry import Registry

#: agent name → its class
AGENTS = Registry("agent")
AGENTS.register("zero", "agents.base:ZeroPolicy", "u = 0 (minimum-norm CLF-CBF-QPs)")
AGENTS.register("proportional", "agents.base:ProportionalGoalPolicy", "u = −k(p − p_goal), saturated")
AGENTS.register("bicycle-lqr", "agents.bicycle_lqr:BicycleLQRTracker", "Appendix-A LQR goal tracking for a bicycle")
AGENTS.register("sb3", "agents.sb3:SB3Policy", "a trained Stable-Baselines3 model (path=..., algorithm=...; the 'rl' extra)")
AGENTS.register("intersection-lqr", "agents.intersection_lqr:IntersectionLQR", "Appendix-A LQR per vehicle on intersection routes / rover goals")
AGENTS.register("lemniscate-tracker", "agents.lemniscate_tracker:LemniscateTracker", "PD + feed-forward lemniscate tracker ([213] on the double integrator, §4.4.2)")


def agent_names() -> tuple[str, ...]:
    return AGENTS.names()


def describe_agents() -> dict[str, str]:
    return AGENTS.describe()


def make_agent(name: str | None, env, **options: Any):
    """Build and bind the named agent; ``name=None`` takes the scenario's default agent."""
    scenario = dict(env.unwrapped.config.get("agent", {}))
    default_name = scenario.pop("name", "zero")
    if name is None:
        name = default_name
    cls = AGENTS.load(name)
    if name == default_name:
        options = merge_config(scenario, options, strict=False, where="agent")
    return cls(**options).bind(env)
