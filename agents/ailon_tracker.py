"""The author's intersection nominal: an FxTS kinematic-bicycle trajectory tracker (Ailon 2020) per vehicle.

The thesis (§2.3.1) names the Appendix-A LQR; the author's table code used this tracker on the
time-scheduled waypoint reference of :mod:`agents.waypoint_reference` (docs/intersection.md
§Author-code profile, with the equations below). For a vehicle z = [x, y, ψ, β, v] and a
reference (r, ṙ_d, r̈_d):

1. φ_d = atan2(ẏ_d, ẋ_d), v_d = ‖ṙ_d‖, V = v/cos β; e = round₁₂(p − r).
2. If ψ ∈ (π/4, 3π/4) ∪ (−3π/4, −π/4): every planar vector (a, b) → (b, −a), ψ and φ_d − π/2, k1 ↔ k2
   (a change of frame; it changes the result only through the roundings).
3. β_d = wrap(atan2(round₂ẏ_d, round₂ẋ_d) − φ_d); virtual velocity P = ṙ_d − K e, K = diag(k1, k2).
4. ė = V(cos ψ − sin ψ tan β, sin ψ + cos ψ tan β) − v_d(cos φ_d − sin φ_d tan β_d, sin φ_d + cos φ_d tan β_d),
   Ṗ = r̈_d − K ė.
5. θ_s = atan2(round₂P_y, round₂P_x), θ̇_s = (Ṗ_y P_x − Ṗ_x P_y)/‖P‖², e3 = wrap(ψ + β − θ_s),
   ė3* = −sgn(e3)(a1|e3|^½ + a2|e3|^{3/2}); β̇ = round₂(ė3* + θ̇_s − V tan β / l_r).
6. With ρ = ‖e‖, σ = e·ė, M = −a3ρ − a4ρ⁴, N = e·P, Ṁ = −a3σ/ρ − 4a4ρ²σ, Ṅ = ė·P + e·Ṗ:
   Ḃ = (M/N)(P·Ṗ/‖P‖) + ((ṀN − MṄ)/N²)‖P‖ (Ḃ = 0 when e = 0); a = P·Ṗ/‖P‖ + Ḃ.
7. u = [β̇, a cos β − v β̇ tan β], saturated at ±``omega_limit`` (4π) and ±``accel_limit`` (9.81).

Gains a1 = a2 = 0.4, a3 = a4 = 0.8, k1 = k2 = 2 (the author's control parameters). The thesis's
plant (2.8) has ω = β̇, so the first output is the env's ω. One guard the author's code lacks:
where N = 0 or ‖P‖ = 0 (measure-zero events that would give NaN) the corresponding term is 0.
"""

from __future__ import annotations

import math

import numpy as np

from agents.base import Policy
from agents.waypoint_reference import TimeScheduledReference, waypoint_schedule, wrap_angle
from safe_envs.errors import ConfigError

_QUARTER = 0.25 * math.pi
_THREE_QUARTERS = 3 * _QUARTER
_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi
#: |y| below 2⁵²: every integer is a double and y − ⌊y⌋ is exact
_EXACT_INTEGERS = 2.0**52
#: fl(x·10ⁿ) is within |y|·2⁻⁵³ of the exact x·10ⁿ; twice that decides which side of a half it lies
_TIE_BAND = 2.0**-52


def _sgn(x: float) -> float:
    return (x > 0) - (x < 0)


def round_decimal(x: float, scale: float, ndigits: int) -> float:
    """``round(x, ndigits)`` for ``scale = 10.0**ndigits`` (an exact double: ndigits ≤ 22), bit for bit.

    Python's round returns the double nearest to x's exact value rounded half-even to ``ndigits``
    decimals, through a correctly rounded decimal string (~1 µs). Here: y = fl(x·scale) lies within
    |y|·2⁻⁵³ of the exact x·scale, so where y is farther than twice that from a half-integer, the
    nearest integer r of y is the exact value's; r / scale is then one correctly rounded IEEE
    division of two exact doubles, i.e. the double nearest to r·10⁻ⁿ — round's result. A zero
    keeps x's sign, as round's does. Near a half (a possible exact tie), beyond 2⁵² and for NaN/inf
    it is ``round`` itself.
    """
    y = x * scale
    if -_EXACT_INTEGERS < y < _EXACT_INTEGERS:
        n = math.floor(y)
        f = y - n
        if abs(f - 0.5) > abs(y) * _TIE_BAND:
            if f > 0.5:
                n += 1
            return n / scale if n else math.copysign(0.0, x)
    return round(x, ndigits)


def _wrap(a: float) -> float:
    """:func:`~agents.waypoint_reference.wrap_angle`'s operations, with its constants bound."""
    return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)


def ailon_fxts_control(
    z: list[float], r: tuple, rdot: tuple, r2dot: tuple, lr: float, a: tuple[float, float, float, float], k: tuple[float, float]
) -> tuple[float, float]:
    """(β̇, a) of the FxTS tracker (module docstring, steps 1–7 before saturation) for one vehicle on floats.

    The roundings round₁₂/round₂ are :func:`round_decimal` (round's results, faster).
    """
    px, py, psi, beta, v = z
    a1, a2, a3, a4 = a
    k1, k2 = k
    xd, yd = rdot
    xdd, ydd = r2dot
    cos, sin = math.cos, math.sin
    phi_d = math.atan2(yd, xd)
    v_d = math.hypot(xd, yd)
    V = v / cos(beta)
    e1, e2 = round_decimal(px - r[0], 1e12, 12), round_decimal(py - r[1], 1e12, 12)
    if _QUARTER < psi < _THREE_QUARTERS or -_THREE_QUARTERS < psi < -_QUARTER:
        e1, e2 = e2, -e1
        xd, yd = yd, -xd
        xdd, ydd = ydd, -xdd
        psi = _wrap(psi - _HALF_PI)
        phi_d = _wrap(phi_d - _HALF_PI)
        k1, k2 = k2, k1
    beta_d = _wrap(math.atan2(round_decimal(yd, 100.0, 2), round_decimal(xd, 100.0, 2)) - phi_d)
    p1, p2 = xd - k1 * e1, yd - k2 * e2
    c, s, tb = cos(psi), sin(psi), math.tan(beta)
    cd, sd, tbd = cos(phi_d), sin(phi_d), math.tan(beta_d)
    ed1 = V * (c - s * tb) - v_d * (cd - sd * tbd)
    ed2 = V * (s + c * tb) - v_d * (sd + cd * tbd)
    pd1, pd2 = xdd - k1 * ed1, ydd - k2 * ed2
    pn2 = p1 * p1 + p2 * p2
    pn = math.sqrt(pn2)
    theta_s = math.atan2(round_decimal(p2, 100.0, 2), round_decimal(p1, 100.0, 2))
    theta_s_dot = (pd2 * p1 - pd1 * p2) / pn2 if pn2 > 0 else 0.0
    e3 = _wrap(psi + beta - theta_s)
    e3_dot = -_sgn(e3) * (a1 * abs(e3) ** 0.5 + a2 * abs(e3) ** 1.5)
    beta_dot = round_decimal(e3_dot + theta_s_dot - V * tb / lr, 100.0, 2)
    if e1 == 0.0 and e2 == 0.0:
        b_dot = 0.0
    else:
        rho = math.hypot(e1, e2)
        sigma = e1 * ed1 + e2 * ed2
        M = -a3 * rho - a4 * rho**4
        N = e1 * p1 + e2 * p2
        M_dot = -a3 * sigma / rho - 4.0 * a4 * rho * rho * sigma
        N_dot = ed1 * p1 + ed2 * p2 + e1 * pd1 + e2 * pd2
        b_dot = (M / N) * ((p1 * pd1 + p2 * pd2) / pn) + ((M_dot * N - M * N_dot) / (N * N)) * pn if (N != 0 and pn > 0) else 0.0
    accel = ((p1 * pd1 + p2 * pd2) / pn if pn > 0 else 0.0) + b_dot
    return beta_dot, accel * math.cos(beta) - v * beta_dot * tb


class AilonFxTSTracker(Policy):
    """Joint nominal u⁰ = [ω⁰_1, a⁰_1, …]: the FxTS tracker per vehicle on its time-scheduled reference."""

    def __init__(
        self,
        a1: float = 0.4,
        a2: float = 0.4,
        a3: float = 0.8,
        a4: float = 0.8,
        k1: float = 2.0,
        k2: float = 2.0,
        avg_speed: float = 7.5,  # first segment lasts d0/avg_speed
        first_T: float = 0.1,  # the box crossing of a straight route (1f3bab5: 2.0)
        turn_T: tuple = (1.0, 2.0, 1.0),  # left turn: to the arc, the arc, out of the box
        last_T: float = 8.0,
        waypoint_tolerance: float = 0.25,
        omega_limit: float = 4.0 * math.pi,
        accel_limit: float = 9.81,
    ) -> None:
        gains = (a1, a2, a3, a4, k1, k2)
        if not all(float(x) > 0 for x in gains):
            raise ConfigError(f"the FxTS tracker's gains must be positive, got {gains}")
        if len(tuple(turn_T)) != 3:
            raise ConfigError(f"turn_T holds three segment times (to the arc, the arc, out), got {turn_T}")
        self.a = (float(a1), float(a2), float(a3), float(a4))
        self.k = (float(k1), float(k2))
        self.schedule = dict(avg_speed=float(avg_speed), first_T=float(first_T), turn_T=tuple(float(t) for t in turn_T), last_T=float(last_T))
        self.tolerance = float(waypoint_tolerance)
        self.limits = (float(omega_limit), float(accel_limit))

    def bind(self, env):
        super().bind(env)
        base = self.env
        if not hasattr(base, "routes") or getattr(base, "free_layout", True):
            raise ConfigError(f"the FxTS tracker follows intersection lanes; {type(base).__name__} has none (or a free layout)")
        self.lr = float(base.config["lr"])
        self.references: list[TimeScheduledReference] = []
        return self

    def reset(self) -> None:
        """New references: the schedule's first segment time depends on the initial distance d0."""
        self.references = []

    def _build_references(self, xl: list[float]) -> None:
        base = self.env
        c = base.config
        for i, (approach, kind) in enumerate(zip(base.approaches, base.route_kinds)):
            d0 = max(abs(xl[5 * i]), abs(xl[5 * i + 1]))  # distance along the lane (the lateral offset is w/2)
            segments = waypoint_schedule(approach, kind, d0, float(c["lane_width"]), float(c["route_far"]), **self.schedule)
            self.references.append(TimeScheduledReference(segments, self.tolerance))

    def act(self, x, t):
        xl = np.asarray(x, dtype=float).tolist()
        if not self.references:
            self._build_references(xl)
        w_max, a_max = self.limits
        u = []
        for i, ref in enumerate(self.references):
            z = xl[5 * i : 5 * i + 5]
            r, rdot, r2dot = ref(z[0], z[1], z[2], t)
            omega, accel = ailon_fxts_control(z, r, rdot, r2dot, self.lr, self.a, self.k)
            u += [min(max(omega, -w_max), w_max), min(max(accel, -a_max), a_max)]
        return np.array(u)
