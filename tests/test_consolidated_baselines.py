"""The §6.4.1.2 baselines: the Breeden–Panagou HO-CBF and the exponential CBF on relative-degree-2
constraints (incl. the time-varying reach set) — rows against their definitions on random states."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.errors import ConfigError
from wrappers import make_filter
from wrappers.cbf.base import StepContext
from wrappers.cbf.exponential import ExponentialCBF
from wrappers.cbf.high_order import BreedenHighOrderCBF
from wrappers.builders.consolidated import E_CBF_LEVELS, HO_CBF_LEVELS


def _env():
    return gym.make("safe_envs/BicycleReachAvoid-v0", disable_env_checker=True).unwrapped


def _random_state(rng):
    return np.array([rng.uniform(-0.5, 2.5), rng.uniform(-0.5, 2.5), rng.uniform(-3, 3), rng.uniform(-0.8, 0.8), rng.uniform(0.1, 1.8)])


def _flow_derivative(fn, spec, t, x, u, eps=1e-6):
    """d/dt fn(t, x(t)) along ẋ = f + g u, by central differences."""
    xdot = spec.model.f(x) + spec.model.g(x) @ u
    return (fn(t + eps, x + eps * xdot) - fn(t - eps, x - eps * xdot)) / (2 * eps)


def _psi(c, spec):
    return lambda t, x: float(c.time_derivative(t, x)) + c.grad(t, x) @ spec.model.f(x)


RELDEG2 = ("h1", "h3", "h8")


@pytest.mark.parametrize("seed", range(5))
def test_ho_cbf_rows_are_hdot_plus_kH(seed):
    rng = np.random.default_rng(seed)
    env = _env()
    spec = env.safety_spec
    cond = BreedenHighOrderCBF(RELDEG2, gain=0.5, a_max=4.0)
    cond.bind(spec)
    t, x, u = rng.uniform(0, 4.0), _random_state(rng), rng.uniform(-0.5, 0.5, size=2)
    rows = cond.rows(StepContext.build(spec, t, x, np.zeros(2), 0.01))
    for r, name in enumerate(RELDEG2):
        c = spec.constraint(name)
        H = lambda tt, xx: BreedenHighOrderCBF.barrier(np.array(c.value(tt, xx)), np.array(_psi(c, spec)(tt, xx)), 4.0)
        assert rows.values[r] == pytest.approx(float(H(t, x)))
        expected = _flow_derivative(H, spec, t, x, u) + 0.5 * float(H(t, x))  # Ḣ + kH
        assert rows.A_u[r] @ u - rows.b[r] == pytest.approx(expected, rel=1e-5, abs=1e-5)


@pytest.mark.parametrize("seed", range(5))
def test_exponential_rows_on_time_varying_reach_set(seed):
    rng = np.random.default_rng(100 + seed)
    env = _env()
    spec = env.safety_spec
    l0, l1 = 0.5, 1.5
    cond = ExponentialCBF(RELDEG2, l0, l1)
    cond.bind(spec)
    t, x, u = rng.uniform(0, 4.0), _random_state(rng), rng.uniform(-0.5, 0.5, size=2)
    rows = cond.rows(StepContext.build(spec, t, x, np.zeros(2), 0.01))
    for r, name in enumerate(RELDEG2):
        c = spec.constraint(name)
        psi = _psi(c, spec)
        expected = _flow_derivative(psi, spec, t, x, u) + l1 * psi(t, x) + l0 * float(c.value(t, x))
        assert rows.A_u[r] @ u - rows.b[r] == pytest.approx(expected, rel=1e-5, abs=1e-5)


def test_level_presets_and_relative_degree_split():
    env = gym.make("safe_envs/BicycleReachAvoid-v0", disable_env_checker=True)
    for level, k in HO_CBF_LEVELS.items():
        f = make_filter(env, "ho-cbf", level=level)
        ho, zero = f.conditions
        assert ho.gain == k and zero.alpha.gain == k
        assert set(c.name for c in ho._constraints) == {"h1", "h2", "h3", "h4", "h5", "h8"}
    for level, (l1_code, l0_code) in E_CBF_LEVELS.items():
        e = make_filter(env, "e-cbf", level=level).conditions[0]
        assert (e.l0, e.l1) == (l0_code, l0_code + 1.0)
    with pytest.raises(ConfigError):
        make_filter(env, "ho-cbf", level=7)
    with pytest.raises(ConfigError, match="relative-degree-2"):
        make_filter(gym.make("safe_envs/PotentialWell-v0", disable_env_checker=True), "e-cbf")
