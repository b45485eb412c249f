"""Exponential CBF condition for constraints of relative degree 2 (the thesis's "0-CBF", §2.3.1).

For h(x) with L_g h = 0 (e.g. h0_ij (2.13) in the accelerations), the condition

    ḧ + l1·ḣ + l0·h ≥ 0,   i.e.   L_f²h + L_gL_f h·u + l1·L_f h + l0·h ≥ 0,

keeps h ≥ 0 when s² + l1 s + l0 is Hurwitz and the initial condition ḣ(0) + λh(0) ≥ 0 holds for its
slower root (Nguyen & Sreenath's exponential CBF). The thesis's author implemented the "0-CBF" of
Tables 2.1–2.2 this way with l0 = 10, l1 = √(6·l0) = √60 (docs/sources.md §2.4, §11 #5). With
x' = f(x) + g(x)u (f, g the filter's effective drift and free-control input matrix):

    L_f h    = ∇h·f
    L_f²h    = fᵀ∇²h f + ∇hᵀ(∂f/∂x) f
    L_gL_f h = (fᵀ∇²h + ∇hᵀ ∂f/∂x) g

It needs each constraint's Hessian and the model's drift Jacobian (``StepContext.drift_jacobian``);
it is generic in the model and the constraint. A time-varying h (the reach set of §6.4.1.2) also
needs ∂²h/∂t∂x and ∂²h/∂t² (``time_grad``, ``second_time_derivative``): then ḣ = ∂h/∂t + L_f h and
ḧ = ∂ḣ/∂t + ∇ḣ·(f + g u).

Pair constraints h0_ij = ‖ξ‖² − (2R)² (2.13) of planar bodies (:class:`~safe_envs.constraints.collision.PairDistance`,
all of them bicycles or point masses) take a vectorized path with the same numbers: with ξ, ν,
α = α^f + α^g u of the pair (:mod:`wrappers.cbf.pairs`), L_f h0 = 2ξ·ν, L_f²h0 = 2ν·ν + 2ξ·α^f
and L_gL_f h0 = 2ξᵀα^g (tested equal to the generic rows).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.constraints.collision import PairDistance
from safe_envs.errors import ConfigError, MissingModelTermError
from wrappers.cbf.base import Condition, ConditionRows, StepContext
from wrappers.cbf.pairs import PairGeometry
from wrappers.float_step import FloatRows


class ExponentialCBF(Condition):
    """Rows L_gL_f h·u ≥ −(L_f²h + l1·L_f h + l0·h), one per relative-degree-2 constraint."""

    name = "e-cbf"

    def __init__(self, constraint_names: Sequence[str] | None = None, l0: float = 10.0, l1: float = float(np.sqrt(60.0))) -> None:
        if not (float(l0) > 0 and float(l1) > 0):
            raise ConfigError(f"exponential CBF gains must be positive (s² + l1 s + l0 Hurwitz), got l0={l0}, l1={l1}")
        self.constraint_names = constraint_names
        self.l0, self.l1 = float(l0), float(l1)

    def bind(self, spec) -> None:
        if spec.model.has_regressor:
            raise ConfigError("ExponentialCBF uses the known model only; this model has an unknown-parameter term Δ(x)θ")
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("ExponentialCBF needs at least one constraint")
        for c in self._constraints:
            if c.relative_degree != 2:
                raise ConfigError(f"ExponentialCBF is for relative-degree-2 constraints; {c.name} has relative degree {c.relative_degree}")
            if c.time_varying and not (hasattr(c, "time_grad") and hasattr(c, "second_time_derivative")):
                raise ConfigError(
                    f"ExponentialCBF needs ∂²h/∂t∂x and ∂²h/∂t² of the time-varying {c.name} (time_grad, second_time_derivative)"
                )
        # Fail at construction, not at the first step, when a needed term is missing.
        x0 = np.zeros(spec.model.state_dim)
        for c in self._constraints:
            c.hessian(0.0, x0)
        try:
            spec.model.f_jacobian(x0)
        except MissingModelTermError as exc:
            raise ConfigError(f"ExponentialCBF needs ∂f/∂x: {exc}") from exc
        self._labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        self._geometry = PairGeometry(self._constraints) if all(isinstance(c, PairDistance) for c in self._constraints) else None

    def rows(self, ctx: StepContext) -> ConditionRows:
        if self._geometry is None:
            return self._generic_rows(ctx)
        if self._geometry.small:
            return self._pair_rows_floats(ctx)
        return self._pair_rows(ctx)

    def _pair_rows_floats(self, ctx: StepContext) -> ConditionRows:
        """:meth:`_pair_rows` on Python floats, for the few pairs of a small scene."""
        As, bs, hs = self._pair_float_terms(ctx)
        k = len(hs)
        return ConditionRows(A_u=np.array(As).reshape(k, ctx.g.shape[1]), A_z=np.zeros((k, 0)), b=np.array(bs), labels=self._labels, values=np.array(hs))

    def _pair_float_terms(self, ctx: StepContext) -> tuple[list, list, list]:
        """Per pair: L_gL_f h (a list over the free controls), b and h0 (2.13), on Python floats."""
        l0, l1 = self.l0, self.l1
        hs, bs, As = [], [], []
        for (x0, x1, n0, n1, af0, af1, agx, agy), d2 in zip(self._geometry.evaluate_floats(ctx), self._geometry.distance_sq):
            h = x0 * x0 + x1 * x1 - d2  # (2.13)
            lf = 2.0 * (x0 * n0 + x1 * n1)
            lf2 = 2.0 * (n0 * n0 + n1 * n1 + x0 * af0 + x1 * af1)
            hs.append(h)
            bs.append(-(lf2 + l1 * lf + l0 * h))
            As.append([2.0 * (x0 * gx + x1 * gy) for gx, gy in zip(agx, agy)])
        return As, bs, hs

    def float_rows(self, ctx: StepContext) -> FloatRows | None:
        """:meth:`rows` as lists of floats for the filter's float step (:mod:`wrappers.float_step`):
        the pair rows of a small scene, the same float terms as :meth:`_pair_rows_floats`; None otherwise."""
        if self._geometry is None or not self._geometry.small:
            return None
        As, bs, hs = self._pair_float_terms(ctx)
        return FloatRows(A_u=As, A_z=None, b=bs, labels=self._labels, values=hs)

    def pair_rows_source(self, gen) -> list | None:
        """:meth:`float_rows` as source for the fused float step (:mod:`wrappers.fused_float_step`):
        the operations of :meth:`_pair_float_terms` in their order; None where :meth:`float_rows` is None
        or a body is not a bicycle."""
        from wrappers.fused_float_step import RowSource

        if self._geometry is None or not self._geometry.small or not self._geometry.bicycles:
            return None
        c = gen.src.constant
        l0, l1 = c(self.l0), c(self.l1)
        rows = []
        for r, (pair, d2) in enumerate(zip(self._constraints, self._geometry.distance_sq)):
            p = gen.pair(pair)
            t = gen.tag(r)
            x0, x1, n0, n1 = p.x0, p.x1, p.n0, p.n1
            for line in (
                f"h_{t} = {x0} * {x0} + {x1} * {x1} - {c(d2)}",  # (2.13)
                f"lf_{t} = 2.0 * ({x0} * {n0} + {x1} * {n1})",
                f"lf2_{t} = 2.0 * ({n0} * {n0} + {n1} * {n1} + {x0} * {p.af0} + {x1} * {p.af1})",
                f"b_{t} = -(lf2_{t} + {l1} * lf_{t} + {l0} * h_{t})",
            ):
                gen.src.add(line)
            coefficients = [gen.let(f"2.0 * ({x0} * {gx} + {x1} * {gy})") for gx, gy in zip(p.agx, p.agy)]
            rows.append(RowSource(coefficients, f"b_{t}", f"h_{t}"))
        return rows

    def _pair_rows(self, ctx: StepContext) -> ConditionRows:
        ps = self._geometry.evaluate(ctx)
        xi, nu = ps.xi, ps.nu
        h = xi[0] * xi[0] + xi[1] * xi[1] - self._geometry.distance**2  # (2.13)
        lf = 2.0 * (xi[0] * nu[0] + xi[1] * nu[1])
        lf2 = 2.0 * (nu[0] * nu[0] + nu[1] * nu[1] + xi[0] * ps.acc_f[0] + xi[1] * ps.acc_f[1])
        A = 2.0 * np.einsum("kp,kpm->pm", xi, ps.acc_g)
        b = -(lf2 + self.l1 * lf + self.l0 * h)
        return ConditionRows(A_u=A, A_z=np.zeros((len(h), 0)), b=b, labels=self._labels, values=h)

    def _generic_rows(self, ctx: StepContext) -> ConditionRows:
        k = len(self._constraints)
        Jf = ctx.drift_jacobian()
        f, g, t, x = ctx.f, ctx.g, ctx.t, ctx.x
        h = np.empty(k)
        b = np.empty(k)
        A = np.empty((k, g.shape[1]))
        for r, c in enumerate(self._constraints):
            grad = c.grad(t, x)
            d_lf = f @ c.hessian(t, x) + grad @ Jf  # ∂(L_f h)/∂x
            h[r] = c.value(t, x)
            lf = grad @ f
            if c.time_varying:  # ḣ = ∂h/∂t + L_f h: its x-gradient gains ∇(∂h/∂t), ḧ gains ∂²h/∂t² + ∇(∂h/∂t)·f
                grad_t = c.time_grad(t, x)
                d_lf = d_lf + grad_t
                lf = lf + float(c.time_derivative(t, x))
                A[r] = d_lf @ g
                b[r] = -(d_lf @ f + float(c.second_time_derivative(t, x)) + grad_t @ f + self.l1 * lf + self.l0 * h[r])
                continue
            A[r] = d_lf @ g
            b[r] = -(d_lf @ f + self.l1 * lf + self.l0 * h[r])
        return ConditionRows(A_u=A, A_z=np.zeros((k, 0)), b=b, labels=self._labels, values=h)
