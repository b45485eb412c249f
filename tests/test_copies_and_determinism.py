"""Copies and determinism (issue 10): every env and filter picklable and deep-copyable at any point
(native DAQP models rebuilt), solvers' reset() forgets warm starts, a reused env after
reset(seed=s) equals a fresh env bit for bit, and the QP statuses the issue found mislabelled."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pettingzoo
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError
from tests.safety_property import _adversarial_action, all_pairs
from wrappers import make_filter
from wrappers.qp import make_solver
from wrappers.qp.daqp_backend import DaqpSolver

PAIRS = all_pairs()
IDS = [f"{e.split('/')[1]}-{f}" for e, f in PAIRS]


def _filtered(env_id, name):
    """The filtered env, or None when the name does not apply (its ConfigError must say which)."""
    try:
        return make_filter(gym.make(env_id, disable_env_checker=True), name, record_timing=False)
    except ConfigError as exc:
        assert name in str(exc)
        return None


def _run(env, seed, steps, rng_seed=1):
    rng = np.random.default_rng(rng_seed)
    env.reset(seed=seed)
    states = [env.unwrapped.state]
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(_adversarial_action(env, rng))
        states.append(env.unwrapped.state)
        if terminated or truncated:
            break
    return np.array(states)


@pytest.mark.parametrize("env_id,name", PAIRS, ids=IDS)
def test_every_filter_is_picklable_and_deep_copyable_after_steps(env_id, name):
    env = _filtered(env_id, name)
    if env is None:
        return
    pickle.loads(pickle.dumps(env))  # before the first reset too
    _run(env, 0, 5)
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        rng = np.random.default_rng(3)
        a = _adversarial_action(clone, rng)
        clone.step(a)
        clone.reset(seed=1)


def test_vector_filter_is_picklable_after_steps():
    venv = make_filter(gym.make_vec("safe_envs/StochasticRobot-v0", num_envs=4, vectorization_mode="vector_entry_point"), "s-cbf")
    venv.reset(seed=0)
    venv.step(np.zeros((4, 2)))
    for clone in (pickle.loads(pickle.dumps(venv)), copy.deepcopy(venv)):
        clone.step(np.zeros((4, 2)))


def test_parallel_filter_is_picklable_after_steps():
    penv = make_filter(pettingzoo.make("parallel", "safe_envs/Intersection-v0"), "rff-cbf")
    penv.reset(seed=0)
    for _ in range(3):
        penv.step({a: np.zeros(penv.action_space(a).shape) for a in penv.agents})
    for clone in (pickle.loads(pickle.dumps(penv)), copy.deepcopy(penv)):
        clone.step({a: np.zeros(clone.action_space(a).shape) for a in clone.agents})


@pytest.mark.parametrize("env_id,name", PAIRS, ids=IDS)
def test_reused_env_after_reset_equals_a_fresh_env_bit_for_bit(env_id, name):
    reused_env = _filtered(env_id, name)
    if reused_env is None:
        return
    fresh = _run(_filtered(env_id, name), seed=4, steps=30)
    _run(reused_env, seed=9, steps=30, rng_seed=2)  # another episode first: warm-start state
    reused = _run(reused_env, seed=4, steps=30)
    np.testing.assert_array_equal(fresh, reused)


@pytest.mark.parametrize("name", ["daqp", "auto", "clarabel", "closed-form"])
def test_solver_reset_forgets_warm_starts(name):
    rng = np.random.default_rng(0)
    problems = []
    for _ in range(40):
        n = 3 if name != "closed-form" else 2
        k = 2 if name not in ("closed-form", "auto") else 1
        problems.append((np.diag(rng.uniform(0.5, 2, n)), rng.normal(size=n), rng.normal(size=(k, n)), rng.normal(size=k), -np.ones(n) * 2, np.ones(n) * 2))
    solver = make_solver(name)
    for p in problems[:20]:
        solver.solve(*p)
    solver.reset()
    fresh = make_solver(name)
    for p in problems[20:]:
        a, b = solver.solve(*p), fresh.solve(*p)
        assert a.status == b.status
        if a.x is not None:
            np.testing.assert_array_equal(a.x, b.x)


def test_daqp_solver_survives_pickling_mid_sequence():
    solver = DaqpSolver()
    P, A = np.eye(2), np.array([[1.0, 1.0]])
    assert solver.solve(P, np.ones(2), A, np.array([0.5]), None, None).status == "optimal"
    clone = pickle.loads(pickle.dumps(solver))
    np.testing.assert_array_equal(clone.solve(P, np.ones(2), A, np.array([0.5]), None, None).x, [0.25, 0.25])


def test_daqp_infeasible_row_is_labelled_infeasible():
    """A zero row with b > 0 is infeasible; daqp's setup reports it (exit −1), which was labelled "error"."""
    for lb in (None, -np.ones(2)):
        sol = DaqpSolver().solve(np.eye(2), np.zeros(2), np.array([[0.0, 0.0]]), np.array([1.0]), lb, None if lb is None else np.ones(2))
        assert sol.status == "infeasible", sol


@pytest.mark.parametrize("name", ["daqp", "clarabel", "auto"])
def test_huge_linear_term_is_refused_not_called_infeasible(name):
    """q = −u_nom with u_nom = 1e20 made daqp call a feasible QP infeasible: now a clear "error"."""
    P, A, b = np.eye(2), np.array([[1.0, 1.0], [1.0, -1.0]]), np.array([0.5, -10.0])
    sol = make_solver(name).solve(P, np.array([1e20, 1e20]), A, b, -3 * np.ones(2), 3 * np.ones(2))
    assert sol.status == "error" and "max|q|" in sol.message
    if name != "clarabel":  # daqp resolves it below the limit (clarabel's interior point gives up earlier)
        assert make_solver(name).solve(P, np.array([1e11, 1e11]), A, b, -3 * np.ones(2), 3 * np.ones(2)).status == "optimal"


def test_huge_nominal_through_a_filter_reports_error_and_falls_back():
    env = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True), "rff-cbf", record_timing=False)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(env.action_space.shape, 1e20))
    assert info["safety"]["status"] == "error" and info["safety"]["fallback"] is not None
