"""The SafetyFilter's float step: the general path's own arithmetic, on Python floats, for conditions
that have no compiled form but can state their rows on floats.

The compiled step (:mod:`wrappers.compiled_step`) needs every row in the declarative
:class:`~wrappers.cbf.base.LieRow` form; the pairwise collision rows of Chapter 2 (FF-CBF (2.17),
RFF-CBF (2.23)) are not of that form (τ̂ of (2.18)–(2.19) is computed per pair, not a gradient
times f). On the general path such a filter pays for numpy arrays of a dozen rows, their stacking,
the solver's re-validation and the diagnostics, each a few µs of per-call overhead on tiny arrays.

A condition that also implements ``float_rows(ctx) -> FloatRows | None`` (the same numbers as its
``rows(ctx)``, computed by the same float operations, so equal bit for bit) lets the filter take this
step instead when every condition does; None means that its configuration is not computed on floats
(e.g. the turning prediction), and the float step then stays off for good. Per step it

1. builds the same :class:`~wrappers.cbf.base.StepContext` as the general path (f, g and the
   fixed controls' drift exactly as there);
2. collects every condition's float rows into the QP data (q, A, b) the general path would build;
3. checks what the general path's solver checks (finite data, the scale of q) and, if anything is
   off, returns None: the general path then handles the step from scratch, exactly as before;
4. solves with the filter's own daqp backend (the same persistent model and warm start the general
   path uses, :meth:`~wrappers.qp.problem.ArrayQPSolver.solve_trusted`), so trajectories do not
   depend on which path ran a step (≤ 1 row under ``"auto"``: the same closed-form call as there);
5. returns the safe control and the same ``info["safety"]`` as the general path, or — when the solve
   was not optimal — the failed :class:`~wrappers.qp.problem.QPSolution`, which the general path then
   takes (instead of solving again) to apply the configured fallback: one fallback implementation,
   and the solver's warm-start history stays the general path's.

For the multi-bicycle collision filters of Chapter 2 (pair rows of :class:`~wrappers.cbf.future_focused.CollisionCBF`
or :class:`~wrappers.cbf.exponential.ExponentialCBF`, speed rows of ``ZeroingCBF`` / ``SlackedCBF``)
the same step is generated as one function (:mod:`wrappers.fused_float_step`, :attr:`FloatFilterStep.fused`):
the same float operations in the same order, without the per-step context, lists and calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from safe_envs.expressions import publishes
from wrappers.cbf.base import StepContext, diagnostic_labels
from wrappers.diagnostics import INTERVENTION_TOLERANCE, safety_info
from wrappers.fused_float_step import FusedFloatStep
from wrappers.qp.daqp_backend import DaqpSolver
from wrappers.qp.factory import AutoSolver
from wrappers.qp.problem import LINEAR_TERM_RATIO_LIMIT, OPTIMAL, QPData, QPSolution, box_is_valid

if TYPE_CHECKING:
    from wrappers.cbf.base import Condition
    from wrappers.layout import QPLayout
    from wrappers.qp.problem import QPSolver


@dataclass
class FloatRows:
    """A condition's rows ``A_u u + A_z z ≥ b`` as lists of floats (one list per row), with the value
    each row protects; the float twin of :class:`~wrappers.cbf.base.ConditionRows`."""

    A_u: list[list[float]]
    A_z: list[list[float]] | None  # over the condition's own extra variables; None when it has none
    b: list[float]
    labels: tuple[str, ...]
    values: list[float]
    #: the condition's own per-step report (``ConditionRows.extra``), copied into ``info["safety"]`` as
    #: the general path copies it for a condition with ``reports_extra``
    extra: dict | None = None


def state_floats(ctx: StepContext) -> tuple[list[float], list[float], list[list[float]]]:
    """(x, f, g) of ``ctx`` as Python lists, converted once per step and shared by every condition."""
    out = ctx.memo.get("state_floats")
    if out is None:
        out = ctx.memo["state_floats"] = (ctx.x.tolist(), ctx.f.tolist(), ctx.g.tolist())
    return out


def unit_slope_forms(constraints) -> tuple:
    """Per constraint its float ``value_and_slope`` (h and its one structural non-zero ∂h/∂x_index,
    e.g. the speed constraints (2.9)) when it publishes one for its own ``value`` and ``grad``, else None."""
    return tuple(
        c.value_and_slope if hasattr(c, "value_and_slope") and publishes(c, "value_and_slope", "value", "grad") else None
        for c in constraints
    )


def single_entry_lie_terms(constraints, forms: tuple, ctx: StepContext) -> tuple[list, list, list, list] | None:
    """Per constraint (h, ∂h/∂t, ∂h/∂x·f, ∂h/∂x·g as a list over the free controls) on floats, or None
    when a gradient has more than one non-zero entry.

    With at most one non-zero entry ∂h/∂x_i, ∂h/∂x·f and ∂h/∂x·g are one product each, so these
    equal the matrix products ``grads @ f``, ``grads @ g`` of the general path bit for bit, whatever
    summation order and fused multiply-adds those use; with more they would not.
    """
    xs, f, g = state_floats(ctx)
    t = ctx.t
    n_u = len(g[0]) if g else 0
    hs, dts, lfs, lgs = [], [], [], []
    for c, unit in zip(constraints, forms):
        if unit is not None:
            h, d = unit(t, xs)
            i, dt = c.index, 0.0
        else:
            h, grad, dt = c.evaluate(t, xs)
            nonzero = [j for j, v in enumerate(grad) if v != 0.0]
            if len(nonzero) > 1:
                return None
            i = nonzero[0] if nonzero else None
            d = grad[i] if nonzero else 0.0
        hs.append(h)
        dts.append(dt)
        if i is None:
            lfs.append(0.0)
            lgs.append([0.0] * n_u)
        else:
            lfs.append(d * f[i])
            lgs.append([d * gij for gij in g[i]])
    return hs, dts, lfs, lgs


def publishes_float_rows(cond: "Condition") -> bool:
    """Whether ``cond`` states its rows on floats (a ``float_rows`` defined where its ``rows`` is, or
    below, so a subclass overriding ``rows`` is never served its parent's floats)."""
    return hasattr(cond, "float_rows") and publishes(cond, "float_rows", "rows")


class FloatFilterStep:
    """``step(t, x, u_nominal) -> (u, info["safety"]) | QPSolution | None`` (module docstring)."""

    def __init__(
        self, layout: "QPLayout", conditions: "tuple[Condition, ...]", daqp_solver: DaqpSolver, auto: AutoSolver | None, dt: float,
        record_timing: bool
    ) -> None:
        self._layout = layout
        self._conditions = conditions
        self._solver = daqp_solver
        #: the filter's "auto" solver (None for "daqp"): ≤ 1 row goes through its closed form, as on the general path
        self._auto = auto
        self._dt = dt
        self._record_timing = record_timing
        bounds = layout.spec.input_bounds
        self._lower, self._upper = bounds.lower.tolist(), bounds.upper.tolist()
        self._free = list(range(len(self._lower))) if layout.free is None else layout.free.tolist()
        self._m, self._n = layout.m, layout.n
        #: the largest max|q_i| check_scale accepts (P is fixed by the layout)
        self._q_limit = LINEAR_TERM_RATIO_LIMIT * max(max(abs(float(v)) for v in layout.P.diagonal().tolist()), 1e-300)
        self._diag_labels: list[str] | None = None
        #: set when a condition's float_rows returned None; from then on every step is the general path's
        self._declined = False
        #: the same step generated as one function where the model and every condition have a source
        #: form (:mod:`wrappers.fused_float_step`); its current step (CPython, later native) then
        #: replaces :meth:`step` on this instance
        self.fused = FusedFloatStep.build(layout, conditions, daqp_solver, auto, record_timing)
        if self.fused is not None:
            self.fused.attach(self)

    @classmethod
    def build(
        cls, layout: "QPLayout", conditions: "tuple[Condition, ...]", solver: "QPSolver", dt: float, record_timing: bool
    ) -> "FloatFilterStep | None":
        """The float step, or None when a condition has no float rows, or the solver is not daqp-backed
        (``"auto"`` or ``"daqp"``), or the box is invalid. A condition with ``reports_extra`` hands its
        report over in :attr:`FloatRows.extra`."""
        if not conditions or not all(publishes_float_rows(c) for c in conditions):
            return None
        if isinstance(solver, AutoSolver):
            daqp_solver = solver.daqp
        elif isinstance(solver, DaqpSolver):
            daqp_solver = solver
        else:
            return None
        if not box_is_valid(layout.lb.tolist(), layout.ub.tolist()):
            return None  # the general path reports the empty box
        return cls(layout, conditions, daqp_solver, solver if isinstance(solver, AutoSolver) else None, dt, record_timing)

    def step(self, t: float, x: np.ndarray, u_nominal: np.ndarray):
        """The float step on :meth:`Condition.float_rows` (where :attr:`fused` is None)."""
        if self._declined:
            return None
        lay = self._layout
        ctx = StepContext.from_plan(lay.spec, t, x, u_nominal, self._dt, lay.split)
        parts = []
        for cond in self._conditions:
            part = cond.float_rows(ctx)
            if part is None:
                # a condition declines for a structural reason (its configuration's rows are not
                # computed on floats): stay off rather than pay for the attempt at every step
                self._declined = True
                return None
            parts.append(part)
        n, m = self._n, self._m
        if len(parts) == 1:
            part = parts[0]
            rows, b, values = part.A_u, part.b, part.values
        else:
            rows, b, values = [], [], []
            for part in parts:
                rows += part.A_u
                b += part.b
                values += part.values
        if n != m:
            rows = self._with_extras(parts)
        k = len(b)
        # q exactly as the general path's build_qp forms it
        q = -lay.w_u * ctx.u_nominal if n == m else np.concatenate([-lay.w_u * ctx.u_nominal, lay.q_extra])
        q_list = q.tolist()
        # what check_values / check_scale would reject goes to the general path untouched
        if not math.isfinite(sum(q_list) + sum(b) + sum(map(sum, rows))):
            return None
        if max(map(abs, q_list)) > self._q_limit:
            return None
        A = np.array(rows) if k else np.zeros((0, n))
        b_arr = np.array(b)
        if self._auto is not None and k <= 1:
            # "auto" solves ≤ 1 row in closed form: the general path's own call, so the same solution
            sol = self._auto.solve(lay.P, q, A, b_arr, lay.lb, lay.ub)
        else:
            sol = self._solver.solve_trusted(QPData(lay.P, q, A, b_arr, lay.lb, lay.ub))
        if sol.status != OPTIMAL:
            return sol
        z = sol.x
        # the general path's u, intervention test and row diagnostics, on floats
        un = u_nominal.tolist()
        u_b = list(map(min, map(max, un, self._lower), self._upper))
        u = list(u_b)
        zs = z.tolist()
        for i, j in enumerate(self._free):
            u[j] = zs[i]
        scale = INTERVENTION_TOLERANCE * (1.0 + max(map(abs, u_b)))
        changed = max(abs(a - c) for a, c in zip(u, u_b)) > scale
        labels = self._diag_labels
        if labels is None:  # a condition's labels are fixed once it is bound
            labels = self._diag_labels = diagnostic_labels([label for part in parts for label in part.labels])
        residual = (A @ z - b_arr).tolist()
        conditions = {label: {"value": v, "residual": r, "slack": None} for label, v, r in zip(labels, values, residual)}
        u_arr = np.array(u)
        timing = sol.solve_time_s if self._record_timing else None
        info = safety_info(np.array(un), u_arr.copy(), changed, OPTIMAL, None, timing, conditions)
        for part in parts:
            if part.extra:
                info.update(part.extra)
        return u_arr, info

    def _with_extras(self, parts: list[FloatRows]) -> list[list[float]]:
        """The rows over the whole decision vector [u_free; z]: each condition's A_z at its offset."""
        n, m = self._n, self._m
        rows = []
        for part, off in zip(parts, self._layout.offsets):
            e = len(part.A_z[0]) if part.A_z else 0
            for r, a_u in enumerate(part.A_u):
                row = a_u + [0.0] * (n - m)
                if e:
                    row[off : off + e] = part.A_z[r]
                rows.append(row)
        return rows


__all__ = ["FloatFilterStep", "FloatRows", "QPSolution", "publishes_float_rows", "single_entry_lie_terms", "state_floats", "unit_slope_forms"]
