"""Stable-Baselines3 behind a safety filter (the optional 'rl' extra; CI installs it)."""

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.registry import make_agent  # noqa: E402
from agents.sb3 import EPISODE_KEYS, SB3Policy, make_training_env, train  # noqa: E402
from safe_envs.app.rollout import run_episode  # noqa: E402
from wrappers import make_filter  # noqa: E402

ENV = "safe_envs/ShootTheGap-v0"
SMALL = {"dt": 0.01, "horizon": 0.5}
PPO_SMALL = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}


def test_sb3_env_checker_accepts_filtered_env():
    from stable_baselines3.common.env_checker import check_env

    check_env(make_training_env(ENV, "blr", SMALL), warn=True)


def test_train_save_load_and_evaluate_behind_the_filter(tmp_path):
    run = train(ENV, "blr", "PPO", timesteps=128, seed=0, out=tmp_path, env_kwargs=SMALL, algorithm_options=PPO_SMALL)
    path = run.model
    assert path.exists() and run.figure == tmp_path / "training.png" and run.figure.exists()
    assert run.episodes == 2 and run.vec_env == "dummy"  # one env: auto takes the single filter
    header = (tmp_path / "monitor.csv").read_text().splitlines()[1]
    assert all(k in header for k in EPISODE_KEYS)
    assert json.loads((tmp_path / "training.json").read_text())["env_kwargs"] == SMALL

    env = make_filter(gym.make(ENV, normalize_actions=True, **SMALL), "blr")
    policy = make_agent("sb3", env, path=path)
    assert isinstance(policy, SB3Policy)
    ep = run_episode(env, policy, seed=1)
    # the learned nominal acts in [-1, 1]²; the filter maps it to physical units and keeps it safe
    assert np.all(np.abs(ep.u_nominal) <= 2.5 + 1e-9)
    assert all(s == "optimal" for s in ep.status)
    assert ep.min_constraint >= -1e-4


def test_sb3_policy_needs_a_model():
    from safe_envs.errors import ConfigError

    with pytest.raises(ConfigError):
        SB3Policy()
