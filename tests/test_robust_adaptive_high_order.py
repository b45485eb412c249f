"""Remark 3.7: the high-relative-degree option ``high_order={"k1", "k0"}`` of the robust-adaptive CBF.

The test plant is a planar double integrator whose unknown term acts on the velocity rows only,

    ṗ = v,   v̇ = f_v(p, v) + u + Δ_v(v)θ*,   f_v = −k·v + b·[sin p₂, −sin p₁],
    Δ_v(v) = K_Δ·diag(1 + sin²v₁, 1 + cos²v₂)     (the thesis's Δ_F of §3.4.1.1, on the velocities),

with position constraints (a disc obstacle and a wall) of relative degree 2, so ∂h/∂x·g = 0 and
∂h/∂x·Δ = 0 as Remark 3.7 requires. Δ_v is not a pure drag −diag(v) on purpose: a drag regressor
vanishes at v = 0, so the premise σ̲(Δ) > s of Corollary 3.2 (iii), on which the error bound η(t)
and hence the guarantee rest, would fail whenever the vehicle is at rest; here σ̲(Δ) ≥ K_Δ.
"""

import numpy as np
import pytest

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError, MissingModelTermError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.constraints import FunctionConstraint
from safe_envs.testing import constraint_derivative_errors, numerical_jacobian, relative_error
from wrappers import make_filter
from wrappers.cbf.base import StepContext
from wrappers.cbf.robust_adaptive import RobustAdaptiveCBF
from wrappers.cbf.uncertainty import KnownParameters
from wrappers.estimators.fixed_time import AssumptionError, RegressionFixedTimeEstimator

GAINS = {"k1": 12.0, "k0": 32.0}  # s² + 12s + 32 = (s + 8)(s + 4): λ₁ = 8, λ₂ = 4
#: Theorem 3.4 gains for the random runs: Γ = 5·I (h(x₀) ≥ ½ϑᵀΓ⁻¹ϑ = 0.8 for x₀ ∈ S_r), σ̲ = K_Δ (a true
#: lower bound of σ̲(Δ)), a = b = 2: T = 0.27 s, and dt·Γ·σ̄²·(a + b) ≈ 0.1, so the Euler-discretized
#: law (3.35) tracks its continuous-time bound η(t) (checked along every run)
ESTIMATOR = {"gamma": 5.0, "a": 2.0, "b": 2.0, "sigma_min": 1.2}


class VelocityRegressorDoubleIntegrator(ControlAffineModel):
    """x = [p₁, p₂, v₁, v₂]; see the module docstring. ``position_gain`` > 0 adds K_p·I on the
    position rows (a current acting on p directly), which makes θ enter ḣ of a position constraint."""

    state_dim = 4
    control_dim = 2
    param_dim = 2

    def __init__(self, damping: float, coupling: float, k_delta: float, position_gain: float = 0.0) -> None:
        self.k, self.b, self.k_delta, self.k_p = damping, coupling, k_delta, position_gain

    def f(self, x):
        x = np.asarray(x, float)
        p1, p2, v1, v2 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        return np.stack([v1, v2, -self.k * v1 + self.b * np.sin(p2), -self.k * v2 - self.b * np.sin(p1)], axis=-1)

    def f_jacobian(self, x):
        x = np.asarray(x, float)
        J = np.zeros(x.shape + (4,))
        J[..., 0, 2] = J[..., 1, 3] = 1.0
        J[..., 2, 1] = self.b * np.cos(x[..., 1])
        J[..., 2, 2] = J[..., 3, 3] = -self.k
        J[..., 3, 0] = -self.b * np.cos(x[..., 0])
        return J

    def g(self, x):
        G = np.zeros(np.shape(x)[:-1] + (4, 2))
        G[..., 2, 0] = G[..., 3, 1] = 1.0
        return G

    def g_jacobian(self, x):
        return np.zeros(np.shape(x)[:-1] + (4, 2, 4))

    def regressor(self, x):
        x = np.asarray(x, float)
        D = np.zeros(x.shape[:-1] + (4, 2))
        D[..., 0, 0] = D[..., 1, 1] = self.k_p
        D[..., 2, 0] = self.k_delta * (1.0 + np.sin(x[..., 2]) ** 2)
        D[..., 3, 1] = self.k_delta * (1.0 + np.cos(x[..., 3]) ** 2)
        return D


def disc_obstacle(center, radius) -> FunctionConstraint:
    """h = ‖p − c‖² − r² on the position (relative degree 2)."""
    c = np.asarray(center, float)

    def value(t, x):
        d = np.asarray(x)[..., :2] - c
        return (d * d).sum(axis=-1) - radius**2

    def grad(t, x):
        x = np.asarray(x, float)
        out = np.zeros(x.shape)
        out[..., :2] = 2.0 * (x[..., :2] - c)
        return out

    def hessian(t, x):
        out = np.zeros(np.shape(x) + (np.shape(x)[-1],))
        out[..., 0, 0] = out[..., 1, 1] = 2.0
        return out

    return FunctionConstraint("disc", value, grad, hessian=hessian, relative_degree=2)


def wall(y_max) -> FunctionConstraint:
    """h = y_max − p₂ (relative degree 2, zero Hessian)."""

    def grad(t, x):
        out = np.zeros(np.shape(x))
        out[..., 1] = -1.0
        return out

    return FunctionConstraint(
        "wall", lambda t, x: y_max - np.asarray(x)[..., 1], grad, hessian=lambda t, x: np.zeros(np.shape(x) + (np.shape(x)[-1],)), relative_degree=2
    )


class VelocityRegressorEnv(SafeControlEnv):
    """The test plant as a SafeControlEnv (the filters see Δ and Θ, never θ*)."""

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 1e-3,
                "horizon": 1.5,
                "damping": 1.0,
                "coupling": 0.3,
                "k_delta": 1.2,
                "position_gain": 0.0,
                "u_max": 20.0,
                "theta_true": [0.5, 1.5],
                "theta_bounds": [[0.0, 0.0], [2.0, 2.0]],
                "center": [0.0, 0.0],
                "radius": 1.0,
                "y_max": 2.0,
                "initial_state": [-2.0, 0.2, 0.0, 0.0],
            }
        )
        return config

    def _build_spec(self):
        c = self.config
        self.theta_true = np.asarray(c["theta_true"], float)
        model = VelocityRegressorDoubleIntegrator(c["damping"], c["coupling"], c["k_delta"], c["position_gain"])
        lo, hi = (np.asarray(b, float) for b in c["theta_bounds"])
        return SafetySpec(
            model=model,
            constraints=(disc_obstacle(c["center"], c["radius"]), wall(c["y_max"])),
            input_bounds=InputBounds.symmetric([c["u_max"], c["u_max"]]),
            parameter_bounds=InputBounds(lo, hi),
        )

    def _initial_state(self, options):
        if options and "initial_state" in options:
            return np.asarray(options["initial_state"], float)
        return np.asarray(self.config["initial_state"], float)

    def plant_derivative(self, x, u):
        return self.safety_spec.model.xdot(x, u, self.theta_true)


def _estimator(spec, x0):
    est = RegressionFixedTimeEstimator(spec, scheme="perfect-rate", error_bound="continuous")
    est.reset(0.0, x0)
    return est


def _decreasing_bound_time(est) -> float:
    """A time where η(t) is strictly between 0 and its cap, away from both kinks (η̇, η̈ ≠ 0)."""
    bound = est.error_bound_model()
    ts = np.linspace(bound.t_start, bound.zero_time, 2001)
    cap = bound.theta_range
    inside = [t for t in ts if 0.2 * cap < bound.eta(t) < 0.8 * cap]
    t = inside[len(inside) // 2]
    assert bound.eta_rate(t) < 0 and bound.eta_accel(t) != 0
    return float(t)


def _directional(fn, t, x, F, eps):
    """d/dt fn(t, x(t)) along ẋ = F(x): central difference along (1, F(x)) in (t, x)."""
    return (fn(t + eps, x + eps * F(x)) - fn(t - eps, x - eps * F(x))) / (2 * eps)


def _row_lhs(cond, spec, t, x, u):
    """L_f²h + L_gL_f h·u + … + k₀h_r: the left-hand side A_u u − b of each Remark 3.7 row."""
    rows = cond.rows(StepContext.build(spec, t, x, np.zeros(2), 1e-3))
    return rows.A_u @ u - rows.b


def test_model_and_constraint_derivatives_are_exact(rng):
    env = VelocityRegressorEnv()
    spec = env.safety_spec
    for _ in range(5):
        x = rng.normal(size=4)
        assert relative_error(spec.model.f_jacobian(x), numerical_jacobian(spec.model.f, x)) < 1e-8
        for c in spec.constraints:
            errors = constraint_derivative_errors(c, 0.0, x)
            assert max(errors.values()) < 1e-7, (c.name, errors)
            assert np.allclose(c.grad(0.0, x) @ spec.model.g(x), 0.0)  # relative degree 2
            assert np.allclose(c.grad(0.0, x) @ spec.model.regressor(x), 0.0)  # θ not in ḣ


def test_high_order_row_matches_finite_differences_of_h_r(rng):
    """With θ fixed (KnownParameters), A_u u − b = ḧ_r + k₁ḣ_r + k₀h_r along ẋ = f + g u + Δθ, where
    h_r(t, x) = h(x) − ½η(t)ᵀΓ⁻¹η(t) uses the estimator's own η(t) while it is decreasing."""
    env = VelocityRegressorEnv()
    spec, model = env.safety_spec, env.safety_spec.model
    est = _estimator(spec, np.array([-2.0, 0.2, 0.0, 0.0]))
    t = _decreasing_bound_time(est)
    ginv = 1.0 / est.gamma_diag
    for _ in range(4):
        theta = rng.uniform(0.0, 2.0, size=2)
        cond = RobustAdaptiveCBF(est, high_order=GAINS, parameters=KnownParameters(theta))
        cond.bind(spec)
        x = rng.normal(size=4) * np.array([2.0, 2.0, 1.0, 1.0])
        for u in (np.zeros(2), rng.uniform(-20, 20, size=2)):
            F = lambda y: model.xdot(y, u, theta)  # noqa: E731
            lhs = _row_lhs(cond, spec, t, x, u)
            for i, c in enumerate(spec.constraints):
                def h_r(s, y, c=c):
                    eta = est.error_bound(s)
                    return float(c.value(s, y)) - 0.5 * float(np.sum(ginv * eta * eta))

                d1 = lambda s, y: _directional(h_r, s, y, F, 1e-6)  # noqa: E731
                d2 = _directional(d1, t, x, F, 1e-4)
                expected = d2 + GAINS["k1"] * d1(t, x) + GAINS["k0"] * h_r(t, x)
                assert lhs[i] == pytest.approx(expected, rel=1e-5, abs=1e-5), (c.name, x, u)


def test_high_order_worst_case_is_the_minimum_over_the_error_box(rng):
    """With the default (3.53) treatment, the row's left-hand side is the minimum of the exact
    ḧ_r + k₁ḣ_r + k₀h_r over θ in [P_Θ(θ̂ − η), P_Θ(θ̂ + η)] (affine in θ: attained at a vertex)."""
    env = VelocityRegressorEnv()
    spec = env.safety_spec
    est = _estimator(spec, np.array([-2.0, 0.2, 0.0, 0.0]))
    t = _decreasing_bound_time(est)
    robust = RobustAdaptiveCBF(est, high_order=GAINS)
    robust.bind(spec)
    lo, hi = robust.parameters.interval(t)
    assert np.all(hi > lo)
    for _ in range(4):
        x = rng.normal(size=4) * np.array([2.0, 2.0, 1.0, 1.0])
        u = rng.uniform(-20, 20, size=2)
        vertices = [np.array([a, b]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]
        exact = []
        for theta in vertices:
            known = RobustAdaptiveCBF(est, high_order=GAINS, parameters=KnownParameters(theta))
            known.bind(spec)
            exact.append(_row_lhs(known, spec, t, x, u))
        assert np.allclose(_row_lhs(robust, spec, t, x, u), np.min(exact, axis=0))


def _random_start(rng, env):
    """A safe x₀ near the obstacle, moving at a random velocity; θ* uniform in Θ."""
    spec = env.safety_spec
    while True:
        p = rng.uniform([-2.5, -2.0], [2.5, 1.8])
        x0 = np.concatenate([p, rng.uniform(-1.5, 1.5, size=2)])
        if min(float(c.value(0.0, x0)) for c in spec.constraints) > 0.1:
            return x0, rng.uniform(0.0, 2.0, size=2)


def test_high_order_filter_keeps_h_nonnegative_on_random_runs(rng):
    """Safety property: random x₀ and θ*, random nominal actions pushing towards the obstacle, the
    fxts-perfect-rate estimator (Theorem 3.4); h ≥ −tol on every step whose QP was feasible.

    The premise of the guarantee, ‖θ̃‖∞ ≤ η(t), is checked along every run (up to the Euler residual
    of the discretized law). Infeasible steps are expected right after the error bound leaves its
    cap (t ≈ 0.012–0.08 s): there η̈ ≈ 2·10³, so the ηᵀΓ⁻¹η̈ term of ḧ_r asks for |u| ≫ ū even far
    from the obstacle, and the relax fallback acts.
    """
    feasible = interventions = steps = 0
    closest = np.inf
    runs = 0
    while runs < 8:
        x0, theta = _random_start(rng, VelocityRegressorEnv())
        env = make_filter(
            VelocityRegressorEnv(theta_true=theta.tolist()),
            "robust-adaptive-cbf",
            estimator="fxts-perfect-rate",
            estimator_options=ESTIMATOR,
            high_order=GAINS,
        )
        try:
            env.reset(seed=int(rng.integers(1 << 30)), options={"initial_state": x0})
        except AssumptionError:
            continue  # x₀ outside the set Remark 3.7 keeps invariant (checked separately below)
        runs += 1
        base, est = env.unwrapped, env.estimators[0]
        done, k, push = False, 0, np.zeros(2)
        while not done:
            if k % 50 == 0:
                push = rng.uniform(-10.0, 10.0, size=2)
            p = base.state[:2]
            u_nom = push - 15.0 * p / max(np.linalg.norm(p), 1e-6)  # towards the disc centre
            _, _, term, trunc, info = env.step(np.clip(u_nom, -20.0, 20.0))
            done, k = term or trunc, k + 1
            steps += 1
            assert np.max(np.abs(theta - est.theta_hat)) <= est.error_bound(base.t)[0] + 1e-3
            if info["safety"]["status"] == "optimal":
                feasible += 1
                h = min(info["constraints"].values())
                closest = min(closest, h)
                assert h >= -1e-4, (x0, theta, base.t, info["constraints"])
            interventions += info["safety"]["intervened"]
        assert not est.violations  # σ̲(Δ) ≥ s held (Corollary 3.2 (iii))
    assert feasible > 0.9 * steps
    assert interventions > 1000 and closest < 0.05  # the constraints were actually active


def test_relative_degree_two_needs_high_order():
    with pytest.raises(ConfigError, match="relative degree 2"):
        make_filter(VelocityRegressorEnv(), "robust-adaptive-cbf", estimator="fxts-perfect-rate")


def test_theta_in_the_first_derivative_is_refused():
    """A current acting on the position rows puts θ into ḣ of a position constraint."""
    env = make_filter(VelocityRegressorEnv(position_gain=0.5), "robust-adaptive-cbf", estimator="fxts-perfect-rate", high_order=GAINS)
    with pytest.raises(AssumptionError, match="θ enters ḣ"):
        env.reset(seed=0)
    spec = env.unwrapped.safety_spec
    cond = env.conditions[0]
    with pytest.raises(AssumptionError, match="θ enters ḣ"):
        cond.rows(StepContext.build(spec, 0.0, np.array([-2.0, 0.2, 0.0, 0.0]), np.zeros(2), 1e-3))


def test_input_in_the_first_derivative_is_refused():
    """A velocity constraint declared relative degree 2: u enters ḣ."""
    base = VelocityRegressorEnv().safety_spec

    def value(t, x):
        return 4.0 - np.asarray(x)[..., 2] ** 2

    def grad(t, x):
        out = np.zeros(np.shape(x))
        out[..., 2] = -2.0 * np.asarray(x)[..., 2]
        return out

    speed = FunctionConstraint("speed", value, grad, hessian=lambda t, x: np.diag([0.0, 0.0, -2.0, 0.0]), relative_degree=2)
    spec = SafetySpec(base.model, (speed,), base.input_bounds, parameter_bounds=base.parameter_bounds)
    x0 = np.array([0.0, 0.0, 1.0, 0.0])
    cond = RobustAdaptiveCBF(_estimator(spec, x0), high_order=GAINS)
    cond.bind(spec)
    with pytest.raises(AssumptionError, match="u enters"):
        cond.reset(0.0, x0)


def test_high_order_option_errors():
    spec = VelocityRegressorEnv().safety_spec
    est = _estimator(spec, np.array([-2.0, 0.2, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="real roots"):
        RobustAdaptiveCBF(est, high_order={"k1": 1.0, "k0": 4.0})  # ḧ + ḣ + 4h = 0 oscillates through 0
    with pytest.raises(ConfigError, match="k0 and k1"):
        RobustAdaptiveCBF(est, high_order={"k2": 1.0})
    with pytest.raises(ConfigError, match="positive"):
        RobustAdaptiveCBF(est, high_order={"k1": 2.0, "k0": -1.0})
    cond = RobustAdaptiveCBF(est, high_order=GAINS)
    assert cond.lambda1 == pytest.approx(8.0)


def test_start_outside_the_invariant_set_is_an_assumption_error():
    """ψ(0) = ḣ_r + λ₁h_r < 0: heading fast into the obstacle from close by."""
    env = make_filter(VelocityRegressorEnv(), "robust-adaptive-cbf", estimator="fxts-perfect-rate", high_order=GAINS)
    with pytest.raises(AssumptionError, match="ψ"):
        env.reset(seed=0, options={"initial_state": [-1.1, 0.0, 3.0, 0.0]})
    env.reset(seed=0, options={"initial_state": [-1.1, 0.0, -0.5, 0.0]})  # moving away: fine


def test_missing_hessian_is_a_named_error():
    base = VelocityRegressorEnv().safety_spec
    c = disc_obstacle([0.0, 0.0], 1.0)
    no_hessian = FunctionConstraint("disc", c.value, c.grad, relative_degree=2)
    spec = SafetySpec(base.model, (no_hessian,), base.input_bounds, parameter_bounds=base.parameter_bounds)
    x0 = np.array([-2.0, 0.2, 0.0, 0.0])
    cond = RobustAdaptiveCBF(_estimator(spec, x0), high_order=GAINS)
    cond.bind(spec)
    with pytest.raises(MissingModelTermError, match="Hessian"):
        cond.rows(StepContext.build(spec, 0.0, x0, np.zeros(2), 1e-3))


def test_double_root_default_gains():
    """Without k0/k1 the defaults k1 = 2, k0 = 1 are the double root λ = 1."""
    spec = VelocityRegressorEnv().safety_spec
    cond = RobustAdaptiveCBF(_estimator(spec, np.array([-2.0, 0.2, 0.0, 0.0])), high_order={})
    assert (cond.k1, cond.k0, cond.lambda1) == (2.0, 1.0, 1.0)
