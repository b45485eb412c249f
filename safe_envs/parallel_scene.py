"""A multi-agent scene of bicycles as a PettingZoo ``ParallelEnv`` (the intersection, the warehouse).

The scene is a single-agent safe-envs env whose joint input stacks every agent's u_i = [ω_i, a_i]
(:mod:`safe_envs.dynamics.multi_bicycle`); this class runs it and splits it per agent. Every agent
observes the joint state (the decentralized controllers (2.7) and (6.46) need the others' states,
not their inputs) and acts in [−ω̄, ω̄] × [−ā, ā]. Per agent: reward = the scene's
``last_progress[i]`` over the step; info = its own constraints, ``cost`` (1.0 if any of them < 0),
``t`` and the scene-specific :meth:`SceneParallelEnv.agent_extras`. The episode ends for all agents
together.

:meth:`SceneParallelEnv.agent_env` gives the single-agent view a decentralized safety filter is
built on (``wrappers.make_filter(parallel_env, name)``): the joint model, only the agent's
constraints, its own controls as the QP's free controls (:class:`~safe_envs.agent_view.AgentView`).

A subclass names the scene class, its agents and each agent's constraints and extra info.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from safe_envs.agent_view import AgentView
from safe_envs.dynamics.multi_bicycle import control_slice
from safe_envs.errors import InvalidActionError


class SceneParallelEnv(ParallelEnv, abc.ABC):
    """Agents of a multi-bicycle scene; kwargs are the scene's (``config`` and overrides)."""

    scene_class: ClassVar[type]
    metadata: ClassVar[dict]

    def __init__(self, render_mode: str | None = None, config: dict | str | None = None, **kwargs) -> None:
        self.scene = self.scene_class(render_mode=render_mode, config=config, **kwargs)
        self.render_mode = render_mode
        self.possible_agents = self.agent_names()
        self.agents: list[str] = []
        bounds = self.scene.safety_spec.input_bounds
        self._action_space = spaces.Box(bounds.lower[:2], bounds.upper[:2], dtype=np.float64)
        self._observation_space = spaces.Box(-np.inf, np.inf, shape=(self.scene.safety_spec.model.state_dim,), dtype=np.float64)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._views: dict[str, AgentView] = {}

    @abc.abstractmethod
    def agent_names(self) -> list[str]:
        """The agents, in the order of their blocks in the joint state and input."""

    @abc.abstractmethod
    def agent_constraint_names(self, i: int) -> list[str]:
        """The constraints agent ``i`` belongs to (its own filter's rows)."""

    def agent_extras(self, info: dict, i: int) -> dict:
        """Scene-specific per-agent info entries, read from the scene's ``info``."""
        return {}

    def observation_space(self, agent):
        return self._observation_space

    def action_space(self, agent):
        return self._action_space

    def state(self) -> np.ndarray:
        return self.scene.state

    def agent_env(self, agent: str) -> AgentView:
        """The decentralized single-agent view of ``agent`` (built once, live on the scene)."""
        if agent not in self._index:
            raise InvalidActionError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        if agent not in self._views:
            i = self._index[agent]
            ctrl = control_slice(i)
            self._views[agent] = AgentView(self.scene, i, range(ctrl.start, ctrl.stop), self.agent_constraint_names(i))
        return self._views[agent]

    def _agent_infos(self, info: dict) -> dict:
        out = {}
        for agent in self.agents:
            i = self._index[agent]
            own = {k: info["constraints"][k] for k in self.agent_constraint_names(i)}
            out[agent] = {"t": info["t"], "constraints": own, "cost": 1.0 if any(v < 0.0 for v in own.values()) else 0.0}
            out[agent].update(self.agent_extras(info, i))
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
