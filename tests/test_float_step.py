"""The float step (wrappers/float_step.py) of the FF-/RFF-CBF filters equals the general path bit for bit.

Stored study records (docs/intersection.md) must not depend on which path ran a step, so equality is
exact: the same action array and the same ``info["safety"]`` (values, residuals, status, fallback),
for random states where the QP is feasible and where it is not, and the same closed-loop
trajectories over several seeds, scenarios and filter options.
"""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from agents.registry import make_agent
from safe_envs.app.studies.intersection import simulate
from safe_envs.app.studies.base import trial_seed
from safe_envs.native import NATIVE_ENV
from wrappers import make_filter
from wrappers.filter import find_filter

ENV_ID = "safe_envs/Intersection-v0"


@pytest.fixture(autouse=True)
def _cpython_fused_step(monkeypatch):
    """This file checks the float step and the CPython fused step (the reference) with the native
    kernel off: that kernel is tests/test_intersection_native.py's, on small vehicle counts (a
    four-vehicle kernel takes ≈ 15 s to compile when not cached)."""
    monkeypatch.setenv(NATIVE_ENV, "0")


_SLACK = {"speed_slack": {"max": 1.0, "weight": 96.2361}}
#: the author-code profile's env settings (configs/intersection-author.yaml)
AUTHOR_ENV = {"omega_max": 4.0 * np.pi, "accel_max": 1000.0, "speed_constraint": "linear", "terminate_on_deadlock": False}

#: (filter, filter options, env options): the thesis-text rows and the author-code profile's rows
VARIANTS = [
    ("ff-cbf", {}, {}),
    ("rff-cbf", {}, {}),
    ("cbf", {}, {}),
    ("ff-cbf", {"alpha_mode": "h0_scaled"}, {}),
    ("rff-cbf", {"relaxation": {"saturated_rate": "kept"}}, {}),
    ("e-cbf", _SLACK, AUTHOR_ENV),
    ("ff-cbf", {"alpha_mode": "h0_scaled", **_SLACK}, AUTHOR_ENV),
    ("rff-cbf", {"relaxation": {"saturated_rate": "kept"}, **_SLACK}, AUTHOR_ENV),
]


def _pair(name: str, options: dict, record_timing: bool = False, **env_kwargs):
    """(float-step filter, general-path filter) on two identical envs."""
    envs = []
    for compiled in (True, False):
        env = make_filter(gym.make(ENV_ID, disable_env_checker=True, **env_kwargs), name, record_timing=record_timing, compile_step=compiled, **options)
        envs.append(env)
    return envs


def _random_state(rng, n: int) -> np.ndarray:
    """Vehicles in and around the box, some overlapping or closing fast (so some QPs are infeasible)."""
    z = np.empty(5 * n)
    for i in range(n):
        z[5 * i : 5 * i + 2] = rng.uniform(-8.0, 8.0, 2)
        z[5 * i + 2] = rng.uniform(-np.pi, np.pi)
        z[5 * i + 3] = rng.uniform(-0.6, 0.6)
        z[5 * i + 4] = rng.uniform(-1.0, 11.0)
    return z


def filters_agree_on_random_states(fast_env, general_env, seed: int, steps: int) -> list[str]:
    """Both filters on the same ``steps`` random states and nominals: the same action bytes and the same
    diagnostics (every float, exactly); returns the fast filter's statuses."""
    fast, general = find_filter(fast_env), find_filter(general_env)
    fast_env.reset(seed=0)
    general_env.reset(seed=0)
    n = fast_env.unwrapped.n_vehicles
    rng = np.random.default_rng(seed)
    statuses = []
    for _ in range(steps):
        x = _random_state(rng, n)
        u_nom = rng.uniform(-12.0, 12.0, 2 * n)
        u_f, d_f = fast.filter(0.0, x, u_nom)
        u_g, d_g = general.filter(0.0, x, u_nom)
        assert u_f.tobytes() == u_g.tobytes()
        assert repr(d_f) == repr(d_g)
        statuses.append(d_f["status"])
    return statuses


@pytest.mark.parametrize("name,options,env_options", VARIANTS)
def test_float_step_equals_the_general_path_on_random_states(name, options, env_options):
    fast_env, general_env = _pair(name, options, **env_options)
    fast, general = find_filter(fast_env), find_filter(general_env)
    assert fast.float_step is not None and general.float_step is None and general.compiled_step is None
    statuses = filters_agree_on_random_states(fast_env, general_env, seed=7, steps=200)
    # both branches of the float step are exercised: its own optimal steps and the handed-over failures
    assert 40 <= statuses.count("optimal") <= 160


def _trajectory_hash(env, seeds) -> str:
    policy = make_agent(None, env)
    base = env.unwrapped
    digest = hashlib.sha256()
    for seed in seeds:
        env.reset(seed=seed)
        policy.reset()
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(policy.act(base.state, base.t))
            done = terminated or truncated
            digest.update(base.state.tobytes())
            digest.update(info["safety"]["u_safe"].tobytes())
            digest.update(repr(info["safety"]["conditions"]).encode())
    return digest.hexdigest()


@pytest.mark.parametrize("scenario", ["straight", "left_turn"])
@pytest.mark.parametrize("name,options,env_options", VARIANTS[:3] + VARIANTS[-1:])
def test_closed_loop_is_unchanged_by_the_float_step(scenario, name, options, env_options):
    seeds = [trial_seed(0, k) for k in range(2)]
    fast_env, general_env = _pair(name, options, scenario=scenario, **env_options)
    assert find_filter(fast_env).float_step is not None
    assert _trajectory_hash(fast_env, seeds) == _trajectory_hash(general_env, seeds)


def test_study_trials_with_the_author_qp_roles_are_unchanged():
    """The vehicle-4 roles call the filter twice per step (two targets, one warm-started solver)."""
    key = {"scenario": "left_turn", "cbf": "rff-cbf", "trial": 0, "seed": trial_seed(0, 0)}
    roles = {"zero_target": [3], "non_communicating": [3]}
    common = dict(env_overrides={}, stop_on_infeasible=False, roles=roles)
    fast = simulate(key, filter_options={}, **common)
    general = simulate(key, filter_options={"rff-cbf": {"compile_step": False}}, **common)
    assert fast == general


def test_author_profile_trials_are_unchanged():
    """The author-code profile: the Ailon tracker, first-QP redraws, slacked linear speed rows."""
    cfg = {**AUTHOR_ENV, "reject_predicted_collisions": False}
    agent = {"name": "ailon-fxts", "first_T": 0.1}
    for k, cbf in enumerate(("ff-cbf", "rff-cbf")):
        key = {"scenario": "straight", "cbf": cbf, "trial": k, "seed": trial_seed(0, k)}
        options = {"ff-cbf": {"alpha_mode": "h0_scaled", **_SLACK}, "rff-cbf": {"relaxation": {"saturated_rate": "kept"}, **_SLACK}}[cbf]
        common = dict(env_overrides=cfg, stop_on_infeasible=True, agent=agent, roles={"zero_target": [3]}, redraw_on_first_qp_failure=True)
        fast = simulate(key, filter_options={cbf: options}, **common)
        general = simulate(key, filter_options={cbf: {**options, "compile_step": False}}, **common)
        assert fast == general


def test_float_step_is_taken_only_where_every_condition_has_float_rows():
    # compile_step=False: the general path only
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True), "e-cbf", record_timing=False, compile_step=False)
    assert find_filter(env).float_step is None
    # the turning prediction's rows are a numerical minimization, not float rows: the step asks, gets None
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True), "rff-cbf", record_timing=False, prediction="turning")
    filt = find_filter(env)
    env.reset(seed=0)
    base = env.unwrapped
    assert filt.float_step is not None and filt.float_step.step(base.t, base.state, np.zeros(8)) is None
    assert filt.float_step._declined  # and it does not try again at every step
    # a non-linear class-K α is not computed on floats by the same operations: no float rows
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True), "ff-cbf", record_timing=False, alpha="cubic:10")
    env.reset(seed=0)
    assert find_filter(env).float_step.step(0.0, env.unwrapped.state, np.zeros(8)) is None


def test_float_step_survives_a_copy():
    import copy

    env, _ = _pair("rff-cbf", {})
    clone = copy.deepcopy(env)
    filt, twin = find_filter(env), find_filter(clone)
    assert twin.float_step is not None and twin.float_step is not filt.float_step
    env.reset(seed=3)
    clone.reset(seed=3)
    x, u = env.unwrapped.state, np.full(8, 0.5)
    assert filt.filter(0.0, x, u)[0].tobytes() == twin.filter(0.0, x, u)[0].tobytes()
