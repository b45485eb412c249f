"""The warehouse as a PettingZoo ``ParallelEnv``: one agent per robot (thesis §6.4.2.1).

Same scene, physics and configuration as :class:`~safe_envs.scenarios.warehouse.WarehouseEnv`
(which it runs inside); the non-responsive agents stay part of the plant. Agent ``robot_i`` acts
with its own u_i = [ω_i, a_i] in [−ω̄, ω̄] × [−ā, ā] and observes the joint state (the robots
do not communicate goals or inputs, but see each other's states). Per agent: reward = its
progress towards its goal over the step; info = its 10 constituent constraints, ``cost`` (1.0 if
any of them < 0), ``reached``, ``reach_time``, ``t``. The episode ends for all robots together.

:meth:`WarehouseParallelEnv.agent_env` gives robot i's single-agent view for its decentralized
filter (``wrappers.make_filter(parallel_env, name)``): the joint known model, only robot i's
constraints, its own controls as the QP's free controls, and ``metadata["agent"] = i``.
"""

from __future__ import annotations


import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from safe_envs.dynamics.multi_bicycle import control_slice
from safe_envs.errors import InvalidActionError
from safe_envs.scenarios.warehouse import WarehouseEnv
from safe_envs.agent_view import AgentView


class WarehouseParallelEnv(ParallelEnv):
    """``pettingzoo.make("parallel", "safe_envs/Warehouse-v0")``; kwargs as for WarehouseEnv."""

    metadata = {"render_modes": ["rgb_array"], "name": "safe_envs/Warehouse-v0", "render_fps": 20, "is_parallelizable": True}

    def __init__(self, render_mode: str | None = None, config: dict | str | None = None, **kwargs) -> None:
        self.scene = WarehouseEnv(render_mode=render_mode, config=config, **kwargs)
        self.render_mode = render_mode
        self.possible_agents = list(self.scene.robot_names)
        self.agents: list[str] = []
        bounds = self.scene.safety_spec.input_bounds
        self._action_space = spaces.Box(bounds.lower[:2], bounds.upper[:2], dtype=np.float64)
        self._observation_space = spaces.Box(-np.inf, np.inf, shape=(self.scene.safety_spec.model.state_dim,), dtype=np.float64)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._views: dict[str, AgentView] = {}

    def observation_space(self, agent):
        return self._observation_space

    def action_space(self, agent):
        return self._action_space

    def state(self) -> np.ndarray:
        return self.scene.state

    def agent_env(self, agent: str) -> AgentView:
        """The decentralized single-robot view of ``agent`` (built once, live on the scene)."""
        if agent not in self._index:
            raise InvalidActionError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        if agent not in self._views:
            i = self._index[agent]
            ctrl = control_slice(i)
            self._views[agent] = AgentView(self.scene, i, range(ctrl.start, ctrl.stop), self.scene.robot_constraints[i])
        return self._views[agent]

    def _agent_infos(self, info: dict) -> dict:
        out = {}
        for agent in self.agents:
            i = self._index[agent]
            own = {k: info["constraints"][k] for k in self.scene.robot_constraints[i]}
            out[agent] = {
                "t": info["t"],
                "constraints": own,
                "cost": 1.0 if any(v < 0.0 for v in own.values()) else 0.0,
                "reached": info["reached"][i],
                "reach_time": info["reach_times"][i],
            }
        return out

    def reset(self, seed=None, options=None):
        obs, info = self.scene.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return {a: obs.copy() for a in self.agents}, self._agent_infos(info)

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise InvalidActionError(f"no action for agents {missing}")
        joint = np.zeros(self.scene.safety_spec.model.control_dim)
        for agent in self.agents:
            a = np.asarray(actions[agent], dtype=float)
            if a.shape != (2,) or not np.all(np.isfinite(a)):
                raise InvalidActionError(f"action of {agent} must be 2 finite numbers [ω, a], got {actions[agent]!r}")
            joint[control_slice(self._index[agent])] = a
        obs, _, terminated, truncated, info = self.scene.step(joint)
        agents = list(self.agents)
        infos = self._agent_infos(info)
        rewards = {a: float(self.scene.last_progress[self._index[a]]) for a in agents}
        terminations = {a: bool(terminated) for a in agents}
        truncations = {a: bool(truncated) for a in agents}
        observations = {a: obs.copy() for a in agents}
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self):
        return self.scene.render()

    def close(self):
        self.scene.close()


def parallel_env(**kwargs) -> WarehouseParallelEnv:
    """PettingZoo factory (registered as ``safe_envs/Warehouse-v0``)."""
    return WarehouseParallelEnv(**kwargs)
