"""The fixed shape of a filter's QP, computed once from the spec, the conditions and the QP options.

Decision vector ``[u_free; z]``: the controls the QP decides, then every condition's own extra
variables in condition order. Objective ½(u − u_nom)ᵀW(u − u_nom) + Σ_j ½w_j(z_j − z̄_j)² with
W = diag(control_weights[free]) (thesis (2.5)/(3.60a)); bounds u_min ≤ u ≤ u_max, z_min ≤ z ≤ z_max.
Both the general path of :class:`~wrappers.filter.SafetyFilter` and the compiled step
(:mod:`wrappers.compiled_step`) read this one layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Condition, DecisionVariable, StepContext
from wrappers.plan import QPOptions


@dataclass(frozen=True)
class QPLayout:
    spec: SafetySpec
    free: np.ndarray | None  # indices of the decided controls (None: all of them)
    fixed: np.ndarray | None  # the others: their bounded nominal values move into the drift
    m: int  # number of decided controls
    n: int  # QP variables: m + extra variables
    offsets: tuple[int, ...]  # where each condition's extra variables start in the decision vector
    extras: tuple[tuple[DecisionVariable, ...], ...]
    P: np.ndarray  # (n, n) diagonal objective
    w_u: np.ndarray  # (m,) control weights of the decided controls
    q_extra: np.ndarray  # linear cost of the extra variables, −w_j z̄_j
    lb: np.ndarray  # (n,)
    ub: np.ndarray  # (n,)
    split: tuple | None  # what StepContext needs about the free/fixed split

    @classmethod
    def build(cls, spec: SafetySpec, conditions: Sequence[Condition], qp: QPOptions) -> "QPLayout":
        m_all = spec.model.control_dim
        w_all = np.ones(m_all) if qp.control_weights is None else np.asarray(qp.control_weights, dtype=float)
        if w_all.shape != (m_all,) or not np.all(np.isfinite(w_all)) or np.any(w_all <= 0):
            raise ConfigError(f"control_weights must be {m_all} finite positive numbers, got {qp.control_weights}")
        if qp.free_controls is None:
            free_arr, fixed_arr = None, None
            free = np.arange(m_all)
        else:
            free = np.asarray(sorted(set(int(i) for i in qp.free_controls)), dtype=int)
            if free.size == 0 or free[0] < 0 or free[-1] >= m_all:
                raise ConfigError(f"free_controls must be indices in [0, {m_all}), got {qp.free_controls}")
            free_arr, fixed_arr = free, np.setdiff1d(np.arange(m_all), free)
        m = len(free)
        extras = tuple(tuple(cond.extra_variables()) for cond in conditions)
        offsets, e = [], 0
        for ex in extras:
            offsets.append(m + e)
            e += len(ex)
        flat = [v for ex in extras for v in ex]
        w_u = w_all[free]
        bounds = spec.input_bounds
        return cls(
            spec=spec,
            free=free_arr,
            fixed=fixed_arr,
            m=m,
            n=m + e,
            offsets=tuple(offsets),
            extras=extras,
            P=np.diag(np.concatenate([w_u, [v.weight for v in flat]])),
            w_u=w_u,
            q_extra=-np.array([v.weight * v.target for v in flat]),
            lb=np.concatenate([bounds.lower[free], [v.lower for v in flat]]),
            ub=np.concatenate([bounds.upper[free], [v.upper for v in flat]]),
            split=StepContext.split_plan(spec, free_arr, fixed_arr),
        )

    def set_free(self, u: np.ndarray, values: np.ndarray) -> None:
        """Write the decided controls ``values`` into the full control ``u``."""
        if self.free is None:
            u[:] = values
        else:
            u[self.free] = values
