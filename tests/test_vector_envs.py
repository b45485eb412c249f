"""Native vector envs of PotentialWell-v0 and DoubleIntegratorLemniscate-v0, and the shared base
(safe_envs/vector/base.py): bit-identical to Gymnasium's SyncVectorEnv of single envs for the same seeds."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError
from safe_envs.vector.base import NativeVectorEnv
from safe_envs.vector.double_integrator import DoubleIntegratorLemniscateVectorEnv
from safe_envs.vector.potential_well import PotentialWellVectorEnv

PW, DI = "safe_envs/PotentialWell-v0", "safe_envs/DoubleIntegratorLemniscate-v0"


def _pair(env_id, n, config):
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", config=config)
    sync = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", config=config)
    return venv, sync


def _floats(value):
    """An info entry as floats (a sync vector env keeps the single env's lists in an object array)."""
    value = np.asarray(value)
    return np.array(value.tolist(), dtype=float) if value.dtype == object else value.astype(float)


def _assert_infos_equal(ia, ib, keys, exact_keys):
    for key in keys:
        a, b = _floats(ia[key]), _floats(ib[key])
        if key in exact_keys:
            np.testing.assert_array_equal(a, b, err_msg=key)
        else:  # numpy's hypot vs math.hypot: one ulp at most
            np.testing.assert_allclose(a, b, rtol=1e-15, atol=0, err_msg=key)
    for name in ia["constraints"]:
        np.testing.assert_array_equal(ia["constraints"][name], ib["constraints"][name])


def _run_against_sync(venv, sync, actions, steps, seed, exact_reward, keys, exact_keys):
    a, ia = venv.reset(seed=seed)
    b, ib = sync.reset(seed=seed)
    np.testing.assert_array_equal(a, b)
    _assert_infos_equal(ia, ib, keys, exact_keys)
    ended = 0
    for k in range(steps):
        act = actions(k)
        a, ra, ta, tra, ia = venv.step(act)
        b, rb, tb, trb, ib = sync.step(act)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(tra, trb)
        if exact_reward:
            np.testing.assert_array_equal(ra, rb)
        else:
            np.testing.assert_allclose(ra, rb, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(ia["cost"], ib["cost"])
        _assert_infos_equal(ia, ib, keys, exact_keys)
        ended += int((ta | tra).sum())
    return ended


@pytest.mark.parametrize("config", [{"dt": 0.05, "horizon": 2.0}, {"dt": 0.05, "horizon": 2.0, "integrator": "rk4", "reference_phase": np.pi, "divergence_limit": 3.0}])
def test_potential_well_vector_env_bit_identical(config, rng):
    """Two sub-envs pushed into a well (terminated, then autoreset), two tracking (truncated), two episodes."""
    n = 4
    venv, sync = _pair(PW, n, config)
    assert isinstance(venv.unwrapped, PotentialWellVectorEnv) and venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    push = np.array([[1.0], [-1.0], [0.0], [0.0]])

    def actions(k):
        act = rng.uniform(-1.0, 1.0, (n, 1))
        act[:2] = push[:2]
        return act

    terminated_seen = []
    steps = 2 * venv.unwrapped.max_steps + 3
    venv.reset(seed=3)
    for _ in range(steps):  # the pushed sub-envs really fall into a well (else the test proves little)
        _, _, term, _, _ = venv.step(actions(0))
        terminated_seen.append(term[:2].any())
    assert any(terminated_seen)
    ended = _run_against_sync(venv, sync, actions, steps, 7, True, ("t", "reference", "diverged"), ("t", "reference", "diverged"))
    assert ended >= 4


@pytest.mark.parametrize(
    "config",
    [
        {"horizon": 0.01},
        {"horizon": 0.01, "integrator": "rk4", "measurement_noise": {"state_std": 0.1, "rate_std": 0.2}},
        {"horizon": 0.01, "initial_state": [-2.5, 2.0, 1.0, -3.0], "wind": {"amplitude": 8.0}},
    ],
)
@pytest.mark.parametrize("n", [1, 5])
def test_double_integrator_vector_env_bit_identical(config, n, rng):
    """Every sub-env draws its own wind field at each reset (and its sensor noise), as a single env does."""
    venv, sync = _pair(DI, n, config)
    assert isinstance(venv.unwrapped, DoubleIntegratorLemniscateVectorEnv)
    steps = 2 * venv.unwrapped.max_steps + 3
    keys = ("t", "disturbance", "reference", "tracking_error", "collided")
    _run_against_sync(venv, sync, lambda k: rng.uniform(-100.0, 100.0, (n, 2)), steps, 21, False, keys, ("t", "disturbance", "reference", "collided"))
    singles = [e.unwrapped for e in sync.envs]
    np.testing.assert_array_equal(venv.unwrapped.sensor.x, np.stack([e.sensor.x for e in singles]))
    np.testing.assert_array_equal(venv.unwrapped.sensor.xdot, np.stack([e.sensor.xdot for e in singles]))
    np.testing.assert_array_equal(venv.unwrapped.disturbance(venv.unwrapped.state), np.stack([e.disturbance(e.state) for e in singles]))


def test_double_integrator_sub_envs_draw_different_winds():
    venv = gym.make_vec(DI, num_envs=3, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    d = venv.unwrapped.disturbance(np.zeros((3, 4)))
    assert len({tuple(row) for row in d}) == 3


def test_partial_reset_and_seed_lists():
    """reset_mask resets only the masked sub-envs; a seed list seeds each one; a running generator is kept for seed None."""
    venv = gym.make_vec(DI, num_envs=3, vectorization_mode="vector_entry_point", config={"horizon": 0.05})
    base = venv.unwrapped
    venv.reset(seed=[5, 6, 7])
    for _ in range(4):
        venv.step(np.ones((3, 2)))
    before = base.state
    wind_before = base.disturbance(np.zeros((3, 4)))
    venv.reset(seed=[None, 9, None], options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(base.state[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(base.steps, [4, 0, 4])
    single = gym.make(DI)
    single.reset(seed=9)
    np.testing.assert_array_equal(base.state[1], single.unwrapped.state)
    np.testing.assert_array_equal(base.disturbance(np.zeros((3, 4)))[1], single.unwrapped.disturbance(np.zeros(4)))
    np.testing.assert_array_equal(base.disturbance(np.zeros((3, 4)))[[0, 2]], wind_before[[0, 2]])
    with pytest.raises(ConfigError, match="needs 3 seeds"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ConfigError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.ones(2, dtype=bool)})
    with pytest.raises(ConfigError, match="num_envs"):
        gym.make_vec(PW, num_envs=0, vectorization_mode="vector_entry_point")


@pytest.mark.parametrize("env_id", [PW, DI, "safe_envs/ShootTheGap-v0", "safe_envs/StochasticRobot-v0"])
def test_every_native_vector_env_passes_gymnasium_checks(env_id):
    """Gymnasium's space checks on reset/step outputs, and the shared base class."""
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, NativeVectorEnv)
    obs, info = venv.reset(seed=0)
    assert obs in venv.observation_space and obs.shape == (3,) + venv.single_observation_space.shape
    assert all(info[f"_{key}"].all() for key in info if not key.startswith("_"))
    obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
    assert obs in venv.observation_space
    assert reward.shape == terminated.shape == truncated.shape == (3,)
    assert reward.dtype == np.float64 and terminated.dtype == truncated.dtype == bool
