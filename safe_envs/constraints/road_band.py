"""The road barrier of the highway merge (thesis §5.3.2): stay inside the lane band you are on.

A straight band of the plane is described vertically: its centre line y = y_l + x·tanθ and its
vertical half-extent a = w/(2cosθ) for a band of width w at the angle θ (:class:`LaneBand`).
With the predicted lateral position ŷ(τ) = y + ẏ(z)·τ (ẏ the bicycle's (5.24) ẏ, x not predicted,
as the thesis writes it) the barrier is

    h_{r,0}(z, τ) = a² − (ŷ(τ) − y_l − x·tanθ)²,        h_r(z) = h_{r,0}(z, 0) + h_{r,0}(z, 1),

positive exactly when ŷ(τ) lies inside the band. The thesis prints h_{r,0} = −(x tanθ + w/(2cosθ) −
(ŷ − y_l))², which is ≤ 0 everywhere (so B_r = e^{−h_r} ≥ 1 would never be safe); the form above
moves the half-width out of the square, the band the printed expression's terms describe (the
author's prototype used the equivalent product (upper − y)(y − lower); docs/highway_merge.md §Road).

:class:`RoadBarrier` switches band by the ego's y: the highway band (both lanes) on or above the
highway's lower edge, the on-ramp's band below it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.dynamics.stochastic_bicycle import bicycle_source
from safe_envs.expressions import SourceContext

X, Y, PSI, BETA, V = range(5)


@dataclass(frozen=True)
class LaneBand:
    """|y − y_l − x·tanθ| ≤ a: ``offset`` y_l, ``slope`` tanθ, ``half_height`` a = w/(2cosθ)."""

    offset: float
    slope: float
    half_height: float

    def lateral(self, x, y):
        """y − y_l − x·tanθ: the vertical offset from the band's centre line."""
        return np.asarray(y) - self.offset - np.asarray(x) * self.slope


def lateral_velocity_hessian(z: np.ndarray) -> np.ndarray:
    """∂²ẏ/∂z² of ẏ = v(sinψ + cosψ tanβ) (5.24), shape (..., 5, 5) (nonzero in the ψ, β, v block)."""
    psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    sec2 = 1.0 / np.cos(beta) ** 2
    H = np.zeros(z.shape + (5,))
    H[..., PSI, PSI] = -v * (s + c * tb)
    H[..., PSI, BETA] = H[..., BETA, PSI] = -v * s * sec2
    H[..., PSI, V] = H[..., V, PSI] = c - s * tb
    H[..., BETA, BETA] = 2.0 * v * c * sec2 * tb
    H[..., BETA, V] = H[..., V, BETA] = c * sec2
    return H


def lateral_velocity(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ẏ = v(sinψ + cosψ tanβ) of (5.24) and its gradient over z = [x y ψ β v], shape (..., 5)."""
    psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    ydot = v * (s + c * tb)
    grad = np.zeros(z.shape)
    grad[..., PSI] = v * (c - s * tb)
    grad[..., BETA] = v * c / np.cos(beta) ** 2
    grad[..., V] = s + c * tb
    return ydot, grad


class RoadBarrier(Constraint):
    """h_r(z) = Σ_τ h_{r,0}(z, τ) over the band the ego is on (thesis §5.3.2, see the module docstring)."""

    def __init__(self, name: str, highway: LaneBand, ramp: LaneBand, switch_y: float, taus: Sequence[float] = (0.0, 1.0)) -> None:
        self.name = name
        self.highway, self.ramp = highway, ramp
        self.switch_y = float(switch_y)
        self.taus = tuple(float(t) for t in taus)
        self._cache: dict[tuple, tuple] = {}

    def _bands(self, z: np.ndarray):
        """Per state: (y_l, tanθ, a) of the band the ego is on."""
        on_hw = z[..., Y] >= self.switch_y
        pick = lambda a, b: np.where(on_hw, a, b)  # noqa: E731
        return pick(self.highway.offset, self.ramp.offset), pick(self.highway.slope, self.ramp.slope), pick(self.highway.half_height, self.ramp.half_height)

    def _terms(self, z):
        """(h_r, ∂h_r/∂z); the last two states asked are kept (a closed-loop step asks for the value,
        then the gradient, at its start and end, and again at its start for the RA-CBF's integrator)."""
        z = np.asarray(z, dtype=float)
        key = (z.shape, z.tobytes())
        hit = self._cache.get(key)
        if hit is None:
            hit = self._evaluate(z)
            if len(self._cache) >= 2:
                del self._cache[next(iter(self._cache))]  # the older entry
            self._cache[key] = hit
        return hit

    def _evaluate(self, z: np.ndarray):
        offset, slope, a = self._bands(z)
        ydot, dydot = lateral_velocity(z)
        value = np.zeros(z.shape[:-1])
        grad = np.zeros(z.shape)
        for tau in self.taus:
            d = z[..., Y] + ydot * tau - offset - z[..., X] * slope
            value = value + a * a - d * d
            dd = tau * dydot
            dd[..., X] -= slope
            dd[..., Y] += 1.0
            grad = grad - 2.0 * d[..., None] * dd
        return value, grad

    def hessian(self, t, x):
        """∂²h_r/∂z² = −2Σ_τ (∇d_τ∇d_τᵀ + d_τ·τ∇²ẏ), d_τ = ŷ(τ) − y_l − x·tanθ (within a band; the switch is a jump)."""
        z = np.asarray(x, dtype=float)
        offset, slope, _ = self._bands(z)
        ydot, dydot = lateral_velocity(z)
        d2ydot = lateral_velocity_hessian(z)
        out = np.zeros(z.shape + (5,))
        for tau in self.taus:
            d = z[..., Y] + ydot * tau - offset - z[..., X] * slope
            dd = tau * dydot
            dd[..., X] -= slope
            dd[..., Y] += 1.0
            out = out - 2.0 * (dd[..., :, None] * dd[..., None, :] + (d * tau)[..., None, None] * d2ydot)
        return out

    def value(self, t, x):
        return self._terms(x)[0].copy()

    def grad(self, t, x):
        return self._terms(x)[1].copy()

    def expression(self, x, code):
        """(h_r, ∂h_r/∂z, 0) as source for the compiled filter step: the band picked by y as in
        :meth:`_bands`, then the float operations of :meth:`_evaluate` tau by tau (d_τ, a² − d_τ²,
        grad − 2d_τ·∂d_τ). Where τ·∂ẏ vanishes structurally (τ = 0) the ψ, β, v terms are dropped:
        they are ±0 there, so only a zero's sign can differ from the array method's."""
        c, once, key = code.constant, code.once, ("road", id(self))
        hw, rp = self.highway, self.ramp
        on = once(key + ("on",), f"{x[Y]} >= {c(self.switch_y)}")
        pick = lambda name, a, b: once(key + (name,), f"({c(a)} if {on} else {c(b)})")  # noqa: E731
        offset, slope = pick("offset", hw.offset, rp.offset), pick("slope", hw.slope, rp.slope)
        a2 = pick("a2", hw.half_height * hw.half_height, rp.half_height * rp.half_height)
        bike = bicycle_source(x, code)
        v = x[V]
        # ∂ẏ/∂(ψ, β, v) of lateral_velocity (its ∂/∂β divides by cos²β where planar_velocity multiplies by sec²β)
        dydot = {PSI: bike["dy_dpsi"], BETA: once(key + ("dbeta",), f"{v} * {bike['c']} / math.cos({x[BETA]}) ** 2"), V: bike["dy_dv"]}
        value, grad = None, ["0.0"] * len(x)
        for k, tau in enumerate(self.taus):
            ahead = bike["ydot"] if tau == 1.0 else f"{bike['ydot']} * {c(tau)}"
            d = once(key + ("d", k), f"{x[Y]} + {ahead} - {offset} - {x[X]} * {slope}")
            value = f"{a2} - {d} * {d}" if value is None else f"{value} + {a2} - {d} * {d}"
            dd = {X: f"(0.0 - {slope})", Y: None}
            if tau != 0.0:
                dd.update({n: (e if tau == 1.0 else f"{c(tau)} * {e}") for n, e in dydot.items()})
            for n, e in dd.items():
                step = f"2.0 * {d}" if e is None else f"2.0 * {d} * {e}"
                grad[n] = f"-({step})" if grad[n] == "0.0" else f"{grad[n]} - {step}"
        return value if value is not None else "0.0", grad, "0.0"
