"""DAQP's C solver called without ``daqp.Model``'s Python layer (issue 17).

daqp 0.11.0 is one Cython extension with DAQP's C compiled in, and it exports the C API
(``setup_daqp_main``, ``daqp_update_ldp``, ``daqp_solve``, ``allocate_daqp_settings``,
``free_daqp_workspace``, ``free_daqp_ldp``). :class:`DaqpState` owns a DAQP workspace, problem and
result in one numpy ``uint64`` array and drives them from numba functions (:mod:`wrappers.qp._daqp_kernels`)
by the same call sequence ``daqp.Model.setup`` / ``update`` / ``solve`` make, so its results are
``daqp.Model``'s bit for bit (x, objective, flags; tests/test_daqp_native.py) in ≈ 1–3 µs instead
of ≈ 11 µs of Python around the C call.

The struct layout is daqp 0.11.0's, so the path is gated (:func:`unavailable`): numba present and
native kernels on (:func:`safe_envs.native.native_unavailable`), daqp's version exactly
:data:`DAQP_VERSION`, the symbols exported by the loaded extension, and a first-use self-test — a
short warm-started sequence of small QPs (optimal, infeasible, a failing update, a cold start)
solved bit for bit as ``daqp.Model`` solves it. Where the gate fails :class:`~wrappers.qp.daqp_backend.DaqpSolver`
keeps ``daqp.Model`` and says why in ``native``.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import weakref
from functools import lru_cache

import numpy as np

DAQP_VERSION = "0.11.0"
"""The daqp release whose struct layout :mod:`wrappers.qp._daqp_kernels` is written for."""

SYMBOLS = ("daqp_update_ldp", "daqp_solve", "setup_daqp_main", "allocate_daqp_settings", "free_daqp_workspace", "free_daqp_ldp")
"""DAQP's C functions the kernels call, registered with LLVM as ``safe_envs_<name>``."""

STATE_WORDS = 60
"""64-bit words of a :class:`DaqpState`'s array: workspace 41, problem 10, result 8, setup time 1."""

#: what DaqpState.run is asked to do (wrappers.qp._daqp_kernels.run_bound's ``mode``)
SETUP, WARM, COLD = 0, 1, 2

UPDATE_ALL = 31
"""The update mask ``daqp.Model.update`` sends for H, f, A and both bounds (UPDATE_Rinv | UPDATE_M |
UPDATE_v | UPDATE_d | UPDATE_sense: without a ``sense`` it re-sends the workspace's own)."""
UPDATE_F_A_BLOWER = 30
"""The mask of ``daqp.Model.update(f=, A=, blower=)`` (UPDATE_M | UPDATE_v | UPDATE_d | UPDATE_sense):
the compiled filter step's update, whose P and upper bounds never change."""


def _daqp_version() -> str:
    return importlib.metadata.version("daqp")


@lru_cache(maxsize=1)
def external_functions() -> tuple | str:
    """numba ExternalFunctions of :data:`SYMBOLS` (in that order), their addresses registered with
    LLVM, or why not (numba missing, another daqp version, a symbol not exported)."""
    try:
        from numba import types
    except ImportError as missing:
        return f"numba is not installed ({missing})"
    version = _daqp_version()
    if version != DAQP_VERSION:
        return f"daqp {version} is installed; the C path is written for daqp {DAQP_VERSION}'s struct layout"
    import daqp

    from safe_envs.native import external_function

    lib = ctypes.CDLL(daqp.__file__)  # the already loaded extension's handle
    missing = [name for name in SYMBOLS if not hasattr(lib, name)]
    if missing:
        return f"the daqp extension does not export {', '.join(missing)}"
    p = types.intp  # pointers as integers (the same register class as void* on x86-64)
    signatures = (
        types.int32(types.int32, p, p),
        types.void(p, p),
        types.int32(p, p, p, types.int32),
        types.void(p),
        types.void(p),
        types.void(p),
    )
    return tuple(external_function(f"safe_envs_{name}", getattr(lib, name), sig) for name, sig in zip(SYMBOLS, signatures))


@lru_cache(maxsize=1)
def monotonic_clock() -> tuple | str:
    """(``clock_gettime`` of the C library as a numba ExternalFunction, the clock id) of the clock
    ``time.perf_counter`` reads, or why a kernel cannot read it (a platform where perf_counter is not
    ``clock_gettime(CLOCK_MONOTONIC)``, numba missing): a kernel that solves times its solve with it,
    as the CPython step times the solve with perf_counter."""
    import time

    if time.get_clock_info("perf_counter").implementation != "clock_gettime(CLOCK_MONOTONIC)":
        return f"perf_counter is {time.get_clock_info('perf_counter').implementation}, not clock_gettime(CLOCK_MONOTONIC)"
    try:
        from numba import types
    except ImportError as missing:
        return f"numba is not installed ({missing})"
    from safe_envs.native import external_function

    libc = ctypes.CDLL(None)  # the process's C library, which CPython's time module calls
    clock = external_function("safe_envs_clock_gettime", libc.clock_gettime, types.int32(types.int32, types.intp))
    return clock, time.CLOCK_MONOTONIC


def _kernels():
    """The numba functions (imported after the symbols are registered), or why not."""
    found = external_functions()
    if isinstance(found, str):
        return found
    try:
        from wrappers.qp import _daqp_kernels
    except ImportError as failed:
        return str(failed)
    except Exception as failed:  # numba's compile and cache errors have no common public base
        return f"the DAQP kernels could not be compiled ({type(failed).__name__}: {str(failed).strip()[:200]})"
    return _daqp_kernels


def _free(state: np.ndarray) -> None:
    kernels = _kernels()
    if not isinstance(kernels, str):
        kernels.release(state)


class DaqpState:
    """One DAQP workspace driven through the C API: ``run`` = ``daqp.Model``'s setup+solve (``SETUP``),
    update(sense=None)+solve (``WARM``) or update(sense=zeros)+solve (``COLD``) on arrays of fixed
    size n, m = n + k. Not picklable (raw pointers); freed when collected. One per solver, not
    thread-safe. Only default daqp settings (the solver keeps ``daqp.Model`` otherwise)."""

    def __init__(self, n: int, k: int) -> None:
        self._kernels = _kernels()
        if isinstance(self._kernels, str):
            raise RuntimeError(self._kernels)
        self.state = np.zeros(STATE_WORDS, dtype=np.uint64)
        self.sense0 = np.zeros(n + k, dtype=np.intc)
        self.x = np.zeros(n)
        self.lam = np.zeros(n + k)
        #: the arrays the problem struct points at, kept alive until the next call (as Model's memoryviews)
        self._held: tuple = ()
        self._finalizer = weakref.finalize(self, _free, self.state)

    def run(self, mode: int, H, f, A, bupper, blower, mask: int = UPDATE_ALL) -> tuple[int, int, float]:
        """(setup/update flag, exit flag, objective) of one call; x is in :attr:`x`. Arrays must be
        C-contiguous float64 of this state's sizes (the caller's contract; numba checks dtype and
        layout). The same array objects as last call (a caller's persistent buffers) are not bound
        again: numba's unboxing of five arrays costs more than the solve. ``mask``: the update mask
        of the ``Model.update`` call this replaces (:data:`UPDATE_ALL`, :data:`UPDATE_F_A_BLOWER`)."""
        self.bind(H, f, A, bupper, blower)
        flag, exitflag, fval = self._kernels.run_bound(self.state, self.sense0, mode, mask)
        return int(flag), int(exitflag), fval

    def bind(self, H, f, A, bupper, blower) -> None:
        """Point the workspace's problem at these arrays (kept alive here) unless it points at them."""
        held = self._held
        if not (held and H is held[0] and f is held[1] and A is held[2] and bupper is held[3] and blower is held[4]):
            self._held = (H, f, A, bupper, blower)
            self._kernels.bind(self.state, H, f, A, bupper, blower, self.x, self.lam)

    def solve_persistent(self) -> tuple[float, float, float]:
        """:func:`wrappers.qp._daqp_kernels.solve_persistent` on the bound arrays (:meth:`bind`): the
        compiled filter step's setup-or-update and solve, which a native step's kernel also calls."""
        return self._kernels.solve_persistent(self.state, self.sense0)

    def release(self) -> None:
        """Free the workspace (``daqp.Model`` dropped): the next :meth:`solve_persistent` sets up again."""
        self._kernels.release(self.state)

    def __reduce__(self):
        # raw pointers into this process's memory: a copy would free them twice (DaqpSolver drops
        # its state when copied instead)
        raise TypeError("a DaqpState holds pointers into this process's memory and cannot be copied")


def _model_sequence(problems, use_c: bool) -> list[tuple]:
    """The backend's call sequence on ``problems`` (list of (mode, H, f, A, bupper, blower)) through
    ``daqp.Model`` or :class:`DaqpState`: per call (flag, exit flag, objective bytes, x bytes)."""
    import daqp

    out = []
    model = None
    state = DaqpState(problems[0][1].shape[0], problems[0][3].shape[0]) if use_c else None
    for mode, H, f, A, bu, bl in problems:
        if use_c:
            flag, exitflag, fval = state.run(mode if model is not None or mode == SETUP else SETUP, H, f, A, bu, bl)
            model = None if flag < 0 or exitflag != 1 else True
            out.append((flag, exitflag, np.float64(fval).tobytes(), state.x.tobytes() if flag >= 0 else b""))
            continue
        if model is None or mode == SETUP:
            model = daqp.Model()
            flag, _ = model.setup(H, f, A, bu, bl)
        else:
            sense = None if mode == WARM else np.zeros(bu.shape[0], dtype=np.intc)
            flag = model.update(H=H, f=f, A=A, bupper=bu, blower=bl, sense=sense)
        if flag < 0:
            model = None
            out.append((flag, 0, np.float64(0.0).tobytes(), b""))
            continue
        x, fval, exitflag, _ = model.solve()
        if exitflag != 1:
            model = None
        out.append((flag, exitflag, np.float64(fval).tobytes(), np.asarray(x).tobytes()))
    return out


def self_test_problems() -> list[tuple]:
    """A fixed warm-started sequence (n = 2, k = 3): optimal steps, a cold start, an infeasible step,
    a failing update (a zero row with b > 0) and the setups after them."""
    H = np.diag([2.0, 3.0])
    ub = np.array([4.0, 4.0])
    lb = -ub
    problems = []
    rows = [
        ([[1.0, 0.5], [-0.3, 1.0], [0.2, -1.0]], [0.5, 0.2, -3.0], SETUP),
        ([[1.0, 0.6], [-0.3, 1.1], [0.2, -1.0]], [0.7, 0.1, -3.0], WARM),
        ([[1.1, 0.6], [-0.2, 1.0], [0.1, -1.0]], [1.5, 0.3, -2.0], COLD),
        ([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]], [3.0, 3.0, 0.0], WARM),  # x0 ≥ 3 and x0 ≤ −3: infeasible
        ([[1.0, 0.5], [-0.3, 1.0], [0.2, -1.0]], [0.5, 0.2, -3.0], SETUP),
        ([[1.0, 0.5], [0.0, 0.0], [0.2, -1.0]], [0.5, 1.0, -3.0], WARM),  # zero row with b > 0: update fails
        ([[1.0, 0.4], [-0.3, 1.2], [0.2, -1.0]], [0.9, 0.4, -1.0], SETUP),
        ([[1.0, 0.4], [-0.3, 1.2], [0.3, -1.0]], [1.9, 0.8, -1.0], WARM),
    ]
    for A, b, mode in rows:
        f = np.array([-1.0, 0.5])
        A = np.ascontiguousarray(A)
        problems.append((mode, H, f, A, np.concatenate([ub, np.full(3, np.inf)]), np.concatenate([lb, b])))
    return problems


def unavailable() -> str | None:
    """Why the C path is not used (module docstring), or None when it is. ``SAFE_ENVS_NATIVE`` is read
    at each call; the rest is checked once per process."""
    from safe_envs.native import native_unavailable

    return native_unavailable() or _gate()


@lru_cache(maxsize=1)
def _gate() -> str | None:
    kernels = _kernels()
    if isinstance(kernels, str):
        return kernels
    problems = self_test_problems()
    expected, got = _model_sequence(problems, use_c=False), _model_sequence(problems, use_c=True)
    if expected != got:
        first = next(i for i, (a, b) in enumerate(zip(expected, got)) if a != b)
        return f"the C path's self-test differs from daqp.Model at call {first}: {got[first]} != {expected[first]}"
    return None


__all__ = [
    "COLD", "DAQP_VERSION", "SETUP", "STATE_WORDS", "SYMBOLS", "UPDATE_ALL", "UPDATE_F_A_BLOWER", "WARM", "DaqpState", "external_functions",
    "monotonic_clock", "unavailable",
]
