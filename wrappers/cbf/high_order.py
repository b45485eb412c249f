"""The input-constrained high-order CBF of Breeden & Panagou [168] for relative-degree-2 constraints.

For h with L_g h = 0 let ψ = ḣ = ∂h/∂t + L_f h (its drift rate). If the inputs can always make
ḧ ≥ a_max > 0 ("braking" authority), the function

    H = h − ψ²/(2·a_max)  if ψ ≤ 0,     H = h  if ψ > 0,

keeps h ≥ 0 when H ≥ 0 is kept invariant: H is the value of h at which the state would stop
approaching the boundary under full braking. The condition Ḣ ≥ −k·H becomes, for ψ ≤ 0,

    −(ψ/a_max)·∇ψ·g·u ≥ −(ψ − (ψ/a_max)(∂ψ/∂t + ∇ψ·f) + k·H),

and for ψ > 0 the row reads 0·u ≥ −(ψ + k·h) (no control needed while h increases).
∇ψ and ∂ψ/∂t come from the exact second-order constituent jet
(:class:`wrappers.cbf.consolidated.ConstituentJet`). Thesis §6.4.1.2 uses it as a baseline, with the
four gains k of docs/consolidated.md §Baselines and a_max = 4 (the author's double-integrator code).

The rows have no declarative :class:`~wrappers.cbf.base.LieRow` form (the row switches on the sign of
ψ, and ∂H/∂x needs the second-order jet); :meth:`BreedenHighOrderCBF.float_rows` hands the same
numbers to the filter's float step (:mod:`wrappers.float_step`), which then solves them without the
general path's numpy QP assembly. The rows are a function of (t, x, u_nominal, Δt) alone, kept for
the step (:class:`~wrappers.cbf.step_rows.StepRows`) so the general path, asked after a failed float
solve, does not compute the jet again.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, StepContext
from wrappers.cbf.consolidated import ConstituentJet
from wrappers.cbf.step_rows import StepRows
from wrappers.float_step import FloatRows


class BreedenHighOrderCBF(Condition):
    """One row per relative-degree-2 constraint: Ḣ ≥ −k·H with H = h − max(−ψ, 0)²/(2a_max)."""

    name = "ho-cbf"

    def __init__(self, constraint_names: Sequence[str] | None = None, gain: float = 0.5, a_max: float = 4.0) -> None:
        if not (gain > 0 and a_max > 0):
            raise ConfigError(f"ho-cbf needs a positive gain k and braking authority a_max, got {gain}, {a_max}")
        self.constraint_names, self.gain, self.a_max = constraint_names, float(gain), float(a_max)

    def bind(self, spec) -> None:
        if spec.model.has_regressor:
            raise ConfigError("ho-cbf uses the known model only; this model has an unknown-parameter term Δ(x)θ")
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("ho-cbf (BreedenHighOrderCBF) needs at least one constraint")
        for c in self._constraints:
            if c.relative_degree != 2:
                raise ConfigError(f"ho-cbf is for relative-degree-2 constraints; {c.name} has relative degree {c.relative_degree}")
        self._model = spec.model
        self._labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        self._step_rows = StepRows()

    @staticmethod
    def barrier(h: np.ndarray, psi: np.ndarray, a_max: float) -> np.ndarray:
        """H = h − max(−ψ, 0)²/(2a_max)."""
        return h - np.minimum(psi, 0.0) ** 2 / (2.0 * a_max)

    def rows(self, ctx: StepContext) -> ConditionRows:
        key = StepRows.key(ctx)
        cached = self._step_rows.get(key)
        if cached is not None:
            return cached
        jet = ConstituentJet.evaluate(self._constraints, self._model, ctx.t, ctx.x, ctx.f, ctx.g, ctx.free)
        so = jet.second_order()
        psi, h = jet.a, jet.h
        H = self.barrier(h, psi, self.a_max)
        braking = psi <= 0.0
        scale = np.where(braking, -psi / self.a_max, 0.0)  # ∂H/∂ψ
        A = scale[:, None] * (so["da_dx"] @ ctx.g)
        b = -(psi + scale * (so["da_dt"] + so["da_dx"] @ ctx.f) + self.gain * H)
        return self._step_rows.put(key, ConditionRows(A_u=A, A_z=np.zeros((len(h), 0)), b=b, labels=self._labels, values=H))

    def float_rows(self, ctx: StepContext) -> FloatRows:
        """:meth:`rows` as lists of floats for the float step: the same numbers."""
        r = self.rows(ctx)
        return FloatRows(A_u=r.A_u.tolist(), A_z=None, b=r.b.tolist(), labels=self._labels, values=r.values.tolist())
