"""Batched ``c-cbf`` (consolidated CBF, Ch. 6) and ``ho-cbf`` (Breeden's high-order CBF) on the PotentialWell and
DoubleIntegratorLemniscate native vector envs.

The closed-loop tests step the batched filter and N single filters on single envs with the same seeds (s + i),
the same nominal inputs and Gymnasium's NEXT_STEP autoreset (the step after an episode ends resets the sub-env
and ignores its action), over several episodes, and compare per step: statuses, fallbacks, applied inputs,
states and (c-cbf) the adapted weights w.
"""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError
from wrappers import make_filter
from wrappers.cbf.base import StepContext
from wrappers.cbf.consolidated_batched import (
    BatchedConsolidatedCBF,
    BatchedJet,
    BatchedPredictorCorrector,
    BatchedState,
    PerSubEnvQPWeights,
)
from wrappers.cbf.high_order_batched import BatchedBreedenHighOrderCBF
from wrappers.vector_filter import VectorSafetyFilter

PW, DI = "safe_envs/PotentialWell-v0", "safe_envs/DoubleIntegratorLemniscate-v0"


def _well_nominal(obs, k):
    """Sub-envs 0, 1 pushed hard toward ±3 (past the limits ±2: the row binds, and near the boundary the QP
    becomes infeasible), 2, 3 swept with different phases."""
    n = len(obs)
    target = np.array([3.0, -3.0, 3.0 * np.sin(0.05 * k), -3.0 * np.cos(0.07 * k)])[:n]
    return np.clip(8.0 * (target - obs[:, 0]), -1.0, 1.0)[:, None]


def _disc_nominal(obs, k):
    """Drive hard at the centre of disc h1 (−2.5, 0), with a sweep: only the rows keep the robot out."""
    aim = np.array([-2.5, 0.0]) + np.array([0.0, 0.8 * np.sin(0.1 * k)])
    return np.clip(60.0 * (aim - obs[:, 0:2]) - 4.0 * obs[:, 2:4], -100.0, 100.0)


def _tracking_nominal(obs, k):
    """§6.4.1.1's task: track x*(t) = 4 sin(2πt/5 + θ) (beyond the limits ±2) with a proportional gain 2, a phase
    θ per sub-env."""
    t = 0.01 * k
    phase = np.arange(len(obs)) * 0.7
    return np.clip(2.0 * (4.0 * np.sin(2.0 * np.pi * t / 5.0 + phase) - obs[:, 0]), -1.0, 1.0)[:, None]


def _condition(env):
    """The first condition of a single filter."""
    while not hasattr(env, "conditions"):
        env = env.env
    return env.conditions[0]


def _run_pair(env_id, name, config, options, nominal, steps, tol, w_tol=None, n=4, seed=5):
    """Step the batched filter and n single filters side by side, asserting agreement at every step (``tol``:
    atol of u_safe and states, ``w_tol`` of the weights, default ``tol``). Returns (statuses (steps, n),
    stepped (steps, n), the largest differences {"u", "x", "w"} and the number of filtered steps that changed u)."""
    w_tol = tol if w_tol is None else w_tol
    venv = make_filter(gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", config=config), name, **options)
    assert isinstance(venv, VectorSafetyFilter)
    singles = [make_filter(gym.make(env_id, config=config), name, **options) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    single_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    cond = venv.conditions[0]
    weights = isinstance(cond, BatchedConsolidatedCBF)
    done = np.zeros(n, dtype=bool)
    statuses, stepped_log, worst = [], [], {"u": 0.0, "x": 0.0, "w": 0.0, "intervened": 0}
    for k in range(steps):
        act = nominal(obs, k).reshape(venv.action_space.shape)
        obs, _, term, trunc, info = venv.step(act)
        safety = info["safety"]
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP autoreset: this step reset sub-env i
                single_obs[i], _ = env.reset()
                assert safety["status"][i] == "autoreset"  # its action is ignored: no QP (wrappers/vector_filter.py)
            else:
                single_obs[i], _, te, tr, one = env.step(act[i])
                assert one["safety"]["status"] == safety["status"][i], (k, i)
                assert one["safety"]["fallback"] == safety["fallback"][i], (k, i)
                du = np.max(np.abs(np.asarray(safety["u_safe"][i]) - one["safety"]["u_safe"]))
                worst["u"] = max(worst["u"], du)
                assert du <= tol, f"step {k} env {i}: u differs by {du}"
                assert bool(te or tr) == bool(term[i] or trunc[i])
            dx = np.max(np.abs(obs[i] - single_obs[i]))
            worst["x"] = max(worst["x"], dx)
            assert dx <= tol, f"step {k} env {i}: state differs by {dx}"
            if weights:
                dw = np.max(np.abs(cond.w[i] - _condition(env).w))
                worst["w"] = max(worst["w"], dw)
                assert dw <= w_tol, f"step {k} env {i}: weights differ by {dw}"
        statuses.append(safety["status"])
        stepped_log.append(~done)
        worst["intervened"] += int(np.sum(safety["intervened"] & ~done))
        done = term | trunc
    return np.asarray(statuses), np.asarray(stepped_log), worst


WELL = {"horizon": 0.3}  # 30 steps per episode (Δt = 10⁻²): 300 steps are ten episodes of every sub-env
DISC = {"horizon": 0.05, "initial_state": [-2.5, 2.6, 0.5, -4.0]}  # 50 steps (Δt = 10⁻³)
CODE_FORMS = {"adaptation": {"viability_form": "per-constraint", "viability_barrier": "code"}}
SCALED = {"row_scaling": "viability", "alpha_multiplier": {"target": 1.0, "weight": 1.0}}

# (env, config, options, nominal, steps, tol of u and x, tol of w, least number of infeasible steps).
# Bit-identical where the tolerance is 0. The predictor–corrector closed loop amplifies the last-bit
# differences of the two QP solvers (the batched closed form vs the single filter's float step) —
# test_the_single_c_cbf_amplifies_round_off — so on the well its weights are held to 10⁻⁶ over 30-step
# episodes, and the double integrator's PC loop (where they grow to O(1) within 4 episodes) is compared on
# the same data only (test_batched_c_cbf_on_the_same_data).
CLOSED_LOOP = [
    pytest.param(PW, WELL, {}, _well_nominal, 300, 1e-9, 1e-6, 10, id="well-predictor-corrector"),
    pytest.param(PW, WELL, CODE_FORMS, _well_nominal, 300, 1e-13, 1e-13, 0, id="well-code-forms"),
    pytest.param(PW, WELL, SCALED, _well_nominal, 300, 1e-9, 1e-6, 0, id="well-row-scaling-multiplier"),
    pytest.param(DI, DISC, {"weight_adaptation": "static"}, _disc_nominal, 200, 0.0, 0.0, 50, id="disc-static"),
    pytest.param(DI, DISC, {"weight_adaptation": "qp", "w0": 2.0, "control_weights": [1.0, 4.0]}, _disc_nominal, 200, 0.0, 0.0, 0, id="disc-qp-law"),
]


@pytest.mark.parametrize("env_id,config,options,nominal,steps,tol,w_tol,infeasible", CLOSED_LOOP)
def test_batched_c_cbf_equals_single_filters(env_id, config, options, nominal, steps, tol, w_tol, infeasible):
    """Statuses and fallbacks equal on every step; infeasible steps (the relax fallback, the weights still
    integrated with the applied input) and feasible ones in one run where ``infeasible`` > 0."""
    statuses, stepped, worst = _run_pair(env_id, "c-cbf", config, options, nominal, steps, tol=tol, w_tol=w_tol)
    assert (~stepped).sum() >= 8  # every sub-env autoreset at least twice
    assert ((statuses == "optimal") & stepped).sum() >= 100
    assert ((statuses == "infeasible") & stepped).sum() >= infeasible
    # on the double integrator's relative-degree-2 discs ∂H/∂x·g = 0: the row has control authority only through
    # ∂H/∂w·ν (the predictor–corrector law); with ν = 0 (static, QP law) it is 0·u ≥ b and u stays nominal
    assert worst["intervened"] >= (50 if env_id == PW else 0)


SAME_DATA = [
    pytest.param(PW, WELL, {}, _well_nominal, 300, 0.0, id="well-predictor-corrector"),
    pytest.param(PW, {"horizon": 1.0}, {}, _tracking_nominal, 300, 0.0, id="well-tracking-100-step-episodes"),
    pytest.param(PW, WELL, {"fallback": "nominal", "alpha": "linear:1.0"}, _well_nominal, 300, 0.0, id="well-linear-nominal-fallback"),
    pytest.param(PW, WELL, CODE_FORMS, _well_nominal, 300, 0.0, id="well-code-forms"),
    pytest.param(DI, DISC, {}, _disc_nominal, 200, 0.0, id="disc-predictor-corrector"),
    pytest.param(DI, DISC, CODE_FORMS, _disc_nominal, 200, 0.0, id="disc-code-forms"),
    pytest.param(DI, DISC, {"weight_adaptation": "qp", "w0": 2.0}, _disc_nominal, 200, 0.0, id="disc-qp-law"),
    # one last-bit difference of μ (step 63, a contraction summed in another order) that the law's own
    # w-dynamics then carry: w to 1.8·10⁻¹⁴, μ^f to ≈ 10⁻¹⁴ relative (measured)
    pytest.param(DI, DISC, SCALED, _disc_nominal, 200, 1e-12, id="disc-row-scaling-multiplier"),
]


@pytest.mark.parametrize("env_id,config,options,nominal,steps,tol", SAME_DATA)
def test_batched_c_cbf_on_the_same_data(env_id, config, options, nominal, steps, tol):
    """The batched condition fed the single filters' states and applied inputs: w, H and μ^f equal (``tol``
    absolute for w and H, relative for μ^f; 0: bit for bit), over feasible and infeasible steps and resets."""
    worst, statuses = _same_data(env_id, config, options, nominal, steps)
    assert worst["w"] <= tol and worst["H"] <= tol and worst["mu_f"] <= tol, worst
    assert (statuses == "optimal").sum() >= 50


def test_the_single_c_cbf_amplifies_round_off():
    """A finding about the single filter, not the batched form: two single c-cbf filters on the same well, one
    with its weights moved by 2·10⁻¹⁵ after the first step, part by more than 10⁻² in w within 60 steps
    (the predictor–corrector law with P = 100 at Δt = 10⁻², §6.4.1.1's task)."""
    config = {"horizon": 1.0}
    pair = [make_filter(gym.make(PW, config=config), "c-cbf") for _ in range(2)]
    obs = [env.reset(seed=7)[0] for env in pair]
    apart = 0.0
    for k in range(60):
        for j, env in enumerate(pair):
            obs[j] = env.step(_tracking_nominal(np.repeat(obs[j][None], 4, axis=0), k)[2])[0]
        if k == 0:
            moved = _condition(pair[1])
            moved.w = moved.w * (1.0 + 1e-15)
            assert 0.0 < np.max(np.abs(moved.w - _condition(pair[0]).w)) < 1e-14
        apart = max(apart, float(np.max(np.abs(_condition(pair[0]).w - _condition(pair[1]).w))))
    assert apart > 1e-2


@pytest.mark.parametrize(
    "options", [pytest.param({}, id="default"), pytest.param({"level": 1}, id="level1"), pytest.param({"gain": 2.0, "a_max": 2.0, "control_weights": [1.0, 4.0]}, id="gains")]
)
def test_batched_ho_cbf_equals_single_filters(options):
    venv = make_filter(gym.make_vec(DI, num_envs=2, vectorization_mode="vector_entry_point", config=DISC), "ho-cbf", **options)
    assert isinstance(venv.condition, BatchedBreedenHighOrderCBF)
    _, stepped, worst = _run_pair(DI, "ho-cbf", DISC, options, _disc_nominal, steps=200, tol=1e-9)
    assert (~stepped).sum() >= 8 and worst["intervened"] >= 100  # the rows acted, often


def test_ho_cbf_rows_switch_on_the_sign_of_psi(rng):
    """Row by row on random states (both signs of ψ = ḣ): the batched rows equal the single condition's."""
    n = 64
    venv = gym.make_vec(DI, num_envs=n, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    batched = make_filter(venv, "ho-cbf").condition
    single = _condition(make_filter(gym.make(DI), "ho-cbf"))
    spec = venv.unwrapped.safety_spec
    x = rng.uniform(-5.0, 5.0, (n, 4))
    a, b, H = batched.row(np.zeros(n), x, spec.model.f(x), spec.model.g(x))
    signs = set()
    for i in range(n):
        ctx = StepContext(t=0.0, x=x[i], u_nominal=np.zeros(2), spec=spec, f=spec.model.f(x[i]), g=spec.model.g(x[i]), dt=0.01)
        rows = single.rows(ctx)
        np.testing.assert_allclose(a[i], rows.A_u, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(b[i], rows.b, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(H[i], rows.values, rtol=1e-13, atol=1e-13)
        signs |= {bool(s) for s in np.any(rows.A_u != 0.0, axis=1)}
    assert signs == {True, False}  # braking rows (ψ ≤ 0) and free rows (ψ > 0) both occurred


def test_ho_cbf_row_is_the_derivative_of_H(rng):
    """a·u − b = Ḣ + kH along ż = f + g·u, with Ḣ by a central finite difference of H (braking branch)."""
    n = 32
    venv = gym.make_vec(DI, num_envs=n, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    cond = make_filter(venv, "ho-cbf").condition
    model = venv.unwrapped.safety_spec.model
    x = rng.uniform(-5.0, 5.0, (n, 4))
    u = rng.uniform(-3.0, 3.0, (n, 2))
    t = np.zeros(n)
    a, b, H = cond.row(t, x, model.f(x), model.g(x))
    xdot = model.f(x) + np.einsum("nij,nj->ni", model.g(x), u)
    eps = 1e-6
    Hp = cond.row(t, x + eps * xdot, model.f(x + eps * xdot), model.g(x + eps * xdot))[2]
    Hm = cond.row(t, x - eps * xdot, model.f(x - eps * xdot), model.g(x - eps * xdot))[2]
    H_dot = (Hp - Hm) / (2 * eps)
    lhs = np.einsum("nkm,nm->nk", a, u) - b
    # away from the switch ψ = 0 (where H is not twice differentiable) the row is exactly Ḣ + kH
    c0 = cond._constraints
    psi = np.stack([np.einsum("ni,ni->n", c.grad(t, x), model.f(x)) for c in c0], axis=1)
    away = np.abs(psi) > 1e-3
    np.testing.assert_allclose(lhs[away], (H_dot + cond.gain * H)[away], rtol=1e-6, atol=1e-5)


def _batched_condition(env_id, n=16, **options):
    venv = make_filter(gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point"), "c-cbf", **options)
    venv.reset(seed=0)
    return venv.condition, venv.unwrapped.safety_spec.model


@pytest.mark.parametrize("env_id", [PW, DI])
def test_c_cbf_row_is_the_derivative_of_H(env_id, rng):
    """a·u − b = Ḣ + α(H) with Ḣ = d/dt H(x + τ(f + gu), w + τ(μ + νu)) by a central finite difference."""
    cond, model = _batched_condition(env_id)
    n, dim = cond.num_envs, model.f(np.zeros((1, 4 if env_id == DI else 1))).shape[1]
    x = rng.uniform(-1.5, 1.5, (n, dim))
    u = rng.uniform(-1.0, 1.0, (n, model.g(x).shape[2]))
    cond.w = rng.uniform(0.5, 3.0, cond.w.shape)
    t = np.zeros(n)
    a, b, H = cond.row(t, x, model.f(x), model.g(x))
    mu, nu = cond._last
    xdot = model.f(x) + np.einsum("nij,nj->ni", model.g(x), u)
    wdot = mu + np.einsum("ncm,nm->nc", nu, u)

    def value(tau):
        xs = x + tau * xdot
        jet = BatchedJet(cond._constraints, model, t, xs, model.f(xs), model.g(xs))
        return BatchedState(jet, cond.w + tau * wdot, cond.alpha, cond._lower, cond._upper, cond.w_min, cond.w_max).value

    eps = 1e-6
    H_dot = (value(eps) - value(-eps)) / (2 * eps)
    np.testing.assert_allclose(np.einsum("nm,nm->n", a, u) - b, H_dot + cond.alpha(H), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("env_id", [PW, DI])
def test_predictor_corrector_derivatives_match_finite_differences(env_id, rng):
    """The stacked viability jet (6.40): ∇_w, ∇²_ww, ∇_x and ∇_w∇_x of b_{2c+1} against central differences
    of the stacked value (σ held: the states avoid the kinks of sup q·u)."""
    cond, model = _batched_condition(env_id)
    law = cond.law
    assert isinstance(law, BatchedPredictorCorrector)
    n = cond.num_envs
    dim = 4 if env_id == DI else 1
    x = rng.uniform(-1.5, 1.5, (n, dim))
    w = rng.uniform(0.5, 3.0, cond.w.shape)
    law.mu_f = rng.normal(size=law.mu_f.shape)
    law.nu_f = rng.normal(size=law.nu_f.shape)
    t = np.zeros(n)

    def jet_at(xs, ws):
        jet = BatchedJet(cond._constraints, model, t, xs, model.f(xs), model.g(xs))
        return law._viability(BatchedState(jet, ws, cond.alpha, cond._lower, cond._upper, cond.w_min, cond.w_max))

    _, g_w, h_ww, g_x, g_wx = jet_at(x, w)
    eps = 1e-6
    for j in range(w.shape[1]):
        e = np.zeros_like(w)
        e[:, j] = eps
        vp, gp = jet_at(x, w + e)[:2]
        vm, gm = jet_at(x, w - e)[:2]
        np.testing.assert_allclose(g_w[:, j], (vp - vm) / (2 * eps), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(h_ww[:, :, j], (gp - gm) / (2 * eps), rtol=1e-5, atol=1e-6)
    for j in range(dim):
        e = np.zeros_like(x)
        e[:, j] = eps
        vp, gp = jet_at(x + e, w)[:2]
        vm, gm = jet_at(x - e, w)[:2]
        np.testing.assert_allclose(g_x[:, j], (vp - vm) / (2 * eps), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(g_wx[:, :, j], (gp - gm) / (2 * eps), rtol=1e-5, atol=1e-5)


def test_the_qp_law_is_one_single_law_per_sub_env():
    cond, _ = _batched_condition(DI, n=3, weight_adaptation="qp")
    assert isinstance(cond.law, PerSubEnvQPWeights) and len(cond.law.laws) == 3
    assert len({id(law.solver) for law in cond.law.laws}) == 3


def test_bad_input_is_a_named_error():
    venv = gym.make_vec(PW, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ConfigError, match="substeps"):
        make_filter(venv, "c-cbf", substeps=2)
    with pytest.raises(ConfigError, match="initial weights"):
        make_filter(venv, "c-cbf", w0=60.0)
    with pytest.raises(ConfigError, match="no batched form on PotentialWellVectorEnv"):
        make_filter(venv, "ho-cbf")  # no relative-degree-2 constraint
    di = gym.make_vec(DI, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ConfigError, match="positive gain"):
        make_filter(di, "ho-cbf", gain=-1.0)


def _same_data(env_id, config, options, nominal, steps, n=4, seed=5):
    """n single c-cbf filters run their own closed loops (with autoresets); the batched condition is fed their
    states and applied inputs (rows at the singles' states, ``observe`` with their u, ``reset`` where they reset).
    Returns the largest differences of w, H and the law's filter μ^f against the singles, and the statuses seen."""
    venv = make_filter(gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", config=config), "c-cbf", **options)
    cond, model, dt = venv.condition, venv.unwrapped.safety_spec.model, venv.unwrapped.dt
    singles = [make_filter(gym.make(env_id, config=config), "c-cbf", **options) for _ in range(n)]
    obs = np.array([env.reset(seed=seed + i)[0] for i, env in enumerate(singles)])
    t = np.zeros(n)
    cond.reset(np.ones(n, dtype=bool), t, obs)
    worst = {"w": 0.0, "H": 0.0, "mu_f": 0.0}
    statuses = []
    for k in range(steps):
        cond.row(t, obs, model.f(obs), model.g(obs))
        H = cond.H.copy()
        u = np.empty((n, model.g(obs).shape[2]))
        ended = np.zeros(n, dtype=bool)
        step_status = []
        for i, env in enumerate(singles):
            x_i, _, te, tr, info = env.step(nominal(obs, k)[i])
            s = info["safety"]
            u[i] = s["u_safe"]
            step_status.append(s["status"])
            worst["H"] = max(worst["H"], abs(H[i] - s["consolidated"]["H"]))
            obs[i], ended[i] = x_i, te or tr
        cond.observe(np.ones(n, dtype=bool), dt, u)
        t = t + dt
        for i, env in enumerate(singles):
            single = _condition(env)
            worst["w"] = max(worst["w"], float(np.max(np.abs(cond.w[i] - single.w))))
            if isinstance(cond.law, BatchedPredictorCorrector):
                mu_f = single.adaptation.mu_f
                worst["mu_f"] = max(worst["mu_f"], float(np.max(np.abs(cond.law.mu_f[i] - mu_f) / np.maximum(1.0, np.abs(mu_f)))))
            if ended[i]:
                obs[i], _ = env.reset()
                t[i] = 0.0
        if ended.any():
            cond.reset(ended, t, obs)
        statuses.append(step_status)
    return worst, np.asarray(statuses)


def test_a_weight_law_without_a_batched_form_is_named():
    """Forms are looked up by exact type: a subclass of the predictor–corrector law (which may change the law)
    has none; sub-stepping has none."""
    from wrappers.cbf.consolidated import ConsolidatedCBF
    from wrappers.cbf.weight_adaptation import PredictorCorrector

    class Tuned(PredictorCorrector):
        pass

    with pytest.raises(ConfigError, match="Tuned has no batched form"):
        BatchedConsolidatedCBF(ConsolidatedCBF(Tuned()), 2)
    with pytest.raises(ConfigError, match="substeps=3"):
        BatchedConsolidatedCBF(ConsolidatedCBF(PredictorCorrector(), substeps=3), 2)
