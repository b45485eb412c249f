"""Exact batched solution of B small QPs with any number n of variables, by enumerating KKT active sets.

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

and z_W is the minimizer iff λ_W ≥ 0 and z_W meets every constraint. First a few guessed working
sets per problem (the moves of a dual active-set method, :func:`_guessed_working_sets`) are checked — in a
filter they solve almost every problem —, then the working sets are enumerated by size (k = 0, 1, …,
n), all sets of one size at once over the problems not yet solved; a problem with no KKT working set
is infeasible (so the guesses change the speed, never the answer). Sets whose Gram matrix C_W D⁻¹ C_Wᵀ is singular (dependent
gradients, e.g. a bound pair z_j ≥ lb_j, −z_j ≥ −ub_j) are skipped. The number of sets is
Σ_{k≤n} C(p, k): cheap for the few variables of a filter QP (n = 3, m = 3: 1 + 9 + 33 + 63), the
reason :func:`wrappers.qp.batched.solve_rows_box_batch` keeps its faster case split for n ≤ 2.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

FEASIBILITY_RTOL = 1e-9
"""A candidate meets constraint i when cᵢ·z ≥ cᵢ − FEASIBILITY_RTOL·(1 + |cᵢ| + |cᵢ·z|) (as the n ≤ 2 solver)."""

MULTIPLIER_RTOL = 1e-9
"""A multiplier counts as non-negative when λᵢ ≥ −MULTIPLIER_RTOL·(1 + max|λ|)."""

SINGULAR_RTOL = 1e-12
"""A Gram matrix counts as singular when |det| ≤ SINGULAR_RTOL·Π diag (Hadamard's bound is Π diag)."""

MAX_VARIABLES = 6
"""Beyond this many variables the number of working sets (Σ C(p, k)) makes enumeration the wrong tool."""

GUESS_ROUNDS = 3
"""Rounds per variable of guessed working sets tried before the enumeration (:func:`_guessed_working_sets`)."""

GUESS_BLOCK = 1 << 13
"""Problems per block of the first pass (its temporaries hold p² entries per problem)."""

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
    d, lb, ub = (_broadcast(v, batch, n, what) for v, what in ((d, "d"), (lb, "lb"), (ub, "ub")))
    if np.any(~(d > 0)):
        raise BatchedQPShapeError("every weight d must be positive")
    m = A.shape[1]
    never = frozenset([m + j for j in range(n) if np.all(np.isneginf(lb[:, j]))] + [m + n + j for j in range(n) if np.all(np.isposinf(ub[:, j]))])
    sets = [working_sets(m, n, k, never) for k in range(1, n + 1)]
    widest = max((len(s) * (k * k + k * n + n + m + 2 * n) for k, s in enumerate(sets, start=1)), default=1)
    block = max(1, BLOCK_ENTRIES // max(widest, 1))
    z = np.full((batch, n), np.nan)
    feasible = np.zeros(batch, dtype=bool)
    undecided = np.zeros(batch, dtype=bool)
    for start in range(0, batch, GUESS_BLOCK):
        part = slice(start, start + GUESS_BLOCK)
        z[part], feasible[part], undecided[part] = _first_pass(d[part], z_nom[part], A[part], b[part], lb[part], ub[part])
    rest = np.flatnonzero(undecided)
    for start in range(0, rest.size, block):
        part = rest[start : start + block]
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


def _first_pass(d, z_nom, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The data check, the unconstrained minimizer (k = 0) and the guessed working sets of one block:
    (z, solved, undecided — the problems the enumeration must settle)."""
    batch, n = z_nom.shape
    C, c = _constraints(A, b, lb, ub)
    data_ok = np.isfinite(z_nom).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1) & (lb <= ub).all(axis=1)
    data_ok &= ~np.isnan(lb).any(axis=1) & ~np.isnan(ub).any(axis=1)
    z = np.full((batch, n), np.nan)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        solved = data_ok & _meets(C, c, z_nom)
        z[solved] = z_nom[solved]
        rest = np.flatnonzero(data_ok & ~solved)
        if rest.size:
            hit, z_hit = _guessed_working_sets(C[rest], c[rest], z_nom[rest], 1.0 / d[rest])
            z[rest[hit]] = z_hit
            solved[rest[hit]] = True
    return _into_box(z, solved, lb, ub), solved, data_ok & ~solved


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


def _guessed_working_sets(C, c, z_nom, inv_d) -> tuple[np.ndarray, np.ndarray]:
    """Shortcut before the enumeration: per problem a sequence of guessed working sets (a mask over its
    p constraints), each checked against the KKT conditions exactly as an enumerated one. Round 1
    takes the bounds z_nom violates (its point is clip(z_nom)); each later round drops the working
    constraint of most negative multiplier if there is one, else adds the constraint most violated
    (relative to its norm) at the last point — the moves of a dual active-set method, without its step
    lengths and so without its convergence guarantee. A guess is accepted by the enumeration's own test
    (a regular Gram matrix, λ ≥ 0, every constraint met), so the guesses only decide which problems the
    enumeration still needs. Returns (mask of the
    problems solved, their points)."""
    count, p, n = C.shape
    m = p - 2 * n
    gram = np.einsum("rin,rn,rjn->rij", C, inv_d, C)
    norms = np.sqrt(np.einsum("rii->ri", gram))
    residual = c - np.einsum("rin,rn->ri", C, z_nom)  # > 0: violated at z_nom
    finite = np.isfinite(c)
    working = (residual > 0.0) & finite
    working[:, :m] = False
    eye = np.eye(p)
    solved = np.zeros(count, dtype=bool)
    z = np.full((count, n), np.nan)
    live = np.arange(count)  # the problems still open, compressed every round
    for _ in range(GUESS_ROUNDS * n):
        W, G, Cl, cl = working[live], gram[live], C[live], c[live]
        g = np.where(W[:, :, None] & W[:, None, :], G, eye)
        diag = np.where(W, np.einsum("rii->ri", G), 1.0).prod(axis=-1)
        regular = np.abs(np.linalg.det(g)) > SINGULAR_RTOL * diag  # the enumeration's test of a working set
        g[~regular] = eye
        lam = np.linalg.solve(g, np.where(W, residual[live], 0.0)[..., None])[..., 0]
        point = z_nom[live] + inv_d[live] * np.einsum("rin,ri->rn", Cl, lam)
        lhs = np.einsum("rin,rn->ri", Cl, point)
        scale = 1.0 + np.abs(lam).max(axis=-1)
        kkt = regular & (lam >= -MULTIPLIER_RTOL * scale[:, None]).all(axis=-1) & _meets(Cl, cl, point)
        z[live[kkt]] = point[kkt]
        solved[live[kkt]] = True
        keep = ~kkt
        live, W, lam, lhs, cl, scale = live[keep], W[keep], lam[keep], lhs[keep], cl[keep], scale[keep]
        if not live.size:
            break
        rows = np.arange(live.size)
        lam_w = np.where(W, lam, np.inf)
        drop = lam_w.argmin(axis=1)
        negative = lam_w[rows, drop] < -MULTIPLIER_RTOL * scale
        violation = np.where(finite[live] & ~W, (cl - lhs) / norms[live], -np.inf)
        add = violation.argmax(axis=1)
        W[rows[negative], drop[negative]] = False
        grow = ~negative & (violation[rows, add] > 0.0)
        W[rows[grow], add[grow]] = True
        working[live] = W
    return solved, z[solved]
