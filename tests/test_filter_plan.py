"""The filter plan (issue 9): filters are data, one registry, one diagnostics definition, layering."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction

import safe_envs
from safe_envs.errors import ConfigError, UnknownNameError
from wrappers import make_filter
from wrappers.filter import SafetyFilter
from wrappers.plan import FilterPlan, QPOptions
from wrappers.registry import ESTIMATORS, FILTERS, describe_estimators, describe_filters, make_plan

STG = "safe_envs/ShootTheGap-v0"


@pytest.fixture
def toy_filter():
    FILTERS.register("toy-ceiling", "toy_filter:plan_ceiling", "keeps x₀ below a ceiling (a test's own filter)")
    yield "toy-ceiling"
    FILTERS.unregister("toy-ceiling")


def test_a_filter_registered_from_outside_the_package_works_everywhere(toy_filter):
    assert toy_filter in describe_filters()
    env = make_filter(gym.make(STG, disable_env_checker=True, initial_state=[1.0, -3.0]), toy_filter, ceiling=1.2, record_timing=False)
    env.reset(seed=0)
    for _ in range(50):
        _, _, _, _, info = env.step(np.array([2.5, 0.0]))  # drives x₀ up, against the ceiling
        assert info["safety"]["status"] == "optimal"
    assert env.unwrapped.state[0] <= 1.2 + 1e-9
    assert info["safety"]["intervened"]
    # composes with a registered filter into one QP
    both = make_filter(gym.make(STG, disable_env_checker=True), f"{toy_filter}+blr")
    assert [c.name for c in both.conditions][0] == "ceiling" and len(both.conditions) > 1


def test_registering_twice_or_a_malformed_name_is_refused(toy_filter):
    with pytest.raises(ConfigError, match="already registered"):
        FILTERS.register(toy_filter, "toy_filter:plan_ceiling", "again")
    with pytest.raises(ConfigError):
        FILTERS.register("a+b", "toy_filter:plan_ceiling", "composite names are not names")


def test_list_advertises_exactly_what_resolves():
    for name in FILTERS:
        assert callable(FILTERS.load(name)), name
    env = gym.make(STG, disable_env_checker=True)
    for name in ESTIMATORS:
        entry = ESTIMATORS.get(name)
        assert callable(entry.load())
        assert name in describe_estimators()
        if entry.extra["robust_adaptive"]:
            filt = make_filter(env, "robust-adaptive-cbf", estimator=name)
            assert type(filt.estimators[0]) is entry.load()
        else:
            with pytest.raises(ConfigError, match="error box"):
                make_filter(env, "robust-adaptive-cbf", estimator=name)
        env = gym.make(STG, disable_env_checker=True)


def test_bad_names_and_non_safe_envs_envs_give_clear_errors():
    env = gym.make(STG, disable_env_checker=True)
    for bad in (None, 3, "nope", "cbf+", "+cbf"):
        with pytest.raises(UnknownNameError):
            make_filter(env, bad)
    with pytest.raises(ConfigError, match="safe-envs environment"):
        make_filter(gym.make("CartPole-v1"), "cbf")
    with pytest.raises(ConfigError, match="Gymnasium env"):
        make_filter(object(), "cbf")


def test_composite_plan_is_the_sum_of_its_parts():
    env = gym.make(STG, disable_env_checker=True)
    blr, cbf = make_plan(env, "blr"), make_plan(env, "cbf")
    both = make_plan(env, "blr+cbf")
    assert both.name == "blr+cbf"
    assert len(both.conditions) == len(blr.conditions) + len(cbf.conditions)
    assert both.qp == blr.qp
    summed = blr + cbf
    assert [type(c) for c in summed.conditions] == [type(c) for c in both.conditions]


def test_every_registered_env_publishes_facts_not_filter_names():
    """The env layer does not know filter names: no scenario pre-fills config["filters"]."""
    for env_id in safe_envs.env_ids():
        env = gym.make(env_id, disable_env_checker=True)
        assert env.unwrapped.config["filters"] == {}, env_id
        assert isinstance(env.unwrapped.filter_facts, dict)
        for group, facts in env.unwrapped.filter_facts.items():
            assert isinstance(group, str) and isinstance(facts, dict), (env_id, group)
            assert group not in FILTERS, f"{env_id} publishes facts under a filter name {group!r}"


def test_user_filter_options_in_the_env_config_override_the_facts():
    env = gym.make(STG, disable_env_checker=True, filters={"cbf": {"relaxation": {"delta_min": 2.0}}})
    plan = make_plan(env, "cbf")
    relaxed = [c for c in plan.conditions if type(c).__name__ == "RelaxedCBF"][0]
    assert relaxed.delta_min == 2.0 and relaxed.weight == 10.0  # the rest from the scenario's facts


def test_the_env_layer_imports_no_filter_agent_or_application_code():
    code = (
        "import sys, gymnasium as gym, safe_envs\n"
        "for i in safe_envs.env_ids():\n"
        "    e = gym.make(i, disable_env_checker=True); e.reset(seed=0); e.step(e.action_space.sample())\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('wrappers', 'agents') or m.startswith('safe_envs.app'))\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(__import__("pathlib").Path(__file__).parents[1]))
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_filter_maps_actions_through_an_action_wrapper_below_it():
    """Under RescaleAction the filter sees the physical control and applies the same safe control."""
    def run(wrapped: bool):
        env = gym.make(STG, disable_env_checker=True)
        if wrapped:
            env = RescaleAction(env, -1.0, 1.0)
        env = make_filter(env, "blr", record_timing=False)
        env.reset(seed=0)
        us = []
        for _ in range(20):
            a = np.array([0.4, -0.8])  # physical: 0.4·2.5, −0.8·2.5 when rescaled
            _, _, _, _, info = env.step(a if wrapped else a * 2.5)
            us.append(info["safety"]["u_safe"])
        return np.array(us), env.unwrapped.state

    (u_a, x_a), (u_b, x_b) = run(True), run(False)
    np.testing.assert_allclose(u_a, u_b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x_a, x_b, rtol=0, atol=1e-12)


def test_a_filter_refuses_an_action_wrapper_it_cannot_invert():
    env = gym.wrappers.TransformAction(gym.make(STG, disable_env_checker=True), lambda a: a**3, None)
    with pytest.raises(ConfigError, match="no inverse"):
        make_filter(env, "cbf")


def test_safety_filter_takes_a_plan_and_copies_through_the_spec():
    env = SafetyFilter(gym.make(STG, disable_env_checker=True), make_plan(gym.make(STG, disable_env_checker=True), "blr"))
    copy = env.spec.make()
    assert isinstance(copy, SafetyFilter) and copy is not env and copy.conditions[0] is not env.conditions[0]
    with pytest.raises(TypeError, match="FilterPlan"):
        SafetyFilter(gym.make(STG, disable_env_checker=True), [])
    assert FilterPlan("x", ()).qp == QPOptions()


def test_reset_with_a_seed_repeats_a_daqp_trajectory_bit_for_bit():
    """The persistent DAQP model's warm start is cleared on reset: a reused env equals a fresh one."""
    def episode(env):
        env.reset(seed=3)
        return np.array([env.step(np.zeros(2))[4]["safety"]["u_safe"] for _ in range(40)])

    reused = make_filter(gym.make(STG, disable_env_checker=True), "blr", compile_step=False)
    episode(reused)
    again = episode(reused)
    fresh = episode(make_filter(gym.make(STG, disable_env_checker=True), "blr", compile_step=False))
    assert np.array_equal(again, fresh)


def test_pettingzoo_filter_reports_episode_totals_on_each_agents_last_step():
    pettingzoo = pytest.importorskip("pettingzoo")
    penv = make_filter(pettingzoo.make("parallel", "safe_envs/Intersection-v0", horizon=0.5), "rff-cbf", record_timing=False)
    obs, infos = penv.reset(seed=0)
    last = {}
    steps = 0
    while penv.agents:
        actions = {a: np.zeros(2) for a in penv.agents}
        obs, rewards, terms, truncs, infos = penv.step(actions)
        steps += 1
        for agent in actions:
            if terms[agent] or truncs[agent]:
                last[agent] = infos[agent]
            else:
                assert "safety_episode" not in infos[agent]
    assert set(last) == set(penv.possible_agents)
    for agent, info in last.items():
        totals = info["safety_episode"]
        assert set(totals) == {"steps", "interventions", "infeasible_steps", "cost_sum"}
        assert 0 < totals["steps"] <= steps
