"""Geometry of the unsignaled four-way intersection (thesis §2.1.3, §2.3.1; docs/sources.md §2.2).

One lane per direction, lane width w (3 m), right-hand traffic, origin at the centre of the box
|x|, |y| ≤ w. Approach "south" drives north in the lane x = +w/2; the other approaches are that
one rotated about the origin ("east" drives west at y = +w/2, "north" south at x = −w/2, "west"
east at y = −w/2), matching the author's agents A1–A4 (docs/sources.md §2.2).

Routes are polylines of straight and circular segments, parameterized by arc length s:

* ``straight``: through the box to the far side;
* ``left``: to the box centre line, a quarter circle of radius w/2 about the origin, then out in the
  crossing lane (the author's left-turn waypoints (1.5, 0) → (0, 1.5), radius 1.5);
* ``right``: a quarter circle of radius w/2 about the near corner into the right-hand lane.

The exit of a route is where it leaves the box (the "second waypoint" of the author's code);
a vehicle has exited when its progress along the route passes it. Everything is pure Python on
floats: these run once per vehicle per step; :class:`RouteProjections` computes every vehicle's
projection in one native call where numba is available (the same numbers, tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from safe_envs.errors import ConfigError

#: the native float64 dtype (a singleton: `is` tells an array the kernel takes)
_FLOAT64 = np.dtype(np.float64)

APPROACHES = ("south", "north", "east", "west")
ROUTE_KINDS = ("straight", "left", "right")
#: rotation of each approach relative to "south" (which heads +y)
_ROTATION = {"south": 0.0, "east": 0.5 * math.pi, "north": math.pi, "west": -0.5 * math.pi}


def _rotate(x: float, y: float, angle: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return c * x - s * y, s * x + c * y


@dataclass(frozen=True)
class Line:
    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        # length and unit tangent, computed once (closest() runs per vehicle per step)
        L = math.hypot(self.x1 - self.x0, self.y1 - self.y0)
        object.__setattr__(self, "_geom", (L, (self.x1 - self.x0) / L, (self.y1 - self.y0) / L))

    @property
    def length(self) -> float:
        return self._geom[0]

    def closest(self, px: float, py: float):
        """(local s, point, unit tangent, curvature) of the closest point to p."""
        L, tx, ty = self._geom
        s = (px - self.x0) * tx + (py - self.y0) * ty
        # min(max(s, 0.0), L) written out (the builtins' call costs more than the rule): max keeps s
        # unless 0.0 > s, min keeps that unless L < it — the same result for −0.0 and NaN
        s = 0.0 if 0.0 > s else s
        s = L if L < s else s
        return s, self.x0 + s * tx, self.y0 + s * ty, tx, ty, 0.0

    def at(self, s: float):
        L = self.length
        return self.x0 + s * (self.x1 - self.x0) / L, self.y0 + s * (self.y1 - self.y0) / L

    def segment_row(self, start: float) -> list[float]:
        """This segment as a row of the table :func:`projection_lines` reads: kind 0, its start arc
        length, x0, y0, the unit tangent and the length (the numbers :meth:`closest` uses)."""
        L, tx, ty = self._geom
        return [0.0, start, self.x0, self.y0, tx, ty, L, 0.0, 0.0, 0.0]


@dataclass(frozen=True)
class Arc:
    cx: float
    cy: float
    radius: float
    theta0: float
    sweep: float  # signed: > 0 counter-clockwise (left turn)

    @property
    def length(self) -> float:
        return abs(self.sweep) * self.radius

    def closest(self, px: float, py: float):
        ang = math.atan2(py - self.cy, px - self.cx)
        # angle travelled from theta0 in the sweep direction, wrapped into [−π, π)
        sign = 1.0 if self.sweep > 0 else -1.0
        d = (sign * (ang - self.theta0) + math.pi) % (2 * math.pi) - math.pi
        d = min(max(d, 0.0), abs(self.sweep))
        theta = self.theta0 + sign * d
        c, s = math.cos(theta), math.sin(theta)
        return d * self.radius, self.cx + self.radius * c, self.cy + self.radius * s, -sign * s, sign * c, sign / self.radius

    def segment_row(self, start: float) -> list[float]:
        """This segment as a table row (see :meth:`Line.segment_row`): kind 1, its start, the centre,
        radius, θ0 and the constants :meth:`closest` derives (sign, −sign, |sweep|, sign/radius)."""
        sign = 1.0 if self.sweep > 0 else -1.0
        return [1.0, start, self.cx, self.cy, self.radius, self.theta0, sign, -sign, abs(self.sweep), sign / self.radius]

    def at(self, s: float):
        sign = 1.0 if self.sweep > 0 else -1.0
        theta = self.theta0 + sign * s / self.radius
        return self.cx + self.radius * math.cos(theta), self.cy + self.radius * math.sin(theta)


class Projection(NamedTuple):
    """The closest route point (a tuple: built four times per step, cheaper than a frozen dataclass)."""

    s: float  # arc length of the closest route point
    x: float
    y: float
    tx: float  # unit tangent there
    ty: float
    curvature: float  # signed, > 0 turning left


class Route:
    """A vehicle's path through the intersection: segments, the exit arc length, speed schedule."""

    def __init__(self, segments, s_exit: float, approach: str, kind: str) -> None:
        self.segments = tuple(segments)
        self.starts = []
        s = 0.0
        for seg in self.segments:
            self.starts.append(s)
            s += seg.length
        self.length = s
        self.s_exit = float(s_exit)
        self.approach, self.kind = approach, kind
        self._last = (None, None, None)
        #: the joint projection this route takes part in and its slot there (see :meth:`share`)
        self._shared: "tuple[RouteProjections, int] | None" = None
        #: (start arc length, bound closest()) per segment: the projection loop runs 4× per step
        self._pieces = tuple((start, seg.closest) for start, seg in zip(self.starts, self.segments))

    def project(self, px: float, py: float) -> Projection:
        """The closest route point to (px, py) (the last query is remembered: the env's progress and
        the next nominal step project the same position)."""
        values = self.project_values(px, py)
        return values if type(values) is Projection else Projection._make(values)

    def project_values(self, px: float, py: float) -> "Projection | list[float]":
        """:meth:`project`'s six numbers (s, x, y, tx, ty, curvature) as a sequence, without building a
        :class:`Projection` from the numbers of a shared native answer (:meth:`share`; the per-step
        hot path)."""
        lx, ly, last = self._last
        if px == lx and py == ly:
            return last
        shared = self._shared
        best = shared[0].row(shared[1], px, py) if shared is not None else None
        if best is None:
            best = self._project(px, py)
        self._last = (px, py, best)
        return best

    def share(self, projections: "RouteProjections", slot: int) -> None:
        """Take the answers of ``projections`` (vehicle ``slot``'s numbers of its last native call, by
        the same operations as :meth:`_project`) for the query they answered, as a remembered query."""
        self._shared = (projections, slot)

    def _project(self, px: float, py: float) -> Projection:
        best, best_d, best_start = None, math.inf, 0.0
        for start, closest in self._pieces:
            c = closest(px, py)
            d = (px - c[1]) ** 2 + (py - c[2]) ** 2
            if d < best_d - 1e-12:
                best, best_d, best_start = c, d, start
        s, qx, qy, tx, ty, k = best
        return Projection(best_start + s, qx, qy, tx, ty, k)

    def segment_rows(self) -> list[list[float]]:
        """Every segment as a table row (:meth:`Line.segment_row`, :meth:`Arc.segment_row`), in order."""
        return [seg.segment_row(start) for start, seg in zip(self.starts, self.segments)]

    def point(self, s: float) -> tuple[float, float]:
        s = min(max(s, 0.0), self.length)
        for start, seg in zip(reversed(self.starts), reversed(self.segments)):
            if s >= start:
                return seg.at(s - start)
        return self.segments[0].at(0.0)

    def turn_start(self) -> float | None:
        """Arc length where the first circular segment begins (None for a straight route)."""
        for start, seg in zip(self.starts, self.segments):
            if isinstance(seg, Arc):
                return start
        return None

    def turn_end(self) -> float | None:
        for start, seg in zip(self.starts, self.segments):
            if isinstance(seg, Arc):
                return start + seg.length
        return None


def make_route(approach: str, kind: str, start_distance: float, lane_width: float, far: float) -> Route:
    """The route of a vehicle entering from ``approach`` at ``start_distance`` from the centre."""
    if approach not in APPROACHES:
        raise ConfigError(f"approach must be one of {APPROACHES}, got {approach!r}")
    if kind not in ROUTE_KINDS:
        raise ConfigError(f"route must be one of {ROUTE_KINDS}, got {kind!r}")
    hw, w = 0.5 * lane_width, lane_width
    if not start_distance > w:
        raise ConfigError(f"vehicles must start outside the box (distance > {w}), got {start_distance}")
    # built for the "south" approach (heading +y in the lane x = +w/2), then rotated
    if kind == "straight":
        local = [("line", hw, -start_distance, hw, far)]
        s_exit = start_distance + w
    elif kind == "left":
        local = [("line", hw, -start_distance, hw, 0.0), ("arc", 0.0, 0.0, hw, 0.0, 0.5 * math.pi), ("line", 0.0, hw, -far, hw)]
        s_exit = start_distance + 0.5 * math.pi * hw + w
    else:
        local = [("line", hw, -start_distance, hw, -w), ("arc", w, -w, hw, math.pi, -0.5 * math.pi), ("line", w, -hw, far, -hw)]
        s_exit = start_distance - w + 0.5 * math.pi * hw
    rot = _ROTATION[approach]
    segments = []
    for seg in local:
        if seg[0] == "line":
            (x0, y0), (x1, y1) = _rotate(seg[1], seg[2], rot), _rotate(seg[3], seg[4], rot)
            segments.append(Line(x0, y0, x1, y1))
        else:
            cx, cy = _rotate(seg[1], seg[2], rot)
            segments.append(Arc(cx, cy, seg[3], seg[4] + rot, seg[5]))
    return Route(segments, s_exit, approach, kind)


def start_pose(approach: str, distance: float, lane_width: float) -> tuple[float, float, float]:
    """(x, y, ψ) of a vehicle in ``approach``'s lane at ``distance`` from the centre, facing the box."""
    rot = _ROTATION[approach]
    x, y = _rotate(0.5 * lane_width, -distance, rot)
    return x, y, math.atan2(math.sin(0.5 * math.pi + rot), math.cos(0.5 * math.pi + rot))


def segment_table(routes: "tuple[Route, ...]") -> tuple[np.ndarray, np.ndarray]:
    """(first, seg): the segment rows of every route stacked (``seg``, one row each, float64), and
    ``first[i] … first[i + 1]`` the rows of route i (int64), as :func:`projection_lines` reads them."""
    rows, first = [], [0]
    for route in routes:
        rows += route.segment_rows()
        first.append(len(rows))
    return np.array(first, dtype=np.int64), np.array(rows, dtype=float).reshape(len(rows), 10)


def projection_lines(targets: list[str]) -> list[str]:
    """Source lines on floats of :meth:`Route._project` of the point (``px``, ``py``) onto route ``i`` of
    the tables ``first``, ``seg`` (:func:`segment_table`): each segment's closest point as
    :meth:`Line.closest` / :meth:`Arc.closest` compute it, in their operations and order, the first one
    closer than the best so far by more than 1e-12 (``(Δx) ** 2 + (Δy) ** 2`` as written there) kept, its
    six numbers (s, x, y, tx, ty, curvature) assigned to ``targets``. ``found`` stays False where no
    segment qualifies (a NaN distance): where :meth:`Route._project` fails."""
    s_, qx_, qy_, tx_, ty_, k_ = targets
    # locals start with g_ so that a caller's own names (a vehicle's c, s, …) are never overwritten
    return [
        "g_best = math.inf",
        "found = False",
        "g_r = first[i]",
        "while g_r < first[i + 1]:",
        "    if seg[g_r, 0] == 0.0:",  # Line.closest
        "        g_x0 = seg[g_r, 2]",
        "        g_y0 = seg[g_r, 3]",
        "        g_tx = seg[g_r, 4]",
        "        g_ty = seg[g_r, 5]",
        "        g_s = (px - g_x0) * g_tx + (py - g_y0) * g_ty",
        "        g_s = 0.0 if 0.0 > g_s else g_s",
        "        g_s = seg[g_r, 6] if seg[g_r, 6] < g_s else g_s",
        "        g_qx = g_x0 + g_s * g_tx",
        "        g_qy = g_y0 + g_s * g_ty",
        "        g_k = 0.0",
        "    else:",  # Arc.closest
        "        g_cx = seg[g_r, 2]",
        "        g_cy = seg[g_r, 3]",
        "        g_radius = seg[g_r, 4]",
        "        g_theta0 = seg[g_r, 5]",
        "        g_sign = seg[g_r, 6]",
        "        g_ang = math.atan2(py - g_cy, px - g_cx)",
        "        g_d = (g_sign * (g_ang - g_theta0) + math.pi) % (2 * math.pi) - math.pi",
        "        g_d = min(max(g_d, 0.0), seg[g_r, 8])",
        "        g_theta = g_theta0 + g_sign * g_d",
        "        g_c = math.cos(g_theta)",
        "        g_sn = math.sin(g_theta)",
        "        g_s = g_d * g_radius",
        "        g_qx = g_cx + g_radius * g_c",
        "        g_qy = g_cy + g_radius * g_sn",
        "        g_tx = seg[g_r, 7] * g_sn",
        "        g_ty = g_sign * g_c",
        "        g_k = seg[g_r, 9]",
        "    g_dist = (px - g_qx) ** 2 + (py - g_qy) ** 2",
        "    if g_dist < g_best - 1e-12:",
        "        g_best = g_dist",
        "        found = True",
        f"        {s_} = seg[g_r, 1] + g_s",
        f"        {qx_} = g_qx",
        f"        {qy_} = g_qy",
        f"        {tx_} = g_tx",
        f"        {ty_} = g_ty",
        f"        {k_} = g_k",
        "    g_r += 1",
    ]


def _indent(lines: list[str], depth: int) -> list[str]:
    return ["    " * depth + line for line in lines]


#: ``project_routes(x, stride, n, first, seg, out)``: :meth:`Route._project` of vehicle i's position
#: (x[stride·i], x[stride·i + 1]) onto route i of the tables (:func:`segment_table`) for i < n, the six
#: numbers of each :class:`Projection` written to out[6i …]; False where one has no closest segment or a
#: coordinate is NaN or beyond 1e150 (a squared distance may overflow there, where CPython's ``**``
#: raises and numba's gives inf): the Python projection then runs, and raises where it raises.
PROJECT_ROUTES_SOURCE = "\n".join(
    [
        "def project_routes(x, stride, n, first, seg, out):",
        "    i = 0",
        "    while i < n:",
        "        px = x[stride * i]",
        "        py = x[stride * i + 1]",
        "        if not (abs(px) < 1e150 and abs(py) < 1e150):",
        "            return False",
        *_indent(projection_lines([f"out[6 * i + {r}]" for r in range(6)]), 2),
        "        if not found:",
        "            return False",
        "        i += 1",
        "    return True",
    ]
) + "\n"
PROJECT_ROUTES_SIGNATURE = "boolean(float64[:], int64, int64, int64[::1], float64[:, ::1], float64[::1])"


class RouteProjections:
    """Every vehicle's progress along its route at a joint state: :meth:`Route.project` per vehicle, or
    the same numbers from one native call (:data:`PROJECT_ROUTES_SOURCE` compiled by
    :func:`safe_envs.native.compile_kernel` once for every route set, resolved on first use; without
    numba, or with ``SAFE_ENVS_NATIVE=0``, the Python projections run). The routes take the last
    native answers as remembered queries (:meth:`Route.share`), so the nominal's projection of the same
    position is a hit without a :class:`Projection` built per vehicle and step."""

    def __init__(self, routes: "tuple[Route, ...]", stride: int) -> None:
        self.routes, self.stride = tuple(routes), int(stride)
        self._first, self._seg = segment_table(self.routes)
        #: the shortest joint state the kernel may read
        self._min_length = self.stride * (len(self.routes) - 1) + 2 if self.routes else 0
        self._kernel = None
        #: why the native call is not used (None while unresolved or when it is)
        self.native_reason: str | None = None
        self._resolved = False
        #: the last native answer: (the joint state's floats, the six numbers per vehicle)
        self._answer: "tuple[list[float], np.ndarray] | None" = None
        for slot, route in enumerate(self.routes):
            route.share(self, slot)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()  # a copy resolves its own kernel (machine code is not copied)
        state["_kernel"], state["_resolved"], state["native_reason"], state["_answer"] = None, False, None, None
        return state

    def _resolve(self) -> None:
        from safe_envs.native import compile_kernel

        self._resolved = True
        kernel = compile_kernel(PROJECT_ROUTES_SOURCE, "project_routes", PROJECT_ROUTES_SIGNATURE) if self.routes else "no routes"
        if callable(kernel):
            self._kernel = kernel
        else:
            self.native_reason = kernel

    def progress(self, x: np.ndarray, xl: list[float]) -> list[float]:
        """Every vehicle's arc length s of :meth:`Route.project` at the joint state ``x`` whose floats
        are ``xl``."""
        if not self._resolved:
            self._resolve()
        stride, kernel, routes = self.stride, self._kernel, self.routes
        if kernel is not None and type(x) is np.ndarray and x.dtype is _FLOAT64 and x.ndim == 1 and x.shape[0] >= self._min_length:
            out = np.empty(6 * len(routes))
            if kernel(x, stride, len(routes), self._first, self._seg, out):
                self._answer = (xl, out)
                return out[0::6].tolist()
        self._answer = None
        return [route.project_values(xl[stride * i], xl[stride * i + 1])[0] for i, route in enumerate(routes)]

    def row(self, slot: int, px: float, py: float) -> "list[float] | None":
        """The six numbers of vehicle ``slot``'s projection from the last native call if that vehicle
        was at (px, py) then (compared as :meth:`Route.project` compares a remembered query), else None."""
        answer = self._answer
        if answer is None:
            return None
        xl, out = answer
        k = self.stride * slot
        if xl[k] == px and xl[k + 1] == py:
            return out[6 * slot : 6 * slot + 6].tolist()
        return None
