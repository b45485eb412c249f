"""The nominal tracker of the quadrotor case study (thesis §3.4.2.2; structure and gains of the
author's code, docs/sources.md §4.3), on floats.

Cascade (R = the body-to-inertial matrix of (3.61), R_ij its entries):

1. reference (p_ref, v_ref, a_ref) of :class:`~safe_envs.scenarios.quadrotor.GeronoLemniscate`;
2. outer PD, damping ratio ζ = 1 and natural frequency ω_n = 1/t_c (t_c = 0.5 s), with the adaptive
   feed-forward of the drag estimate (inertial acceleration R·Δ_a(χ)Ĉ_d, when an estimator is present):
       a_c = a_ref + 2ζω_n(v_ref − ṗ) + ω_n²(p_ref − p) − R·Δ_a(χ)Ĉ_d
3. thrust from the vertical channel z̈ = −g − (F/M)R₃₃:   F = M·max(0, (g + a_c,z)/(−R₃₃));
4. desired thrust direction from the horizontal channels a = −(F/M)[R₁₃, R₂₃]:
       R_c,i3 = −M a_c,i / F  (clipped to [−1, 1]),  Ṙ_c,i3 = (R_c,i3 − R_i3)/τ_att(t)
   with τ_att = 0.5 t_c until t = 1 s, then decaying to 0.1 t_c at rate 2 s⁻¹;
5. body rates from Ṙ_i3 = R_i1 q − R_i2 p (Ṙ = R[ω]×), r_c = 0;
6. rate loops with gyroscopic cancellation: τφ = −k_ω(p − p_c)J_x − (J_y − J_z)qr,
   τθ = −k_ω(q − q_c)J_y − (J_z − J_x)pr, τψ = 0, k_ω = 125 s⁻¹; the result is clipped to 𝒰.
"""

from __future__ import annotations

import math

import numpy as np

from agents.base import Policy
from wrappers.estimators.base import Estimator
from safe_envs.errors import ConfigError


class QuadrotorTracker(Policy):
    """``quadrotor-tracker``: the cascade of the module docstring for ``QuadrotorLemniscate-v0``.

    Options: ``time_constant`` t_c, ``damping`` ζ, ``rate_gain`` k_ω, ``attitude_start`` /
    ``attitude_end`` (τ_att as fractions of t_c), ``attitude_decay`` (its rate), ``attitude_switch``
    (s), ``feedforward`` (use an estimator's Ĉ_d when one is present; True by default).
    The estimator is found at :meth:`bind` on the wrapper chain (a safety filter's ``estimators``
    with a ``theta_hat``), or given with :meth:`use_estimator`.
    """

    def __init__(
        self,
        time_constant: float = 0.5,
        damping: float = 1.0,
        rate_gain: float = 125.0,
        attitude_start: float = 0.5,
        attitude_end: float = 0.1,
        attitude_decay: float = 2.0,
        attitude_switch: float = 1.0,
        feedforward: bool = True,
    ) -> None:
        if not (time_constant > 0 and damping > 0 and rate_gain > 0 and attitude_start > 0 and attitude_end > 0 and attitude_decay >= 0):
            raise ConfigError("quadrotor-tracker gains and time constants must be positive")
        self.omega_n = 1.0 / float(time_constant)
        self.tc, self.zeta, self.k_rate = float(time_constant), float(damping), float(rate_gain)
        self.att_start, self.att_end = float(attitude_start) * self.tc, float(attitude_end) * self.tc
        self.att_decay, self.att_switch = float(attitude_decay), float(attitude_switch)
        self.feedforward = bool(feedforward)
        self.estimator = None

    def bind(self, env):
        super().bind(env)
        if not hasattr(self.env, "reference") or self.env.safety_spec.model.state_dim != 12:
            raise ConfigError(f"quadrotor-tracker drives QuadrotorLemniscate-v0, not {type(self.env).__name__}")
        self.model = self.env.safety_spec.model
        self.bounds = self.env.safety_spec.input_bounds
        self.estimator = None
        layer = env
        while layer is not None:
            for est in getattr(layer, "estimators", ()) or ():
                if self.estimator is None and isinstance(est, Estimator):
                    self.estimator = est
            layer = getattr(layer, "env", None)
        return self

    def use_estimator(self, estimator) -> "QuadrotorTracker":
        """Feed forward ``estimator.theta_hat`` (Ĉ_d) from now on."""
        self.estimator = estimator
        return self

    def reset(self) -> None:
        self._t_switch = None

    def attitude_time_constant(self, t: float) -> float:
        if t <= self.att_switch:
            return self.att_start
        return self.att_end + (self.att_start - self.att_end) * math.exp(-self.att_decay * (t - self.att_switch))

    def act(self, x, t):
        x = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
        ref = self.env.reference
        if self._t_switch is None and ref.switched(x):
            self._t_switch = float(t)
        p_ref, v_ref, a_ref = ref.target(t, self._t_switch, x)
        _, _, _, u, v, w, phi, th, psi, p, q, r = x
        sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi), math.cos(psi)
        R = (
            (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
            (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
            (st, -sf * ct, -cf * ct),
        )
        vel = [R[i][0] * u + R[i][1] * v + R[i][2] * w for i in range(3)]
        wn, z = self.omega_n, self.zeta
        acc = [a_ref[i] + 2.0 * z * wn * (v_ref[i] - vel[i]) + wn * wn * (p_ref[i] - x[i]) for i in range(3)]
        if self.feedforward and self.estimator is not None:
            cd = self.estimator.theta_hat
            d = self.model.drag_floats(x, self.model.wind_floats)
            body = (d[0] * cd[0], d[1] * cd[1], d[2] * cd[2])
            for i in range(3):
                acc[i] -= R[i][0] * body[0] + R[i][1] * body[1] + R[i][2] * body[2]
        M, g = self.model.mass, self.model.gravity
        R33 = R[2][2]
        F = M * max(0.0, (g + acc[2]) / -R33) if R33 < 0 else 0.0
        tau_att = self.attitude_time_constant(t)
        rd = []
        for i in range(2):
            rc = -M * acc[i] / F if F > 0 else R[i][2]
            rc = min(max(rc, -1.0), 1.0)
            rd.append((rc - R[i][2]) / tau_att)
        # [Ṙ13, Ṙ23] = [[−R12, R11], [−R22, R21]]·[p, q]
        a11, a12, a21, a22 = -R[0][1], R[0][0], -R[1][1], R[1][0]
        det = a11 * a22 - a12 * a21
        p_c = (a22 * rd[0] - a12 * rd[1]) / det
        q_c = (-a21 * rd[0] + a11 * rd[1]) / det
        m = self.model
        tau_phi = -self.k_rate * (p - p_c) * m.jx - (m.jy - m.jz) * q * r
        tau_theta = -self.k_rate * (q - q_c) * m.jy - (m.jz - m.jx) * p * r
        return self.bounds.clip(np.array([F, tau_phi, tau_theta, 0.0]))
