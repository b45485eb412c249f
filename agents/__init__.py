"""Nominal policies: the controllers a safety filter sits on."""

from agents.base import Policy, ProportionalGoalPolicy, ZeroPolicy
from agents.lqr import double_integrator_lqr_gain, lqr_gain
from agents.registry import agent_names, make_agent

__all__ = [
    "Policy",
    "ZeroPolicy",
    "ProportionalGoalPolicy",
    "lqr_gain",
    "double_integrator_lqr_gain",
    "make_agent",
    "agent_names",
]
