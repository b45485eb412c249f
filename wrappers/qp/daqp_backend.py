"""DAQP backend: one persistent DAQP workspace (the fastest exact solver per docs/sources.md §Q1),
driven through DAQP's C API where :mod:`wrappers.qp.daqp_native` allows it, else a ``daqp.Model``
(the same C calls, bit-identical results).

DAQP solves min ½xᵀHx + fᵀx s.t. blower ≤ [x; A x] ≤ bupper, so our A x ≥ b rows become
blower = [lb; b], bupper = [ub; +inf]. The model is set up on the first call and whenever (n, k)
changes; otherwise ``update`` + ``solve`` reuse its workspace and warm-start from the previous
active set (cold-started when the pattern of infinite bounds changes, see ``_solve_data``). Any
failure discards the model so the next call starts from a clean ``setup``.

Exit flags (DAQP's constants.h): 1 optimal; 2 "soft optimal", i.e. optimal only after violating a
soft constraint (we declare none, so it would mean a violated row); -1 infeasible; -2 cycling;
-3 unbounded; -4 iteration limit; -5 nonconvex; -6 overdetermined initial active set; -7 time
limit. Only 1 is a certified solution: status "optimal" for 1, "infeasible" for -1, "error" for
anything else.
"""

from __future__ import annotations

import functools
import math

import daqp
import numpy as np

from wrappers.qp import daqp_native
from wrappers.qp.problem import ERROR, INFEASIBLE, OPTIMAL, ArrayQPSolver, QPData

_EXIT_OPTIMAL = 1
_EXIT_INFEASIBLE = -1
_EXIT_MESSAGES = {
    2: "soft optimal (a constraint is violated)",
    -1: "infeasible",
    -2: "cycling detected",
    -3: "unbounded",
    -4: "iteration limit reached",
    -5: "nonconvex problem (P not positive definite)",
    -6: "overdetermined initial active set",
    -7: "time limit reached",
}


@functools.cache
def daqp_setting_names() -> frozenset[str]:
    """The settings keys this daqp build accepts (``daqp.Model.settings`` silently ignores others)."""
    return frozenset(daqp.Model().settings)


def infinite_bound_pattern(lb: np.ndarray, ub: np.ndarray) -> bytes:
    """Which entries of the box are infinite, as bytes: a change of it cold-starts the model (see
    ``DaqpSolver.solve_with_bound_pattern``)."""
    return np.isinf(lb).tobytes() + np.isinf(ub).tobytes()


def _describe(exitflag: int) -> str:
    return f"daqp exitflag {exitflag}: {_EXIT_MESSAGES.get(exitflag, 'unknown')}"


class DaqpSolver(ArrayQPSolver):
    """QP solver backed by one reusable DAQP workspace; keyword options are daqp settings.

    The workspace is a :class:`~wrappers.qp.daqp_native.DaqpState` driven through DAQP's C API where
    :func:`wrappers.qp.daqp_native.unavailable` allows it, the solver has default settings and the
    QP has rows; else a ``daqp.Model``. Both make the same C calls, so results are identical bit for
    bit; the C path only skips ≈ 10 µs of Python per solve. Every solve of one solver (the general
    path's, the fused step's CPython and native calls) goes through this one workspace, so there is
    one warm-start history per filter. ``native`` is None while the C path is used, else why not.

    ``setups`` counts how many times a model was (re)built, for diagnostics and tests.
    """

    name = "daqp"

    def __init__(self, **settings: float) -> None:
        unknown = set(settings) - daqp_setting_names()
        if unknown:
            raise ValueError(f"unknown daqp settings {sorted(unknown)}; valid: {sorted(daqp_setting_names())}")
        self.settings = dict(settings)
        self.setups = 0
        self.native: str | None = "not decided: checked at the first setup"
        #: the live workspace (a warm start for the next call), or None: the next call sets one up
        self._model: daqp.Model | daqp_native.DaqpState | None = None
        #: the C workspace, reused across setups of the same (n, k)
        self._state: daqp_native.DaqpState | None = None
        self._dims: tuple[int, int] = (-1, -1)
        self._infinite_bounds = b""
        # daqp's bound vectors [ub; +inf] and [lb; b], rewritten in place each call (cheaper than
        # concatenating). The model keeps references to them, which is safe because every solve is
        # preceded by an update that re-reads them.
        self._bupper = np.empty(0)
        self._blower = np.empty(0)

    def reset(self) -> None:
        """Drop the native model: the next solve sets up a fresh one (no warm start from before)."""
        self._model = None
        self._state = None
        self._dims = (-1, -1)
        self._infinite_bounds = b""
        self._bupper = np.empty(0)
        self._blower = np.empty(0)

    def __getstate__(self) -> dict:
        # a native daqp.Model or C workspace cannot be pickled; a copy rebuilds one on its first
        # solve, which cold-starts it — equal to this solver's next result after reset()
        state = self.__dict__.copy()
        state.update(_model=None, _state=None, _dims=(-1, -1), _infinite_bounds=b"", _bupper=np.empty(0), _blower=np.empty(0))
        return state

    def _solve_data(self, data: QPData) -> tuple[np.ndarray | None, str, str]:
        return self.solve_with_bound_pattern(data, infinite_bound_pattern(data.lb, data.ub))

    def solve_with_bound_pattern(self, data: QPData, infinite_bounds: bytes) -> tuple[np.ndarray | None, str, str]:
        """:meth:`solve_trusted_untimed` for a caller that knows ``infinite_bound_pattern(data.lb, data.ub)``
        already (a box fixed at build, as the fused float step's): the same backend call, without
        recomputing the pattern (≈ 2.5 µs of numpy calls per solve)."""
        k, n = data.A.shape
        model = self._model
        fresh = model is None or self._dims != (n, k)
        if fresh:
            self._bupper = np.full(n + k, np.inf)
            self._blower = np.empty(n + k)
        bupper = self._bupper
        blower = self._blower
        bupper[:n] = data.ub
        blower[:n] = data.lb
        blower[n:] = data.b

        if fresh:
            model = self._c_state(n, k) or self._new_model()
        c_path = isinstance(model, daqp_native.DaqpState)
        if c_path:
            mode = daqp_native.SETUP if fresh else (daqp_native.WARM if infinite_bounds == self._infinite_bounds else daqp_native.COLD)
            flag, exitflag, fval = model.run(mode, _float_c(data.P), _float_c(data.q), _float_c(data.A), bupper, blower)
        elif fresh:
            flag, _ = model.setup(data.P, data.q, data.A, bupper, blower)
        else:
            # daqp 0.11 warm-starts from the previous working set; if a bound in it has since become
            # infinite, solve() reports exitflag 1 with NaN or wrong x, or a false infeasibility
            # (seen in thousands of random sequences). A cold start (all constraints inactive)
            # whenever the pattern of infinite bounds changes avoids that.
            # (A new zero array each time, in case daqp writes its working set into the one it is given.)
            sense = None if infinite_bounds == self._infinite_bounds else np.zeros(n + k, dtype=np.intc)
            # daqp rejects an empty A in update (buffer index error); with no rows there is none to update.
            flag = model.update(H=data.P, f=data.q, A=data.A if k else None, bupper=bupper, blower=blower, sense=sense)
        if fresh:
            self.setups += 1
            self._dims = (n, k)
        self._infinite_bounds = infinite_bounds
        if flag < 0:
            return self._setup_failed(flag)
        self._model = model
        if c_path:  # run() solved too: x is in the workspace's array
            return self._solved(model.x.copy(), fval, exitflag)
        x, fval, exitflag, _ = model.solve()
        return self._solved(x, fval, exitflag)

    def _new_model(self) -> daqp.Model:
        """A ``daqp.Model`` with this solver's settings (set up by the caller)."""
        model = daqp.Model()
        if self.settings:
            model.settings = self.settings
        return model

    def _c_state(self, n: int, k: int) -> daqp_native.DaqpState | None:
        """The C workspace this setup goes through (reused for the same n, k), or None for a
        ``daqp.Model`` (class docstring); sets :attr:`native`."""
        if self.settings:
            self.native = "non-default daqp settings (the C path runs daqp's defaults only)"
        elif k == 0:
            self.native = "no rows (daqp.Model's update without A)"
        else:
            self.native = daqp_native.unavailable()
        if self.native is not None:
            self._state = None
            return None
        if self._state is None or self._state.x.shape[0] != n or self._state.sense0.shape[0] != n + k:
            self._state = daqp_native.DaqpState(n, k)
        return self._state

    def _setup_failed(self, flag: int) -> tuple[None, str, str]:
        # A failed setup/update leaves a model whose solve() can report success with NaN x.
        self._model = None
        return (None, *daqp_failure(flag, 0, 0.0))

    def _solved(self, x: np.ndarray, fval: float, exitflag: int) -> tuple[np.ndarray | None, str, str]:
        if exitflag == _EXIT_OPTIMAL and math.isfinite(fval):
            return x, OPTIMAL, ""
        # Recreate the model next time: its working set after a failure is not a useful warm start.
        self._model = None
        return (None, *daqp_failure(0, exitflag, fval))


def daqp_failure(flag: int, exitflag: int, fval: float) -> tuple[str, str]:
    """(status, message) of a DAQP call that did not certify an optimum: a failed setup/update
    (``flag`` < 0), else a solve whose exit flag is not optimal or whose objective is not finite.
    Every DAQP path reports its failures through this (:class:`DaqpSolver`, the compiled filter step)."""
    if flag < 0:
        # setup/update return -1 when a row is infeasible on its own (a zero row a = 0 with b > 0):
        # that is a certified infeasibility, not a solver error
        return (INFEASIBLE if flag == _EXIT_INFEASIBLE else ERROR), f"daqp setup/update: {_describe(flag)}"
    if exitflag == _EXIT_OPTIMAL:
        return ERROR, f"daqp reported optimal with a non-finite objective ({fval})"
    return (INFEASIBLE if exitflag == _EXIT_INFEASIBLE else ERROR), _describe(exitflag)


def _float_c(array: np.ndarray) -> np.ndarray:
    """``array`` as C-contiguous float64 (itself when it is one), as ``daqp.Model`` converts its inputs."""
    return np.ascontiguousarray(array, dtype=np.float64)
