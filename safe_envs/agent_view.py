"""One agent's decentralized view of a multi-agent scene: what its own safety filter is built on.

A PettingZoo scene (the intersection, the warehouse) hands every agent's filter an ``AgentView``:
the joint model with only the constraints that involve the agent, filter facts whose QP decides
only the agent's controls (thesis (2.7)), and the live state and time of the scene. It never steps
or resets; the parallel env does.
"""

from __future__ import annotations

import copy
from typing import Sequence

import gymnasium as gym
import numpy as np

from safe_envs.spec import SafetySpec


class AgentView(gym.Env):
    """Agent ``index``'s view of ``scene`` over ``constraint_names``, deciding ``control_indices``."""

    def __init__(self, scene, index: int, control_indices: Sequence[int], constraint_names: Sequence[str]) -> None:
        self.scene = scene
        self.index = int(index)
        self.control_indices = [int(i) for i in control_indices]
        names = set(constraint_names)
        spec = scene.safety_spec
        self.safety_spec = SafetySpec(
            model=spec.model,
            constraints=tuple(c for c in spec.constraints if c.name in names),
            input_bounds=spec.input_bounds,
            metadata={**spec.metadata, "agent": self.index, "controls": self.control_indices},
        )
        self.config = copy.deepcopy(scene.config)
        #: the decentralized QP (2.7) decides only the agent's controls
        self.filter_facts = copy.deepcopy(scene.filter_facts)
        self.filter_facts.setdefault("qp", {})["free_controls"] = list(self.control_indices)
        self.dt = scene.dt
        self.action_space = scene.action_space
        self.observation_space = scene.observation_space

    @property
    def state(self) -> np.ndarray:
        return self.scene.state

    @property
    def t(self) -> float:
        return self.scene.t

    @property
    def state_derivative(self):
        return self.scene.state_derivative

    def check_action(self, action):
        return self.scene.check_action(action)

    def action_to_control(self, action):
        return self.scene.action_to_control(action)

    def control_to_action(self, u):
        return self.scene.control_to_action(u)

    def reset(self, *, seed=None, options=None):
        raise RuntimeError("an AgentView does not reset: reset the ParallelEnv it belongs to")

    def step(self, action):
        raise RuntimeError("an AgentView does not step: step the ParallelEnv it belongs to")
