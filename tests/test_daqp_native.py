"""DAQP's C solver driven without ``daqp.Model`` (wrappers/qp/daqp_native.py, issue 17).

The C path must give ``daqp.Model``'s results bit for bit: compared here over random warm-started
sequences through :class:`DaqpSolver` (feasible, infeasible, failing updates, cold starts on a changed
pattern of infinite bounds, new dimensions), against a solver forced onto ``daqp.Model``; the gate
(another daqp version, ``SAFE_ENVS_NATIVE=0``, non-default settings) keeps ``daqp.Model``; copies drop
the workspace; the intersection's filters solve through it.
"""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.native import NATIVE_ENV
from wrappers import make_filter
from wrappers.filter import find_filter
from wrappers.qp import daqp_native
from wrappers.qp.daqp_backend import DaqpSolver, infinite_bound_pattern
from wrappers.qp.problem import QPData

pytest.importorskip("numba")


@pytest.fixture(scope="module", autouse=True)
def c_path():
    reason = daqp_native.unavailable()
    if reason is not None and "0.11.0" in reason:
        pytest.skip(reason)
    assert reason is None, reason


def _model_solver(monkeypatch: pytest.MonkeyPatch) -> DaqpSolver:
    """A solver whose setups take daqp.Model (the gate reports a reason)."""
    monkeypatch.setattr(daqp_native, "unavailable", lambda: "forced daqp.Model (test)")
    return DaqpSolver()


def _sequence(rng: np.random.Generator, steps: int):
    """A warm-started sequence of QPs sharing (n, k) with drifting data: ~10 % pushed infeasible,
    ~4 % with a zero row and b > 0 (the update fails), ~8 % with another pattern of infinite bounds
    (a cold start)."""
    n, k = int(rng.integers(2, 5)), int(rng.integers(1, 7))
    P = np.diag(rng.uniform(0.5, 3.0, n))
    A = rng.normal(size=(k, n))
    b = rng.normal(size=k) - 1.0
    ub = rng.uniform(1.0, 5.0, n)
    lb = -rng.uniform(1.0, 5.0, n)
    for _ in range(steps):
        A = A + 0.1 * rng.normal(size=(k, n))
        b = b + 0.2 * rng.normal(size=k)
        q = rng.normal(size=n)
        b_step = b.copy()
        A_step = A.copy()
        draw = rng.uniform()
        if draw < 0.10:
            b_step += 20.0
        elif draw < 0.14:
            A_step[int(rng.integers(k))] = 0.0
            b_step[:] = np.abs(b_step) + 0.5
        lb_step, ub_step = lb.copy(), ub.copy()
        if rng.uniform() < 0.08:
            ub_step[int(rng.integers(n))] = np.inf
        yield QPData(P, q, A_step, b_step, lb_step, ub_step)


def _answer(solver: DaqpSolver, data: QPData) -> tuple:
    x, status, message = solver.solve_with_bound_pattern(data, infinite_bound_pattern(data.lb, data.ub))
    return (None if x is None else x.tobytes(), status, message)


def test_self_test_passes_and_the_solver_takes_the_c_path():
    solver = DaqpSolver()
    sol = solver.solve(np.eye(2), np.array([1.0, -1.0]), np.array([[1.0, 1.0]]), np.array([0.5]), -np.ones(2), np.ones(2))
    assert sol.status == "optimal" and solver.native is None and isinstance(solver._model, daqp_native.DaqpState)


def test_c_path_equals_daqp_model_bit_for_bit_on_random_sequences(monkeypatch):
    rng = np.random.default_rng(2026)
    c_solver = DaqpSolver()
    statuses = []
    with monkeypatch.context() as m:
        model_solver = _model_solver(m)
        sequences = [list(_sequence(rng, 25)) for _ in range(120)]
        expected = [[_answer(model_solver, d) for d in seq] for seq in sequences]
        assert model_solver.native == "forced daqp.Model (test)"
    for seq, want in zip(sequences, expected):
        got = [_answer(c_solver, d) for d in seq]
        assert got == want
        statuses += [g[1] for g in got]
        assert c_solver.native is None
    assert model_solver.setups == c_solver.setups
    # every branch ran: optimal, infeasible solves, failed updates (certified infeasible rows)
    assert statuses.count("optimal") > 1000 and statuses.count("infeasible") > 200
    assert any(m.startswith("daqp setup/update") for seq, want in zip(sequences, expected) for _, _, m in want)


def test_a_copy_drops_the_workspace_and_equals_the_solver_after_reset():
    rng = np.random.default_rng(4)
    seq = list(_sequence(rng, 12))
    solver = DaqpSolver()
    for d in seq[:6]:
        _answer(solver, d)
    with pytest.raises(TypeError, match="cannot be copied"):
        copy.deepcopy(solver._state)
    for clone in (copy.deepcopy(solver), pickle.loads(pickle.dumps(solver))):
        assert clone._model is None and clone._state is None
        solver.reset()
        assert [_answer(clone, d) for d in seq[6:]] == [_answer(solver, d) for d in seq[6:]]


def test_another_daqp_version_or_a_missing_symbol_keeps_daqp_model(monkeypatch):
    monkeypatch.setattr(daqp_native, "_daqp_version", lambda: "0.12.0")
    reason = daqp_native.external_functions.__wrapped__()
    assert "daqp 0.12.0 is installed" in reason
    monkeypatch.setattr(daqp_native, "SYMBOLS", daqp_native.SYMBOLS + ("no_such_daqp_symbol",))
    monkeypatch.setattr(daqp_native, "_daqp_version", lambda: daqp_native.DAQP_VERSION)
    assert "does not export no_such_daqp_symbol" in daqp_native.external_functions.__wrapped__()


@pytest.mark.parametrize("why", ["env", "settings"])
def test_native_off_or_settings_keep_daqp_model_with_the_same_results(monkeypatch, why):
    rng = np.random.default_rng(9)
    seq = list(_sequence(rng, 20))
    want = [_answer(DaqpSolver(), d) for d in [seq[0]]]
    if why == "env":
        monkeypatch.setenv(NATIVE_ENV, "0")
        solver = DaqpSolver()
        expected_reason = "turned off"
    else:
        solver = DaqpSolver(iter_limit=1000)  # daqp's default, but a setting given: daqp.Model
        expected_reason = "non-default daqp settings"
    got = [_answer(solver, d) for d in [seq[0]]]
    assert expected_reason in solver.native and solver._state is None
    assert not isinstance(solver._model, daqp_native.DaqpState)
    assert got == want


def test_the_gate_self_test_rejects_a_differing_c_path(monkeypatch):
    """A C path that answered differently from daqp.Model (here: a corrupted objective) is refused."""
    real = daqp_native._model_sequence

    def corrupted(problems, use_c):
        out = real(problems, use_c)
        return [(f, e, b"\x00" * 8 if use_c else v, x) for f, e, v, x in out] if use_c else out

    monkeypatch.setattr(daqp_native, "_model_sequence", corrupted)
    reason = daqp_native._gate.__wrapped__()
    assert reason is not None and "self-test differs from daqp.Model" in reason


def test_the_intersection_filters_solve_through_the_c_workspace():
    """The fused step (CPython and native) and the general path's fallback share the filter's one
    solver, so one warm-start history: its workspace is the C one."""
    env = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True, n_vehicles=2), "rff-cbf", record_timing=False)
    env.reset(seed=3)
    for _ in range(5):
        env.step(env.action_space.sample() * 0.0)
    filt = find_filter(env)
    fused_solver = filt.float_step.fused.python_step.__globals__["solve_data"].__self__
    assert fused_solver is filt.solver.daqp  # the "auto" solver's daqp backend: one workspace
    assert fused_solver.native is None and isinstance(fused_solver._state, daqp_native.DaqpState)
    assert fused_solver.setups >= 1


def _persistent_model_answers(problems) -> list[tuple]:
    """The compiled filter step's calls on a daqp.Model: setup when none is live, else
    update(f=, A=, blower=); a failed setup, update or solve drops it."""
    import daqp

    model, out = None, []
    for H, f, A, bupper, blower in problems:
        if model is None:
            model = daqp.Model()
            flag, _ = model.setup(H, f, A, bupper, blower)
        else:
            flag = model.update(f=f, A=A, blower=blower)
        if flag < 0:
            model = None
            out.append((flag, None))
            continue
        x, fval, exitflag, _ = model.solve()
        if exitflag != 1 or not np.isfinite(fval):
            model = None
        out.append((flag, exitflag, np.float64(fval).tobytes(), np.asarray(x).tobytes()))
    return out


def test_solve_persistent_makes_the_compiled_steps_daqp_model_calls():
    """DaqpState.solve_persistent (the compiled step's solve, mask UPDATE_F_A_BLOWER) on arrays
    rewritten in place gives daqp.Model's outcome bit for bit along warm-started sequences with
    infeasible solves and failing updates (P and the upper bounds fixed, as in the compiled step)."""
    rng = np.random.default_rng(17)
    checked = {"optimal": 0, "failed": 0}
    for _ in range(60):
        seq = [d for d in _sequence(rng, 30)]
        n, k = seq[0].A.shape[1], seq[0].A.shape[0]
        H = np.ascontiguousarray(seq[0].P)
        bupper = np.concatenate([seq[0].ub, np.full(k, np.inf)])
        f, A, blower = np.zeros(n), np.zeros((k, n)), np.zeros(n + k)
        problems = [(H, d.q, d.A, bupper, np.concatenate([seq[0].lb, d.b])) for d in seq]
        want = _persistent_model_answers(problems)
        state = daqp_native.DaqpState(n, k)
        state.bind(H, f, A, bupper, blower)
        for (_, q, A_step, _, bl_step), expected in zip(problems, want):
            f[:], A[:], blower[:] = q, A_step, bl_step
            flag, exitflag, fval = state.solve_persistent()
            if flag < 0:
                assert (int(flag), None) == expected
                checked["failed"] += 1
                continue
            assert (int(flag), int(exitflag), np.float64(fval).tobytes(), state.x.tobytes()) == expected
            checked["optimal" if exitflag == 1 else "failed"] += 1
    assert checked["optimal"] > 1000 and checked["failed"] > 200, checked
