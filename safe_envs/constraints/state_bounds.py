"""Bounds on one state coordinate as constraints: one-sided limits and symmetric squared limits.

* :class:`UpperLimit` — h(x) = s·(c − x_k)                 (the 1-D study's h₁ = 2 − x, §6.4.1.1)
* :class:`LowerLimit` — h(x) = s·(x_k − c)                 (h₂ = x + 2)
* :class:`SquaredLimit` — h(x) = s·(B² − x_k²)             (speed h₆ = S² − v², slip h₇ = B² − β², §6.4.1.2)

``s > 0`` is a scale that leaves the safe set unchanged (the author's reach-avoid code uses s = 5
for h₆, h₇: docs/consolidated.md §Parameters).
"""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.errors import ConfigError
from safe_envs.expressions import SourceContext


class _CoordinateConstraint(Constraint):
    def __init__(self, name: str, index: int, limit: float, scale: float = 1.0, relative_degree: int = 1) -> None:
        if not scale > 0:
            raise ConfigError(f"{name}: scale must be positive, got {scale}")
        self.name, self.index, self.limit, self.scale = name, int(index), float(limit), float(scale)
        self.relative_degree = int(relative_degree)

    def _unit(self, x, slope):
        out = np.zeros(np.shape(x))
        out[..., self.index] = slope
        return out

    def hessian(self, t, x):
        return np.zeros(np.shape(x) + np.shape(x)[-1:])

    def _scaled(self, inner: str, code: SourceContext) -> str:
        """s·(inner) as source; s = 1 is folded away (1.0·y = y exactly)."""
        return f"({inner})" if self.scale == 1.0 else f"{code.constant(self.scale)} * ({inner})"

    def _unit_expression(self, n: int, slope: str) -> list[str]:
        grad = ["0.0"] * n
        grad[self.index] = slope
        return grad


class UpperLimit(_CoordinateConstraint):
    """h(x) = s·(c − x_k) ≥ 0."""

    def value(self, t, x):
        return self.scale * (self.limit - np.asarray(x)[..., self.index])

    def grad(self, t, x):
        return self._unit(x, -self.scale)

    def expression(self, x, code):
        """s·(c − x_k), the same float operations as :meth:`value`; ∂h/∂x_k = −s."""
        value = self._scaled(f"{code.constant(self.limit)} - {x[self.index]}", code)
        return value, self._unit_expression(len(x), code.constant(-self.scale)), "0.0"


class LowerLimit(_CoordinateConstraint):
    """h(x) = s·(x_k − c) ≥ 0."""

    def value(self, t, x):
        return self.scale * (np.asarray(x)[..., self.index] - self.limit)

    def grad(self, t, x):
        return self._unit(x, self.scale)

    def expression(self, x, code):
        """s·(x_k − c), the same float operations as :meth:`value`; ∂h/∂x_k = s."""
        value = self._scaled(f"{x[self.index]} - {code.constant(self.limit)}", code)
        return value, self._unit_expression(len(x), code.constant(self.scale)), "0.0"


class SquaredLimit(_CoordinateConstraint):
    """h(x) = s·(B² − x_k²) ≥ 0, i.e. |x_k| ≤ B."""

    def value(self, t, x):
        return self.scale * (self.limit**2 - np.asarray(x)[..., self.index] ** 2)

    def grad(self, t, x):
        return self._unit(x, -2.0 * self.scale * np.asarray(x)[..., self.index])

    def hessian(self, t, x):
        out = np.zeros(np.shape(x) + np.shape(x)[-1:])
        out[..., self.index, self.index] = -2.0 * self.scale
        return out

    def expression(self, x, code):
        """s·(B² − x_k²) and ∂h/∂x_k = −2s·x_k, the same float operations as :meth:`value`, :meth:`grad`
        (x_k² as x_k·x_k: ``x[..., k]`` is a 0-d array there, whose ``** 2`` is numpy's square)."""
        xk = x[self.index]
        value = self._scaled(f"{code.constant(self.limit**2)} - {xk} * {xk}", code)
        return value, self._unit_expression(len(x), f"{code.constant(-2.0 * self.scale)} * {xk}"), "0.0"
