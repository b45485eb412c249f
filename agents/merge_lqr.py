"""The highway-merge ego's nominal: the Appendix-A LQR law toward a target lane at a desired speed (§5.3.2).

The reference is the lane, not a point: q* = [x, y_lane, v_d, 0] (no error along x), so the
double-integrator LQR μ = −K(ζ − q*) drives y → y_lane, ẏ → 0 and ẋ → v_d = 30 m/s; the weights are
the author's merge prototype's, Q = 100·I₄, R = I₂ (docs/highway_merge.md §Nominal). The map to
(ω, a) and the saturation are :class:`~agents.bicycle_lqr.BicycleLQRTracker`'s (Appendix A).
"""

from __future__ import annotations

import numpy as np

from agents.bicycle_lqr import BicycleLQRTracker
from agents.lqr import double_integrator_lqr_gain


class MergeLQR(BicycleLQRTracker):
    """Appendix-A LQR lane keeping at speed ``speed`` in the lane centred at y = ``target_lane``."""

    def __init__(self, speed: float = 30.0, target_lane: float = 0.0, q: float = 100.0, r: float = 1.0, lr: float = 1.0) -> None:
        super().__init__(goal=[0.0, target_lane], speed=speed, r=r, lr=lr)
        self.target_lane = float(target_lane)
        self.q = float(q)

    def bind(self, env):
        super().bind(env)
        self.model.lr = float(self.env.config.get("lr", self.model.lr))
        self._gain = double_integrator_lqr_gain(self.q * np.eye(4), self.R)  # Q, R constant: one Riccati solve
        return self

    def reference(self, z: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q*, Q) = ([x, y_lane, v_d, 0], q·I₄)."""
        return np.array([z[0], self.target_lane, self.speed, 0.0]), self.q * np.eye(4)

    def desired_acceleration(self, z: np.ndarray, t: float) -> np.ndarray:
        q_star, _ = self.reference(z, t)
        return -self._gain @ (np.concatenate([z[:2], self.model.velocity(z)]) - q_star)
