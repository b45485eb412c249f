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

    ∂h/∂z = ∂h/∂ξ·∂p_e/∂z + ∂h/∂ν·∂ṗ_e/∂z,   ∂h/∂t = −∂h/∂ξ·ṗ_j(t) − ∂h/∂ν·p̈_j,

and, with w = (ξ, ν) and D = ∂w/∂z = [P; J] (P = [I₂ 0], J = ∂ṗ_e/∂z),

    ∂²h/∂z² = Dᵀ·∂²h/∂w²·D + Σ_k ∂h/∂ν_k·∂²ṗ_{e,k}/∂z²

(:func:`rff_hessian` gives ∂²h/∂w², needed by the RA-CBF's second-order terms, (5.3)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.constraints.future_focused import Horizon, Relaxation, rff_components
from safe_envs.dynamics.stochastic_bicycle import bicycle_source
from safe_envs.expressions import SourceContext

X, Y, PSI, BETA, V = range(5)


class TrafficView(Protocol):
    """What the barriers read of the traffic: ``t`` and arrays ``positions``, ``velocities``, ``accelerations``
    (N, 2), and ``version``, changed by every update (the barriers copy the data once per version and
    key their cached terms on it, so data must change only together with the version)."""

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    version: int


def rff_hessian(x0, x1, n0, n1, d2: float, horizon: Horizon, relaxation: Relaxation) -> np.ndarray:
    """∂²H/∂w² of the RFF-CBF H = h_τ̂ + k0·h0 (2.17)–(2.19), (2.23) over w = (ξ, ν), shape (..., 4, 4).

    With r = ξ + τ̂ν (so h_τ̂ = ‖r‖² − d², (2.17)), M = ∂r/∂w at fixed τ̂ = [I τ̂I]:
    ∂²h_τ̂ = 2MᵀM + 2(Mᵀν∇τ̂ᵀ + ∇τ̂νᵀM) + 2(E_νᵀr∇τ̂ᵀ + ∇τ̂rᵀE_ν) + 2(ν·ν)∇τ̂∇τ̂ᵀ + 2(r·ν)∇²τ̂,
    ∇τ̂ = τ̂'·∇τ̂*, ∇²τ̂ = τ̂''·∇τ̂*∇τ̂*ᵀ + τ̂'·∇²τ̂* with τ̂* = −a/(b + ε), a = ξ·ν, b = ν·ν (2.19) and
    τ̂(τ̂*) of (2.18). The relaxation adds k0·∂²h0 (constant k0) and, for k0 = c·max(τ̂ − 1, ε0) where it
    does not saturate, c·(∇τ̂∇h0ᵀ + ∇h0∇τ̂ᵀ + h0∇²τ̂) (exact off the kink). This is H's own Hessian for either
    ``saturated_rate``: the author's "kept" rate term is a gradient quirk, not part of H.
    """
    x0, x1, n0, n1 = np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in (x0, x1, n0, n1)))
    shape = x0.shape
    xi, nu = np.stack([x0, x1], -1), np.stack([n0, n1], -1)
    a = x0 * n0 + x1 * n1
    b = n0 * n0 + n1 * n1
    den = b + horizon.eps
    ts = -a / den
    k, tau_bar = horizon.k, horizon.tau_bar
    th0, thb = np.tanh(k * ts), np.tanh(k * (ts - tau_bar))
    k0, dk0, ddk0 = 0.5 + 0.5 * th0, 0.5 * k * (1.0 - th0 * th0), -k * k * th0 * (1.0 - th0 * th0)
    kb, dkb, ddkb = 0.5 + 0.5 * thb, 0.5 * k * (1.0 - thb * thb), -k * k * thb * (1.0 - thb * thb)
    tb = tau_bar - ts
    tau = ts * k0 + tb * kb
    d1 = k0 - kb + ts * dk0 + tb * dkb  # τ̂'(τ̂*)
    d2t = 2.0 * dk0 - 2.0 * dkb + ts * ddk0 + tb * ddkb  # τ̂''(τ̂*)
    zero2 = np.zeros(shape + (2,))
    grad_a = np.concatenate([nu, xi], -1)  # ∇(ξ·ν)
    grad_b = np.concatenate([zero2, 2.0 * nu], -1)  # ∇(ν·ν)
    eye2 = np.broadcast_to(np.eye(2), shape + (2, 2))
    zeros22 = np.zeros(shape + (2, 2))
    hess_a = np.block([[zeros22, eye2], [eye2, zeros22]])
    hess_b = np.block([[zeros22, zeros22], [zeros22, 2.0 * eye2]])
    outer = lambda u, w: u[..., :, None] * w[..., None, :]  # noqa: E731
    sc = lambda c: np.asarray(c)[..., None]  # noqa: E731
    grad_ts = -grad_a / sc(den) + sc(a) * grad_b / sc(den * den)
    hess_ts = (
        -hess_a / sc(sc(den))
        + (outer(grad_a, grad_b) + outer(grad_b, grad_a)) / sc(sc(den * den))
        + sc(sc(a / (den * den))) * hess_b
        - sc(sc(2.0 * a / den**3)) * outer(grad_b, grad_b)
    )
    grad_tau = sc(d1) * grad_ts
    hess_tau = sc(sc(d2t)) * outer(grad_ts, grad_ts) + sc(sc(d1)) * hess_ts
    r = xi + sc(tau) * nu
    M = np.concatenate([eye2, sc(sc(tau)) * eye2], -1)  # (..., 2, 4)
    Mt_nu = np.concatenate([nu, sc(tau) * nu], -1)
    E_r = np.concatenate([zero2, r], -1)  # E_νᵀ r
    r_nu = r[..., 0] * n0 + r[..., 1] * n1
    hess = (
        2.0 * np.einsum("...ki,...kj->...ij", M, M)
        + 2.0 * (outer(Mt_nu, grad_tau) + outer(grad_tau, Mt_nu))
        + 2.0 * (outer(E_r, grad_tau) + outer(grad_tau, E_r))
        + 2.0 * sc(sc(b)) * outer(grad_tau, grad_tau)
        + 2.0 * sc(sc(r_nu)) * hess_tau
    )
    hess_h0 = np.block([[2.0 * eye2, zeros22], [zeros22, zeros22]])
    if relaxation.mode == "constant":
        return hess + relaxation.gain * hess_h0
    over = tau - relaxation.offset
    gain_k0 = relaxation.gain * np.maximum(over, relaxation.floor)
    active = over > relaxation.floor
    h0 = x0 * x0 + x1 * x1 - d2
    grad_h0 = np.concatenate([2.0 * xi, zero2], -1)
    rate = relaxation.gain * active
    return hess + sc(sc(gain_k0)) * hess_h0 + sc(sc(rate)) * (outer(grad_tau, grad_h0) + outer(grad_h0, grad_tau) + sc(sc(h0)) * hess_tau)


def planar_velocity_hessian(z: np.ndarray) -> np.ndarray:
    """∂²ṗ_e/∂z² of ṗ_e = (ẋ, ẏ) (5.24), shape (..., 2, 5, 5) (nonzero in the ψ, β, v block)."""
    psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    sec2 = 1.0 / np.cos(beta) ** 2
    H = np.zeros(z.shape[:-1] + (2, 5, 5))
    # ẋ = v(cosψ − sinψ tanβ)
    H[..., 0, PSI, PSI] = -v * (c - s * tb)
    H[..., 0, PSI, BETA] = H[..., 0, BETA, PSI] = -v * c * sec2
    H[..., 0, PSI, V] = H[..., 0, V, PSI] = -(s + c * tb)
    H[..., 0, BETA, BETA] = -2.0 * v * s * sec2 * tb
    H[..., 0, BETA, V] = H[..., 0, V, BETA] = -s * sec2
    # ẏ = v(sinψ + cosψ tanβ)
    H[..., 1, PSI, PSI] = -v * (s + c * tb)
    H[..., 1, PSI, BETA] = H[..., 1, BETA, PSI] = -v * s * sec2
    H[..., 1, PSI, V] = H[..., 1, V, PSI] = c - s * tb
    H[..., 1, BETA, BETA] = 2.0 * v * c * sec2 * tb
    H[..., 1, BETA, V] = H[..., 1, V, BETA] = c * sec2
    return H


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


def elementwise_tanh(a):
    """tanh of every entry with ``math.tanh``: the one tanh of the barrier's array methods and of the
    compiled step's source (numpy's float64 tanh differs from ``math.tanh`` in the last bit for about a
    quarter of arguments, which would make ``info["constraints"]`` differ from :meth:`value`)."""
    if np.ndim(a) == 0:
        return math.tanh(a)
    return np.array([math.tanh(v) for v in np.ravel(a).tolist()]).reshape(np.shape(a))


@dataclass(frozen=True)
class Sensing:
    """One traffic update as the barriers read it: its ``version`` and time ``t`` and copies of the
    positions, velocities and accelerations (N, 2); ``floats`` holds them as Python floats, vehicle by
    vehicle [p_x, p_y, ṗ_x, ṗ_y, p̈_x, p̈_y], and ``buffer`` is [s, floats…] as one contiguous float64
    array (its entry 0 is rewritten by every :meth:`SensedTraffic.native_array` call)."""

    version: int
    t: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    floats: list[float]
    buffer: np.ndarray

    @classmethod
    def of(cls, traffic: TrafficView) -> Sensing:
        """A copy of the traffic's current data."""
        p, v, a = traffic.positions.copy(), traffic.velocities.copy(), traffic.accelerations.copy()
        flat = np.concatenate([p, v, a], axis=1).astype(float).ravel()
        return cls(traffic.version, float(traffic.t), p, v, a, flat.tolist(), np.concatenate([[0.0], flat]))


class SensedTraffic:
    """The traffic prediction's inputs at a time t as floats, for the compiled filter step: [s, then per
    vehicle p_x, p_y, ṗ_x, ṗ_y, p̈_x, p̈_y] of the sensing t reads (:meth:`TrafficBarrierTerms.sensing`),
    s = t − t_s. The generated source computes p_j(t), ṗ_j(t) from them
    (:meth:`TrafficBarrierTerms.expression`), so the native kernel does too; the call gives a list (the
    CPython step) and :meth:`native_array` the same floats as one float64 array, which the kernel reads
    in place (nothing is packed per step)."""

    def __init__(self, terms: TrafficBarrierTerms) -> None:
        self.terms = terms

    def __call__(self, t: float) -> list[float]:
        sensed = self.terms.sensing(t)
        return [float(t) - sensed.t, *sensed.floats]

    def native_array(self, t: float) -> np.ndarray:
        """The call's floats as a contiguous float64 array, valid until the next call (entry 0, s, is
        written in place)."""
        sensed = self.terms.sensing(t)
        out = sensed.buffer
        out[0] = float(t) - sensed.t
        return out


class TrafficBarrierTerms:
    """The rff-CBF terms against every vehicle at once (one batched :func:`rff_components` call serves
    the values, gradients and ∂/∂t of all N barriers at a (t, z)).

    **Which sensing a time t reads.** The barriers at time t predict from the sensing that was live when
    t was first asked, if the traffic has been updated once since (past t): a closed-loop step asks at
    its start t (the filter's rows), the env then updates the traffic to t + Δt, and the RA-CBF's
    integrator I_L (5.11) asks again at t — and gets the barrier the filter saw, not one extrapolated
    backwards from the new data. Any other time reads the live traffic.

    The last two (t, z, sensing) asked are kept: a closed-loop step asks at the step's start (the
    filter's rows), at its end (``info["constraints"]``, then the next step's rows) and again at its
    start (the integrator update), so two entries serve every repeat.
    """

    def __init__(self, traffic: TrafficView, distance: float, horizon: Horizon, relaxation: Relaxation) -> None:
        self.traffic = traffic
        self.distance = float(distance)
        self.horizon = horizon
        self.relaxation = relaxation
        self._cache: dict[tuple, tuple] = {}
        self._live: Sensing | None = None
        # the last two times asked and the sensing each read (two slots, older and newer: cheaper than a dict)
        self._older: tuple[float | None, Sensing | None] = (None, None)
        self._newer: tuple[float | None, Sensing | None] = (None, None)
        #: the prediction's inputs as floats, for the compiled step's source (:meth:`expression`)
        self.sensed = SensedTraffic(self)

    def sensing(self, t: float) -> Sensing:
        """The traffic data the barriers at time ``t`` predict from (class docstring)."""
        tr, t = self.traffic, float(t)
        # a time matches a slot as a dict key would: the same object (a NaN too) or an equal float
        newer_t, kept = self._newer
        newer = t is newer_t or t == newer_t
        if not newer:
            older_t, kept = self._older
        asked = newer or t is older_t or t == older_t
        if asked and tr.t > t and kept.version == tr.version - 1:
            return kept
        live = self._live
        if live is None or live.version != tr.version:
            live = self._live = Sensing.of(tr)
        if newer:
            self._newer = (t, live)
        elif asked:
            self._older = (t, live)
        else:  # a new time replaces the older one
            self._older, self._newer = self._newer, (t, live)
        return live

    def vehicles_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_j(t), ṗ_j(t), p̈_j), arrays (N, 2), of the constant-acceleration prediction."""
        sensed = self.sensing(t)
        s = float(t) - sensed.t
        a = sensed.accelerations
        return sensed.positions + sensed.velocities * s + 0.5 * a * s * s, sensed.velocities + a * s, a

    def terms(self, t, z):
        """(h, ∂h/∂z, ∂h/∂t, h0) of every barrier, vehicle axis last: h (..., N), ∂h/∂z (..., N, 5)."""
        z = np.asarray(z, dtype=float)
        key = (float(t), self.sensing(t).version, z.shape, z.tobytes())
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
        H, H_xi, H_nu, h0, _ = rff_components(x0, x1, n0, n1, self.distance**2, self.horizon, self.relaxation, tanh=elementwise_tanh)
        # the chain rule of the module docstring; ∂ṗ_e/∂z has no x, y column, so ∂h/∂(x, y) = ∂h/∂ξ
        grad = np.empty(H.shape + (5,))
        grad[..., X], grad[..., Y] = H_xi
        for n in (PSI, BETA, V):
            grad[..., n] = H_nu[0] * J[..., None, 0, n] + H_nu[1] * J[..., None, 1, n]
        dh_dt = -(H_xi[0] * vj[:, 0] + H_xi[1] * vj[:, 1]) - (H_nu[0] * a[:, 0] + H_nu[1] * a[:, 1])
        return H, grad, dh_dt, h0

    def expression(self, index: int, x: list[str], code: SourceContext) -> tuple[str, list[str], str] | None:
        """(h_ej, ∂h_ej/∂z, ∂h_ej/∂t) of vehicle ``index`` as source, the float operations of
        :meth:`_evaluate` and :func:`rff_components` one vehicle at a time (``math.tanh`` as
        :func:`elementwise_tanh`), the prediction of :meth:`vehicles_at` included: the sensed floats come
        from one :class:`SensedTraffic` call per step. None for the τ̂-scaled relaxation (the highway's is
        constant): its barriers are called instead."""
        if self.relaxation.mode != "constant":
            return None
        c, once = code.constant, code.once
        key = ("vehicle", id(self), index)

        def let(name: str, expr: str) -> str:
            return once(key + (name,), expr)

        sensed = once(("vehicles", id(self)), f"{code.bind('sensed_traffic', self.sensed)}(t)")
        s = once(("vehicles-s", id(self)), f"{sensed}[0]")
        p0x, p0y, v0x, v0y, ax, ay = (let(f"sensed{k}", f"{sensed}[{1 + 6 * index + k}]") for k in range(6))
        # vehicles_at's numpy lines entry by entry, in their order: p + ṗ·s + ((½·p̈)·s)·s and ṗ + p̈·s
        px = let("px", f"{p0x} + {v0x} * {s} + 0.5 * {ax} * {s} * {s}")
        py = let("py", f"{p0y} + {v0y} * {s} + 0.5 * {ay} * {s} * {s}")
        vx, vy = let("vx", f"{v0x} + {ax} * {s}"), let("vy", f"{v0y} + {ay} * {s}")
        bike = bicycle_source(x, code)
        hz = self.horizon
        k, tau_bar, half_k = hz.k, hz.tau_bar, 0.5 * hz.k
        gain = self.relaxation.gain

        # rff_components (constant relaxation) on floats, line by line
        x0, x1 = let("x0", f"{x[X]} - {px}"), let("x1", f"{x[Y]} - {py}")
        n0, n1 = let("n0", f"{bike['xdot']} - {vx}"), let("n1", f"{bike['ydot']} - {vy}")
        a = let("a", f"{x0} * {n0} + {x1} * {n1}")
        b = let("b", f"{n0} * {n0} + {n1} * {n1}")
        den = let("den", f"{b} + {c(hz.eps)}")
        ts = let("ts", f"-{a} / {den}")
        th0 = let("th0", f"math.tanh({c(k)} * {ts})")
        thb = let("thb", f"math.tanh({c(k)} * ({ts} - {c(tau_bar)}))")
        k0, dk0 = let("k0", f"0.5 + 0.5 * {th0}"), let("dk0", f"{c(half_k)} * (1.0 - {th0} * {th0})")
        kb, dkb = let("kb", f"0.5 + 0.5 * {thb}"), let("dkb", f"{c(half_k)} * (1.0 - {thb} * {thb})")
        tb = let("tb", f"{c(tau_bar)} - {ts}")
        tau = let("tau", f"{ts} * {k0} + {tb} * {kb}")
        dtau = let("dtau", f"{k0} - {kb} + {ts} * {dk0} + {tb} * {dkb}")
        c1 = let("c1", f"-{dtau} / {den}")
        c2 = let("c2", f"2.0 * {a} * {dtau} / ({den} * {den})")
        h0 = let("h0", f"{x0} * {x0} + {x1} * {x1} - {c(self.distance**2)}")
        # 2.0·τ once: "2.0 * τ * b" is (2.0·τ)·b, the same product (left to right)
        t2 = let("t2", f"2.0 * {tau}")
        w = let("w", f"2.0 * {a} + {t2} * {b}")
        t22 = let("t22", f"{t2} * {tau}")
        g2 = c(2.0 * gain)
        hx0 = let("hx0", f"2.0 * {x0} + {t2} * {n0} + {w} * ({c1} * {n0}) + {g2} * {x0}")
        hx1 = let("hx1", f"2.0 * {x1} + {t2} * {n1} + {w} * ({c1} * {n1}) + {g2} * {x1}")
        hn0 = let("hn0", f"{t2} * {x0} + {t22} * {n0} + {w} * ({c1} * {x0} + {c2} * {n0})")
        hn1 = let("hn1", f"{t2} * {x1} + {t22} * {n1} + {w} * ({c1} * {x1} + {c2} * {n1})")
        value = f"{h0} + {t2} * {a} + {tau} * {tau} * {b} + {c(gain)} * {h0}"
        # ∂h/∂(ψ, β, v) = ∂h/∂ν·∂ṗ_e/∂(ψ, β, v) with the entries of planar_velocity's J
        J = {n: (bike[f"dx_d{n}"], bike[f"dy_d{n}"]) for n in ("psi", "beta", "v")}
        grad = [hx0, hx1] + [f"{hn0} * {J[n][0]} + {hn1} * {J[n][1]}" for n in ("psi", "beta", "v")]
        dt = f"-({hx0} * {vx} + {hx1} * {vy}) - ({hn0} * {ax} + {hn1} * {ay})"
        return value, grad, dt

    def hessians(self, t, z) -> np.ndarray:
        """∂²h/∂z² of every barrier, shape (..., N, 5, 5) (module docstring; not cached: off the filter's hot path)."""
        z = np.asarray(z, dtype=float)
        p, vj, _ = self.vehicles_at(t)
        vel, J = planar_velocity(z)
        x0, x1 = z[..., None, X] - p[:, 0], z[..., None, Y] - p[:, 1]
        n0, n1 = vel[..., None, 0] - vj[:, 0], vel[..., None, 1] - vj[:, 1]
        _, _, H_nu, _, _ = rff_components(x0, x1, n0, n1, self.distance**2, self.horizon, self.relaxation)
        W = rff_hessian(x0, x1, n0, n1, self.distance**2, self.horizon, self.relaxation)  # (..., N, 4, 4)
        D = np.zeros(z.shape[:-1] + (4, 5))
        D[..., 0, X] = D[..., 1, Y] = 1.0
        D[..., 2:, :] = J
        out = np.einsum("...ai,...jab,...bk->...jik", D, W, D)
        L = planar_velocity_hessian(z)  # (..., 2, 5, 5)
        return out + H_nu[0][..., None, None] * L[..., None, 0, :, :] + H_nu[1][..., None, None] * L[..., None, 1, :, :]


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

    def hessian(self, t, x):
        return self.bank.hessians(t, x)[..., self.index, :, :]

    def expression(self, x, code):
        """(h_ej, ∂h_ej/∂z, ∂h_ej/∂t) as source (:meth:`TrafficBarrierTerms.expression`)."""
        return self.bank.expression(self.index, x, code)
