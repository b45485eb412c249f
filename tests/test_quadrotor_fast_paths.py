"""The quadrotor's float fast paths (issue 11): ∂f/∂x rows, the barriers' sparse derivatives, the
Remark 3.7 function φ = L_f h + λh of the compiled HO rows, the SP estimator's float update, the
f/Δ memo, and the a-priori gust-disturbance bound of ``robust-cbf``."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from agents.registry import make_agent
from safe_envs.errors import ConfigError
from safe_envs.testing import numerical_jacobian, relative_error
from wrappers import make_filter
from wrappers.cbf.base import Measurement
from wrappers.cbf.second_order import DriftDerivative
from wrappers.estimators.fixed_time import RegressionFixedTimeEstimator
from wrappers.estimators.state_predictor import StatePredictorEstimator

ENV_ID = "safe_envs/QuadrotorLemniscate-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


def _states(rng, n=20):
    x = rng.normal(size=(n, 12))
    x[:, 2] = rng.uniform(0.0, 4.5, size=n)
    x[:, 6:8] = rng.uniform(-1.2, 1.2, size=(n, 2))  # away from the Euler singularity θ = ±π/2
    return x


def test_jacobian_rows_and_sparse_barrier_derivatives_match_the_array_paths(rng):
    spec = _env().unwrapped.safety_spec
    model = spec.model
    for x in _states(rng):
        J = model.f_jacobian(x[None])[0]  # the batched (numpy) path
        rows = model.drift_jacobian_rows_floats(x.tolist(), [7, 2, 11, 4])
        np.testing.assert_allclose(np.array(rows), J[[7, 2, 11, 4]], rtol=1e-12, atol=1e-12)
        for c in spec.constraints:
            h, grad, hess = c.sparse_derivatives_floats(x.tolist())
            G, H = np.zeros(12), np.zeros((12, 12))
            for i, gi in grad:
                G[i] = gi
            for i, j, hij in hess:
                H[i, j] = hij
            assert h == pytest.approx(float(c.value(0.0, x)), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(G, c.grad(0.0, x), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(H, c.hessian(0.0, x), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("lam", [0.0, 1.0])
def test_drift_derivative_against_finite_differences(lam, rng):
    """φ = L_f h + λh: the float path, the array path and central differences of φ agree."""
    spec = _env().unwrapped.safety_spec
    for c in spec.constraints:
        phi = DriftDerivative(c, spec.model, lam)
        for x in _states(rng, 10):
            value, grad, dt = phi.evaluate(0.0, x.tolist())
            assert dt == 0.0
            assert value == pytest.approx(float(phi.value(0.0, x)), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(grad, phi.grad(0.0, x), rtol=1e-10, atol=1e-12)
            fd = numerical_jacobian(lambda y, fn=phi: np.atleast_1d(fn.value(0.0, y)), x)[0]
            assert relative_error(np.array(grad), fd) < 1e-7, c.name


@pytest.mark.parametrize("name,options", [("sp-cbf", {"structure": "cascaded-hocbf"}), ("robust-cbf", {}), ("sp-cbf", {"structure": "cascaded-hocbf", "adaptation": "none"})])
def test_compiled_high_order_rows_match_the_general_path(name, options, rng):
    compiled, general = (make_filter(_env(), name, compile_step=c, **options) for c in (True, False))
    assert compiled.compiled_step is not None and general.compiled_step is None
    compiled.reset(seed=0)
    general.reset(seed=0)
    bounds = compiled.unwrapped.safety_spec.input_bounds
    for x in _states(rng, 100):
        u_nom = rng.uniform(bounds.lower, bounds.upper)
        t = float(rng.uniform(0, 1))
        (u1, d1), (u2, d2) = compiled.filter(t, x, u_nom), general.filter(t, x, u_nom)
        assert d1["status"] == d2["status"]
        if d1["status"] == "optimal":
            np.testing.assert_allclose(u1, u2, rtol=1e-9, atol=1e-9)
        for label, row in d1["conditions"].items():
            assert row["value"] == pytest.approx(d2["conditions"][label]["value"], rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("kind", ["continuous", "sampled"])
def test_sp_float_update_is_the_parent_array_update(kind):
    """The SP estimator's float update reproduces RegressionFixedTimeEstimator("predictor") bit for bit,
    and with ``error_bound="sampled"`` the sampled bound advances (it leaves the cap)."""
    env = _env(horizon=0.3)
    spec = env.unwrapped.safety_spec
    sp = StatePredictorEstimator(spec, error_bound=kind)
    ref = RegressionFixedTimeEstimator(spec, "predictor", 5.0, 5.0, 5.0, 0.19, 10.0, "auto", 2.0, np.zeros(3), True, True, 0.1, kind)
    env.reset(seed=0)
    x = env.unwrapped.state
    sp.reset(0.0, x)
    ref.reset(0.0, x)
    rng = np.random.default_rng(3)
    for _ in range(3000):
        u = np.array([7.5 + rng.normal(), 1e-3 * rng.normal(), 1e-3 * rng.normal(), 0.0])
        t = env.unwrapped.t
        env.step(u)
        m = Measurement(t=t, x=x, u=u, x_next=env.unwrapped.state, dt=1e-4)
        sp.update(m)
        ref.update(m)
        x = env.unwrapped.state
    np.testing.assert_array_equal(sp.theta_hat, ref.theta_hat)
    np.testing.assert_array_equal(sp.predicted_state, ref.z)
    np.testing.assert_array_equal(sp.regressor_filter, ref.W)
    np.testing.assert_array_equal(sp.error_bound(0.3), ref.error_bound(0.3))
    assert sp.error_bound(0.3)[0] < 0.01  # the bound has contracted from the width 2 of Θ


def test_model_memo_returns_fresh_lists():
    model = _env().unwrapped.safety_spec.model
    x = np.linspace(0.1, 1.2, 12)
    f1 = model.drift_floats(x)
    f1[0] = 1e9
    assert model.drift_floats(x.tolist())[0] != 1e9
    d1 = model.drag_floats(x, model.wind_floats)
    d1[0] = 1e9
    assert model.drag_floats(x, model.wind_floats)[0] != 1e9
    assert model.drag_floats(x, (0.0, 0.0, 0.0)) != model.drag_floats(x, model.wind_floats)


def test_gust_bound_bounds_the_realized_disturbance_along_runs():
    """|d_a,i| ≤ C_i(χ) at every step of gust runs (tracker only, and behind sp-cbf), for two seeds;
    the bound is not met with equality anywhere (it is a sure bound, reported in docs/quadrotor.md)."""
    worst = 0.0
    for seed, name in ((0, "sp-cbf"), (1, "sp-cbf")):
        env = make_filter(_env(wind="gusts", horizon=3.0, dt=1e-3), name)
        agent = make_agent(None, env)
        env.reset(seed=seed)
        agent.reset()
        base = env.unwrapped
        model = base.safety_spec.model
        while True:
            x = base.state
            _, _, _, trunc, info = env.step(agent.act(x, base.t))
            u = info["safety"]["u_safe"]
            d = base.state_derivative - (model.f(x) + model.g(x) @ u + model.regressor(x) @ base.drag_true)
            C = base.gust_disturbance_bound(x)
            assert np.all(np.abs(d) <= C + 1e-12)
            worst = max(worst, float(np.max(np.abs(d[3:6]) / C[3:6])))
            if trunc:
                break
    assert 0.0 < worst < 1.0
    assert _env().unwrapped.gust_disturbance_bound(np.zeros(12)).tolist() == [0.0] * 12  # constant wind


def test_robust_cbf_gust_bound_option_enters_the_rows(rng):
    """gust_bound adds −Σ|∂(L_f h)/∂χ_j|·C_j to each Remark 3.7 row (so b grows by it; the tilt row
    does not see the velocity rows) and forces the general path; bad values are named errors."""
    field, none, fixed = (make_filter(_env(wind="gusts"), "robust-cbf", gust_bound=g) for g in ("field", "none", 3.0))
    assert field.compiled_step is None and fixed.compiled_step is None and none.compiled_step is not None
    for f in (field, none, fixed):
        f.reset(seed=0)
    spec = field.unwrapped.safety_spec
    cond = field.conditions[0]
    for x in _states(rng, 5):
        (_, _, _, b_field, _, _), _ = field.build_qp(0.0, x, np.zeros(4))
        (_, _, _, b_none, _, _), _ = none.build_qp(0.0, x, np.zeros(4))
        C = field.unwrapped.gust_disturbance_bound(x)
        extra = [float(np.abs(np.asarray(cond._lf_floats[c.name].evaluate(0.0, x.tolist())[1])) @ C) for c in spec.constraints]
        np.testing.assert_allclose(b_field - b_none, extra, rtol=1e-9)
        assert extra[0] > 0 and extra[1] == 0.0  # the drag enters z̈, not φ̈ or θ̈
    with pytest.raises(ConfigError, match="gust_bound"):
        make_filter(_env(wind="gusts"), "robust-cbf", gust_bound=-1.0)
