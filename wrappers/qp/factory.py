"""``make_solver(name, **options)``: the one place solver names are resolved.

Names: ``"auto"``, ``"closed-form"``, ``"daqp"``, ``"clarabel"`` and ``"qpsolvers:<backend>"`` for
every backend qpsolvers finds installed. Options are forwarded as backend settings (for
``"auto"``, to its daqp part; ``"closed-form"`` takes none).
"""

from __future__ import annotations

from safe_envs.errors import SafeEnvsError
from wrappers.qp.closed_form import ClosedFormNotApplicable, ClosedFormSolver
from wrappers.qp.daqp_backend import DaqpSolver
from wrappers.qp.problem import QPSolution, QPSolver

_NATIVE_NAMES = ("auto", "closed-form", "daqp", "clarabel")
_QPSOLVERS_PREFIX = "qpsolvers:"


class UnknownSolverError(SafeEnvsError, ValueError):
    """``make_solver`` was given a name it does not know; the message lists the valid names."""


class AutoSolver(QPSolver):
    """Per call: the exact closed form for ≤ 1 row with diagonal P, otherwise daqp.

    The returned solution's ``solver`` names the backend that actually ran.
    """

    name = "auto"

    def __init__(self, **daqp_settings: float) -> None:
        self.closed_form = ClosedFormSolver()
        self.daqp = DaqpSolver(**daqp_settings)

    def solve(self, P, q, A, b, lb, ub) -> QPSolution:
        if A is None or len(A) <= 1:
            try:
                return self.closed_form.solve(P, q, A, b, lb, ub)
            except ClosedFormNotApplicable:
                pass  # non-diagonal P: daqp below
        return self.daqp.solve(P, q, A, b, lb, ub)

    def reset(self) -> None:
        self.daqp.reset()


def available_solver_names() -> list[str]:
    """Every name ``make_solver`` accepts on this machine."""
    names = list(_NATIVE_NAMES)
    try:
        from wrappers.qp.qpsolvers_backend import qpsolvers_backends
    except ImportError:  # qpsolvers is optional: without it there are just no qpsolvers:* names
        return names
    return names + [_QPSOLVERS_PREFIX + backend for backend in qpsolvers_backends()]


def make_solver(name: str = "auto", **options) -> QPSolver:
    """Build the QP solver called ``name``; raise :class:`UnknownSolverError` for an unknown name.

    Unknown option names raise ``ValueError`` (for the native backends; qpsolvers backends
    receive options unchecked).
    """
    if name == "auto":
        return AutoSolver(**options)
    if name == "closed-form":
        if options:
            raise ValueError(f"the closed-form solver takes no options, got {sorted(options)}")
        return ClosedFormSolver()
    if name == "daqp":
        return DaqpSolver(**options)
    if name == "clarabel":
        # Imported here so that importing this package does not pull in scipy.sparse and clarabel.
        from wrappers.qp.clarabel_backend import ClarabelSolver

        return ClarabelSolver(**options)
    if name.startswith(_QPSOLVERS_PREFIX):
        backend = name[len(_QPSOLVERS_PREFIX) :]
        if _QPSOLVERS_PREFIX + backend in available_solver_names():
            from wrappers.qp.qpsolvers_backend import QpsolversSolver

            return QpsolversSolver(backend, **options)
    raise UnknownSolverError(f"unknown QP solver {name!r}; valid names: {', '.join(available_solver_names())}")
