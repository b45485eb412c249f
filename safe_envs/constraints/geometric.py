"""Geometric constraints and goal functions: ellipse exteriors (3.59) and quadratic forms (the CLF of §3.4.1.2)."""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.base import Constraint, ScalarFunction
from safe_envs.expressions import difference, product, shared


class EllipseExterior(Constraint):
    """Outside an axis-aligned ellipse (thesis (3.59)):

        h(x) = ((p₁ − c₁)/a₁)² + ((p₂ − c₂)/a₂)² − 1,

    where ``p = x[indices]`` is the position. A disc of radius r is ``semi_axes=(r, r)``.
    """

    def __init__(self, name: str, center, semi_axes, indices=(0, 1)) -> None:
        self.name = name
        self.center = np.asarray(center, dtype=float)
        self.inv_sq = 1.0 / np.asarray(semi_axes, dtype=float) ** 2
        self.indices = tuple(indices)
        if len(self.indices) != 2 or self.center.shape != (2,) or self.inv_sq.shape != (2,):
            raise ValueError("EllipseExterior is planar: two indices, a 2-D center and two semi-axes")
        # plain floats: single-state evaluation is on the filter's hot path, where numpy calls on
        # 2-element arrays cost more than the arithmetic (docs/sources.md §Q6)
        self._i, self._j = self.indices
        self._cx, self._cy = float(self.center[0]), float(self.center[1])
        self._kx, self._ky = float(self.inv_sq[0]), float(self.inv_sq[1])

    def value(self, t, x):
        x = np.asarray(x)
        dx, dy = x[..., self._i] - self._cx, x[..., self._j] - self._cy
        return dx * dx * self._kx + dy * dy * self._ky - 1.0

    def grad(self, t, x):
        x = np.asarray(x)
        out = np.zeros(x.shape)
        out[..., self._i] = 2.0 * self._kx * (x[..., self._i] - self._cx)
        out[..., self._j] = 2.0 * self._ky * (x[..., self._j] - self._cy)
        return out

    def hessian(self, t, x):
        x = np.asarray(x)
        out = np.zeros(x.shape + x.shape[-1:])
        out[..., self._i, self._i] = 2.0 * self._kx
        out[..., self._j, self._j] = 2.0 * self._ky
        return out

    def expression(self, x, code):
        c = code.constant
        # each offset is read three times (twice in φ, once in ∂φ/∂x): one variable per step, and
        # no subtraction at all for a centre coordinate +0.0 (docstring of safe_envs.expressions)
        dx = shared(code, ("offset", x[self._i], self._cx), difference(x[self._i], c(self._cx)))
        dy = shared(code, ("offset", x[self._j], self._cy), difference(x[self._j], c(self._cy)))
        grad = ["0.0"] * len(x)
        # 2k·(x − c) is the same for every ellipse with that centre coordinate and axis (shoot-the-gap's
        # two obstacles share x_c = 1, a = 1): computed once per step
        grad[self._i] = shared(code, ("offset-slope", x[self._i], self._cx, self._kx), product(c(2.0 * self._kx), dx))
        grad[self._j] = shared(code, ("offset-slope", x[self._j], self._cy, self._ky), product(c(2.0 * self._ky), dy))
        sx = shared(code, ("offset-square", x[self._i], self._cx), f"{dx} * {dx}")
        sy = shared(code, ("offset-square", x[self._j], self._cy), f"{dy} * {dy}")
        return f"{product(sx, c(self._kx))} + {product(sy, c(self._ky))} - 1.0", grad, "0.0"


class QuadraticForm(ScalarFunction):
    """φ(x) = k·‖x[i:j] − x_goal‖² over a contiguous block of the state — the CLF V(z) = K_V(x² + y²)
    of §3.4.1.2 and similar."""

    def __init__(self, name: str, goal, gain: float = 1.0, start: int = 0) -> None:
        self.name = name
        self.goal = np.asarray(goal, dtype=float)
        self.gain = float(gain)
        self._block = slice(start, start + self.goal.shape[0])

    def value(self, t, x):
        d = np.asarray(x)[..., self._block] - self.goal
        return self.gain * (d * d).sum(axis=-1)

    def grad(self, t, x):
        x = np.asarray(x)
        out = np.zeros(x.shape)
        out[..., self._block] = 2.0 * self.gain * (x[..., self._block] - self.goal)
        return out

    def hessian(self, t, x):
        x = np.asarray(x)
        out = np.zeros(x.shape + x.shape[-1:])
        for i in range(self._block.start, self._block.stop):
            out[..., i, i] = 2.0 * self.gain
        return out

    def expression(self, x, code):
        c = code.constant
        # each offset is read three times: one variable per step (none for a goal coordinate +0.0)
        offsets = [shared(code, ("offset", xi, gi), difference(xi, c(gi))) for xi, gi in zip(x[self._block], self.goal.tolist())]
        grad = ["0.0"] * len(x)
        grad[self._block] = [product(c(2.0 * self.gain), d) for d in offsets]
        return product(c(self.gain), f"({' + '.join(f'{d} * {d}' for d in offsets)})"), grad, "0.0"
