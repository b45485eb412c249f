"""``sp-cbf`` ``structure: cascaded-hocbf`` with the author's-code details (docs/sources.md §4.2):
the thrust multiplier, the attitude K1 schedule and the torque/thrust cone."""

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from agents.registry import make_agent
from safe_envs.errors import ConfigError
from wrappers import make_filter
from wrappers.cbf.code_cascade import CodeCascadeCBF

ENV_ID = "safe_envs/QuadrotorLemniscate-v0"


def _filter(code, **kw):
    env = gym.make(ENV_ID, disable_env_checker=True, **kw)
    return make_filter(env, "sp-cbf", structure="cascaded-hocbf", code=code)


def _states(rng, n):
    x = rng.normal(size=(n, 12))
    x[:, 2] = rng.uniform(0.2, 4.2, size=n)
    x[:, 6:8] = rng.uniform(-0.8, 0.8, size=(n, 2))
    return x


def test_thrust_multiplier_moves_k0_h_r_into_a_decision_variable(rng):
    plain, code = _filter({}), _filter({"thrust_multiplier": True})
    plain.reset(seed=0)
    code.reset(seed=0)
    cond = code.conditions[0]
    assert isinstance(cond, CodeCascadeCBF)
    (var,) = cond.extra_variables()
    assert (var.lower, var.upper, var.weight) == (1.0, 1e6, 2e3)
    for x in _states(rng, 20):
        t = float(rng.uniform(0.0, 3.0))
        (_, _, A, b, lb, ub), parts = code.build_qp(t, x, np.zeros(4))
        (_, _, A0, b0, _, _), _ = plain.build_qp(t, x, np.zeros(4))
        h_r = parts[0].values[0]
        assert A[0, 4] == pytest.approx(1e3 * h_r) and A[1, 4] == 0.0
        np.testing.assert_allclose(A[:, :4], A0, rtol=1e-12)
        # altitude row: k1 = 1 and no k0·h_r in b; the attitude row keeps (k1, k0) = (2, 1)
        lf_h = float(code.unwrapped.safety_spec.constraints[0].grad(t, x) @ code.unwrapped.safety_spec.model.f(x))
        shrink_rate = cond._shrink(t)[1]
        assert b[0] - b0[0] == pytest.approx((2.0 - 1.0) * (lf_h - shrink_rate) + 1.0 * h_r, rel=1e-9, abs=1e-9)
        assert b[1] == pytest.approx(b0[1], rel=1e-12, abs=1e-12)
        assert (lb[4], ub[4]) == (1.0, 1e6)


def test_attitude_k1_schedule():
    cond = _filter({"attitude_k1_schedule": True}).conditions[0]
    assert cond.gains("attitude", 0.5) == (2.0, 1.0)
    assert cond.gains("attitude", 1.1) == pytest.approx((1.0 + math.exp(-1.0), 1.0))
    assert cond.gains("attitude", 5.0)[0] == pytest.approx(1.0, abs=1e-12)
    assert cond.gains("altitude", 5.0) == (2.0, 1.0)


def test_torque_thrust_cone_holds_on_optimal_steps():
    """Random nominal torques far above 0.17F: with the cone every optimal step has |τφ|, |τθ| ≤ 0.17F."""
    env = _filter({"torque_thrust_ratio": 0.17}, horizon=0.3, dt=1e-3)
    env.reset(seed=0)
    rng = np.random.default_rng(5)
    cut = optimal = 0
    for _ in range(300):
        u_nom = np.array([rng.uniform(5.0, 9.0), *rng.uniform(-1.1, 1.1, 2), 0.0])
        _, _, _, _, info = env.step(u_nom)
        if info["safety"]["status"] == "optimal":
            optimal += 1
            F, tx, ty, _ = info["safety"]["u_safe"]
            assert abs(tx) <= 0.17 * F + 1e-7 and abs(ty) <= 0.17 * F + 1e-7
            cut += abs(tx) < abs(u_nom[1]) - 1e-6
    assert optimal > 150 and cut > 30  # the cone did act


def test_code_options_errors_and_a_tracking_run():
    with pytest.raises(ConfigError, match="cascaded-hocbf"):
        make_filter(gym.make(ENV_ID, disable_env_checker=True), "sp-cbf", code={"thrust_multiplier": True})
    with pytest.raises(ConfigError):
        _filter({"thrust_multiplier": 1})
    with pytest.raises(ConfigError):
        _filter({"torque_thrust_ratio": -0.1})
    with pytest.raises(ConfigError):
        _filter({"nope": True})
    env = _filter({"thrust_multiplier": True, "attitude_k1_schedule": True, "torque_thrust_ratio": 0.17}, horizon=1.0, dt=1e-3)
    agent = make_agent(None, env)
    env.reset(seed=0)
    agent.reset()
    while True:
        _, _, _, trunc, info = env.step(agent.act(env.unwrapped.state, env.unwrapped.t))
        if trunc:
            break
    assert env.unwrapped.state[2] > 1.0  # it climbs
