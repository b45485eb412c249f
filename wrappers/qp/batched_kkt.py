"""Exact batched solution of B small QPs with any number n of variables: a dual active-set method, with
an enumeration of KKT working sets as the exact arbiter of what it leaves.

Every problem of the batch is

    minimize ½ (z − z_nom)ᵀ D (z − z_nom)   s.t.   A z ≥ b  (m rows),   lb ≤ z ≤ ub,    D = diag(d), d > 0,

the safety-filter QP of thesis (2.7) in its general form: z holds the controls and, for relaxed rows
(3.60e) or a CLF row (3.60d), their extra variables (a cost ½wδ² + cδ on such a variable is this form
with d = w and z_nom = −c/w). Write all p = m + 2n constraints as C z ≥ c (the rows, then z ≥ lb,
then −z ≥ −ub; an infinite bound is never active). The problem is strictly convex, so a point is its
minimizer exactly when it meets the KKT conditions, and some multiplier vector of the minimizer is
supported on linearly independent constraint gradients (Carathéodory's theorem on the cone of active
gradients), hence on at most n constraints. So for every working set W of k ≤ n constraints:

    λ_W = (C_W D⁻¹ C_Wᵀ)⁻¹ (c_W − C_W z_nom),      z_W = z_nom + D⁻¹ C_Wᵀ λ_W         (equality-constrained minimizer)

and z_W is the minimizer iff λ_W ≥ 0 and z_W meets every constraint.

Two stages apply this test. First the dual active-set method of :mod:`wrappers.qp.batched_dual`
(Goldfarb–Idnani, one working set per problem, its linear algebra on the m × m Schur complement of
the working bounds) runs on every problem; the working set it ends with is accepted only if it passes
the test, recomputed from the working set alone (:func:`wrappers.qp.batched_dual.certify`). The
problems it does not certify — those it calls infeasible, and any it leaves open — are settled by
enumerating the working sets by size (k = 0, 1, …, n), all sets of one size at once over the problems
not yet solved; a problem with no KKT working set is infeasible. So the first stage changes the
speed, never the answer. Enumerated sets whose Gram matrix C_W D⁻¹ C_Wᵀ is singular (dependent
gradients, e.g. a bound pair z_j ≥ lb_j, −z_j ≥ −ub_j) are skipped. The number of sets is
Σ_{k≤n} C(p, k): cheap for the few variables of a filter QP (n = 3, m = 3: 1 + 9 + 33 + 63), and paid
only by the problems the first stage leaves — in a filter, the infeasible ones.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from wrappers.qp.batched_dual import (  # one home for the tolerances: the KKT test is the same in both stages
    FEASIBILITY_RTOL,
    MULTIPLIER_RTOL,
    OPTIMAL,
    SINGULAR_RTOL,
    ColumnQPs,
    certify,
    dual_active_set,
    take_columns,
)

MAX_VARIABLES = 6
"""Beyond this many variables the number of working sets (Σ C(p, k)) makes enumeration the wrong tool."""

DUAL_BLOCK = 1 << 15
"""Problems per block of the dual active-set stage (larger blocks spread numpy's per-call cost; its
temporaries hold (m + n)·n entries per problem)."""

BLOCK_ENTRIES = 1 << 21
"""Floats per temporary (problems × working sets × k × n): bounds the memory of one block."""


class BatchedQPShapeError(ValueError):
    """The batch's arrays have inconsistent shapes, a weight is not positive, or n exceeds
    :data:`MAX_VARIABLES` (the one shape error of every batched QP solver)."""


def checked_rows(A, b, batch: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A (B, m, n) and b (B, m) as float arrays, or :class:`BatchedQPShapeError`."""
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if A.ndim != 3 or A.shape[0] != batch or A.shape[2] != n or b.shape != A.shape[:2]:
        raise BatchedQPShapeError(f"expected A of shape ({batch}, m, {n}) and b of shape ({batch}, m), got {A.shape} and {b.shape}")
    return A, b


def _broadcast(v, batch: int, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    try:
        return np.broadcast_to(v, (batch, n))
    except ValueError:
        raise BatchedQPShapeError(f"{what} must have shape ({n},) or ({batch}, {n}), got {v.shape}") from None


def working_sets(m: int, n: int, k: int, never: frozenset[int] = frozenset()) -> np.ndarray:
    """(K, k) indices into the p = m + 2n constraints of every size-k set without a bound pair of one
    variable and without the constraints ``never`` (bounds infinite for every problem)."""
    allowed = [i for i in range(m + 2 * n) if i not in never]
    sets = [w for w in combinations(allowed, k) if not any(m + j in w and m + n + j in w for j in range(n))]
    return np.array(sets, dtype=np.int64).reshape(len(sets), k)


def columns(v, batch: int, n: int, what: str) -> np.ndarray:
    """d, lb or ub as a coordinate-major (n, 1) array when it is the same for every problem (given as
    (n,) or as a broadcast view), else (n, B); another shape is a :class:`BatchedQPShapeError`."""
    v = np.asarray(v, dtype=np.float64)
    if v.shape == (n,):
        return v[:, None]
    if v.shape != (batch, n):
        raise BatchedQPShapeError(f"{what} must have shape ({n},) or ({batch}, {n}), got {v.shape}")
    if batch == 1 or v.strides[0] == 0:
        return np.ascontiguousarray(v[0])[:, None]
    return np.ascontiguousarray(v.T)


def solve_qp_box_batch(d, z_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """The exact minimizers of B QPs ½(z−z_nom)ᵀdiag(d)(z−z_nom) s.t. A z ≥ b, lb ≤ z ≤ ub (module docstring).

    Shapes: ``z_nom`` (B, n) with 1 ≤ n ≤ :data:`MAX_VARIABLES`; ``A`` (B, m, n); ``b`` (B, m); ``d``,
    ``lb``, ``ub`` (n,) or (B, n); d > 0; infinite bounds allowed. Returns ``(z, feasible)``: z (B, n),
    NaN where ``feasible`` is False (no KKT point within the tolerances, lb > ub, or non-finite data).
    """
    z_nom = np.asarray(z_nom, dtype=np.float64)
    if z_nom.ndim != 2 or not 1 <= z_nom.shape[1] <= MAX_VARIABLES:
        raise BatchedQPShapeError(f"z_nom must have shape (B, n) with 1 ≤ n ≤ {MAX_VARIABLES}, got {z_nom.shape}")
    batch, n = z_nom.shape
    A, b = checked_rows(A, b, batch, n)
    d_c, lb_c, ub_c = (columns(v, batch, n, what) for v, what in ((d, "d"), (lb, "lb"), (ub, "ub")))
    if np.any(~(d_c > 0)):
        raise BatchedQPShapeError("every weight d must be positive")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z_nom).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1)
        valid &= ((lb_c <= ub_c) & ~np.isnan(lb_c) & ~np.isnan(ub_c)).all(axis=0)
    todo = np.flatnonzero(valid)
    problems = ColumnQPs(d_c, np.ascontiguousarray(z_nom.T), np.ascontiguousarray(A.transpose(1, 2, 0)), np.ascontiguousarray(b.T), lb_c, ub_c)
    if todo.size < batch:  # the dual stage needs valid data: it gets only those problems
        problems = problems.take(todo)
    z = np.full((n, batch), np.nan)
    certified = np.zeros(batch, dtype=bool)
    for start in range(0, todo.size, DUAL_BLOCK):
        block = problems.take(slice(start, start + DUAL_BLOCK))
        R, lo, hi, state = dual_active_set(block)
        found = np.flatnonzero(state == OPTIMAL)
        z_found, ok = certify(block.take(found), *(take_columns(v, found) for v in (R, lo, hi)))
        where = todo[start + found[ok]]
        z[:, where] = take_columns(z_found, np.flatnonzero(ok))
        certified[where] = True
    # a certified point may sit outside the box by the feasibility tolerance: the returned one never does
    z = np.ascontiguousarray(np.minimum(np.maximum(z, lb_c), ub_c).T)
    feasible = certified.copy()
    rest = np.flatnonzero(valid & ~certified)
    if rest.size:
        z[rest], feasible[rest] = _enumerate_problems(d, z_nom[rest], A[rest], b[rest], lb, ub, rest, batch)
    return z, feasible


def _enumerate_problems(d, z_nom, A, b, lb, ub, which: np.ndarray, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """The enumeration stage on the problems ``which`` (their z_nom, A, b given; d, lb, ub as the caller got them)."""
    count, n = z_nom.shape
    m = A.shape[1]
    d, lb, ub = (_broadcast(v, batch, n, what)[which] for v, what in ((d, "d"), (lb, "lb"), (ub, "ub")))
    never = frozenset([m + j for j in range(n) if np.all(np.isneginf(lb[:, j]))] + [m + n + j for j in range(n) if np.all(np.isposinf(ub[:, j]))])
    sets = [working_sets(m, n, k, never) for k in range(1, n + 1)]
    widest = max((len(s) * (k * k + k * n + n + m + 2 * n) for k, s in enumerate(sets, start=1)), default=1)
    block = max(1, BLOCK_ENTRIES // max(widest, 1))
    C, c = _constraints(A, b, lb, ub)
    with np.errstate(invalid="ignore"):
        feasible = _meets(C, c, z_nom)  # k = 0: z_nom itself (the dual stage certifies it; checked here too)
    z = np.where(feasible[:, None], z_nom, np.nan)
    for start in range(0, count, block):
        part = start + np.flatnonzero(~feasible[start : start + block])
        z[part], feasible[part] = _enumerate(d[part], z_nom[part], A[part], b[part], lb[part], ub[part], sets)
    return z, feasible


def _meets(C: np.ndarray, c: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(..., ) mask: z (..., n) meets every constraint C z ≥ c (C (..., p, n), c (..., p)) within the tolerance."""
    lhs = np.einsum("...pn,...n->...p", C, z)
    slack = FEASIBILITY_RTOL * (1.0 + np.abs(np.where(np.isfinite(c), c, 0.0)) + np.abs(lhs))
    return (lhs >= c - slack).all(axis=-1) & np.isfinite(z).all(axis=-1)


def _constraints(A, b, lb, ub) -> tuple[np.ndarray, np.ndarray]:
    """All p = m + 2n constraints as C z ≥ c: the rows, z ≥ lb, −z ≥ −ub (−∞ for an infinite bound)."""
    batch, _, n = A.shape
    eye = np.broadcast_to(np.eye(n), (batch, n, n))
    return np.concatenate([A, eye, -eye], axis=1), np.concatenate([b, lb, -ub], axis=1)


def _into_box(z, solved, lb, ub) -> np.ndarray:
    """A KKT point may sit outside the box by the feasibility tolerance: the returned point never does."""
    z = np.minimum(np.maximum(z, lb), ub)
    z[~solved] = np.nan
    return z


def _enumerate(d, z_nom, A, b, lb, ub, sets) -> tuple[np.ndarray, np.ndarray]:
    """Every working set of every size, in turn, on the problems of one block no earlier set solved."""
    batch, n = z_nom.shape
    C, c = _constraints(A, b, lb, ub)
    z = np.full((batch, n), np.nan)
    solved = np.zeros(batch, dtype=bool)
    inv_d = 1.0 / d
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for W in sets:
            rest = np.flatnonzero(~solved)
            if not rest.size:
                break
            k = W.shape[1]
            Cr, cr, zr, ir = C[rest], c[rest], z_nom[rest], inv_d[rest]
            Cw = Cr[:, W]  # (R, K, k, n)
            cw = cr[:, W]  # (R, K, k)
            gram = np.einsum("rkin,rn,rkjn->rkij", Cw, ir, Cw)
            diag = np.einsum("rkii->rki", gram).prod(axis=-1)
            regular = np.abs(np.linalg.det(gram)) > SINGULAR_RTOL * diag
            usable = regular & np.isfinite(cw).all(axis=-1)
            gram = np.where(usable[..., None, None], gram, np.eye(k))
            rhs = np.where(usable[..., None], cw - np.einsum("rkin,rn->rki", Cw, zr), 0.0)
            lam = np.linalg.solve(gram, rhs[..., None])[..., 0]
            cand = zr[:, None, :] + ir[:, None, :] * np.einsum("rkin,rki->rkn", Cw, lam)
            scale = 1.0 + np.abs(lam).max(axis=-1, keepdims=True)
            kkt = usable & (lam >= -MULTIPLIER_RTOL * scale).all(axis=-1) & _meets(Cr[:, None], cr[:, None], cand)
            found = kkt.any(axis=1)
            first = kkt.argmax(axis=1)
            hit = rest[found]
            z[hit] = cand[found, first[found]]
            solved[hit] = True
    return _into_box(z, solved, lb, ub), solved
