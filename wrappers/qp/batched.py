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
"""A candidate meets constraint i when aᵢ·u ≥ bᵢ − FEASIBILITY_RTOL·(1 + |bᵢ| + |aᵢ·u|)."""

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


def _constraints(A: np.ndarray, b: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """All constraints as rows G u ≥ h: the m rows, then u_j ≥ lb_j, then −u_j ≥ −ub_j.

    Coordinate-major: G as one (B, M) array per coordinate j (n is at most 2, so numpy's inner loops
    run over batch × constraints instead of over n), h of shape (B, M).
    """
    batch, _, n = A.shape
    eye = np.eye(n)
    G = [np.concatenate([A[:, :, j], np.broadcast_to(eye[j], (batch, n)), -np.broadcast_to(eye[j], (batch, n))], axis=1) for j in range(n)]
    h = np.concatenate([b, lb, -ub], axis=1)
    return G, h


def _candidates(G: list[np.ndarray], h: np.ndarray, d: np.ndarray, u_nom: np.ndarray) -> list[np.ndarray]:
    """Every candidate point of the module docstring, one (B, K) array per coordinate; non-finite where undefined."""
    n = len(G)
    # single active constraint: the D-weighted projection onto its hyperplane
    scaled = [G[j] / d[:, j : j + 1] for j in range(n)]
    gdg = sum(G[j] * scaled[j] for j in range(n))
    excess = h - sum(G[j] * u_nom[:, j : j + 1] for j in range(n))
    step = excess / gdg  # x/0 for a zero row: non-finite, dropped by the caller
    cand = [np.concatenate([u_nom[:, j : j + 1], u_nom[:, j : j + 1] + step * scaled[j]], axis=1) for j in range(n)]
    if n == 2:
        i, k = np.triu_indices(h.shape[1], k=1)
        g0i, g1i, g0k, g1k, hi, hk = G[0][:, i], G[1][:, i], G[0][:, k], G[1][:, k], h[:, i], h[:, k]
        det = g0i * g1k - g1i * g0k
        scale = np.hypot(g0i, g1i) * np.hypot(g0k, g1k)
        det = np.where(np.abs(det) > PARALLEL_RTOL * scale, det, np.nan)
        cand[0] = np.concatenate([cand[0], (hi * g1k - hk * g1i) / det], axis=1)
        cand[1] = np.concatenate([cand[1], (g0i * hk - g0k * hi) / det], axis=1)
    return cand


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
    batch, n = u_nom.shape
    G, h = _constraints(A, b, lb, ub)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cand = _candidates(G, h, d, u_nom)  # n arrays (B, K)
        finite = np.logical_and.reduce([np.isfinite(c) for c in cand])
        lhs = sum(cand[j][:, :, None] * G[j][:, None, :] for j in range(n))  # (B, K, M)
        hb = h[:, None, :]
        slack = lhs - hb + FEASIBILITY_RTOL * (1.0 + np.abs(hb) + np.abs(lhs))
        meets = (slack >= 0.0) | np.isneginf(h)[:, None, :]
        ok = finite & meets.all(axis=2)
        cost = sum(d[:, j : j + 1] * (cand[j] - u_nom[:, j : j + 1]) ** 2 for j in range(n))
    data_ok = np.isfinite(u_nom).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1) & (lb <= ub).all(axis=1)
    cost = np.where(ok, cost, np.inf)
    best = np.argmin(cost, axis=1)
    rows = np.arange(batch)
    feasible = ok[rows, best] & data_ok
    # a candidate may sit outside the box by the feasibility tolerance: the returned point never does
    u = np.stack([cand[j][rows, best] for j in range(n)], axis=1)
    u = np.minimum(np.maximum(u, lb), ub)
    u[~feasible] = np.nan
    return u, feasible
