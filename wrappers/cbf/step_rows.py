"""One step's rows of a condition, kept so that asking twice in a step computes them once.

The filter's float step (:mod:`wrappers.float_step`) asks a condition for its rows first; when its QP
is not solved (infeasible, non-finite), the general path asks again to apply the fallback. For a
condition whose rows are expensive (the C-CBF's weight law, the HO-CBF's second-order jet, the
Koopman estimate d̂) or whose computation has side effects (the QP weight law (6.25) warm-starts its
own solver), the second ask must return the first answer. :class:`StepRows` holds it, keyed on
everything a :class:`~wrappers.cbf.base.StepContext` is built from (t, x, the nominal input, Δt);
a condition with state clears it where that state moves (``observe``, ``reset``).
"""

from __future__ import annotations

from wrappers.cbf.base import ConditionRows, StepContext


class StepRows:
    """A one-entry memo of a condition's :class:`ConditionRows` for one step (module docstring)."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._rows: ConditionRows | None = None

    @staticmethod
    def key(ctx: StepContext) -> tuple:
        """What the step's rows may depend on besides the condition's own state."""
        return (ctx.t, ctx.x.tobytes(), ctx.u_nominal.tobytes(), ctx.dt)

    def get(self, key: tuple) -> ConditionRows | None:
        """The rows stored for ``key``, or None."""
        return self._rows if self._key == key else None

    def put(self, key: tuple, rows: ConditionRows) -> ConditionRows:
        self._key, self._rows = key, rows
        return rows

    def clear(self) -> None:
        self._key = self._rows = None
