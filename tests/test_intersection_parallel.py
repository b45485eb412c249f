"""The PettingZoo intersection: API tests, decentralized filters (2.7), rover configuration."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import safe_envs
from agents.registry import make_agent
from safe_envs.config import configs_dir
from safe_envs.errors import ConfigError, InvalidActionError
from safe_envs.scenarios.intersection_parallel import parallel_env
from wrappers import make_filter


def test_registered_in_pettingzoo():
    assert "safe_envs/Intersection-v0" in safe_envs.parallel_env_ids()
    from pettingzoo.env_registry.registration import parallel_registry

    assert "safe_envs/Intersection-v0" in parallel_registry


def test_parallel_api():
    parallel_api_test(parallel_env(horizon=2.0), num_cycles=300)


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env(horizon=1.0), num_cycles=50)


def test_bad_actions_raise_named_errors():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(InvalidActionError):
        env.step({"vehicle_0": np.zeros(2)})
    with pytest.raises(InvalidActionError):
        env.step({a: np.full(2, np.nan) for a in env.agents})


def _run(env, policy_env, seed):
    policy = make_agent(None, policy_env)
    env.reset(seed=seed)
    worst, feasible = np.inf, 0
    scene = policy_env.unwrapped
    while env.agents:
        u = policy.act(scene.state, scene.t)
        out = env.step({a: u[2 * i : 2 * i + 2] for i, a in enumerate(env.possible_agents)})
        for info in out[4].values():
            if info["safety"]["status"] == "optimal":
                feasible += 1
                worst = min([worst] + [v for k, v in info["constraints"].items() if k.startswith("h0")])
    return worst, feasible


@pytest.mark.parametrize("filter_name", ["cbf", "ff-cbf", "rff-cbf"])
def test_centralized_and_decentralized_on_the_same_seed_are_both_safe(filter_name):
    """Same scene and seed: the joint Gym env with the centralized QP and the PettingZoo env with one QP per vehicle."""
    import gymnasium as gym

    for seed in (0, 1):
        central = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True), filter_name)
        policy = make_agent(None, central)
        central.reset(seed=seed)
        c_min, done = np.inf, False
        while not done:
            _, _, term, trunc, info = central.step(policy.act(central.unwrapped.state, central.unwrapped.t))
            done = term or trunc
            c_min = min(c_min, min(v for k, v in info["constraints"].items() if k.startswith("h0")))
        penv = make_filter(parallel_env(), filter_name)
        d_min, feasible = _run(penv, penv.env.scene, seed)
        assert feasible > 100
        assert c_min >= -1e-2 and d_min >= -1e-2, (c_min, d_min)


def test_decentralized_rows_use_only_the_ego_input():
    penv = make_filter(parallel_env(), "rff-cbf")
    penv.reset(seed=0)
    filt = penv.filters["vehicle_2"]
    view = penv.env.agent_env("vehicle_2")
    assert view.control_indices == [4, 5]
    assert set(view.safety_spec.names) == {"speed_2", "h0_0_2", "h0_1_2", "h0_2_3"}
    (P, q, A, b, lb, ub), _ = filt.build_qp(view.t, view.state, np.zeros(8))
    assert A.shape[1] == 2  # the QP decides only [ω_2, a_2] (2.7)


def test_rover_configuration_runs_decentralized():
    """The 5-rover experiment (§2.3.2) in simulation: runs, every feasible step keeps h0 ≥ 0."""
    penv = make_filter(parallel_env(config=str(configs_dir() / "rovers.yaml"), horizon=6.0), "rff-cbf")
    assert len(penv.possible_agents) == 5
    worst, feasible = _run(penv, penv.env.scene, 0)
    assert feasible > 100
    assert worst >= -1e-2


def test_rovers_reach_their_goals_and_the_signed_low_speed_rule_stalls_them():
    """§2.3.2 in simulation: with the thesis's Appendix-A low-speed rule (a⁰ = ‖μ‖) all five rovers
    reach their goals; the author's ±‖μ‖ asks a slow rover whose goal is behind it to reverse, which
    the no-reverse constraint (2.9) forbids while ω⁰ = 0 keeps it from turning — it stalls, far from
    every other rover (docs/intersection.md, "Rover configuration")."""
    for signed in (False, True):
        penv = make_filter(parallel_env(config=str(configs_dir() / "rovers.yaml")), "rff-cbf")
        scene = penv.env.scene
        policy = make_agent(None, scene)
        for tracker in policy.trackers:
            tracker.signed_low_speed = signed
        penv.reset(seed=0)
        while penv.agents:
            u = policy.act(scene.state, scene.t)
            penv.step({a: u[2 * i : 2 * i + 2] for i, a in enumerate(penv.possible_agents)})
        if not signed:
            assert all(scene.exited) and not scene.deadlock
        else:
            assert scene.deadlock
            z = scene.state.reshape(5, 5)
            for i in (k for k, e in enumerate(scene.exited) if not e):
                others = [j for j in range(5) if j != i]
                assert min(np.hypot(*(z[i, :2] - z[j, :2])) for j in others) > 1.0  # not blocked by a neighbour
                assert abs(z[i, 4]) < 0.1  # below the low-speed threshold, where ω⁰ = 0


def test_filter_needs_an_agent_view():
    class NoViews:
        possible_agents = ["a"]

    with pytest.raises(ConfigError):
        make_filter(NoViews(), "rff-cbf")
