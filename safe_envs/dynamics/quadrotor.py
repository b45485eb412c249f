"""The 12-D quadrotor rigid-body model of thesis (3.61) with the aerodynamic-drag regressor.

State χ = [x, y, z, u, v, w, φ, θ, ψ, p, q, r] (inertial position, body velocity v_q, ZYX Euler
angles, body rates ω), input u = [F, τφ, τθ, τψ]:

    ṗ = R(φ, θ, ψ)·v_q,                 R rows [cθcψ, sφsθcψ − cφsψ, cφsθcψ + sφsψ],
                                            [cθsψ, sφsθsψ + cφcψ, cφsθsψ − sφcψ],
                                            [sθ,   −sφcθ,          −cφcθ]
    v̇_q = v_q × ω + g·[−sθ, cθsφ, cθcφ] + [0, 0, −F/M] + Δ_a(χ)·C_d
    [φ̇, θ̇, ψ̇] = T(φ, θ)·ω,            T = [[1, sφtθ, cφtθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]]
    ω̇ = [(J_y − J_z)qr/J_x, (J_z − J_x)pr/J_y, (J_x − J_y)pq/J_z] + [τφ/J_x, τθ/J_y, τψ/J_z]   (3.61)

(v_q × ω = [rv − qw, pw − ru, qu − pv] as printed.) The matrix R maps body to inertial
coordinates; its third row is the printed [sθ, −sφcθ, −cφcθ] (z is altitude, up, while the body
w axis points down), so R is orthogonal with det R = −1. The relative wind in body axes is
v_r = Rᵀv_w − v_q (the thesis's "R v_w" with its R the inertial-to-body map, i.e. our Rᵀ), and

    Δ(χ) = [0₃ₓ₃; Δ_a(χ); 0₆ₓ₃],   Δ_a = K_Δ‖v_r‖/M·diag(v_r)                               (3.61)

g(χ) is constant: F enters ẇ with −1/M and the torques enter ω̇ with 1/J. All array methods are
batched over a leading axis; the single-state path runs on floats (the plant is stepped 150 000
times per run), and f and Δ_a at one state are kept in a one-entry memo: per step the plant, the
compiled filter step, the estimator and the tracker all evaluate them at the same state.

For the compiled filter step the model publishes f, g (:meth:`QuadrotorModel.expressions`), Δ
(:meth:`QuadrotorModel.regressor_expressions`) and rows of ∂f/∂χ
(:meth:`QuadrotorModel.drift_jacobian_rows_expressions`) as source (:mod:`safe_envs.expressions`):
each restates its float method's operations in their order, so the generated step computes the same
floats as the calls it replaces; the attitude's sines, cosines, tan θ and the entries of R are
computed once per step and shared by all of them.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.expressions import SourceContext

STATE_NAMES = ("x", "y", "z", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
CONTROL_NAMES = ("F", "tau_phi", "tau_theta", "tau_psi")


def attitude_source(x: list[str], code: SourceContext) -> dict[str, str]:
    """Source names of the attitude terms of (3.61) at the state named ``x``, each computed once per
    step (shared by f, Δ, ∂f/∂χ and the tilt barrier): ``sf cf st ct sp cp`` (sin/cos of φ, θ, ψ),
    ``tt`` = sθ/cθ, ``sftt`` = sφ·tt, ``cftt`` = cφ·tt, ``sfst`` = sφsθ, ``cfst`` = cφsθ, ``sfct`` = sφcθ, ``cfct`` = cφcθ, ``-sfct`` and ``-cfct`` their negatives, and the
    entries ``R00`` … ``R12`` of the first two rows of R(φ, θ, ψ) (its third row is sθ, −sφcθ, −cφcθ), written as :meth:`QuadrotorModel._drift` evaluates them
    (R01 = sφsθcψ − cφsψ is (sφsθ)cψ − cφsψ: the product sφsθ first, as Python's left-to-right
    evaluation of ``sf * st * cp`` does)."""
    once = code.once
    phi, th, psi = x[6], x[7], x[8]
    n = {}
    for name, fn, arg in (("sf", "sin", phi), ("cf", "cos", phi), ("st", "sin", th), ("ct", "cos", th), ("sp", "sin", psi), ("cp", "cos", psi)):
        n[name] = once(("quadrotor", fn, arg), f"math.{fn}({arg})")
    sf, cf, st, ct, sp, cp = (n[k] for k in ("sf", "cf", "st", "ct", "sp", "cp"))
    n["tt"] = once(("quadrotor", "tan", th), f"{st} / {ct}")
    n["sftt"] = once(("quadrotor", "sftt", phi, th), f"{sf} * {n['tt']}")
    n["cftt"] = once(("quadrotor", "cftt", phi, th), f"{cf} * {n['tt']}")
    for name, a, b in (("sfst", sf, st), ("cfst", cf, st), ("sfct", sf, ct), ("cfct", cf, ct)):
        n[name] = once(("quadrotor", name, phi, th), f"{a} * {b}")
    # −sφcθ and −cφcθ (R's third row, ∂R/∂φ, the tilt barrier's ∂h/∂φ and ∂²h/∂φ²): one negation per
    # step each, whoever reads them (an unread one is dropped from the generated step)
    for name in ("sfct", "cfct"):
        n["-" + name] = once(("quadrotor", "-" + name, phi, th), f"-{n[name]}")
    key = ("quadrotor", "R", phi, th, psi)
    entries = {
        "R00": f"{ct} * {cp}",
        "R01": f"{n['sfst']} * {cp} - {cf} * {sp}",
        "R02": f"{n['cfst']} * {cp} + {sf} * {sp}",
        "R10": f"{ct} * {sp}",
        "R11": f"{n['sfst']} * {sp} + {cf} * {cp}",
        "R12": f"{n['cfst']} * {sp} - {sf} * {cp}",
    }
    for name, expr in entries.items():
        n[name] = once(key + (name,), expr)
    return n


def rotation_matrix(phi, theta, psi) -> np.ndarray:
    """R(φ, θ, ψ) of (3.61) (body → inertial, printed third row), shape ``(..., 3, 3)``."""
    sf, cf, st, ct, sp, cp = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta), np.sin(psi), np.cos(psi)
    rows = [
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [st, -sf * ct, -cf * ct],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_partials(phi, theta, psi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(∂R/∂φ, ∂R/∂θ, ∂R/∂ψ), each ``(..., 3, 3)``."""
    sf, cf, st, ct, sp, cp = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta), np.sin(psi), np.cos(psi)
    z = np.zeros_like(sf * st * sp)
    d_phi = [
        [z, cf * st * cp + sf * sp, -sf * st * cp + cf * sp],
        [z, cf * st * sp - sf * cp, -sf * st * sp - cf * cp],
        [z, -cf * ct, sf * ct],
    ]
    d_theta = [
        [-st * cp, sf * ct * cp, cf * ct * cp],
        [-st * sp, sf * ct * sp, cf * ct * sp],
        [ct, sf * st, cf * st],
    ]
    d_psi = [
        [-ct * sp, -sf * st * sp - cf * cp, -cf * st * sp + sf * cp],
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [z, z, z],
    ]
    return tuple(np.stack([np.stack(r, axis=-1) for r in m], axis=-2) for m in (d_phi, d_theta, d_psi))


class QuadrotorModel(ControlAffineModel):
    """Known model of (3.61): f, g, exact ∂f/∂x, and the drag regressor Δ(χ) for the constant wind v_w.

    ``mass`` M, ``inertia`` (J_x, J_y, J_z), ``gravity`` g, ``k_delta`` K_Δ, ``wind`` v_w (inertial).
    """

    state_dim = 12
    control_dim = 4
    param_dim = 3

    def __init__(self, mass: float, inertia, gravity: float, k_delta: float, wind) -> None:
        self.mass = float(mass)
        self.jx, self.jy, self.jz = (float(j) for j in inertia)
        self.gravity = float(gravity)
        self.k_delta = float(k_delta)
        self.wind = np.asarray(wind, dtype=float)
        #: v_w as a tuple of floats (the float path's argument)
        self.wind_floats = tuple(self.wind.tolist())
        self._g = np.zeros((12, 4))
        self._g[5, 0] = -1.0 / self.mass
        self._g[9, 1], self._g[10, 2], self._g[11, 3] = 1.0 / self.jx, 1.0 / self.jy, 1.0 / self.jz
        self._g_rows = tuple(tuple(row) for row in self._g.tolist())
        self._drift_memo: tuple[tuple, list[float]] = ((), [])
        self._drag_memo: tuple[tuple, tuple, list[float]] = ((), (), [])

    # ----------------------------------------------------------------------------- floats
    def drift_floats(self, x) -> list[float]:
        """f(χ) at one state (an array or a list of 12 floats), on Python floats (a new list)."""
        xs = x.tolist() if isinstance(x, np.ndarray) else x
        key = tuple(xs)
        if key == self._drift_memo[0]:
            return list(self._drift_memo[1])
        out = self._drift([float(s) for s in xs])
        self._drift_memo = (key, out)
        return list(out)

    def _drift(self, xs: list[float]) -> list[float]:
        _, _, _, u, v, w, phi, th, psi, p, q, r = xs
        sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi), math.cos(psi)
        g = self.gravity
        tt = st / ct
        return [
            ct * cp * u + (sf * st * cp - cf * sp) * v + (cf * st * cp + sf * sp) * w,
            ct * sp * u + (sf * st * sp + cf * cp) * v + (cf * st * sp - sf * cp) * w,
            st * u - sf * ct * v - cf * ct * w,
            r * v - q * w - g * st,
            p * w - r * u + g * ct * sf,
            q * u - p * v + g * ct * cf,
            p + sf * tt * q + cf * tt * r,
            cf * q - sf * r,
            (sf * q + cf * r) / ct,
            (self.jy - self.jz) / self.jx * q * r,
            (self.jz - self.jx) / self.jy * p * r,
            (self.jx - self.jy) / self.jz * p * q,
        ]

    def relative_wind_floats(self, x, wind) -> list[float]:
        """v_r = Rᵀv_w − v_q at one state for an inertial wind ``wind`` (3 floats)."""
        xs = x.tolist() if isinstance(x, np.ndarray) else x
        u, v, w, phi, th, psi = (float(s) for s in xs[3:9])
        sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi), math.cos(psi)
        a, b, c = (float(s) for s in wind)
        return [
            ct * cp * a + ct * sp * b + st * c - u,
            (sf * st * cp - cf * sp) * a + (sf * st * sp + cf * cp) * b - sf * ct * c - v,
            (cf * st * cp + sf * sp) * a + (cf * st * sp - sf * cp) * b - cf * ct * c - w,
        ]

    def drag_floats(self, x, wind) -> list[float]:
        """Diagonal of Δ_a(χ) = K_Δ‖v_r‖/M·diag(v_r) at one state for inertial wind ``wind`` (a new list)."""
        xs = x.tolist() if isinstance(x, np.ndarray) else x
        key, wkey = tuple(xs), tuple(wind)
        memo = self._drag_memo
        if key == memo[0] and wkey == memo[1]:
            return list(memo[2])
        vr = self.relative_wind_floats(xs, wkey)
        k = self.k_delta * math.sqrt(vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2]) / self.mass
        out = [k * vr[0], k * vr[1], k * vr[2]]
        self._drag_memo = (key, wkey, out)
        return list(out)

    def gust_drag_bound_floats(self, x, gust_speed: float, drag_max) -> list[float]:
        """Componentwise bound C(χ) on the gust part d_a of (4.54) for ‖v_G‖ ≤ ``gust_speed`` = G and
        C_d ≤ ``drag_max`` (componentwise, C_d ≥ 0), at one state.

        With b = v_r (the constant-wind relative velocity) and a = v_r* = b + δ, δ = Rᵀv_G, ‖δ‖ = ‖v_G‖ ≤ G:
            d_a,i = (K_Δ/M)·C_d,i·(‖a‖a_i − ‖b‖b_i) = (K_Δ/M)·C_d,i·(‖a‖δ_i + (‖a‖ − ‖b‖)b_i),
        and |δ_i| ≤ ‖δ‖, ‖a‖ ≤ ‖b‖ + G, |‖a‖ − ‖b‖| ≤ ‖δ‖ give
            |d_a,i| ≤ (K_Δ/M)·C̄_d,i·G·(‖v_r‖ + G + |v_r,i|) =: C_i(χ),
        a bound of the realized disturbance that the controller can evaluate (v_r uses the known v_w).
        """
        vr = self.relative_wind_floats(x, self.wind_floats)
        nv = math.sqrt(vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2])
        G, k = float(gust_speed), self.k_delta / self.mass
        return [k * float(drag_max[i]) * G * (nv + G + abs(vr[i])) for i in range(3)]

    # ----------------------------------------------------------------------------- arrays
    def f(self, x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return np.array(self.drift_floats(x))
        vq, angles, omega = x[..., 3:6], x[..., 6:9], x[..., 9:12]
        phi, th, psi = angles[..., 0], angles[..., 1], angles[..., 2]
        p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
        R = rotation_matrix(phi, th, psi)
        out = np.empty(x.shape)
        out[..., 0:3] = np.einsum("...ij,...j->...i", R, vq)
        grav = self.gravity * np.stack([-np.sin(th), np.cos(th) * np.sin(phi), np.cos(th) * np.cos(phi)], axis=-1)
        out[..., 3:6] = np.cross(vq, omega) + grav
        sf, cf, tt, ct = np.sin(phi), np.cos(phi), np.tan(th), np.cos(th)
        out[..., 6] = p + sf * tt * q + cf * tt * r
        out[..., 7] = cf * q - sf * r
        out[..., 8] = (sf * q + cf * r) / ct
        out[..., 9] = (self.jy - self.jz) / self.jx * q * r
        out[..., 10] = (self.jz - self.jx) / self.jy * p * r
        out[..., 11] = (self.jx - self.jy) / self.jz * p * q
        return out

    def g(self, x):
        shape = np.shape(x)[:-1]
        return self._g.copy() if not shape else np.broadcast_to(self._g, shape + (12, 4)).copy()

    def g_jacobian(self, x):
        return np.zeros(np.shape(x)[:-1] + (12, 4, 12))

    def f_jacobian(self, x):
        """Exact ∂f/∂χ of (3.61), shape ``(..., 12, 12)``."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return np.array(self._jacobian_floats(x.tolist()))
        vq, omega = x[..., 3:6], x[..., 9:12]
        phi, th, psi = x[..., 6], x[..., 7], x[..., 8]
        u, v, w = vq[..., 0], vq[..., 1], vq[..., 2]
        p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
        J = np.zeros(x.shape[:-1] + (12, 12))
        R = rotation_matrix(phi, th, psi)
        dR = rotation_partials(phi, th, psi)
        J[..., 0:3, 3:6] = R
        for k in range(3):
            J[..., 0:3, 6 + k] = np.einsum("...ij,...j->...i", dR[k], vq)
        # v̇ = v × ω + gravity: ∂/∂v = −[ω]×, ∂/∂ω = [v]×
        J[..., 3, 4], J[..., 3, 5] = r, -q
        J[..., 4, 3], J[..., 4, 5] = -r, p
        J[..., 5, 3], J[..., 5, 4] = q, -p
        J[..., 3, 10], J[..., 3, 11] = -w, v
        J[..., 4, 9], J[..., 4, 11] = w, -u
        J[..., 5, 9], J[..., 5, 10] = -v, u
        g = self.gravity
        sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
        J[..., 3, 7] = -g * ct
        J[..., 4, 6], J[..., 4, 7] = g * ct * cf, -g * st * sf
        J[..., 5, 6], J[..., 5, 7] = -g * ct * sf, -g * st * cf
        # Euler-angle rates
        tt, sec2 = st / ct, 1.0 / (ct * ct)
        J[..., 6, 6] = cf * tt * q - sf * tt * r
        J[..., 6, 7] = (sf * q + cf * r) * sec2
        J[..., 6, 9], J[..., 6, 10], J[..., 6, 11] = 1.0, sf * tt, cf * tt
        J[..., 7, 6] = -sf * q - cf * r
        J[..., 7, 10], J[..., 7, 11] = cf, -sf
        J[..., 8, 6] = (cf * q - sf * r) / ct
        J[..., 8, 7] = (sf * q + cf * r) * st * sec2
        J[..., 8, 10], J[..., 8, 11] = sf / ct, cf / ct
        # gyroscopic terms
        a, b, c = (self.jy - self.jz) / self.jx, (self.jz - self.jx) / self.jy, (self.jx - self.jy) / self.jz
        J[..., 9, 10], J[..., 9, 11] = a * r, a * q
        J[..., 10, 9], J[..., 10, 11] = b * r, b * p
        J[..., 11, 9], J[..., 11, 10] = c * q, c * p
        return J

    def _jacobian_floats(self, x: list[float]) -> list[list[float]]:
        """∂f/∂χ at one state on floats: the same entries as the array path."""
        return self.drift_jacobian_rows_floats(x, range(12))

    def drift_jacobian_rows_floats(self, x, rows) -> list[list[float]]:
        """The rows ``rows`` of ∂f/∂χ (3.61) at one state, on floats, each a list of 12.

        The Remark 3.7 rows need ∂(L_f h)/∂χ = (∂²h/∂χ²)f + (∂f/∂χ)ᵀ∂h/∂χ, i.e. only the rows of ∂f/∂χ
        where ∂h/∂χ is nonzero (z for the altitude barrier, φ and θ for the tilt barrier); the rows
        come in the groups of (3.61) (position, velocity, Euler angles, rates), built on demand."""
        xs = x.tolist() if isinstance(x, np.ndarray) else x
        _, _, _, u, v, w, phi, th, psi, p, q, r = (float(s) for s in xs)
        sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
        groups: dict[int, list[list[float]]] = {}
        out = []
        for i in rows:
            k = i // 3
            if k not in groups:
                groups[k] = self._jacobian_group(k, u, v, w, sf, cf, st, ct, psi, p, q, r)
            out.append(groups[k][i % 3])
        return out

    def _jacobian_group(self, k: int, u, v, w, sf, cf, st, ct, psi, p, q, r) -> list[list[float]]:
        """Rows 3k … 3k + 2 of ∂f/∂χ (k = 0 position, 1 velocity, 2 Euler angles, 3 rates)."""
        J = [[0.0] * 12 for _ in range(3)]
        if k == 0:  # ṗ = R v_q: ∂/∂v_q = R, ∂/∂(φ, θ, ψ) = (∂R/∂·) v_q
            sp, cp = math.sin(psi), math.cos(psi)
            R = (
                (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
                (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
                (st, -sf * ct, -cf * ct),
            )
            d_phi = ((0.0, cf * st * cp + sf * sp, -sf * st * cp + cf * sp), (0.0, cf * st * sp - sf * cp, -sf * st * sp - cf * cp), (0.0, -cf * ct, sf * ct))
            d_th = ((-st * cp, sf * ct * cp, cf * ct * cp), (-st * sp, sf * ct * sp, cf * ct * sp), (ct, sf * st, cf * st))
            d_psi = ((-ct * sp, -sf * st * sp - cf * cp, -cf * st * sp + sf * cp), (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp), (0.0, 0.0, 0.0))
            for i in range(3):
                J[i][3], J[i][4], J[i][5] = R[i]
                for m, dR in enumerate((d_phi, d_th, d_psi)):
                    J[i][6 + m] = dR[i][0] * u + dR[i][1] * v + dR[i][2] * w
        elif k == 1:  # v̇_q = v_q × ω + gravity: ∂/∂v_q = −[ω]×, ∂/∂ω = [v_q]×
            g = self.gravity
            J[0][4], J[0][5], J[1][3], J[1][5], J[2][3], J[2][4] = r, -q, -r, p, q, -p
            J[0][10], J[0][11], J[1][9], J[1][11], J[2][9], J[2][10] = -w, v, w, -u, -v, u
            J[0][7] = -g * ct
            J[1][6], J[1][7] = g * ct * cf, -g * st * sf
            J[2][6], J[2][7] = -g * ct * sf, -g * st * cf
        elif k == 2:  # Euler-angle rates T(φ, θ)ω
            tt, sec2 = st / ct, 1.0 / (ct * ct)
            J[0][6], J[0][7] = cf * tt * q - sf * tt * r, (sf * q + cf * r) * sec2
            J[0][9], J[0][10], J[0][11] = 1.0, sf * tt, cf * tt
            J[1][6], J[1][10], J[1][11] = -sf * q - cf * r, cf, -sf
            J[2][6], J[2][7] = (cf * q - sf * r) / ct, (sf * q + cf * r) * st * sec2
            J[2][10], J[2][11] = sf / ct, cf / ct
        else:  # gyroscopic terms of ω̇
            a, b, c = (self.jy - self.jz) / self.jx, (self.jz - self.jx) / self.jy, (self.jx - self.jy) / self.jz
            J[0][10], J[0][11], J[1][9], J[1][11], J[2][9], J[2][10] = a * r, a * q, b * r, b * p, c * q, c * p
        return J

    def relative_wind(self, x, wind=None) -> np.ndarray:
        """v_r = Rᵀv_w − v_q, shape ``(..., 3)``; ``wind`` (``(..., 3)`` inertial) defaults to v_w."""
        x = np.asarray(x, dtype=float)
        wind = self.wind if wind is None else np.asarray(wind, dtype=float)
        R = rotation_matrix(x[..., 6], x[..., 7], x[..., 8])
        return np.einsum("...ji,...j->...i", R, np.broadcast_to(wind, x.shape[:-1] + (3,))) - x[..., 3:6]

    def drag_regressor(self, x, wind=None) -> np.ndarray:
        """Δ(χ) of (3.61) for inertial wind ``wind`` (default v_w), shape ``(..., 12, 3)``."""
        vr = self.relative_wind(x, wind)
        k = self.k_delta * np.linalg.norm(vr, axis=-1, keepdims=True) / self.mass
        out = np.zeros(np.shape(x)[:-1] + (12, 3))
        for i in range(3):
            out[..., 3 + i, i] = k[..., 0] * vr[..., i]
        return out

    def regressor(self, x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            out = np.zeros((12, 3))
            d = self.drag_floats(x, self.wind_floats)
            out[3, 0], out[4, 1], out[5, 2] = d
            return out
        return self.drag_regressor(x)

    def evaluate(self, x):
        """(f, g) at one state as lists of floats (the estimators call this; the compiled filter step
        inlines :meth:`expressions` instead)."""
        return self.drift_floats(x), self._g_rows

    def evaluate_regressor(self, x):
        out = [[0.0, 0.0, 0.0] for _ in range(12)]
        out[3][0], out[4][1], out[5][2] = self.drag_floats(x, self.wind_floats)
        return out

    # ----------------------------------------------------------------------------- source
    def expressions(self, x: list[str], code: SourceContext) -> tuple[list[str], list[list[str]]]:
        """f(χ) and g of (3.61) as source for the compiled filter step: the float operations of
        :meth:`_drift` in their order (so the same floats), on the attitude terms computed once
        (:func:`attitude_source`); each f_i is itself a once-per-step variable, so the Remark 3.7
        function φ = L_f h + λh (:class:`wrappers.cbf.second_order.DriftDerivative`) reads the same
        variables. g is constant: −1/M in ẇ for F, 1/J_x, 1/J_y, 1/J_z in ω̇ for the torques."""
        a = attitude_source(x, code)
        u, v, w, p, q, r = x[3], x[4], x[5], x[9], x[10], x[11]
        c = code.constant
        grav = c(self.gravity)
        sf, cf, st, ct = a["sf"], a["cf"], a["st"], a["ct"]
        f = [
            f"{a['R00']} * {u} + {a['R01']} * {v} + {a['R02']} * {w}",
            f"{a['R10']} * {u} + {a['R11']} * {v} + {a['R12']} * {w}",
            f"{st} * {u} - {a['sfct']} * {v} - {a['cfct']} * {w}",
            f"{r} * {v} - {q} * {w} - {grav} * {st}",
            f"{p} * {w} - {r} * {u} + {grav} * {ct} * {sf}",
            f"{q} * {u} - {p} * {v} + {grav} * {ct} * {cf}",
            f"{p} + {a['sftt']} * {q} + {a['cftt']} * {r}",
            f"{cf} * {q} - {sf} * {r}",
            f"({sf} * {q} + {cf} * {r}) / {ct}",
            f"{c((self.jy - self.jz) / self.jx)} * {q} * {r}",
            f"{c((self.jz - self.jx) / self.jy)} * {p} * {r}",
            f"{c((self.jx - self.jy) / self.jz)} * {p} * {q}",
        ]
        key = ("quadrotor", "f", id(self), tuple(x))
        f = [code.once(key + (i,), e) for i, e in enumerate(f)]
        return f, [[c(gij) for gij in row] for row in self._g_rows]

    def regressor_expressions(self, x: list[str], code: SourceContext) -> list[list[str]]:
        """Δ(χ) of (3.61) for the constant wind v_w as source: v_r = Rᵀv_w − v_q and
        K_Δ‖v_r‖/M·v_r in the operations of :meth:`relative_wind_floats` and :meth:`drag_floats`."""
        a = attitude_source(x, code)
        c = code.constant
        wa, wb, wc = (c(s) for s in self.wind_floats)
        key = ("quadrotor", "drag", id(self), tuple(x))
        vr = [
            code.once(key + ("vr0",), f"{a['R00']} * {wa} + {a['R10']} * {wb} + {a['st']} * {wc} - {x[3]}"),
            code.once(key + ("vr1",), f"{a['R01']} * {wa} + {a['R11']} * {wb} - {a['sfct']} * {wc} - {x[4]}"),
            code.once(key + ("vr2",), f"{a['R02']} * {wa} + {a['R12']} * {wb} - {a['cfct']} * {wc} - {x[5]}"),
        ]
        norm = f"math.sqrt({vr[0]} * {vr[0]} + {vr[1]} * {vr[1]} + {vr[2]} * {vr[2]})"
        k = code.once(key + ("k",), f"{c(self.k_delta)} * {norm} / {c(self.mass)}")
        out = [["0.0", "0.0", "0.0"] for _ in range(12)]
        for i in range(3):
            out[3 + i][i] = f"{k} * {vr[i]}"
        return out

    def drift_jacobian_rows_expressions(self, x: list[str], rows, code: SourceContext) -> list[list[str]]:
        """The rows ``rows`` of ∂f/∂χ (3.61) as source, each a list of 12 (``"0.0"`` for structural
        zeros): the operations of :meth:`_jacobian_group` in their order, with its literal-zero
        products (0·u in ∂R/∂φ·v_q) left out — they change at most the sign of a zero entry."""
        a = attitude_source(x, code)
        groups: dict[int, list[list[str]]] = {}
        out = []
        for i in rows:
            k = i // 3
            if k not in groups:
                groups[k] = self._jacobian_group_source(k, x, a, code)
            out.append(groups[k][i % 3])
        return out

    def _jacobian_group_source(self, k: int, x: list[str], a: dict[str, str], code: SourceContext) -> list[list[str]]:
        """Rows 3k … 3k + 2 of ∂f/∂χ as source (:meth:`_jacobian_group` term by term)."""
        u, v, w, p, q, r = x[3], x[4], x[5], x[9], x[10], x[11]
        sf, cf, st, ct, sp, cp = (a[n] for n in ("sf", "cf", "st", "ct", "sp", "cp"))
        c = code.constant
        J = [["0.0"] * 12 for _ in range(3)]
        if k == 0:  # ṗ = R v_q: ∂/∂v_q = R, ∂/∂(φ, θ, ψ) = (∂R/∂·) v_q
            R = ((a["R00"], a["R01"], a["R02"]), (a["R10"], a["R11"], a["R12"]), (st, a["-sfct"], a["-cfct"]))
            d_phi = (
                ("0.0", f"{a['cfst']} * {cp} + {sf} * {sp}", f"-{sf} * {st} * {cp} + {cf} * {sp}"),
                ("0.0", f"{a['cfst']} * {sp} - {sf} * {cp}", f"-{sf} * {st} * {sp} - {cf} * {cp}"),
                ("0.0", a["-cfct"], a["sfct"]),
            )
            d_th = (
                (f"-{st} * {cp}", f"{a['sfct']} * {cp}", f"{a['cfct']} * {cp}"),
                (f"-{st} * {sp}", f"{a['sfct']} * {sp}", f"{a['cfct']} * {sp}"),
                (ct, a["sfst"], a["cfst"]),
            )
            d_psi = (
                (f"-{ct} * {sp}", f"-{sf} * {st} * {sp} - {cf} * {cp}", f"-{cf} * {st} * {sp} + {sf} * {cp}"),
                (f"{ct} * {cp}", f"{a['sfst']} * {cp} - {cf} * {sp}", f"{a['cfst']} * {cp} + {sf} * {sp}"),
                ("0.0", "0.0", "0.0"),
            )
            for i in range(3):
                J[i][3], J[i][4], J[i][5] = R[i]
                for m, dR in enumerate((d_phi, d_th, d_psi)):
                    J[i][6 + m] = " + ".join(f"({e}) * {s}" for e, s in zip(dR[i], (u, v, w)) if e != "0.0") or "0.0"
        elif k == 1:  # v̇_q = v_q × ω + gravity: ∂/∂v_q = −[ω]×, ∂/∂ω = [v_q]×
            J[0][4], J[0][5], J[1][3], J[1][5], J[2][3], J[2][4] = r, f"-{q}", f"-{r}", p, q, f"-{p}"
            J[0][10], J[0][11], J[1][9], J[1][11], J[2][9], J[2][10] = f"-{w}", v, w, f"-{u}", f"-{v}", u
            ng = c(-self.gravity)
            J[0][7] = f"{ng} * {ct}"
            J[1][6], J[1][7] = f"{c(self.gravity)} * {ct} * {cf}", f"{ng} * {st} * {sf}"
            J[2][6], J[2][7] = f"{ng} * {ct} * {sf}", f"{ng} * {st} * {cf}"
        elif k == 2:  # Euler-angle rates T(φ, θ)ω
            sftt, cftt = a["sftt"], a["cftt"]
            sec2 = code.once(("quadrotor", "sec2", x[7]), f"1.0 / ({ct} * {ct})")
            J[0][6], J[0][7] = f"{cftt} * {q} - {sftt} * {r}", f"({sf} * {q} + {cf} * {r}) * {sec2}"
            J[0][9], J[0][10], J[0][11] = "1.0", sftt, cftt
            neg_sf = code.once(("quadrotor", "-sin", x[6]), f"-{sf}")  # −sφ read twice: negated once per step
            J[1][6], J[1][10], J[1][11] = f"{neg_sf} * {q} - {cf} * {r}", cf, neg_sf
            J[2][6], J[2][7] = f"({cf} * {q} - {sf} * {r}) / {ct}", f"({sf} * {q} + {cf} * {r}) * {st} * {sec2}"
            J[2][10], J[2][11] = f"{sf} / {ct}", f"{cf} / {ct}"
        else:  # gyroscopic terms of ω̇
            ja, jb, jc = (c(v) for v in ((self.jy - self.jz) / self.jx, (self.jz - self.jx) / self.jy, (self.jx - self.jy) / self.jz))
            J[0][10], J[0][11], J[1][9], J[1][11] = f"{ja} * {r}", f"{ja} * {q}", f"{jb} * {r}", f"{jb} * {p}"
            J[2][9], J[2][10] = f"{jc} * {q}", f"{jc} * {p}"
        return J
