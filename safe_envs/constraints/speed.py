"""Per-agent speed constraints on a speed entry v = x[index] of the state (thesis (2.9)).

* :class:`SpeedEnvelope` — the thesis's h_s = (v_max − v)·v ≥ 0 (2.9): speed limit and no reversing
  in one function.
* :class:`SpeedLimit` — h = v_max − v, and :class:`NoReverse` — h = v: the author's code's two
  linear CBFs instead of the product (docs/sources.md §2.4, §11 #8).

All are relative degree 1 in the acceleration (v̇ = a).
"""

from __future__ import annotations

import abc

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.constraints import Constraint


class _SpeedConstraint(Constraint):
    relative_degree = 1

    def __init__(self, name: str, index: int, v_max: float | None = None) -> None:
        self.name = name
        self.index = int(index)
        if v_max is not None and not float(v_max) > 0:
            raise ConfigError(f"{name}: v_max must be positive, got {v_max}")
        self.v_max = None if v_max is None else float(v_max)

    def _speed(self, x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:  # one state: a float (numpy scalar arithmetic costs more than the formula)
            return float(x[self.index])
        return x[..., self.index]

    def _unit(self, x, slope):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        out[..., self.index] = slope
        return out

    @abc.abstractmethod
    def value_and_slope(self, t, x: list[float]) -> tuple[float, float]:
        """(h, ∂h/∂v) at one state given as floats, the same numbers as :meth:`value` and :meth:`grad`
        (whose only non-zero entry is ∂h/∂v, at ``index``)."""

    def evaluate(self, t, x):
        h, slope = self.value_and_slope(t, x)
        grad = [0.0] * len(x)
        grad[self.index] = slope
        return h, grad, 0.0

    def _grad_source(self, x, slope: str) -> list[str]:
        grad = ["0.0"] * len(x)
        grad[self.index] = slope
        return grad

    @staticmethod
    def _out(h):
        return np.float64(h) if isinstance(h, float) else h

    def hessian(self, t, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape + x.shape[-1:])
        out[..., self.index, self.index] = self._curvature
        return out

    _curvature = 0.0


class SpeedEnvelope(_SpeedConstraint):
    """h_s = (v_max − v)·v (thesis (2.9)); ∂h/∂v = v_max − 2v."""

    _curvature = -2.0

    def __init__(self, name: str, index: int, v_max: float) -> None:
        super().__init__(name, index, v_max)

    def value(self, t, x):
        v = self._speed(x)
        return self._out((self.v_max - v) * v)

    def grad(self, t, x):
        return self._unit(x, self.v_max - 2.0 * self._speed(x))

    def value_and_slope(self, t, x):
        v = float(x[self.index])
        return (self.v_max - v) * v, self.v_max - 2.0 * v

    def expression(self, x, code):
        v, vm = x[self.index], code.constant(self.v_max)
        return f"({vm} - {v}) * {v}", self._grad_source(x, f"{vm} - 2.0 * {v}"), "0.0"


class SpeedLimit(_SpeedConstraint):
    """h = v_max − v (author's code, docs/sources.md §2.4)."""

    def __init__(self, name: str, index: int, v_max: float) -> None:
        super().__init__(name, index, v_max)

    def value(self, t, x):
        return self._out(self.v_max - self._speed(x))

    def grad(self, t, x):
        return self._unit(x, -1.0)

    def value_and_slope(self, t, x):
        return self.v_max - float(x[self.index]), -1.0

    def expression(self, x, code):
        return f"{code.constant(self.v_max)} - {x[self.index]}", self._grad_source(x, "-1.0"), "0.0"


class NoReverse(_SpeedConstraint):
    """h = v (author's code, docs/sources.md §2.4)."""

    def value(self, t, x):
        v = self._speed(x)
        return np.float64(v) if isinstance(v, float) else v.copy()

    def grad(self, t, x):
        return self._unit(x, 1.0)

    def value_and_slope(self, t, x):
        return float(x[self.index]), 1.0

    def expression(self, x, code):
        return x[self.index], self._grad_source(x, "1.0"), "0.0"  # φ = v itself (1.0·v is v, bit for bit)
