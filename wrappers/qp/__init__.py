"""The QP layer of the safety filters.

Every solver solves  min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub  and returns a
:class:`QPSolution` with status ``"optimal"`` (x set), ``"infeasible"`` or ``"error"`` (x is None).
Build one with :func:`make_solver`; see :mod:`wrappers.qp.problem` for the full contract.
"""

from wrappers.qp.closed_form import (
    ClosedFormNotApplicable,
    ClosedFormSolver,
    solve_one_row_box,
    solve_one_row_box_batch,
)
from wrappers.qp.daqp_backend import DaqpSolver
from wrappers.qp.factory import AutoSolver, UnknownSolverError, available_solver_names, make_solver
from wrappers.qp.problem import ERROR, INFEASIBLE, OPTIMAL, QPSolution, QPSolver

__all__ = [
    "QPSolution",
    "QPSolver",
    "OPTIMAL",
    "INFEASIBLE",
    "ERROR",
    "make_solver",
    "available_solver_names",
    "UnknownSolverError",
    "AutoSolver",
    "ClosedFormSolver",
    "ClosedFormNotApplicable",
    "DaqpSolver",
    "solve_one_row_box",
    "solve_one_row_box_batch",
]
