"""The warehouse robots' nominal policy (thesis §6.4.2.1): Appendix-A LQR goal seeking per robot.

Each robot runs the Appendix-A LQR of :class:`agents.bicycle_lqr.BicycleLQRTracker` towards its
goal with the warehouse gains (docs/warehouse.md §Nominal): v_d = 0.5·min(1, ‖p − p_g‖/2) along the
bearing to the goal, Q = min(1/(0.01 + ‖e‖²), 1)·I₄, R = I₂, the Appendix-A map for v > 0.1 (else
ω = 0, a = ±‖μ‖ by whether μ points ahead), and once within ``complete_radius`` of the goal the
position error is zeroed (the robot brakes and holds).

The non-responsive agents' laws are part of the plant: :mod:`safe_envs.scenarios.warehouse_traffic`.
"""

from __future__ import annotations

import numpy as np

from agents.base import Policy
from agents.bicycle_lqr import BicycleLQRTracker
from safe_envs.dynamics.multi_bicycle import agent_slice, control_slice
from safe_envs.errors import ConfigError
from safe_envs.scenarios.warehouse_traffic import double_integrator_gain


class _GoalHoldingTracker(BicycleLQRTracker):
    """Appendix-A tracking that, within ``complete_radius`` of the goal, targets rest where it is."""

    def __init__(self, complete_radius: float, **kwargs) -> None:
        super().__init__(**kwargs)
        if not np.allclose(self.R, self.R[0, 0] * np.eye(2)):
            raise ConfigError("warehouse-lqr takes a scalar r (R = r·I₂)")
        self.complete_radius = float(complete_radius)

    def desired_acceleration(self, z, t):
        """μ = −K(ζ − q*) with the closed-form gain of Q = qI₄, R = rI₂ (same K as the CARE, faster)."""
        q_star, Q = self.reference(z, t)
        kp, kv = double_integrator_gain(float(Q[0, 0]), float(self.R[0, 0]))
        e = np.concatenate([z[:2], self.model.velocity(z)]) - q_star
        return -(kp * e[:2] + kv * e[2:])

    def reference(self, z, t):
        q_star, Q = super().reference(z, t)
        if np.hypot(*(z[:2] - self._goal)) < self.complete_radius:
            q_star = np.array([z[0], z[1], 0.0, 0.0])
        return q_star, Q


class WarehouseRobotsLQR(Policy):
    """The three robots' nominal controls u = [ω_0, a_0, ω_1, a_1, ω_2, a_2] (one tracker per robot)."""

    def __init__(
        self,
        speed: float = 0.5,
        slow_down_distance: float = 2.0,
        q_gain: float = 1.0,
        q_max: float = 1.0,
        r: float = 1.0,
        low_speed_eps: float = 0.1,
        signed_low_speed: bool = True,
        complete_radius: float = 0.25,
    ) -> None:
        self.options = dict(
            speed=speed, slow_down_distance=slow_down_distance, q_gain=q_gain, q_max=q_max, r=r,
            low_speed_eps=low_speed_eps, signed_low_speed=signed_low_speed, complete_radius=complete_radius,
        )

    def bind(self, env):
        super().bind(env)
        if not hasattr(self.env, "goals") or not hasattr(self.env, "n_robots"):
            raise ConfigError(f"warehouse-lqr needs the warehouse env (robot goals), got {type(self.env).__name__}")
        lr = float(self.env.config["lr"])
        self.trackers = [
            _GoalHoldingTracker(goal=goal, agent_slice=agent_slice(i), control_slice=control_slice(i), lr=lr, **self.options).bind(env)
            for i, goal in enumerate(self.env.goals)
        ]
        return self

    def act(self, x, t):
        return np.concatenate([tr.act(x, t) for tr in self.trackers])
