"""Exact batched solution of B small multi-row QPs (n ≤ 2 decision variables) by active-set enumeration
(more variables: :mod:`wrappers.qp.batched_kkt`).

Every problem of the batch is the safety-filter QP of thesis (2.7) restricted to its hard rows and a
diagonal weight:

    minimize ½ (u − u_nom)ᵀ D (u − u_nom)   s.t.   A u ≥ b  (m rows),   lb ≤ u ≤ ub,    D = diag(d), d > 0.

The problem is strictly convex, so its minimizer u* is unique, and a *relaxation* (the same cost,
fewer rows) whose minimizer happens to meet the dropped rows has u* as that minimizer. Sorting u* by
the rows R active at it (bounds aside) gives three exhaustive cases, tried in turn on the problems
not yet solved — each is an enumeration of candidate active sets, vectorized over the batch:

1. R = ∅: u* = clip(u_nom, lb, ub) (the box-only relaxation);
2. R ∋ one row i whose multiplier alone carries the rows' KKT force (always so when |R| = 1, and
   when the active rows are parallel, n ≤ 2): u* solves the one-row-plus-box relaxation of row i,
   solved exactly by the closed form :func:`wrappers.qp.closed_form.solve_one_row_box_columns` (every
   bound active or not); only rows violated at clip(u_nom) can be that row (a row met there has
   clip(u_nom) as its relaxation's minimizer, which case 1 rejected);
3. (n = 2) two linearly independent rows i, j active: u* is the intersection of their lines.

A feasible candidate of case 1 or 2 is u* (it minimizes a relaxation), so a problem leaves the
batch at its first one; a one-row relaxation that is infeasible proves the problem infeasible, so it
leaves too. In case 3 every feasible candidate costs at least as much as u* (which is among them),
so the feasible candidate of least cost is u*; a problem with no feasible candidate in any case is
infeasible. For m rows that is at most 1 + m + m(m−1)/2 candidates, each checked against the m rows
(and, in case 3, the box).
"""

from __future__ import annotations

import numpy as np

from wrappers.qp.batched_dual import take_columns, take_shared
from wrappers.qp.batched_kkt import (
    BatchedQPShapeError,
    checked_rows,
    columns,
    solve_qp_box_batch,
)
from wrappers.qp.closed_form import solve_one_row_box_columns

FEASIBILITY_RTOL = 1e-9
"""A candidate meets constraint i when aᵢ·u ≥ bᵢ − FEASIBILITY_RTOL·(1 + |bᵢ| + |aᵢ·u|)."""

PARALLEL_RTOL = 1e-12
"""Two lines count as parallel (no intersection candidate) when |det| ≤ PARALLEL_RTOL·‖aᵢ‖‖aⱼ‖."""

MAX_VARIABLES = 2
"""The case split below is for n ≤ 2; more variables go to :func:`wrappers.qp.batched_kkt.solve_qp_box_batch`."""

BLOCK_PROBLEMS = 1 << 16
"""Problems solved per block (bounds the temporary arrays)."""


def solve_rows_box_batch(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """The exact minimizers of B QPs ½(u−u_nom)ᵀdiag(d)(u−u_nom) s.t. A u ≥ b, lb ≤ u ≤ ub.

    Shapes: ``u_nom`` (B, n) (n > 2 is solved by :func:`wrappers.qp.batched_kkt.solve_qp_box_batch`);
    ``A`` (B, m, n); ``b`` (B, m); ``d``, ``lb``, ``ub`` (n,) or (B, n); d > 0. Infinite bounds are
    allowed; m = 0 is allowed (the box projection). Returns ``(u, feasible)``: u (B, n), NaN where
    ``feasible`` (B,) is False (no point meets every constraint within :data:`FEASIBILITY_RTOL`,
    lb > ub, or non-finite data). The work runs on coordinate-major copies — (m, n, B), (n, B) — so
    that every numpy inner loop runs over the batch, in blocks of :data:`BLOCK_PROBLEMS`.
    """
    u_nom = np.asarray(u_nom, dtype=np.float64)
    if u_nom.ndim == 2 and u_nom.shape[1] > MAX_VARIABLES:
        return solve_qp_box_batch(d, u_nom, A, b, lb, ub)
    if u_nom.ndim != 2 or u_nom.shape[1] < 1:
        raise BatchedQPShapeError(f"u_nom must have shape (B, n) with n ≥ 1, got {u_nom.shape}")
    batch, n = u_nom.shape
    A, b = checked_rows(A, b, batch, n)
    d, lb, ub = (columns(v, batch, n, what) for v, what in ((d, "d"), (lb, "lb"), (ub, "ub")))
    if np.any(~(d > 0)):
        raise BatchedQPShapeError("every weight d must be positive")
    A_c = np.ascontiguousarray(A.transpose(1, 2, 0))
    b_c = np.ascontiguousarray(b.T)
    u_c = np.ascontiguousarray(u_nom.T)
    u = np.empty((n, batch))
    feasible = np.empty(batch, dtype=bool)
    for start in range(0, batch, BLOCK_PROBLEMS):
        block = slice(start, start + BLOCK_PROBLEMS)
        u[:, block], feasible[block] = _solve_block(*_problems(block, d, u_c, A_c, b_c, lb, ub))
    return np.ascontiguousarray(u.T), feasible


def _problems(columns, d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, ...]:
    """The problems ``columns`` of coordinate-major data (d, lb, ub possibly shared (n, 1))."""
    return (
        take_shared(d, columns), take_columns(u_nom, columns), take_columns(A, columns), take_columns(b, columns),
        take_shared(lb, columns), take_shared(ub, columns),
    )


def _row_values(A: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(m, R): a_i·u for every row (A (m, n, R)) at u (n, R)."""
    lhs = A[:, 0] * u[0]
    for j in range(1, u.shape[0]):
        lhs += A[:, j] * u[j]
    return lhs


def _meets_rows(A: np.ndarray, b: np.ndarray, u: np.ndarray, lhs: np.ndarray | None = None) -> np.ndarray:
    """(R,) mask: u (n, R) meets every row a_i·u ≥ b_i (A (m, n, R), b (m, R)) within
    :data:`FEASIBILITY_RTOL`; non-finite u never does. ``lhs``: the row values if already known."""
    lhs = _row_values(A, u) if lhs is None else lhs
    ok = lhs >= b - FEASIBILITY_RTOL * (1.0 + np.abs(b) + np.abs(lhs))
    return ok.all(axis=0) & np.isfinite(u).all(axis=0)


def _solve_block(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_rows_box_batch` on coordinate-major arrays of one block: the three cases of the
    module docstring, each on the problems the earlier ones left open."""
    n, batch = u_nom.shape
    m = A.shape[0]
    data_ok = np.isfinite(u_nom).all(axis=0) & np.isfinite(A).all(axis=(0, 1)) & np.isfinite(b).all(axis=0) & (lb <= ub).all(axis=0)
    u = np.full((n, batch), np.nan)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        clipped = np.minimum(np.maximum(u_nom, lb), ub)
        at_clip = _row_values(A, clipped)
        solved = data_ok & _meets_rows(A, b, clipped, at_clip)
        u[:, solved] = clipped[:, solved]
        open_ = data_ok & ~solved
        # case 2: a feasible minimizer of a one-row relaxation is u*; an infeasible relaxation proves
        # the problem infeasible — either way the problem leaves the open set. A row met exactly at
        # clip(u_nom) has clip(u_nom) as its relaxation's minimizer, which failed case 1: skip it.
        violated = at_clip < b
        for i in range(m):
            rest = np.flatnonzero(open_ & violated[i])
            if not rest.size:
                continue
            dr, ur, Ar, br, lr, hr = _problems(rest, d, u_nom, A, b, lb, ub)
            x, ok = solve_one_row_box_columns(dr, ur, Ar[i], br[i], lr, hr)
            good = ok & _meets_rows(Ar, br, x)
            u[:, rest[good]] = x[:, good]
            solved[rest[good]] = True
            open_[rest[~ok | good]] = False
        rest = np.flatnonzero(open_)
        if n == 2 and m >= 2 and rest.size:
            x, found = _best_intersection(*_problems(rest, d, u_nom, A, b, lb, ub))
            u[:, rest[found]] = x[:, found]
            solved[rest[found]] = True
    # a candidate may sit outside the box by the feasibility tolerance: the returned point never does
    u = np.minimum(np.maximum(u, lb), ub)
    u[:, ~solved] = np.nan
    return u, solved


def _best_intersection(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """Case 3 (n = 2): the feasible intersection of two rows' lines of least cost, per problem."""
    m, _, count = A.shape
    best = np.full((2, count), np.nan)
    cost = np.full(count, np.inf)
    lo_tol = lb - FEASIBILITY_RTOL * (1.0 + np.abs(lb))
    hi_tol = ub + FEASIBILITY_RTOL * (1.0 + np.abs(ub))
    for i, j in zip(*np.triu_indices(m, k=1)):
        x = _intersection(A[i], b[i], A[j], b[j])
        inside = ((x >= lo_tol) & (x <= hi_tol)).all(axis=0)
        c = (d * (x - u_nom) ** 2).sum(axis=0)
        better = inside & _meets_rows(A, b, x) & (c < cost)
        best[:, better] = x[:, better]
        cost[better] = c[better]
    return best, np.isfinite(cost)


def _intersection(ai: np.ndarray, bi: np.ndarray, aj: np.ndarray, bj: np.ndarray) -> np.ndarray:
    """(2, R): the points where the lines a_i·u = b_i and a_j·u = b_j meet (NaN where they are parallel)."""
    det = ai[0] * aj[1] - ai[1] * aj[0]
    scale = np.hypot(ai[0], ai[1]) * np.hypot(aj[0], aj[1])
    det = np.where(np.abs(det) > PARALLEL_RTOL * scale, det, np.nan)
    return np.stack([(bi * aj[1] - bj * ai[1]) / det, (ai[0] * bj - aj[0] * bi) / det])
