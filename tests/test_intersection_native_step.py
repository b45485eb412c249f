"""The intersection env's native kernels (issue 17, third pass): the Python/numpy paths' doubles, optional.

``IntersectionEnv._advance`` runs ``multi_bicycle.EULER_STEP_SOURCE`` compiled by numba when it
applies; the base class's numpy path (saturation, ``xdot``, forward Euler, ψ wrapping) is the
reference. ``RouteProjections`` projects every vehicle onto its route in one native call; each
route's ``Route._project`` is the reference. ``IntersectionLQR.act`` runs the route trackers' law in one
native call; their ``act_floats`` is the reference. Each kernel is one source for every scene (its
numbers are arguments), so a test process compiles or loads three kernels. Compared here byte for byte on random inputs (out-of-bound
and −0.0 controls, ψ at the wrap, positions on segment ends and the arc, NaN), over closed loops,
after a copy, and without numba (``SAFE_ENVS_NATIVE=0``).
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.env import SafeControlEnv
from safe_envs.scenarios.intersection import IntersectionEnv
from safe_envs.scenarios.intersection_layout import APPROACHES, ROUTE_KINDS, RouteProjections, make_route

pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parent.parent


def _env(**config) -> IntersectionEnv:
    return gym.make("safe_envs/Intersection-v0", disable_env_checker=True, **config).unwrapped


@pytest.fixture(scope="module")
def fleets():
    """Stepped envs of 1, 2 and 4 vehicles whose kernels are resolved (each compiled once per process)."""
    envs = {}
    for n in (1, 2, 4):
        env = _env(n_vehicles=n)
        env.reset(seed=n)
        env.step(np.zeros(2 * n))
        assert callable(env._euler_kernel), env.native_step_reason
        envs[n] = env
    return envs


def _numpy_advance(env: IntersectionEnv, x: np.ndarray, action: np.ndarray):
    """The base class's step (the reference), its ẋ included."""
    u, x_next = SafeControlEnv._advance(env, x.copy(), action)
    return u, env.state_derivative, x_next


def _native_advance(env: IntersectionEnv, x: np.ndarray, action: np.ndarray):
    u, x_next = env._advance(x, action)
    return u, env.state_derivative, x_next


def _random_case(rng, n: int, k: int):
    x = np.empty(5 * n)
    x[0::5], x[1::5] = rng.uniform(-30, 30, n), rng.uniform(-30, 30, n)
    x[2::5] = rng.uniform(-math.pi, math.pi, n)
    x[3::5] = rng.uniform(-1.4, 1.4, n)
    x[4::5] = rng.uniform(-2.0, 12.0, n)
    action = rng.uniform(-14.0, 14.0, 2 * n)  # often outside |ω| ≤ π/2, |a| ≤ 9.81: the saturation runs
    if k % 4 == 0:  # signed zeros: 0.0 + (−0.0) is +0.0, a −0.0 control stays −0.0 through the bounds
        action[rng.integers(0, 2 * n, 2)] = -0.0
        x[3::5][rng.integers(0, n)] = -0.0
    if k % 4 == 1:  # ψ where one Euler step crosses ±π (or lands on it exactly)
        i = rng.integers(0, n)
        x[5 * i + 2] = rng.choice([math.pi, -math.pi, math.pi - 1e-4, -math.pi + 1e-4, math.pi - 1e-15])
        x[5 * i + 4] = rng.choice([-8.0, 8.0, 0.0])
    if k % 4 == 2:  # controls exactly at the bounds
        action[0::2] = rng.choice([-math.pi / 2, math.pi / 2], n)
        action[1::2] = rng.choice([-9.81, 9.81], n)
    return x, action


@pytest.mark.parametrize("n", [1, 2, 4])
def test_the_native_step_computes_the_numpy_doubles(fleets, n):
    env = fleets[n]
    rng = np.random.default_rng(100 + n)
    for k in range(400):
        x, action = _random_case(rng, n, k)
        ref = _numpy_advance(env, x, action)
        got = _native_advance(env, x, action)
        for a, b in zip(ref, got):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert a.tobytes() == b.tobytes(), (k, x, action)


def test_the_native_step_on_non_finite_states_matches_too(fleets):
    env = fleets[2]
    x = np.array([1.0, 2.0, math.nan, 0.1, 5.0, math.inf, -3.0, 0.5, math.nan, -math.inf])
    action = np.array([0.3, -1.0, -0.0, 2.0])
    for a, b in zip(_numpy_advance(env, x, action), _native_advance(env, x, action)):
        assert a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def every_route():
    """One route of each approach × kind, projected together (stride 2: positions (x, y) in a row)."""
    routes = tuple(make_route(a, k, 225.0, 3.0, 225.0) for a in APPROACHES for k in ROUTE_KINDS)
    projections = RouteProjections(routes, 2)
    projections.progress(np.zeros(2 * len(routes)), [0.0] * (2 * len(routes)))
    assert projections.native_reason is None
    return routes, projections


def _bits(rows) -> list[bytes]:
    return [np.array(tuple(r), dtype=float).tobytes() for r in rows]


def test_the_native_route_projections_compute_the_python_doubles(every_route):
    routes, projections = every_route
    rng = np.random.default_rng(23)
    special = [0.0, -0.0, 1.5, -1.5, 3.0, -3.0, 1.5 + 1e-12, 225.0, -225.0, 1e-300]
    for k in range(3000):
        xy = rng.uniform(-25, 25, 2 * len(routes)) if k % 2 else rng.normal(0.0, 2.0, 2 * len(routes))  # the arcs: |p| ≈ 1.5
        if k % 5 == 0:
            xy[rng.integers(0, len(xy), 4)] = rng.choice(special, 4)
        xl = xy.tolist()
        ref = [r._project(xl[2 * i], xl[2 * i + 1]) for i, r in enumerate(routes)]
        progress = projections.progress(xy, xl)
        assert np.array(progress).tobytes() == np.array([p.s for p in ref]).tobytes(), (k, xy)
        # the shared native answer is the one _project gives, as project_values and as project
        got = [r.project_values(xl[2 * i], xl[2 * i + 1]) for i, r in enumerate(routes)]
        assert _bits(got) == _bits(ref), (k, xy)
        assert [r.project(xl[2 * i], xl[2 * i + 1]) for i, r in enumerate(routes)] == ref
    moved = xy + 1.0  # a position the last native call did not see is projected again
    assert routes[0].project(float(moved[0]), float(moved[1])) == routes[0]._project(float(moved[0]), float(moved[1]))
    assert projections.row(0, float(moved[0]), float(moved[1])) is None


def test_a_position_without_a_closest_segment_fails_as_the_python_projection_does(every_route):
    routes, projections = every_route
    xy = np.zeros(2 * len(routes))
    xy[3] = math.nan
    with pytest.raises(TypeError):
        routes[1]._project(0.0, math.nan)
    with pytest.raises(TypeError):
        projections.progress(xy, xy.tolist())


def test_an_infinite_angle_raises_as_on_the_numpy_path(fleets):
    env = fleets[2]
    for index in (2, 3, 7, 8):  # ψ and β of both vehicles: CPython's cos/sin/tan raise at ±inf
        x = np.array([1.0, 2.0, 0.3, 0.1, 5.0, -4.0, -3.0, 0.5, -0.2, 6.0])
        x[index] = math.inf if index % 2 else -math.inf
        with pytest.raises(ValueError, match="math domain error"):
            SafeControlEnv._advance(env, x.copy(), np.zeros(4))
        with pytest.raises(ValueError, match="math domain error"):
            env._advance(x, np.zeros(4))


def test_a_far_position_raises_as_the_python_projection_does(every_route):
    routes, projections = every_route
    xy = np.zeros(2 * len(routes))
    xy[4] = 1e200  # the squared distance overflows: CPython's ** raises
    with pytest.raises(OverflowError):
        routes[2]._project(1e200, 0.0)
    with pytest.raises(OverflowError):
        projections.progress(xy, xy.tolist())


def _closed_loop_digest(env, seed: int, steps: int = 400) -> str:
    """sha256 of the states, ẋ, rewards and repr(info) of a filtered closed loop."""
    from agents.registry import make_agent

    policy = make_agent(None, env)
    base = env.unwrapped
    digest = hashlib.sha256()
    _, info = env.reset(seed=seed)
    policy.reset()
    digest.update(repr(info).encode())
    for _ in range(steps):
        _, reward, term, trunc, info = env.step(policy.act(base.state, base.t))
        digest.update(base.state.tobytes() + base.state_derivative.tobytes() + repr((reward, term, trunc, info)).encode())
        if term or trunc:
            break
    return digest.hexdigest()


@pytest.mark.parametrize("scenario", ["straight", "left_turn"])
def test_closed_loops_are_identical_with_and_without_the_kernels(scenario):
    from wrappers.registry import make_filter

    for name in ("cbf", "rff-cbf"):
        for seed in (3, 11):
            native = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True, scenario=scenario), name, record_timing=False)
            numpy_path = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True, scenario=scenario), name, record_timing=False)
            numpy_path.unwrapped._euler_kernel = None
            numpy_path.unwrapped._projections._resolved = True  # unresolved-and-off: the Python projections
            assert _closed_loop_digest(native, seed) == _closed_loop_digest(numpy_path, seed)
            assert callable(native.unwrapped._euler_kernel)


def test_a_copy_resolves_its_own_kernel_and_steps_the_same(fleets):
    env = _env(scenario="left_turn")
    env.reset(seed=5)
    env.step(np.zeros(8))
    twin = copy.deepcopy(env)
    assert "_euler_kernel" not in twin.__dict__
    for _ in range(50):
        a, b = env.step(np.full(8, 0.5)), twin.step(np.full(8, 0.5))
        assert repr(a) == repr(b)
    assert callable(twin._euler_kernel)


@pytest.mark.parametrize(
    "config, reason",
    [({"integrator": "rk4"}, "integrator"), ({"normalize_actions": True}, "normalize_actions")],
)
def test_configurations_the_kernel_does_not_compute_take_the_numpy_path(config, reason):
    env = _env(**config)
    env.reset(seed=0)
    env.step(env.action_space.sample() * 0.0)
    assert env._euler_kernel is None and reason in env.native_step_reason


def test_a_subclass_with_its_own_step_hook_takes_the_numpy_path():
    class Damped(IntersectionEnv):
        def _post_step(self, x):
            return super()._post_step(x) * 0.5

    env = Damped()
    env.reset(seed=0)
    env.step(np.zeros(8))
    assert env._euler_kernel is None and "overrides a step hook" in env.native_step_reason


_SUBPROCESS = """
import hashlib, gymnasium as gym, numpy as np, safe_envs
env = gym.make("safe_envs/Intersection-v0", disable_env_checker=True, scenario="left_turn").unwrapped
env.reset(seed=7)
d = hashlib.sha256()
for k in range(300):
    _, r, term, trunc, info = env.step(np.array([0.1, 1.0, -0.2, 0.5, 0.0, -1.0, 0.3, 2.0]) * np.sin(0.01 * k))
    d.update(env.state.tobytes() + env.state_derivative.tobytes() + repr((r, info)).encode())
from agents.registry import make_agent
policy = make_agent(None, env)
for k in range(50):
    d.update(policy.act(env.state, env.t).tobytes())
    env.step(np.zeros(8))
print(env._euler_kernel is None, env._projections._kernel is None, policy._kernel is None, env.native_step_reason, d.hexdigest())
"""


def test_without_native_kernels_the_env_steps_the_same():
    def run(native: str) -> list[str]:
        env = dict(os.environ, SAFE_ENVS_NATIVE=native, PYTHONPATH=str(ROOT))
        out = subprocess.run([sys.executable, "-c", _SUBPROCESS], env=env, capture_output=True, text=True, check=True, cwd=ROOT)
        return out.stdout.split()

    off, on = run("0"), run("1")
    assert off[:3] == ["True", "True", "True"] and "SAFE_ENVS_NATIVE=0" in " ".join(off)
    assert on[:4] == ["False", "False", "False", "None"]
    assert off[-1] == on[-1]


@pytest.mark.parametrize(
    "action, shape",
    [
        (np.array([0.5, -0.0, 3.0]), (3,)),  # the fast path: this very object
        (np.array([1e308, 1e308, -1e308]), (3,)),  # the sum overflows: decided by the entrywise test
        (np.array([0.5, np.nan, 3.0]), (3,)),
        (np.array([0.5, 1.0, 3.0], dtype=">f8"), (3,)),  # not the native dtype: converted, as always
        (np.array([0.5, 1.0]), (3,)),  # wrong shape
        (np.ones((2, 3)), (2, 3)),
        (np.array([1, 2, 3]), (3,)),
    ],
)
def test_validate_action_fast_path_keeps_its_answers(action, shape):
    from safe_envs.env import validate_action
    from safe_envs.errors import InvalidActionError

    def reference(a):
        raw = np.asarray(a, dtype=float)
        if raw.shape != shape:
            raise InvalidActionError("shape")
        if not np.all(np.isfinite(raw)):
            raise InvalidActionError("finite")
        return raw

    outcomes = []
    for check in (lambda a: validate_action(a, shape), reference):
        try:
            out = check(action)
            outcomes.append((out.dtype.str, out.tobytes(), out is action))
        except InvalidActionError:
            outcomes.append("rejected")
    assert outcomes[0] == outcomes[1]


def _policy(**config):
    from agents.registry import make_agent

    env = gym.make("safe_envs/Intersection-v0", disable_env_checker=True, **config)
    agent = dict(env.unwrapped.config["agent"])
    policy = make_agent(agent.pop("name"), env, **agent)
    return env.unwrapped, policy


def _python_act(policy, x):
    """IntersectionLQR.act's Python law (the reference)."""
    xl = x.tolist()
    return np.array([v for tr in policy.trackers for v in tr.act_floats(xl[tr.agent_slice], 0.0)])


@pytest.mark.parametrize(
    "config",
    [
        {"scenario": "left_turn"},
        {"routes": ["right", "left", "straight", "left"]},
        {"scenario": "left_turn", "agent": {"curvature_feedforward": False, "accel_limit": 4.0, "turn_speed": 2.3}},
        {"scenario": "left_turn", "n_vehicles": 2, "agent": {"signed_low_speed": True, "low_speed_eps": 0.5}},
    ],
)
def test_the_native_nominal_computes_the_python_law(config):
    env, policy = _policy(**config)
    env.reset(seed=1)
    rng = np.random.default_rng(31)
    n = env.n_vehicles
    native = 0
    for k in range(1500):
        x = np.empty(5 * n)
        # near the box (the arcs, the turn's braking and its ends) and far out on the approaches
        x[0::5], x[1::5] = rng.normal(0.0, 4.0 if k % 2 else 15.0, n), rng.normal(0.0, 4.0 if k % 2 else 15.0, n)
        x[2::5] = rng.uniform(-math.pi, math.pi, n)
        x[3::5] = rng.uniform(-1.2, 1.2, n)
        x[4::5] = rng.uniform(-1.0, 11.0, n)
        if k % 5 == 0:  # slow vehicles: the low-speed law is left to Python
            x[4::5][rng.integers(0, n)] = rng.choice([0.0, -0.0, 0.05, -0.09])
        if k % 7 == 0:  # signed zeros
            x[3::5][rng.integers(0, n)] = -0.0
        if callable(policy._kernel):
            native += bool(policy._kernel(x, n, policy._par, policy._first, policy._seg, np.empty(2 * n)))
        assert policy.act(x, 0.0).tobytes() == _python_act(policy, x).tobytes(), (k, x)
    assert callable(policy._kernel), policy.native_reason
    assert 300 < native < 1500  # both paths exercised


def test_the_native_nominal_leaves_failures_to_the_python_law():
    env, policy = _policy(scenario="left_turn")
    env.reset(seed=2)
    x = env.state
    policy.act(x, 0.0)
    assert callable(policy._kernel)
    for index, error in ((0, TypeError), (2, ValueError), (3, ValueError)):  # NaN position; infinite ψ, β
        bad = x.copy()
        bad[5 + index] = math.nan if index == 0 else math.inf
        with pytest.raises(error):
            _python_act(policy, bad)
        with pytest.raises(error):
            policy.act(bad, 0.0)
    with pytest.raises(ValueError):  # a wrong shape never reaches the kernel: the Python law's unpacking fails
        policy.act(x[:-1], 0.0)


def test_the_free_layout_nominal_has_no_native_form_and_a_copy_resolves_its_own():
    from agents.intersection_lqr import IntersectionLQR

    env, policy = _policy(scenario="left_turn")
    env.reset(seed=4)
    x = env.state
    u = policy.act(x, 0.0)
    twin = copy.deepcopy(policy)
    assert "_kernel" not in twin.__dict__ and twin.act(x, 0.0).tobytes() == u.tobytes()
    rovers = gym.make("safe_envs/Intersection-v0", disable_env_checker=True, goals=[[5.0, 5.0], [-5.0, 5.0]],
                      initial_states=[[0.0, 0.0, 0.0, 0.0, 1.0], [1.0, -3.0, 1.0, 0.0, 1.0]])
    rovers.reset(seed=0)
    free = IntersectionLQR().bind(rovers)
    free.act(rovers.unwrapped.state, 0.0)
    assert free._kernel is None and "free layout" in free.native_reason
