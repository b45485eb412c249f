"""Exact closed-form solution of the one-row-plus-box QP with diagonal P.

Problem (any n):

    minimize ½ (x − x_u)ᵀ D (x − x_u)   s.t.   aᵀx ≥ b,   lb ≤ x ≤ ub,        D = diag(d), d > 0,

which is ½xᵀPx + qᵀx with P = D, x_u = −q/d. With the multiplier λ ≥ 0 of the row, the KKT
conditions separate per coordinate:

    x(λ) = clip(x_u + λ r, lb, ub),   r = a / d.

g(λ) = aᵀx(λ) is continuous, non-decreasing and piecewise linear (coordinate i moves, with slope
aᵢrᵢ = aᵢ²/dᵢ, only while x_u,ᵢ + λrᵢ is inside [lbᵢ, ubᵢ]). So

* if g(0) = aᵀclip(x_u) ≥ b, the row is inactive and x(0) is the answer;
* else the problem is infeasible iff max over the box of aᵀx < b (up to a relative tolerance of
  ``FEASIBILITY_RTOL``);
* else λ* solves g(λ*) = b: find the last breakpoint λ_lo with g(λ_lo) < b; g is linear on
  [λ_lo, λ*], so λ* follows from g at the two breakpoints around it (or, in the batch code, from
  the set of coordinates free on that segment).

"Project onto the half-space, then clip" is *not* this solution: clipping after the projection
can break the row again (see docs/sources.md §Q1 and the counterexample in the tests).

Two implementations share this algorithm: :func:`solve_one_row_box` in pure Python on floats (for
single problems: numpy on tiny arrays costs more than the whole algorithm) and
:func:`solve_one_row_box_batch`, vectorized over a leading batch axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from time import perf_counter

import numpy as np

from wrappers.qp.problem import (
    ERROR,
    INFEASIBLE,
    OPTIMAL,
    ProblemRejected,
    QPData,
    QPSolution,
    QPSolver,
    as_arrays,
    box_is_valid,
    check_values,
)

FEASIBILITY_RTOL = 1e-12
"""The row counts as satisfiable when max_box aᵀx ≥ b − FEASIBILITY_RTOL·(|b| + Σ|aᵢ·(far bound)ᵢ|)."""

PURE_PYTHON_MAX_N = 16
"""Single problems up to this n run in pure Python; larger ones use the numpy batch code with B = 1."""

_BATCH_BLOCK_ELEMENTS = 1 << 20
"""Breakpoints are evaluated in blocks of about this many (problem, breakpoint, coordinate) entries."""

_INF = math.inf


class ClosedFormNotApplicable(ValueError):
    """The problem has more than one row or a non-diagonal P, which the closed form cannot solve."""


def solve_one_row_box(
    d: Sequence[float],
    x_u: Sequence[float],
    a: Sequence[float],
    b: float,
    lb: Sequence[float],
    ub: Sequence[float],
) -> list[float] | None:
    """Exact minimizer of ½(x−x_u)ᵀdiag(d)(x−x_u) s.t. aᵀx ≥ b, lb ≤ x ≤ ub, or ``None`` if infeasible.

    Pure Python on floats (about a microsecond for n = 2). The inputs must already be valid: d > 0,
    x_u, a, b finite, lb ≤ ub with lb < +inf and ub > -inf (infinite bounds are fine otherwise).
    """
    x0 = []
    g0 = 0.0
    for ai, v, lo, hi in zip(a, x_u, lb, ub):
        if v < lo:
            v = lo
        elif v > hi:
            v = hi
        x0.append(v)
        g0 += ai * v
    if g0 >= b:
        return x0

    # One pass gathers: the largest aᵀx over the box (each coordinate at the bound the sign of a
    # pushes it to; no term is -inf, as a > 0 pairs with ub > -inf and a < 0 with lb < +inf), the
    # direction r = a/d, the positive finite breakpoints (where a coordinate starts or stops moving
    # with λ), and the slope of g beyond all of them (coordinates that never stop moving).
    top = 0.0
    scale = abs(b)
    tail_slope = 0.0
    ratios = []
    points = []
    for ai, di, xi, lo, hi in zip(a, d, x_u, lb, ub):
        if ai > 0.0:
            term = ai * hi
            ri = ai / di
            t_start = (lo - xi) / ri
            t_stop = (hi - xi) / ri
        elif ai < 0.0:
            term = ai * lo
            ri = ai / di
            t_start = (hi - xi) / ri
            t_stop = (lo - xi) / ri
        else:
            ratios.append(0.0)
            continue
        ratios.append(ri)
        top += term
        scale += abs(term)
        if 0.0 < t_start < _INF:
            points.append(t_start)
        if t_stop == _INF:
            tail_slope += ai * ri
        elif t_stop > 0.0:
            points.append(t_stop)
    if top < b - FEASIBILITY_RTOL * scale:
        return None
    points.sort()

    # Walk the breakpoints, evaluating g exactly at each (no accumulated drift), to the first one
    # with g ≥ b; g is linear between consecutive breakpoints, so λ* follows by interpolation.
    lam_lo = 0.0
    g_lo = g0
    for t in points:
        g = 0.0
        for ai, ri, xi, lo, hi in zip(a, ratios, x_u, lb, ub):
            v = xi + t * ri
            g += ai * (lo if v < lo else (hi if v > hi else v))
        if g >= b:
            lam = lam_lo + (b - g_lo) * (t - lam_lo) / (g - g_lo)
            break
        lam_lo = t
        g_lo = g
    else:
        # tail_slope == 0 only when the row is met within the tolerance at the corner reached at λ_lo.
        lam = lam_lo + (b - g_lo) / tail_slope if tail_slope > 0.0 else lam_lo
    out = []
    for ri, xi, lo, hi in zip(ratios, x_u, lb, ub):
        v = xi + lam * ri
        out.append(lo if v < lo else (hi if v > hi else v))
    return out


def solve_one_row_box_batch(d, x_u, a, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized :func:`solve_one_row_box` over a leading batch axis.

    Shapes: d, x_u, a are (B, n); b is (B,); lb, ub are (B, n) or broadcast from (n,). Requires
    d > 0. Returns ``(x, feasible)`` with x of shape (B, n) and a boolean mask of shape (B,); rows
    that are infeasible (the row cannot be met in the box, or lb > ub) or whose data is non-finite
    get ``feasible = False`` and x = NaN. The only Python loop is over blocks of breakpoints (one
    block for B = 1e5, n = 2), never over B.
    """
    d = np.asarray(d, dtype=np.float64)
    x_u = np.asarray(x_u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if d.ndim != 2 or x_u.shape != d.shape or a.shape != d.shape or b.shape != d.shape[:1]:
        shapes = ", ".join(str(v.shape) for v in (d, x_u, a, b))
        raise ValueError(f"expected d, x_u, a of one shape (B, n) and b of shape (B,), got {shapes}")
    batch, n = d.shape
    # Work coordinate-major, arrays of shape (n, B): with n as small as 2, the natural (B, n) layout
    # would make every numpy inner loop n long; this way they run over the batch.
    d, x_u, a = (np.ascontiguousarray(v.T) for v in (d, x_u, a))
    x, feasible = solve_one_row_box_columns(d, x_u, a, b, _coordinate_major(lb, batch, n), _coordinate_major(ub, batch, n))
    return np.ascontiguousarray(x.T), feasible


def solve_one_row_box_columns(d, x_u, a, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_one_row_box_batch` on coordinate-major arrays, without checks: d, x_u, a (n, B);
    b (B,); lb, ub (n, B) or (n, 1). Returns x (n, B) (NaN columns where infeasible) and feasible (B,)
    (the batched multi-row solver calls this on its own coordinate-major data)."""
    n, batch = x_u.shape
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        x0 = np.minimum(np.maximum(x_u, lb), ub)
        g0 = (a * x0).sum(axis=0)
        far_terms = a * np.where(a > 0.0, ub, np.where(a < 0.0, lb, 0.0))  # a = 0 meets 0, never ±inf
        top = far_terms.sum(axis=0)
        feasible = (top >= b - FEASIBILITY_RTOL * (np.abs(b) + np.abs(far_terms).sum(axis=0))) & (lb <= ub).all(axis=0)

        r = a / d
        t1 = (lb - x_u) / r
        t2 = (ub - x_u) / r
        up = r > 0.0
        t_lo = np.where(up, t1, t2)
        t_hi = np.where(up, t2, t1)

        # Evaluation points: all breakpoints, with the meaningless ones (a = 0, λ ≤ 0, ±inf, NaN)
        # moved to λ = 0; extra evaluation points never change which segment holds λ*.
        points = np.concatenate((t_lo, t_hi))
        points = np.where((points > 0.0) & (points < _INF), points, 0.0)
        lam_lo = np.zeros(batch)
        block = max(1, _BATCH_BLOCK_ELEMENTS // max(1, batch * n))
        for start in range(0, 2 * n, block):
            pts = points[start : start + block]  # (J, B)
            xs = pts[:, None, :] * r  # (J, n, B)
            xs += x_u
            np.maximum(xs, lb, out=xs)
            np.minimum(xs, ub, out=xs)
            xs *= a
            below = np.where(xs.sum(axis=1) < b, pts, 0.0).max(axis=0)
            np.maximum(lam_lo, below, out=lam_lo)

        # On [λ_lo, λ*] the free coordinates move linearly and the others are constant.
        free = (a != 0.0) & (t_lo <= lam_lo) & (t_hi > lam_lo)
        x_lo = np.minimum(np.maximum(x_u + lam_lo * r, lb), ub)
        rest = b - np.where(free, a * x_u, a * x_lo).sum(axis=0)
        slope = np.where(free, a * r, 0.0).sum(axis=0)
        lam = np.where(slope > 0.0, rest / slope, lam_lo)
        lam = np.where(g0 >= b, 0.0, lam)
        x = np.minimum(np.maximum(x_u + lam * r, lb), ub)
        feasible &= np.isfinite(x).all(axis=0)
    x[:, ~feasible] = np.nan
    return x, feasible


def _coordinate_major(bound, batch: int, n: int) -> np.ndarray:
    """A bound given as (n,) or (B, n), as an (n, 1) or (n, B) array."""
    bound = np.asarray(bound, dtype=np.float64)
    if bound.shape == (n,):
        return bound[:, None]
    if bound.shape != (batch, n):
        raise ValueError(f"bounds must have shape ({n},) or ({batch}, {n}), got {bound.shape}")
    return np.ascontiguousarray(bound.T)


class ClosedFormSolver(QPSolver):
    """Exact solver for QPs with at most one row and a diagonal P (see the module docstring).

    ``solve`` raises :class:`ClosedFormNotApplicable` (a ``ValueError``) for more than one row or a
    non-diagonal P; it returns status ``"error"`` for non-finite data or a non-positive diagonal, and
    ``"infeasible"`` when the row cannot be met inside the box.
    """

    name = "closed-form"

    def solve(self, P, q, A, b, lb, ub) -> QPSolution:
        start = perf_counter()
        data = as_arrays(P, q, A, b, lb, ub)
        if data.A.shape[0] > 1:
            raise ClosedFormNotApplicable(
                f"closed-form solver handles at most one constraint row (got {data.A.shape[0]}); use 'daqp' or 'auto'"
            )
        if data.q.shape[0] <= PURE_PYTHON_MAX_N:
            x, status, message = self._solve_floats(data)
        else:
            x, status, message = self._solve_numpy(data)
        return QPSolution(x, status, self.name, perf_counter() - start, message)

    @staticmethod
    def _solve_floats(data: QPData) -> tuple[np.ndarray | None, str, str]:
        # The value checks of problem.check_values, fused into the float conversion (numpy calls on
        # these tiny arrays would cost more than the solve); check_values classifies any failure.
        P = data.P.tolist()
        q = data.q.tolist()
        lb = data.lb.tolist()
        ub = data.ub.tolist()
        if data.A.shape[0]:
            a = data.A[0].tolist()
            b = data.b.tolist()[0]
            total = sum(map(sum, P)) + sum(q) + sum(a) + b
        else:  # no row: the zero row with b = -inf is always met, leaving the clip
            a = [0.0] * len(q)
            b = -math.inf
            total = sum(map(sum, P)) + sum(q)
        if not (math.isfinite(total) and box_is_valid(lb, ub)):
            try:
                check_values(data)
            except ProblemRejected as rejected:
                return None, rejected.status, rejected.message
        d = []
        for i, row in enumerate(P):
            di = row[i]
            # list.count runs in C; it also counts a zero diagonal entry, hence the correction.
            if row.count(0.0) - (di == 0.0) != len(row) - 1:
                raise ClosedFormNotApplicable("closed-form solver needs a diagonal P; use 'daqp' or 'auto'")
            if not di > 0.0:
                return None, ERROR, f"P is not positive definite (P[{i},{i}] = {di})"
            d.append(di)
        x = solve_one_row_box(d, [-qi / di for qi, di in zip(q, d)], a, b, lb, ub)
        if x is None:
            return None, INFEASIBLE, "the row a·x ≥ b cannot be met inside the box"
        return np.array(x), OPTIMAL, ""

    @staticmethod
    def _solve_numpy(data: QPData) -> tuple[np.ndarray | None, str, str]:
        try:
            check_values(data)
        except ProblemRejected as rejected:
            return None, rejected.status, rejected.message
        d = data.P.diagonal()
        if np.count_nonzero(data.P) != np.count_nonzero(d):
            raise ClosedFormNotApplicable("closed-form solver needs a diagonal P; use 'daqp' or 'auto'")
        if not (d > 0.0).all():
            return None, ERROR, "P is not positive definite (non-positive diagonal entry)"
        x_u = -data.q / d
        if data.A.shape[0] == 0:
            return np.minimum(np.maximum(x_u, data.lb), data.ub), OPTIMAL, ""
        x, feasible = solve_one_row_box_batch(d[None], x_u[None], data.A, data.b, data.lb, data.ub)
        if not feasible[0]:
            return None, INFEASIBLE, "the row a·x ≥ b cannot be met inside the box"
        return x[0], OPTIMAL, ""
