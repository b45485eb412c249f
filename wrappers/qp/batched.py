"""Exact batched solution of B small multi-row QPs (n ≤ 2 decision variables) by active-set enumeration.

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
   solved exactly by :func:`wrappers.qp.solve_one_row_box_batch` (every bound active or not);
3. (n = 2) two linearly independent rows i, j active: u* is the intersection of their lines.

In each case every feasible candidate is the optimum (case 1, 2) or costs at least as much (case 3,
whose candidates include u*), so the feasible candidate of least cost is u*; a problem with no
feasible candidate in any case is infeasible. For m rows that is at most 1 + m + m(m−1)/2
candidates, each checked against the m rows (and, in case 3, the box).
"""

from __future__ import annotations

import numpy as np

from wrappers.qp.batched_kkt import solve_qp_box_batch
from wrappers.qp.closed_form import solve_one_row_box_batch

FEASIBILITY_RTOL = 1e-9
"""A candidate meets constraint i when aᵢ·u ≥ bᵢ − FEASIBILITY_RTOL·(1 + |bᵢ| + |aᵢ·u|)."""

PARALLEL_RTOL = 1e-12
"""Two lines count as parallel (no intersection candidate) when |det| ≤ PARALLEL_RTOL·‖aᵢ‖‖aⱼ‖."""

MAX_VARIABLES = 2
"""The case split below is for n ≤ 2; more variables go to :func:`wrappers.qp.batched_kkt.solve_qp_box_batch`."""

BLOCK_PROBLEMS = 1 << 16
"""Problems solved per block (bounds the temporary arrays)."""


class BatchedQPShapeError(ValueError):
    """The batch's arrays have inconsistent shapes, or n exceeds :data:`MAX_VARIABLES`."""


def _broadcast(v, batch: int, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    try:
        return np.broadcast_to(v, (batch, n))
    except ValueError:
        raise BatchedQPShapeError(f"{what} must have shape ({n},) or ({batch}, {n}), got {v.shape}") from None


def solve_rows_box_batch(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """The exact minimizers of B QPs ½(u−u_nom)ᵀdiag(d)(u−u_nom) s.t. A u ≥ b, lb ≤ u ≤ ub.

    Shapes: ``u_nom`` (B, n) (n > 2 is solved by :func:`wrappers.qp.batched_kkt.solve_qp_box_batch`); ``A`` (B, m, n); ``b`` (B, m); ``d``, ``lb``, ``ub`` (n,) or
    (B, n); d > 0. Infinite bounds are allowed; m = 0 is allowed (the box projection). Returns
    ``(u, feasible)``: u (B, n), NaN where ``feasible`` (B,) is False (no point meets every
    constraint within :data:`FEASIBILITY_RTOL`, lb > ub, or non-finite data). The batch is processed
    in blocks of :data:`BLOCK_PROBLEMS` (the candidate checks hold K·M entries per problem).
    """
    u_nom = np.asarray(u_nom, dtype=np.float64)
    if u_nom.ndim == 2 and u_nom.shape[1] > MAX_VARIABLES:
        return solve_qp_box_batch(d, u_nom, A, b, lb, ub)
    if u_nom.ndim != 2 or u_nom.shape[1] < 1:
        raise BatchedQPShapeError(f"u_nom must have shape (B, n) with n ≥ 1, got {u_nom.shape}")
    batch, n = u_nom.shape
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if A.ndim != 3 or A.shape[0] != batch or A.shape[2] != n or b.shape != A.shape[:2]:
        raise BatchedQPShapeError(f"expected A of shape ({batch}, m, {n}) and b of shape ({batch}, m), got {A.shape} and {b.shape}")
    d, lb, ub = (_broadcast(v, batch, n, what) for v, what in ((d, "d"), (lb, "lb"), (ub, "ub")))
    if np.any(~(d > 0)):
        raise BatchedQPShapeError("every weight d must be positive")
    u = np.empty((batch, n))
    feasible = np.empty(batch, dtype=bool)
    for start in range(0, batch, BLOCK_PROBLEMS):
        block = slice(start, start + BLOCK_PROBLEMS)
        u[block], feasible[block] = _solve_block(d[block], u_nom[block], A[block], b[block], lb[block], ub[block])
    return u, feasible


def _meets_rows(A: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(B,) mask: u meets every row a_i·u ≥ b_i within :data:`FEASIBILITY_RTOL` (non-finite u never does)."""
    lhs = sum(A[:, :, j] * u[:, j : j + 1] for j in range(u.shape[1]))
    ok = lhs >= b - FEASIBILITY_RTOL * (1.0 + np.abs(b) + np.abs(lhs))
    return ok.all(axis=1) & np.isfinite(u).all(axis=1)


def _cost(d: np.ndarray, u: np.ndarray, u_nom: np.ndarray) -> np.ndarray:
    return (d * (u - u_nom) ** 2).sum(axis=1)


class _Best:
    """The least-cost feasible candidate so far of each problem of a subset."""

    def __init__(self, size: int, n: int) -> None:
        self.u = np.full((size, n), np.nan)
        self.cost = np.full(size, np.inf)

    def offer(self, u: np.ndarray, feasible: np.ndarray, cost: np.ndarray) -> None:
        better = feasible & (cost < self.cost)
        self.u[better] = u[better]
        self.cost[better] = cost[better]

    @property
    def found(self) -> np.ndarray:
        return np.isfinite(self.cost)


def _solve_block(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_rows_box_batch` on validated arrays of one block: the three cases of the module docstring."""
    batch, n = u_nom.shape
    m = A.shape[1]
    data_ok = np.isfinite(u_nom).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1) & (lb <= ub).all(axis=1)
    u = np.full((batch, n), np.nan)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        clipped = np.minimum(np.maximum(u_nom, lb), ub)
        solved = data_ok & _meets_rows(A, b, clipped)
        u[solved] = clipped[solved]
        rest = np.flatnonzero(data_ok & ~solved)
        if rest.size and m:
            dr, ur, Ar, br, lr, hr = d[rest], u_nom[rest], A[rest], b[rest], lb[rest], ub[rest]
            best = _Best(rest.size, n)
            for i in range(m):
                x, ok = solve_one_row_box_batch(dr, ur, Ar[:, i], br[:, i], lr, hr)
                best.offer(x, ok & _meets_rows(Ar, br, x), _cost(dr, x, ur))
            if n == 2 and m >= 2 and not best.found.all():
                pending = np.flatnonzero(~best.found)
                pairs = _Best(pending.size, n)
                Ap, bp, lp, hp, dp, up = Ar[pending], br[pending], lr[pending], hr[pending], dr[pending], ur[pending]
                for i, j in zip(*np.triu_indices(m, k=1)):
                    x = _intersection(Ap[:, i], bp[:, i], Ap[:, j], bp[:, j])
                    inside = (x >= lp - FEASIBILITY_RTOL * (1.0 + np.abs(lp))).all(axis=1) & (x <= hp + FEASIBILITY_RTOL * (1.0 + np.abs(hp))).all(axis=1)
                    pairs.offer(x, inside & _meets_rows(Ap, bp, x), _cost(dp, x, up))
                best.u[pending], best.cost[pending] = pairs.u, pairs.cost
            u[rest] = best.u
            solved[rest] = best.found
    # a candidate may sit outside the box by the feasibility tolerance: the returned point never does
    u = np.minimum(np.maximum(u, lb), ub)
    u[~solved] = np.nan
    return u, solved


def _intersection(ai: np.ndarray, bi: np.ndarray, aj: np.ndarray, bj: np.ndarray) -> np.ndarray:
    """The point where the lines a_i·u = b_i and a_j·u = b_j meet (NaN where they are parallel)."""
    det = ai[:, 0] * aj[:, 1] - ai[:, 1] * aj[:, 0]
    scale = np.hypot(ai[:, 0], ai[:, 1]) * np.hypot(aj[:, 0], aj[:, 1])
    det = np.where(np.abs(det) > PARALLEL_RTOL * scale, det, np.nan)
    return np.stack([(bi * aj[:, 1] - bj * ai[:, 1]) / det, (ai[:, 0] * bj - aj[:, 0] * bi) / det], axis=1)
