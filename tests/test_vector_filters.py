"""make_filter(vector_env, "cbf") on the PotentialWell and DoubleIntegratorLemniscate native vector envs:
the batched filter equals N single filters (same seeds), on the rows (2.4) and on the exponential rows."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError
from wrappers import make_filter
from wrappers.cbf.exponential_batched import BatchedExponentialCBF
from wrappers.cbf.zeroing_batched import BatchedZeroingCBF
from wrappers.vector_filter import VectorSafetyFilter

PW, DI = "safe_envs/PotentialWell-v0", "safe_envs/DoubleIntegratorLemniscate-v0"


def _well_nominal(obs, k):
    """Push sub-envs 0, 1 past the limits ±2 and let 2, 3 oscillate (so both rows bind somewhere)."""
    target = np.array([3.0, -3.0, 3.0 * np.sin(0.05 * k), -3.0 * np.sin(0.05 * k)])[: len(obs)]
    return np.clip(4.0 * (target - obs[:, 0]), -1.0, 1.0)[:, None]


def _disc_nominal(obs, k):
    """Drive hard at the centre of disc h1 (−2.5, 0): only the exponential rows keep the robot out."""
    return np.clip(60.0 * (np.array([-2.5, 0.0]) - obs[:, 0:2]) - 4.0 * obs[:, 2:4], -100.0, 100.0)


def _rollout(env, nominal, steps, seed):
    obs, _ = env.reset(seed=seed)
    states, u_safe, status = [obs], [], []
    for k in range(steps):
        obs, _, _, _, info = env.step(nominal(np.atleast_2d(obs), k).reshape(np.shape(env.action_space.sample())))
        states.append(obs)
        u_safe.append(info["safety"]["u_safe"])
        status.append(info["safety"]["status"])
    return np.asarray(states), np.asarray(u_safe), np.asarray(status)


CASES = [
    (PW, {"horizon": 1.5}, {}, _well_nominal, BatchedZeroingCBF),
    (PW, {"horizon": 1.5}, {"alpha": "cubic:0.1", "fallback": "nominal"}, _well_nominal, BatchedZeroingCBF),
    (DI, {"horizon": 0.4, "initial_state": [-2.5, 2.6, 0.5, -4.0]}, {}, _disc_nominal, BatchedExponentialCBF),
    (DI, {"horizon": 0.4, "initial_state": [-2.5, 2.6, 0.5, -4.0]}, {"l0": 25.0, "l1": 10.0, "control_weights": [1.0, 4.0]}, _disc_nominal, BatchedExponentialCBF),
]


@pytest.mark.parametrize("env_id,config,options,nominal,condition", CASES)
def test_batched_filter_matches_single_filters(env_id, config, options, nominal, condition):
    _assert_batched_equals_single(env_id, "cbf", config, options, nominal, condition)


@pytest.mark.parametrize("options", [{}, {"level": 1}, {"level": 4, "control_weights": [1.0, 4.0]}])
def test_e_cbf_is_batched_on_the_double_integrator(options):
    """``e-cbf`` on an env without collision pairs is the exponential CBF on every relative-degree-2
    constraint; its plan has no vector branch, so the vector front-end batches the single plan's rows."""
    config = {"horizon": 0.4, "initial_state": [-2.5, 2.6, 0.5, -4.0]}
    _assert_batched_equals_single(DI, "e-cbf", config, options, _disc_nominal, BatchedExponentialCBF)


def _assert_batched_equals_single(env_id, name, config, options, nominal, condition):
    n = 4
    venv = make_filter(gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", config=config), name, **options)
    assert isinstance(venv, VectorSafetyFilter) and isinstance(venv.condition, condition)
    steps = venv.unwrapped.max_steps
    states, u_safe, status = _rollout(venv, nominal, steps, 5)
    for i in range(n):
        single = make_filter(gym.make(env_id, config=config), name, **options)
        xs, us, st = _rollout(single, lambda o, k, i=i: nominal(np.repeat(o, n, axis=0), k)[i : i + 1], steps, 5 + i)
        np.testing.assert_array_equal(st, status[:, i])
        np.testing.assert_allclose(us.reshape(u_safe[:, i].shape), u_safe[:, i], atol=1e-9, rtol=0)
        np.testing.assert_allclose(xs, states[:, i], atol=1e-10, rtol=0)
    u_nom = np.stack([nominal(s, k) for k, s in enumerate(states[:-1])]).reshape(u_safe.shape)
    assert np.mean(np.linalg.norm(u_safe - u_nom, axis=-1) > 1e-3) > 0.1  # the rows did act, often


def test_exponential_rows_equal_the_single_condition(rng):
    """Row by row on random states: a·u − b is ḧ + l1 ḣ + l0 h of the disc in closed form (l0 = 1, l1 = 2)."""
    venv = gym.make_vec(DI, num_envs=64, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    x = rng.uniform(-5.0, 5.0, (64, 4))
    batched = make_filter(venv, "cbf").condition
    spec = venv.unwrapped.safety_spec
    a, b, h = batched.row(np.zeros(64), x, spec.model.f(x), spec.model.g(x))
    u = rng.uniform(-100.0, 100.0, (64, 2))
    for i in range(64):
        hs = [c.value(0.0, x[i]) for c in spec.constraints]
        np.testing.assert_allclose(h[i], hs, rtol=1e-14, atol=1e-14)
        # the row's meaning: a·u − b = ḧ + l1 ḣ + l0 h along ż = f + g u, with ḣ = 2ξ·v and ḧ = 2v·v + 2ξ·u here
        for r, c in enumerate(spec.constraints):
            xi, v = x[i, 0:2] - c.center, x[i, 2:4]
            expected = 2.0 * v @ v + 2.0 * xi @ u[i] + 2.0 * (2.0 * xi @ v) + 1.0 * hs[r]
            np.testing.assert_allclose(a[i, r] @ u[i] - b[i, r], expected, rtol=1e-12, atol=1e-9)


def test_batched_filter_refuses_mixed_or_ungained_rows():
    venv = gym.make_vec(DI, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ConfigError, match="exponential CBF gains"):
        make_filter(venv, "cbf", l0=None)
    with pytest.raises(ConfigError, match="positive"):
        make_filter(venv, "cbf", l0=-1.0)
