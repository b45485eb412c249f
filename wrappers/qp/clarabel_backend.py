"""Clarabel backend: a native ``clarabel.DefaultSolver`` built fresh for every call.

Clarabel solves min ½xᵀPx + qᵀx s.t. M x + s = h, s ∈ K with P upper triangular (CSC). All our
constraints go into one nonnegative cone, s = h − M x ≥ 0:

    A x ≥ b     →   −A x + s = −b
    x ≤ ub      →    x_i + s = ub_i    (finite entries only)
    x ≥ lb      →   −x_i + s = −lb_i   (finite entries only)

Infinite bounds are dropped rather than passed. The solver is not reused via ``update``:
docs/sources.md §Q5 measured the reuse path failing on feasible problems that a fresh solver solved
(its scaling is kept from the first problem). Keyword options are ``clarabel.DefaultSettings``
attributes (``verbose`` defaults to False).
"""

from __future__ import annotations

import functools

import clarabel
import numpy as np
import scipy.sparse as sp

from wrappers.qp.problem import ERROR, INFEASIBLE, OPTIMAL, ArrayQPSolver, QPData

_INFEASIBLE_STATUSES = (clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible)


@functools.lru_cache(maxsize=32)
def _upper_triangle_by_column(n: int) -> np.ndarray:
    """Mask of the upper triangle of an (n, n) matrix, laid out as its transpose (read-only: cached)."""
    mask = np.tri(n, dtype=bool)
    mask.flags.writeable = False
    return mask


def dense_to_csc(M: np.ndarray, upper_triangle: bool = False) -> sp.csc_matrix:
    """CSC matrix of the nonzeros of dense M (of its upper triangle if asked), built from index
    arrays: several times cheaper than ``csc_matrix(M)`` and ``np.triu`` on small matrices."""
    by_column = M.T
    mask = by_column != 0.0
    if upper_triangle:
        mask &= _upper_triangle_by_column(M.shape[0])
    columns, rows = np.nonzero(mask)
    # int32 indices are scipy's own choice for small matrices; int64 ones make it convert (slower).
    indptr = np.searchsorted(columns, np.arange(M.shape[1] + 1)).astype(np.int32)
    return sp.csc_matrix((by_column[mask], rows.astype(np.int32), indptr), shape=M.shape)


class ClarabelSolver(ArrayQPSolver):
    """Interior-point QP solver (Apache-2.0), robust but slower than daqp; a fresh solver per call."""

    name = "clarabel"

    def __init__(self, **settings) -> None:
        defaults = clarabel.DefaultSettings()
        unknown = [key for key in settings if not hasattr(defaults, key)]
        if unknown:
            raise ValueError(f"unknown clarabel settings {sorted(unknown)}")
        self.settings = {"verbose": False, **settings}

    def _make_settings(self) -> clarabel.DefaultSettings:
        settings = clarabel.DefaultSettings()
        for key, value in self.settings.items():
            setattr(settings, key, value)
        return settings

    def _solve_data(self, data: QPData) -> tuple[np.ndarray | None, str, str]:
        n = data.q.shape[0]
        eye = np.eye(n)
        has_ub = np.isfinite(data.ub)
        has_lb = np.isfinite(data.lb)
        M = np.concatenate((-data.A, eye[has_ub], -eye[has_lb]))
        h = np.concatenate((-data.b, data.ub[has_ub], -data.lb[has_lb]))
        cones = [clarabel.NonnegativeConeT(h.shape[0])] if h.shape[0] else []
        try:
            P = dense_to_csc(data.P, upper_triangle=True)
            result = clarabel.DefaultSolver(P, data.q, dense_to_csc(M), h, cones, self._make_settings()).solve()
        except BaseException as exc:
            # Clarabel reports bad input as a pyo3 PanicException, which derives from BaseException.
            if isinstance(exc, (KeyboardInterrupt, SystemExit, GeneratorExit)):
                raise
            return None, ERROR, f"clarabel raised {type(exc).__name__}: {exc}"
        status = result.status
        if status == clarabel.SolverStatus.Solved:
            return np.array(result.x), OPTIMAL, ""
        return None, (INFEASIBLE if status in _INFEASIBLE_STATUSES else ERROR), f"clarabel status {status}"
