"""The ego-vs-vehicle collision barrier of the highway merge: the rff-CBF (2.23) against a sensed vehicle.

The ego's state is z = [x y ψ β v] (5.24); vehicle j is not part of it. A :class:`TrafficView`
(updated by the env after every step) holds the sensed positions p_j, velocities ṗ_j and
accelerations p̈_j at time t_s; between updates vehicle j is predicted as

    p_j(t) = p_j + ṗ_j·s + ½p̈_j·s²,   ṗ_j(t) = ṗ_j + p̈_j·s,   s = t − t_s,

so the barrier is an explicit function of (t, z) with exact ∂/∂t. With ξ = p_e − p_j(t) and
ν = ṗ_e(z) − ṗ_j(t), ṗ_e(z) = (ẋ, ẏ) of (5.24), the barrier is the relaxed future-focused CBF

    h_ej(t, z) = h_τ̂(ξ, ν) + γ(h0),   γ(h0) = 0.1·h0 (§5.3.2; ``Relaxation(mode="constant")``),
    h0 = ‖ξ‖² − d²  (2.13),  h_τ̂ of (2.17)–(2.19),

computed by :func:`safe_envs.constraints.future_focused.rff_components`; the chain rule gives

    ∂h/∂z = ∂h/∂ξ·∂p_e/∂z + ∂h/∂ν·∂ṗ_e/∂z,   ∂h/∂t = −∂h/∂ξ·ṗ_j(t) − ∂h/∂ν·p̈_j.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.constraints.future_focused import Horizon, Relaxation, rff_components

X, Y, PSI, BETA, V = range(5)


class TrafficView(Protocol):
    """What the barriers read of the traffic: ``t`` and arrays ``positions``, ``velocities``, ``accelerations``
    (N, 2), and ``version``, changed by every update (cached terms are keyed on it)."""

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    version: int


def planar_velocity(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ṗ_e = (ẋ, ẏ) of (5.24) and ∂ṗ_e/∂z, shapes (..., 2) and (..., 2, 5)."""
    psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    sec2 = 1.0 / np.cos(beta) ** 2
    vel = np.stack([v * (c - s * tb), v * (s + c * tb)], axis=-1)
    J = np.zeros(z.shape[:-1] + (2, 5))
    J[..., 0, PSI] = -v * (s + c * tb)
    J[..., 0, BETA] = -v * s * sec2
    J[..., 0, V] = c - s * tb
    J[..., 1, PSI] = v * (c - s * tb)
    J[..., 1, BETA] = v * c * sec2
    J[..., 1, V] = s + c * tb
    return vel, J


class TrafficBarrierTerms:
    """The rff-CBF terms against every vehicle at once (one batched :func:`rff_components` call serves
    the values, gradients and ∂/∂t of all N barriers at a (t, z)).

    The last two (t, z, snapshot) asked are kept: a closed-loop step asks at the step's start
    (the filter's rows), at its end (``info["constraints"]``, then the next step's rows) and again
    at its start with the new snapshot (the RA-CBF's integrator update), so two entries serve
    every repeat.
    """

    def __init__(self, traffic: TrafficView, distance: float, horizon: Horizon, relaxation: Relaxation) -> None:
        self.traffic = traffic
        self.distance = float(distance)
        self.horizon = horizon
        self.relaxation = relaxation
        self._cache: dict[tuple, tuple] = {}

    def vehicles_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_j(t), ṗ_j(t), p̈_j), arrays (N, 2), of the constant-acceleration prediction."""
        tr = self.traffic
        s = float(t) - tr.t
        a = tr.accelerations
        return tr.positions + tr.velocities * s + 0.5 * a * s * s, tr.velocities + a * s, a

    def terms(self, t, z):
        """(h, ∂h/∂z, ∂h/∂t, h0) of every barrier, vehicle axis last: h (..., N), ∂h/∂z (..., N, 5)."""
        z = np.asarray(z, dtype=float)
        key = (float(t), self.traffic.version, z.shape, z.tobytes())
        hit = self._cache.get(key)
        if hit is None:
            hit = self._evaluate(t, z)
            if len(self._cache) >= 2:
                del self._cache[next(iter(self._cache))]  # the older entry
            self._cache[key] = hit
        return hit

    def _evaluate(self, t, z: np.ndarray) -> tuple:
        p, vj, a = self.vehicles_at(t)
        vel, J = planar_velocity(z)
        # ξ = p_e − p_j(t), ν = ṗ_e(z) − ṗ_j(t) component by component, vehicle axis last: (..., N)
        x0, x1 = z[..., None, X] - p[:, 0], z[..., None, Y] - p[:, 1]
        n0, n1 = vel[..., None, 0] - vj[:, 0], vel[..., None, 1] - vj[:, 1]
        H, H_xi, H_nu, h0, _ = rff_components(x0, x1, n0, n1, self.distance**2, self.horizon, self.relaxation)
        # the chain rule of the module docstring; ∂ṗ_e/∂z has no x, y column, so ∂h/∂(x, y) = ∂h/∂ξ
        grad = np.empty(H.shape + (5,))
        grad[..., X], grad[..., Y] = H_xi
        for n in (PSI, BETA, V):
            grad[..., n] = H_nu[0] * J[..., None, 0, n] + H_nu[1] * J[..., None, 1, n]
        dh_dt = -(H_xi[0] * vj[:, 0] + H_xi[1] * vj[:, 1]) - (H_nu[0] * a[:, 0] + H_nu[1] * a[:, 1])
        return H, grad, dh_dt, h0


class VehicleCollisionBarrier(Constraint):
    """h_ej(t, z): the rff-CBF between the ego and traffic vehicle ``index`` (module docstring)."""

    time_varying = True

    def __init__(self, name: str, bank: TrafficBarrierTerms, index: int) -> None:
        self.name = name
        self.bank = bank
        self.index = int(index)

    def value(self, t, x):
        return self.bank.terms(t, x)[0][..., self.index]

    def separation(self, t, x):
        """h0 = ‖p_e − p_j‖² − d² (2.13): the physical collision constraint."""
        return self.bank.terms(t, x)[3][..., self.index]

    def grad(self, t, x):
        return self.bank.terms(t, x)[1][..., self.index, :].copy()

    def time_derivative(self, t, x):
        return self.bank.terms(t, x)[2][..., self.index]
