"""FF-CBF / RFF-CBF (thesis §2.2) and the exponential CBF: exact derivatives and Theorems 2.1–2.2."""

import math

import numpy as np
import pytest

from safe_envs.constraints.collision import BicycleBody, PairDistance, PointMassBody
from safe_envs.dynamics.multi_bicycle import MultiBicycle, joint_from_code_order, joint_to_code_order
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.testing import numerical_jacobian, relative_error
from wrappers.cbf import ZeroingCBF
from wrappers.cbf.base import StepContext
from wrappers.cbf.class_k import Linear
from wrappers.cbf.exponential import ExponentialCBF
from wrappers.cbf.future_focused import CollisionCBF
from safe_envs.constraints.future_focused import (
    FutureFocusedBarrier,
    Horizon,
    Relaxation,
    RelaxedFutureFocusedBarrier,
    future_focused_terms,
    relaxed_terms,
    rff_components,
    tau_hat_terms,
)

TWO = MultiBicycle(2)


def _pair(distance=2.0):
    return PairDistance("h0_0_1", BicycleBody("a", 0), BicycleBody("b", 5), distance, 10)


def _state_with_tau_star(rng, target, horizon):
    """A two-bicycle state whose τ̂* (2.19) equals ``target`` exactly."""
    z = np.zeros(10)
    z[[2, 7]] = rng.uniform(-math.pi, math.pi, 2)
    z[[3, 8]] = rng.uniform(-0.4, 0.4, 2)
    z[[4, 9]] = rng.uniform(1.0, 8.0, 2)
    z[5:7] = rng.normal(size=2) * 5
    nu = TWO.f(z)[0:2] - TWO.f(z)[5:7]
    b = nu @ nu
    tau_star = target * (b + horizon.eps) / b
    perp = np.array([-nu[1], nu[0]]) / math.sqrt(b) * rng.normal() * 3
    z[0:2] = z[5:7] - tau_star * nu + perp  # ξ = −τ* ν + ξ⊥
    return z


@pytest.mark.parametrize("kind", ["ff", "rff"])
@pytest.mark.parametrize("region", ["interior", "near_zero", "near_tau_bar", "beyond", "negative"])
def test_barrier_gradients_match_finite_differences(kind, region, rng):
    """∂h/∂x exact incl. τ̂'s smooth saturation (widths 1/k around 0 and τ̄)."""
    horizon = Horizon(5.0, 1000.0, 1e-3)
    targets = {"interior": 2.3, "near_zero": 3e-4, "near_tau_bar": 5.0 - 4e-4, "beyond": 7.0, "negative": -1.5}
    base = _pair()
    barrier = FutureFocusedBarrier(base, horizon) if kind == "ff" else RelaxedFutureFocusedBarrier(base, horizon)
    for _ in range(15):
        z = _state_with_tau_star(rng, targets[region], horizon)
        tau = barrier.tau_hat(z)
        if kind == "rff" and abs(tau - 1.0 - 1e-3) < 1e-4:
            continue  # the kink of max(τ̂ − 1, ε) itself
        num = numerical_jacobian(lambda y: barrier.value(0.0, y), z, eps=1e-8)
        assert relative_error(barrier.grad(0.0, z), num) < 2e-5, (region, barrier.grad(0.0, z), num)


def test_smooth_saturation_region_is_exercised(rng):
    """τ̂ is strictly between the branches in the saturation region, and ∂τ̂/∂ξ there is large (~k)."""
    horizon = Horizon()
    z = _state_with_tau_star(rng, 3e-4, horizon)
    base = _pair()
    tau, dxi, dnu = tau_hat_terms(base.relative_position(z), base.relative_velocity(z), horizon)
    assert 0.0 < tau < 3e-4
    num = numerical_jacobian(lambda y: np.array([tau_hat_terms(y[:2], y[2:], horizon)[0]]), np.r_[base.relative_position(z), base.relative_velocity(z)], 1e-9)
    np.testing.assert_allclose(np.r_[dxi, dnu], num[0], rtol=1e-4, atol=1e-8)


def test_agent_obstacle_pair_gradients(rng):
    """The same barriers between a bicycle and a point-mass moving obstacle (highway merge, warehouse)."""
    base = PairDistance("h0_ego_obs", BicycleBody("ego", 0), PointMassBody("obs", 5), 2.5, 9)
    for barrier in (FutureFocusedBarrier(base), RelaxedFutureFocusedBarrier(base, relaxation=Relaxation(0.5, mode="constant"))):
        for _ in range(10):
            x = np.r_[rng.normal(size=2) * 4, rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(0, 8), rng.normal(size=2) * 4, rng.normal(size=2) * 3]
            num = numerical_jacobian(lambda y: barrier.value(0.0, y), x, eps=1e-8)
            assert relative_error(barrier.grad(0.0, x), num) < 2e-5


def test_h0_hessian_and_batching(rng):
    base = _pair()
    xs = rng.normal(size=(6, 10)) * 4
    np.testing.assert_allclose(base.value(0, xs), [base.value(0, x) for x in xs])
    np.testing.assert_allclose(base.grad(0, xs), [base.grad(0, x) for x in xs])
    for x in xs:
        assert relative_error(base.hessian(0, x), numerical_jacobian(lambda y: base.grad(0, y), x)) < 1e-8
    ff = FutureFocusedBarrier(base)
    np.testing.assert_allclose(ff.grad(0, xs), [ff.grad(0, x) for x in xs])


def test_theorem_2_1_part_2(rng):
    """h_τ̂ ≤ h0 whenever τ̂ ≤ 2τ̂* (Theorem 2.1(2)), on many random (ξ, ν)."""
    horizon = Horizon()
    xi = rng.normal(size=(20000, 2)) * 10
    nu = rng.normal(size=(20000, 2)) * 8
    h, _, _, h0, tau, _, _ = future_focused_terms(xi, nu, 2.0, horizon)
    ts = -np.sum(xi * nu, axis=1) / (np.sum(nu * nu, axis=1) + horizon.eps)
    mask = tau <= 2 * ts
    assert mask.sum() > 5000
    assert np.all(h[mask] <= h0[mask] + 1e-9)


def test_theorem_2_2_boundary_argument(rng):
    """On the physical boundary (h0 = 0) with ḣ0 < 0, H < 0 — so keeping H ≥ 0 (2.25) excludes it (Theorem 2.2)."""
    n = 5000
    ang = rng.uniform(0, 2 * math.pi, n)
    xi = 2.0 * np.c_[np.cos(ang), np.sin(ang)]  # ‖ξ‖ = 2R
    nu = rng.normal(size=(n, 2)) * 6
    approaching = np.sum(xi * nu, axis=1) < -1e-3
    H, *_ = relaxed_terms(xi[approaching], nu[approaching], 2.0, Horizon(), Relaxation())
    assert approaching.sum() > 1000
    assert np.all(H < 0)


def _ctx(spec, x, u_nom, free):
    fixed = np.setdiff1d(np.arange(spec.model.control_dim), free)
    return StepContext.build(spec, 0.0, x, u_nom, 0.01, np.asarray(free), fixed)


@pytest.mark.parametrize("barrier", ["ff", "rff", "rff-constant"])
@pytest.mark.parametrize("free", [[1, 3], [0, 1], [0, 1, 2, 3]])
def test_vectorized_collision_rows_equal_generic_zeroing_rows(barrier, free, rng):
    """CollisionCBF (all pairs at once, scalar or batched) gives ZeroingCBF's rows over the barrier objects."""
    n = 3
    model = MultiBicycle(n)
    pairs = [PairDistance(f"h0_{i}_{j}", BicycleBody(str(i), 5 * i), BicycleBody(str(j), 5 * j), 2.0, 15) for i, j in ((0, 1), (0, 2), (1, 2))]
    bounds = InputBounds.symmetric(np.tile([math.pi / 2, 9.81], n))
    spec = SafetySpec(model, tuple(pairs), bounds)
    relaxation = Relaxation(0.5, mode="constant") if barrier == "rff-constant" else Relaxation()
    cond = CollisionCBF(barrier=barrier[:3].rstrip("-"), relaxation=relaxation, alpha=Linear(10.0))
    cond.bind(spec)
    generic = ZeroingCBF(alpha=Linear(10.0))
    generic.bind(SafetySpec(model, cond.barriers, bounds))
    for _ in range(10):
        x = rng.normal(size=15) * 4
        x[3::5] = rng.uniform(-0.4, 0.4, n)
        u = rng.normal(size=2 * n)
        ctx = _ctx(spec, x, u, [f for f in free if f < 2 * n])
        b = generic.rows(ctx)
        for a in (cond._rows_floats(ctx), cond._rows_vectorized(ctx)):  # the scalar path of small scenes, the batched one
            np.testing.assert_allclose(a.A_u, b.A_u, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(a.b, b.b, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(a.values, b.values, rtol=1e-12)


def test_ff_drift_vanishes_at_the_predicted_minimum(rng):
    """L_f h_τ̂ → 0 for non-turning agents with 0 < τ* < τ̄ ((2.22) and its footnote)."""
    spec = SafetySpec(TWO, (_pair(),), InputBounds.symmetric([1.0, 9.81, 1.0, 9.81]))
    cond = CollisionCBF(barrier="ff", alpha=Linear(1e-12))
    cond.bind(spec)
    for _ in range(10):
        z = _state_with_tau_star(rng, 2.0, Horizon())
        z[[3, 8]] = 0.0  # β = 0: not turning
        rows = cond.rows(_ctx(spec, z, np.zeros(4), [1, 3]))
        assert abs(rows.b[0]) < 1e-3 * (1 + abs(rows.values[0]))


def test_exponential_cbf_rows_are_the_second_derivative(rng):
    """A·u − b = ḧ + l1·ḣ + l0·h along ẋ = f + g u, checked by differentiating ḣ numerically."""
    spec = SafetySpec(TWO, (_pair(),), InputBounds.symmetric([2.0, 9.81, 2.0, 9.81]))
    cond = ExponentialCBF(l0=10.0, l1=math.sqrt(60.0))
    cond.bind(spec)
    h = spec.constraints[0]
    for free in ([1, 3], [0, 1, 2, 3]):
        for _ in range(8):
            x = rng.normal(size=10) * 3
            x[[3, 8]] = rng.uniform(-0.4, 0.4, 2)
            u = rng.normal(size=4)
            ctx = _ctx(spec, x, u, free)
            rows = cond.rows(ctx)
            u_full = ctx.u_fixed.copy()
            u_full[free] = u[free]
            xdot = lambda y: TWO.xdot(y, u_full)
            hdot = lambda y: h.grad(0, y) @ xdot(y)
            hddot = numerical_jacobian(hdot, x, 1e-6) @ xdot(x)
            expected = hddot + cond.l1 * hdot(x) + cond.l0 * h.value(0, x)
            assert abs(rows.A_u[0] @ u[free] - rows.b[0] - expected) < 1e-5 * (1 + abs(expected))


def test_named_errors():
    with pytest.raises(ConfigError):
        Horizon(tau_bar=-1.0)
    with pytest.raises(ConfigError):
        Relaxation(mode="bogus")
    with pytest.raises(ConfigError):
        CollisionCBF(barrier="xx")
    with pytest.raises(ConfigError):
        ExponentialCBF(l0=-1.0)
    with pytest.raises(ConfigError):
        PairDistance("p", BicycleBody("a", 0), BicycleBody("b", 0), 2.0, 10)
    with pytest.raises(ConfigError):
        FutureFocusedBarrier("not a pair")
    spec = SafetySpec(TWO, (_pair(),), InputBounds.symmetric([1.0, 1.0, 1.0, 1.0]))
    from safe_envs.constraints.speed import SpeedEnvelope

    spec_speed = SafetySpec(TWO, (SpeedEnvelope("speed_0", 4, 10.0),), spec.input_bounds)
    with pytest.raises(ConfigError, match="relative-degree-2"):
        ExponentialCBF().bind(spec_speed)
    with pytest.raises(ConfigError, match="PairDistance"):
        CollisionCBF().bind(spec_speed)


def test_joint_model_jacobian_and_code_order(rng):
    model = MultiBicycle(3)
    for _ in range(5):
        z = rng.normal(size=15)
        assert relative_error(model.f_jacobian(z), numerical_jacobian(model.f, z)) < 1e-7
        code = joint_to_code_order(z)
        np.testing.assert_array_equal(code[3::5], z[4::5])
        np.testing.assert_array_equal(joint_from_code_order(code), z)
    zs = rng.normal(size=(4, 15))
    np.testing.assert_allclose(model.f(zs), [model.f(z) for z in zs])
    np.testing.assert_allclose(model.f_jacobian(zs), [model.f_jacobian(z) for z in zs])
    with pytest.raises(ConfigError):
        model.f(np.zeros(7))


@pytest.mark.parametrize("free", [[1, 3, 5], [0, 1], [0, 1, 2, 3, 4, 5]])
def test_vectorized_exponential_pair_rows_equal_the_generic_rows(free, rng):
    """ExponentialCBF's pair path (all h0_ij at once) gives the generic Hessian/Jacobian rows."""
    n = 3
    model = MultiBicycle(n)
    pairs = [PairDistance(f"h0_{i}_{j}", BicycleBody(str(i), 5 * i), BicycleBody(str(j), 5 * j), 2.0, 15) for i, j in ((0, 1), (0, 2), (1, 2))]
    spec = SafetySpec(model, tuple(pairs), InputBounds.symmetric(np.tile([math.pi / 2, 9.81], n)))
    cond = ExponentialCBF(l0=10.0, l1=math.sqrt(60.0))
    cond.bind(spec)
    assert cond._geometry is not None
    for _ in range(10):
        x = rng.normal(size=15) * 4
        x[3::5] = rng.uniform(-0.4, 0.4, n)
        ctx = _ctx(spec, x, rng.normal(size=2 * n), free)
        generic = cond._generic_rows(ctx)
        for fast in (cond._pair_rows(ctx), cond._pair_rows_floats(ctx)):
            np.testing.assert_allclose(fast.A_u, generic.A_u, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(fast.b, generic.b, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(fast.values, generic.values, rtol=1e-12, atol=1e-12)
    mixed = PairDistance("h0_ego_obs", BicycleBody("ego", 0), PointMassBody("obs", 5), 2.5, 9)
    spec_pm = SafetySpec(_PointMassAndBicycle(), (mixed,), InputBounds.symmetric([1.0, 9.81, 3.0, 3.0]))
    cond = ExponentialCBF()
    cond.bind(spec_pm)
    for _ in range(5):
        x = np.r_[rng.normal(size=2) * 4, rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(0, 8), rng.normal(size=2) * 4, rng.normal(size=2) * 3]
        ctx = _ctx(spec_pm, x, rng.normal(size=4), [0, 1, 2, 3])
        generic = cond._generic_rows(ctx)
        for fast in (cond._pair_rows(ctx), cond._pair_rows_floats(ctx)):
            np.testing.assert_allclose(fast.A_u, generic.A_u, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(fast.b, generic.b, rtol=1e-9, atol=1e-9)


class _PointMassAndBicycle(MultiBicycle):
    """A bicycle [x, y, ψ, β, v] and a double integrator [x, y, ẋ, ẏ] with u = [ω, a, a_x, a_y] (test model)."""

    def __init__(self):
        super().__init__(1)
        self.state_dim, self.control_dim = 9, 4

    def f(self, z):
        z = np.asarray(z, dtype=float)
        out = np.zeros(z.shape)
        out[..., :5] = MultiBicycle(1).f(z[..., :5])
        out[..., 5:7] = z[..., 7:9]
        return out

    def g(self, z):
        g = np.zeros(np.shape(z)[:-1] + (9, 4))
        g[..., 3, 0] = g[..., 4, 1] = g[..., 7, 2] = g[..., 8, 3] = 1.0
        return g

    def f_jacobian(self, z):
        J = np.zeros(np.shape(z)[:-1] + (9, 9))
        J[..., :5, :5] = MultiBicycle(1).f_jacobian(np.asarray(z)[..., :5])
        J[..., 5, 7] = J[..., 6, 8] = 1.0
        return J

    def g_jacobian(self, z):
        return np.zeros(np.shape(z)[:-1] + (9, 4, 9))


# ---------------------------------------------------------------------------------------------- §2.2.2
from safe_envs.constraints.turning import TurningFutureFocusedBarrier  # noqa: E402


def _turning_state(rng, n=2):
    z = np.zeros(5 * n)
    for i in range(n):
        z[5 * i : 5 * i + 2] = rng.normal(size=2) * 6
        z[5 * i + 2] = rng.uniform(-math.pi, math.pi)
        z[5 * i + 3] = rng.uniform(-0.5, 0.5)
        z[5 * i + 4] = rng.uniform(1.0, 8.0)
    return z


def test_turning_prediction_is_the_zero_control_flow(rng):
    """BicycleBody.predict solves (2.12) with û = 0 exactly (vs RK4), and its Jacobians are exact."""
    body, model = BicycleBody("a", 0, lr=1.2), MultiBicycle(1, 1.2)
    for beta in (0.0, 2e-4, 0.35, -0.7):
        z = np.r_[rng.normal(size=2), rng.uniform(-3, 3), beta, rng.uniform(0.5, 8.0)]
        y, h = z.copy(), 0.001
        for _ in range(3000):  # RK4 to τ = 3
            k1 = model.f(y); k2 = model.f(y + h / 2 * k1); k3 = model.f(y + h / 2 * k2); k4 = model.f(y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        p, v, _ = body.predict(z, np.array([3.0]))
        np.testing.assert_allclose(p[0], y[:2], atol=1e-9)
        np.testing.assert_allclose(v[0], model.f(y)[:2], atol=1e-9)
        tau = np.array([0.7, 2.9])
        dp, dv = body.predict_jacobians(z, tau)
        for k in range(2):
            num_p = numerical_jacobian(lambda s: body.predict(s, tau[k : k + 1])[0][0], z, 1e-6)
            num_v = numerical_jacobian(lambda s: body.predict(s, tau[k : k + 1])[1][0], z, 1e-6)
            assert relative_error(dp[k], num_p) < 1e-6 and relative_error(dv[k], num_v) < 1e-6


def test_turning_minimizer_is_the_first_global_minimum(rng):
    """τ* of (2.16) against a dense brute-force search of D² over [0, τ̄]."""
    barrier = TurningFutureFocusedBarrier(_pair(), tau_bar=5.0)
    dense = np.linspace(0.0, 5.0, 20001)
    for _ in range(25):
        z = _turning_state(rng)
        tau, d2, _ = barrier.minimizer(z)
        xi = barrier._relative(z, dense)[0]
        brute = np.sum(xi * xi, axis=1)
        assert d2 <= brute.min() + 1e-9
        assert d2 >= brute.min() - 1e-3 * (1 + brute.min())  # the dense grid's own resolution
        assert abs(tau - dense[np.argmin(brute)]) < 1e-3 or abs(d2 - brute.min()) < 1e-6


def test_turning_prediction_without_slip_is_the_clipped_straight_line(rng):
    """β = 0: h_T = min over [0, τ̄] of ‖ξ + ντ‖² − (2R)² (what (2.18)–(2.19) approximate smoothly)."""
    from safe_envs.scenarios.intersection import predicted_min_distance_sq

    base = _pair()
    barrier = TurningFutureFocusedBarrier(base, tau_bar=5.0)
    for _ in range(30):
        z = _turning_state(rng)
        z[[3, 8]] = 0.0
        expected = predicted_min_distance_sq(base.relative_position(z), base.relative_velocity(z), 5.0) - 4.0
        assert barrier.value(0.0, z) == pytest.approx(expected, rel=1e-10, abs=1e-9)


@pytest.mark.parametrize("relaxation", [None, Relaxation(), Relaxation(0.5, mode="constant")])
def test_turning_barrier_gradients_match_finite_differences(relaxation, rng):
    """∇h_T (Danskin, plus the implicit-function term of k0(τ*) for the RFF form) vs central differences."""
    barrier = TurningFutureFocusedBarrier(_pair(), tau_bar=5.0, relaxation=relaxation)
    checked = 0
    for _ in range(30):
        z = _turning_state(rng)
        tau, _, interior = barrier.minimizer(z)
        if relaxation is not None and relaxation.mode == "tau_scaled" and abs(tau - 1.0 - 1e-3) < 1e-3:
            continue  # the kink of max(τ* − 1, ε)
        num = numerical_jacobian(lambda y: barrier.value(0.0, y), z, eps=1e-7)
        if relative_error(barrier.grad(0.0, z), num) < 1e-5:
            checked += 1
        else:  # only where two minima (nearly) tie may the gradient jump (a kink of the min)
            lo, hi = barrier.minimizer(z - 1e-5 * num), barrier.minimizer(z + 1e-5 * num)
            assert abs(lo[0] - hi[0]) > 1e-2, (tau, barrier.grad(0.0, z), num)
    assert checked >= 25


def test_turning_collision_rows_are_the_barrier_derivative(rng):
    """CollisionCBF(prediction="turning"): A·u − b = ḣ_T + α(h_T) along ẋ = f + g u (numerical ḣ)."""
    spec = SafetySpec(TWO, (_pair(),), InputBounds.symmetric([1.5, 9.81, 1.5, 9.81]))
    for barrier in ("ff", "rff"):
        cond = CollisionCBF(barrier=barrier, alpha=Linear(10.0), prediction="turning")
        cond.bind(spec)
        h = cond.barriers[0]
        for _ in range(10):
            z = _turning_state(rng)
            u = rng.normal(size=4)
            ctx = _ctx(spec, z, u, [0, 1, 2, 3])
            rows = cond.rows(ctx)
            xdot = TWO.xdot(z, u)
            d = 1e-6
            hdot = (h.value(0, z + d * xdot) - h.value(0, z - d * xdot)) / (2 * d)
            expected = hdot + 10.0 * h.value(0, z)
            assert abs(rows.A_u[0] @ u - rows.b[0] - expected) < 1e-4 * (1 + abs(expected))


def test_turning_option_through_the_builder_runs_safely():
    import gymnasium as gym

    from agents.registry import make_agent
    from safe_envs.app.rollout import run_episode
    from wrappers import make_filter

    env = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True, scenario="left_turn", horizon=1.5), "rff-cbf", prediction="turning")
    assert env.conditions[-1].prediction == "turning"
    ep = run_episode(env, make_agent(None, env), seed=0, keep_infos=True)
    assert min(v for info in ep.infos for k, v in info["constraints"].items() if k.startswith("h0")) >= -1e-2
    with pytest.raises(ConfigError):
        make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True), "e-cbf", prediction="turning")
    with pytest.raises(ConfigError):
        CollisionCBF(prediction="circles")


def test_rff_saturated_rate_kept_adds_the_tau_term_only_where_the_max_saturates(rng):
    """``saturated_rate="kept"`` (the author's row): ∂H gains gain·h0·∂τ̂ where τ̂ − 1 ≤ ε, nothing elsewhere."""
    kept = Relaxation(saturated_rate="kept")
    saturated = unsaturated = 0
    for _ in range(200):
        xi, nu = rng.normal(size=2) * 4, rng.normal(size=2) * 3
        H, H_xi, H_nu, h0, tau = relaxed_terms(xi, nu, 2.0, Horizon(), Relaxation())
        Hk, Hk_xi, Hk_nu, _, _ = relaxed_terms(xi, nu, 2.0, Horizon(), kept)
        _, dt_xi, dt_nu = tau_hat_terms(xi, nu, Horizon())
        assert Hk == pytest.approx(H)  # the value is (2.23) either way
        if tau - 1.0 > 1e-3:
            unsaturated += 1
            np.testing.assert_allclose(Hk_xi, H_xi, rtol=1e-12)
        else:
            saturated += 1
            np.testing.assert_allclose(Hk_xi, H_xi + 0.1 * h0 * dt_xi, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(Hk_nu, H_nu + 0.1 * h0 * dt_nu, rtol=1e-9, atol=1e-12)
        # the scalar kernel of small scenes gives the same numbers
        Hs, Hs_xi, Hs_nu, _, _ = rff_components(float(xi[0]), float(xi[1]), float(nu[0]), float(nu[1]), 4.0, Horizon(), kept, math.tanh, max)
        np.testing.assert_allclose([Hs, *Hs_xi, *Hs_nu], [Hk, *Hk_xi, *Hk_nu], rtol=1e-9, atol=1e-12)
    assert saturated > 20 and unsaturated > 20
    with pytest.raises(ConfigError, match="saturated_rate"):
        Relaxation(saturated_rate="sometimes")
    with pytest.raises(ConfigError, match="turning"):
        CollisionCBF(barrier="rff", relaxation=kept, prediction="turning")
