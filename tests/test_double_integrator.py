"""DoubleIntegratorLemniscate-v0 (thesis §4.4.2): model, wind, sensor, FF barriers, Koopman filters' safety."""

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.constraints.static_obstacle import CircleExterior
from safe_envs.errors import ConfigError
from safe_envs.testing import constraint_derivative_errors
from wrappers import make_filter

ENV_ID = "safe_envs/DoubleIntegratorLemniscate-v0"


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


def test_plant_is_the_known_model_plus_a_bounded_wind():
    base = _env().unwrapped
    base.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, u = rng.normal(scale=4.0, size=4), rng.uniform(-5, 5, size=2)
        d = base.disturbance(x)
        np.testing.assert_allclose(base.plant_derivative(x, u), base.safety_spec.model.xdot(x, u) + d)
        assert np.all(d[:2] == 0.0) and np.abs(d).max() <= base.config["wind"]["bound"]
        np.testing.assert_allclose(base.safety_spec.model.f_jacobian(x) @ x, base.safety_spec.model.f(x))


def test_wind_is_seeded():
    a, b = _env().unwrapped, _env().unwrapped
    a.reset(seed=5)
    b.reset(seed=5)
    x = np.array([1.0, -0.5, 0.3, 0.2])
    np.testing.assert_array_equal(a.disturbance(x), b.disturbance(x))
    b.reset(seed=6)
    assert not np.allclose(a.disturbance(x), b.disturbance(x))


def test_tracker_follows_the_lemniscate_without_wind():
    from agents import make_agent

    env = _env(wind={"drag": 0.0}, horizon=2.0)
    policy = make_agent(None, env)
    env.reset(seed=0)
    base = env.unwrapped
    for _ in range(base.max_steps):
        _, _, _, _, info = env.step(policy.act(base.state, base.t))
    assert info["tracking_error"] < 1e-2


def test_measurement_noise_reaches_only_the_sensor():
    clean, noisy = _env().unwrapped, _env(measurement_noise={"state_std": 0.01, "rate_std": 0.1}).unwrapped
    for e in (clean, noisy):
        e.reset(seed=1)
        e.step(np.zeros(2))
    np.testing.assert_array_equal(clean.state, noisy.state)  # noise draws come after the step
    np.testing.assert_array_equal(clean.sensor.xdot, clean.state_derivative)
    assert 0 < np.abs(noisy.sensor.x - (noisy.state - noisy.dt * noisy.state_derivative)).max() < 0.1
    assert noisy.measurement_noisy and not clean.measurement_noisy
    with pytest.raises(ConfigError):
        _env(measurement_noise={"state_std": -1.0, "rate_std": 0.0})


def test_future_focused_circle_derivatives():
    circle = CircleExterior("h", (2.0, -1.0), 1.5)
    ff = circle.future_focused()
    rng = np.random.default_rng(2)
    for _ in range(30):
        x = rng.normal(scale=3.0, size=4)
        assert max(constraint_derivative_errors(circle, 0.0, x).values()) < 1e-6
        assert max(constraint_derivative_errors(ff, 0.0, x, hessian=False).values()) < 1e-5
        h, g = ff.value_and_grad(0.0, x)
        assert h == pytest.approx(float(ff.value(0.0, x))) and np.allclose(g, ff.grad(0.0, x))
    # moving away from the obstacle the FF barrier is the distance barrier itself (τ̂ = 0)
    x = np.array([4.0, -1.0, 1.0, 0.0])
    assert float(ff.value(0.0, x)) == pytest.approx(float(circle.value(0.0, x)), abs=1e-6)


def _approach_states(rng, base, n):
    """States 0.4–0.9 m outside obstacle 2, closing in on it at 1–2.5 m/s, with both FF barriers ≥ 0.1."""
    from safe_envs.constraints.future_focused import Horizon

    ffs = [c.future_focused(Horizon()) for c in base.safety_spec.constraints]
    c = np.asarray(base.config["obstacle_centers"][1])
    out = []
    while len(out) < n:
        phi, heading = rng.uniform(0, 2 * np.pi, size=2)
        radial = np.array([np.cos(phi), np.sin(phi)])
        p = c + (base.config["obstacle_radius"] + rng.uniform(0.4, 0.9)) * radial
        v = rng.uniform(1.0, 2.5) * np.array([np.cos(heading), np.sin(heading)])
        x = np.concatenate([p, v])
        if v @ radial < -0.3 and min(float(f.value(0.0, x)) for f in ffs) >= 0.1:
            out.append(x)
    return out


@pytest.mark.parametrize("name", ["koopman-robust", "koopman-robust-adaptive"])
def test_robust_koopman_filters_keep_h_nonnegative_after_feasible_steps(name):
    """Safety as a property: over random runs (wind draw, initial approach), no h_i < −1e-6 on a
    step following a step whose QP was optimal."""
    rng = np.random.default_rng(7)
    probe = _env().unwrapped
    for k, x0 in enumerate(_approach_states(rng, probe, 4)):
        env = make_filter(_env(horizon=0.4), name, record_timing=False)
        env.reset(seed=100 + k, options={"initial_state": x0.tolist()})
        for _ in range(env.unwrapped.max_steps):
            _, _, _, _, info = env.step(np.zeros(2))  # nominal u⁰ = 0: the wind pushes, the filter must act
            if info["safety"]["status"] == "optimal":
                assert min(info["constraints"].values()) >= -1e-6, (name, k)


def test_koopman_filters_refuse_envs_they_do_not_apply_to():
    for name in ("koopman-robust", "dd-km"):
        with pytest.raises(ConfigError, match=name):
            make_filter(gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True), name)
    with pytest.raises(ConfigError, match="unknown"):
        make_filter(_env(), "koopman-robust", estimator_options={"no_such_gain": 1.0})


def test_robust_koopman_conditions_need_an_estimator_with_an_error_bound():
    from wrappers.cbf.koopman import KoopmanCBF
    from wrappers.estimators.data_driven_koopman import DataDrivenKoopmanGenerator

    spec = _env().unwrapped.safety_spec
    for mode in ("robust", "robust-adaptive"):
        with pytest.raises(ConfigError, match="error bound"):
            KoopmanCBF((), DataDrivenKoopmanGenerator(spec), mode)
    KoopmanCBF((), DataDrivenKoopmanGenerator(spec), "naive")


def test_disturbance_keeps_its_last_value_only_for_that_state():
    """The one-entry memory of d(z) returns what the wind field gives, state by state and after a new draw."""
    env = _env().unwrapped
    env.reset(seed=0)
    x, y = np.array([0.5, -1.0, 1.0, 2.0]), np.array([-2.0, 0.3, 0.0, -1.0])
    fresh = lambda z: np.concatenate([[0.0, 0.0], np.clip(env.drag * (env.wind_field.velocity(0.0, z[:2]) - z[2:]), -10, 10)])
    for z in (x, x, y, x):
        np.testing.assert_array_equal(env.disturbance(z), fresh(z))
    env.disturbance(x)[2] = 1e9  # a caller's edit does not reach the memory
    np.testing.assert_array_equal(env.disturbance(x), fresh(x))
    env.reset(seed=1)  # another wind draw
    np.testing.assert_array_equal(env.disturbance(x), fresh(x))


@pytest.mark.parametrize("name, bounded", [("koopman-naive", False), ("koopman-robust", True), ("dd-kg", False)])
def test_info_reports_the_estimate_and_bound_the_rows_used(name, bounded):
    env = make_filter(_env(horizon=0.03), name, record_timing=False)
    env.reset(seed=0)
    base, est = env.unwrapped, env.estimators[0]
    for _ in range(30):
        x, t = base.state, base.t
        expected_d, expected_xi = est.disturbance(x), est.disturbance_error_bound(t, x) if bounded else None
        _, _, _, _, info = env.step(np.zeros(2))
        report = info["safety"]["koopman"]
        np.testing.assert_array_equal(report["disturbance_estimate"], expected_d)
        assert report["error_bound"] == expected_xi
