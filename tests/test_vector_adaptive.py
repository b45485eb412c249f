"""Batched robust-adaptive filters (3.51) on ShootTheGap-v0's native vector env: per-sub-env estimators.

Every test steps the batched filter and N single filters on single envs with the same seeds (s + i),
the same nominal inputs and Gymnasium's NEXT_STEP autoreset (the step after an episode ends resets the
sub-env and ignores its action), and compares per step: statuses, applied inputs, states, and the
estimator state (θ̂, Γ, η and the scheme's own filter states).
"""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError
from wrappers import make_filter
from wrappers.cbf.base import Measurement
from wrappers.estimators.baselines_batched import (
    BatchedPiecewiseConstantDisturbanceEstimator,
    BatchedRaCBFAdaptation,
)
from wrappers.estimators.fixed_time import AssumptionError
from wrappers.estimators.fixed_time_batched import (
    BatchedFilteredFixedTimeEstimator,
    BatchedRegressionFixedTimeEstimator,
)
from wrappers.registry import make_plan
from wrappers.vector_filter import VectorSafetyFilter

ENV_ID = "safe_envs/ShootTheGap-v0"
HARD = {"relaxation": None, "clf": None}  # the rows (3.51) alone: infeasible while η is wide


def _venv(n, **config):
    return gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", config=config)


def _nominal(z, k):
    """Toward the goal, with a sweep that pushes some sub-envs into the lower ellipse."""
    push = np.array([0.0, -2.5 * np.sin(0.05 * k)])
    return np.clip(-2.0 * z + push, -2.5, 2.5)


def _run_pair(name, options, config, tol, theta_tol=None, n=4, steps=210, seed=5):
    """Step the batched filter and n single filters side by side, asserting agreement at every step
    (``tol``: atol of u_safe and states; ``theta_tol`` of the estimator state, default ``tol``); returns
    (statuses (steps, n), stepped (steps, n))."""
    theta_tol = tol if theta_tol is None else theta_tol
    venv = make_filter(_venv(n, **config), name, **options)
    assert isinstance(venv, VectorSafetyFilter)
    singles = [make_filter(gym.make(ENV_ID, config=config), name, **options) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    single_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    batched_est = venv.estimators[0]
    done = np.zeros(n, dtype=bool)
    statuses, stepped_log = [], []
    for k in range(steps):
        act = _nominal(obs, k)
        obs, _, term, trunc, info = venv.step(act)
        safety = info["safety"]
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP autoreset: this step reset sub-env i (its generator continues)
                single_obs[i], _ = env.reset()
                assert safety["status"][i] == "autoreset"  # its action is ignored: no QP (wrappers/vector_filter.py)
            else:
                single_obs[i], _, te, tr, one = env.step(act[i])
                assert one["safety"]["status"] == safety["status"][i], (k, i)
                assert one["safety"]["fallback"] == safety["fallback"][i]
                np.testing.assert_allclose(safety["u_safe"][i], one["safety"]["u_safe"], atol=tol, rtol=0, err_msg=f"step {k} env {i}")
                assert bool(te or tr) == bool(term[i] or trunc[i])
            np.testing.assert_allclose(obs[i], single_obs[i], atol=tol, rtol=0)
            _compare_estimators(batched_est, env.estimators[0], i, venv.unwrapped.t, obs, theta_tol)
        statuses.append(safety["status"])
        stepped_log.append(~done)
        done = term | trunc
    return np.asarray(statuses), np.asarray(stepped_log)


def _compare_estimators(batched, single, i, t, x, atol):
    """The state of sub-env i's batched estimator against its single estimator: θ̂, Γ, η, η̇ and the
    scheme's own states (filters, boxes, d̂, the assumption log)."""
    ti = float(t[i])
    if isinstance(batched, BatchedPiecewiseConstantDisturbanceEstimator):  # ZHA estimates d, not θ
        np.testing.assert_allclose(batched.x_hat[i], single.x_hat, atol=atol, rtol=0)
        np.testing.assert_allclose(batched.d_hat[i], single.d_hat, atol=atol, rtol=0)
        np.testing.assert_allclose(batched.disturbance_bound(t, x)[i], single.disturbance_bound(ti, x[i]), atol=atol, rtol=1e-15)
        return
    np.testing.assert_allclose(batched.theta_hat[i], single.theta_hat, atol=atol, rtol=0)
    np.testing.assert_array_equal(batched.gamma_diag[i], np.diag(single.gamma))
    np.testing.assert_allclose(batched.error_bound(t)[i], single.error_bound(ti), atol=atol, rtol=0)
    np.testing.assert_allclose(batched.error_bound_rate(t)[i], single.error_bound_rate(ti), atol=atol, rtol=0)
    if isinstance(batched, BatchedRegressionFixedTimeEstimator):
        sp = hasattr(single, "predicted_state")  # the SP estimator keeps z, W on floats
        np.testing.assert_allclose(batched.z[i], single.predicted_state if sp else single.z, atol=atol, rtol=0)
        np.testing.assert_allclose(batched.W[i], single.regressor_filter if sp else single.W, atol=atol, rtol=0)
        if batched.error_bound_kind == "sampled":
            np.testing.assert_allclose(batched._sampled.v_bar[i], single._sampled.v_bar, atol=atol, rtol=0)
    elif isinstance(batched, BatchedFilteredFixedTimeEstimator):
        np.testing.assert_allclose(batched.P[i], single.P, atol=atol, rtol=0)
        np.testing.assert_allclose(batched.Q[i], single.Q, atol=atol, rtol=0)
    elif isinstance(batched, BatchedRaCBFAdaptation):
        np.testing.assert_allclose(batched.lower[i], single.lower, atol=atol, rtol=0)
        np.testing.assert_allclose(batched.upper[i], single.upper, atol=atol, rtol=0)
        assert batched.singular_samples[i] == single.singular_samples
    for name, first in getattr(batched, "violations", {}).items():  # the assumption log: the same first times
        expected = single.violations.get(name, np.nan)
        assert first[i] == expected or (np.isnan(first[i]) and np.isnan(expected)), name
    assert set(getattr(single, "violations", {})) <= set(getattr(batched, "violations", {}))


BASE = {"horizon": 0.01, "initial_state_noise": 0.3}  # 100-step episodes: two autoresets in 210 steps
COARSE = {**BASE, "dt": 1e-3, "horizon": 0.1}
ESTIMATOR_CASES = [
    ("robust-adaptive-cbf", {}, BASE),  # fxts-predictor, sampled bound, the thesis QP (3.60)
    ("pro", {}, BASE),  # (3.25) on the perfect rate sensor
    ("pro", HARD, COARSE),
    ("robust-adaptive-cbf", {**HARD, "estimator": "fxts-finite-difference", "estimator_options": {"error_bound": "continuous"}}, BASE),
    ("pro", {}, {**BASE, "regressor": "rank_deficient"}),  # rank-1 Δ: the sampled bound follows its row space
    ("robust-adaptive-cbf", HARD, {**COARSE, "regressor": "rank_deficient"}),
    ("bla", {}, BASE),  # Theorem 3.3: filters (3.18), P, Q, law (3.22), continuous bound (3.44)
    ("bla", {"estimator_options": {"filter_init": "state", "gamma": 2000.0}}, {**BASE, "initial_state_noise": 0.1}),
    ("lop", {}, BASE),  # [198]'s gradient law clipped to Θ
    ("lsm", {"smid": {"window": 5, "start_time": 0.01}}, COARSE),  # set-membership boxes per sub-env
    ("lsm", {}, {**COARSE, "regressor": "rank_deficient"}),  # singular Φ_f: samples counted, box kept
    ("tay", {}, BASE),  # [32]'s aCLF gradient law, not clipped
    ("tay", {"clf_parameters": "worst_case"}, COARSE),
    ("zha", {}, BASE),  # [87]'s piecewise-constant d̂ and γ(t, x)
    ("sp-cbf", {}, BASE),  # the quadrotor's SP estimator (3.35) on the predictor, continuous bound (3.48)
    ("robust-cbf", {}, BASE),  # frozen θ̂, no shrink: the worst case over Θ
]


@pytest.mark.parametrize("name,options,config", ESTIMATOR_CASES)
def test_batched_estimator_equals_single_estimators_on_the_same_data(name, options, config):
    """The estimator alone: single estimators fed each sub-env's measured data (x, u, x_next, ẋ) of the
    batched closed loop, reset where it autoresets, equal the batched estimator to 10⁻¹² (measured: bit
    for bit or within one ulp, ≤ 8·10⁻¹⁶) over 210 steps."""
    n = 4
    venv = make_filter(_venv(n, **config), name, **options)
    base, batched = venv.unwrapped, venv.estimators[0]
    singles = [make_plan(base.template, name, **options).estimators[0] for _ in range(n)]
    obs, _ = venv.reset(seed=5)
    for i, est in enumerate(singles):
        est.reset(float(base.t[i]), base.state[i])
    done = np.zeros(n, dtype=bool)
    resets = 0
    for k in range(210):
        t, x = base.t, base.state
        obs, _, term, trunc, info = venv.step(_nominal(obs, k))
        u, x_next = info["safety"]["u_safe"], base.state
        for i, est in enumerate(singles):
            if done[i]:
                est.reset(float(base.t[i]), x_next[i])
                resets += 1
            else:
                xdot = None if base.state_derivative is None else base.state_derivative[i]
                est.update(Measurement(float(t[i]), x[i], u[i], x_next[i], base.dt, xdot))
            _compare_estimators(batched, est, i, base.t, x_next, 1e-12)
        done = term | trunc
    assert resets >= 2 * n


@pytest.mark.parametrize(
    "name,options,config",
    [
        ("robust-adaptive-cbf", {}, BASE),
        ("robust-adaptive-cbf", HARD, BASE),  # infeasible while η is wide: the relax fallback
        ("robust-adaptive-cbf", {"estimator_options": {"error_bound": "continuous", "k_gamma": 2.0}, "control_weights": [1.0, 3.0]}, BASE),
        ("pro", {}, {**BASE, "regressor": "rank_deficient"}),
        ("robust-adaptive-cbf", HARD, {**COARSE, "regressor": "rank_deficient"}),
        ("bla", {}, BASE),
        ("bla", HARD, COARSE),
        ("lop", {}, BASE),
        ("lop", {**HARD, "parameters": "estimate"}, COARSE),
        ("lsm", {"smid": {"window": 5, "start_time": 0.01}}, COARSE),
        ("lsm", HARD, {**COARSE, "regressor": "rank_deficient"}),
        ("tay", {}, BASE),  # infeasible on almost every step, as in the study: the relax fallback
        ("zha", {}, BASE),
        ("zha", {"clf_sign": "code"}, COARSE),
        ("sp-cbf", {}, BASE),
        ("robust-cbf", {}, COARSE),
    ],
)
def test_batched_adaptive_filter_equals_single_filters(name, options, config):
    """The closed loop: statuses, fallbacks, u_safe, states and θ̂ equal n single filters to 10⁻⁹."""
    _, stepped = _run_pair(name, options, config, tol=1e-9)
    assert (~stepped).sum() >= 2 * 4  # every sub-env autoreset at least twice


@pytest.mark.parametrize("name,options,config", [("pro", {}, BASE), ("pro", HARD, COARSE)])
def test_rate_measurement_law_amplifies_round_off_in_closed_loop(name, options, config):
    """PRO's closed loop (law (3.35) on ẋ) amplifies differences of 10⁻¹² — the batched QP solver's
    round-off against DAQP's — by up to ~10⁶ (a single filter does the same to a 10⁻¹² state change:
    docs/scale.md), so here the batched filter matches the single filters step for step in statuses and
    fallbacks, with u_safe and states to 10⁻⁴ and θ̂ to 10⁻³ (θ̂ chatters around θ* in a band of that
    width under the Euler-stepped law); the estimator itself is exact on the same data (above)."""
    _run_pair(name, options, config, tol=1e-4, theta_tol=1e-3)


def test_hard_rows_mix_feasible_and_infeasible_steps():
    """The hard rows (3.51) are infeasible while η is wide near the obstacle, then feasible: both
    kinds occur in one run, each step agreeing with the single filter (statuses, fallbacks, u)."""
    statuses, stepped = _run_pair("robust-adaptive-cbf", HARD, BASE, tol=1e-9)
    assert ((statuses == "infeasible") & stepped).sum() > 50 and ((statuses == "optimal") & stepped).sum() > 50


def test_premise_and_missing_forms_are_named_errors():
    # TAY's softened input bounds (the author's code) have no batched form: the filter says so and points
    # to per-sub-env filtering
    with pytest.raises(ConfigError, match="no batched form.*SoftenedInputBounds.*make_filter"):
        make_filter(_venv(2), "tay", input_relaxation={})
    # x₀ outside the shrunk set (3.9) of one sub-env: the single condition's AssumptionError, naming it
    venv = make_filter(_venv(3, initial_state_noise=0.3), "bla", estimator_options={"gamma": 50.0})
    with pytest.raises(AssumptionError, match="sub-env 0: x₀ is outside the shrunk set"):
        venv.reset(seed=0)
