"""Corridor barriers for a planar body on a predicted point (thesis (6.57), §6.4.2.1).

Both barriers evaluate a wall function at the body's *predicted* position P = p + τṗ (the
future-focused idea of Chapter 2 applied to walls): with τ = 1 s, P = (x + ẋ, y + ẏ) as in (6.57).
Because ṗ depends on ψ, β and v, ∂h/∂x·g ≠ 0 through β and v, i.e. the barriers have relative
degree one w.r.t. (ω, a) of the dynamic bicycle (6.55).

* :class:`CorridorBarrier` — (6.57): h_c = s·(m_L ξ + b_L − η)(m_R ξ + b_R − η) with the two wall
  lines η = m ξ + b. ``axis="x"`` is the printed form, (ξ, η) = (X, Y); ``axis="y"`` exchanges the
  roles, (ξ, η) = (Y, X), for a corridor running along y (walls x = m y + b). ``sign`` s: as printed
  (s = +1) the product is positive where P is on the same side of both lines (between two crossing
  lines); for the strip between a left and a right wall it is negative inside, so the warehouse uses
  s = −1 (docs/warehouse.md §Corridor).
* :class:`FunnelCorridorBarrier` — the author's switched parameterization (docs/warehouse.md
  §Corridor): a funnel h_f(q) = (R + (y − b)/m)² − x² outside the crossing band |y| < y_s and the
  straight corridor h_o(q) = (w − x)(w + x) inside it, each relaxed as c₀·h(p) + c₁·h(P).
"""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.constraints.collision import BicycleBody
from safe_envs.errors import ConfigError

AXES = ("x", "y")


def predicted_point(body: BicycleBody, x: np.ndarray, lookahead: float) -> tuple[np.ndarray, np.ndarray]:
    """P = p + τṗ and ∂P/∂(block), shapes (..., 2) and (..., 2, 5) (the predicted point of (6.57))."""
    J = lookahead * body.velocity_jacobian(x)
    J[..., 0, 0] += 1.0
    J[..., 1, 1] += 1.0
    return body.position(x) + lookahead * body.velocity(x), J


class _BodyBarrier(Constraint):
    """A wall barrier on one body's block of the joint state, evaluated with look-ahead τ."""

    relative_degree = 1

    def __init__(self, name: str, body: BicycleBody, state_dim: int, lookahead: float) -> None:
        if not lookahead > 0:
            raise ConfigError(f"{name}: the look-ahead τ must be positive, got {lookahead}")
        if body.offset + body.size > state_dim:
            raise ConfigError(f"{name}: body block {body.block} lies outside a state of dimension {state_dim}")
        self.name, self.body, self.state_dim, self.lookahead = name, body, int(state_dim), float(lookahead)

    def _to_state(self, x: np.ndarray, block_grad: np.ndarray) -> np.ndarray:
        out = np.zeros(x.shape)
        out[..., self.body.block] = block_grad
        return out


class CorridorBarrier(_BodyBarrier):
    """h_c = s·(m_L ξ + b_L − η)(m_R ξ + b_R − η) on the predicted point (6.57); see the module docstring."""

    def __init__(
        self,
        name: str,
        body: BicycleBody,
        state_dim: int,
        m_left: float,
        b_left: float,
        m_right: float,
        b_right: float,
        axis: str = "x",
        sign: float = 1.0,
        lookahead: float = 1.0,
    ) -> None:
        super().__init__(name, body, state_dim, lookahead)
        if axis not in AXES:
            raise ConfigError(f"{name}: axis must be one of {AXES}, got {axis!r}")
        if sign not in (1.0, -1.0):
            raise ConfigError(f"{name}: sign must be +1 or −1, got {sign}")
        self.m_left, self.b_left, self.m_right, self.b_right = float(m_left), float(b_left), float(m_right), float(b_right)
        self.axis, self.sign = axis, float(sign)

    def _wall(self, x, P):
        xi, eta = (P[..., 0], P[..., 1]) if self.axis == "x" else (P[..., 1], P[..., 0])
        left = self.m_left * xi + self.b_left - eta
        right = self.m_right * xi + self.b_right - eta
        d_xi = self.sign * (self.m_left * right + self.m_right * left)
        d_eta = -self.sign * (left + right)
        dP = np.stack([d_xi, d_eta] if self.axis == "x" else [d_eta, d_xi], axis=-1)
        return self.sign * left * right, dP

    def value(self, t, x):
        x = np.asarray(x, dtype=float)
        return self._wall(x, predicted_point(self.body, x, self.lookahead)[0])[0]

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        P, J = predicted_point(self.body, x, self.lookahead)
        return self._to_state(x, np.einsum("...k,...kn->...n", self._wall(x, P)[1], J))


class FunnelCorridorBarrier(_BodyBarrier):
    """The author's funnel/corridor walls, relaxed on the current and predicted points (docs/warehouse.md §Corridor).

    With q = (x, y): funnel h_f(q) = (R + (y − b)/m)² − x² for |y_now| ≥ y_s, corridor
    h_o(q) = (w − x)(w + x) for |y_now| < y_s (the switch reads the current y, so h jumps there);
    h = c₀·h(p) + c₁·h(P) with (c₀, c₁) = ``funnel_gains`` or ``corridor_gains``.
    """

    def __init__(
        self,
        name: str,
        body: BicycleBody,
        state_dim: int,
        slope: float = 3.0,
        intercept: float = 0.0,
        neck: float = 0.5,
        half_width: float = 1.0,
        switch_y: float = 3.0,
        funnel_gains: tuple[float, float] = (0.05, 10.0),
        corridor_gains: tuple[float, float] = (0.05, 1.0),
        lookahead: float = 1.0,
    ) -> None:
        super().__init__(name, body, state_dim, lookahead)
        if slope == 0 or not half_width > 0 or not switch_y > 0:
            raise ConfigError(f"{name}: funnel needs slope ≠ 0, half_width > 0, switch_y > 0")
        self.slope, self.intercept, self.neck = float(slope), float(intercept), float(neck)
        self.half_width, self.switch_y = float(half_width), float(switch_y)
        self.funnel_gains = tuple(float(c) for c in funnel_gains)
        self.corridor_gains = tuple(float(c) for c in corridor_gains)

    def _funnel(self, q):
        r = self.neck + (q[..., 1] - self.intercept) / self.slope
        h = r * r - q[..., 0] ** 2
        return h, np.stack([-2.0 * q[..., 0], 2.0 * r / self.slope], axis=-1)

    def _corridor(self, q):
        w = self.half_width
        h = (w - q[..., 0]) * (w + q[..., 0])
        return h, np.stack([-2.0 * q[..., 0], np.zeros(np.shape(q)[:-1])], axis=-1)

    def _parts(self, x):
        p = self.body.position(x)
        P, J = predicted_point(self.body, x, self.lookahead)
        inside = np.abs(p[..., 1]) < self.switch_y
        hf_p, gf_p = self._funnel(p)
        hf_P, gf_P = self._funnel(P)
        ho_p, go_p = self._corridor(p)
        ho_P, go_P = self._corridor(P)
        (a0, a1), (c0, c1) = self.funnel_gains, self.corridor_gains
        h = np.where(inside, c0 * ho_p + c1 * ho_P, a0 * hf_p + a1 * hf_P)
        g_now = np.where(inside[..., None], c0 * go_p, a0 * gf_p)
        g_pred = np.where(inside[..., None], c1 * go_P, a1 * gf_P)
        return h, g_now, g_pred, J

    def value(self, t, x):
        return self._parts(np.asarray(x, dtype=float))[0]

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        _, g_now, g_pred, J = self._parts(x)
        block = np.einsum("...k,...kn->...n", g_pred, J)
        block[..., :2] += g_now
        return self._to_state(x, block)
