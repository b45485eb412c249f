"""Nominal policies: the Appendix-A LQR law and the simple goal controllers."""

import gymnasium as gym
import numpy as np
import pytest

from agents import ProportionalGoalPolicy, ZeroPolicy, double_integrator_lqr_gain, make_agent
from agents.bicycle_lqr import appendix_a_map
from safe_envs.dynamics.bicycle import DynamicBicycle
from safe_envs.errors import UnknownNameError


def test_appendix_a_map_realizes_the_desired_acceleration(rng):
    """Applying (ω, a) from the map, the c.g. acceleration — by finite differences of the model — is μ."""
    model = DynamicBicycle(lr=1.0)
    dt = 1e-6
    for _ in range(200):
        z = np.array([*rng.normal(size=2) * 5, rng.uniform(-np.pi, np.pi), rng.uniform(-0.6, 0.6), rng.uniform(0.5, 10)])
        mu = rng.normal(size=2) * 3
        u = appendix_a_map(model, z, mu, eps=0.1, signed_low_speed=False)
        zdot = model.xdot(z, u)
        accel = (model.velocity(z + dt * zdot) - model.velocity(z - dt * zdot)) / (2 * dt)
        np.testing.assert_allclose(accel, mu, rtol=1e-5, atol=1e-5)


def test_appendix_a_closed_form_inverts_the_acceleration_map(rng):
    """The float closed form of S⁻¹ equals a linear solve with S(z) of the model."""
    model = DynamicBicycle(lr=1.3)
    for _ in range(200):
        z = np.array([*rng.normal(size=2), rng.uniform(-np.pi, np.pi), rng.uniform(-1.2, 1.2), rng.choice([-1, 1]) * rng.uniform(0.2, 20)])
        mu = rng.normal(size=2) * 4
        psi_dot = z[4] * np.tan(z[3]) / model.lr
        vel = model.velocity(z)
        expected = np.linalg.solve(model.acceleration_map(z), [mu[0] + vel[1] * psi_dot, mu[1] - vel[0] * psi_dot])
        got = model.input_for_acceleration(z.tolist(), float(mu[0]), float(mu[1]), 0.1, signed_low_speed=True)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)


def test_appendix_a_low_speed_branch():
    model = DynamicBicycle()
    z = np.array([0, 0, 0.0, 0, 0.05])
    mu = np.array([-3.0, 4.0])  # pointing behind the heading ψ = 0
    np.testing.assert_allclose(appendix_a_map(model, z, mu, 0.1, signed_low_speed=False), [0.0, 5.0])
    np.testing.assert_allclose(appendix_a_map(model, z, mu, 0.1, signed_low_speed=True), [0.0, -5.0])


def test_lqr_gain_solves_the_riccati_equation():
    from scipy.linalg import solve_continuous_are

    Q, R = np.eye(4) * 2.0, np.eye(2)
    K = double_integrator_lqr_gain(Q, R)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]])
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])
    P = solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(K, B.T @ P, atol=1e-10)
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)


def test_simple_policies_and_registry():
    env = gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True)
    env.reset(seed=0)
    assert isinstance(make_agent(None, env), ZeroPolicy)  # the scenario's default (minimum-norm CLF-CBF-QP)
    p = make_agent("proportional", env, gain=10.0)
    assert isinstance(p, ProportionalGoalPolicy)
    u = p.act(env.unwrapped.state, 0.0)
    np.testing.assert_allclose(u, [-2.5, 2.5])  # −10·(2, −2), saturated at ±2.5
    with pytest.raises(UnknownNameError, match="unknown agent"):
        make_agent("no-such-agent", env)
