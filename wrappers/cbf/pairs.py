"""Pair kinematics of many planar bodies in one vectorized pass (thesis §2.2, the ξ, ν, α of (2.13)–(2.20)).

Every collision condition of Chapter 2 is written in the differential position, velocity and
acceleration of a pair of planar bodies,

    ξ_ij = p_i − p_j,   ν_ij = ṗ_i − ṗ_j,   α_ij = p̈_i − p̈_j = α^f_ij + α^g_ij·u,

where p̈ = J_ṗ(z)·(f + g u) by the chain rule through the body's velocity map ṗ(z)
(:class:`safe_envs.constraints.collision.PlanarBody`), f, g the filter's effective drift and free-control
input matrix (:class:`~wrappers.cbf.base.StepContext`). :class:`PairGeometry` binds to a tuple of
:class:`~safe_envs.constraints.collision.PairDistance` constraints, stacks their bodies once, and evaluates
(ξ, ν, α^f, α^g) of all pairs per step with a handful of numpy calls: the bodies' kinematics for
all bicycles at once, then one gather-and-subtract for all pairs. Used by :class:`~wrappers.cbf.future_focused.CollisionCBF` (FF-/RFF-CBF) and the
pair path of :class:`~wrappers.cbf.exponential.ExponentialCBF` (the 0-CBF).

For the few pairs of a small scene (≤ ``SMALL_PAIR_COUNT``, e.g. the intersection's 6) numpy's
per-call overhead on length-6 arrays costs more than the arithmetic, so :meth:`PairGeometry.evaluate_floats`
gives the same quantities as Python floats for the conditions' scalar kernels (tested equal to the
vectorized path); larger scenes use the vectorized :meth:`PairGeometry.evaluate`.

The bodies must describe the model's positions: ṗ(z) of each body equals the position rows of
f(z) and g has no entries in them (true of the bicycle (2.8a-b) and of a point mass).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.constraints.collision import BicycleBody, PairDistance
from safe_envs.errors import ConfigError
from wrappers.cbf.base import StepContext
from wrappers.float_step import state_floats

#: up to this many pairs, conditions run their scalar (Python-float) kernels
SMALL_PAIR_COUNT = 16


@dataclass
class PairState:
    """Component-first pair kinematics: each of ξ, ν, α^f is (2, P); α^g is (2, P, m)."""

    xi: np.ndarray
    nu: np.ndarray
    acc_f: np.ndarray
    acc_g: np.ndarray


class PairGeometry:
    """(ξ, ν, α^f, α^g) of a fixed tuple of PairDistance constraints, vectorized over pairs."""

    def __init__(self, pairs: Sequence[PairDistance]) -> None:
        pairs = tuple(pairs)
        if not pairs or not all(isinstance(c, PairDistance) for c in pairs):
            raise ConfigError(f"PairGeometry needs PairDistance (h0, (2.10)) constraints, got {[type(c).__name__ for c in pairs]}")
        self.pairs = pairs
        bodies = {}
        for c in pairs:
            bodies.setdefault(c.body_i.offset, c.body_i)
            bodies.setdefault(c.body_j.offset, c.body_j)
        self.bodies = [bodies[o] for o in sorted(bodies)]
        slot = {b.offset: k for k, b in enumerate(self.bodies)}
        n_b = len(self.bodies)
        self.I = np.array([slot[c.body_i.offset] for c in pairs])
        self.J = np.array([slot[c.body_j.offset] for c in pairs])
        self.distance = np.array([c.distance for c in pairs])
        self.small = len(pairs) <= SMALL_PAIR_COUNT
        self._pair_slots = list(zip(self.I.tolist(), self.J.tolist()))
        self.distance_sq = [float(d) ** 2 for d in self.distance]
        self.bicycles = all(isinstance(b, BicycleBody) for b in self.bodies)
        offsets = [b.offset for b in self.bodies]
        #: bicycle blocks sit back to back from 0 (MultiBicycle): a reshape replaces the fancy index
        self._contiguous = self.bicycles and offsets == [5 * k for k in range(n_b)]
        if self.bicycles:
            self._block_idx = np.array([np.arange(o, o + 5) for o in offsets])

    def evaluate(self, ctx: StepContext) -> PairState:
        if self.bicycles:
            return self._bicycles(ctx)
        return self._generic(ctx)

    def _bicycles(self, ctx: StepContext) -> PairState:
        """All bicycle bodies at once: ṗ = v(e_x, e_y), e = (cos ψ − sin ψ tan β, sin ψ + cos ψ tan β) (2.8a-b).

        J_ṗ has non-zero columns ψ: (−ẏ, ẋ), β: v sec²β (−sin ψ, cos ψ), v: (e_x, e_y).
        """
        n_b = len(self.bodies)
        x, f, g = ctx.x, ctx.f, ctx.g
        m = g.shape[1]
        if self._contiguous:
            n = 5 * n_b
            blocks = x[:n].reshape(n_b, 5)
            fb = f[:n].reshape(n_b, 5)
            gb = g[:n].reshape(n_b, 5, m)
        else:
            idx = self._block_idx
            blocks, fb, gb = x[idx], f[idx], g[idx]
        psi, beta, v = blocks[:, 2], blocks[:, 3], blocks[:, 4]
        c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
        ex = c - s * tb
        ey = s + c * tb
        vx, vy = v * ex, v * ey
        vsec2 = v / np.cos(beta) ** 2
        # M (B, 2, 3): the ψ, β, v columns of J_ṗ; p̈ = M·(ż_ψ, ż_β, ż_v)
        M = np.empty((n_b, 2, 3))
        M[:, 0, 0] = -vy
        M[:, 1, 0] = vx
        M[:, 0, 1] = -vsec2 * s
        M[:, 1, 1] = vsec2 * c
        M[:, 0, 2] = ex
        M[:, 1, 2] = ey
        Q = np.empty((n_b, 6))
        Q[:, 0:2] = blocks[:, 0:2]
        Q[:, 2] = vx
        Q[:, 3] = vy
        Q[:, 4:6] = (M @ fb[:, 2:5, None])[:, :, 0]
        G = M @ gb[:, 2:5, :]  # (B, 2, m)
        return self._differences(Q, G, m)

    def _generic(self, ctx: StepContext) -> PairState:
        x, f, g = ctx.x, ctx.f, ctx.g
        m = g.shape[1]
        Q = np.empty((len(self.bodies), 6))
        G = np.empty((len(self.bodies), 2, m))
        for k, b in enumerate(self.bodies):
            J = b.velocity_jacobian(x)
            Q[k, 0:2] = b.position(x)
            Q[k, 2:4] = b.velocity(x)
            Q[k, 4:6] = J @ f[b.block]
            G[k] = J @ g[b.block]
        return self._differences(Q, G, m)

    def _differences(self, Q: np.ndarray, G: np.ndarray, m: int) -> PairState:
        I, J = self.I, self.J
        P = (Q[I] - Q[J]).T  # (6, P): rows ξ_x, ξ_y, ν_x, ν_y, α^f_x, α^f_y
        A = (G[I] - G[J]).transpose(1, 0, 2)  # (2, P, m)
        return PairState(xi=P[0:2], nu=P[2:4], acc_f=P[4:6], acc_g=A)

    def evaluate_floats(self, ctx: StepContext) -> list[tuple]:
        """Per pair (ξ_x, ξ_y, ν_x, ν_y, α^f_x, α^f_y, α^g_x (m floats), α^g_y (m floats)), as floats."""
        x, f, g = state_floats(ctx)
        bodies = []
        for b in self.bodies:
            if isinstance(b, BicycleBody):
                bodies.append(_bicycle_floats(b.offset, x, f, g))
            else:
                J = b.velocity_jacobian(ctx.x)
                af = (J @ ctx.f[b.block]).tolist()
                ag = (J @ ctx.g[b.block]).tolist()
                p, v = b.position(ctx.x).tolist(), b.velocity(ctx.x).tolist()
                bodies.append((p[0], p[1], v[0], v[1], af[0], af[1], ag[0], ag[1]))
        out = []
        for i, j in self._pair_slots:
            bi, bj = bodies[i], bodies[j]
            out.append(
                (
                    bi[0] - bj[0],
                    bi[1] - bj[1],
                    bi[2] - bj[2],
                    bi[3] - bj[3],
                    bi[4] - bj[4],
                    bi[5] - bj[5],
                    [a - b for a, b in zip(bi[6], bj[6])],
                    [a - b for a, b in zip(bi[7], bj[7])],
                )
            )
        return out


def _bicycle_floats(o: int, x: list, f: list, g: list) -> tuple:
    """(p_x, p_y, ṗ_x, ṗ_y, p̈^f_x, p̈^f_y, p̈^g_x, p̈^g_y) of the bicycle block at offset o (as in :meth:`PairGeometry._bicycles`)."""
    psi, beta, v = x[o + 2], x[o + 3], x[o + 4]
    c, s, tb = math.cos(psi), math.sin(psi), math.tan(beta)
    ex, ey = c - s * tb, s + c * tb
    vx, vy = v * ex, v * ey
    cb = math.cos(beta)
    vsec2 = v / (cb * cb)
    m00, m01, m02 = -vy, -vsec2 * s, ex
    m10, m11, m12 = vx, vsec2 * c, ey
    fp, fb, fv = f[o + 2], f[o + 3], f[o + 4]
    rows = zip(g[o + 2], g[o + 3], g[o + 4])
    agx, agy = [], []
    for gp, gb, gv in rows:
        agx.append(m00 * gp + m01 * gb + m02 * gv)
        agy.append(m10 * gp + m11 * gb + m12 * gv)
    return x[o], x[o + 1], vx, vy, m00 * fp + m01 * fb + m02 * fv, m10 * fp + m11 * fb + m12 * fv, agx, agy
