"""Proportional tracking of the potential-well reference x*(t) (thesis §6.4.1.1).

    u⁰ = (k·(x* − x) − c·x) / (4 − x²),   saturated to 𝒰,

i.e. the input that makes the *controlled part* of ẋ equal k(x* − x) − c·x; the drift
x(e^{kx²} − 1) is not cancelled (the author's code: k = 2, c = ½; docs/consolidated.md §Parameters).
At the control singularities x = ±2 the input has no effect and u⁰ is set to 0.
"""

from __future__ import annotations

import numpy as np

from agents.base import Policy
from safe_envs.errors import ConfigError


class SinusoidTracker(Policy):
    """``act(x, t)``: the proportional law above on the env's ``reference(t)``."""

    def __init__(self, gain: float = 2.0, damping: float = 0.5) -> None:
        if not gain > 0 or damping < 0:
            raise ConfigError(f"tracking gain must be positive and damping non-negative, got {gain}, {damping}")
        self.gain, self.damping = float(gain), float(damping)

    def bind(self, env):
        super().bind(env)
        if not hasattr(self.env, "reference"):
            raise ConfigError(f"{type(self.env).__name__} publishes no reference(t) to track")
        return self

    def act(self, x, t):
        x0 = float(np.asarray(x)[0])
        g = float(self.env.safety_spec.model.g(np.array([x0]))[0, 0])
        u = 0.0 if abs(g) < 1e-9 else (self.gain * (self.env.reference(t) - x0) - self.damping * x0) / g
        return self.env.safety_spec.input_bounds.clip(np.array([u]))
