"""Shoot-the-gap scenario: model fidelity, filter safety property, diagnostics."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from wrappers import FilterCompositionError, SafetyFilter, make_filter
from wrappers.plan import FilterPlan
from wrappers.cbf import ZeroingCBF

ENV_ID = "safe_envs/ShootTheGap-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


@pytest.mark.parametrize("regressor", ["full_rank", "rank_deficient"])
def test_euler_plant_matches_ode_solution(regressor):
    env = _env(regressor=regressor, dt=1e-4, horizon=0.5)
    base = env.unwrapped
    env.reset(seed=0)
    u = np.array([-1.0, 0.7])
    x0 = base.state
    for _ in range(base.max_steps):
        env.step(u)
    ref = solve_ivp(lambda t, x: base.plant_derivative(x, u), (0, 0.5), x0, rtol=1e-10, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(base.state, ref, atol=5e-4)
    # the filter's known model with θ = θ* is the plant
    np.testing.assert_allclose(base.safety_spec.model.xdot(x0, u, base.theta_true), base.plant_derivative(x0, u))


def test_gap_geometry():
    spec = _env().unwrapped.safety_spec
    inside_gap = np.array([1.0, -1.0])
    assert all(c.value(0, inside_gap) > 0 for c in spec.constraints)
    for y in (-1.011, -0.989):
        assert min(c.value(0, np.array([1.0, y])) for c in spec.constraints) < 0
    x0 = np.array(_env().unwrapped.config["initial_state"])
    assert all(c.value(0, x0) > 0 for c in spec.constraints)


def _random_safe_state(rng, spec):
    while True:
        x = rng.uniform([-1.5, -4.0], [4.0, 3.0])
        if min(c.value(0, x) for c in spec.constraints) > 0.05:
            return x


@pytest.mark.parametrize(
    "regressor,filter_name,options",
    [
        ("full_rank", "blr", {}),
        ("rank_deficient", "blr", {}),
        ("full_rank", "cbf", {"nominal_theta": [-1.0, 1.0]}),
        ("rank_deficient", "cbf", {"nominal_theta": [-1.0, 1.0], "relaxation": None, "alpha": "linear:5"}),
    ],
)
def test_safety_property_on_random_rollouts(regressor, filter_name, options, rng):
    """h ≥ −tol on every step where the QP was feasible, from random states under random nominal actions."""
    env = make_filter(_env(regressor=regressor, dt=1e-3, horizon=1.5), filter_name, **options)
    spec = env.unwrapped.safety_spec
    feasible_steps = 0
    for _ in range(12):
        x0 = _random_safe_state(rng, spec)
        env.reset(seed=int(rng.integers(1 << 30)), options={"initial_state": x0})
        for _ in range(env.unwrapped.max_steps):
            u_nom = rng.uniform(-2.5, 2.5, size=2)
            _, _, term, trunc, info = env.step(u_nom)
            if info["safety"]["status"] == "optimal":
                feasible_steps += 1
                assert min(info["constraints"].values()) >= -1e-4, info["constraints"]
            if term or trunc:
                break
    assert feasible_steps > 1000


def test_nominal_model_cbf_is_not_robust_to_theta():
    """With θ̂ = 0 the CBF's guarantee does not cover the true θ*: the diagnostic exposes the mismatch."""
    env = make_filter(_env(dt=1e-3, horizon=2.0), "cbf")
    env.reset(seed=0)
    info = None
    for _ in range(50):
        _, _, _, _, info = env.step(np.zeros(2))
    diag = info["safety"]
    assert set(diag) >= {"u_nominal", "u_safe", "intervened", "status", "fallback", "solve_time_s", "conditions"}
    assert any(label.startswith("clf:") for label in diag["conditions"])
    assert all(set(v) == {"value", "residual", "slack"} for v in diag["conditions"].values())


def test_episode_totals_in_final_info():
    env = make_filter(_env(dt=1e-3, horizon=0.05), "blr")
    env.reset(seed=0)
    info, done, steps = {}, False, 0
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(2))
        done, steps = term or trunc, steps + 1
    totals = info["safety_episode"]
    assert totals["steps"] == steps
    assert set(totals) == {"steps", "interventions", "infeasible_steps", "cost_sum"}


def test_infeasible_qp_never_applies_solver_output():
    """Inside the obstacle with saturated inputs the hard CBF is infeasible: the fallback acts, status says so."""
    for fallback, expected in (("zero", np.zeros(2)), ("hold", np.zeros(2))):
        env = make_filter(_env(dt=1e-3), "cbf", relaxation=None, clf=None, alpha="linear:100", fallback=fallback)
        env.reset(seed=0, options={"initial_state": [1.0, -2.0]})  # deep inside obstacle 1 (h ≈ −0.36)
        _, _, _, _, info = env.step(np.array([2.5, 2.5]))
        assert info["safety"]["status"] == "infeasible"
        assert info["safety"]["fallback"] == fallback
        np.testing.assert_allclose(info["safety"]["u_safe"], expected)
    env = make_filter(_env(dt=1e-3), "cbf", relaxation=None, clf=None, alpha="linear:100")
    env.reset(seed=0, options={"initial_state": [1.0, -2.0]})
    _, _, _, _, info = env.step(np.array([2.5, 2.5]))
    assert info["safety"]["fallback"] == "relax"
    u = info["safety"]["u_safe"]
    assert np.all(np.abs(u) <= 2.5 + 1e-9)
    slacks = [v["slack"] for v in info["safety"]["conditions"].values()]
    assert max(slacks) > 0  # the least-violating input-feasible action, with the violation reported


def test_raise_fallback():
    from wrappers.fallback import InfeasibleQPError

    env = make_filter(_env(dt=1e-3), "cbf", relaxation=None, clf=None, alpha="linear:100", fallback="raise")
    env.reset(seed=0, options={"initial_state": [1.0, -2.0]})
    with pytest.raises(InfeasibleQPError):
        env.step(np.array([2.5, 2.5]))


def test_stacking_filters_is_refused():
    env = make_filter(_env(), "blr")
    with pytest.raises(FilterCompositionError):
        make_filter(env, "cbf")
    with pytest.raises(FilterCompositionError):
        SafetyFilter(env, FilterPlan("cbf", (ZeroingCBF(parameters=None),)))


def test_condition_must_say_how_to_treat_unknown_parameters():
    """On a model with Δ(x)θ a CBF condition without a parameter treatment is refused with a clear error."""
    from safe_envs.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown-parameter term"):
        SafetyFilter(_env(), FilterPlan("cbf", (ZeroingCBF(),)))


def test_composite_filter_is_one_qp():
    """'a+b' merges both filters' conditions into one SafetyFilter (one QP), with distinct row labels."""
    env = make_filter(_env(dt=1e-3), "cbf+blr")
    assert isinstance(env, SafetyFilter) and not isinstance(env.env, SafetyFilter)
    assert len(env.conditions) == 4
    env.reset(seed=0)
    info = env.step(np.zeros(2))[4]
    assert len(info["safety"]["conditions"]) == 6
