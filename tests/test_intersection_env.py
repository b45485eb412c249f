"""Intersection-v0: scene, initial conditions, nominal LQR, filters and the centralized safety property."""

import math

import gymnasium as gym
import numpy as np
import pytest

from agents.bicycle_lqr import BicycleLQRTracker, appendix_a_map
from agents.intersection_lqr import FastBicycleLQR, diagonal_double_integrator_gain
from agents.lqr import double_integrator_lqr_gain
from agents.registry import make_agent
from safe_envs.constraints import Constraint
from safe_envs.errors import ConfigError
from safe_envs.app.rollout import run_episode
from safe_envs.scenarios.intersection import predicted_min_distance_sq
from safe_envs.scenarios.intersection_layout import make_route
from wrappers import make_filter

ENV_ID = "safe_envs/Intersection-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


def test_initial_conditions_follow_section_2_3_1_and_assumption_2_1():
    env = _env().unwrapped
    rejected = 0
    for seed in range(40):
        env.reset(seed=seed)
        z = env.state.reshape(4, 5)
        dist = np.abs(z[:, :2]).max(axis=1)
        assert np.all((dist >= 7.0) & (dist <= 17.0))
        assert np.all((z[:, 4] >= 3.0) & (z[:, 4] <= 9.0))
        np.testing.assert_allclose(np.abs(z[:, :2]).min(axis=1), 1.5)  # lane centres
        assert not env.violates_assumption_2_1(env.state)
        rejected += env.rejected_ics
    assert rejected > 0  # the randomization does produce predicted collisions, and they are redrawn


def test_reset_is_deterministic_and_reports_rejections():
    env = _env()
    a, info_a = env.reset(seed=11)
    b, info_b = env.reset(seed=11)
    np.testing.assert_array_equal(a, b)
    assert info_a["rejected_ics"] == info_b["rejected_ics"]


def test_constant_velocity_prediction():
    xi = np.array([[10.0, 0.0], [10.0, 0.0]])
    nu = np.array([[-1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(predicted_min_distance_sq(xi, nu, 5.0), [25.0, 100.0])  # clipped at τ̄, and at 0


def test_routes_geometry():
    left = make_route("south", "left", 12.0, 3.0, 225.0)
    assert left.point(12.0) == pytest.approx((1.5, 0.0))
    assert left.point(12.0 + 0.75 * math.pi) == pytest.approx((0.0, 1.5))
    p = left.project(-2.0, 1.7)
    assert (p.tx, p.ty) == pytest.approx((-1.0, 0.0))
    east = make_route("east", "straight", 12.0, 3.0, 225.0)
    assert east.point(0.0) == pytest.approx((12.0, 1.5))
    assert east.point(east.s_exit) == pytest.approx((-3.0, 1.5))
    right = make_route("west", "right", 12.0, 3.0, 225.0)
    assert right.point(right.s_exit) == pytest.approx((-1.5, -3.0))
    with pytest.raises(ConfigError):
        make_route("up", "straight", 12.0, 3.0, 225.0)


def test_diagonal_lqr_gain_matches_riccati(rng):
    for _ in range(5):
        q = rng.uniform(0.1, 10, 4)
        r = rng.uniform(0.1, 3, 2)
        np.testing.assert_allclose(diagonal_double_integrator_gain(q, r), double_integrator_lqr_gain(np.diag(q), np.diag(r)), rtol=1e-8)


def test_fast_lqr_equals_the_appendix_a_law(rng):
    env = _env(n_vehicles=1)
    env.reset(seed=0)
    fast = FastBicycleLQR(goal=(3.0, 4.0), q_gain=4.0, q_max=40.0, r=[1.0, 0.1], low_speed_eps=0.01).bind(env)
    ref = BicycleLQRTracker(goal=(3.0, 4.0), q_gain=4.0, q_max=40.0, r=[1.0, 0.1], low_speed_eps=0.01).bind(env)
    for _ in range(30):
        z = np.r_[rng.normal(size=2) * 5, rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), rng.choice([0.005, 2.0, 6.0])]
        np.testing.assert_allclose(fast.act(z, 0.0), ref.act(z, 0.0), rtol=1e-9, atol=1e-9)
    route_agent = make_agent(None, env)
    tracker = route_agent.trackers[0]
    z = env.unwrapped.state
    q_star, Q = tracker.reference(z, 0.0)
    K = double_integrator_lqr_gain(Q, tracker.R)
    mu = -K @ (np.r_[z[:2], tracker.model.velocity(z)] - q_star)
    expected = np.clip(appendix_a_map(tracker.model, z, mu, tracker.eps, False), [-math.pi / 2, -9.81], [math.pi / 2, 9.81])
    np.testing.assert_allclose(route_agent.act(z, 0.0), expected, rtol=1e-9)


@pytest.mark.parametrize("scenario", ["straight", "left_turn"])
def test_nominal_lqr_alone_drives_every_vehicle_through(scenario):
    """Without a filter, each vehicle alone on its route exits (the reference is trackable)."""
    for approach in ("south", "north", "east", "west"):
        env = make_filter(_env(scenario=scenario, n_vehicles=1, approaches=[approach], horizon=8.0), "none")
        ep = run_episode(env, make_agent(None, env), seed=3, keep_infos=True)
        assert ep.infos[-1]["success"], approach


def _safety_rollouts(filter_name, scenario, rng, trials, noise):
    env = make_filter(_env(scenario=scenario, horizon=8.0), filter_name)
    policy = make_agent(None, env)
    pairs = [k for k in env.unwrapped.safety_spec.names if k.startswith("h0")]
    feasible, worst = 0, np.inf
    for _ in range(trials):
        env.reset(seed=int(rng.integers(1 << 30)))
        done = False
        while not done:
            u = policy.act(env.unwrapped.state, env.unwrapped.t)
            u[1::2] += rng.normal(size=4) * noise  # aggressive, random nominal accelerations
            _, _, term, trunc, info = env.step(np.clip(u, env.action_space.low, env.action_space.high))
            done = term or trunc
            if info["safety"]["status"] == "optimal":
                feasible += 1
                worst = min(worst, min(info["constraints"][k] for k in pairs))
    return feasible, worst


@pytest.mark.parametrize("filter_name", ["cbf", "ff-cbf", "rff-cbf"])
@pytest.mark.parametrize("scenario", ["straight", "left_turn"])
def test_centralized_controller_keeps_h0_nonnegative(filter_name, scenario, rng):
    """Safety as a property: h0_ij ≥ −tol after every feasible centralized step, random ICs and nominals.

    The tolerance covers the forward-Euler discretization of a continuous-time guarantee: one step
    changes h0 = ‖ξ‖² − 4 by ‖ν‖²Δt² beyond its linearization, ≤ (2·v_max·Δt)² = 0.04; vehicles
    grazing at 2R (what the FF-CBF does) show about 2e-3 (5e-4 m in distance).
    """
    feasible, worst = _safety_rollouts(filter_name, scenario, rng, trials=6, noise=4.0)
    assert feasible > 1000
    assert worst >= -1e-2, worst


def test_filter_diagnostics_and_free_controls():
    env = make_filter(_env(), "rff-cbf", record_timing=False)
    env.reset(seed=0)
    u_nom = make_agent(None, env).act(env.unwrapped.state, 0.0)
    _, _, _, _, info = env.step(u_nom)
    safety = info["safety"]
    assert safety["status"] == "optimal"
    np.testing.assert_allclose(safety["u_safe"][0::2], np.clip(u_nom[0::2], -math.pi / 2, math.pi / 2))  # ω = clipped nominal (2.27)
    assert {f"rff-cbf:h0_{i}_{j}" for i in range(4) for j in range(i + 1, 4)} <= set(safety["conditions"])


def test_author_code_options_build_and_run():
    env = make_filter(_env(speed_constraint="linear", omega_max=4 * math.pi, horizon=1.0), "ff-cbf", speed_slack={"max": 1.0, "weight": 1.0}, alpha_mode="h0_scaled", tau_bar=4.0)
    ep = run_episode(env, make_agent(None, env), seed=1)
    assert "speed_limit_0" in ep.constraints and "no_reverse_3" in ep.constraints
    rff = make_filter(_env(horizon=0.5), "rff-cbf", relaxation={"mode": "constant", "gain": 0.5})
    run_episode(rff, make_agent(None, rff), seed=1)
    e = make_filter(_env(horizon=0.5), "e-cbf")
    assert run_episode(e, make_agent(None, e), seed=1).length == 50


def test_named_errors():
    with pytest.raises(ConfigError):
        _env(scenario="roundabout")
    with pytest.raises(ConfigError):
        _env(n_vehicles=5)
    with pytest.raises(ConfigError):
        _env(speed_constraint="fast")
    with pytest.raises(ConfigError):
        _env(routes=["left"])
    with pytest.raises(ConfigError, match="speed_slack"):
        make_filter(_env(), "ff-cbf", speed_slack={"max": 1.0})
    with pytest.raises(ConfigError, match="collision"):
        make_filter(gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True), "rff-cbf")
    env = _env()
    with pytest.raises(ConfigError):
        env.reset(seed=0, options={"initial_state": np.zeros(7)})


def test_render_draws_lanes_and_vehicles():
    env = _env(render_mode="rgb_array", scenario="left_turn")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(8))
    frame = env.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10


def test_cbf_on_the_intersection_is_the_exponential_0_cbf():
    """The scenario's config["filters"]["cbf"] turns the generic cbf into the exponential 0-CBF (§11 #5)."""
    env = make_filter(_env(), "cbf")
    assert [type(c).__name__ for c in env.conditions] == ["ExponentialCBF", "ZeroingCBF"]
    assert env.conditions[0].l0 == 10.0 and env.conditions[0].l1 == pytest.approx(math.sqrt(60.0))


@pytest.mark.parametrize("speed_constraint", ["product", "linear"])
def test_constraint_values_are_inlined_and_equal_the_value_methods(speed_constraint, rng):
    """The per-step values come from the constraints' published expressions (no hand-written twin)
    and equal their array ``value`` methods bit for bit."""
    env = _env(speed_constraint=speed_constraint).unwrapped
    env.reset(seed=0)
    assert all(type(c).expression is not Constraint.expression for c in env.safety_spec.constraints)
    for _ in range(20):
        env._state = rng.normal(size=20) * 6
        values = env.constraint_values()
        reference = {c.name: float(c.value(env.t, env._state)) for c in env.safety_spec.constraints}
        assert list(values) == list(reference) and values == reference


def test_route_projection_memo_matches_a_fresh_projection(rng):
    route = make_route("east", "left", 12.0, 3.0, 225.0)
    for p in rng.normal(size=(50, 2)) * 8:
        first = route.project(float(p[0]), float(p[1]))
        assert route.project(float(p[0]), float(p[1])) is first  # the remembered query
        assert first == route._project(float(p[0]), float(p[1]))
