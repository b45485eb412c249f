"""Safety specifications: what a scenario publishes to its filters.

A scenario publishes one :class:`SafetySpec`: the known model, the constraints whose zero
super-level sets are the safe sets (thesis (2.2)), and the input bounds 𝒰. Filters read it; they
never read the plant's hidden truth.

All functions are batched over a leading axis: ``x`` of shape ``(..., n)`` gives ``value`` of
shape ``(...)``, ``grad`` ``(..., n)``, ``hessian`` ``(..., n, n)``. ``t`` is a float.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from safe_envs.constraints.base import Constraint, ScalarFunction
from safe_envs.expressions import SourceBuilder, publishes
from safe_envs.dynamics.model import ControlAffineModel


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
        # first: an expression may add lines of its own (``once``) that read the state; dropped if unread
        src.add(f"{', '.join(xs)}, = x.tolist()")
        entries = []
        for k, c in enumerate(self.constraints):
            terms = c.expression(xs, src) if publishes(c, "expression", "value") else None
            value = terms[0] if terms is not None else f"float({src.bind(f'value_{k}', c.value)}(t, x))"
            entries.append(f"{c.name!r}: {value}")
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
