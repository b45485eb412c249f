"""The non-responsive agents of the warehouse (thesis §6.4.2.1): the laws the env drives them with.

Six bicycles (6.55) cross the corridor along the passageway y = 0, eastbound, in pairs; the first
two pairs pass without stopping, the last pair stops at the crossing and then proceeds (§6.4.2.1).
They are part of the plant (the robots' filters never see these laws), so they live in the env
layer. Two laws (docs/warehouse.md §Non-responsive agents):

* ``"lqr"`` (thesis default: "a similar LQR controller"): the Appendix-A LQR tracking the
  passageway y = 0 at the cruise speed; a stopping agent slows to rest at its stop point x_stop and
  waits there until t_resume, then cruises again.
* ``"code"`` (the author's law, docs/sources.md §9): ω = 0; a = 0 (constant speed), except a stopping agent brakes with
  a = −v/3 once x ≥ x_brake until t_resume and then re-accelerates with a = (v_c − v)/3.

Both are pure functions of (t, z_i) and a per-agent schedule (x_brake / x_stop, t_resume), so a
run is deterministic given the scene's initial state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safe_envs.dynamics.bicycle import V, DynamicBicycle
from safe_envs.errors import ConfigError

LAWS = ("lqr", "code")


@dataclass(frozen=True)
class Crossing:
    """One non-responsive agent's schedule: cruise speed, and (stopping agents) where and until when it stops."""

    cruise_speed: float
    stops: bool = False
    x_brake: float = math.inf  # "code": where braking starts
    x_stop: float = math.inf  # "lqr": the stop point it tracks
    t_resume: float = 0.0


def double_integrator_gain(q: float, r: float) -> tuple[float, float]:
    """LQR gain (k_p, k_v) of one axis of ζ̈ = μ with Q = q·I, R = r (Appendix A (A.2)).

    The Riccati equation of [[0, 1], [0, 0]], b = [0, 1] solves in closed form:
    k_p = √(q/r), k_v = √(q/r + 2k_p) (tested against scipy's CARE in tests/test_warehouse_env.py).
    """
    kp = math.sqrt(q / r)
    return kp, math.sqrt(q / r + 2.0 * kp)


class NonResponsiveTraffic:
    """Controls [ω, a] of every non-responsive agent from (t, their blocks) (see the module docstring)."""

    def __init__(
        self,
        law: str,
        schedules: list[Crossing],
        lr: float,
        omega_max: float,
        accel_max: float,
        q: float = 1.0,
        r: float = 1.0,
        low_speed_eps: float = 0.1,
        brake_time_constant: float = 3.0,
    ) -> None:
        if law not in LAWS:
            raise ConfigError(f"nonresponsive_law must be one of {LAWS}, got {law!r}")
        self.law, self.schedules = law, list(schedules)
        self.model = DynamicBicycle(lr)
        self.omega_max, self.accel_max = float(omega_max), float(accel_max)
        self.kp, self.kv = double_integrator_gain(q, r)
        self.eps, self.tau = float(low_speed_eps), float(brake_time_constant)

    def controls(self, t: float, blocks: np.ndarray) -> np.ndarray:
        """(K, 2) controls for the K agent blocks ``blocks`` (K, 5), saturated to the input bounds."""
        law = self._code if self.law == "code" else self._lqr
        u = np.array([law(t, z, s) for z, s in zip(blocks, self.schedules)])
        u[:, 0] = np.clip(u[:, 0], -self.omega_max, self.omega_max)
        u[:, 1] = np.clip(u[:, 1], -self.accel_max, self.accel_max)
        return u

    def _code(self, t: float, z: np.ndarray, s: Crossing) -> tuple[float, float]:
        if not s.stops or z[0] < s.x_brake:
            return 0.0, 0.0
        if t < s.t_resume:
            return 0.0, -z[V] / self.tau
        return 0.0, (s.cruise_speed - z[V]) / self.tau

    def _lqr(self, t: float, z: np.ndarray, s: Crossing) -> tuple[float, float]:
        """Appendix A: μ = −K(ζ − q*) on ζ = [x, y, ẋ, ẏ] with q* = [·, 0, v_d, 0] on the passageway.

        Along x the reference moves with the agent (no position error), at v_d = v_c, or for a
        stopping agent before t_resume v_d = v_c·clip((x_stop − x)/(v_c·T_b), 0, 1): it slows down
        over the last v_c·T_b metres before x_stop (T_b the code's braking time constant).
        """
        vel = self.model.velocity(z)
        v_d = s.cruise_speed
        if s.stops and t < s.t_resume:
            v_d *= min(1.0, max(0.0, (s.x_stop - z[0]) / (s.cruise_speed * self.tau)))
        mu_x, mu_y = -self.kv * (float(vel[0]) - v_d), -self.kp * float(z[1]) - self.kv * float(vel[1])
        return self.model.input_for_acceleration(z.tolist(), mu_x, mu_y, self.eps, signed_low_speed=True)
