"""Constraint and scalar-function types: h_i(t, x) with exact derivatives (thesis (2.2)).

All functions are batched over a leading axis: ``x`` of shape ``(..., n)`` gives ``value`` of
shape ``(...)``, ``grad`` ``(..., n)``, ``hessian`` ``(..., n, n)``. ``t`` is a float.
"""

from __future__ import annotations

import abc
from typing import Callable

import numpy as np

from safe_envs.errors import MissingModelTermError
from safe_envs.expressions import SourceContext


class ScalarFunction(abc.ABC):
    """A smooth scalar function φ(t, x) with exact derivatives (barrier or Lyapunov candidate)."""

    name: str = "function"
    #: whether φ depends on t explicitly (∂φ/∂t ≠ 0)
    time_varying: bool = False

    @abc.abstractmethod
    def value(self, t: float, x: np.ndarray) -> np.ndarray:
        """φ(t, x)."""

    @abc.abstractmethod
    def grad(self, t: float, x: np.ndarray) -> np.ndarray:
        """∂φ/∂x, shape ``(..., n)``."""

    def time_derivative(self, t: float, x: np.ndarray) -> np.ndarray:
        """∂φ/∂t (zero unless ``time_varying``)."""
        return np.zeros(np.shape(x)[:-1])

    def hessian(self, t: float, x: np.ndarray) -> np.ndarray:
        """∂²φ/∂x², shape ``(..., n, n)``; needed by the stochastic generator (5.3) and (6.36)."""
        raise MissingModelTermError(f"{type(self).__name__} ({self.name}) does not provide its Hessian")

    def evaluate(self, t: float, x: list[float]) -> tuple[float, list[float], float]:
        """(φ, ∂φ/∂x, ∂φ/∂t) at one state given as a list of floats.

        The compiled filter step calls this for functions without an :meth:`expression`; it goes
        through the array methods.
        """
        xa = np.asarray(x, dtype=float)
        dt = float(self.time_derivative(t, xa)) if self.time_varying else 0.0
        return float(self.value(t, xa)), self.grad(t, xa).tolist(), dt

    def expression(self, x: list[str], code: SourceContext) -> tuple[str, list[str], str] | None:
        """(φ, ∂φ/∂x, ∂φ/∂t) as Python source in the state variables named ``x`` (and ``t``), or None.

        The compiled filter step (:mod:`wrappers.compiled_step`) inlines these expressions, which is
        several times faster than a call; see :mod:`safe_envs.expressions` for ``code``. Structural
        zeros written as the literal ``"0.0"`` are folded away. None (the default): the compiled
        step calls :meth:`evaluate`. The test suite checks both agree.
        """
        return None


class Constraint(ScalarFunction):
    """A safety constraint h(t, x) ≥ 0 (thesis (2.2)); ``relative_degree`` is w.r.t. the input."""

    relative_degree: int = 1


class FunctionConstraint(Constraint):
    """A constraint assembled from callables — the quickest way to state a new h(t, x)."""

    def __init__(
        self,
        name: str,
        value: Callable[[float, np.ndarray], np.ndarray],
        grad: Callable[[float, np.ndarray], np.ndarray],
        time_derivative: Callable[[float, np.ndarray], np.ndarray] | None = None,
        hessian: Callable[[float, np.ndarray], np.ndarray] | None = None,
        relative_degree: int = 1,
    ) -> None:
        self.name = name
        self._value, self._grad = value, grad
        self._dt, self._hess = time_derivative, hessian
        self.time_varying = time_derivative is not None
        self.relative_degree = relative_degree

    def value(self, t, x):
        return self._value(t, x)

    def grad(self, t, x):
        return self._grad(t, x)

    def time_derivative(self, t, x):
        return super().time_derivative(t, x) if self._dt is None else self._dt(t, x)

    def hessian(self, t, x):
        return super().hessian(t, x) if self._hess is None else self._hess(t, x)
