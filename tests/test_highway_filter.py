"""The ra-cbf filter on HighwayMerge-v0: 11 cascaded RA-CBF rows, stacked = per-constraint, safety on feasible steps."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("highway_env")

import safe_envs  # noqa: E402,F401
from agents import make_agent  # noqa: E402
from safe_envs.app.studies.highway_merge import make_env  # noqa: E402
from wrappers import make_filter  # noqa: E402
from wrappers.cbf.cascaded_risk import StackedRiskAwareCBF  # noqa: E402
from wrappers.cbf.stochastic import RiskAwareCBF  # noqa: E402


def test_ra_cbf_has_11_cascaded_rows_with_table_5_5():
    env = make_filter(gym.make("safe_envs/HighwayMerge-v0", disable_env_checker=True), "ra-cbf")
    (cond,) = env.conditions
    assert isinstance(cond, StackedRiskAwareCBF) and len(cond.members) == 11
    road, *collisions = cond.members
    assert road.levels == (0.2, 0.4, 0.6, 0.8, 1.0) and road.rho_d == (0.001, 0.1, 0.25, 0.5, 0.6)
    assert all(c.rho_d == (0.05, 0.15, 0.4, 0.5, 0.6) for c in collisions)
    assert road.barrier.kind == "exponential" and road.barrier.gain == 1.0  # B = e^{−h}
    # α(h) = h of (5.12) is the scenario's own (pinned in its filter facts, not the ra-cbf builder's default)
    assert np.isclose(cond.alpha(np.array([2.0]))[0], 2.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert len(info["safety"]["conditions"]) == 11


def test_stacked_rows_equal_the_per_constraint_conditions():
    """One vectorized condition gives the same QP rows (hence the same actions) as 11 RiskAwareCBF conditions."""
    stacked = make_filter(gym.make("safe_envs/HighwayMerge-v0", disable_env_checker=True), "ra-cbf")
    single = make_filter(gym.make("safe_envs/HighwayMerge-v0", disable_env_checker=True), "ra-cbf", stacked=False)
    assert len(single.conditions) == 11 and all(isinstance(c, RiskAwareCBF) for c in single.conditions)
    policy = make_agent(None, stacked)
    stacked.reset(seed=5)
    single.reset(seed=5)
    for _ in range(80):
        u = policy.act(stacked.unwrapped.state, stacked.unwrapped.t)
        _, _, _, _, a = stacked.step(u)
        _, _, _, _, b = single.step(u)
        np.testing.assert_allclose(a["safety"]["u_safe"], b["safety"]["u_safe"], rtol=0, atol=1e-9)
        for label, row in a["safety"]["conditions"].items():
            assert abs(row["value"] - b["safety"]["conditions"][label]["value"]) < 1e-9
    np.testing.assert_allclose(stacked.unwrapped.state, single.unwrapped.state, atol=1e-9)


def _check_safety(seeds, horizon):
    env, policy = make_env({"sigma": [0.0, 0.0], "horizon": horizon}, "batched", "ra-cbf")
    base = env.unwrapped
    checked = 0
    for seed in seeds:
        env.reset(seed=1000 + seed)
        previous_optimal = False
        while True:
            _, _, term, trunc, info = env.step(policy.act(base.state, base.t))
            if previous_optimal:
                assert min(info["constraints"].values()) >= -1e-6
                checked += 1
            previous_optimal = info["safety"]["status"] == "optimal"
            if term or trunc:
                break
        assert not info["collided"]
    return checked


def test_safe_on_feasible_steps_without_noise():
    """σ = 0: on every step after one whose QP was optimal, every barrier h_i ≥ −1e-6."""
    assert _check_safety([1000], 2.0) > 150


@pytest.mark.slow
def test_safe_on_feasible_steps_without_noise_over_random_traffic():
    """The same over whole episodes of 10 random traffic draws."""
    assert _check_safety(range(1001, 1011), 4.0) > 3000
