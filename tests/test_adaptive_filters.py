"""The Chapter 3 filters (bla, pro, robust-adaptive-cbf, tay, lop, lsm, zha): construction by name,
option and applicability errors, the (3.53) worst case, the safety property of the robust-adaptive
CBF, and the shoot-the-gap study's quick run."""

import json

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError, UnknownNameError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.constraints import EllipseExterior
from wrappers import filter_names, make_filter
from wrappers.cbf.base import StepContext
from wrappers.cbf.robust_adaptive import ErrorBoxParameters
from wrappers.registry import ESTIMATORS
from wrappers.estimators.fixed_time import AssumptionError

ENV_ID = "safe_envs/ShootTheGap-v0"
CHAPTER3 = ("bla", "pro", "robust-adaptive-cbf", "tay", "lop", "lsm", "zha")


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


class _PlainIntegrator(ControlAffineModel):
    state_dim = control_dim = 2

    def f(self, x):
        return np.zeros(2)

    def g(self, x):
        return np.eye(2)


class PlainEnv(SafeControlEnv):
    """A model without a parametric regressor: the Chapter 3 filters do not apply."""

    def _build_spec(self):
        return SafetySpec(_PlainIntegrator(), (EllipseExterior("o", [1.0, 0.0], [0.5, 0.5]),), InputBounds.symmetric([1.0, 1.0]))

    def _initial_state(self, options):
        return np.zeros(2)

    def plant_derivative(self, x, u):
        return u


def test_names_are_registered():
    assert set(CHAPTER3) <= set(filter_names())
    assert {"fxts-filter", "fxts-perfect-rate", "fxts-predictor", "racbf-smid"} <= set(ESTIMATORS)
    assert "perfect rate" in ESTIMATORS.get("fxts-perfect-rate").description


@pytest.mark.parametrize("name", CHAPTER3)
@pytest.mark.parametrize("regressor", ["full_rank", "rank_deficient"])
def test_each_filter_runs_and_updates_its_estimator(name, regressor):
    env = make_filter(_env(regressor=regressor, dt=1e-4, horizon=0.01), name)
    env.reset(seed=0)
    est = env.estimators[0]
    before = est.d_hat.copy() if hasattr(est, "d_hat") else est.theta_hat
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(2))
        done = term or trunc
    assert info["safety"]["status"] in ("optimal", "infeasible", "error")
    after = est.d_hat if hasattr(est, "d_hat") else est.theta_hat
    if (name, regressor) == ("bla", "rank_deficient"):
        assert not est.excited and np.allclose(before, after)  # no PE: (3.22) is never evaluated
    else:
        assert not np.allclose(before, after)


@pytest.mark.parametrize("name", CHAPTER3)
def test_filters_refuse_models_without_regressor(name):
    with pytest.raises(ConfigError, match="regressor"):
        make_filter(PlainEnv(), name)


def test_option_errors():
    with pytest.raises(ConfigError, match="unknown"):
        make_filter(_env(), "bla", bogus=1)
    with pytest.raises(ConfigError, match="estimator_options"):
        make_filter(_env(), "pro", estimator_options={"c1": 3.0})
    with pytest.raises(ConfigError, match="scheme"):
        make_filter(_env(), "pro", estimator_options={"scheme": "predictor"})  # fixed by the name
    with pytest.raises(UnknownNameError, match="estimator"):
        make_filter(_env(), "robust-adaptive-cbf", estimator="kalman")
    with pytest.raises(ConfigError, match="parameters"):
        make_filter(_env(), "lop", parameters="optimistic")


def test_initial_state_outside_shrunk_set_is_an_assumption_error():
    """k_Γ < 1 makes ½ϑᵀΓ⁻¹ϑ exceed h(x₀): x₀ ∉ S_r (3.9)."""
    env = make_filter(_env(), "pro", estimator_options={"k_gamma": 0.5})
    with pytest.raises(AssumptionError, match="shrunk set"):
        env.reset(seed=0)


def test_worst_case_3_53_matches_vertex_enumeration(rng):
    env = make_filter(_env(), "pro")
    env.reset(seed=0)
    est = env.estimators[0]
    treatment = ErrorBoxParameters(est)
    spec = env.unwrapped.safety_spec
    for t in (0.0, 0.005, 0.02):
        est._theta = rng.uniform(-12, 12, size=2)  # also outside Θ: the projection P_Θ must act
        lo, hi = treatment.interval(t)
        assert np.all(lo >= spec.parameter_bounds.lower) and np.all(hi <= spec.parameter_bounds.upper)
        ctx = StepContext.build(spec, t, np.array([2.0, -2.0]), np.zeros(2), 1e-4)
        c = rng.normal(size=2)
        vertices = [np.array([a, b]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]
        assert treatment.term(ctx, c, lower=True) == pytest.approx(min(c @ v for v in vertices))
        assert treatment.term(ctx, c, lower=False) == pytest.approx(max(c @ v for v in vertices))


def _random_case(rng, spec):
    while True:
        x0 = rng.uniform([1.5, -3.0], [3.0, 0.5])
        if min(c.value(0, x0) for c in spec.constraints) > 0.1:
            return x0, rng.uniform(-1.4, 1.4, size=2)


@pytest.mark.parametrize(
    "regressor,name,options",
    [
        ("full_rank", "bla", {}),
        ("full_rank", "pro", {}),
        ("rank_deficient", "pro", {}),
        ("full_rank", "robust-adaptive-cbf", {"estimator": "fxts-predictor"}),
    ],
)
def test_robust_adaptive_filter_keeps_h_nonnegative_on_random_runs(rng, regressor, name, options):
    """h ≥ −tol on every step whose QP was feasible; random x₀, θ* and nominal actions."""
    spec = _env(regressor=regressor).unwrapped.safety_spec
    feasible = 0
    for _ in range(3):
        x0, theta = _random_case(rng, spec)
        env = make_filter(_env(regressor=regressor, dt=1e-4, horizon=0.25, theta_true=theta.tolist()), name, **options)
        env.reset(seed=int(rng.integers(1 << 30)), options={"initial_state": x0})
        done = False
        while not done:
            _, _, term, trunc, info = env.step(rng.uniform(-2.5, 2.5, size=2))
            done = term or trunc
            if info["safety"]["status"] == "optimal":
                feasible += 1
                assert min(info["constraints"].values()) >= -1e-4, (name, x0, theta, info["constraints"])
    assert feasible > 1000


def test_quick_study_reproduces_with_the_issue_keys(tmp_path):
    from safe_envs.app.studies.base import reproduce

    result = reproduce("shoot-the-gap", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    rows = payload["rows"]
    assert len(rows) == 14
    assert {(r["regressor"], r["controller"]) for r in rows} == {
        (reg, c) for reg in ("full_rank", "rank_deficient") for c in ("blr", "lop", "lsm", "tay", "zha", "bla", "pro")
    }
    for r in rows:
        assert {"regressor", "controller", "reached_goal", "min_h", "safe", "feasible", "settled_before_bound"} <= set(r)
        assert (r["settled_before_bound"] is None) == (r["controller"] not in ("bla", "pro"))
    assert payload["sweep"] and all(0.0 <= s["success_rate"] <= 1.0 for s in payload["sweep"])
    names = {p.name for p in result.figures}
    assert {"fig3_1_setup.png", "fig3_2_full_rank.png", "fig3_3_rank_deficient.png", "fig3_4_estimates.png"} <= names
    assert all(p.exists() for p in result.figures)


def _authors_tay_qp(filt, t, x):
    """The author's TAY QP solved directly: min ½vᵀv + inner costs + Σ½p·δ_j² s.t. the inner rows on
    v, lo − δ ≤ v ≤ hi + δ, δ ≥ δ_min, v free (docs/sources.md §3.3/§3.6)."""
    from wrappers.qp import make_solver

    soft = filt.conditions[0]
    spec = filt.safety_spec
    ctx = StepContext.build(spec, t, x, np.zeros(2), filt.unwrapped.dt)
    parts = [c.rows(ctx) for c in soft.conditions]
    inner = [v for c in soft.conditions for v in c.extra_variables()]
    m, e = 2, len(inner)
    n = m + e + m
    P = np.diag(np.concatenate([np.ones(m), [v.weight for v in inner], np.full(m, soft.weight)]))
    q = np.concatenate([np.zeros(m), [-v.weight * v.target for v in inner], np.zeros(m)])
    rows, b = [], []
    col = m
    for part in parts:
        for i in range(len(part.b)):
            row = np.zeros(n)
            row[:m] = part.A_u[i]
            row[col : col + part.A_z.shape[1]] = part.A_z[i]
            rows.append(row)
            b.append(part.b[i])
        col += part.A_z.shape[1]
    lo, hi = spec.input_bounds.lower, spec.input_bounds.upper
    for j in range(m):
        up, down = np.zeros(n), np.zeros(n)
        up[j], up[m + e + j] = -1.0, 1.0  # v_j ≤ hi_j + δ_j
        down[j], down[m + e + j] = 1.0, 1.0  # v_j ≥ lo_j − δ_j
        rows += [up, down]
        b += [-hi[j], lo[j]]
    lb = np.concatenate([np.full(m, -np.inf), [v.lower for v in inner], np.full(m, soft.delta_min)])
    ub = np.concatenate([np.full(m, np.inf), [v.upper for v in inner], np.full(m, np.inf)])
    sol = make_solver("clarabel").solve(P, q, np.array(rows), np.array(b), lb, ub)
    assert sol.status == "optimal"
    return sol.x[:m]


@pytest.mark.parametrize("clf_parameters", ["estimate", "worst_case"])
def test_tay_softened_input_bounds_apply_the_saturated_solution_of_the_authors_qp(rng, clf_parameters):
    """input_relaxation: the filter's u is clip_𝒰(v*) of the author's QP with |v_j| ≤ ū + δ_j, and the
    diagnostic row input_excess:<j> records |v*_j − u_j|."""
    env = make_filter(_env(), "tay", input_relaxation={}, clf_parameters=clf_parameters, solver="clarabel")
    env.reset(seed=0)
    spec = env.unwrapped.safety_spec
    lo, hi = spec.input_bounds.lower, spec.input_bounds.upper
    saw_excess = saw_inside = False
    states = []
    while len(states) < 10:
        x = rng.uniform([-0.5, -3.0], [3.0, 1.0])
        if min(c.value(0.0, x) for c in spec.constraints) > 0.0:
            states.append(x)
    states += [np.array([-0.6, -0.3]), np.array([-0.8, 0.2])]  # h ≥ α_a (aCBF rows inactive), near the goal
    for x in states:
        v = _authors_tay_qp(env, 0.0, x)
        u, diag = env.filter(0.0, x, np.zeros(2))
        assert diag["status"] == "optimal"
        scale = 1.0 + np.max(np.abs(v))
        assert np.allclose(u, np.clip(v, lo, hi), atol=1e-5 * scale), (x, u, v)
        excess = np.array([diag["conditions"][f"input_excess:{j}"]["residual"] for j in range(2)])
        assert np.allclose(excess, np.abs(v - np.clip(v, lo, hi)), atol=1e-5 * scale)
        saw_excess |= bool(np.any(excess > 1e-3))
        saw_inside |= bool(np.all(excess < 1e-6))
    assert saw_excess
    if clf_parameters == "estimate":  # with θ̂ = 0 the CLF near the goal needs little: v ∈ 𝒰, u = v
        assert saw_inside


def test_tay_defaults_keep_the_input_bounds_hard():
    """Thesis (3.60b): by default TAY's rows are on u ∈ 𝒰 itself; in the study's scenario they are
    infeasible (the worst case over Θ needs |u| ≫ ū) and the filter says so."""
    from wrappers.cbf import FixedTimeCLF
    from wrappers.cbf.baselines import AdaptiveBarrierCBF

    env = make_filter(_env(dt=1e-4, horizon=0.002), "tay")
    assert [type(c) for c in env.conditions] == [AdaptiveBarrierCBF, FixedTimeCLF]
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["safety"]["status"] == "infeasible" and info["safety"]["fallback"] == "relax"
    soft = make_filter(_env(dt=1e-4, horizon=0.002), "tay", input_relaxation={"delta_min": 1.0, "weight": 10.0})
    soft.reset(seed=0)
    _, _, _, _, info = soft.step(np.zeros(2))
    assert info["safety"]["status"] == "optimal"
    assert np.all(np.abs(info["safety"]["u_safe"]) <= 2.5 + 1e-9)  # what is applied stays in 𝒰
    assert info["safety"]["conditions"]["input_excess:0"]["residual"] > 0  # …but the rows needed more


def test_tay_option_errors():
    with pytest.raises(ConfigError, match="input_relaxation"):
        make_filter(_env(), "tay", input_relaxation=True)
    with pytest.raises(ConfigError, match="unknown"):
        make_filter(_env(), "tay", input_relaxation={"slack": 1.0})
    with pytest.raises(ConfigError, match="weight"):
        make_filter(_env(), "tay", input_relaxation={"weight": 0.0})
    with pytest.raises(ConfigError, match="clf_parameters"):
        make_filter(_env(), "tay", clf_parameters="optimistic")
