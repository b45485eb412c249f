"""How a condition accounts for the parametric term Δ(x)θ of the known model (the φ of (3.60)).

Given c = ∂φ/∂x · Δ(x) (a row over the p parameters), a treatment returns the scalar added to the
Lie derivative L_f φ: the nominal value c·θ̂, or the worst case over the admissible box Θ
(lowest for a barrier, highest for a Lyapunov function) — the purely robust "BLR" treatment of
docs/sources.md §3.6. Adaptive treatments (Chapter 3 estimators) implement the same protocol.
"""

from __future__ import annotations

import abc

import numpy as np

from safe_envs.expressions import SourceContext, product
from wrappers.cbf.base import StepContext


class ParameterTreatment(abc.ABC):
    """Maps the parameter row c = ∂φ/∂x·Δ(x) to the term added to L_f φ."""

    @abc.abstractmethod
    def term(self, ctx: StepContext, c: np.ndarray, lower: bool) -> float:
        """``lower=True`` for a barrier (need a lower bound on ḣ), False for a Lyapunov function."""

    def terms(self, ctx: StepContext, C: np.ndarray, lower: bool) -> np.ndarray:
        """:meth:`term` of every row of C (k, p) at once; treatments override it with one vectorized pass."""
        return np.array([self.term(ctx, c, lower) for c in C], dtype=float)

    def expression(self, c: list[str], lower: bool, code: SourceContext) -> str | None:
        """:meth:`term` as a Python expression in the variables named ``c`` (for the compiled step).

        Entries of ``c`` that are the literal ``"0.0"`` contribute nothing and may be skipped; per-step
        state (an estimate, an error box) is read through ``code.once`` (:mod:`safe_envs.expressions`).
        None (the default): no compiled form, the filter keeps its general path.
        """
        return None


def box_extremum(c: list[str], lower_bounds: list[str], upper_bounds: list[str], lower: bool) -> str:
    """min (``lower``) or max of c·θ over the box [lower_bounds, upper_bounds], as source.

    Per component, min(cθ) over [a, b] (a ≤ b) is c·a for c > 0 and c·b otherwise; max the other way round.
    """
    terms = []
    for ci, a, b in zip(c, lower_bounds, upper_bounds):
        if ci == "0.0":
            continue
        pos, neg = (a, b) if lower else (b, a)
        # c·θ with θ = 1.0 folds to c; a 0.0 bound stays a product (c = +inf gives NaN, not 0.0)
        terms.append(f"({product(ci, pos)} if {ci} > 0.0 else {product(ci, neg)})")
    return " + ".join(terms) or "0.0"


class KnownParameters(ParameterTreatment):
    """Uses fixed parameter values θ̂ (the "nominal model" CLF-CBF-QP uses θ̂ = 0)."""

    def __init__(self, theta) -> None:
        self.theta = np.asarray(theta, dtype=float)

    def term(self, ctx, c, lower):
        return float(np.dot(c, self.theta))

    def terms(self, ctx, C, lower):
        return C @ self.theta

    def expression(self, c, lower, code):
        # a θ̂_k = 0 component stays a product, as in :meth:`term`'s np.dot: c_k = ±inf or NaN gives NaN
        # (the compiled step's finiteness check then hands the state to the general path) rather
        # than 0.0; only a structural zero c_k (the literal "0.0") is left out
        return " + ".join(product(ci, code.constant(th)) for ci, th in zip(c, self.theta.tolist()) if ci != "0.0") or "0.0"

    def __repr__(self) -> str:
        return f"KnownParameters({self.theta.tolist()})"


class WorstCaseParameters(ParameterTreatment):
    """min (barrier) or max (Lyapunov) of c·θ over the box θ ∈ [lower, upper] — evaluated per component."""

    def __init__(self, lower, upper) -> None:
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self._bounds = list(zip(self.lower.tolist(), self.upper.tolist()))

    def term(self, ctx, c, lower):
        # a handful of parameters: plain floats beat numpy's per-call overhead here
        pick = min if lower else max
        return sum(pick(ci * lo, ci * hi) for ci, (lo, hi) in zip(c.tolist(), self._bounds))

    def terms(self, ctx, C, lower):
        a, b = C * self.lower, C * self.upper
        return (np.minimum(a, b) if lower else np.maximum(a, b)).sum(axis=-1)

    def expression(self, c, lower, code):
        return box_extremum(c, [code.constant(lo) for lo, _ in self._bounds], [code.constant(hi) for _, hi in self._bounds], lower)

    def __repr__(self) -> str:
        return f"WorstCaseParameters({self.lower.tolist()}, {self.upper.tolist()})"
