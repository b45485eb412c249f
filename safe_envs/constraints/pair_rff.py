"""The relaxed FF-CBF of two bicycles (2.23)/(6.58) with a float fast path for single states.

:class:`BicyclePairRFF` is :class:`~safe_envs.constraints.future_focused.RelaxedFutureFocusedBarrier`
for a pair of :class:`~safe_envs.constraints.collision.BicycleBody` blocks: the same function and
derivatives, but a single (unbatched) state is evaluated on Python floats (the pair kernel
:func:`~safe_envs.constraints.future_focused.rff_components` plus the bicycle velocity (6.55a-b) and its Jacobian),
which is ~30× faster than the batched numpy path for the warehouse's 27 pairs per step. Batched
inputs take the parent's path; tests/test_warehouse_env.py checks both agree.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.constraints.collision import BicycleBody, PairDistance
from safe_envs.constraints.future_focused import Horizon, Relaxation, RelaxedFutureFocusedBarrier, rff_components
from safe_envs.errors import ConfigError


def _velocity(z: list[float], o: int) -> tuple[float, float, list[float], list[float]]:
    """ṗ of the bicycle block at offset o (6.55a-b) and its rows ∂ṗ_x/∂(ψ, β, v), ∂ṗ_y/∂(ψ, β, v)."""
    psi, beta, v = z[o + 2], z[o + 3], z[o + 4]
    c, s, tb = math.cos(psi), math.sin(psi), math.tan(beta)
    sec2 = 1.0 + tb * tb
    vx, vy = v * (c - s * tb), v * (s + c * tb)
    return vx, vy, [-vy, -v * s * sec2, c - s * tb], [vx, v * c * sec2, s + c * tb]


class BicyclePairRFF(RelaxedFutureFocusedBarrier):
    """H_ij = h_τ̂ + relaxation (2.23) between two bicycles; (6.58) with the constant relaxation ε."""

    def __init__(self, base: PairDistance, horizon: Horizon = Horizon(), relaxation: Relaxation = Relaxation(), name: str | None = None) -> None:
        if not (isinstance(base.body_i, BicycleBody) and isinstance(base.body_j, BicycleBody)):
            raise ConfigError("BicyclePairRFF needs two BicycleBody blocks")
        super().__init__(base, horizon, relaxation, name)
        self._oi, self._oj = base.body_i.offset, base.body_j.offset
        self._d2 = float(base.distance) ** 2

    def _scalar(self, x: np.ndarray):
        z = x.tolist()
        oi, oj = self._oi, self._oj
        vxi, vyi, dxi, dyi = _velocity(z, oi)
        vxj, vyj, dxj, dyj = _velocity(z, oj)
        out = rff_components(z[oi] - z[oj], z[oi + 1] - z[oj + 1], vxi - vxj, vyi - vyj, self._d2, self.horizon, self.relaxation, math.tanh, max)
        return out, (dxi, dyi, dxj, dyj)

    def value(self, t, x):
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            return super().value(t, x)
        return self._scalar(x)[0][0]

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            return super().grad(t, x)
        (_, H_xi, H_nu, _, _), (dxi, dyi, dxj, dyj) = self._scalar(x)
        out = np.zeros(x.shape[0])
        oi, oj = self._oi, self._oj
        out[oi], out[oi + 1] = H_xi
        out[oj], out[oj + 1] = -H_xi[0], -H_xi[1]
        for k in range(3):  # ψ, β, v of each body, through ν = ṗ_i − ṗ_j
            out[oi + 2 + k] = H_nu[0] * dxi[k] + H_nu[1] * dyi[k]
            out[oj + 2 + k] = -(H_nu[0] * dxj[k] + H_nu[1] * dyj[k])
        return out
