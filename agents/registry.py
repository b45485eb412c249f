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
AGENTS.register("sinusoid-tracker", "agents.sinusoid_tracker:SinusoidTracker", "proportional tracking of the potential-well reference x*(t) (§6.4.1.1)")
AGENTS.register("merge-lqr", "agents.merge_lqr:MergeLQR", "Appendix-A LQR to a target lane at a desired speed (highway merge, §5.3.2)")
AGENTS.register("quadrotor-tracker", "agents.quadrotor_tracker:QuadrotorTracker", "PD position + attitude + rate cascade on the Gerono lemniscate, adaptive drag feed-forward (§3.4.2.2)")
AGENTS.register("warehouse-lqr", "agents.warehouse_agents:WarehouseRobotsLQR", "Appendix-A LQR goal seeking for each warehouse robot (§6.4.2.1)")
AGENTS.register("ailon-fxts", "agents.ailon_tracker:AilonFxTSTracker", "the author's FxTS kinematic-bicycle tracker (Ailon 2020) on the time-scheduled waypoint reference")
AGENTS.register("lemniscate-tracker", "agents.lemniscate_tracker:LemniscateTracker", "PD + feed-forward lemniscate tracker ([213] on the double integrator, §4.4.2)")


def agent_names() -> tuple[str, ...]:
    return AGENTS.names()


def describe_agents() -> dict[str, str]:
    return AGENTS.describe()


def make_agent(name: str | None, env, **options: Any):
    """Build and bind the named agent; ``name=None`` takes the scenario's default agent. On a
    PettingZoo parallel env: the agent on its joint scene, handing each agent its slice
    (:class:`agents.multi_agent.ParallelPolicy`)."""
    from agents.multi_agent import ParallelPolicy, is_parallel_env, joint_scene

    if is_parallel_env(env):
        return ParallelPolicy(make_agent(name, joint_scene(env), **options), env)
    scenario = dict(env.unwrapped.config.get("agent", {}))
    default_name = scenario.pop("name", "zero")
    if name is None:
        name = default_name
    cls = AGENTS.load(name)
    if name == default_name:
        options = merge_config(scenario, options, strict=False, where="agent")
    return cls(**options).bind(env)
