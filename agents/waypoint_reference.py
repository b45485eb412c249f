"""The author's time-scheduled waypoint reference for the intersection vehicles (docs/intersection.md §Author-code profile).

A vehicle follows waypoints w_0, …, w_{n−1} (through the box, then far out); segment g runs from
the position x_S where the vehicle switched to it towards w_g in T_g seconds, along a line or a
left quarter circle of radius R_g. Per step (docs/intersection.md §Reference, equations as the
author's table code computed them):

* switching: g ← g + 1 (capped at n − 1) when ‖w_g − p‖ < tol, or the next waypoint is closer than
  w_g, or p has gone past w_g (‖p‖ > ‖w_g‖, cos∠(w_g, p) > 0.5 and cos∠(w_g, p₀) < −0.5); on a
  switch (and at the first step) t0 = t, x_S = p, θ0 = ψ;
* time parameter τ_t = min((t − t0)/T_g, 1);
* line: Δ = w_g − x_S, τ̂_j = (p_j − x_S,j)/Δ_j (0 where Δ_j = 0), τ = min(1, max(τ_t, τ̂_1, τ̂_2)),
  r = x_S + τΔ, ṙ = Δ/T_g while τ < 1, else (r − p)/0.01 if ‖r − p‖ > 0.01, else 0; r̈ = 0;
* left arc: c = x_S + R(−sin θ0, cos θ0), φ0 = θ0 − π/2, φ_f = θ0, θ̇ = (φ_f − φ0)/T_g,
  τ̂ = (∠p − φ0)/(φ_f − φ0) with ∠p the polar angle of p about the box centre, τ = min(1, max(τ_t, τ̂)),
  θ = φ0 + τ(φ_f − φ0), r = c + R(cos θ, sin θ), ṙ = Rθ̇(−sin θ, cos θ), r̈ = −Rθ̇²(cos θ, sin θ).

One departure, for approaches the author never turned from: ∠p − φ0 is wrapped to (−π, π] (the
author's unwrapped difference is right only for the northbound turner, whose arc does not cross ±π).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from safe_envs.errors import ConfigError

#: rotation of each approach relative to "south" (heading +y), as in the intersection layout
_ROTATION = {"south": 0.0, "east": 0.5 * math.pi, "north": math.pi, "west": -0.5 * math.pi}


def _rotate(x: float, y: float, angle: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return c * x - s * y, s * x + c * y


def wrap_angle(a: float) -> float:
    """a wrapped to (−π, π]."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))


@dataclass(frozen=True)
class Segment:
    target: tuple[float, float]  # w_g
    duration: float  # T_g
    radius: float  # R_g: 0 for a line, > 0 for a left quarter circle


def waypoint_schedule(
    approach: str, kind: str, start_distance: float, lane_width: float, far: float,
    avg_speed: float, first_T: float, turn_T: tuple[float, float, float], last_T: float,
) -> tuple[Segment, ...]:
    """The author's waypoints and segment times for one vehicle (docs/intersection.md §Reference).

    straight: (w/2, −w) → (w/2, w) → (w/2, far) with T = (d0/avg_speed, first_T, last_T);
    left: (w/2, −w) → (w/2, 0) → arc of radius w/2 → (0, w/2) → (−w, w/2) → (−far, w/2) with
    T = (d0/avg_speed, *turn_T, last_T) — written for the "south" approach and rotated.
    """
    if approach not in _ROTATION:
        raise ConfigError(f"approach must be one of {tuple(_ROTATION)}, got {approach!r}")
    if not (avg_speed > 0 and first_T > 0 and last_T > 0 and all(t > 0 for t in turn_T)):
        raise ConfigError("the reference's average speed and segment times must be positive")
    hw, w = 0.5 * lane_width, lane_width
    first = start_distance / avg_speed
    if kind == "straight":
        local = [((hw, -w), first, 0.0), ((hw, w), first_T, 0.0), ((hw, far), last_T, 0.0)]
    elif kind == "left":
        t_in, t_arc, t_out = turn_T
        local = [((hw, -w), first, 0.0), ((hw, 0.0), t_in, 0.0), ((0.0, hw), t_arc, hw), ((-w, hw), t_out, 0.0), ((-far, hw), last_T, 0.0)]
    else:
        raise ConfigError(f"the author's reference has straight and left-turn waypoints only, got route {kind!r}")
    rot = _ROTATION[approach]
    return tuple(Segment(_rotate(*target, rot), float(T), float(R)) for target, T, R in local)


class TimeScheduledReference:
    """One vehicle's reference r(t), ṙ(t), r̈(t) (module docstring); stateful over an episode."""

    def __init__(self, segments: tuple[Segment, ...], tolerance: float = 0.25, pull_tolerance: float = 0.01) -> None:
        if not segments:
            raise ConfigError("a waypoint reference needs at least one segment")
        self.segments = segments
        #: per step the switching test reads w_g, w_{g+1} (capped) and ‖w_g‖: looked up, not recomputed
        last = len(segments) - 1
        self._targets = tuple((seg.target, segments[min(g + 1, last)].target, math.hypot(*seg.target)) for g, seg in enumerate(segments))
        self.tolerance = float(tolerance)
        self.pull_tolerance = float(pull_tolerance)
        self.g = 0
        self._started = False

    @property
    def on_last_segment(self) -> bool:
        """g reached the last waypoint: the author's per-vehicle success."""
        return self.g == len(self.segments) - 1

    def _advance(self, px: float, py: float) -> bool:
        (wx, wy), (nx, ny), nw = self._targets[self.g]
        d = math.hypot(wx - px, wy - py)
        if d < self.tolerance or math.hypot(nx - px, ny - py) < d or self._past(wx, wy, nw, px, py):
            self.g = min(self.g + 1, len(self.segments) - 1)
            return True
        return False

    def _past(self, wx: float, wy: float, nw: float, px: float, py: float) -> bool:
        np_, n0 = math.hypot(px, py), self._n0
        if not (np_ > nw and nw > 0 and n0 > 0):
            return False
        cos_p = (wx * px + wy * py) / (nw * np_)
        cos_0 = (wx * self._p0[0] + wy * self._p0[1]) / (nw * n0)
        return cos_p > 0.5 and cos_0 < -0.5

    def __call__(self, px: float, py: float, psi: float, t: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """(r, ṙ, r̈) at time t for the vehicle at p = (px, py) with heading ψ."""
        if not self._started:
            self._started = True
            self._p0 = (px, py)
            self._n0 = math.hypot(px, py)
            switched = True
            self._advance(px, py)
        else:
            switched = self._advance(px, py)
        if switched:
            self._t0, self._xs, self._theta0 = t, (px, py), psi
        seg = self.segments[self.g]
        tau_t = min((t - self._t0) / seg.duration, 1.0)
        if seg.radius > 0:
            return self._arc(seg, px, py, tau_t)
        return self._line(seg, px, py, tau_t)

    def _line(self, seg: Segment, px: float, py: float, tau_t: float):
        xs, ys = self._xs
        dx, dy = seg.target[0] - xs, seg.target[1] - ys
        tx = (px - xs) / dx if dx != 0 else 0.0
        ty = (py - ys) / dy if dy != 0 else 0.0
        tau = min(1.0, max(tau_t, tx, ty))
        rx, ry = xs + tau * dx, ys + tau * dy
        if tau < 1.0:
            vel = (dx / seg.duration, dy / seg.duration)
        elif math.hypot(rx - px, ry - py) > self.pull_tolerance:
            vel = ((rx - px) / self.pull_tolerance, (ry - py) / self.pull_tolerance)
        else:
            vel = (0.0, 0.0)
        return (rx, ry), vel, (0.0, 0.0)

    def _arc(self, seg: Segment, px: float, py: float, tau_t: float):
        R, th0 = seg.radius, self._theta0
        cx, cy = self._xs[0] - R * math.sin(th0), self._xs[1] + R * math.cos(th0)
        phi0, phif = th0 - 0.5 * math.pi, th0
        rate = (phif - phi0) / seg.duration
        tau_hat = wrap_angle(math.atan2(py, px) - phi0) / (phif - phi0)
        theta = phi0 + min(1.0, max(tau_t, tau_hat)) * (phif - phi0)
        c, s = math.cos(theta), math.sin(theta)
        return (cx + R * c, cy + R * s), (-R * rate * s, R * rate * c), (-R * rate * rate * c, -R * rate * rate * s)
