"""make_agent on a PettingZoo parallel env: the scenario's joint nominal policy, one slice per agent."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from agents.multi_agent import ParallelPolicy
from agents.registry import make_agent
from safe_envs.errors import ConfigError
from safe_envs.scenarios.intersection_parallel import parallel_env
from wrappers import make_filter


def test_parallel_policy_slices_the_joint_policy_and_drives_the_env():
    penv = parallel_env(horizon=0.5)
    policy = make_agent(None, penv)
    assert isinstance(policy, ParallelPolicy)
    joint = make_agent(None, gym.make("safe_envs/Intersection-v0", horizon=0.5, disable_env_checker=True))
    penv.reset(seed=3)
    policy.reset()
    joint.reset()
    steps = 0
    while penv.agents:
        x, t = penv.scene.state, penv.scene.t
        per_agent = policy.act(x, t)
        u = joint.act(x, t)
        np.testing.assert_array_equal(np.concatenate([per_agent[a] for a in penv.possible_agents]), u)
        actions = policy.actions()
        assert set(actions) == set(penv.agents)
        penv.step(actions)
        steps += 1
    assert steps == penv.scene.max_steps


def test_parallel_policy_on_the_decentralized_filter_env():
    env = make_filter(parallel_env(horizon=0.3), "cbf")
    policy = make_agent(None, env)
    env.reset(seed=0)
    policy.reset()
    while env.agents:
        _, _, _, _, infos = env.step(policy.actions())
        assert all("safety" in info for info in infos.values())


def test_a_foreign_parallel_env_is_a_config_error():
    class Foreign:
        possible_agents = ("a",)
        agents = ("a",)

    with pytest.raises(ConfigError, match="safe-envs parallel env"):
        make_agent(None, Foreign())
