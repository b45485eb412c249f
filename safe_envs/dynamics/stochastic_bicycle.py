"""The stochastic bicycle (5.24) of the highway merge: dz = (f(z) + g(z)u)dt + σ dw.

f, g are the dynamic bicycle's (2.8) (:class:`~safe_envs.dynamics.bicycle.DynamicBicycle`); the
diffusion is constant and diagonal, σ = diag(0, 0, 0, σ_ω, σ_a) in the thesis order [x y ψ β v]:
the thesis writes σ = [0 0 0 σ_a σ_ω] in the author's code order [x y ψ v β] (σ_a acts on v̇, σ_ω
on β̇; docs/highway_merge.md §Noise), with w the 5-D standard Wiener process.
"""

from __future__ import annotations

import numpy as np

from safe_envs.dynamics.bicycle import BETA, PSI, V, DynamicBicycle
from safe_envs.errors import ConfigError
from safe_envs.expressions import SourceContext


def bicycle_source(x: list[str], code: SourceContext) -> dict[str, str]:
    """Source names for the trigonometric terms of (2.8a-c) at the state named ``x``, computed once
    per step and shared by the model and every highway barrier that asks (the same keys give the
    same variables; unused ones are dropped from the generated code): ``c, s`` = cos ψ, sin ψ, ``tb`` =
    tan β, ``sec2`` = 1/cos²β, ``xdot, ydot`` = v(cos ψ − sin ψ tan β), v(sin ψ + cos ψ tan β), and
    their derivatives ``dx_dpsi`` … ``dy_dv``. The float operations are those of
    :meth:`DynamicBicycle.velocity` and :func:`safe_envs.constraints.moving_vehicle.planar_velocity`
    (``math`` and numpy agree on cos, sin, tan; ``** 2`` of one float as numpy's scalar power)."""
    psi, beta, v = x[PSI], x[BETA], x[V]
    once = code.once
    c, s = once(("bicycle", "cos", psi), f"math.cos({psi})"), once(("bicycle", "sin", psi), f"math.sin({psi})")
    tb = once(("bicycle", "tan", beta), f"math.tan({beta})")
    sec2 = once(("bicycle", "sec2", beta), f"1.0 / math.cos({beta}) ** 2")
    key = ("bicycle", psi, beta, v)
    return {
        "c": c,
        "s": s,
        "tb": tb,
        "sec2": sec2,
        "xdot": once(key + ("xdot",), f"{v} * ({c} - {s} * {tb})"),
        "ydot": once(key + ("ydot",), f"{v} * ({s} + {c} * {tb})"),
        # ∂(ẋ, ẏ)/∂(ψ, β, v), the entries of planar_velocity's J (row 0: ẋ, row 1: ẏ)
        "dx_dpsi": once(key + ("dx_dpsi",), f"-{v} * ({s} + {c} * {tb})"),
        "dx_dbeta": once(key + ("dx_dbeta",), f"-{v} * {s} * {sec2}"),
        "dx_dv": once(key + ("dx_dv",), f"{c} - {s} * {tb}"),
        "dy_dpsi": once(key + ("dy_dpsi",), f"{v} * ({c} - {s} * {tb})"),
        "dy_dbeta": once(key + ("dy_dbeta",), f"{v} * {c} * {sec2}"),
        "dy_dv": once(key + ("dy_dv",), f"{s} + {c} * {tb}"),
    }


class StochasticBicycle(DynamicBicycle):
    """(5.24): the bicycle (2.8) with σ(z) = diag(0, 0, 0, σ_ω, σ_a) (thesis order)."""

    noise_dim = 5
    constant_diffusion = True

    def __init__(self, sigma_omega: float, sigma_a: float, lr: float = 1.0) -> None:
        super().__init__(lr)
        if sigma_omega < 0 or sigma_a < 0:
            raise ConfigError(f"noise intensities must be non-negative, got σ_ω={sigma_omega}, σ_a={sigma_a}")
        self.sigma = np.zeros((5, 5))
        self.sigma[BETA, BETA] = float(sigma_omega)
        self.sigma[V, V] = float(sigma_a)

    def diffusion(self, x):
        return np.broadcast_to(self.sigma, np.shape(x)[:-1] + (5, 5))

    def expressions(self, x, code):
        """f and g of (2.8) as source for the compiled filter step: the float operations of
        :meth:`DynamicBicycle.f` (ψ̇ = v·tan β / l_r) and the constant g (β̇ = ω, v̇ = a)."""
        terms = bicycle_source(x, code)
        f = [terms["xdot"], terms["ydot"], f"{x[V]} * {terms['tb']} / {code.constant(self.lr)}", "0.0", "0.0"]
        g = [["0.0", "0.0"], ["0.0", "0.0"], ["0.0", "0.0"], ["1.0", "0.0"], ["0.0", "1.0"]]
        return f, g
