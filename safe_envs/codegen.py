"""What a model, a constraint or a filter term sees when it publishes Python source for the
compiled filter step (:mod:`wrappers.compiled_step`).

An ``expression(...)`` method returns source text in variables it is given (the state ``x0, x1, …``,
``t``, a condition's Lie-derivative terms) and may use ``math``. For anything else it asks the
:class:`SourceContext`: a number's source text, a name bound to a Python object, or a value
computed once per step and shared by every row that asks for the same key.
"""

from __future__ import annotations

from typing import Any, Hashable, Protocol


class SourceContext(Protocol):
    def constant(self, value: float) -> str:
        """Source text for a number (a literal when finite); the literal ``"0.0"`` marks a structural zero."""

    def bind(self, name: str, obj: Any) -> str:
        """Make ``obj`` available to the generated code under a name starting with ``name``; returns the name."""

    def once(self, key: Hashable, expr: str) -> str:
        """A variable holding ``expr``, evaluated once per step before first use (the same key gives the same variable)."""
