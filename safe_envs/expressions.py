"""Generated Python source: what a model, a constraint or a filter term sees when it publishes
source for the compiled filter step (:mod:`wrappers.compiled_step`), and the builder behind it.

An ``expression(...)`` method returns source text in variables it is given (the state ``x0, x1, …``,
``t``, a condition's Lie-derivative terms) and may use ``math``. For anything else it asks the
:class:`SourceContext`: a number's source text, a name bound to a Python object, or a value
computed once per step and shared by every row that asks for the same key.
"""

from __future__ import annotations

import math
import re
from time import perf_counter
from typing import Any, Hashable, Protocol

import numpy as np


class SourceContext(Protocol):
    def constant(self, value: float) -> str:
        """Source text for a number (a literal when finite); the literal ``"0.0"`` marks a structural zero."""

    def bind(self, name: str, obj: Any) -> str:
        """Make ``obj`` available to the generated code under a name starting with ``name``; returns the name."""

    def once(self, key: Hashable, expr: str) -> str:
        """A variable holding ``expr``, evaluated once per step before first use (the same key gives the same variable)."""


_ASSIGNMENT = re.compile(r"^\s*([A-Za-z_]\w*) = (.*)$")
_UNPACKING = re.compile(r"^\s*((?:[\w\s,()]+ = )+)(.*)$")  # (a, b), c = ... and chained a, = b = ...
_NAME = re.compile(r"[A-Za-z_]\w*")


def is_literal(expr: str) -> bool:
    """Whether generated source text is a plain finite number (folded at generation time)."""
    try:
        return math.isfinite(float(expr))
    except ValueError:
        return False


# Folding at generation time. Only rewrites that give the same double for every input — ±0.0, NaN,
# ±inf included — are made (IEEE 754): a·1 = 1·a = a, a/1 = a and a − (+0.0) = a (−0.0 − 0.0 is
# −0.0), and an operation on two finite literals, which Python computes in the same double
# arithmetic the generated code would. Not a + 0.0 (−0.0 + 0.0 is +0.0), nor a·0 for a non-literal
# a (NaN·0 and ±inf·0 are NaN, −a·0 is −0.0): those stay written out.


def _literal_result(op, a: str, b: str) -> str | None:
    """``op(a, b)`` as a literal when both operands are finite literals and so is the result."""
    if is_literal(a) and is_literal(b):
        value = op(float(a), float(b))
        if math.isfinite(value):
            return repr(value)
    return None


def product(a: str, b: str) -> str:
    """a·b as source: a literal 1.0 factor dropped, two literals multiplied here."""
    if a == "1.0":
        return b
    if b == "1.0":
        return a
    return _literal_result(lambda p, q: p * q, a, b) or f"{a} * {b}"


def difference(a: str, b: str) -> str:
    """a − b as source (unparenthesized): a literal +0.0 subtrahend dropped, two literals subtracted here."""
    if b == "0.0":
        return a
    return _literal_result(lambda p, q: p - q, a, b) or f"{a} - {b}"


def quotient(a: str, b: str) -> str:
    """a / b as source: a literal 1.0 divisor dropped, two literals divided here (b ≠ 0)."""
    if b == "1.0":
        return a
    folded = _literal_result(lambda p, q: p / q, a, b) if is_literal(b) and float(b) != 0.0 else None
    return folded or f"{a} / {b}"


def shared(code: SourceContext, key: Hashable, expr: str) -> str:
    """``expr`` itself when it is a name or a literal, else ``code.once(key, expr)``: a subexpression an
    expression uses several times, computed once per step (the same double every time it is read)."""
    return expr if expr.isidentifier() or is_literal(expr) else code.once(key, expr)


def linear_combination(a: list[str], b: list[str]) -> str:
    """Σ aᵢbᵢ as source, with literal zeros dropped (structural zeros) and each product folded (:func:`product`)."""
    terms = []
    for ai, bi in zip(a, b):
        if ai == "0.0" or bi == "0.0":
            continue
        terms.append(product(ai, bi))
    return " + ".join(terms) or "0.0"


def total(*terms: str) -> str:
    """Σ terms as source, literal zeros dropped."""
    return " + ".join(t for t in terms if t != "0.0") or "0.0"


def clipped(v: str, lo: str, hi: str) -> str:
    """min(max(v, lo), hi) as source (branches: cheaper than two calls)."""
    return f"({lo} if {v} < {lo} else ({hi} if {v} > {hi} else {v}))"


def negate(expr: str) -> str:
    """−expr as source."""
    return repr(-float(expr)) if is_literal(expr) else f"-({expr})"


class SourceBuilder:
    """The body of one generated function and the objects it refers to by name (a :class:`SourceContext`)."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.namespace: dict = {"isfinite": math.isfinite, "perf_counter": perf_counter, "array": np.array, "math": math}
        self._once: dict = {}

    def add(self, line: str) -> None:
        self.lines.append("    " + line)

    def function(self, signature: str) -> str:
        """The function's source, without assignments nobody reads (e.g. Δ(x) when θ̂ = 0, or f and g
        of a filter without rows); a line unpacking a call is dropped when none of its targets is read."""
        used: set[str] = set()
        kept = []
        for line in reversed(self.lines):
            assignment = _ASSIGNMENT.match(line) or _UNPACKING.match(line)
            if assignment and not used.intersection(_NAME.findall(assignment.group(1))):
                continue  # no target is read later: drop the line (its right side has no side effect we need)
            used.update(_NAME.findall(assignment.group(2) if assignment else line))
            kept.append(line)
        return f"def {signature}:\n" + "\n".join(reversed(kept)) + "\n"

    def compile(self, source: str, name: str, filename: str):
        """Execute ``source`` (from :meth:`function`) in this builder's namespace; return the function ``name``."""
        exec(compile(source, filename, "exec"), self.namespace)
        return self.namespace[name]

    def let(self, name: str, expr: str) -> str:
        """Assign ``expr`` to ``name`` unless it is a literal, which is returned to be folded in."""
        if is_literal(expr):
            return repr(float(expr))
        self.add(f"{name} = {expr}")
        return name

    def bind(self, name: str, obj) -> str:
        unique, k = name, 1
        while unique in self.namespace and self.namespace[unique] is not obj:
            k += 1
            unique = f"{name}_{k}"
        self.namespace[unique] = obj
        return unique

    def once(self, key, expr: str) -> str:
        if key not in self._once:
            self._once[key] = name = f"w{len(self._once)}"
            self.add(f"{name} = {expr}")
        return self._once[key]

    def constant(self, value: float) -> str:
        """Source text for a number (inf and nan have no literal: they are read from ``math``)."""
        value = float(value)
        if math.isfinite(value):
            return repr(value)
        return "math.nan" if math.isnan(value) else ("math.inf" if value > 0 else "-math.inf")


def _owner(cls: type, name: str) -> type | None:
    return next((k for k in cls.__mro__ if name in k.__dict__), None)


def publishes(obj: Any, published: str, *restated: str) -> bool:
    """Whether ``obj``'s ``published`` method (an ``expression``, ``lie_rows``) may stand in for the
    ``restated`` methods it rewrites as source: it must be defined in the same class as each of
    them or in a subclass. A subclass that overrides ``value`` but inherits ``expression`` would
    otherwise have its parent's formula compiled; such objects are called, not inlined. An object
    without a ``published`` method (e.g. a plain callable rate) publishes nothing.
    """
    cls = type(obj)
    owner = _owner(cls, published)
    return owner is not None and all(issubclass(owner, _owner(cls, name)) for name in restated)
