"""Driving a PettingZoo ``ParallelEnv`` of a scenario with the scenario's nominal policy.

A safe-envs parallel env (e.g. ``safe_envs/Intersection-v0``) runs one joint scene — a
:class:`~safe_envs.env.SafeControlEnv` in its ``scene`` attribute — and gives agent ``a`` the
controls ``agent_env(a).control_indices`` of the joint input. The scenario's nominal policy is a
joint policy on that scene (for the intersection, one Appendix-A LQR tracker per vehicle), so the
adapter evaluates it once on the joint state and hands every live agent its slice of the joint
action: ``make_agent(None, penv).actions()`` is the action dict ``penv.step`` takes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Policy
from safe_envs.errors import ConfigError


def is_parallel_env(env: Any) -> bool:
    """A PettingZoo ParallelEnv (duck-typed: pettingzoo is an optional extra)."""
    return hasattr(env, "possible_agents") and hasattr(env, "agents") and not hasattr(env, "action_to_control")


def joint_scene(penv: Any):
    """The joint single-env scene a safe-envs parallel env runs; ConfigError for other parallel envs."""
    scene = getattr(penv, "scene", None)
    if scene is None or not hasattr(penv, "agent_env"):
        raise ConfigError(
            f"make_agent on a PettingZoo env needs a safe-envs parallel env (a joint `scene` and `agent_env(agent)`), "
            f"got {type(penv).__name__}"
        )
    return scene


class ParallelPolicy:
    """The per-agent face of a joint nominal policy on a safe-envs parallel env.

    ``act(x, t)`` → {agent: u_agent} (physical controls of every live agent); ``actions()`` → the same
    as env actions for the env's current joint state and time, ready for ``penv.step``.
    """

    def __init__(self, joint: Policy, penv: Any) -> None:
        self.joint = joint
        self.penv = penv
        self.scene = joint_scene(penv)
        self.controls = {a: np.asarray(penv.agent_env(a).control_indices, dtype=int) for a in penv.possible_agents}

    def reset(self) -> None:
        self.joint.reset()

    def act(self, x: np.ndarray, t: float) -> dict[str, np.ndarray]:
        u = np.asarray(self.joint.act(x, t), dtype=float)
        return {a: u[self.controls[a]] for a in self.penv.agents}

    def actions(self) -> dict[str, np.ndarray]:
        action = self.scene.control_to_action(np.asarray(self.joint.act(self.scene.state, self.scene.t), dtype=float))
        return {a: action[self.controls[a]] for a in self.penv.agents}
