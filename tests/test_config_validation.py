"""Every bad input of issue 10 gives a named error naming the key (safe_envs/config_schema.py and the
action/episode checks of safe_envs/env.py). Each case here was accepted, or raised a raw
ValueError/KeyError/NameError/UnicodeDecodeError, before."""

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from safe_envs.config_schema import Rule, check_value, infer_rule, positive
from safe_envs.errors import ConfigError, EpisodeOverError, InvalidActionError
from wrappers import make_filter

STG, SR, INT = "safe_envs/ShootTheGap-v0", "safe_envs/StochasticRobot-v0", "safe_envs/Intersection-v0"
NAN, INF = math.nan, math.inf

BAD_ENV_CONFIGS = [
    (SR, {"sigma": NAN}, "sigma"),
    (SR, {"sigma": [NAN, 0.1]}, "sigma"),
    (STG, {"theta_true": [NAN, 1.0]}, "theta_true"),
    (STG, {"k_delta": NAN}, "k_delta"),
    (STG, {"initial_state": [NAN, 0.0]}, "initial_state"),
    (SR, {"initial_state": [0.1, NAN]}, "initial_state"),
    (SR, {"noise_fraction": NAN}, "noise_fraction"),
    (SR, {"noise_fraction": -0.1}, "noise_fraction"),
    (STG, {"dt": INF}, "dt"),
    (STG, {"dt": "abc"}, "dt"),
    (STG, {"dt": 0.0}, "dt"),
    (STG, {"horizon": NAN}, "horizon"),
    (STG, {"u_max": -1.0}, "u_max"),
    (STG, {"u_max": NAN}, "u_max"),
    (INT, {"delta_s": -10.0}, "delta_s"),
    (INT, {"n_vehicles": 2.5}, "n_vehicles"),
    (STG, {"filters": None}, "filters"),
    (STG, {"normalize_actions": "yes"}, "normalize_actions"),
    (STG, {"theta_true": [1.0, 2.0, 3.0]}, "theta_true"),
    (STG, {"filter_facts": {"relaxed_rows": {"relaxation": {"delta_min": NAN}}}}, "delta_min"),
    (STG, {"filter_facts": {"clf": {"clf": {"settling_time": "abc"}}}}, "settling_time"),
]


@pytest.mark.parametrize("env_id,config,key", BAD_ENV_CONFIGS, ids=[f"{e.split('/')[1]}-{k}-{c[k] if k in c else ''}" for e, c, k in BAD_ENV_CONFIGS])
def test_bad_env_config_value_is_a_config_error_naming_the_key(env_id, config, key):
    with pytest.raises(ConfigError, match=key):
        gym.make(env_id, disable_env_checker=True, config=config)


def test_yaml_numbers_in_exponent_form_are_numbers(tmp_path):
    """PyYAML reads 1e-4 (no dot) as a string; the schema takes it as the number it means."""
    path = tmp_path / "dt.yaml"
    path.write_text("dt: 1e-4\n")
    env = gym.make(STG, disable_env_checker=True, config=str(path))
    assert env.unwrapped.dt == 1e-4


def test_binary_yaml_is_a_config_error(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigError, match="not UTF-8"):
        gym.make(STG, disable_env_checker=True, config=str(path))


@pytest.mark.parametrize("options", [{"delta_min": NAN}, {"delta_min": -1.0}, {"weight": 0.0}])
@pytest.mark.parametrize("name", ["cbf", "pro", "zha"])
def test_bad_relaxation_is_a_config_error(name, options):
    with pytest.raises(ConfigError, match="delta_min|weight"):
        make_filter(gym.make(STG, disable_env_checker=True), name, relaxation={"delta_min": 1.0, "weight": 10.0, **options})


def test_bad_relaxation_in_the_users_filters_map_is_a_config_error():
    """config["filters"][name] is the user's free map; the filter's conditions check what they read."""
    env = gym.make(STG, disable_env_checker=True, filters={"cbf": {"relaxation": {"delta_min": NAN, "weight": 10.0}}})
    with pytest.raises(ConfigError, match="delta_min"):
        make_filter(env, "cbf")


def test_control_weights_nan_is_a_config_error():
    with pytest.raises(ConfigError, match="control_weights"):
        make_filter(gym.make(STG, disable_env_checker=True), "cbf", control_weights=[NAN, 1.0])


def test_wrong_length_nominal_theta_is_a_config_error():
    with pytest.raises(ConfigError, match="nominal_theta"):
        make_filter(gym.make(STG, disable_env_checker=True), "cbf", nominal_theta=[1.0, 2.0, 3.0])


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_reset_initial_state_is_checked(env_id):
    env = gym.make(env_id, disable_env_checker=True)
    n = env.unwrapped.safety_spec.model.state_dim
    for bad in (np.full(n, NAN), np.zeros(n + 1), "x"):
        with pytest.raises(ConfigError, match="initial_state"):
            env.reset(seed=0, options={"initial_state": bad})


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
@pytest.mark.parametrize("kind", ["complex", "bool", "str", "object"])
def test_non_real_actions_are_rejected(env_id, kind):
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    shape = env.action_space.shape
    bad = {
        "complex": np.zeros(shape) + 1j,
        "bool": np.zeros(shape, dtype=bool),
        "str": np.full(shape, "1"),
        "object": np.array([None] * shape[0], dtype=object),
    }[kind]
    with pytest.raises(InvalidActionError, match="real numbers|numeric"):
        env.step(bad)


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_integer_actions_are_real_numbers(env_id):
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    env.step([0] * env.action_space.shape[0])


def test_stepping_after_the_episode_ended_raises():
    env = make_filter(gym.make(STG, disable_env_checker=True, horizon=3e-4), "cbf")
    env.reset(seed=0)
    for _ in range(3):
        *_, truncated, info = env.step(np.zeros(2))
    assert truncated and "safety_episode" in info
    with pytest.raises(EpisodeOverError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    env.step(np.zeros(2))  # a reset starts a new episode


def test_rule_inference_and_messages():
    assert infer_rule(1.0).kind == "number" and infer_rule(True).kind == "bool" and infer_rule([[1.0, 2.0]]).ndim == 2
    assert infer_rule(["a", "b"]).kind == "any" and infer_rule(None).kind == "any"
    with pytest.raises(ConfigError, match=r"config.x must be a finite number > 0, got -1"):
        check_value(positive(), -1, "config.x")
    with pytest.raises(ConfigError, match="shape"):
        check_value(Rule("array", shape=(2,)), [1.0, 2.0, 3.0], "config.y")
    with pytest.raises(ConfigError):
        check_value(Rule("number"), True, "config.z")  # a bool is not a number here
    check_value(Rule("array", shape=(None, 2), optional=True), None, "config.w")
