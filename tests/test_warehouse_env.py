"""The warehouse scene (thesis §6.4.2.1): Gym and PettingZoo APIs, constraints, non-responsive traffic."""

import math

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import safe_envs
from agents.lqr import double_integrator_lqr_gain
from safe_envs.constraints.collision import BicycleBody, PairDistance
from safe_envs.constraints.corridor import CorridorBarrier, FunnelCorridorBarrier
from safe_envs.constraints.future_focused import Horizon, Relaxation, RelaxedFutureFocusedBarrier
from safe_envs.constraints.pair_rff import BicyclePairRFF
from safe_envs.errors import ConfigError, InvalidActionError
from safe_envs.scenarios.warehouse import WarehouseEnv
from safe_envs.scenarios.warehouse_parallel import parallel_env
from safe_envs.scenarios.warehouse_traffic import double_integrator_gain
from safe_envs.testing import constraint_derivative_errors


def _random_state(rng, n_agents=2):
    z = rng.normal(size=(n_agents, 5)) * [3.0, 3.0, 2.0, 0.3, 1.0]
    return z.reshape(-1)


def test_registered_in_gymnasium_and_pettingzoo():
    from pettingzoo.env_registry.registration import parallel_registry

    assert "safe_envs/Warehouse-v0" in safe_envs.env_ids()
    assert "safe_envs/Warehouse-v0" in parallel_registry


def test_scene_matches_the_thesis_and_the_published_facts():
    env = WarehouseEnv()
    env.reset(seed=0)
    z = env.state.reshape(9, 5)
    np.testing.assert_allclose(z[:3, :2], [[-2, -9], [0, -13], [2, -10]])
    np.testing.assert_allclose(z[:3, 2], [math.pi + math.atan2(y, x) for x, y in z[:3, :2]])
    np.testing.assert_allclose(z[3:, 0], [-9, -11, -16, -18, -23, -25])
    np.testing.assert_allclose(z[3:, 4], 1.0)
    assert [len(c) for c in env.robot_constraints] == [10, 10, 10]  # w(0) = 1₁₀ per robot
    assert env.action_space.shape == (6,)
    np.testing.assert_allclose(env.action_space.high, np.tile([math.pi / 4, 0.25 * 9.81], 3))


def test_parallel_api():
    parallel_api_test(parallel_env(horizon=1.0), num_cycles=30)


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env(horizon=0.5, randomize=True), num_cycles=10)


def test_bad_input_raises_named_errors():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(InvalidActionError):
        env.step({"robot_0": np.zeros(2)})
    with pytest.raises(InvalidActionError):
        env.step({a: np.full(2, np.nan) for a in env.agents})
    for bad in ({"corridor": "tube"}, {"speed_constraint": "square"}, {"nonresponsive_law": "random"}, {"corridor_walls": [0, 1]},
                {"stopping_agents": [9]}):
        with pytest.raises(ConfigError):
            WarehouseEnv(**bad).reset(seed=0)


def test_randomized_scenes_are_seeded():
    env = WarehouseEnv(randomize=True)
    a = env.reset(seed=1)[0]
    b = env.reset(seed=1)[0]
    c = env.reset(seed=2)[0]
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_closed_form_lqr_gain_is_the_riccati_gain():
    for q, r in ((1.0, 1.0), (0.003, 1.0), (4.0, 0.5)):
        K = double_integrator_lqr_gain(q * np.eye(4), r * np.eye(2))
        np.testing.assert_allclose(K[0, [0, 2]], double_integrator_gain(q, r), rtol=1e-8)


@pytest.mark.parametrize("kind", ["lines", "funnel"])
def test_corridor_derivatives_and_sign(kind, rng):
    body = BicycleBody("r", 0)
    if kind == "lines":
        h = CorridorBarrier("c", body, 10, 0.0, -3.0, 0.0, 3.0, axis="y", sign=-1.0)
        z = np.zeros(10)
        assert h.value(0.0, z) > 0  # between the walls x = ±3
        z[0] = 4.0
        assert h.value(0.0, z) < 0
        z[0], z[2], z[4] = 2.5, 0.0, 1.0  # heading east at 1 m/s: predicted point x + ẋ = 3.5 is outside
        assert h.value(0.0, z) < 0
    else:
        h = FunnelCorridorBarrier("c", body, 10)
    for _ in range(30):
        z = _random_state(rng)
        if kind == "funnel" and abs(abs(z[1]) - 3.0) < 0.05:
            continue  # the author's switch at |y| = 3 is a jump
        errs = constraint_derivative_errors(h, 0.0, z)
        assert max(errs.values()) < 1e-6, errs


def test_thesis_line_form_is_the_printed_product(rng):
    h = CorridorBarrier("c", BicycleBody("r", 0), 5, 3.0, -1.5, -3.0, -1.5, axis="x", sign=1.0, lookahead=1.0)
    for _ in range(10):
        z = _random_state(rng, 1)
        X, Y = z[:2] + WarehouseEnv().safety_spec.model.agents.f(np.tile(z, 9))[:2]
        assert h.value(0.0, z) == pytest.approx((3 * X - 1.5 - Y) * (-3 * X - 1.5 - Y))


def test_pair_barrier_fast_path_is_the_relaxed_ff_cbf_and_6_58(rng):
    bi, bj = BicycleBody("i", 0), BicycleBody("j", 5)
    base = PairDistance("h0", bi, bj, 1.0, 10)
    horizon, relax = Horizon(tau_bar=2.0), Relaxation(gain=1e-3, mode="constant")
    fast = BicyclePairRFF(base, horizon, relax, name="fast")
    slow = RelaxedFutureFocusedBarrier(base, horizon, relax)
    for _ in range(40):
        z = _random_state(rng)
        assert fast.value(0.0, z) == pytest.approx(float(slow.value(0.0, z)), rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(fast.grad(0.0, z), slow.grad(0.0, z), rtol=1e-10, atol=1e-12)
        assert max(constraint_derivative_errors(fast, 0.0, z).values()) < 1e-5
        # (6.58): D(t + τ̂)² + εD(t)² − (1 + ε)(2R)² with τ̂ of (2.18)
        xi, nu = base.relative_position(z), base.relative_velocity(z)
        tau = float(slow.tau_hat(z))
        D2_future, D2 = float(np.sum((xi + nu * tau) ** 2)), float(np.sum(xi**2))
        assert fast.value(0.0, z) == pytest.approx(D2_future + 1e-3 * D2 - 1.001, rel=1e-10, abs=1e-10)
    batch = np.stack([_random_state(rng) for _ in range(5)])
    np.testing.assert_allclose(fast.value(0.0, batch), [fast.value(0.0, z) for z in batch])


@pytest.mark.parametrize("law", ["code", "lqr"])
def test_traffic_crosses_in_pairs_and_the_last_pair_stops_and_resumes(law):
    env = WarehouseEnv(nonresponsive_law=law, horizon=32.0)
    env.reset(seed=0)
    speeds, xs = [], []
    for _ in range(env.max_steps):
        env.step(np.zeros(6))
        z = env.state.reshape(9, 5)
        speeds.append(z[3:, 4].copy())
        xs.append(z[3:, 0].copy())
    speeds, xs = np.array(speeds), np.array(xs)
    t = env.dt * (1 + np.arange(len(speeds)))
    assert np.all(np.abs(speeds[:, :4] - 1.0) < 0.05)  # the first two pairs pass without stopping
    waiting = (t > 23.0) & (t < 25.0)
    assert np.all(speeds[waiting, 4:] < 0.3)  # the last pair (nearly) stops at the crossing ...
    assert np.all(np.abs(xs[waiting, 4:]) < 6.0)
    assert np.all(speeds[-1, 4:] > 0.5)  # ... and proceeds after t = 25 s


def test_gym_and_parallel_bare_runs_are_identical():
    central = gym.make("safe_envs/Warehouse-v0", disable_env_checker=True, randomize=True)
    pz = parallel_env(randomize=True)
    central.reset(seed=5)
    pz.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        u = rng.uniform(-1, 1, size=6)
        _, r, *_ , info = central.step(u)
        _, rewards, _, _, infos = pz.step({f"robot_{i}": u[2 * i : 2 * i + 2] for i in range(3)})
        np.testing.assert_array_equal(central.unwrapped.state, pz.state())
        assert sum(rewards.values()) == pytest.approx(r)
        for i in range(3):
            assert infos[f"robot_{i}"]["constraints"] == {k: info["constraints"][k] for k in central.unwrapped.robot_constraints[i]}


def test_render_draws_the_scene():
    env = WarehouseEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(6))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
    blue = np.sum((frame[..., 2] > 150) & (frame[..., 0] < 80))
    red = np.sum((frame[..., 0] > 180) & (frame[..., 1] < 80) & (frame[..., 2] < 80))
    assert blue > 0 and red > 0  # robots blue, non-responsive agents red


def test_optional_slip_constraint(rng):
    env = WarehouseEnv(slip_limit=math.pi / 3)
    assert [len(c) for c in env.robot_constraints] == [11, 11, 11]
    h = env.safety_spec.constraint("slip_robot_1")
    z = _random_state(rng, 9)
    assert h.value(0.0, z) == pytest.approx((math.pi / 3) ** 2 - z[5 + 3] ** 2)
    assert max(constraint_derivative_errors(h, 0.0, z).values()) < 1e-8
    with pytest.raises(ConfigError):
        WarehouseEnv(slip_limit=2.0)


def test_code_speed_constraint_is_the_authors_scaled_product(rng):
    env = WarehouseEnv(speed_constraint="code")
    h = env.safety_spec.constraint("speed_robot_2")
    z = _random_state(rng, 9)
    v = z[2 * 5 + 4]
    assert h.value(0.0, z) == pytest.approx(10.0 * (1.0 - v) * (1.0 + v))
    assert max(constraint_derivative_errors(h, 0.0, z).values()) < 1e-8
