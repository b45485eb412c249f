"""A point mass among static circular obstacles: the disc exterior and its future-focused form.

* :class:`CircleExterior` — h(z) = (x − c_x)² + (y − c_y)² − R² (thesis §4.4.2), relative degree 2
  in the accelerations of a double integrator z = [x, y, v_x, v_y].
* :class:`FutureFocusedCircle` — the FF-CBF of Chapter 2 (2.17)–(2.19) for a static obstacle: with
  ξ = p − c and ν = ṗ (the obstacle does not move), h_τ̂ = ‖ξ + ν τ̂‖² − R², τ̂ the smoothly
  saturated time of closest approach (2.18). It depends on the velocity, so it has relative degree 1
  in the accelerations — the "forms of the FF-CBF" the thesis uses for h₁, h₂ in §4.4.2.

The FF kernel is :func:`safe_envs.constraints.future_focused.future_focused_terms` (a pair of
planar bodies with the second one fixed at c).
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.constraints.future_focused import Horizon, ff_components, future_focused_terms
from safe_envs.errors import ConfigError


class CircleExterior(Constraint):
    """h(z) = ‖p − c‖² − R² with p = z[position]; ṗ = z[velocity] (thesis §4.4.2)."""

    relative_degree = 2

    def __init__(self, name: str, center, radius: float, position=(0, 1), velocity=(2, 3)) -> None:
        self.name = name
        self.center = np.asarray(center, dtype=float)
        self.radius = float(radius)
        if self.center.shape != (2,) or not self.radius > 0:
            raise ConfigError(f"{name}: a circle needs a 2-D center and a positive radius, got {center}, {radius}")
        self.position, self.velocity = tuple(position), tuple(velocity)

    def relative_position(self, x: np.ndarray) -> np.ndarray:
        """ξ = p − c, shape (..., 2)."""
        return np.asarray(x, dtype=float)[..., list(self.position)] - self.center

    def relative_velocity(self, x: np.ndarray) -> np.ndarray:
        """ν = ṗ (the obstacle is static), shape (..., 2)."""
        return np.asarray(x, dtype=float)[..., list(self.velocity)]

    def value(self, t, x):
        xi = self.relative_position(x)
        return xi[..., 0] * xi[..., 0] + xi[..., 1] * xi[..., 1] - self.radius**2

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        out[..., list(self.position)] = 2.0 * self.relative_position(x)
        return out

    def hessian(self, t, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape + x.shape[-1:])
        for i in self.position:
            out[..., i, i] = 2.0
        return out

    def future_focused(self, horizon: Horizon = Horizon()) -> "FutureFocusedCircle":
        return FutureFocusedCircle(self, horizon)


class FutureFocusedCircle(Constraint):
    """h_τ̂(z) = ‖ξ + ν τ̂‖² − R² of (2.17) for the static circle ``base`` (ξ = p − c, ν = ṗ)."""

    relative_degree = 1

    def __init__(self, base: CircleExterior, horizon: Horizon = Horizon(), name: str | None = None) -> None:
        if not isinstance(base, CircleExterior):
            raise ConfigError(f"FutureFocusedCircle transforms a CircleExterior, got {type(base).__name__}")
        self.base, self.horizon = base, horizon
        self.name = name if name is not None else f"ff:{base.name}"

    def _terms(self, x):
        return future_focused_terms(self.base.relative_position(x), self.base.relative_velocity(x), self.base.radius, self.horizon)

    def value_and_grad(self, t: float, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(h_τ̂, ∂h_τ̂/∂z) at one state, on floats (the same kernel (2.17)–(2.19) as the array path)."""
        i, j = self.base.position
        k, l = self.base.velocity
        cx, cy = float(self.base.center[0]), float(self.base.center[1])
        h, h_xi, h_nu, *_ = ff_components(float(x[i]) - cx, float(x[j]) - cy, float(x[k]), float(x[l]), self.base.radius**2, self.horizon, math.tanh)
        grad = np.zeros(len(x))
        grad[i], grad[j], grad[k], grad[l] = h_xi[0], h_xi[1], h_nu[0], h_nu[1]
        return h, grad

    def value(self, t, x):
        return self._terms(x)[0]

    def grad(self, t, x):
        _, g_xi, g_nu, *_ = self._terms(x)
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        out[..., list(self.base.position)] = g_xi
        out[..., list(self.base.velocity)] = g_nu
        return out
