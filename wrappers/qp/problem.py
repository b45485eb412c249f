"""The QP contract shared by every backend.

Every solver in this package solves

    minimize    ½ xᵀ P x + qᵀ x
    subject to  A x ≥ b          (row-wise; the "greater-equal" form CBF conditions are written in)
                lb ≤ x ≤ ub      (entries of lb may be -inf, entries of ub may be +inf)

with P a dense symmetric positive-definite (n, n) array, q of shape (n,), A of shape (k, n) and b of
shape (k,), where k may be 0. ``A``/``b`` may also be ``None`` (no rows) and ``lb``/``ub`` may be
``None`` (unbounded).

A solve returns a :class:`QPSolution` whose ``status`` is one of

* ``"optimal"``: ``x`` is the minimizer as certified by the backend;
* ``"infeasible"``: the constraints admit no point (an empty box counts); ``x`` is ``None``;
* ``"error"``: the problem could not be solved (non-finite data, P not positive definite, solver
  failure); ``x`` is ``None`` and ``message`` says why.

Shape mismatches are programming errors and raise ``ValueError`` instead of returning a status.
"""

from __future__ import annotations

import abc
import math
import operator
from dataclasses import dataclass
from time import perf_counter
from typing import NamedTuple

import numpy as np

OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
ERROR = "error"


@dataclass(frozen=True, slots=True)
class QPSolution:
    """Outcome of one QP solve.

    ``x`` is the minimizer and is ``None`` unless ``status == "optimal"``: a backend's raw x is never
    exposed without its status having been checked (daqp, for one, returns garbage on infeasible
    problems).
    """

    x: np.ndarray | None
    status: str
    solver: str
    solve_time_s: float
    message: str = ""

    def __post_init__(self) -> None:
        if (self.x is None) == (self.status == OPTIMAL):
            raise ValueError(f"QPSolution: x must be given exactly when status is optimal (status={self.status!r})")


class QPSolver(abc.ABC):
    """A QP backend: ``solve(P, q, A, b, lb, ub) -> QPSolution`` for the form in this module's docstring."""

    name: str

    @abc.abstractmethod
    def solve(self, P, q, A, b, lb, ub) -> QPSolution:
        """Solve min ½xᵀPx + qᵀx s.t. A x ≥ b, lb ≤ x ≤ ub.

        Bad values come back as a status; only bad shapes (and, for the closed form, a problem
        structure it cannot handle) raise ``ValueError``.
        """

    def reset(self) -> None:
        """Forget every warm-start state, so the next solve is the same as a fresh solver's.

        Stateless backends (closed form, clarabel, qpsolvers) have nothing to forget; a filter's
        reset calls this so that the same seed gives the same trajectory bit for bit.
        """

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


class QPData(NamedTuple):
    """A problem coerced to float64 arrays of consistent shapes, with ``None`` rows/bounds filled in."""

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


class ProblemRejected(Exception):
    """Raised by :func:`check_values` when the data is unusable; carries the status to report."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def as_arrays(P, q, A, b, lb, ub) -> QPData:
    """Coerce to float64 arrays and check shapes (raising ``ValueError`` on a mismatch). No value checks."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 1 or q.shape[0] == 0:
        raise ValueError(f"q must be a non-empty 1-D array, got shape {q.shape}")
    n = q.shape[0]
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (n, n):
        raise ValueError(f"P must have shape ({n}, {n}) to match q, got {P.shape}")
    if A is None:
        if b is not None and np.size(b) != 0:
            raise ValueError("b is given but A is None")
        A = np.zeros((0, n))
        b = np.zeros(0)
    else:
        A = np.asarray(A, dtype=np.float64)
        if A.ndim != 2 or A.shape[1] != n:
            raise ValueError(f"A must have shape (k, {n}), got {A.shape}")
        b = np.zeros(0) if b is None and A.shape[0] == 0 else np.asarray(b, dtype=np.float64)
        if b.shape != (A.shape[0],):
            raise ValueError(f"b must have shape ({A.shape[0]},) to match A, got {b.shape}")
    if lb is None:
        lb = np.full(n, -np.inf)
    else:
        lb = np.asarray(lb, dtype=np.float64)
        if lb.shape != (n,):
            raise ValueError(f"lb must have shape ({n},), got {lb.shape}")
    if ub is None:
        ub = np.full(n, np.inf)
    else:
        ub = np.asarray(ub, dtype=np.float64)
        if ub.shape != (n,):
            raise ValueError(f"ub must have shape ({n},), got {ub.shape}")
    return QPData(P, q, A, b, lb, ub)


SMALL_PROBLEM_ENTRIES = 256
"""Up to this many entries in P and A, value checks run on Python floats (numpy calls on tiny arrays
cost about 0.5 µs each, more than the whole check)."""


def check_values(data: QPData) -> None:
    """Raise :class:`ProblemRejected` unless P, q, A, b are finite and lb ≤ ub is a non-empty box.

    NaN anywhere, lb = +inf or ub = -inf give ``"error"``; lb > ub gives ``"infeasible"``.
    """
    P, q, A, b, lb, ub = data
    if P.size + A.size <= SMALL_PROBLEM_ENTRIES:
        # A finite sum proves every entry finite; only a non-finite one (NaN/inf, or overflow)
        # needs the exact per-array test below.
        total = sum(map(sum, P.tolist())) + sum(q.tolist()) + sum(map(sum, A.tolist())) + sum(b.tolist())
        finite = math.isfinite(total)
        box_ok = box_is_valid(lb.tolist(), ub.tolist())
    else:
        finite = all(math.isfinite(arr.sum()) for arr in (P, q, A, b))
        box_ok = bool((lb <= ub).all()) and lb.max() < np.inf and ub.min() > -np.inf
    if not finite:
        for label, arr in (("P", P), ("q", q), ("A", A), ("b", b)):
            if not np.isfinite(arr).all():
                raise ProblemRejected(ERROR, f"non-finite entries in {label}")
    if not box_ok:
        check_box(lb, ub)


def box_is_valid(lb: list[float], ub: list[float]) -> bool:
    """lb ≤ ub entrywise (False for NaN), with no lb = +inf and no ub = -inf; all loops run in C."""
    return all(map(operator.le, lb, ub)) and math.inf not in lb and -math.inf not in ub


def check_box(lb: np.ndarray, ub: np.ndarray) -> None:
    """Raise :class:`ProblemRejected` unless lb ≤ ub with lb < +inf and ub > -inf everywhere."""
    if np.isnan(lb).any() or np.isnan(ub).any():
        raise ProblemRejected(ERROR, "NaN in lb/ub")
    if (lb == np.inf).any() or (ub == -np.inf).any():
        raise ProblemRejected(ERROR, "lb has +inf or ub has -inf entries")
    bad = lb > ub
    if bad.any():
        i = int(np.argmax(bad))
        raise ProblemRejected(INFEASIBLE, f"empty box: lb[{i}] = {lb[i]} > ub[{i}] = {ub[i]}")


LINEAR_TERM_RATIO_LIMIT = 1e12
"""Iterative backends refuse a q with max|q_i| above this multiple of max|P_ii| (see :func:`check_scale`)."""


def check_scale(data: QPData) -> None:
    """Raise :class:`ProblemRejected` (``"error"``) when q dwarfs P beyond what double precision resolves.

    The unconstrained minimizer −P⁻¹q then lies ~max|q|/max|P_ii| away, and an iterative solver
    forms the constrained answer from differences of numbers that large: above
    ``LINEAR_TERM_RATIO_LIMIT`` fewer than four of the sixteen digits survive, and daqp reports
    feasible problems "infeasible" from 1e15 on (a nominal action of 1e20 did). Such a problem is
    refused with a message saying so instead of a wrong status.
    """
    q_max = max(map(abs, data.q.tolist()))
    p_max = max(abs(float(v)) for v in data.P.diagonal().tolist())
    if q_max > LINEAR_TERM_RATIO_LIMIT * max(p_max, 1e-300):
        raise ProblemRejected(
            ERROR,
            f"max|q| = {q_max:.3g} exceeds {LINEAR_TERM_RATIO_LIMIT:.0e}·max|P_ii| = {LINEAR_TERM_RATIO_LIMIT * p_max:.3g}: "
            "beyond what a double-precision solve resolves (is the nominal input absurdly large?)",
        )


class ArrayQPSolver(QPSolver):
    """Base for backends that work on validated numpy data: handles coercion, value and scale checks, and timing."""

    def solve(self, P, q, A, b, lb, ub) -> QPSolution:
        start = perf_counter()
        data = as_arrays(P, q, A, b, lb, ub)
        try:
            check_values(data)
            check_scale(data)
        except ProblemRejected as rejected:
            return QPSolution(None, rejected.status, self.name, perf_counter() - start, rejected.message)
        x, status, message = self._solve_data(data)
        return QPSolution(x, status, self.name, perf_counter() - start, message)

    def solve_trusted(self, data: QPData) -> QPSolution:
        """:meth:`solve` of data the caller has already checked: float64 arrays of consistent shapes,
        finite P, q, A, b, a valid box and q within :func:`check_scale` (the filter's float step,
        :mod:`wrappers.float_step`, checks them on floats). The same backend call as :meth:`solve`,
        so a warm-started backend's history does not depend on which of the two a caller used."""
        start = perf_counter()
        x, status, message = self._solve_data(data)
        return QPSolution(x, status, self.name, perf_counter() - start, message)

    def solve_trusted_untimed(self, data: QPData) -> tuple[np.ndarray | None, str, str]:
        """:meth:`solve_trusted` without its timer and solution object: (x or None, status, message) —
        the same backend call, for a caller that builds its own report (the fused float step)."""
        return self._solve_data(data)

    @abc.abstractmethod
    def _solve_data(self, data: QPData) -> tuple[np.ndarray | None, str, str]:
        """Solve validated data; return (x or None, status, message), x only when status is optimal."""
