"""What a safety filter applies when its QP is infeasible or the solver fails.

Every solver returns *some* x on failure; a filter never applies it. Instead it applies one of
these named, configurable policies and reports its name in ``info["safety"]["fallback"]``:

* ``"relax"`` (default): re-solve with every hard row softened by its own slack s ≥ 0 penalized
  by ``relax_weight``·s² — the input-feasible action that violates the conditions least;
  if even that fails, ``"zero"``.
* ``"zero"``: u = 0 projected into the input bounds.
* ``"nominal"``: the (bounded) nominal action — unsafe by construction; for ablations only.
* ``"hold"``: the last applied safe action (zero on the first step).
* ``"raise"``: raise :class:`InfeasibleQPError`.
* a callable ``(t, x, u_nominal) -> u`` or an object with ``act(x, t) -> u`` (a backup controller).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from safe_envs.errors import ConfigError, SafeEnvsError

FALLBACK_NAMES = ("relax", "zero", "nominal", "hold", "raise")


class InfeasibleQPError(SafeEnvsError, RuntimeError):
    """Raised by the ``"raise"`` fallback when the filter's QP has no (found) solution."""


def resolve_fallback(fallback: Any) -> tuple[str, Callable | None]:
    """Validate a fallback option; returns (name, backup callable or None)."""
    if isinstance(fallback, str):
        if fallback not in FALLBACK_NAMES:
            raise ConfigError(f"fallback must be one of {FALLBACK_NAMES}, a callable, or a policy; got {fallback!r}")
        return fallback, None
    if hasattr(fallback, "act"):
        return type(fallback).__name__, lambda t, x, u_nom: np.asarray(fallback.act(x, t), dtype=float)
    if callable(fallback):
        return getattr(fallback, "__name__", "callable"), lambda t, x, u_nom: np.asarray(fallback(t, x, u_nom), dtype=float)
    raise ConfigError(f"fallback must be one of {FALLBACK_NAMES}, a callable, or a policy; got {fallback!r}")
