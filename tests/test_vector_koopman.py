"""Batched Koopman filters (thesis Chapter 4) on the PotentialWell and DoubleIntegratorLemniscate native
vector envs: ``make_filter(vector_env, name)`` for koopman-robust, koopman-robust-adaptive, koopman-naive,
dd-km and dd-kg against N single filters on single envs with the same seeds (s + i), the same nominal inputs
and Gymnasium's NEXT_STEP autoreset (the step after an episode ends resets the sub-env and ignores its
action).

Two levels (docs/koopman.md §Batched):

* on the same data — single estimators fed each sub-env's measured data of the batched closed loop — the
  batched estimator state is bit for bit the single one's (L̂, u_last, ξ and ξ̇, the DD window; DD-KM's
  matrix logarithm is a deterministic function of its window, tests/test_koopman_determinism.py), and the
  batched rows equal the single condition's to round-off (its FF barrier runs on floats with math.tanh);
* the closed loop: statuses and fallbacks equal on every step, u_safe, states, the estimator state and the
  reported d̂, ξ to 10⁻⁹, where the loop does not amplify round-off. Where it does (the robust filters with
  the printed ξ(t) and DD-KM / DD-KG on the double integrator), a single filter departs from itself after
  a 10⁻¹³ change of x₀ by as much as the batched filter departs from it (tested below).
"""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError
from wrappers import make_filter
from wrappers.cbf.base import Measurement, StepContext
from wrappers.cbf.koopman_batched import BatchedKoopmanCBF
from wrappers.estimators.koopman import Basis, LiftedState
from wrappers.estimators.koopman_batched import (
    BatchedDataDrivenKoopman,
    BatchedKoopmanGeneratorEstimator,
    BatchedLift,
)
from wrappers.registry import make_plan
from wrappers.vector_filter import VectorSafetyFilter

PW, DI = "safe_envs/PotentialWell-v0", "safe_envs/DoubleIntegratorLemniscate-v0"
NAMES = ("koopman-robust", "koopman-robust-adaptive", "koopman-naive", "dd-km", "dd-kg")


def _well_nominal(obs, k):
    """Push sub-envs 0, 1 past the limits ±2 and let 2, 3 oscillate (both rows bind somewhere)."""
    target = np.array([3.0, -3.0, 3.0 * np.sin(0.05 * k), -3.0 * np.sin(0.05 * k)])[: len(obs)]
    return np.clip(4.0 * (target - obs[:, 0]), -1.0, 1.0)[:, None]


def _disc_nominal(obs, k):
    """Drive at the centre of disc h1 (−2.5, 0), sub-envs with different gains (the rows bind)."""
    gain = np.array([60.0, 30.0, 15.0, 45.0])[: len(obs), None]
    return np.clip(gain * (np.array([-2.5, 0.0]) - obs[:, 0:2]) - 4.0 * obs[:, 2:4], -100.0, 100.0)


PW_CONFIG = {"horizon": 1.0}  # 100 steps of 0.01 s: two autoresets per sub-env in 210 steps
DI_CONFIG = {"horizon": 0.1}  # 100 steps of 1 ms from the reference's start, toward disc 1
COROLLARY = {"estimator_options": {"bound_form": "corollary-3.2"}}  # ξ = 0 after 2.5 ms: feasible steps
REFIT_5 = {"estimator_options": {"refit_every": 5}}  # DD-KM's logm costs ~10 ms: refit every 5th step in tests


def _venv(env_id, n, config):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", config=config)


def _run_pair(env_id, name, config, options, nominal, tol, n=4, steps=210, seed=5):
    """Step the batched filter and n single filters side by side; assert agreement at every step (``tol``:
    atol of u_safe, states, the reported d̂ and ξ and the estimator state; relative for L̂). Returns the
    statuses of the stepped sub-envs."""
    venv = make_filter(_venv(env_id, n, config), name, **options)
    assert isinstance(venv, VectorSafetyFilter) and isinstance(venv.condition, BatchedKoopmanCBF)
    singles = [make_filter(gym.make(env_id, config=config), name, **options) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    single_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    batched = venv.estimators[0]
    done = np.zeros(n, dtype=bool)
    statuses, resets = [], 0
    for k in range(steps):
        act = nominal(obs, k)
        obs, _, term, trunc, info = venv.step(act)
        safety, report = info["safety"], venv.condition.report
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP autoreset: this step reset sub-env i
                single_obs[i], _ = env.reset()
                resets += 1
            else:
                single_obs[i], _, te, tr, one = env.step(act[i])
                assert one["safety"]["status"] == safety["status"][i], (k, i)
                assert one["safety"]["fallback"] == safety["fallback"][i], (k, i)
                _close(safety["u_safe"][i], one["safety"]["u_safe"], tol, f"u_safe step {k} env {i}")
                reported = one["safety"]["koopman"]
                _close(report["disturbance_estimate"][i], reported["disturbance_estimate"], tol, f"d̂ step {k} env {i}")
                if reported["error_bound"] is not None:
                    _close(report["error_bound"][i], reported["error_bound"], tol, f"ξ step {k} env {i}")
                assert bool(te or tr) == bool(term[i] or trunc[i])
                statuses.append(str(safety["status"][i]))
            _close(obs[i], single_obs[i], tol, f"state step {k} env {i}")
            _compare_estimators(batched, env.estimators[0], i, venv.unwrapped.t, venv.unwrapped.state, tol)
        done = term | trunc
    assert resets >= 2 * n  # every sub-env autoreset at least twice
    return statuses


def _close(actual, expected, tol, msg, rtol=0.0):
    if tol == 0 and rtol == 0:
        np.testing.assert_array_equal(actual, expected, err_msg=msg)
    else:
        np.testing.assert_allclose(actual, expected, atol=tol, rtol=rtol, err_msg=msg)


def _compare_estimators(batched, single, i, t, x, tol):
    """Sub-env i of the batched estimator against its single estimator: L̂ (relative to its largest entry:
    it reaches 10⁸ on the DD fits), u_last, and ξ, ξ̇ (FxT law) or the DD window."""
    scale = 1.0 + np.abs(single.generator).max()
    _close(batched.L[i], single.generator, tol * scale, "L̂")
    _close(batched.u_last[i], single._u_last, tol, "u_last")
    if isinstance(batched, BatchedKoopmanGeneratorEstimator):
        xi, xi_rate = batched.bound(t, x)
        one = single.bound(float(t[i]), x[i])
        _close(np.array([xi[i], xi_rate[i]]), np.array(one), tol, "ξ, ξ̇", rtol=tol)
    else:
        assert isinstance(batched, BatchedDataDrivenKoopman)
        window = np.asarray(single._lifted).reshape(-1, batched.basis.size)
        _close(batched.samples(i), window, 0.0, "window", rtol=tol)
        assert batched.count[i] == single._count


CLOSED_LOOP_CASES = [
    (PW, "koopman-naive", PW_CONFIG, {}, _well_nominal),
    (PW, "dd-km", PW_CONFIG, REFIT_5, _well_nominal),
    (PW, "dd-kg", PW_CONFIG, {}, _well_nominal),
    (PW, "koopman-robust", PW_CONFIG, COROLLARY, _well_nominal),
    (PW, "koopman-robust-adaptive", PW_CONFIG, COROLLARY, _well_nominal),
    (DI, "koopman-naive", DI_CONFIG, {}, _disc_nominal),
    (DI, "koopman-robust", DI_CONFIG, COROLLARY, _disc_nominal),
    (DI, "koopman-robust-adaptive", DI_CONFIG, COROLLARY, _disc_nominal),
    (DI, "koopman-naive", {**DI_CONFIG, "measurement_noise": {"state_std": 1e-3, "rate_std": 1e-2}}, {}, _disc_nominal),
]


@pytest.mark.parametrize("env_id,name,config,options,nominal", CLOSED_LOOP_CASES)
def test_batched_koopman_filter_equals_single_filters(env_id, name, config, options, nominal):
    """The closed loop, 210 steps of 4 sub-envs with two autoresets each: statuses and fallbacks equal on
    every step; u_safe, states, the reported d̂ and ξ, L̂ and ξ̇ to 10⁻⁹ (measured ≤ 2·10⁻¹³ in u: the batched
    QP against DAQP, and the rows' round-off)."""
    statuses = _run_pair(env_id, name, config, options, nominal, 1e-9)
    if options is COROLLARY or name.startswith("dd-"):  # feasible and infeasible steps in one run
        assert statuses.count("optimal") > 50 and statuses.count("infeasible") > 5


@pytest.mark.parametrize("name", ["koopman-robust", "koopman-robust-adaptive"])
def test_robust_rows_with_the_printed_bound_are_infeasible_and_relaxed_like_the_single_filter(name):
    """With ξ(t) as printed (ξ(0) = 80 on the well) every QP of the robust filters is infeasible in these
    1 s episodes; the batched relax fallback gives the single filter's relaxed inputs step for step."""
    statuses = _run_pair(PW, name, PW_CONFIG, {}, _well_nominal, 1e-9)
    assert set(statuses) == {"infeasible"}


def _same_data(env_id, name, config, options, nominal, steps, n=4, seed=5):
    """Run the batched filter; feed n single plans' estimators each sub-env's measured data (reset where it
    autoresets) and ask their single conditions for the rows at the same (t, x) the batched rows used.
    Returns the largest relative difference |Δ|/(1 + |single|) of (rows a, rows b, row values) — for b also
    relative to the largest entry of L̂ — and the number of autoresets; asserts the estimator state bit for bit."""
    venv = make_filter(_venv(env_id, n, config), name, **options)
    base, batched, cond = venv.unwrapped, venv.estimators[0], venv.condition
    plans = [make_plan(base.template, name, **options) for _ in range(n)]
    noisy = getattr(base, "measurement_noisy", False)
    if noisy:  # a noisy template's single estimator reads a reading we hand it per sub-env
        for plan in plans:
            plan.estimators[0].sensor = _Reading()
    for plan in plans:
        plan.conditions[0].bind(base.safety_spec)
    obs, _ = venv.reset(seed=seed)
    for i, plan in enumerate(plans):
        plan.estimators[0].reset(float(base.t[i]), base.state[i])
    done = np.zeros(n, dtype=bool)
    worst, resets = np.zeros(3), 0
    model = base.safety_spec.model
    for k in range(steps):
        t, x = base.t.copy(), base.state.copy()
        a, b, values = cond.row(t, x, model.f(x), model.g(x))
        for i, plan in enumerate(plans):
            if done[i]:
                continue
            ctx = StepContext.build(base.safety_spec, float(t[i]), x[i], np.zeros(model.control_dim), base.dt)
            rows = plan.conditions[0].rows(ctx)
            # b holds ∂h/∂x·d̂, d̂ a difference of terms of the size of L̂ (10⁴–10⁸ on the DD fits): scale by both
            size = np.abs(plan.estimators[0].generator).max()
            errors = [
                np.abs(a[i] - rows.A_u) / (1.0 + np.abs(rows.A_u)),
                np.abs(b[i] - rows.b) / (1.0 + np.abs(rows.b) + size),
                np.abs(values[i] - rows.values) / (1.0 + np.abs(rows.values)),
            ]
            worst = np.maximum(worst, [e.max() for e in errors])
        obs, _, term, trunc, info = venv.step(nominal(obs, k))
        u, x_next = info["safety"]["u_safe"], base.state
        for i, plan in enumerate(plans):
            est = plan.estimators[0]
            if done[i]:
                est.reset(float(base.t[i]), x_next[i])
                plan.conditions[0].reset(float(base.t[i]), x_next[i])
                resets += 1
            else:
                if noisy:
                    est.sensor.x, est.sensor.xdot = base.sensor.x[i], base.sensor.xdot[i]
                xdot = None if base.state_derivative is None else base.state_derivative[i]
                est.update(Measurement(float(t[i]), x[i], u[i], x_next[i], base.dt, xdot))
                plan.conditions[0].observe(None)
            _compare_estimators(batched, est, i, base.t, x_next, 0)
        done = term | trunc
    return worst, resets


class _Reading:
    """A sensor reading (x, ẋ) of one sub-env, set from the vector env's stacked reading each step."""

    x = None
    xdot = None


NOISY = {"measurement_noise": {"state_std": 1e-3, "rate_std": 1e-2}}
SAME_DATA_CASES = [
    *[(PW, name, PW_CONFIG, REFIT_5 if name == "dd-km" else {}, _well_nominal, 210) for name in NAMES],
    *[(DI, name, DI_CONFIG, {}, _disc_nominal, 210) for name in NAMES if name != "dd-km"],
    pytest.param(DI, "dd-km", DI_CONFIG, REFIT_5, _disc_nominal, 210, marks=pytest.mark.slow),  # 16 × 16 logm: ≈ 5 s CPU
    (DI, "koopman-robust", {**DI_CONFIG, **NOISY}, {}, _disc_nominal, 210),  # the sensor reading per sub-env
    (DI, "dd-kg", {**DI_CONFIG, **NOISY}, {"estimator_options": {"window": 20, "refit_every": 3}}, _disc_nominal, 210),  # the ring wraps
    (DI, "koopman-robust-adaptive", DI_CONFIG, {"estimator_options": {"basis": "monomial", "basis_options": {"scale": 100.0}}}, _disc_nominal, 210),
    (PW, "koopman-robust", PW_CONFIG, {"estimator_options": {"integration": "euler", "substeps": 4, "gamma": 1.0}}, _well_nominal, 210),
    (PW, "koopman-naive", PW_CONFIG, {"estimator_options": {"basis_options": {"frequencies": [0.5, 1.0, 3.0]}}}, _well_nominal, 210),
]


@pytest.mark.parametrize("env_id,name,config,options,nominal,steps", SAME_DATA_CASES)
def test_batched_estimator_and_rows_equal_single_ones_on_the_same_data(env_id, name, config, options, nominal, steps):
    """The estimator alone: single estimators fed each sub-env's measured data of the batched closed loop
    (reset where it autoresets) equal the batched estimator bit for bit — L̂, u_last, ξ and ξ̇ or the DD window — and the batched rows equal the single condition's at the same (t, x)
    and estimator state to 10⁻¹² relative (the FF barrier runs on floats in the single condition, on arrays
    here; measured ≤ 2·10⁻¹⁶ in L_g h and, with the FxT law, ≤ 4.5·10⁻¹³ in b relative to 1 + |b|; where
    DD-KG's L̂ reaches 10⁴–10⁸, b carries a difference of terms that large (9.6·10⁻⁸ relative to 1 + |b|), so
    b is compared relative to 1 + |b| + max|L̂|)."""
    worst, resets = _same_data(env_id, name, config, options, nominal, steps)
    assert resets >= 2 * 4  # every sub-env autoreset at least twice
    assert np.all(worst <= 1e-12), worst


@pytest.mark.parametrize("name", ["koopman-robust", "dd-kg"])
def test_these_closed_loops_amplify_round_off_in_the_single_filter_itself(name):
    """Why the double integrator's robust (printed ξ) and DD closed loops are compared on the same data only:
    a *single* filter whose x₀ moves by 10⁻¹³ departs from the unmoved one by more than 10⁻⁴ in u within
    150 steps (measured: 3.4·10⁻⁴ for koopman-robust, 54 for dd-kg; later up to the full range 200 — the
    relaxed inputs switch between the bounds ±100), an amplification of ≥ 10⁹, while the batched rows and
    QP differ from the single ones by round-off (≤ 10⁻¹³)."""
    runs = []
    for shift in (0.0, 1e-13):
        env = make_filter(gym.make(DI, config={"horizon": 0.3, "initial_state": [shift, 0.0, 0.8 * np.pi, 0.8 * np.pi]}), name)
        obs, _ = env.reset(seed=5)
        applied = []
        for k in range(150):
            obs, _, _, _, info = env.step(_disc_nominal(obs[None], k)[0])
            applied.append(info["safety"]["u_safe"])
        runs.append(np.asarray(applied))
    assert np.abs(runs[0] - runs[1]).max() > 1e-4


class _CoupledBasis(Basis):
    """ψ = [x₀ + x₁, x₀ − x₁, x₀x₁, x₂, x₃] on 4 states: JᵀJ is not diagonal (the SVD path of the lift)."""

    size, state_dim = 5, 4

    def values(self, x):
        return np.array([x[0] + x[1], x[0] - x[1], x[0] * x[1], x[2], x[3]])

    def jacobian(self, x):
        return np.array([[1.0, 1.0, 0, 0], [1.0, -1.0, 0, 0], [x[1], x[0], 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])

    def norm_floor(self):
        return 0.0


class _DegenerateBasis(_CoupledBasis):
    """ψ = [x₀, 2x₀, x₂, x₃, 1]: ∂ψ/∂x has a zero column (x₁ unseen), so (4.41) has no pseudoinverse."""

    def values(self, x):
        return np.array([x[0], 2.0 * x[0], x[2], x[3], 1.0])

    def jacobian(self, x):
        return np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0], [0, 0, 0, 0]])


def test_lift_of_a_basis_with_coupled_observables_is_the_single_lift_row_by_row():
    x = np.random.default_rng(0).normal(size=(6, 4))
    lifted = BatchedLift(_CoupledBasis(), x)
    for i in range(6):
        one = LiftedState.of(_CoupledBasis(), x[i])
        np.testing.assert_array_equal(lifted.pinv[i], one.pinv)
        assert (lifted.sigma_min[i], lifted.sigma_max[i], lifted.psi_norm[i]) == (one.sigma_min, one.sigma_max, one.psi_norm)
    with pytest.raises(ConfigError, match=r"not full column rank at the state of sub-envs \[0, 1, 2, 3, 4, 5\]"):
        BatchedLift(_DegenerateBasis(), x)


def test_bad_input_is_a_named_error():
    venv = _venv(DI, 2, DI_CONFIG)
    with pytest.raises(ConfigError, match="Ω must be a scalar or 4 diagonal entries"):
        make_filter(venv, "koopman-robust-adaptive", omega=[1.0, 2.0, 3.0])
    with pytest.raises(ConfigError, match="unknown Koopman basis"):
        make_filter(venv, "koopman-naive", estimator_options={"basis": "legendre"})
    with pytest.raises(ConfigError, match="batched fallback must be one of"):
        make_filter(venv, "dd-kg", fallback="hold")
    with pytest.raises(ConfigError, match="drop"):
        make_filter(venv, "koopman-robust", solver="daqp")
