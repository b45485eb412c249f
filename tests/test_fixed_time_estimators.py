"""Fixed-time estimators of thesis Chapter 3 on synthetic regressions: convergence within the bounds
(3.23)/(3.33), the error bound η(t) (3.44)–(3.52), the filters (3.18), and the assumption checks."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.fixed_time import (
    AssumptionError,
    CriticallyDampedFilter,
    FilteredFixedTimeEstimator,
    FixedTimeErrorBound,
    RegressionFixedTimeEstimator,
    diagonal_gain,
)

THETA_BOX = InputBounds(np.array([-3.0, -3.0]), np.array([3.0, 3.0]))


class SyntheticModel(ControlAffineModel):
    """ẋ = u + Δ(x)θ on ℝ², with a persistently exciting full-rank Δ or a rank-1 Δ of constant null space."""

    state_dim = control_dim = param_dim = 2

    def __init__(self, rank_deficient=False):
        self.rank_deficient = rank_deficient

    def f(self, x):
        return np.zeros(2)

    def g(self, x):
        return np.eye(2)

    def regressor(self, x):
        s = 1.0 + 0.5 * math.sin(x[0])
        if self.rank_deficient:
            return s * np.array([[1.0, 2.0], [0.5, 1.0]])  # σ̲ = 2.5 s ≥ 1.25, null space span{(2, −1)}
        return np.array([[1.0 + 0.5 * math.sin(x[0]), 0.3], [0.2 * math.cos(x[1]), 1.0 + 0.3 * math.cos(x[0])]])


def _spec(rank_deficient=False):
    return SafetySpec(model=SyntheticModel(rank_deficient), constraints=(), input_bounds=InputBounds.symmetric([5.0, 5.0]), parameter_bounds=THETA_BOX)


def _run(est, theta_star, steps, dt=1e-4, x0=(0.3, -0.2)):
    """Euler plant driven by an exciting input; returns times, θ̂ and the regressors along the run."""
    model = est.spec.model
    x = np.array(x0, float)
    est.reset(0.0, x)
    ts, thetas, deltas, etas = [], [], [], []
    for k in range(steps):
        t = k * dt
        u = np.array([2.0 * math.sin(7.0 * t), 1.5 * math.cos(5.0 * t)])
        xdot = u + model.regressor(x) @ theta_star
        x_next = x + dt * xdot
        est.update(Measurement(t, x, u, x_next, dt, xdot))
        x = x_next
        ts.append(t + dt)
        thetas.append(est.theta_hat)
        deltas.append(model.regressor(x))
        etas.append(est.error_bound(t + dt)[0])
    return np.array(ts), np.array(thetas), np.array(deltas), np.array(etas)


def _initial_estimates(rng, n=6):
    return [rng.uniform(THETA_BOX.lower, THETA_BOX.upper) for _ in range(n)]


TOL = 1e-3  # the discrete-time (dt = 1e-4) chatter floor of the finite-time laws is ~1e-5


def test_bla_reaches_theta_star_before_bound_3_23(rng):
    theta_star = np.array([-1.2, 0.7])
    for theta0 in _initial_estimates(rng):
        est = FilteredFixedTimeEstimator(_spec(), gamma=5.0, theta0=theta0)
        ts, th, _, _ = _run(est, theta_star, 3500)
        T = est.settling_time_bound
        assert T == pytest.approx(est.warmup + 1 / (50 * 0.2) + 1 / (50 * 0.2))
        after = ts >= T
        assert after.any()
        assert np.max(np.abs(th[after] - theta_star)) < TOL, (theta0, np.max(np.abs(th[after] - theta_star)))
        assert not est.violations


def _predictor_sigma(spec, theta_star, gamma):
    """σ̲(W) after the warm-up on this input (Remark 3.5: a lower bound from domain knowledge, here measured)."""
    est = RegressionFixedTimeEstimator(spec, scheme="predictor", gamma=gamma, sigma_min=1e-6)
    model, x, sig = spec.model, np.array([0.3, -0.2]), []
    est.reset(0.0, x)
    for k in range(6000):
        t = k * 1e-4
        u = np.array([2.0 * math.sin(7.0 * t), 1.5 * math.cos(5.0 * t)])
        x_next = x + 1e-4 * (u + model.regressor(x) @ theta_star)
        est.update(Measurement(t, x, u, x_next, 1e-4, None))
        x = x_next
        if t >= est.warmup:
            sig.append(np.linalg.svd(est.W, compute_uv=False)[-1 if not model.rank_deficient else 0])
    return 0.9 * min(sig)


# (Γ, σ̲) per scheme: the predictor's W ≈ Δ/k_e is ten times smaller than Δ, so it gets a larger Γ
_PRO_GAINS = {"perfect-rate": (20.0, 0.5), "finite-difference": (20.0, 0.5)}


@pytest.mark.parametrize("scheme", ["perfect-rate", "finite-difference", "predictor"])
def test_pro_reaches_theta_star_before_bound_3_33(rng, scheme):
    theta_star = np.array([0.8, -2.1])
    gamma, sigma = _PRO_GAINS.get(scheme) or (2e4, _predictor_sigma(_spec(), theta_star, 2e4))
    for theta0 in _initial_estimates(rng, 4):
        est = RegressionFixedTimeEstimator(_spec(), scheme=scheme, gamma=gamma, sigma_min=sigma, theta0=theta0)
        est.reset(0.0, np.zeros(2))
        T = est.settling_time_bound
        assert T - est.warmup == pytest.approx(5 * math.pi / (2 * est.k_v**2 * 0.5))
        ts, th, _, _ = _run(est, theta_star, int((T + 0.05) / 1e-4))
        after = ts >= T
        assert np.max(np.abs(th[after] - theta_star)) < TOL, (scheme, theta0)
        assert "sigma_min" not in est.violations


@pytest.mark.parametrize("scheme", ["perfect-rate", "predictor"])
def test_pro_rank_deficient_learns_the_disturbance_not_theta(rng, scheme):
    """Δθ̂ → Δθ* (θ̂ → Ω (3.13)) before T (3.33), while θ̂ itself keeps its null-space error."""
    theta_star = np.array([1.0, -1.0])
    null = np.array([2.0, -1.0]) / math.sqrt(5.0)
    gamma, sigma = (4.0, 1.25) if scheme == "perfect-rate" else (2e3, _predictor_sigma(_spec(True), theta_star, 2e3))
    for theta0 in _initial_estimates(rng, 4):
        est = RegressionFixedTimeEstimator(_spec(True), scheme=scheme, gamma=gamma, sigma_min=sigma, theta0=theta0)
        est.reset(0.0, np.zeros(2))
        T = est.settling_time_bound
        ts, th, deltas, _ = _run(est, theta_star, int((T + 0.05) / 1e-4))
        after = ts >= T
        err = theta_star - th
        dist_err = np.linalg.norm(np.einsum("kij,kj->ki", deltas, err), axis=1)
        assert np.max(dist_err[after]) < 10 * TOL
        # the null-space component of θ̃ never changes: (3.40)
        np.testing.assert_allclose(err[-1] @ null, (theta_star - theta0) @ null, atol=1e-9)
        assert "sigma_min" not in est.violations
    assert abs((theta_star - theta0) @ null) > 1e-3  # so θ̂ ≠ θ* on these runs


def test_bla_rank_deficient_holds_estimate_and_reports_missing_excitation():
    est = FilteredFixedTimeEstimator(_spec(True), gamma=5.0, theta0=[0.5, 0.5])
    _, th, _, _ = _run(est, np.array([1.0, -1.0]), 1500)
    np.testing.assert_array_equal(th[-1], [0.5, 0.5])  # P is singular: the law is never evaluated
    assert "persistent_excitation" in est.violations


@pytest.mark.parametrize("kind", ["bla", "pro", "pro-rank-deficient"])
def test_error_bound_is_monotone_bounds_the_error_and_vanishes(rng, kind):
    theta_star = rng.uniform(THETA_BOX.lower, THETA_BOX.upper)
    for theta0 in _initial_estimates(rng, 4):
        if kind == "bla":
            est = FilteredFixedTimeEstimator(_spec(), gamma=[5.0, 8.0], theta0=theta0)
            steps = 3500
        else:
            est = RegressionFixedTimeEstimator(
                _spec(kind.endswith("deficient")), gamma=20.0, sigma_min=0.5 if kind == "pro" else 1.25, theta0=theta0, error_bound="continuous"
            )
            steps = 800
        ts, th, deltas, eta = _run(est, theta_star, steps)
        assert np.all(np.diff(eta) <= 1e-12)
        err = theta_star - th
        if kind == "pro-rank-deficient":  # Corollary 3.2 bounds the row-space component θ̃_R
            _, _, Vt = np.linalg.svd(deltas[0])
            row = Vt[0]
            err = np.outer(err @ row, row)
        assert np.all(np.max(np.abs(err), axis=1) <= eta + TOL)
        model = est.error_bound_model()
        assert est.error_bound(model.zero_time + 1e-9)[0] == 0.0
        assert model.zero_time <= est.settling_time_bound + 1e-12


def test_error_bound_derivatives_match_finite_differences():
    bound = FixedTimeErrorBound(c_lo=3.0, c_hi=7.0, mu=5.0, gamma_diag=np.array([2.0, 3.0]), width=np.array([4.0, 4.0]), t_start=0.1, cap=False)
    for t in np.linspace(0.12, bound.zero_time - 1e-3, 7):
        eps = 1e-7
        fd = (bound.eta(t + eps) - bound.eta(t - eps)) / (2 * eps)
        assert bound.eta_rate(t) == pytest.approx(fd, rel=1e-5)
        fd2 = (bound.eta_rate(t + eps) - bound.eta_rate(t - eps)) / (2 * eps)
        assert bound.eta_accel(t) == pytest.approx(fd2, rel=1e-4)
    # (3.44) at t = 0 is √(2λ_max·½η(0)ᵀΓ⁻¹η(0)); the cap (default) replaces it by ϑ
    assert bound.eta(0.0) == pytest.approx(math.sqrt(2 * 3.0 * 0.5 * (16 / 2 + 16 / 3)))
    capped = FixedTimeErrorBound(3.0, 7.0, 5.0, np.array([2.0, 3.0]), np.array([4.0, 4.0]), 0.1)
    assert capped.eta(0.0) == 4.0 and capped.eta_rate(0.05) == 0.0


def test_critically_damped_filter_is_exact_for_piecewise_linear_input():
    """(3.18) with the input x(t) = sin t sampled and linearly interpolated: compare with an ODE solve."""
    k_e, dt = 0.05, 0.01
    filt = CriticallyDampedFilter(k_e)
    filt.reset(np.zeros(1))
    ts = np.arange(0.0, 1.0 + 1e-12, dt)
    for t0, t1 in zip(ts[:-1], ts[1:]):
        x0, x1 = math.sin(t0), math.sin(t1)
        filt.step(np.array([x0]), dt, np.array([(x1 - x0) / dt]))

    def rhs(t, s):
        i = min(int(t / dt), len(ts) - 2)
        xin = math.sin(ts[i]) + (math.sin(ts[i + 1]) - math.sin(ts[i])) * (t - ts[i]) / dt
        return [s[1], (xin - s[0] - 2 * k_e * s[1]) / k_e**2]

    ref = solve_ivp(rhs, (0, ts[-1]), [0.0, 0.0], rtol=1e-10, atol=1e-12, max_step=dt / 4).y[:, -1]
    np.testing.assert_allclose([filt.value[0], filt.rate[0]], ref, atol=1e-6)


def test_assumption_checks_raise_named_errors():
    spec = _spec()
    with pytest.raises(AssumptionError, match="diagonal"):
        diagonal_gain(np.array([[1.0, 0.1], [0.1, 1.0]]), 2)
    with pytest.raises(AssumptionError, match="positive definite"):
        diagonal_gain([1.0, -1.0], 2)
    with pytest.raises(AssumptionError, match="μ > 2"):
        RegressionFixedTimeEstimator(spec, mu=2.0, gamma=1.0)
    with pytest.raises(AssumptionError, match="θ̂\\(0\\) ∈ Θ"):
        RegressionFixedTimeEstimator(spec, gamma=1.0, theta0=[10.0, 0.0])
    est = FilteredFixedTimeEstimator(spec, gamma=1.0, gamma1=0.7, gamma2=1.2)
    est.reset(0.0, np.zeros(2))
    with pytest.raises(AssumptionError, match="Corollary 3.1"):
        est.error_bound(0.0)
    with pytest.raises(ConfigError, match="scheme"):
        RegressionFixedTimeEstimator(spec, scheme="magic")
    est = RegressionFixedTimeEstimator(spec, gamma=1.0)
    est.reset(0.0, np.zeros(2))
    with pytest.raises(ConfigError, match="rate sensor"):
        est.update(Measurement(0.0, np.zeros(2), np.zeros(2), np.zeros(2), 1e-3, None))
    with pytest.raises(AssumptionError, match="strictly safe"):
        from wrappers.estimators.fixed_time import initial_state_gain
        from safe_envs.constraints import EllipseExterior

        initial_state_gain(SafetySpec(SyntheticModel(), (EllipseExterior("o", [0, 0], [1, 1]),), spec.input_bounds, parameter_bounds=THETA_BOX), 0.0, np.zeros(2), 1.2)
