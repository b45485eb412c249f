"""Appendix-A LQR nominal control for the intersection vehicles (thesis §2.3.1) and the rovers (§2.3.2).

* :func:`diagonal_double_integrator_gain` — the LQR gain of the planar double integrator for
  diagonal Q, R in closed form. Per axis (ẍ = μ, cost q_p x² + q_v ẋ² + r μ²) the Riccati
  equation gives K = [√(q_p/r), √((q_v + 2√(q_p r))/r)]; identical to scipy's CARE solution
  (tested) at a fraction of the cost, which matters at 4 vehicles × 2000 steps × 6000 trials.
* :class:`FastBicycleLQR` — :class:`~agents.bicycle_lqr.BicycleLQRTracker` (Appendix A) evaluated
  on floats with that gain; the same law and output as the parent (tested).
* :class:`RouteLQRTracker` — the waypoint reference of the intersection: q* is the closest point
  of the vehicle's route with the desired velocity v_d(s)·(route tangent), so the LQR corrects
  the lateral offset and tracks the speed schedule. v_d is ``cruise_speed`` (7.5 m/s, the author's
  average approach speed, docs/sources.md §2.2) on straight segments and ``turn_speed`` on the
  turning arc (2 m/s on the 1.5 m radius), approached with a constant deceleration
  ``turn_decel``; Q = diag(10, 10, 1, 1), R = I. The thesis gives no reference speeds or weights;
  these are our documented choices. ``curvature_feedforward`` (default on) adds the reference's
  acceleration to the LQR input, μ = μ_ff − K(ζ − q*) with μ_ff = κ·(ṗ·t)²·n: the centripetal
  acceleration of a point moving along the route (curvature κ, unit tangent t, left normal n) at the
  vehicle's own tangential speed. It holds the 1.5 m arc at the speed the QP imposes; without it a
  turner taking the arc at 6 m/s strays up to 2.0 m from its route, with it 0.49 m
  (docs/intersection.md §Nominal).
* :class:`IntersectionLQR` — the joint policy: one tracker per vehicle (route trackers on the
  lanes, goal-seeking trackers in the free layout), u = [ω_1, a_1, …].
"""

from __future__ import annotations

import math

import numpy as np

from agents.base import Policy
from agents.bicycle_lqr import BicycleLQRTracker
from safe_envs.dynamics.multi_bicycle import agent_slice, control_slice
from safe_envs.errors import ConfigError
from safe_envs.scenarios.intersection_layout import projection_lines, segment_table

#: a native kernel before its first use (see IntersectionLQR.act)
_UNRESOLVED = object()


def diagonal_double_integrator_gain(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """LQR gain K (2×4) of ζ = [x, y, ẋ, ẏ], ζ̇ = [[0, I], [0, 0]]ζ + [0; I]μ for diagonal Q = diag(q), R = diag(r)."""
    q = np.asarray(q, dtype=float)
    r = np.asarray(r, dtype=float)
    if q.shape != (4,) or r.shape != (2,) or np.any(q < 0) or np.any(r <= 0) or q[0] <= 0 or q[1] <= 0:
        raise ConfigError(f"need Q = diag(q) with q ≥ 0 (position weights > 0) and R = diag(r) > 0; got {q}, {r}")
    K = np.zeros((2, 4))
    for axis in range(2):
        qp, qv, ra = q[axis], q[axis + 2], r[axis]
        K[axis, axis] = math.sqrt(qp / ra)
        K[axis, axis + 2] = math.sqrt((qv + 2.0 * math.sqrt(qp * ra)) / ra)
    return K


class FastBicycleLQR(BicycleLQRTracker):
    """Appendix-A tracking with the closed-form gain, on floats (see the module docstring).

    ``accel_limit``: saturate the nominal a at ±accel_limit inside the env's bound (None: the env's
    bound ā). The author's code saturated its nominal at 9.81 while its QP allowed ±1000.
    """

    def __init__(self, *args, accel_limit: float | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if accel_limit is not None and not float(accel_limit) > 0:
            raise ConfigError(f"accel_limit must be positive (or None), got {accel_limit}")
        self.accel_limit = None if accel_limit is None else float(accel_limit)

    def desired_acceleration(self, z, t):
        q_star, Q = self.reference(z, t)
        K = diagonal_double_integrator_gain(np.diagonal(Q), np.diagonal(self.R))
        zeta = np.concatenate([z[:2], self.model.velocity(z)])
        return -K @ (zeta - q_star)

    def reference_and_gain(self, z: np.ndarray, t: float) -> tuple[list[float], list[list[float]]]:
        """(q*, K) as floats for the act() hot path."""
        q_star, Q = self.reference(z, t)
        return q_star.tolist(), diagonal_double_integrator_gain(np.diagonal(Q), np.diagonal(self.R)).tolist()

    def _reference_terms(self, zl: list[float], t: float, vx: float, vy: float):
        """(q*, K, μ_ff) for one vehicle given as floats (ṗ = (vx, vy)); a goal-seeking reference has no
        feed-forward, μ_ff = 0."""
        qs, K = self.reference_and_gain(np.array(zl), t)
        return qs, K, 0.0, 0.0

    def act(self, x, t):
        zl = np.asarray(x, dtype=float)[self.agent_slice].tolist()
        return np.array(self.act_floats(zl, t))

    def act_floats(self, zl: list[float], t: float) -> tuple[float, float]:
        """(ω⁰, a⁰) for one vehicle's [x, y, ψ, β, v] given as floats (the Appendix-A law, saturated)."""
        px, py, psi, beta, v = zl
        c, s, tb = math.cos(psi), math.sin(psi), math.tan(beta)
        vx, vy = v * (c - s * tb), v * (s + c * tb)
        qs, K, fx, fy = self._reference_terms(zl, t, vx, vy)
        e = (px - qs[0], py - qs[1], vx - qs[2], vy - qs[3])
        mux = fx - (K[0][0] * e[0] + K[0][2] * e[2])
        muy = fy - (K[1][1] * e[1] + K[1][3] * e[3])
        omega, accel = self.model.input_for_acceleration_terms(beta, v, c, s, tb, vx, vy, mux, muy, self.eps, self.signed_low_speed)
        lo, hi = self._bounds
        return min(max(omega, lo[0]), hi[0]), min(max(accel, lo[1]), hi[1])

    def bind(self, env):
        super().bind(env)
        self._bounds = (self._u_lo.tolist(), self._u_hi.tolist())
        if self.accel_limit is not None:
            lo, hi = self._bounds
            lo[1], hi[1] = max(lo[1], -self.accel_limit), min(hi[1], self.accel_limit)
        return self


class RouteLQRTracker(FastBicycleLQR):
    """Follows one intersection route (see the module docstring for the reference)."""

    def __init__(
        self,
        route,
        cruise_speed: float = 7.5,
        turn_speed: float = 2.0,
        turn_decel: float = 3.0,
        q_position: float = 10.0,
        q_velocity: float = 1.0,
        curvature_feedforward: bool = True,
        **kwargs,
    ) -> None:
        super().__init__(goal=(0.0, 0.0), **kwargs)
        self.curvature_feedforward = bool(curvature_feedforward)
        if not (cruise_speed > 0 and turn_speed > 0 and turn_decel > 0 and q_position > 0 and q_velocity >= 0):
            raise ConfigError("route tracking needs positive speeds, deceleration and position weight")
        self.route = route
        self.cruise_speed, self.turn_speed, self.turn_decel = float(cruise_speed), float(turn_speed), float(turn_decel)
        self.Q = np.diag([q_position, q_position, q_velocity, q_velocity])
        self._turn = (route.turn_start(), route.turn_end())
        self._K = diagonal_double_integrator_gain(np.diagonal(self.Q), np.diagonal(self.R)).tolist()  # Q, R constant

    def desired_speed(self, s: float) -> float:
        """v_d(s): cruise speed, braking at ``turn_decel`` into the turn, ``turn_speed`` on the arc."""
        start, end = self._turn
        if start is None or s >= end:
            return self.cruise_speed
        if s >= start:
            return self.turn_speed
        return min(self.cruise_speed, math.sqrt(self.turn_speed**2 + 2.0 * self.turn_decel * (start - s)))

    def _reference_floats(self, z) -> list[float]:
        proj = self.route.project(float(z[0]), float(z[1]))
        vd = self.desired_speed(proj.s)
        return [proj.x, proj.y, vd * proj.tx, vd * proj.ty]

    def reference(self, z, t):
        return np.array(self._reference_floats(z)), self.Q

    def reference_and_gain(self, z, t):
        return self._reference_floats(z), self._K

    def _reference_terms(self, zl, t, vx, vy):
        """q* (as :meth:`_reference_floats`), K and the feed-forward κ·(ṗ·t)²·n at the closest route
        point, from one projection of the position."""
        s, px, py, tx, ty, curvature = self.route.project_values(zl[0], zl[1])
        vd = self.desired_speed(s)
        qs = (px, py, vd * tx, vd * ty)
        if not self.curvature_feedforward or curvature == 0.0:
            return qs, self._K, 0.0, 0.0
        vt = vx * tx + vy * ty
        c = curvature * vt * vt
        return qs, self._K, -c * ty, c * tx


def _tracker_row(tr: RouteLQRTracker) -> list[float]:
    """One vehicle's numbers in the kernel's table (:data:`ACT_SOURCE` names the columns)."""
    (K00, _, K02, _), (_, K11, _, K13) = tr._K
    (lo_w, lo_a), (hi_w, hi_a) = tr._bounds
    start, end = tr._turn
    turns = start is not None
    return [
        K00, K02, K11, K13, lo_w, hi_w, lo_a, hi_a, tr.eps, tr.model.lr, tr.cruise_speed, tr.turn_speed, tr.turn_decel,
        1.0 if turns else 0.0, start if turns else 0.0, end if turns else 0.0, 1.0 if tr.curvature_feedforward else 0.0,
    ]


#: ``act_native(x, n, par, first, seg, u)``: :meth:`RouteLQRTracker.act_floats` of vehicles 0 … n − 1 on
#: floats, (ω⁰_i, a⁰_i) written to u[2i], u[2i + 1], in the Python law's operations and order: the route
#: projection (:func:`~safe_envs.scenarios.intersection_layout.projection_lines` on the route tables
#: ``first``, ``seg``), v_d(s) of :meth:`RouteLQRTracker.desired_speed`, the feed-forward of
#: :meth:`RouteLQRTracker._reference_terms`, the map of :meth:`DynamicBicycle.input_for_acceleration_terms`
#: and the clamps. Row i of ``par`` holds vehicle i's numbers: 0–3 the gains K00, K02, K11, K13; 4–7 the
#: bounds ω_lo, ω_hi, a_lo, a_hi; 8 the low-speed ε; 9 l_r; 10–12 cruise speed, turn speed, turn
#: deceleration; 13 whether the route turns, 14–15 where its turn starts and ends; 16 the feed-forward
#: switch. It returns False where the Python law must run instead: a NaN or far position (no closest
#: segment, or a squared distance that may overflow where CPython's ``**`` raises), an infinite angle
#: (CPython's trig raises), the low-speed law (CPython's ``math.hypot``).
ACT_SOURCE = "\n".join(
    [
        "def act_native(x, n, par, first, seg, u):",
        "    i = 0",
        "    while i < n:",
        "        px = x[5 * i]",
        "        py = x[5 * i + 1]",
        "        psi = x[5 * i + 2]",
        "        beta = x[5 * i + 3]",
        "        v = x[5 * i + 4]",
        "        if not (abs(px) < 1e150 and abs(py) < 1e150) or abs(psi) == math.inf or abs(beta) == math.inf:",
        "            return False",
        "        c = math.cos(psi)",
        "        s = math.sin(psi)",
        "        tb = math.tan(beta)",
        "        vx = v * (c - s * tb)",
        "        vy = v * (s + c * tb)",
        "        ps = 0.0",
        "        pqx = 0.0",
        "        pqy = 0.0",
        "        ptx = 0.0",
        "        pty = 0.0",
        "        pk = 0.0",
        *["        " + line for line in projection_lines(["ps", "pqx", "pqy", "ptx", "pty", "pk"])],
        "        if not found:",
        "            return False",
        "        if par[i, 13] == 0.0 or ps >= par[i, 15]:",
        "            vd = par[i, 10]",
        "        elif ps >= par[i, 14]:",
        "            vd = par[i, 11]",
        "        else:",
        "            vd = min(par[i, 10], math.sqrt(par[i, 11] ** 2 + 2.0 * par[i, 12] * (par[i, 14] - ps)))",
        "        e0 = px - pqx",
        "        e1 = py - pqy",
        "        e2 = vx - vd * ptx",
        "        e3 = vy - vd * pty",
        "        fx = 0.0",
        "        fy = 0.0",
        "        if par[i, 16] != 0.0 and pk != 0.0:",
        "            vt = vx * ptx + vy * pty",
        "            cc = pk * vt * vt",
        "            fx = -cc * pty",
        "            fy = cc * ptx",
        "        mux = fx - (par[i, 0] * e0 + par[i, 1] * e2)",
        "        muy = fy - (par[i, 2] * e1 + par[i, 3] * e3)",
        "        if abs(v) < par[i, 8]:",
        "            return False",
        "        sec2 = 1.0 / math.cos(beta) ** 2",
        "        psi_dot = v * tb / par[i, 9]",
        "        r0 = mux + vy * psi_dot",
        "        r1 = muy - vx * psi_dot",
        "        s00 = -v * s * sec2",
        "        s01 = c - s * tb",
        "        s10 = v * c * sec2",
        "        s11 = s + c * tb",
        "        det = -v * sec2",
        "        om = (r0 * s11 - s01 * r1) / det",
        "        ac = (s00 * r1 - s10 * r0) / det",
        "        u[2 * i] = min(max(om, par[i, 4]), par[i, 5])",
        "        u[2 * i + 1] = min(max(ac, par[i, 6]), par[i, 7])",
        "        i += 1",
        "    return True",
    ]
) + "\n"
ACT_SIGNATURE = "boolean(float64[:], int64, float64[:, ::1], int64[::1], float64[:, ::1], float64[::1])"


class IntersectionLQR(Policy):
    """Joint nominal u⁰ = [ω⁰_1, a⁰_1, …] from one Appendix-A tracker per vehicle."""

    def __init__(
        self,
        cruise_speed: float = 7.5,
        turn_speed: float = 2.0,
        turn_decel: float = 3.0,
        q_position: float = 10.0,
        q_velocity: float = 1.0,
        r: float | list = 1.0,
        low_speed_eps: float = 0.1,
        signed_low_speed: bool = False,
        goal_speed: float = 0.5,
        slow_down_distance: float = 4.0,
        q_gain: float = 4.0,
        q_max: float = 40.0,
        curvature_feedforward: bool = True,
        accel_limit: float | None = None,
    ) -> None:
        self.route_options = dict(
            cruise_speed=cruise_speed, turn_speed=turn_speed, turn_decel=turn_decel, q_position=q_position, q_velocity=q_velocity,
            curvature_feedforward=curvature_feedforward,
        )
        self.goal_options = dict(speed=goal_speed, slow_down_distance=slow_down_distance, q_gain=q_gain, q_max=q_max)
        self.common = dict(r=r, low_speed_eps=low_speed_eps, signed_low_speed=signed_low_speed, accel_limit=accel_limit)

    def bind(self, env):
        super().bind(env)
        base = self.env
        if not hasattr(base, "n_vehicles"):
            raise ConfigError(f"IntersectionLQR drives IntersectionEnv vehicles; got {type(base).__name__}")
        lr = float(base.config["lr"])
        self.trackers = []
        for i in range(base.n_vehicles):
            slices = dict(agent_slice=agent_slice(i), control_slice=control_slice(i), lr=lr, **self.common)
            if base.free_layout:
                tracker = FastBicycleLQR(goal=base.goals[i], **self.goal_options, **slices)
            else:
                tracker = RouteLQRTracker(base.routes[i], **self.route_options, **slices)
            self.trackers.append(tracker.bind(env))
        self._state_dim = base.safety_spec.model.state_dim
        self.__dict__.pop("_kernel", None)  # new trackers: the kernel is resolved again on the next act
        self.native_reason = None
        return self

    #: the native act (:data:`ACT_SOURCE` compiled) once resolved on the first act, or None where the
    #: Python law runs; :attr:`native_reason` says why not
    _kernel = _UNRESOLVED
    native_reason: str | None = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()  # a copy resolves its own kernel (machine code is not copied)
        state.pop("_kernel", None)
        return state

    def _resolve_kernel(self):
        """:data:`ACT_SOURCE` compiled (:func:`safe_envs.native.compile_kernel`; one kernel for every
        scene) with this policy's tables, or None with :attr:`native_reason` (the free layout's
        goal-seeking trackers, numba missing or off)."""
        from safe_envs.native import compile_kernel

        route = [type(tr) is RouteLQRTracker and tr.agent_slice.start == 5 * i and tr.control_slice.start == 2 * i for i, tr in enumerate(self.trackers)]
        if not all(route):
            self.native_reason = "the free layout's goal-seeking trackers have no native form"
            return None
        kernel = compile_kernel(ACT_SOURCE, "act_native", ACT_SIGNATURE)
        if not callable(kernel):
            self.native_reason = kernel
            return None
        self._par = np.array([_tracker_row(tr) for tr in self.trackers], dtype=float)
        self._first, self._seg = segment_table(tuple(tr.route for tr in self.trackers))
        return kernel

    def act(self, x, t):
        x = np.asarray(x, dtype=float)
        kernel = self._kernel
        if kernel is _UNRESOLVED:
            kernel = self._kernel = self._resolve_kernel()
        if kernel is not None and x.shape == (self._state_dim,):
            u = np.empty(2 * len(self.trackers))
            # the route trackers' law in one native call: the doubles of the loop below
            if kernel(x, len(self.trackers), self._par, self._first, self._seg, u):
                return u
        xl = x.tolist()
        u = []
        for tr in self.trackers:
            u.extend(tr.act_floats(xl[tr.agent_slice], t))
        return np.array(u)
