"""The LQR-based tracking law of thesis Appendix A for the dynamic bicycle (2.8).

With ζ = [x, y, ẋ, ẏ] (ẋ, ẏ from the drift f(z), so including β) and a desired
q* = [x*, y*, ẋ*, ẏ*], a planar double-integrator LQR gives μ = −K(ζ − q*); then

    [ω⁰, a⁰]ᵀ = S⁻¹ [μ_x + ẏψ̇,  μ_y − ẋψ̇]ᵀ,   ψ̇ = v tan β / l_r

(the thesis prints ψ where ψ̇ is meant; docs/sources.md §10). S is invertible iff v ≠ 0; for
|v| < ε the law assigns ω⁰ = 0 and a⁰ = ‖μ‖ (thesis) — or ±‖μ‖ by whether μ points ahead
(``signed_low_speed``, the author's code). The output is saturated to the input bounds.

The reference comes from :meth:`BicycleLQRTracker.reference`, which subclasses override; the
default seeks a fixed goal with the author's speed schedule v_d = v̄·min(1, ‖p − p_g‖/d) along
the bearing to the goal and the state-dependent weight Q = min(q/(0.01 + ‖e‖²), q_max)·I₄
(docs/sources.md §10).
"""

from __future__ import annotations

import numpy as np

from agents.base import Policy
from agents.lqr import double_integrator_lqr_gain
from safe_envs.dynamics.bicycle import DynamicBicycle


def appendix_a_map(model: DynamicBicycle, z: np.ndarray, mu: np.ndarray, eps: float, signed_low_speed: bool) -> np.ndarray:
    """Map a desired c.g. acceleration μ = (ẍ, ÿ) to (ω, a) (Appendix A; :meth:`DynamicBicycle.input_for_acceleration`)."""
    return np.array(model.input_for_acceleration(np.asarray(z, dtype=float).tolist(), float(mu[0]), float(mu[1]), eps, signed_low_speed))


class BicycleLQRTracker(Policy):
    """Appendix-A LQR tracking for one bicycle (state slice ``agent_slice`` of the env state)."""

    def __init__(
        self,
        goal=None,
        speed: float = 0.5,
        slow_down_distance: float = 2.0,
        q_gain: float = 1.0,
        q_max: float = 1.0,
        r: float | list = 1.0,
        low_speed_eps: float = 0.1,
        signed_low_speed: bool = True,
        agent_slice: slice = slice(0, 5),
        control_slice: slice = slice(0, 2),
        lr: float = 1.0,
    ) -> None:
        self._goal = None if goal is None else np.asarray(goal, dtype=float)
        self.speed, self.slow_down_distance = float(speed), float(slow_down_distance)
        self.q_gain, self.q_max = float(q_gain), float(q_max)
        self.R = np.diag(np.broadcast_to(np.asarray(r, dtype=float), (2,)))
        self.eps, self.signed_low_speed = float(low_speed_eps), bool(signed_low_speed)
        self.agent_slice, self.control_slice = agent_slice, control_slice
        self.model = DynamicBicycle(lr)

    def bind(self, env):
        super().bind(env)
        if self._goal is None:
            self._goal = np.asarray(self.env.goal, dtype=float)
        bounds = self.env.safety_spec.input_bounds
        self._u_lo, self._u_hi = bounds.lower[self.control_slice], bounds.upper[self.control_slice]
        return self

    def reference(self, z: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q*, Q) for the goal-seeking reference of docs/sources.md §10."""
        e = z[:2] - self._goal
        dist = float(np.hypot(e[0], e[1]))
        bearing = np.arctan2(-e[1], -e[0])
        v_d = self.speed * min(1.0, dist / self.slow_down_distance)
        q_star = np.array([self._goal[0], self._goal[1], v_d * np.cos(bearing), v_d * np.sin(bearing)])
        Q = min(self.q_gain / (0.01 + dist**2), self.q_max) * np.eye(4)
        return q_star, Q

    def desired_acceleration(self, z: np.ndarray, t: float) -> np.ndarray:
        q_star, Q = self.reference(z, t)
        K = double_integrator_lqr_gain(Q, self.R)
        zeta = np.concatenate([z[:2], self.model.velocity(z)])
        return -K @ (zeta - q_star)

    def act(self, x, t):
        z = np.asarray(x, dtype=float)[self.agent_slice]
        u = appendix_a_map(self.model, z, self.desired_acceleration(z, t), self.eps, self.signed_low_speed)
        return np.minimum(np.maximum(u, self._u_lo), self._u_hi)
