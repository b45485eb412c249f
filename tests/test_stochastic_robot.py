"""StochasticRobot-v0 (Example 5.1): noise conventions, native vector env, batched filters."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from safe_envs.errors import InvalidActionError
from safe_envs.vector.stochastic_robot import StochasticRobotVectorEnv
from wrappers import make_filter
from wrappers.vector_filter import make_vector_filter

ENV_ID = "safe_envs/StochasticRobot-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


def _venv(n, **kw):
    return gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)


def test_example_5_1_numbers():
    base = _env().unwrapped
    spec = base.safety_spec
    assert base.dt == 0.001 and base.max_steps == 1000
    assert base.barrier(base.reset(seed=0)[0]) == pytest.approx(0.5)
    np.testing.assert_allclose(spec.model.diffusion(np.zeros(2)), np.diag([0.003, 0.003]))
    np.testing.assert_allclose(spec.input_bounds.upper, [10.0, 10.0])
    # default: the faithful Euler–Maruyama simulation of (5.9), so the stated σ is the effective one
    assert base.config["noise_convention"] == "euler_maruyama"
    assert _env(model_diffusion="effective").unwrapped.safety_spec.model.sigma[0] == pytest.approx(0.003)
    per_step = _env(noise_convention="per_step", model_diffusion="effective").unwrapped
    assert per_step.safety_spec.model.sigma[0] == pytest.approx(0.003 / math.sqrt(0.001))


@pytest.mark.parametrize("convention,std", [("per_step", 0.003), ("euler_maruyama", 0.003 * math.sqrt(0.001))])
def test_noise_convention_increment_std(convention, std):
    env = _env(noise_convention=convention, horizon=5.0)
    env.reset(seed=1)
    xs = [env.unwrapped.state]
    for _ in range(5000):
        env.step(np.zeros(2))
        xs.append(env.unwrapped.state)
    increments = np.diff(np.asarray(xs), axis=0)
    assert np.std(increments) == pytest.approx(std, rel=0.05)


@pytest.mark.parametrize("convention", ["per_step", "euler_maruyama"])
def test_vector_env_bit_identical_to_single_envs(convention, rng):
    """Same seeds and actions: every sub-env's states equal a single env's, across NEXT_STEP autoresets."""
    n, steps, horizon = 5, 130, 0.05  # 50-step episodes: two autoresets inside the run
    venv = _venv(n, noise_convention=convention, horizon=horizon)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    actions = rng.uniform(-12, 12, size=(steps, n, 2))
    obs, _ = venv.reset(seed=[40 + 3 * i for i in range(n)])
    vec_obs, vec_rew, vec_done = [obs], [], []
    for k in range(steps):
        obs, rew, term, trunc, _ = venv.step(actions[k])
        vec_obs.append(obs)
        vec_rew.append(rew)
        vec_done.append(term | trunc)
    vec_obs = np.asarray(vec_obs)
    for i in range(n):
        env = _env(noise_convention=convention, horizon=horizon)
        o, _ = env.reset(seed=40 + 3 * i)
        single = [o]
        done = False
        for k in range(steps):
            if done:
                o, _ = env.reset()
                done = False
            else:
                o, r, term, trunc, _ = env.step(actions[k, i])
                done = term or trunc
                assert r == vec_rew[k][i] and done == vec_done[k][i]
            single.append(o)
        np.testing.assert_array_equal(np.asarray(single), vec_obs[:, i])


def test_vector_env_api(rng):
    venv = _venv(4)
    assert isinstance(venv, StochasticRobotVectorEnv)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, 2) and venv.observation_space.shape == (4, 2) and venv.action_space.shape == (4, 2)
    obs, rew, term, trunc, info = venv.step(np.zeros((4, 2)))
    assert rew.shape == term.shape == trunc.shape == (4,)
    assert info["constraints"]["safe_set"].shape == (4,) and info["_constraints"].all() and info["_cost"].all()
    np.testing.assert_array_equal(info["cost"], (info["constraints"]["safe_set"] < 0).astype(float))
    for bad in (np.full((4, 2), np.nan), np.zeros((3, 2)), "left"):
        with pytest.raises(InvalidActionError):
            venv.step(bad)
    # a partial reset re-seeds and resets only the masked sub-envs
    before = venv.unwrapped.state
    mask = np.array([True, False, False, True])
    obs, _ = venv.reset(seed=[9, 9, 9, 9], options={"reset_mask": mask})
    np.testing.assert_array_equal(obs[~mask], before[~mask])
    np.testing.assert_array_equal(obs[mask], np.tile(venv.unwrapped.config["initial_state"], (2, 1)))
    frame = _venv(3, render_mode="rgb_array")
    frame.reset(seed=0)
    assert frame.render().dtype == np.uint8


@pytest.mark.parametrize(
    "name,options",
    [
        ("s-cbf", {}),
        ("s-cbf", {"alpha": 10.0, "beta": 4.0}),
        ("ra-cbf", {}),
        ("ra-cbf", {"rho_d": 0.505, "model_diffusion": "effective"}),
        ("ra-cbf", {"levels": [0.7, 1.0], "rho_d": [0.2, 0.5], "gamma": None}),
        ("ra-cbf", {"second_order_integral": True, "alpha": "linear:1000"}),
    ],
)
def test_batched_filter_matches_single_filter(name, options):
    env_kw = {"horizon": 0.3}
    if "model_diffusion" in options:
        options = dict(options)
        env_kw["model_diffusion"] = options.pop("model_diffusion")
    n = 4
    venv = make_vector_filter(_venv(n, **env_kw), name, **options)
    obs, _ = venv.reset(seed=100)
    goal = np.array([2.0, 2.0])
    states, u_safe = [obs], []
    for _ in range(venv.unwrapped.max_steps):
        obs, _, _, _, info = venv.step(np.clip(-2.0 * (obs - goal), -10, 10))
        states.append(obs)
        u_safe.append(info["safety"]["u_safe"])
    states, u_safe = np.asarray(states), np.asarray(u_safe)
    for i in range(n):
        env = make_filter(_env(**env_kw), name, **options)
        o, _ = env.reset(seed=100 + i)
        xs, us = [o], []
        for _ in range(env.unwrapped.max_steps):
            o, _, _, _, info = env.step(np.clip(-2.0 * (o - goal), -10, 10))
            xs.append(o)
            us.append(info["safety"]["u_safe"])
        np.testing.assert_allclose(np.asarray(xs), states[:, i], atol=1e-12, rtol=0)
        np.testing.assert_allclose(np.asarray(us), u_safe[:, i], atol=1e-10, rtol=0)


def test_batched_filter_diagnostics_and_fallback():
    # α = 1000, β = 0 asks L_g B·u ≤ −500 at B = 0.5, beyond what |u| ≤ 10 can give: infeasible everywhere
    venv = make_vector_filter(_venv(3), "s-cbf", alpha=1000.0, beta=0.0)
    obs, _ = venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.zeros((3, 2)))
    safety = info["safety"]
    assert set(safety) >= {"u_nominal", "u_safe", "intervened", "status", "fallback", "solve_time_s", "conditions"}
    assert (safety["status"] == "infeasible").all() and (safety["fallback"] == "relax").all()
    # "relax" in the limit: the box corner that most decreases B (L_g B = 2z/R² points along +x here)
    np.testing.assert_array_equal(safety["u_safe"][:, 0], -10.0)
    with pytest.raises(Exception, match="closed form"):
        make_vector_filter(_venv(2), "s-cbf", solver="daqp")
