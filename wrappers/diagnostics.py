"""``info["safety"]`` and ``info["safety_episode"]``: one definition for every filter front-end.

The single-env filter (both its general path and its compiled step), the batched vector filter and
the PettingZoo filter all build their diagnostics here, so the keys and the intervention rule
cannot drift apart (ARCHITECTURE.md "Filter diagnostics").
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: a control counts as changed when it moved by more than this, relative to 1 + max|u_bounded|
INTERVENTION_TOLERANCE = 1e-6


def intervened(u: np.ndarray, u_bounded: np.ndarray) -> Any:
    """Whether the filter changed the bounded nominal control (per row for a batch (N, m))."""
    u, u_bounded = np.asarray(u), np.asarray(u_bounded)
    scale = INTERVENTION_TOLERANCE * (1.0 + np.max(np.abs(u_bounded), axis=-1))
    changed = np.max(np.abs(u - u_bounded), axis=-1) > scale
    return bool(changed) if changed.ndim == 0 else changed


def safety_info(u_nominal, u_safe, intervened, status, fallback, solve_time_s, conditions) -> dict[str, Any]:
    """The ``info["safety"]`` of one filtered step (arrays over sub-envs for a batch).

    ``conditions`` maps each QP row's label to ``{"value", "residual", "slack"}``.
    """
    return {
        "u_nominal": u_nominal,
        "u_safe": u_safe,
        "intervened": intervened,
        "status": status,
        "fallback": fallback,
        "solve_time_s": solve_time_s,
        "conditions": conditions,
    }


class EpisodeTotals:
    """Running episode totals: steps, interventions, infeasible steps, cost sum.

    ``num_envs=None`` keeps scalars (one env or one agent, as attributes: :meth:`add` runs every step,
    and attribute updates cost half of a dict's); an integer keeps one array entry per sub-env, and
    :meth:`add` / :meth:`reset` then take boolean masks over sub-envs.
    """

    KEYS = ("steps", "interventions", "infeasible_steps", "cost_sum")

    def __init__(self, num_envs: int | None = None) -> None:
        self.num_envs = num_envs
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Zero the totals (for a batch: of the sub-envs in ``mask``; all when None)."""
        n = self.num_envs
        if n is None:
            self.steps, self.interventions, self.infeasible_steps, self.cost_sum = 0, 0, 0, 0.0
        elif mask is None:
            self.totals: dict[str, Any] = {
                "steps": np.zeros(n, np.int64), "interventions": np.zeros(n, np.int64), "infeasible_steps": np.zeros(n, np.int64), "cost_sum": np.zeros(n)
            }
        else:
            for v in self.totals.values():
                v[mask] = 0

    def add(self, intervened, infeasible, cost, stepped: np.ndarray | None = None) -> None:
        """Count one step (for a batch: of the sub-envs in ``stepped``)."""
        if self.num_envs is None:
            self.steps += 1
            self.interventions += bool(intervened)
            self.infeasible_steps += bool(infeasible)
            self.cost_sum += float(cost)
            return
        tot = self.totals
        stepped = np.ones(self.num_envs, bool) if stepped is None else stepped
        tot["steps"] += stepped
        tot["interventions"] += stepped & intervened
        tot["infeasible_steps"] += stepped & infeasible
        tot["cost_sum"] += np.where(stepped, cost, 0.0)

    def snapshot(self) -> dict[str, Any]:
        """``info["safety_episode"]``: a copy of the totals."""
        if self.num_envs is None:
            return {"steps": self.steps, "interventions": self.interventions, "infeasible_steps": self.infeasible_steps, "cost_sum": self.cost_sum}
        return {k: v.copy() for k, v in self.totals.items()}
