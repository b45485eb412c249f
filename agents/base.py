"""The nominal-policy protocol and the simplest policies.

A policy maps the state (or, for learned policies, the observation) and time to a *physical*
control u: ``act(x, t) -> u``. ``bind(env)`` gives it the scenario (goal, bounds, model) before an
episode; runners convert u to the env's action with ``env.unwrapped.control_to_action``.
"""

from __future__ import annotations

import abc

import numpy as np

from safe_envs.errors import ConfigError


class Policy(abc.ABC):
    """``act(x, t) -> u`` in physical units."""

    #: True for learned policies that act on the env's observation instead of the true state
    uses_observation: bool = False

    def bind(self, env) -> "Policy":
        """Attach to an env (reads its spec/config); returns self."""
        self.env = env.unwrapped
        return self

    def reset(self) -> None:
        """Clear internal state at the start of an episode."""

    @abc.abstractmethod
    def act(self, x: np.ndarray, t: float) -> np.ndarray:
        ...


class ZeroPolicy(Policy):
    """u = 0: the nominal input of minimum-norm CLF-CBF-QPs such as (3.60)."""

    def act(self, x, t):
        return np.zeros(self.env.safety_spec.model.control_dim)


class ProportionalGoalPolicy(Policy):
    """u = −k·(x[indices] − goal), saturated to the input bounds (single-integrator-like plants)."""

    def __init__(self, gain: float = 1.0, goal=None, indices=(0, 1)) -> None:
        if not gain > 0:
            raise ConfigError(f"gain must be positive, got {gain}")
        self.gain = float(gain)
        self._goal = None if goal is None else np.asarray(goal, dtype=float)
        self.indices = tuple(indices)

    def bind(self, env):
        super().bind(env)
        if self._goal is None:
            if not hasattr(self.env, "goal"):
                raise ConfigError(f"{type(self.env).__name__} has no goal; pass goal=...")
            self._goal = np.asarray(self.env.goal, dtype=float)
        if self.env.safety_spec.model.control_dim != len(self.indices):
            raise ConfigError("ProportionalGoalPolicy needs one control per goal coordinate")
        return self

    def act(self, x, t):
        u = -self.gain * (np.asarray(x)[list(self.indices)] - self._goal)
        return self.env.safety_spec.input_bounds.clip(u)
