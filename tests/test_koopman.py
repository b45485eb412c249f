"""Koopman FxT identification (thesis §4.2): bases, the law (4.39), ξ(t) (4.43), DD-KM / DD-KG, Theorem 4.1."""

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.testing import numerical_jacobian
from wrappers.cbf.base import Measurement
from wrappers.estimators.data_driven_koopman import DataDrivenKoopmanGenerator, DataDrivenKoopmanMatrix
from wrappers.estimators.koopman import (
    KoopmanGeneratorEstimator,
    LiftedState,
    MonomialBasis,
    SinusoidBasis,
    koopman_settling_time,
    make_basis,
)
from wrappers.estimators.robust_fixed_time import critical_perturbation, k_v, robust_fxts_bounds


class _Drift(ControlAffineModel):
    """ẋ = 0·u on ℝ⁴ as the known model: the whole ẋ is the unknown d (a test plant for (4.28))."""

    state_dim = 4
    control_dim = 1

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        return np.zeros(np.shape(x) + (1,))


SPEC = SafetySpec(model=_Drift(), constraints=(), input_bounds=InputBounds.symmetric([1.0]))


@pytest.mark.parametrize("basis", [SinusoidBasis(4), SinusoidBasis(3, (1.0, 2.0, 3.0)), MonomialBasis(4), MonomialBasis(4, scale=100.0)])
def test_basis_jacobians_match_finite_differences(basis):
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(scale=2.0, size=basis.state_dim)
        np.testing.assert_allclose(basis.jacobian(x), numerical_jacobian(basis.values, x), atol=1e-7)
        assert np.linalg.norm(basis.values(x)) >= basis.norm_floor() - 1e-12


def test_sinusoid_basis_is_the_thesis_basis():
    b = SinusoidBasis(4)
    assert b.size == 16
    x = np.array([0.3, -1.2, 2.0, 0.7])
    psi = b.values(x)
    k = 1 * 2 + 1  # pair index: coordinate 1 (y) × 2 frequencies + frequency index 1 (n = 2); cos then sin
    np.testing.assert_allclose(psi[2 * k : 2 * k + 2], math.sqrt(2) * np.array([math.cos(2 * math.pi * x[1]), math.sin(2 * math.pi * x[1])]))
    lifted = LiftedState.of(b, x)
    # ∂ψ/∂x has orthogonal columns of norm π√(2(1² + 2²)) = √10·π; ‖ψ‖ = 4 everywhere
    np.testing.assert_allclose([lifted.sigma_min, lifted.sigma_max], [math.sqrt(10) * math.pi] * 2)
    assert b.norm_floor() == pytest.approx(np.linalg.norm(psi)) == pytest.approx(4.0)
    with pytest.raises(ConfigError):
        make_basis("fourier", 4)


def test_settling_time_of_the_default_gains():
    est = KoopmanGeneratorEstimator(SPEC)
    assert est.settling_time == pytest.approx(koopman_settling_time(1.0, 1.0, 10.0, 100.0, 4.0)) == pytest.approx(10 * math.pi / 1600)


def _identify(estimator, d: np.ndarray, x0: np.ndarray, steps: int, dt: float = 1e-3):
    """Run the plant ẋ = d (constant: ψ̇ = Lᵀψ exactly for the sinusoid basis); after each update
    record ‖d̃‖∞ at the sampled state, ξ(t) and ‖d̃‖∞ at the next state (where a filter uses d̂)."""
    x = x0.copy()
    estimator.reset(0.0, x)
    errors, bounds, ahead = [], [], []
    for k in range(steps):
        x_next = x + dt * d
        estimator.update(Measurement(t=k * dt, x=x, u=np.zeros(1), x_next=x_next, dt=dt))
        errors.append(float(np.abs(estimator.disturbance(x) - d).max()))
        bounds.append(estimator.bound((k + 1) * dt, x)[0])
        ahead.append(float(np.abs(estimator.disturbance(x_next) - d).max()))
        x = x_next
    return np.array(errors), np.array(bounds), np.array(ahead)


@pytest.mark.parametrize("integration, substeps", [("exact", 1), ("euler", 50)])
def test_fxt_law_identifies_an_in_span_disturbance_before_T_from_many_initial_estimates(integration, substeps):
    """Theorem 4.2's premise: ∂ψ/∂x·ẋ = Lᵀψ has an exact L (here ẋ = d constant, Assumption 4.2) and
    𝒩(Ψ(x)) is constant (the data are taken at one state). From any L̂(0), ν → 0 and d̂ = d by T (4.38)."""
    rng = np.random.default_rng(1)
    dt = 1e-3
    for trial in range(6):
        est = KoopmanGeneratorEstimator(SPEC, integration=integration, substeps=substeps)
        d = rng.uniform(-10.0, 10.0, size=4)
        x = rng.uniform(-3.0, 3.0, size=4)
        est.reset(0.0, x)
        est._L = rng.normal(scale=10.0 ** rng.uniform(-1, 2), size=est._L.shape)  # an arbitrary λ̂(0)
        T = est.settling_time
        for k in range(int(math.floor(T / dt))):
            est.update(Measurement(t=k * dt, x=x, u=np.zeros(1), x_next=x + dt * d, dt=dt))
        assert np.abs(est.disturbance(x) - d).max() < 1e-9, (trial, integration)


@pytest.mark.parametrize("integration, substeps", [("exact", 1), ("euler", 50)])
def test_fxt_law_tracks_an_in_span_disturbance_along_a_moving_trajectory(integration, substeps):
    """Along a trajectory 𝒩(Ψ(x(t))) moves, so λ̃ keeps a component the law cannot see: from λ̂(0) = 0,
    d̂ at the sampled state is within 1 % of ‖d‖∞ after T and one step ahead within 5 % (measured over
    these 60 steps: 0.05–0.1 % and 1.4–2.6 %, growing slowly with time; docs/koopman.md §Identification)."""
    rng = np.random.default_rng(4)
    for _ in range(3):
        est = KoopmanGeneratorEstimator(SPEC, integration=integration, substeps=substeps)
        d = rng.uniform(-10.0, 10.0, size=4)
        errors, _, ahead = _identify(est, d, rng.uniform(-3, 3, size=4), steps=60)
        settled = int(math.ceil(est.settling_time / 1e-3))
        assert errors[settled:].max() < 1e-2 * np.abs(d).max()
        assert ahead[settled:].max() < 5e-2 * np.abs(d).max()


def test_printed_error_bound_xi_bounds_the_reconstruction_error_along_runs():
    """ξ(t) of (4.43)–(4.47) as printed bounds ‖d − d̂‖∞ at the sampled and at the next state, and decreases."""
    rng = np.random.default_rng(2)
    for _ in range(3):
        est = KoopmanGeneratorEstimator(SPEC, bound_form="printed", disturbance_bound=10.0)
        d = rng.uniform(-10.0, 10.0, size=4)
        errors, bounds, ahead = _identify(est, d, rng.uniform(-3, 3, size=4), steps=100)
        assert np.all(errors <= bounds) and np.all(ahead <= bounds)
        assert np.all(np.diff(bounds) <= 1e-12)  # monotonically decreasing (Corollary 4.2)


def test_xi_rate_matches_finite_differences_of_xi():
    est = KoopmanGeneratorEstimator(SPEC)
    est.reset(0.0, np.zeros(4))
    model = est.error_bound_model
    sigma = est.sigma_max_w(np.zeros(4))
    for t in (0.0, 0.5, 3.0, 9.0):
        h = 1e-6
        fd = (model.value(t + h, sigma) - model.value(t - h, sigma)) / (2 * h) if t > 0 else (model.value(h, sigma) - model.value(0, sigma)) / h
        assert model.rate(t, sigma, 0.0) == pytest.approx(fd, rel=1e-4)
    assert model.value(model.zero_time + 1e-9, sigma) == 0.0


def test_exact_law_needs_a_uniform_gain():
    with pytest.raises(ConfigError, match="Γ = γI"):
        KoopmanGeneratorEstimator(SPEC, gamma=np.linspace(1, 2, 256))
    KoopmanGeneratorEstimator(SPEC, gamma=np.linspace(1, 2, 256), integration="euler")
    with pytest.raises(ConfigError):
        KoopmanGeneratorEstimator(SPEC, w=2.0)


def _linear_run(estimator, rates: np.ndarray, x0: np.ndarray, steps: int, dt: float):
    """x_{k+1} = e^{Λdt}x_k for diagonal Λ: noise-free samples of ẋ = Λx."""
    step = np.exp(rates * dt)
    x = x0.copy()
    estimator.reset(0.0, x)
    for k in range(steps):
        x_next = step * x
        estimator.update(Measurement(t=k * dt, x=x, u=np.zeros(1), x_next=x_next, dt=dt))
        x = x_next
    return x


def test_dd_km_recovers_a_linear_systems_koopman_matrix_exactly():
    """For ẋ = Λx (Λ diagonal) the monomials [z, z², 1] span an invariant subspace: U = diag(e^{λdt}, e^{2λdt}, 1)
    and L = log(U)/dt = diag(λ, 2λ, 0) exactly."""
    rates = np.array([-0.5, 0.3, -1.2, 0.8])
    dt = 0.1  # 5 s of one trajectory in the window: the 9 exponentials are numerically independent
    est = DataDrivenKoopmanMatrix(SPEC, basis="monomial", window=50, refit_every=60)  # one fit, on the full window
    _linear_run(est, rates, np.array([1.0, -2.0, 0.5, 1.5]), steps=60, dt=dt)
    np.testing.assert_allclose(est.generator, np.diag(np.concatenate([rates, 2 * rates, [0.0]])), atol=1e-6)
    # with L̂ = L the reconstruction (4.41) returns ẋ − f − g u: here d = Λx
    x = np.array([0.4, -0.3, 1.0, 2.0])
    np.testing.assert_allclose(est.disturbance(x), rates * x, atol=1e-5)


def test_dd_kg_is_the_first_order_generator_estimate():
    rates = np.array([-0.5, 0.3, -1.2, 0.8])
    dt = 0.1
    est = DataDrivenKoopmanGenerator(SPEC, basis="monomial", window=50)
    _linear_run(est, rates, np.array([1.0, -2.0, 0.5, 1.5]), steps=60, dt=dt)
    U = np.diag(np.exp(np.concatenate([rates, 2 * rates, [0.0]]) * dt))
    np.testing.assert_allclose(est.generator, (U - np.eye(9)) / dt, atol=1e-6)  # finite difference of the lifted states
    np.testing.assert_allclose(scipy.linalg.logm(U).real / dt, np.diag(np.concatenate([rates, 2 * rates, [0.0]])), atol=1e-9)


def test_theorem_4_1_bounds_bound_the_comparison_system():
    """V̇ = −α₁V^{1+1/μ} − α₂V^{1−1/μ} + α₃V (4.22) reaches V ≤ 1 before T (4.17) from D₀ (4.16)."""
    a, b, mu, sigma, gamma = 1.0, 1.0, 5.0, 0.5, 2.0
    kv = k_v(sigma, gamma)
    Y = critical_perturbation(a, b, mu, kv)
    for upsilon in (0.0, 0.3 * Y, 0.99 * Y, 1.01 * Y, 3.0 * Y):
        bounds = robust_fxts_bounds(a, b, mu, sigma, gamma, upsilon)
        assert bounds.global_attraction == (upsilon < Y)
        assert bounds.critical_perturbation == pytest.approx(Y)
        V0s = [1e8, 1e3, 10.0] if bounds.global_attraction else [min(bounds.attraction_level, 1e8)]
        for V0 in (v for v in V0s if v > 1.0):
            f = lambda t, v: [-bounds.alpha1 * v[0] ** (1 + 1 / mu) - bounds.alpha2 * v[0] ** (1 - 1 / mu) + bounds.alpha3 * v[0]]
            reach = lambda t, v: v[0] - 1.0
            reach.terminal = True
            sol = solve_ivp(f, (0.0, 2 * bounds.settling_time), [V0], events=reach, rtol=1e-9, atol=1e-12)
            assert sol.t_events[0].size == 1 and sol.t_events[0][0] <= bounds.settling_time, (upsilon, V0)
    assert robust_fxts_bounds(a, b, mu, sigma, gamma, 0.2).gamma_min_required == pytest.approx(2 * (0.2 / sigma) ** 2)
    with pytest.raises(ConfigError):
        robust_fxts_bounds(a, b, 2.0, sigma, gamma, 0.1)


class _Mixing(SinusoidBasis):
    """The sinusoid basis of M x for a mixing matrix M: ∂ψ/∂x = J(Mx)·M has non-orthogonal columns."""

    def __init__(self):
        super().__init__(4)
        self.M = np.array([[1.0, 0.3, 0.0, 0.0], [0.0, 1.0, -0.4, 0.0], [0.2, 0.0, 1.0, 0.5], [0.0, 0.1, 0.0, 1.0]])

    def values(self, x):
        return super().values(self.M @ x)

    def jacobian(self, x):
        return super().jacobian(self.M @ x) @ self.M

    def values_and_jacobian(self, x):
        return self.values(x), self.jacobian(x)


@pytest.mark.parametrize("basis", [SinusoidBasis(4), MonomialBasis(4, scale=100.0), _Mixing()])
def test_lifted_pseudoinverse_and_singular_values_match_the_svd(basis):
    """The closed form (JᵀJ diagonal) and the SVD branch agree with numpy's pinv and singular values."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = rng.normal(scale=2.0, size=4)
        lifted = LiftedState.of(basis, x)
        J = basis.jacobian(x)
        S = np.linalg.svd(J, compute_uv=False)
        np.testing.assert_allclose(lifted.pinv, np.linalg.pinv(J), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose([lifted.sigma_min, lifted.sigma_max], [S[-1], S[0]], rtol=1e-12)
        np.testing.assert_allclose(lifted.psi, basis.values(x), rtol=0, atol=0)
        assert lifted.psi_norm == pytest.approx(np.linalg.norm(lifted.psi), rel=1e-15)


def test_sinusoid_values_and_jacobian_are_values_and_jacobian():
    b = SinusoidBasis(3, (1.0, 2.0, 3.0))
    x = np.array([0.3, -1.1, 2.4])
    psi, J = b.values_and_jacobian(x)
    np.testing.assert_array_equal(psi, b.values(x))
    np.testing.assert_array_equal(J, b.jacobian(x))


def test_bound_is_a_pure_function_of_the_step_with_the_rate_against_the_last_update():
    """σ_max(W) varies with x for the monomial basis: ξ̇ (4.52) carries Λσ̇_max tan^{w/2}(A), σ̇_max by
    the backward difference against the state of the last update (the previous step). Asking bound()
    any number of times in a step (an observer, the float step, the general path) returns the same
    (ξ, ξ̇) and changes nothing; disturbance_error_bound() (an observer's read) agrees on ξ."""
    est = KoopmanGeneratorEstimator(SPEC, basis="monomial", basis_options={"scale": 1.0})
    x0 = np.array([0.5, -0.2, 0.3, 0.1])
    est.reset(0.0, x0)
    assert est.bound(0.0, x0)[1] == est.error_bound_model.rate(0.0, est.sigma_max_w(x0), 0.0)  # no earlier step: σ̇ = 0
    x1 = x0 + 0.01
    est.update(Measurement(t=0.0, x=x0, u=np.zeros(1), x_next=x1, dt=1e-3))
    first = est.bound(1e-3, x1)
    assert est.disturbance_error_bound(1e-3, x1) == first[0]
    assert est.bound(1e-3, x1) == first
    x_other = x1 + 0.05  # asking about another state at the same time does not move the difference's base
    est.bound(1e-3, x_other)
    assert est.bound(1e-3, x1) == first
    sigma_rate = (est.sigma_max_w(x1) - est.sigma_max_w(x0)) / 1e-3
    assert sigma_rate != 0.0
    assert first[1] == pytest.approx(est.error_bound_model.rate(1e-3, est.sigma_max_w(x1), sigma_rate), rel=1e-12)
    # the next update moves the base to x1: the step after differences against it
    x2 = x1 + 0.02
    est.update(Measurement(t=1e-3, x=x1, u=np.zeros(1), x_next=x2, dt=1e-3))
    second_rate = (est.sigma_max_w(x2) - est.sigma_max_w(x1)) / (2e-3 - 1e-3)
    assert est.bound(2e-3, x2)[1] == pytest.approx(est.error_bound_model.rate(2e-3, est.sigma_max_w(x2), second_rate), rel=1e-12)
