"""Quadrotor lemniscate (thesis §3.4.2, §4.4.1): model, constraints, tracker, SP estimator, filters."""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import safe_envs  # noqa: F401  (registers the ids)
from agents.registry import make_agent
from safe_envs.dynamics.quadrotor import QuadrotorModel, rotation_matrix, rotation_partials
from safe_envs.errors import ConfigError
from safe_envs.testing import numerical_jacobian, relative_error
from wrappers import make_filter
from wrappers.estimators.robust_fixed_time import robust_fxts_bounds
from wrappers.estimators.state_predictor import FrozenEstimate, StatePredictorEstimator

ENV_ID = "safe_envs/QuadrotorLemniscate-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


def _model(wind=(10.0, -8.0, -5.0)):
    return QuadrotorModel(0.71, (0.00365, 0.00368, 0.00703), 9.81, 0.03, wind)


def _states(rng, n=20):
    x = rng.normal(size=(n, 12))
    x[:, 6:8] = rng.uniform(-1.2, 1.2, size=(n, 2))  # away from the Euler singularity θ = ±π/2
    return x


def test_rotation_matrix_is_orthonormal_with_the_printed_third_row(rng):
    for phi, th, psi in rng.uniform(-3, 3, size=(20, 3)):
        R = rotation_matrix(phi, th, psi)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(-1.0)  # z up, body w down: the third row of (3.61)
        np.testing.assert_allclose(R[2], [math.sin(th), -math.sin(phi) * math.cos(th), -math.cos(phi) * math.cos(th)])
        dR = rotation_partials(phi, th, psi)
        for k, fn in enumerate((lambda a: rotation_matrix(a, th, psi), lambda a: rotation_matrix(phi, a, psi), lambda a: rotation_matrix(phi, th, a))):
            angle = (phi, th, psi)[k]
            np.testing.assert_allclose(dR[k], (fn(angle + 1e-6) - fn(angle - 1e-6)) / 2e-6, atol=1e-8)


def test_model_jacobian_batching_and_float_paths(rng):
    model = _model()
    xs = _states(rng)
    for x in xs:
        assert relative_error(model.f_jacobian(x), numerical_jacobian(model.f, x)) < 1e-7
        f, g = model.evaluate(x.tolist())
        np.testing.assert_allclose(f, model.f(x[None])[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(model.evaluate_regressor(x.tolist()), model.drag_regressor(x), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.f(xs), np.stack([model.f(x) for x in xs]), atol=1e-12)
    np.testing.assert_allclose(model.f_jacobian(xs), np.stack([model.f_jacobian(x) for x in xs]), atol=1e-12)  # float path = array path
    # the drag regressor is K_Δ‖v_r‖/M·diag(v_r), v_r = Rᵀv_w − v_q, on the velocity rows only
    x = xs[0]
    vr = rotation_matrix(*x[6:9]).T @ model.wind - x[3:6]
    D = model.regressor(x)
    np.testing.assert_allclose(np.diag(D[3:6]), 0.03 * np.linalg.norm(vr) / 0.71 * vr)
    assert np.count_nonzero(D) == 3


def test_hover_is_an_exact_equilibrium_at_F_equal_Mg():
    model = _model(wind=(0.0, 0.0, 0.0))
    x = np.zeros(12)
    x[0:3] = [1.0, -2.0, 2.0]
    x[8] = 0.7  # any yaw
    u = np.array([0.71 * 9.81, 0.0, 0.0, 0.0])
    assert np.all(model.f(x) + model.g(x) @ u + model.regressor(x) @ np.array([0.5, 0.9, 0.1]) == 0.0)
    env = _env(wind_velocity=[0.0, 0.0, 0.0], initial_state=x.tolist())
    env.reset(seed=0)
    for _ in range(100):
        env.step(u)
    np.testing.assert_array_equal(env.unwrapped.state, x)


def _independent_derivative(model, cd, wind, u):
    """(3.61) in rotation-matrix form: ṗ = Rv, v̇ = v × ω + Rᵀ(0, 0, −g) − F/M e₃ + drag, Ṙ = R[ω]×,
    ω̇ = J⁻¹(τ − ω × Jω) — no Euler angles."""
    J = np.array([model.jx, model.jy, model.jz])

    def rhs(t, s):
        v, R, w = s[3:6], s[6:15].reshape(3, 3), s[15:18]
        vr = R.T @ wind - v
        drag = model.k_delta * np.linalg.norm(vr) / model.mass * vr * cd
        dv = np.cross(v, w) + R.T @ np.array([0.0, 0.0, -model.gravity]) + np.array([0.0, 0.0, -u[0] / model.mass]) + drag
        W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        dw = (u[1:] - np.cross(w, J * w)) / J
        return np.concatenate([R @ v, dv, (R @ W).ravel(), dw])

    return rhs


def test_env_matches_an_independent_rk4_integration_of_the_rigid_body():
    env = _env(integrator="rk4", dt=1e-3, horizon=1.0, initial_state=[0.0, 0.0, 1.0, 0.5, -0.3, 0.2, 0.1, -0.2, 0.3, 0.4, -0.5, 0.2])
    base = env.unwrapped
    env.reset(seed=0)
    x0 = base.state
    u = np.array([8.0, 0.002, -0.001, 0.0005])
    for _ in range(1000):
        env.step(u)
    model = base.safety_spec.model
    s0 = np.concatenate([x0[0:6], rotation_matrix(*x0[6:9]).ravel(), x0[9:12]])
    sol = solve_ivp(_independent_derivative(model, base.drag_true, model.wind, u), (0.0, 1.0), s0, method="DOP853", rtol=1e-11, atol=1e-12)
    end = sol.y[:, -1]
    x = base.state
    np.testing.assert_allclose(x[0:6], end[0:6], atol=1e-8)
    np.testing.assert_allclose(x[9:12], end[15:18], atol=1e-8)
    np.testing.assert_allclose(rotation_matrix(*x[6:9]), end[6:15].reshape(3, 3), atol=1e-8)


def test_constraints_and_their_published_values(rng):
    env = _env()
    _, info = env.reset(seed=0)
    # c_z = 2.25: h₁(z = 0) = 1 − (2.25/2.5)² = 0.19, the min h(χ₀) behind Γ = 63.16
    assert info["constraints"]["altitude"] == pytest.approx(0.19)
    assert info["constraints"]["attitude"] == pytest.approx(1.0)
    spec = env.unwrapped.safety_spec
    assert [c.relative_degree for c in spec.constraints] == [2, 2]
    x = np.zeros(12)
    x[2], x[6], x[7] = 5.0, 0.0, 0.0
    assert spec.constraint("altitude").value(0.0, x) == pytest.approx(1.0 - (2.75 / 2.5) ** 2)
    x[6] = math.pi / 2
    assert spec.constraint("attitude").value(0.0, x) == pytest.approx(0.0, abs=1e-15)
    for bad in ({"wind": "storm"}, {"drag_true": [3.0, 0.0, 0.0]}, {"altitude_power": 3}, {"tilt_limit": 0.0}):
        with pytest.raises(ConfigError):
            _env(**bad)


def test_gusts_are_seeded_and_enter_only_the_plant():
    env = _env(wind="gusts")
    env.reset(seed=3)
    a = [env.step(np.array([8.0, 0.0, 0.0, 0.0]))[4]["wind"] for _ in range(5)]
    env.reset(seed=3)
    b = [env.step(np.array([8.0, 0.0, 0.0, 0.0]))[4]["wind"] for _ in range(5)]
    assert a == b and np.linalg.norm(a[-1]) > 0
    env.reset(seed=4)
    assert env.step(np.array([8.0, 0.0, 0.0, 0.0]))[4]["wind"] != a[0]
    base = env.unwrapped
    x = base.state
    known = base.safety_spec.model
    u = np.array([8.0, 0.0, 0.0, 0.0])
    gust = base.plant_derivative(x, u) - (known.f(x) + known.g(x) @ u + known.regressor(x) @ base.drag_true)
    assert np.count_nonzero(gust[[0, 1, 2, 6, 7, 8, 9, 10, 11]]) == 0 and np.linalg.norm(gust[3:6]) > 0


def test_tracker_climbs_and_follows_the_lemniscate_with_feedforward():
    env = make_filter(_env(horizon=3.0, dt=1e-3), "sp-cbf")
    agent = make_agent(None, env)
    assert isinstance(agent.estimator, StatePredictorEstimator)
    obs, info = env.reset(seed=0)
    agent.reset()
    errs = []
    while True:
        obs, _, _, trunc, info = env.step(agent.act(env.unwrapped.state, env.unwrapped.t))
        if info["tracking"]:
            errs.append(info["tracking_error"])
        if trunc:
            break
    assert env.unwrapped.state[2] == pytest.approx(2.0, abs=0.15)
    assert errs and max(errs[-300:]) < 0.5
    with pytest.raises(ConfigError):
        make_agent("quadrotor-tracker", gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True))


def test_sp_estimate_converges_before_the_fixed_time_bound_and_the_bound_holds():
    """Constant wind: ‖Ĉ_d − C_d‖∞ ≤ η(t) all along, and Ĉ_d ≈ C_d before (3.33) + T_w.

    The continuous-time law reaches C_d exactly; the Euler-discretized one (Δt = 1e-4) leaves a
    decaying residual (≈ 1e-4 when η(t) reaches 0, 1e-5 at 0.5 s), hence the 2e-4 tolerance."""
    env = make_filter(_env(horizon=0.5), "sp-cbf")
    agent = make_agent(None, env)
    est = env.estimators[0]
    env.reset(seed=0)
    agent.reset()
    truth = env.unwrapped.drag_true
    T = est.settling_time_bound
    assert 0.1 < T < 0.5
    assert float(np.min(est.gamma_diag)) == pytest.approx(63.16, abs=0.01)  # λ_min(Γ) of §4.4.1
    errs, bounds, times = [], [], []
    while True:
        _, _, _, trunc, info = env.step(agent.act(env.unwrapped.state, env.unwrapped.t))
        t = env.unwrapped.t
        errs.append(float(np.max(np.abs(est.theta_hat - truth))))
        bounds.append(float(est.error_bound(t)[0]))
        times.append(t)
        if trunc:
            break
    errs, bounds, times = map(np.asarray, (errs, bounds, times))
    assert np.all(errs <= bounds + 2e-4)
    assert np.all(errs[bounds > 0.1] <= bounds[bounds > 0.1])
    assert np.all(errs[times >= T] < 1e-3)
    assert "sigma_min" not in est.violations


def test_zero_cw_holds_the_estimate_and_robust_cbf_has_no_shrink():
    env = make_filter(_env(horizon=0.05), "sp-cbf", adaptation="none")
    est = env.estimators[0]
    assert isinstance(est, FrozenEstimate)
    env.reset(seed=0)
    for _ in range(50):
        env.step(np.array([8.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(est.theta_hat, np.zeros(3))
    np.testing.assert_array_equal(est.error_bound(1.0), [2.0, 2.0, 2.0])
    robust = make_filter(_env(horizon=0.05), "robust-cbf")
    robust.reset(seed=0)
    assert robust.estimators[0].error_bound(0.0).tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match="sp-cbf"):
        make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True), "sp-cbf")
    with pytest.raises(ConfigError, match="structure"):
        make_filter(_env(), "sp-cbf", structure="nope")


def test_thesis_structure_rows_see_no_input_and_pass_the_nominal_through():
    """(3.62) as printed: L_g h_i = 0 for both relative-degree-2 barriers, so the QP returns u_nom."""
    env = make_filter(_env(horizon=0.02), "sp-cbf")
    env.reset(seed=0)
    for u in ([8.0, 0.01, -0.01, 0.0], [0.0, 0.2, 0.2, 0.0]):
        _, _, _, _, info = env.step(np.array(u))
        assert info["safety"]["status"] == "optimal"
        np.testing.assert_allclose(info["safety"]["u_safe"], u, atol=1e-9)


def _random_input_rollouts(name, options, rng, episodes=2, steps=1000):
    """Random starts, random piecewise-constant nominal inputs (aggressive torques); yields per
    episode the constraint values after each step and the QP status of that step."""
    bounds = _env().unwrapped.safety_spec.input_bounds
    scale = np.array([1.0, 0.3, 0.3, 0.01])
    for _ in range(episodes):
        env = _env(horizon=steps * 1e-3, dt=1e-3, initial_state_noise=1.0)
        if name != "none":
            env = make_filter(env, name, **options)
        env.reset(seed=int(rng.integers(1 << 30)))
        hs, status = [], []
        for k in range(steps):
            if k % 50 == 0:
                u_nom = rng.uniform(bounds.lower, bounds.upper) * scale
            _, _, _, _, info = env.step(u_nom)
            hs.append(min(info["constraints"].values()))
            status.append(info["safety"]["status"] if "safety" in info else "optimal")
        yield np.array(hs), status


@pytest.mark.parametrize("name,options", [("sp-cbf", {"structure": "cascaded-hocbf"}), ("robust-cbf", {})])
def test_high_order_filters_keep_both_constraints_over_random_starts_and_inputs(name, options, rng):
    """Safety property: from a safe start, while every QP so far was optimal, h₁, h₂ ≥ −1e-6.

    (After an infeasible step the fallback may leave the set the HO rows keep invariant, and no
    later row promises to return at once, so the check runs over each episode's optimal prefix.)
    The same random inputs without a filter do violate the constraints (the test can fail)."""
    checked = 0
    for hs, status in _random_input_rollouts(name, options, rng):
        prefix = len(status) if all(s == "optimal" for s in status) else status.index(next(s for s in status if s != "optimal"))
        assert np.all(hs[:prefix] >= -1e-6)
        checked += prefix
    assert checked >= 200
    bare = np.concatenate([hs for hs, _ in _random_input_rollouts("none", {}, np.random.default_rng(1))])
    assert bare.min() < -1e-3


def test_theorem_4_1_quantities():
    """Theorem 4.1 (4.17)–(4.21) through the one implementation (robust_fixed_time.py), as the SP
    estimator asks for it (k_V with λ_min(Γ), radius of D from λ_max(Γ))."""
    e = 0.4
    kv = 0.19 * math.sqrt(2 * 63.16)
    b = robust_fxts_bounds(5.0, 5.0, 5.0, 0.19, 63.16, 0.1, gamma_min=63.16)
    assert b.critical_perturbation == pytest.approx(2 * kv**2 * 5 / (5 * kv ** (1 + e) + 2**e * 5 * kv ** (1 - e)))
    assert b.global_attraction and b.settling_time > 0 and b.radius == pytest.approx(math.sqrt(2 * 63.16))
    assert b.gamma_min_required == pytest.approx(2 * (0.1 / 0.19) ** 2)
    large = robust_fxts_bounds(5.0, 5.0, 5.0, 0.19, 63.16, 10 * b.critical_perturbation)
    assert not large.global_attraction
    assert large.settling_time == pytest.approx(5.0 * 0.5 / (0.5 * math.sqrt(large.alpha1 * large.alpha2)))
    # k_V uses λ_min when given: a smaller λ_min gives a smaller Y
    assert robust_fxts_bounds(5.0, 5.0, 5.0, 0.19, 63.16, 0.1, gamma_min=30.0).critical_perturbation < b.critical_perturbation
    with pytest.raises(ConfigError):
        robust_fxts_bounds(5.0, 5.0, 5.0, 0.19, 63.16, 0.1, gamma_min=70.0)
    env = _env(horizon=0.01)
    est = StatePredictorEstimator(env.unwrapped.safety_spec)
    env.reset(seed=0)
    est.reset(0.0, env.unwrapped.state)
    assert est.robust_bound(0.1) == robust_fxts_bounds(5.0, 5.0, 5.0, 0.19, est.gamma_diag.max(), 0.1, gamma_min=est.gamma_diag.min())


@pytest.mark.parametrize("options", [{}, {"adaptation": "none"}])
def test_compiled_sp_cbf_step_matches_the_general_path(options, rng):
    compiled, general = (make_filter(_env(), "sp-cbf", compile_step=c, **options) for c in (True, False))
    assert compiled.compiled_step is not None and general.compiled_step is None
    compiled.reset(seed=0)
    general.reset(seed=0)
    bounds = compiled.unwrapped.safety_spec.input_bounds
    for _ in range(100):
        x = _states(rng, 1)[0]
        x[2] = rng.uniform(0.0, 4.5)
        u_nom = rng.uniform(bounds.lower, bounds.upper)
        t = float(rng.uniform(0, 1))
        (u1, d1), (u2, d2) = compiled.filter(t, x, u_nom), general.filter(t, x, u_nom)
        np.testing.assert_allclose(u1, u2, atol=1e-7)
        assert d1["status"] == d2["status"]
        for label, row in d1["conditions"].items():
            assert row["value"] == pytest.approx(d2["conditions"][label]["value"], rel=1e-9, abs=1e-12)
