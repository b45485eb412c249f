"""Safety specifications: named constraint functions h_i(t, x) with exact derivatives.

A scenario publishes one :class:`SafetySpec`: the known model, the constraints whose zero
super-level sets are the safe sets (thesis (2.2)), and the input bounds 𝒰. Filters read it; they
never read the plant's hidden truth.

All functions are batched over a leading axis: ``x`` of shape ``(..., n)`` gives ``value`` of
shape ``(...)``, ``grad`` ``(..., n)``, ``hessian`` ``(..., n, n)``. ``t`` is a float.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from safe_envs.codegen import SourceBuilder, SourceContext, publishes
from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.errors import MissingModelTermError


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
        several times faster than a call; see :mod:`safe_envs.codegen` for ``code``. Structural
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
        # 2-element arrays cost more than the arithmetic (QP_SOLVERS.md §6)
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
        dx = f"({x[self._i]} - {c(self._cx)})"
        dy = f"({x[self._j]} - {c(self._cy)})"
        grad = ["0.0"] * len(x)
        grad[self._i] = f"{c(2.0 * self._kx)} * {dx}"
        grad[self._j] = f"{c(2.0 * self._ky)} * {dy}"
        return f"{dx} * {dx} * {c(self._kx)} + {dy} * {dy} * {c(self._ky)} - 1.0", grad, "0.0"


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
        offsets = [f"({xi} - {c(gi)})" for xi, gi in zip(x[self._block], self.goal.tolist())]
        grad = ["0.0"] * len(x)
        grad[self._block] = [f"{c(2.0 * self.gain)} * {d}" for d in offsets]
        return f"{c(self.gain)} * ({' + '.join(f'{d} * {d}' for d in offsets)})", grad, "0.0"


@dataclass(frozen=True)
class InputBounds:
    """Box input constraint set 𝒰 = {u : lower ≤ u ≤ upper} (thesis (3.60b))."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=float)
        hi = np.asarray(self.upper, dtype=float)
        if lo.shape != hi.shape or lo.ndim != 1 or np.any(lo > hi):
            raise ValueError(f"input bounds must be 1-D arrays with lower ≤ upper, got {lo} and {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @classmethod
    def symmetric(cls, limit) -> "InputBounds":
        limit = np.atleast_1d(np.asarray(limit, dtype=float))
        return cls(-limit, limit)

    def clip(self, u: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(u, self.lower), self.upper)


@dataclass(frozen=True)
class SafetySpec:
    """What a scenario publishes to its safety filters: known model, constraints, input bounds."""

    model: ControlAffineModel
    constraints: tuple[Constraint, ...]
    input_bounds: InputBounds
    #: optional goal Lyapunov function for CLF rows (thesis (3.60d)); not a safety constraint
    lyapunov: ScalarFunction | None = None
    #: box Θ of admissible parameters θ (thesis (3.3)), when the model has a regressor
    parameter_bounds: InputBounds | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = [c.name for c in self.constraints]
        if len(set(names)) != len(names):
            raise ValueError(f"constraint names must be unique, got {names}")
        object.__setattr__(self, "_values", self._compile_values())

    def _compile_values(self):
        """values(t, x) generated once: constraints with an :meth:`~ScalarFunction.expression`
        inlined (the same floating-point operations as their ``value``), the others called."""
        src = SourceBuilder()
        xs = [f"x{i}" for i in range(self.model.state_dim)]
        entries, inlined = [], False
        for k, c in enumerate(self.constraints):
            terms = c.expression(xs, src) if publishes(c, "expression", "value") else None
            inlined |= terms is not None
            value = terms[0] if terms is not None else f"float({src.bind(f'value_{k}', c.value)}(t, x))"
            entries.append(f"{c.name!r}: {value}")
        if inlined:
            src.add(f"{', '.join(xs)}, = x.tolist()")
        src.add(f"return {{{', '.join(entries)}}}")
        return src.compile(src.function("values(t, x)"), "values", "<compiled constraint values>")

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        del state["_values"]  # generated code is rebuilt, not pickled
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        object.__setattr__(self, "_values", self._compile_values())

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.constraints)

    def constraint(self, name: str) -> Constraint:
        for c in self.constraints:
            if c.name == name:
                return c
        raise KeyError(f"no constraint named {name!r}; this spec has {list(self.names)}")

    def values(self, t: float, x: np.ndarray) -> dict[str, float]:
        """h_i(t, x) for every constraint, as plain floats (single, unbatched x).

        Every env step reports these (``info["constraints"]``), so they come from one generated
        function (:meth:`_compile_values`), equal to ``{c.name: float(c.value(t, x))}``.
        """
        return self._values(t, np.asarray(x, dtype=float))
