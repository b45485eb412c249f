"""Exact derivatives against central finite differences: every constraint of every env, models."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from safe_envs.dynamics.bicycle import DynamicBicycle, from_code_order, to_code_order
from safe_envs.scenarios.shoot_the_gap import SingleIntegratorWithRegressor
from safe_envs.testing import constraint_derivative_errors, numerical_jacobian, relative_error


def _states_near(env, rng, n=25, scale=1.0):
    env.reset(seed=int(rng.integers(1 << 30)))
    x0 = env.unwrapped.state
    return [x0 + scale * rng.normal(size=x0.shape) for _ in range(n)]


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_constraint_derivatives(env_id, rng):
    env = gym.make(env_id, disable_env_checker=True)
    spec = env.unwrapped.safety_spec
    for x in _states_near(env, rng):
        t = float(rng.uniform(0, 3))
        for c in spec.constraints:
            errs = constraint_derivative_errors(c, t, x)
            assert max(errs.values()) < 1e-5, (c.name, errs)
    if spec.lyapunov is not None:
        for x in _states_near(env, rng, 5):
            assert max(constraint_derivative_errors(spec.lyapunov, 0.0, x).values()) < 1e-5


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_model_jacobians(env_id, rng):
    env = gym.make(env_id, disable_env_checker=True)
    model = env.unwrapped.safety_spec.model
    for x in _states_near(env, rng, 10, scale=0.3):
        assert relative_error(model.f_jacobian(x), numerical_jacobian(model.f, x)) < 1e-6


@pytest.mark.parametrize("kind", ["full_rank", "rank_deficient"])
def test_shoot_the_gap_regressor_jacobian_and_batching(kind, rng):
    model = SingleIntegratorWithRegressor(kind, 2.5 / 3, 1.0, 4.0, 0.5, 1.0)
    xs = rng.normal(size=(8, 2))
    for x in xs:
        assert relative_error(model.regressor_jacobian(x), numerical_jacobian(model.regressor, x)) < 1e-6
    batched = model.regressor(xs)
    np.testing.assert_allclose(batched, np.stack([model.regressor(x) for x in xs]))
    if kind == "rank_deficient":
        assert np.all(np.abs(np.linalg.det(batched)) < 1e-12)


def test_bicycle_jacobian_and_code_order(rng):
    model = DynamicBicycle(lr=1.0)
    for _ in range(20):
        z = rng.normal(size=5) * [5, 5, 3, 0.4, 5]
        assert relative_error(model.f_jacobian(z), numerical_jacobian(model.f, z)) < 1e-6
        np.testing.assert_array_equal(from_code_order(to_code_order(z)), z)
        assert to_code_order(z)[3] == z[4] and to_code_order(z)[4] == z[3]
    zs = rng.normal(size=(6, 5))
    np.testing.assert_allclose(model.f(zs), np.stack([model.f(z) for z in zs]))
