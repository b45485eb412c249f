"""HighwayMerge-v0: scenario numbers, the stochastic bicycle (5.24), the barriers, the nominal conflict, the extra's error."""

import importlib
import math
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("highway_env")

import safe_envs  # noqa: E402,F401
from agents import make_agent  # noqa: E402
from safe_envs.constraints.future_focused import Horizon, Relaxation, rff_components  # noqa: E402
from safe_envs.constraints.moving_vehicle import rff_hessian  # noqa: E402
from safe_envs.dynamics.stochastic_bicycle import StochasticBicycle  # noqa: E402
from safe_envs.errors import ConfigError  # noqa: E402
from safe_envs.scenarios.highway_merge import drag_noise  # noqa: E402
from safe_envs.testing import constraint_derivative_errors, numerical_jacobian, relative_error  # noqa: E402

ENV_ID = "safe_envs/HighwayMerge-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw).unwrapped


def test_missing_highway_env_names_the_extra(monkeypatch):
    for name in [m for m in sys.modules if m == "safe_envs.traffic" or m.startswith("safe_envs.traffic.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "highway_env", None)  # import highway_env now raises ImportError
    with pytest.raises(ImportError, match=r'pip install -e "\.\[highway\]"'):
        importlib.import_module("safe_envs.traffic")


def test_initial_conditions_follow_section_5_3_2():
    env = _env()
    env.reset(seed=4)
    z = env.state
    theta = math.radians(3.0)
    np.testing.assert_allclose(z[:3], [-98.75 * math.cos(theta), -98.75 * math.sin(theta), theta])
    assert z[3] == 0.0 and 24.0 <= z[4] <= 26.0
    p, v = env.snapshot.positions, env.snapshot.velocities
    np.testing.assert_allclose(np.diff(p[:, 0]), -15.0)
    np.testing.assert_array_equal(p[:, 1], [3.0 if i % 2 else 0.0 for i in range(1, 11)])
    assert np.all((29.0 <= v[:, 0]) & (v[:, 0] <= 31.0)) and np.all(v[:, 1] == 0.0)
    gaps = [veh.TIME_WANTED for veh in env.traffic.vehicles]
    assert all(0.25 <= g <= 0.75 for g in gaps) and len(set(gaps)) == 10
    tc = env.config["conflict_time"]
    assert math.isclose(p[1, 0] + v[1, 0] * tc, z[0] + z[4] * tc + 0.5 * 2.0 * tc * tc)


def test_noise_and_model():
    sigma_omega, sigma_a = drag_noise(_env().config, 0.01)
    a_drag = 0.1 + 5 * 35 + 0.25 * 35**2
    assert math.isclose(a_drag, 481.35)
    assert math.isclose(sigma_a, a_drag * 0.01 / 1500.0) and math.isclose(sigma_omega, sigma_a * (math.pi / 16) / 2.0)
    model = StochasticBicycle(sigma_omega, sigma_a)
    S = model.diffusion(np.zeros(5))
    assert S[3, 3] == sigma_omega and S[4, 4] == sigma_a and np.count_nonzero(S) == 2  # σ_ω on β̇, σ_a on v̇
    rng = np.random.default_rng(0)
    for _ in range(10):
        z = rng.normal(size=5) * [50, 3, 0.1, 0.05, 5] + [0, 0, 0, 0, 27]
        assert relative_error(model.f_jacobian(z), numerical_jacobian(model.f, z)) < 1e-6
    with pytest.raises(ConfigError):
        StochasticBicycle(-1.0, 0.1)


def test_barrier_derivatives_along_a_run():
    env = _env()
    policy = make_agent(None, env)
    env.reset(seed=1)
    for k in range(60):
        env.step(policy.act(env.state, env.t))
        if k % 15 == 0:
            for c in env.safety_spec.constraints:
                errs = constraint_derivative_errors(c, env.t + 0.003, env.state)
                assert max(errs.values()) < 1e-6, (c.name, errs)


def test_unfiltered_nominal_hits_vehicle_2_deterministically():
    """With σ = 0 the nominal LQR merges straight into vehicle 2 (the placement rule's purpose)."""
    env = _env(sigma=[0.0, 0.0])
    policy = make_agent(None, env)
    env.reset(seed=11)
    first_hit = None
    while True:
        _, _, term, trunc, info = env.step(policy.act(env.state, env.t))
        hit = np.flatnonzero(env.separations() < 0.0)
        if first_hit is None and hit.size:
            first_hit = hit + 1
        if term or trunc:
            break
    assert first_hit is not None and list(first_hit) == [2]
    assert set(info) >= {"merged", "ahead_of", "behind", "collided", "off_road", "constraints", "cost"}


def test_bad_config_is_a_named_error():
    with pytest.raises(ConfigError, match="conflict_vehicle"):
        _env(conflict_vehicle=11)
    with pytest.raises(ConfigError, match="noise_convention"):
        _env(noise_convention="white")


@pytest.mark.parametrize("k", [5.0, 1000.0])
@pytest.mark.parametrize("relaxation", [Relaxation(0.1, mode="constant"), Relaxation(0.1)])
def test_rff_hessian_matches_finite_differences_of_its_gradient(k, relaxation):
    """∂²H/∂w² (w = (ξ, ν)) against central differences of (∂H/∂ξ, ∂H/∂ν), with τ̂* inside (0, τ̄) and outside."""
    horizon = Horizon(tau_bar=5.0, k=k)
    rng = np.random.default_rng(3)

    def grad(w):
        _, h_xi, h_nu, _, _ = rff_components(w[0], w[1], w[2], w[3], 4.0, horizon, relaxation, tanh=math.tanh, maximum=max)
        return np.array([*h_xi, *h_nu])

    checked = 0
    while checked < 30:
        w = rng.normal(size=4) * [20.0, 3.0, 5.0, 1.0]
        ts = -(w[0] * w[2] + w[1] * w[3]) / (w[2] ** 2 + w[3] ** 2 + horizon.eps)
        kink = min(abs(ts), abs(ts - horizon.tau_bar))
        tau = rff_components(*w, 4.0, horizon, relaxation, tanh=math.tanh, maximum=max)[4]
        if k * kink < 0.5 or (k > 100 and kink < 0.02) or abs(tau - 1.0 - relaxation.floor) < 0.02:
            continue  # too near a kink of τ̂ or of the relaxation's max for central differences
        H = rff_hessian(*w, 4.0, horizon, relaxation)
        np.testing.assert_allclose(H, H.T, atol=1e-12)
        if relaxation.mode != "constant":  # the author's "kept" rate changes the gradient only, not H
            np.testing.assert_array_equal(rff_hessian(*w, 4.0, horizon, Relaxation(0.1, saturated_rate="kept")), H)
        assert relative_error(H, numerical_jacobian(grad, w, 1e-6)) < 1e-5, (w, ts)
        checked += 1


def test_barrier_hessians_at_random_states():
    """Road (both bands) and collision barriers: the exact Hessian against differences of the gradient."""
    env = _env()
    env.reset(seed=2)
    rng = np.random.default_rng(5)
    t = env.t + 0.004
    for _ in range(20):
        z = np.array([rng.uniform(-100, 10), rng.uniform(-5, 3.5), rng.uniform(-0.1, 0.15), rng.uniform(-0.05, 0.05), rng.uniform(20, 32)])
        if abs(z[1] + 1.5) < 0.01:
            continue  # the road barrier switches band at y = −1.5
        for c in env.safety_spec.constraints:
            errs = constraint_derivative_errors(c, t, z)
            assert "hessian" in errs and errs["hessian"] < 1e-6, (c.name, z, errs)
