"""The relax fallback's QP for B infeasible filter QPs at once: the rows softened by slacks, solved by the
dual active-set method of :mod:`wrappers.qp.batched_dual` and certified problem by problem.

The single filter's relax fallback (:mod:`wrappers.fallback`, ``"relax"``) re-solves an infeasible filter
QP (thesis (2.7), (3.60)) with every safety-critical row i ∈ S softened by its own slack s_i ≥ 0:

    minimize ½ (z − z_nom)ᵀ D (z − z_nom) + ½ w ‖s‖²
    s.t.     a_i·z + s_i ≥ b_i  (i ∈ S),   a_i·z ≥ b_i  (i ∉ S: the CLF row (3.60d), already relaxed by δ₀),
             lb ≤ z ≤ ub,   s ≥ 0,

the objective and bounds of z unchanged. In the variables [z; s] this is again the batched QP of
:mod:`wrappers.qp.batched_kkt` — a diagonal weight diag(d, w·1), nominal [z_nom; 0], rows [A | E_S]
(E_S the columns of the identity for the softened rows), bounds [lb; 0] ≤ [z; s] ≤ [ub; +∞] — with
n + |S| variables (8 for the thesis QP (3.60): u₁, u₂, δ₁, δ₂, δ₀ and three slacks). The dual
active-set method needs no bound on the number of variables (its systems are over the working rows
only, at most m × m), so it finds the working set of the extended problem as it stands; the
enumeration of working sets of :mod:`wrappers.qp.batched_kkt`, whose count grows as
Σ C(m + 2(n + |S|), k), is not used. Its regularity test is the per-pivot one (``pivotwise``, see
:func:`wrappers.qp.batched_dual._spd_solve`): each free slack adds 1/w to its row's diagonal.

Every working set the method ends with is KKT-tested from the working set alone
(:func:`wrappers.qp.batched_dual.certify`, the tolerances of the batched solvers); the point returned
for it is then computed without the large multipliers λ_i = w·s_i of the free slacks
(:func:`primal_point`: the free slacks eliminated exactly on the working set, s_i = b_i − a_i·z, and
the rest solved by two small SVDs), so it is the relaxed problem's minimizer to rounding. The relaxed
problem is feasible when the box of z is non-empty and the rows outside S can meet it (the slacks are
unbounded above); a problem the method calls infeasible or leaves open (a singular working system),
that fails the test, or whose data are not finite is *not certified* and left to the caller (the vector
filter hands it to DAQP, the single filter's solver).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wrappers.qp.batched_dual import (
    OPTIMAL,
    ColumnQPs,
    certify,
    dual_active_set,
    take_columns,
)
from wrappers.qp.batched_kkt import (
    DUAL_BLOCK,
    BatchedQPShapeError,
    checked_rows,
    columns,
)

CANCELLATION_RTOL = 1e-14
"""A certified point is kept when its estimated rounding (:func:`_cancels`) is below this, relative to 1 + |z_j|;
else it is recomputed by :func:`primal_point` (two SVDs per problem, ≈ 40 % of the fallback's time when
done for every problem, measured on 4000 (3.60) problems)."""

RANK_RTOL = 1e-13
"""A singular value counts as 0 at or below this fraction of the largest (≈ 500 ε: what rounding leaves of
an exact 0). Both decompositions drop such values: one left in the second would enter with the gain
σ/(σ² + 1/w) ≈ σ·w, turning rounding into an error of ≈ 10⁻⁹ (seen before this test existed)."""


@dataclass(frozen=True)
class RelaxedSolutions:
    """The relaxed problems' minimizers: ``z`` (B, n) and the slacks ``slack`` (B, |S|) of the softened
    rows in their order, NaN where ``certified`` (B,) is False (left to another solver)."""

    z: np.ndarray
    slack: np.ndarray
    certified: np.ndarray


def solve_relaxed_batch(d, z_nom, A, b, lb, ub, soft, weight: float) -> RelaxedSolutions:
    """The relax fallback's QP (module docstring) for every problem of the batch.

    Shapes: ``z_nom`` (B, n); ``A`` (B, m, n); ``b`` (B, m); ``d``, ``lb``, ``ub`` (n,) or (B, n), d > 0;
    ``soft`` the indices of the softened rows S (any order: the slacks follow it); ``weight`` w > 0.
    """
    z_nom = np.asarray(z_nom, dtype=np.float64)
    if z_nom.ndim != 2 or z_nom.shape[1] < 1:
        raise BatchedQPShapeError(f"z_nom must have shape (B, n) with n ≥ 1, got {z_nom.shape}")
    batch, n = z_nom.shape
    A, b = checked_rows(A, b, batch, n)
    m = A.shape[1]
    soft = np.asarray(soft, dtype=np.int64).reshape(-1)
    if soft.size and (soft.min() < 0 or soft.max() >= m or np.unique(soft).size != soft.size):
        raise BatchedQPShapeError(f"soft must be distinct row indices in [0, {m}), got {soft.tolist()}")
    if not weight > 0 or not np.isfinite(weight):
        raise BatchedQPShapeError(f"the slack weight must be a positive finite number, got {weight}")
    d_c, lb_c, ub_c = (columns(v, batch, n, what) for v, what in ((d, "d"), (lb, "lb"), (ub, "ub")))
    if np.any(~(d_c > 0)):
        raise BatchedQPShapeError("every weight d must be positive")
    ns = soft.size
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z_nom).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1)
        valid &= ((lb_c <= ub_c) & ~np.isnan(lb_c) & ~np.isnan(ub_c)).all(axis=0)
    todo = np.flatnonzero(valid)
    # [z; s], coordinate-major; d, lb, ub shared by every problem stay (n + |S|, 1)
    soft_columns = np.zeros((m, ns, batch))
    soft_columns[soft, np.arange(ns)] = 1.0
    lb_x, ub_x = _extended(lb_c, 0.0, ns), _extended(ub_c, np.inf, ns)
    problems = ColumnQPs(
        _extended(d_c, float(weight), ns),
        np.concatenate([z_nom.T, np.zeros((ns, batch))]),
        np.concatenate([A.transpose(1, 2, 0), soft_columns], axis=1),
        np.ascontiguousarray(b.T),
        lb_x,
        ub_x,
    )
    if todo.size < batch:  # the dual stage needs valid data: it gets only those problems
        problems = problems.take(todo)
    x = np.full((n + ns, batch), np.nan)
    certified = np.zeros(batch, dtype=bool)
    for start in range(0, todo.size, DUAL_BLOCK):
        block = problems.take(slice(start, start + DUAL_BLOCK))
        R, lo, hi, state = dual_active_set(block, pivotwise=True)
        found = np.flatnonzero(state == OPTIMAL)
        working = [take_columns(v, found) for v in (R, lo, hi)]
        point, ok = certify(block.take(found), *working, pivotwise=True)
        where = todo[start + found[ok]]
        point, working = take_columns(point, np.flatnonzero(ok)), [take_columns(v, np.flatnonzero(ok)) for v in working]
        # where the multipliers' sum may have cancelled beyond CANCELLATION_RTOL, the primal computation
        redo = np.flatnonzero(_cancels(block.take(found[ok]), point, working[1] | working[2], n, soft, float(weight)))
        if redo.size:
            point[:, redo] = primal_point(block.take(found[ok][redo]), *(take_columns(v, redo) for v in working), n, soft, float(weight))
        x[:, where] = point
        certified[where] = True
    # a certified point may sit outside the box by the feasibility tolerance: the returned one never does
    x = np.ascontiguousarray(np.minimum(np.maximum(x, lb_x), ub_x).T)
    return RelaxedSolutions(x[:, :n], x[:, n:], certified)


def _extended(v: np.ndarray, value: float, ns: int) -> np.ndarray:
    """A coordinate-major (n, K) d, lb or ub with ``ns`` coordinates of ``value`` appended: (n + ns, K)."""
    return np.concatenate([v, np.full((ns, v.shape[1]), value)])


def _cancels(problems: ColumnQPs, x: np.ndarray, held: np.ndarray, n: int, soft: np.ndarray, weight: float) -> np.ndarray:
    """(K,) mask: the point x = z̄ + D_F⁻¹A_Rᵀλ of :func:`~wrappers.qp.batched_dual.certify` may be off by
    more than CANCELLATION_RTOL·(1 + |z_j|) in a free coordinate j of z. Its rounding is ≈ ε·Σ_i|a_ij·λ_i|/d_j;
    the softened rows' multipliers are λ_i = w·s_i (the stationarity of s_i), the others' are not large
    (the CLF row's λ = w₀δ₀), so the bound is taken over the softened rows: ε·Σ_{i∈S}|a_ij|·w·s_i/d_j."""
    pull = np.zeros((n, x.shape[1]))
    for k, i in enumerate(soft):
        pull += np.abs(problems.A[i, :n]) * (weight * np.abs(x[n + k]))
    bound = np.finfo(float).eps * pull / problems.d[:n]
    return (~held[:n] & (bound > CANCELLATION_RTOL * (1.0 + np.abs(x[:n])))).any(axis=0)


def primal_point(problems: ColumnQPs, R: np.ndarray, lo: np.ndarray, hi: np.ndarray, n: int, soft: np.ndarray, weight: float) -> np.ndarray:
    """The minimizer [z; s] (n + |S|, K) of the relaxed problems ``problems`` (the extended ones) on their
    certified working sets, computed without the multipliers of the free slacks.

    Why not z = z̄ + D_F⁻¹A_Rᵀλ_R (:func:`~wrappers.qp.batched_dual.certify`): a softened row i whose slack
    is free has λ_i = w·s_i (stationarity in s_i), ≈ 10⁷ for w = 10⁶ and a slack of 10, so a control is a
    sum of terms of that size that cancel, rounded to ≈ 10⁻⁹ where the problem fixes it to ≈ 10⁻¹⁵
    (measured against a 40-digit solve of the same working set). Eliminating the slacks instead
    (the normal equations of D + w·A_SᵀA_S) loses as much where A_S leaves directions to D alone. So, in
    v = D_F^½(z_F − z_nom,F) (z_C at its bounds), with B = A_RF D_F^-½ and r = b_R − A_R z̄ on the working
    rows — S those whose slack is free (s_i = r_i − B_i v there), H the others (hard rows, softened rows
    whose slack is held at 0) —

        minimize ½‖v‖² + ½w‖r_S − B_S v‖²   s.t.   B_H v = r_H,

    solved by two singular value decompositions: v_H = B_H⁺r_H (the least-norm point of the equalities,
    singular values ≤ :data:`RANK_RTOL`·σ_max dropped), then over the null space of B_H (projector P)
    y = Σ_k V_k σ_k/(σ_k² + 1/w) U_kᵀ(r_S − B_S v_H) with B_S P = U Σ Vᵀ (σ_k ≤ :data:`RANK_RTOL`·σ_max
    dropped) — every term bounded, none cancelling; v = v_H + y.
    """
    m, _, count = problems.A.shape
    A, b = problems.A[:, :n], problems.b
    held = lo | hi
    z_bar = np.where(lo[:n], problems.lb[:n], np.where(hi[:n], problems.ub[:n], problems.z_nom[:n]))
    slack_free = np.zeros((m, count), dtype=bool)
    slack_free[soft] = ~held[n:]
    S, H = R & slack_free, R & ~slack_free
    root = ~held[:n] / np.sqrt(problems.d[:n])  # D_F^-½, 0 on the clamped coordinates
    r = b - _rows(A, z_bar)
    B = np.ascontiguousarray((A * root[None]).transpose(2, 0, 1))  # (K, m, n)
    rows_r = np.ascontiguousarray(r.T)  # (K, m)
    U, sigma, Vt = np.linalg.svd(B * H.T[:, :, None], full_matrices=False)
    kept = sigma > RANK_RTOL * sigma.max(axis=1, initial=0.0)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        coefficient = np.where(kept, np.einsum("kmj,km->kj", U, rows_r * H.T) / sigma, 0.0)
    v = np.einsum("kj,kjn->kn", coefficient, Vt)
    basis = Vt * kept[:, :, None]
    projector = np.eye(n) - np.einsum("kjn,kjp->knp", basis, basis)
    rest = (rows_r - np.einsum("kmn,kn->km", B, v)) * S.T
    U, sigma, Vt = np.linalg.svd((B * S.T[:, :, None]) @ projector, full_matrices=False)
    gain = sigma / (sigma * sigma + 1.0 / weight) * (sigma > RANK_RTOL * sigma.max(axis=1, initial=0.0)[:, None])
    v = v + np.einsum("kj,kjn->kn", gain * np.einsum("kmj,km->kj", U, rest), Vt)
    z = z_bar + root * v.T
    slack = (S * (b - _rows(A, z)))[soft]
    return np.concatenate([z, slack])


def _rows(A: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(m, K): a_i·z for A (m, n, K), z (n, K)."""
    return (A * z[None]).sum(axis=1)
