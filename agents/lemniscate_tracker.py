"""The nominal tracker of thesis §4.4.2: the quadrotor position loop of [213] on the double integrator.

The outer position loop of the quadrotor tracker is a PD law with feed-forward of the reference
acceleration; on the double integrator (4.55) it is the whole controller:

    u⁰ = p̈*(t) + k_d(ṗ*(t) − v) + k_p(p*(t) − p),   k_p = 1/t_c², k_d = 2ζ/t_c,

with damping ratio ζ = 1 and time constant t_c = 0.5 s (the author's quadrotor tracker,
docs/koopman.md §Parameters), saturated to the input bounds. It knows nothing of the wind.
"""

from __future__ import annotations

import numpy as np

from agents.base import Policy
from safe_envs.errors import ConfigError


class LemniscateTracker(Policy):
    """PD + feed-forward tracking of the env's ``reference(t)`` → (p*, ṗ*, p̈*)."""

    def __init__(self, time_constant: float = 0.5, damping: float = 1.0) -> None:
        if not (time_constant > 0 and damping > 0):
            raise ConfigError(f"time_constant and damping must be positive, got {time_constant}, {damping}")
        self.k_p = 1.0 / time_constant**2
        self.k_d = 2.0 * damping / time_constant

    def bind(self, env):
        super().bind(env)
        if not hasattr(self.env, "reference"):
            raise ConfigError(f"{type(self.env).__name__} has no reference trajectory for the lemniscate tracker")
        return self

    def act(self, x, t):
        p_ref, v_ref, a_ref = self.env.reference(t)
        x = np.asarray(x, dtype=float)
        u = a_ref + self.k_d * (v_ref - x[2:4]) + self.k_p * (p_ref - x[0:2])
        return self.env.safety_spec.input_bounds.clip(u)
