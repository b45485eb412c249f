"""The env contract (ARCHITECTURE.md) over every registered id, bare and filtered."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_envs
from safe_envs.errors import ConfigError, InvalidActionError, UnknownNameError
from wrappers import filter_names, make_filter

ENV_IDS = safe_envs.env_ids()


def _make(env_id, **kw):
    return gym.make(env_id, disable_env_checker=True, **kw)


# Gymnasium's checker flags every unbounded Box as "probably too high/low" and every physical
# (non-[-1, 1]) action box; the state spaces here are unbounded by physics and the actions are in
# physical units unless normalize_actions: these two heuristics do not apply, nothing else is ignored
CHECKER_HEURISTICS = (
    pytest.mark.filterwarnings("ignore:.*A Box observation space (maximum|minimum) value is .*infinity:UserWarning"),
    pytest.mark.filterwarnings("ignore:.*For Box action spaces, we recommend using a symmetric and normalized space:UserWarning"),
)


def _with_checker_heuristics_ignored(test):
    for mark in CHECKER_HEURISTICS:
        test = mark(test)
    return test


@_with_checker_heuristics_ignored
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env_bare(env_id):
    check_env(_make(env_id, render_mode="rgb_array").unwrapped, skip_render_check=False)


@_with_checker_heuristics_ignored
@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version:UserWarning")  # the filter wrapper is what is checked
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("filter_name", filter_names())
def test_check_env_filtered(env_id, filter_name):
    """Every filter that applies to an env passes check_env; one that does not says why (ConfigError)."""
    try:
        env = make_filter(_make(env_id), filter_name, record_timing=False)  # timings differ run to run
    except ConfigError as exc:  # the name does not apply to this env: the error must say why
        assert filter_name in str(exc), str(exc)
        return
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_contract_and_determinism(env_id):
    env = _make(env_id)
    traj = []
    for _ in range(2):
        obs, info = env.reset(seed=7)
        assert set(info["constraints"]) == set(env.unwrapped.safety_spec.names)
        assert info["cost"] in (0.0, 1.0)
        env.action_space.seed(3)
        states = [env.unwrapped.state]
        for _ in range(20):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            states.append(env.unwrapped.state)
            assert info["cost"] == (1.0 if min(info["constraints"].values()) < 0 else 0.0)
        traj.append(np.array(states))
    np.testing.assert_array_equal(traj[0], traj[1])


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("wrapped", [False, True])
def test_bad_actions_raise_named_errors(env_id, wrapped):
    env = _make(env_id)
    if wrapped:
        env = make_filter(env, "none")
    env.reset(seed=0)
    shape = env.action_space.shape
    for bad in (np.full(shape, np.nan), np.full(shape, np.inf), np.zeros(shape[0] + 1), "left"):
        with pytest.raises(InvalidActionError):
            env.step(bad)


def test_unknown_filter_and_env_ids():
    env = _make(ENV_IDS[0])
    with pytest.raises(UnknownNameError, match="unknown filter"):
        make_filter(env, "no-such-filter")
    with pytest.raises(gym.error.Error):
        gym.make("safe_envs/NoSuchEnv-v0")


def test_unknown_config_key_and_malformed_yaml(tmp_path):
    with pytest.raises(ConfigError, match="unknown config key"):
        _make(ENV_IDS[0], no_such_key=1)
    bad = tmp_path / "bad.yaml"
    bad.write_text("dt: [1, 2\n")
    with pytest.raises(ConfigError, match="malformed YAML"):
        _make(ENV_IDS[0], config=str(bad))
    not_a_map = tmp_path / "list.yaml"
    not_a_map.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        _make(ENV_IDS[0], config=str(not_a_map))
    good = tmp_path / "good.yaml"
    good.write_text("horizon: 0.5\n")
    assert _make(ENV_IDS[0], config=str(good)).unwrapped.config["horizon"] == 0.5


def test_unknown_filter_option_is_an_error():
    with pytest.raises(ConfigError, match="unknown filters.cbf key"):
        make_filter(_make(ENV_IDS[0]), "cbf", no_such_option=3)


def test_normalized_actions_round_trip():
    env = _make(ENV_IDS[0], normalize_actions=True).unwrapped
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    u = env.safety_spec.input_bounds.upper * 0.3
    np.testing.assert_allclose(env.action_to_control(env.control_to_action(u)), u)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_rgb_array(env_id):
    env = _make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_make_filter_dispatches_vector_envs():
    from wrappers.vector_filter import VectorSafetyFilter

    venv = gym.make_vec("safe_envs/StochasticRobot-v0", num_envs=4, vectorization_mode="vector_entry_point")
    assert isinstance(make_filter(venv, "ra-cbf"), VectorSafetyFilter)


def test_wilson_interval_is_exact_at_the_ends():
    from safe_envs.app.studies.base import proportion_ci95

    assert proportion_ci95(0, 1000)[0] == 0.0 and proportion_ci95(1000, 1000)[1] == 1.0
    lo, hi = proportion_ci95(30, 100)
    assert lo < 0.3 < hi


def test_sync_vector_env_filters_each_sub_env_and_says_how():
    venv = gym.make_vec(ENV_IDS[0], num_envs=3, vectorization_mode="sync", wrappers=[lambda e: make_filter(e, "none")])
    venv.reset(seed=0)
    _, _, _, _, infos = venv.step(np.zeros(venv.action_space.shape))
    assert "safety" in infos
    with pytest.raises(ConfigError, match="wrappers="):
        make_filter(gym.make_vec(ENV_IDS[0], num_envs=2, vectorization_mode="sync"), "cbf")
