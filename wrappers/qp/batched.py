"""Exact batched solution of B small multi-row QPs by active-set enumeration (n ≤ 2 decision variables).

Every problem of the batch is the safety-filter QP of thesis (2.7) / (3.60) restricted to its hard
rows and a diagonal weight:

    minimize ½ (u − u_nom)ᵀ D (u − u_nom)   s.t.   A u ≥ b  (m rows),   lb ≤ u ≤ ub,    D = diag(d), d > 0.

The problem is strictly convex, so its minimizer u* is unique and is the D-weighted projection of
u_nom onto the affine set of its active constraints (rows and bounds together); with n ≤ 2 that
affine set is described by at most n linearly independent active constraints. Hence u* is one of

* u_nom itself (nothing active),
* the D-projection of u_nom onto one constraint's hyperplane  aᵢ·u = bᵢ:
  u = u_nom + (bᵢ − aᵢ·u_nom)/(aᵢD⁻¹aᵢᵀ) · D⁻¹aᵢ,
* (n = 2) the intersection point of two constraints' lines  aᵢ·u = bᵢ, aⱼ·u = bⱼ (non-parallel),

and every *feasible* candidate costs at least as much as u*, so the feasible candidate of least
cost is u* — exactly, with no iteration and no multiplier test. No feasible candidate means the
problem is infeasible (the feasible set, if non-empty, is a polyhedron whose cost minimum is among
the candidates). The bounds enter as 2n more constraints (infinite bounds give no candidates).

All candidates of all problems are built and checked on stacked arrays: with M = m + 2n
constraints there are K = 1 + M + M(M−1)/2 candidates per problem (29 for m = 3, n = 2).
"""

from __future__ import annotations

import numpy as np

FEASIBILITY_RTOL = 1e-9
"""A candidate meets constraint i when aᵢ·u ≥ bᵢ − FEASIBILITY_RTOL·(1 + |bᵢ| + Σ_j |aᵢⱼ uⱼ|)."""

PARALLEL_RTOL = 1e-12
"""Two lines count as parallel (no intersection candidate) when |det| ≤ PARALLEL_RTOL·‖aᵢ‖‖aⱼ‖."""

MAX_VARIABLES = 2

BLOCK_PROBLEMS = 4096
"""Problems solved per block (bounds the temporary arrays to a few MB for m = 3)."""


class BatchedQPShapeError(ValueError):
    """The batch's arrays have inconsistent shapes, or n exceeds :data:`MAX_VARIABLES`."""


def _broadcast(v, batch: int, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    try:
        return np.broadcast_to(v, (batch, n))
    except ValueError:
        raise BatchedQPShapeError(f"{what} must have shape ({n},) or ({batch}, {n}), got {v.shape}") from None


def _constraints(A: np.ndarray, b: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All constraints as rows G u ≥ h: the m rows, then u_j ≥ lb_j, then −u_j ≥ −ub_j. Shapes (B, M, n), (B, M)."""
    batch, _, n = A.shape
    eye = np.broadcast_to(np.eye(n), (batch, n, n))
    G = np.concatenate([A, eye, -eye], axis=1)
    h = np.concatenate([b, lb, -ub], axis=1)
    return G, h


def _candidates(G: np.ndarray, h: np.ndarray, d: np.ndarray, u_nom: np.ndarray) -> np.ndarray:
    """Every candidate point of the module docstring, shape (B, K, n); non-finite where undefined."""
    batch, M, n = G.shape
    inv_d = 1.0 / d
    # single active constraint: the D-weighted projection onto its hyperplane
    gdg = np.einsum("bmj,bj,bmj->bm", G, inv_d, G)
    excess = h - np.einsum("bmj,bj->bm", G, u_nom)
    step = excess / gdg  # 0/0 or x/0 for a zero row: non-finite, dropped by the caller
    singles = u_nom[:, None, :] + step[:, :, None] * (G * inv_d[:, None, :])
    parts = [u_nom[:, None, :], singles]
    if n == 2:
        i, j = np.triu_indices(M, k=1)
        gi, gj, hi, hj = G[:, i], G[:, j], h[:, i], h[:, j]
        det = gi[..., 0] * gj[..., 1] - gi[..., 1] * gj[..., 0]
        scale = np.hypot(gi[..., 0], gi[..., 1]) * np.hypot(gj[..., 0], gj[..., 1])
        det = np.where(np.abs(det) > PARALLEL_RTOL * scale, det, np.nan)
        pairs = np.stack(
            [(hi * gj[..., 1] - hj * gi[..., 1]) / det, (gi[..., 0] * hj - gj[..., 0] * hi) / det],
            axis=-1,
        )
        parts.append(pairs)
    return np.concatenate(parts, axis=1)


def solve_rows_box_batch(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """The exact minimizers of B QPs ½(u−u_nom)ᵀdiag(d)(u−u_nom) s.t. A u ≥ b, lb ≤ u ≤ ub.

    Shapes: ``u_nom`` (B, n) with n ≤ 2; ``A`` (B, m, n); ``b`` (B, m); ``d``, ``lb``, ``ub`` (n,) or
    (B, n); d > 0. Infinite bounds are allowed; m = 0 is allowed (the box projection). Returns
    ``(u, feasible)``: u (B, n), NaN where ``feasible`` (B,) is False (no point meets every
    constraint within :data:`FEASIBILITY_RTOL`, lb > ub, or non-finite data). The batch is processed
    in blocks of :data:`BLOCK_PROBLEMS` (the candidate checks hold K·M entries per problem).
    """
    u_nom = np.asarray(u_nom, dtype=np.float64)
    if u_nom.ndim != 2 or not 1 <= u_nom.shape[1] <= MAX_VARIABLES:
        raise BatchedQPShapeError(f"u_nom must have shape (B, n) with 1 ≤ n ≤ {MAX_VARIABLES}, got {u_nom.shape}")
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


def _solve_block(d, u_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_rows_box_batch` on validated arrays of one block."""
    batch = len(u_nom)
    G, h = _constraints(A, b, lb, ub)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cand = _candidates(G, h, d, u_nom)  # (B, K, n)
        finite = np.isfinite(cand).all(axis=2)
        lhs = np.einsum("bmj,bkj->bkm", G, cand)
        size = np.einsum("bmj,bkj->bkm", np.abs(G), np.abs(cand))
        tol = FEASIBILITY_RTOL * (1.0 + np.abs(h)[:, None, :] + size)
        meets = (lhs >= h[:, None, :] - tol) | np.isneginf(h)[:, None, :]
        ok = finite & meets.all(axis=2)
        cost = np.einsum("bj,bkj->bk", d, (cand - u_nom[:, None, :]) ** 2)
    data_ok = np.isfinite(u_nom).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1) & (lb <= ub).all(axis=1)
    cost = np.where(ok, cost, np.inf)
    best = np.argmin(cost, axis=1)
    rows = np.arange(batch)
    feasible = ok[rows, best] & data_ok
    # a candidate may sit outside the box by the feasibility tolerance: the returned point never does
    u = np.minimum(np.maximum(cand[rows, best], lb), ub)
    u[~feasible] = np.nan
    return u, feasible
