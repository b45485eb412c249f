"""Chapter-5 conditions: generator (5.3), S-CBF (5.6)/(5.7), RA-CBF (5.11)–(5.23), η (5.14), builders."""

import math

import gymnasium as gym
import numpy as np
import pytest

from agents.registry import make_agent
from safe_envs.errors import ConfigError
from safe_envs.app.rollout import run_episode
from safe_envs.scenarios.stochastic_robot import DiscInterior, StochasticSingleIntegrator
from safe_envs.constraints import EllipseExterior
from safe_envs.testing import constraint_derivative_errors
from wrappers import make_filter
from wrappers.cbf.stochastic import (
    RiskSpecificationError,
    StochasticBarrier,
    admissible_rho_interval,
    cascaded_risk_bound,
    eta_analytic,
    eta_empirical,
    generator,
    generator_terms,
    level_risk_bounds,
    racbf_margin,
    racbf_risk_bound,
    racbf_tighter_than_scbf,
    scbf_risk_bound,
    tighter_bound_eta_limit,
)

ENV_ID = "safe_envs/StochasticRobot-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


BARRIERS = [
    ("complement", DiscInterior("disc", (0.2, -0.1), 1.3)),
    ("exponential", DiscInterior("disc", (0.2, -0.1), 1.3)),
    ("exponential", EllipseExterior("ellipse", (1.0, 0.5), (0.7, 1.2))),
]


@pytest.mark.parametrize("kind,constraint", BARRIERS)
def test_barrier_derivatives_exact(kind, constraint, rng):
    barrier = StochasticBarrier(constraint, kind, gain=0.7)
    for _ in range(20):
        x = rng.normal(size=2)
        errs = constraint_derivative_errors(barrier, 0.3, x)
        assert max(errs.values()) < 1e-6, errs
    xs = rng.normal(size=(5, 2))
    np.testing.assert_allclose(barrier.hessian(0.0, xs), np.stack([barrier.hessian(0.0, x) for x in xs]))


@pytest.mark.parametrize("kind,constraint", BARRIERS)
def test_generator_matches_monte_carlo(kind, constraint, rng):
    """Γ_B(x, u) of (5.3) against a Monte-Carlo estimate of E[B(x_dt) − B(x)]/dt (antithetic Euler–Maruyama steps)."""
    model = StochasticSingleIntegrator([1.2, 1.6])
    barrier = StochasticBarrier(constraint, kind, gain=0.7)
    dt, samples = 1e-4, 400_000
    for _ in range(4):
        x, u = rng.uniform(-0.8, 0.8, size=2), rng.uniform(-1, 1, size=2)
        xi = rng.standard_normal((samples, 2))
        step = model.sigma * math.sqrt(dt) * xi
        mean = x + dt * u
        estimate = (0.5 * (barrier.value(0, mean + step) + barrier.value(0, mean - step)) - barrier.value(0, x)).mean() / dt
        exact = float(generator(barrier, model, 0.0, x, u))
        _, _, trace, _ = generator_terms(barrier, 0.0, x, model.f(x), model.g(x), model.diffusion(x))
        assert abs(estimate - exact) < 0.02 * (1.0 + abs(exact)), (estimate, exact)
        # the Hessian-trace term is resolved, not swamped by the tolerance
        assert abs(estimate - exact) < 0.2 * abs(float(trace))


def test_scbf_risk_bound_formulas():
    # Table 5.1's theoretical values
    assert scbf_risk_bound(0.1, 0.01, 0.5, 1.0) == pytest.approx(1 - 0.5 * math.exp(-0.01))
    assert round(scbf_risk_bound(0.1, 0.01, 0.5, 1.0), 3) == 0.505
    assert round(scbf_risk_bound(10.0, 4.0, 0.5, 1.0), 2) == 0.99
    assert scbf_risk_bound(0.0, 0.2, 0.3, 2.0) == pytest.approx(0.3 + 0.4)
    # second case, evaluated directly
    a, b, g, T = 0.5, 2.0, 0.2, 0.7
    assert scbf_risk_bound(a, b, g, T) == pytest.approx((g + (math.exp(b * T) - 1) * b / a) * math.exp(-b * T))
    # "printed" swaps which case applies
    assert scbf_risk_bound(10.0, 4.0, 0.5, 1.0, cases="printed") == pytest.approx((0.5 + (math.exp(4) - 1) * 0.4) * math.exp(-4))
    # continuous at α = β; Remark 5.1: never below γ under the table's case conditions
    assert scbf_risk_bound(1.0, 1.0, 0.4, 1.3) == pytest.approx(scbf_risk_bound(1.0 + 1e-12, 1.0, 0.4, 1.3))
    for alpha in (0.01, 0.3, 1.0, 5.0, 50.0):
        for beta in (0.0, 0.01, 0.5, 3.0):
            assert scbf_risk_bound(alpha, beta, 0.37, 1.5) >= 0.37 - 1e-12
    with pytest.raises(RiskSpecificationError):
        scbf_risk_bound(-1.0, 0.1, 0.5, 1.0)


@pytest.mark.parametrize("convention", ["thesis", "brownian"])
def test_racbf_bounds_direct_evaluation(convention):
    eta, T, gamma = 0.2, 2.0, 0.3
    s = math.sqrt(2) * eta * T if convention == "thesis" else math.sqrt(2 * T) * eta
    assert float(racbf_risk_bound(gamma, eta, T, 0.1, convention)) == pytest.approx(1 - math.erf((1 - gamma - 0.1) / s))
    lo, hi = admissible_rho_interval(gamma, eta, T, convention)
    assert lo == pytest.approx(1 - math.erf((1 - gamma) / s)) and hi == 1.0
    from scipy.special import erfinv

    assert float(racbf_margin(0.05, eta, T, convention)) == pytest.approx(s * erfinv(0.95))
    levels, etas = [gamma, 0.5, 0.8, 1.0], [0.05, 0.1, 0.3]
    scales = [(math.sqrt(2) * e * T if convention == "thesis" else math.sqrt(2 * T) * e) for e in etas]
    direct = [1 - math.erf((levels[i + 1] - levels[i]) / scales[i]) for i in range(3)]
    np.testing.assert_allclose(level_risk_bounds(levels, etas, T, convention), direct)
    assert cascaded_risk_bound(levels, etas, T, convention) == pytest.approx(np.prod(direct))
    # one level is Theorem 5.2's bound
    assert cascaded_risk_bound([gamma, 1.0], [eta], T, convention) == pytest.approx(lo)


def test_level_crossing_bound_vs_monte_carlo(rng):
    """(5.19) with Ī_L = 0 is exact for B_t = γ + η w_t (reflection principle); discrete monitoring only lowers it."""
    gamma, eta, T, steps, paths = 0.5, 0.3, 1.0, 1000, 20000
    w = np.cumsum(rng.standard_normal((paths, steps)) * math.sqrt(T / steps), axis=1)
    measured = np.mean(np.max(gamma + eta * w, axis=1) >= 1.0)
    bound = float(racbf_risk_bound(gamma, eta, T))
    assert measured <= bound + 3 * math.sqrt(bound * (1 - bound) / paths)
    assert measured > 0.85 * bound


def test_condition_5_21_equivalent_to_tighter_min_rho():
    for convention in ("thesis", "brownian"):
        for T in (0.5, 1.0, 4.0):
            for gamma in (0.1, 0.5, 0.9):
                limit = tighter_bound_eta_limit(gamma, T, convention)
                for eta in (0.5 * limit, 0.99 * limit, 1.01 * limit, 2 * limit):
                    tighter = admissible_rho_interval(gamma, eta, T, convention)[0] < gamma
                    assert racbf_tighter_than_scbf(eta, gamma, T, convention) == tighter


def test_eta_analytic_and_empirical():
    env = _env()
    spec = env.unwrapped.safety_spec
    barrier = StochasticBarrier(spec.constraints[0])
    sigma = 0.3 * 10 * 0.001
    assert eta_analytic(barrier, spec.model) == pytest.approx(2 * sigma)  # docs/sources.md §11 #19: 0.006
    assert eta_analytic(barrier, spec.model, 0.25) == pytest.approx(2 * sigma * 0.5)
    states = np.concatenate([run_episode(env, make_agent(None, env), seed=s).states for s in range(5)])
    empirical = eta_empirical(barrier, spec.model, states, (0.6, 1.0))
    assert np.all(empirical <= [eta_analytic(barrier, spec.model, m) + 1e-15 for m in (0.6, 1.0)])
    with pytest.raises(ConfigError, match="no sampled state"):
        eta_empirical(barrier, spec.model, states, (0.25,))
    assert empirical[1] > 0.95 * 2 * sigma
    with pytest.raises(ConfigError, match="no closed form"):
        eta_analytic(StochasticBarrier(spec.constraints[0], "exponential"), spec.model)


def test_filter_eta_options():
    analytic = make_filter(_env(), "ra-cbf").conditions[0]
    assert analytic.eta[0] == pytest.approx(0.006)
    empirical = make_filter(_env(), "ra-cbf", eta="empirical", eta_trials=3).conditions[0]
    assert 0.95 * 0.006 < empirical.eta[0] <= 0.006
    assert make_filter(_env(), "ra-cbf", eta=0.01).conditions[0].eta == (0.01,)


def test_rho_d_outside_admissible_interval_raises():
    with pytest.raises(RiskSpecificationError, match="admissible interval"):
        make_filter(_env(), "ra-cbf", rho_d=0.0)
    with pytest.raises(RiskSpecificationError, match="admissible interval"):
        make_filter(_env(), "ra-cbf", rho_d=1.5)
    # strong noise: η = 2·0.3 = 0.6, so ρ_d ≥ 1 − erf(0.5/(√2·0.6)) ≈ 0.56
    noisy = _env(sigma=[0.3, 0.3], noise_convention="euler_maruyama")
    lo = admissible_rho_interval(0.5, 0.6, 1.0)[0]
    with pytest.raises(RiskSpecificationError, match="admissible interval"):
        make_filter(noisy, "ra-cbf", rho_d=0.9 * lo)
    make_filter(noisy, "ra-cbf", rho_d=1.01 * lo)
    # γ from B(x₀) is checked at reset
    env = make_filter(_env(sigma=[0.3, 0.3], noise_convention="euler_maruyama"), "ra-cbf", gamma=None, rho_d=0.1)
    with pytest.raises(RiskSpecificationError, match="admissible interval"):
        env.reset(seed=0)
    # cascaded: each ρ_{d,i} against (5.23); levels must end at 1
    with pytest.raises(RiskSpecificationError, match="level 1"):
        make_filter(noisy, "ra-cbf", levels=[0.6, 1.0], rho_d=[0.01, 0.9], eta=[0.3, 0.6])
    with pytest.raises(RiskSpecificationError, match="levels"):
        make_filter(_env(), "ra-cbf", levels=[0.7, 0.9], rho_d=[0.1, 0.1])
    # an admissible cascade certifies Π ρ_{d,i}, which is never below the product bound (5.22)
    cascade = make_filter(noisy, "ra-cbf", levels=[0.75, 1.0], rho_d=[0.8, 0.9], eta=[0.45, 0.6]).conditions[0].risk
    assert cascade.design_risk() == pytest.approx(0.72)
    assert cascade.design_risk() >= cascaded_risk_bound([0.5, 0.75, 1.0], [0.45, 0.6], 1.0)


def test_stochastic_filters_reject_deterministic_models():
    for name in ("s-cbf", "ra-cbf"):
        with pytest.raises(ConfigError, match="deterministic"):
            make_filter(gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True), name)


@pytest.mark.parametrize("options", [{"alpha": 0.1, "beta": 0.01}, {"alpha": 10.0, "beta": 4.0}])
def test_scbf_condition_holds_on_every_feasible_step(options, rng):
    env = make_filter(_env(noise_convention="euler_maruyama", sigma=[0.1, 0.1]), "s-cbf", **options)
    model = env.unwrapped.safety_spec.model
    barrier = StochasticBarrier(env.unwrapped.safety_spec.constraints[0])
    for _ in range(200):
        x = rng.uniform(-0.7, 0.7, size=2)
        u, diag = env.filter(0.0, x, rng.uniform(-10, 10, size=2))
        if diag["status"] == "optimal":
            lhs = float(generator(barrier, model, 0.0, x, u))
            assert lhs <= -options["alpha"] * float(barrier.value(0, x)) + options["beta"] + 1e-9
            assert diag["conditions"]["s-cbf:safe_set"]["residual"] >= -1e-9


@pytest.mark.parametrize("options", [{}, {"levels": [0.7, 1.0], "rho_d": [0.2, 0.3], "gamma": None}])
def test_racbf_keeps_h_nonnegative_and_integrates_drift(options):
    env = make_filter(_env(), "ra-cbf", **options)
    cond = env.conditions[0]
    policy = make_agent(None, env)
    ep = run_episode(env, policy, seed=3, keep_infos=True)
    hs = [info["safety"]["conditions"]["ra-cbf:safe_set"]["value"] for info in ep.infos]
    assert all(s == "optimal" for s in ep.status)
    assert min(hs) >= -1e-9
    # I_L (5.11) is the left Riemann sum of ∇B·u along the run (f = 0 here)
    grad_b = 2.0 * ep.states[:-1]
    assert cond.drift_integral == pytest.approx(float(np.sum(0.001 * np.einsum("ij,ij->i", grad_b, ep.u_applied))), rel=1e-9)
    info = ep.infos[-1]
    assert set(info["safety"]) >= {"u_nominal", "u_safe", "intervened", "status", "fallback", "solve_time_s", "conditions"}
    assert "safety_episode" in info


def _max_barrier_overshoot(second_order_integral: bool) -> tuple[float, float]:
    """σ = 0 (so η = 0 and the margin of (5.13) vanishes), α(h) = 1000h (αΔt = 1): (max B − 1, max Δt²‖u‖²/R_c²)."""
    env = make_filter(_env(sigma=[0.0, 0.0]), "ra-cbf", alpha="linear:1000", second_order_integral=second_order_integral)
    policy = make_agent(None, env)
    ep = run_episode(env, policy, seed=0, keep_infos=True)
    assert all(s == "optimal" for s in ep.status)
    barrier = np.einsum("ij,ij->i", ep.states, ep.states)
    per_step_curvature = 0.001**2 * np.einsum("ij,ij->i", ep.u_applied, ep.u_applied)
    return float(barrier.max() - 1.0), float(per_step_curvature.max())


def test_racbf_second_order_integral_keeps_barrier_at_its_level():
    """With ½ΔxᵀΔ∇²BΔx in I_L, B(x_k) = γ + I_L exactly (quadratic B, σ = 0): B exceeds 1 − margin by at most one step's term."""
    overshoot_on, curvature = _max_barrier_overshoot(True)
    assert overshoot_on <= curvature + 1e-12
    # the first-order sum (5.11) drifts: the neglected terms accumulate far beyond one step's
    overshoot_off, _ = _max_barrier_overshoot(False)
    assert overshoot_off > 50 * curvature


def test_racbf_second_order_integral_increment():
    env = make_filter(_env(), "ra-cbf", second_order_integral=True)
    cond = env.conditions[0]
    policy = make_agent(None, env)
    ep = run_episode(env, policy, seed=3)
    # f = 0, ∇B = 2z, ∇²B = 2I (R_c = 1): ΔI_L = Δt·2z·u + ½·Δt²·2‖u‖²
    expected = np.sum(0.001 * np.einsum("ij,ij->i", 2.0 * ep.states[:-1], ep.u_applied) + 0.001**2 * np.einsum("ij,ij->i", ep.u_applied, ep.u_applied))
    assert cond.drift_integral == pytest.approx(float(expected), rel=1e-9)
    with pytest.raises(ConfigError, match="second_order_integral"):
        make_filter(_env(), "ra-cbf", second_order_integral="yes")
