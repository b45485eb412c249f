"""numba functions driving DAQP's C solver through one ``uint64`` state array (see :mod:`wrappers.qp.daqp_native`).

Importing this module registers DAQP's C symbols with LLVM first (``daqp_native.external_functions``),
so numba's disk cache can load the machine code (symbols are bound by name, as
:mod:`safe_envs.native`'s ``pow``). It raises ImportError where the gate of ``daqp_native`` fails.

State layout (daqp 0.11.0, x86-64, double precision; docs/intersection.md §Performance):
words [0, 41) the ``DAQPWorkspace`` (328 bytes, its ``sense`` pointer at byte 64), [41, 51) the
``DAQPProblem`` (int n, m, ms; pointers H@16 f@24 A@32 bupper@40 blower@48 sense@56), [51, 59) the
``DAQPResult`` (x@0 lam@8 fval@16 exitflag@32 iter@36), word 59 the setup time.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from wrappers.qp.daqp_native import STATE_WORDS, UPDATE_F_A_BLOWER, external_functions, monotonic_clock

_ext = external_functions()
if isinstance(_ext, str):
    raise ImportError(_ext)
_update_ldp, _solve, _setup_main, _allocate_settings, _free_workspace, _free_ldp = _ext
_clock = monotonic_clock()
#: why :func:`monotonic_ns` is None (the clock perf_counter reads is not clock_gettime's), or None
CLOCK_UNAVAILABLE = _clock if isinstance(_clock, str) else None

_WS, _QP, _RES, _SETUP_TIME = 0, 41, 51, 59
_WS_SENSE = 8  # word of DAQPWorkspace.sense (byte 64)
assert STATE_WORDS == 60


@njit("void(uint64[::1])", cache=True)
def release(s):
    """Free what DAQP allocated in the workspace (if anything) and zero it (``Model``'s deallocation)."""
    if s[_WS:_QP].any():
        base = s.ctypes.data
        _free_workspace(base)
        _free_ldp(base)
        s[_WS:_QP] = 0


@njit("void(uint64[::1], float64[:, ::1], float64[::1], float64[:, ::1], float64[::1], float64[::1], float64[::1], float64[::1])", cache=True)
def bind(s, H, f, A, bupper, blower, x, lam):
    """Point the problem struct at H, f, A and the bounds, the result struct at x and lam."""
    qi = s[_QP : _QP + 10].view(np.int32)
    qi[0] = H.shape[0]
    qi[1] = bupper.shape[0]
    qi[2] = bupper.shape[0] - A.shape[0]
    s[_QP + 2] = H.ctypes.data
    s[_QP + 3] = f.ctypes.data
    s[_QP + 4] = A.ctypes.data
    s[_QP + 5] = bupper.ctypes.data
    s[_QP + 6] = blower.ctypes.data
    s[_RES] = x.ctypes.data
    s[_RES + 1] = lam.ctypes.data


@njit("UniTuple(float64, 3)(uint64[::1], int32[::1], int64, int32)", cache=True)
def run_bound(s, sense0, mode, mask):
    """One ``daqp.Model`` call sequence on the arrays the state points at (:func:`bind`): ``mode``
    0 = setup then solve (``Model.setup`` + ``solve``), 1 = warm update then solve
    (``update(..., sense=None)`` after a solve: the workspace's own working set), 2 = cold update then
    solve (``sense`` = zeros); ``mask`` is the update mask ``Model.update`` sends for the arrays it is
    given (``daqp_native.UPDATE_ALL``, ``UPDATE_F_A_BLOWER``). Returns (setup/update flag, exit flag, objective); exit flag and
    objective are 0.0 where the setup/update failed (the workspace is then released, as the backend
    drops its model). daqp writes x into the bound x."""
    base = s.ctypes.data
    qp = base + 8 * _QP
    if mode == 0:
        release(s)
        _allocate_settings(base)
        sense0[:] = 0
        s[_QP + 7] = sense0.ctypes.data
        flag = _setup_main(qp, base, base + 8 * _SETUP_TIME, 0)
    else:
        if mode == 2:
            sense0[:] = 0
            s[_QP + 7] = sense0.ctypes.data
        else:
            s[_QP + 7] = s[_WS + _WS_SENSE]
        flag = _update_ldp(mask, base, qp)
    if flag < 0:
        release(s)
        return float(flag), 0.0, 0.0
    # Model.solve hands daqp a fresh, zeroed DAQPResult each call (an infeasible solve leaves fval 0)
    s[_RES + 2 : _RES + 8] = 0
    _solve(base + 8 * _RES, base)
    exitflag = s[_RES + 4 : _RES + 5].view(np.int32)[0]
    fval = s[_RES + 2 : _RES + 3].view(np.float64)[0]
    return float(flag), float(exitflag), fval


@njit("UniTuple(float64, 3)(uint64[::1], int32[::1])", cache=True)
def solve_persistent(s, sense0):
    """The compiled filter step's solve (``wrappers.compiled_step``): ``Model.setup`` + ``solve`` when
    no workspace is live (the first call, or after a failure), else ``Model.update(f=, A=, blower=)``
    (its mask :data:`~wrappers.qp.daqp_native.UPDATE_F_A_BLOWER`, the working set of the last solve) +
    ``solve``; a failed setup, update or solve (exit flag ≠ 1, or a non-finite objective) releases the
    workspace, as the step drops its model. Returns :func:`run_bound`'s triple."""
    mode = 1 if s[_WS:_QP].any() else 0
    flag, exitflag, fval = run_bound(s, sense0, mode, UPDATE_F_A_BLOWER)
    if flag >= 0 and (exitflag != 1.0 or not np.isfinite(fval)):
        release(s)
    return flag, exitflag, fval


monotonic_ns = None
if CLOCK_UNAVAILABLE is None:
    _clock_gettime, _CLOCK_ID = _clock

    @njit("int64()", cache=True)
    def monotonic_ns():
        """The clock ``time.perf_counter`` reads (``clock_gettime(CLOCK_MONOTONIC)`` on Linux), in ns:
        what a kernel times its solve with (``daqp_native.monotonic_clock``)."""
        timespec = np.zeros(2, dtype=np.int64)
        _clock_gettime(_CLOCK_ID, timespec.ctypes.data)
        return timespec[0] * 1000000000 + timespec[1]
