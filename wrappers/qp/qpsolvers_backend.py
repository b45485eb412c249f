"""Escape hatch: any backend of the ``qpsolvers`` package, named ``"qpsolvers:<backend>"``.

qpsolvers writes inequalities as G x ≤ h, so our A x ≥ b becomes G = −A, h = −b. Its wrapper
layer costs about 20 µs to 2 ms per call (docs/sources.md §Q4), so this is for trying other solvers,
not for the hot path. qpsolvers only says whether a solution was found: "not found" is reported as
``"infeasible"`` (for a strictly convex QP the only mathematical reason) with the backend's extras
in the message, and any exception is reported as ``"error"``. Keyword options are forwarded to the
backend through ``qpsolvers.solve_problem``.
"""

from __future__ import annotations

import numpy as np
import qpsolvers
import scipy.sparse as sp

from wrappers.qp.problem import ERROR, INFEASIBLE, OPTIMAL, ArrayQPSolver, QPData

PREFIX = "qpsolvers:"


def qpsolvers_backends() -> list[str]:
    """Backends qpsolvers can run here (``qpsolvers.available_solvers``)."""
    return list(qpsolvers.available_solvers)


class QpsolversSolver(ArrayQPSolver):
    """Solve through ``qpsolvers.Problem`` + ``qpsolvers.solve_problem`` with a fixed backend."""

    def __init__(self, backend: str, **options) -> None:
        if backend not in qpsolvers.available_solvers:
            raise ValueError(f"qpsolvers backend {backend!r} is not available; available: {qpsolvers_backends()}")
        self.backend = backend
        self.name = PREFIX + backend
        self.options = dict(options)
        # Sparse-only backends (e.g. clarabel) get CSC matrices, which spares the SparseConversionWarning
        # qpsolvers would otherwise emit on every call.
        self._sparse = backend in qpsolvers.sparse_solvers and backend not in qpsolvers.dense_solvers

    def _solve_data(self, data: QPData) -> tuple[np.ndarray | None, str, str]:
        P = data.P
        G = -data.A if data.A.shape[0] else None
        h = -data.b if data.A.shape[0] else None
        if self._sparse:
            P = sp.csc_matrix(P)
            G = None if G is None else sp.csc_matrix(G)
        lb = data.lb if np.isfinite(data.lb).any() else None
        ub = data.ub if np.isfinite(data.ub).any() else None
        try:
            problem = qpsolvers.Problem(P, data.q, G, h, None, None, lb, ub)
            solution = qpsolvers.solve_problem(problem, solver=self.backend, **self.options)
        except (qpsolvers.QPError, ValueError, ArithmeticError) as exc:
            return None, ERROR, f"{self.name} raised {type(exc).__name__}: {exc}"
        if solution.found and solution.x is not None:
            return np.asarray(solution.x, dtype=np.float64), OPTIMAL, ""
        return None, INFEASIBLE, f"{self.name} found no solution (extras: {solution.extras})"
