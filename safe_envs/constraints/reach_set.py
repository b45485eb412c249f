"""Disk exteriors and the shrinking reach set of the bicycle reach-avoid study (thesis §6.4.1.2).

* :class:`DiskExterior` — h(x) = s·((p_x − c_x)² + (p_y − c_y)² − R²)              (obstacles h₁…h₅)
* :class:`ShrinkingReachSet` — h(t, x) = R_g² + R_i²·ρ(t) − (p_x − x_g)² − (p_y − y_g)²      (h₈)
  with ρ(t) = (1 − t/T)² (thesis) or ρ(t) = 1 − t/T (the author's code, ``shrink="linear"``),
  held at ρ(T) = 0 for t ≥ T so the set stays the goal disk after the deadline.

The reach set is time-varying, so besides ∂h/∂t it provides the second-order time terms
``time_grad`` (∂²h/∂t∂x = 0) and ``second_time_derivative`` (∂²h/∂t²) that the C-CBF weight
adaptation (6.36) differentiates.
"""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.errors import ConfigError

SHRINK_LAWS = ("quadratic", "linear")


class _PlanarDistance(Constraint):
    relative_degree = 2

    def __init__(self, name: str, center, indices=(0, 1)) -> None:
        self.name = name
        self.center = np.asarray(center, dtype=float)
        self.i, self.j = (int(k) for k in indices)
        if self.center.shape != (2,):
            raise ConfigError(f"{name}: center must be a 2-vector, got {center}")

    def _offsets(self, x):
        x = np.asarray(x)
        return x[..., self.i] - self.center[0], x[..., self.j] - self.center[1]

    def _distance_grad(self, x, scale):
        dx, dy = self._offsets(x)
        out = np.zeros(np.shape(x))
        out[..., self.i], out[..., self.j] = 2.0 * scale * dx, 2.0 * scale * dy
        return out

    def _distance_hessian(self, x, scale):
        out = np.zeros(np.shape(x) + np.shape(x)[-1:])
        out[..., self.i, self.i] = out[..., self.j, self.j] = 2.0 * scale
        return out


class DiskExterior(_PlanarDistance):
    """Outside a disk: h(x) = s·(‖p − c‖² − R²) (thesis §6.4.1.2 h₁…h₅; s scales, the set is unchanged)."""

    def __init__(self, name: str, center, radius: float, scale: float = 1.0, indices=(0, 1)) -> None:
        super().__init__(name, center, indices)
        if not (radius > 0 and scale > 0):
            raise ConfigError(f"{name}: radius and scale must be positive, got {radius}, {scale}")
        self.radius, self.scale = float(radius), float(scale)

    def value(self, t, x):
        dx, dy = self._offsets(x)
        return self.scale * (dx * dx + dy * dy - self.radius**2)

    def grad(self, t, x):
        return self._distance_grad(x, self.scale)

    def hessian(self, t, x):
        return self._distance_hessian(x, self.scale)


class ShrinkingReachSet(_PlanarDistance):
    """h₈(t, x) = R_g² + R_i²·ρ(t) − ‖p − p_g‖² (thesis §6.4.1.2): reach the goal disk by t = T."""

    time_varying = True

    def __init__(self, name: str, goal, goal_radius: float, initial_radius: float, deadline: float,
                 shrink: str = "quadratic", indices=(0, 1)) -> None:
        super().__init__(name, goal, indices)
        if shrink not in SHRINK_LAWS:
            raise ConfigError(f"{name}: shrink must be one of {SHRINK_LAWS}, got {shrink!r}")
        if not (goal_radius > 0 and initial_radius > 0 and deadline > 0):
            raise ConfigError(f"{name}: radii and deadline must be positive")
        self.goal_radius, self.initial_radius, self.deadline, self.shrink = float(goal_radius), float(initial_radius), float(deadline), shrink

    def _rho(self, t: float) -> tuple[float, float, float]:
        """ρ(t), ρ'(t), ρ''(t)."""
        if t >= self.deadline:
            return 0.0, 0.0, 0.0
        s = 1.0 - t / self.deadline
        if self.shrink == "quadratic":
            return s * s, -2.0 * s / self.deadline, 2.0 / self.deadline**2
        return s, -1.0 / self.deadline, 0.0

    def value(self, t, x):
        dx, dy = self._offsets(x)
        return self.goal_radius**2 + self.initial_radius**2 * self._rho(t)[0] - dx * dx - dy * dy

    def grad(self, t, x):
        return self._distance_grad(x, -1.0)

    def hessian(self, t, x):
        return self._distance_hessian(x, -1.0)

    def time_derivative(self, t, x):
        return np.full(np.shape(x)[:-1], self.initial_radius**2 * self._rho(t)[1])

    def time_grad(self, t, x):
        """∂²h/∂t∂x = 0 (the shrinking term does not depend on x)."""
        return np.zeros(np.shape(x))

    def second_time_derivative(self, t, x):
        return np.full(np.shape(x)[:-1], self.initial_radius**2 * self._rho(t)[2])
