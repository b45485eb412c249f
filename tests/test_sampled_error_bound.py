"""The error bound of the regression estimators (Theorem 3.4) is valid for the sampled loop.

Regression: from a start 0.004 from an obstacle of ShootTheGap, the automatic Γ ≈ 1.2e5 makes the
continuous settling time (3.33) shorter than one step; the thesis's η(t) (3.48) then reaches 0
after the first step while θ̂ jumps across Θ, and ``pro`` let the state into the obstacle on steps
whose QP was optimal (issue 10). The sampled bound (wrappers.estimators.fixed_time.SampledErrorBound)
keeps the filter safe from that start and bounds the error at every step.
"""

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from tests.test_fixed_time_estimators import THETA_BOX, _initial_estimates, _run, _spec
from wrappers import make_filter
from wrappers.estimators.fixed_time import RegressionFixedTimeEstimator, SampledErrorBound

REPRO_START = [1.77026766, 0.80196091]


def _unsafe_after_optimal(env, steps):
    """Steps where the previous QP was optimal and some h < −1e-6 now, and the minimum h."""
    env.reset(seed=0)
    bad, h_min, prev_optimal = 0, math.inf, False
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros(2))
        h = min(info["constraints"].values())
        bad += int(prev_optimal and h < -1e-6)
        h_min = min(h_min, h)
        prev_optimal = info["safety"]["status"] == "optimal"
    return bad, h_min


@pytest.mark.parametrize("estimator", ["fxts-perfect-rate", "fxts-finite-difference", "fxts-predictor"])
def test_robust_adaptive_cbf_is_safe_from_the_issue_start(estimator):
    env = make_filter(gym.make("safe_envs/ShootTheGap-v0", initial_state=REPRO_START), "robust-adaptive-cbf", estimator=estimator)
    bad, h_min = _unsafe_after_optimal(env, 200)
    assert bad == 0 and h_min > 0.0


def test_pro_is_safe_from_the_issue_start_and_the_continuous_bound_is_not():
    safe = make_filter(gym.make("safe_envs/ShootTheGap-v0", initial_state=REPRO_START), "pro")
    bad, h_min = _unsafe_after_optimal(safe, 200)
    assert bad == 0 and h_min > 0.0
    # the thesis's continuous bound, kept as a named option, shows the defect this bound removes
    continuous = make_filter(
        gym.make("safe_envs/ShootTheGap-v0", initial_state=REPRO_START), "pro", estimator_options={"error_bound": "continuous"}
    )
    bad, h_min = _unsafe_after_optimal(continuous, 200)
    assert bad > 0 and h_min < -0.01


@pytest.mark.parametrize("scheme", ["perfect-rate", "finite-difference", "predictor"])
@pytest.mark.parametrize("gamma", [20.0, 2e4])
def test_sampled_bound_holds_on_the_row_space_of_a_rank_deficient_regressor(rng, scheme, gamma):
    """Δ = s(x)·[[1, 2], [½, 1]] (constant row space (1, 2)/√5): |θ̃_R,i| ≤ η at every sample."""
    row = np.array([1.0, 2.0]) / math.sqrt(5.0)
    theta_star = rng.uniform(THETA_BOX.lower, THETA_BOX.upper)
    for theta0 in _initial_estimates(rng, 3):
        est = RegressionFixedTimeEstimator(_spec(True), scheme=scheme, gamma=gamma, sigma_min=1.25, theta0=theta0)
        _, th, _, eta = _run(est, theta_star, 400)
        err_row = np.abs(np.outer((theta_star - th) @ row, row)).max(axis=1)
        assert np.all(err_row <= eta * (1 + 1e-9) + 1e-12)
    if gamma == 20.0 and scheme != "predictor":
        assert eta[-1] < 0.5 * eta[0]


@pytest.mark.parametrize("scheme", ["perfect-rate", "finite-difference", "predictor"])
@pytest.mark.parametrize("gamma", [20.0, 2e4])
def test_sampled_bound_holds_at_every_step(rng, scheme, gamma):
    """|θ̃_i| ≤ η at every sample, for a gain whose Euler step is accurate and one that overshoots."""
    theta_star = rng.uniform(THETA_BOX.lower, THETA_BOX.upper)
    for theta0 in _initial_estimates(rng, 3):
        est = RegressionFixedTimeEstimator(_spec(), scheme=scheme, gamma=gamma, sigma_min=0.5, theta0=theta0)
        _, th, _, eta = _run(est, theta_star, 400)
        err = np.max(np.abs(theta_star - th), axis=1)
        assert np.all(err <= eta * (1 + 1e-9) + 1e-12)
        assert np.all(eta <= 6.0)  # never above the cap ϑ = width of Θ
        assert np.all(est.error_bound_rate(0.0) == 0.0)
    if gamma == 20.0 and scheme != "predictor":
        assert eta[-1] < 0.5 * eta[0]  # an accurate law also shrinks the bound


def test_sampled_bound_recursion_by_hand():
    """One step: V̄₁ = ρ²·min(V̄₀, ½‖v‖²/σ_min(MΓ^½)²) with ρ = max|1 − Δt·s·λ(Γ^½MᵀMΓ^½)|."""
    gamma = np.array([2.0, 3.0])
    bound = SampledErrorBound(gamma, np.array([4.0, 4.0]))
    assert bound.v_bar == pytest.approx(0.5 * (16 / 2 + 16 / 3))
    assert bound.eta() == 4.0  # capped at ϑ
    M = np.array([[1.0, 0.2], [0.0, 0.5]])
    v = np.array([0.1, -0.05])
    MG = M * np.sqrt(gamma)
    lam = np.linalg.eigvalsh(MG.T @ MG)
    sig = np.linalg.svd(MG, compute_uv=False)[-1]
    bound.advance(M, 0.3, v)
    rho = max(abs(1 - 0.3 * lam))
    assert bound.v_bar == pytest.approx(rho**2 * min(0.5 * (16 / 2 + 16 / 3), 0.5 * float(v @ v) / sig**2))
    assert bound.eta() == pytest.approx(math.sqrt(2 * 3.0 * bound.v_bar))
    # a rank-deficient M: the first step fixes the row space (V̄ restarts at its cap), the next
    # ones contract the row-space part over the nonzero eigenvalue only
    flat = SampledErrorBound(np.array([2.0, 2.0]), np.array([4.0, 4.0]))
    M = np.array([[1.0, 2.0], [0.5, 1.0]])
    flat.advance(M, 0.01, np.array([0.1, 0.05]))
    assert flat.eta() == 4.0
    v = np.array([0.1, 0.05])
    flat.advance(2.0 * M, 0.01, v)  # same row space
    sv = np.linalg.svd(2.0 * M * np.sqrt(2.0), compute_uv=False)
    rho = abs(1 - 0.01 * sv[0] ** 2)
    assert flat.v_bar == pytest.approx(rho**2 * min(flat.v_cap, 0.5 * float(v @ v) / sv[0] ** 2))
    flat.advance(M, 0.01, v, projected=True)  # clipping may mix null-space error into R: restart
    assert flat.eta() == 4.0
