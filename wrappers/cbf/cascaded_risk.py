"""Many RA-CBF rows (5.12)–(5.13) over cascaded sub-level sets (Theorem 5.4) as one condition.

:class:`StackedRiskAwareCBF` holds one :class:`~wrappers.cbf.stochastic.RiskAwareCBF` per
constraint — which keep their meaning: barrier B_i = φ(h_i), levels μ_1 < … < μ_k = 1, ρ_{d,i} and
η_i per level, γ_i = B_i(x₀), the checks of Theorem 5.2 / (5.23) — and computes all their rows
together as arrays: for every barrier i, with j the level its state occupies (the smallest
μ_j > B_i(x)),

    −L_g B_i·u ≥ ∂B_i/∂t + L_f B_i − α(h_i),   h_i = μ_j − γ_i − (√2η_{ij}T)·erf⁻¹(1 − ρ_{d,ij}) − I_{L,i}   (5.12), (5.13),

and the integrator states I_{L,i} of (5.11) by the same left Riemann sum. The rows equal the
members' (tests/test_highway_filter.py); the highway merge's 11 rows cost one pass instead of 11.

For the compiled filter step (:mod:`wrappers.compiled_step`) the condition states its rows as the
members' own :class:`~wrappers.cbf.base.LieRow` rows, in member order; each reads its member's γ,
margins and I_L, so :meth:`StackedRiskAwareCBF.observe` keeps every member's I_L equal to this
condition's (tests/test_highway_compiled.py checks compiled and general steps agree).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.expressions import SourceBuilder, linear_combination, publishes, total
from wrappers.cbf.base import Condition, ConditionRows, LieRow, Measurement, StepContext
from wrappers.cbf.stochastic import RiskAwareCBF, RiskLevelTable


class StackedRiskAwareCBF(Condition):
    """The rows of several :class:`RiskAwareCBF` conditions (same levels and α), computed at once."""

    name = "ra-cbf"

    def __init__(self, members: Sequence[RiskAwareCBF]) -> None:
        if not members:
            raise ConfigError("StackedRiskAwareCBF needs at least one RA-CBF")
        self.members = tuple(members)
        if len({m.levels for m in self.members}) != 1:
            raise ConfigError("stacked RA-CBF rows need the same sub-level sets μ_1 < … < μ_k for every barrier")
        if len({(type(m.alpha), getattr(m.alpha, "gain", None)) for m in self.members}) != 1:
            raise ConfigError("stacked RA-CBF rows need one class-K α for every barrier")
        self.alpha = self.members[0].alpha
        # one table of the members' per-step floats (I_L, level offsets): the compiled step reads all
        # their levels h(I_L) (5.13) with one call
        table = RiskLevelTable(len(self.members), len(self.members[0].levels))
        for slot, member in enumerate(self.members):
            member.share_level_table(table, slot)
        self._levels = np.asarray(self.members[0].levels, dtype=float)
        self.drift_integral = np.zeros(len(self.members))
        self._step_start = None  # (t, x, drift, L_g B) of the last rows: the step's start for observe

    def bind(self, spec) -> None:
        for m in self.members:
            m.bind(spec)
        self._model = spec.model
        self._constraints = tuple(m.barrier.constraint for m in self.members)
        kinds = [m.barrier.kind for m in self.members]
        self._exponential = np.array([k == "exponential" for k in kinds])
        self._gain = np.array([m.barrier.gain for m in self.members])
        self._labels = tuple(f"{self.name}:{m.barrier.name}" for m in self.members)
        self._float_terms = self._compile_terms()

    def _compile_terms(self):
        """``terms(t, x) -> [(∂B_i/∂t + L_f B_i, L_g B_i…), …]`` generated from the model's and the
        barriers' published expressions (each drift written as the compiled filter step writes its
        rows' drift), or None when one of them publishes none. :meth:`observe` uses it after a step
        the compiled step answered, where no rows were built."""
        model = self._model
        fg = model.expressions([f"x{i}" for i in range(model.state_dim)], SourceBuilder()) if publishes(model, "expressions", "f", "g") else None
        if fg is None or not all(publishes(m.barrier, "expression", "value", "grad", "time_derivative") for m in self.members):
            return None
        src = SourceBuilder()
        xs = [f"x{i}" for i in range(model.state_dim)]
        src.add(f"{', '.join(xs)}, = x.tolist()")
        f_expr, g_expr = model.expressions(xs, src)
        f = [src.let(f"f{i}", e) for i, e in enumerate(f_expr)]
        g = [[src.let(f"g{i}_{j}", e) for j, e in enumerate(row)] for i, row in enumerate(g_expr)]
        out = []
        for k, member in enumerate(self.members):
            terms = member.barrier.expression(xs, src)
            if terms is None:
                return None
            grad = [src.let(f"d{k}_{i}", e) for i, e in enumerate(terms[1])]
            dt = src.let(f"dt{k}", terms[2])
            lg = [linear_combination(grad, [g[i][j] for i in range(model.state_dim)]) for j in range(model.control_dim)]
            out.append(f"({total(linear_combination(grad, f), dt)}, {', '.join(lg)})")
        src.add(f"return [{', '.join(out)}]")
        return src.compile(src.function("terms(t, x)"), "terms", "<stacked RA-CBF terms>")

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_float_terms", None)  # generated code binds this condition's barriers: rebuilt, not copied
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if hasattr(self, "_model"):
            self._float_terms = self._compile_terms()

    def reset(self, t: float, x: np.ndarray) -> None:
        """Each member's γ and margins (and their checks); I_L = 0."""
        for m in self.members:
            m.reset(t, x)
        self._gamma = np.array([m._gamma_now for m in self.members], dtype=float)
        self._margins = np.stack([np.asarray(m._margins, dtype=float) for m in self.members])
        self.drift_integral = np.zeros(len(self.members))
        self._step_start = None

    def _barrier_terms(self, t: float, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(B, ∂B/∂t + L_f B, L_g B) of every barrier: B = 1 − h or e^{−kh} (chain rule as StochasticBarrier)."""
        h = np.array([float(c.value(t, x)) for c in self._constraints])
        grad = np.stack([c.grad(t, x) for c in self._constraints])
        dh_dt = np.array([float(c.time_derivative(t, x)) if c.time_varying else 0.0 for c in self._constraints])
        expo = np.exp(-self._gain * h)
        B = np.where(self._exponential, expo, 1.0 - h)
        d1 = np.where(self._exponential, -self._gain * expo, -1.0)  # φ'(h)
        return B, d1 * (grad @ f + dh_dt), d1[:, None] * (grad @ g)

    def observe(self, m: Measurement) -> None:
        """I_{L,i} += Δt·(∂B_i/∂t + L_f B_i + L_g B_i·u) at the step's start (5.11).

        The terms are the rows' own when the rows were built at that (t, x) — the barriers as the filter
        saw them at the step's start (a barrier reading sensed data, like the highway's traffic, is not
        re-read from data updated during the step); else (a step the compiled step answered) they are
        evaluated at (t, x) on floats from the published expressions (the highway's barriers then read
        the sensing of that time, ``TrafficBarrierTerms.sensing``), or through the array methods.
        """
        start = self._step_start
        if start is not None and start[0] == m.t and np.array_equal(start[1], m.x):
            drift, lg = start[2], start[3]
        elif self._float_terms is not None:  # a compiled step: the terms on floats, as its rows had them
            terms = np.array(self._float_terms(m.t, np.asarray(m.x, dtype=float)))
            drift, lg = terms[:, 0], terms[:, 1:]
        else:
            _, drift, lg = self._barrier_terms(m.t, m.x, self._model.f(m.x), self._model.g(m.x))
        self.drift_integral = self.drift_integral + m.dt * (drift + lg @ m.u)
        for member, value in zip(self.members, self.drift_integral.tolist()):
            member.drift_integral = value  # the members' LieRow rates read their own I_L

    def rows(self, ctx: StepContext) -> ConditionRows:
        B, drift, lg = self._barrier_terms(ctx.t, ctx.x, ctx.f, ctx.g)
        self._step_start = (ctx.t, np.array(ctx.x, dtype=float), drift, lg)
        k = len(self._levels)
        level = np.minimum(np.searchsorted(self._levels, B, side="right"), k - 1)
        h = self._levels[level] - self._gamma - self._margins[np.arange(len(B)), level] - self.drift_integral
        return ConditionRows(
            A_u=-lg,
            A_z=np.zeros((len(B), 0)),
            b=drift - self.alpha(h),
            labels=self._labels,
            values=h,
            extra={"drift_integral": self.drift_integral.tolist(), "gamma": self._gamma.tolist()},
        )

    def lie_rows(self) -> tuple[LieRow, ...] | None:
        """The members' LieRow rows (5.12) in member order, or None if one has none."""
        rows: list[LieRow] = []
        for member in self.members:
            lie = member.lie_rows() if publishes(member, "lie_rows", "rows") else None
            if lie is None:
                return None
            rows.extend(lie)
        return tuple(rows)
