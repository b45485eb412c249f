"""The C-CBF condition of one non-communicating agent: others' inputs at their worst case (§6.4.2.1).

A robot that does not know the other agents' inputs, only their states and input bounds, keeps
its C-CBF condition (6.14) for every admissible input of the others. With the joint drift f (all
agents, zero input), its own input columns g_e and every other agent j's columns g_j,

    Ḣ = ∂H/∂t + ∂H/∂x·f + ∂H/∂w·ẇ + ∂H/∂x·g_e u_e + Σ_j ∂H/∂x·g_j u_j,

and the minimum over the box |u_j| ≤ ū_j of the last sum is −Σ_j |∂H/∂x·g_j|·ū_j. The row of
:class:`NonCommunicatingConsolidatedCBF` is therefore

    (∂H/∂x·g_e + ∂H/∂w·ν)·u_e ≥ −(∂H/∂t + ∂H/∂x·f − Σ_j|∂H/∂x·g_j|ū_j − δ·Σ_i ∂H/∂h_i + ∂H/∂w·μ + α(H)),

where δ ≥ 0 (default 0) is the author's constant "discretization" margin subtracted from every
L_f h_i (docs/warehouse.md §Filter). The row involves only the ego's controls, so three such
conditions in one QP (the Gym view of three robots) decompose into the three robots' own QPs.

The spec must publish ``metadata["agents_model"]`` (the all-agent model, whose input matrix gives
g_j) and ``metadata["agent_input_bounds"]`` (ū of every agent's controls, in that model's order), as
:class:`~safe_envs.scenarios.warehouse.WarehouseEnv` does.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.dynamics.multi_bicycle import AGENT_CONTROL_DIM
from safe_envs.errors import ConfigError
from wrappers.cbf.base import StepContext
from wrappers.cbf.consolidated import ConsolidatedCBF


class NonCommunicatingConsolidatedCBF(ConsolidatedCBF):
    """Agent ``ego``'s C-CBF row with the other agents' inputs at their worst case (module docstring)."""

    def __init__(self, adaptation, ego: int, constraint_names: Sequence[str], *, worst_case: bool = True,
                 drift_margin: float = 0.0, label: str | None = None, **kwargs) -> None:
        super().__init__(adaptation, constraint_names=constraint_names, **kwargs)
        if self.alpha_multiplier is not None:
            raise ConfigError("the non-communicating C-CBF row takes no alpha_multiplier (§6.4.2.1 states the row with α(H) alone)")
        if drift_margin < 0:
            raise ConfigError(f"drift_margin must be ≥ 0, got {drift_margin}")
        self.ego = int(ego)
        self.worst_case, self.drift_margin = bool(worst_case), float(drift_margin)
        self.label = label if label is not None else f"ccbf:agent_{self.ego}"
        #: the last row's report (w, ẇ, H, constituents, the law's diagnostics); per condition, so
        #: three robots in one filter keep three reports
        self.last_report: dict = {}

    def bind(self, spec) -> None:
        super().bind(spec)
        meta = spec.metadata
        missing = [k for k in ("agents_model", "agent_input_bounds") if k not in meta]
        if missing:
            raise ConfigError(f"the non-communicating C-CBF needs the spec to publish {missing} (the others' model and input bounds)")
        self.agents_model = meta["agents_model"]
        bounds = np.asarray(meta["agent_input_bounds"], dtype=float)
        if bounds.shape != (self.agents_model.control_dim,):
            raise ConfigError(f"agent_input_bounds must give {self.agents_model.control_dim} limits, got shape {bounds.shape}")
        own = np.arange(AGENT_CONTROL_DIM * self.ego, AGENT_CONTROL_DIM * (self.ego + 1))
        self.own_columns = own  # the ego's controls: the same indices in the spec's model (robots first)
        self.other_columns = np.setdiff1d(np.arange(self.agents_model.control_dim), own)
        self.other_bounds = bounds[self.other_columns]
        if own[-1] >= spec.model.control_dim:
            raise ConfigError(f"agent {self.ego} has no controls in this model (control_dim {spec.model.control_dim})")

    def worst_case_rate(self, grad_x: np.ndarray, x: np.ndarray) -> float:
        """Σ_j |∂H/∂x·g_j|·ū_j over the other agents' inputs (≥ 0)."""
        if not self.worst_case:
            return 0.0
        g_others = self.agents_model.g(x)[:, self.other_columns]
        return float(np.abs(grad_x @ g_others) @ self.other_bounds)

    def _row(self, ctx: StepContext):
        """The row of the module docstring, over every decided control (the others' columns zero)."""
        x = ctx.x
        f = self.agents_model.f(x)  # everyone's drift at zero input: the others' inputs are not known
        g_own = self._spec.model.g(x)[:, self.own_columns]
        st = self.state(ctx.t, x, f, g_own, ctx.dt, self.w, self.own_columns)
        rates = self.adaptation.rates(st)
        dHdw = st.grad_w
        H = st.value
        margin = self.drift_margin * float(np.sum(-st.k.h))  # δ subtracted from every L_f h_i: ∂H/∂h_i = −p_i
        b = -(st.drift_rate - self.worst_case_rate(st.grad_x, x) - margin + float(dHdw @ rates.mu) + float(self.alpha(H)))
        A_own = st.control_rate + dHdw @ rates.nu
        free = np.arange(self._spec.model.control_dim) if ctx.free is None else np.asarray(ctx.free)
        pos = np.searchsorted(free, self.own_columns)
        if np.any(pos >= len(free)) or np.any(free[np.minimum(pos, len(free) - 1)] != self.own_columns):
            raise ConfigError(f"{self.label}: the QP must decide the ego's controls {self.own_columns.tolist()}, free are {free.tolist()}")
        A = np.zeros(len(free))
        A[pos] = A_own
        return st, rates, A, np.zeros((1, 0)), b

    def _report(self, st, rates, scale) -> dict:
        self.last_report = super()._report(st, rates, scale)
        return self.last_report
