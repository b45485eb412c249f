"""The non-communicating C-CBF with the QP weight law (6.21)/(6.25) on the warehouse (§6.4.2.1)."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the env ids)
from agents.registry import make_agent
from safe_envs.errors import ConfigError, UnknownNameError
from safe_envs.scenarios.warehouse import WarehouseEnv
from safe_envs.scenarios.warehouse_parallel import parallel_env
from safe_envs.testing import numerical_jacobian
from wrappers import make_filter
from wrappers.cbf.base import StepContext
from wrappers.cbf.consolidated import ConsolidatedState, ExponentialKernel, ConstituentJet
from wrappers.cbf.class_k import Linear
from wrappers.cbf.qp_weight_adaptation import QPWeightAdaptation, projector


def _gym(**kw):
    return make_filter(gym.make("safe_envs/Warehouse-v0", disable_env_checker=True, **kw), "c-cbf", record_timing=False)


def _run_gym(env, steps, seed):
    env.reset(seed=seed)
    base = env.unwrapped
    policy = make_agent(None, env)
    records = []
    for _ in range(steps):
        _, _, term, trunc, info = env.step(policy.act(base.state, base.t))
        records.append((info, [dict(c.last_report) for c in env.conditions], [c.w.copy() for c in env.conditions]))
        if term or trunc:
            break
    return records


def _state(rng, c=10, m=2):
    """A ConsolidatedState with random constituents (the law reads h, 𝐋_g, the drift a and w)."""
    h = rng.uniform(0.05, 3.0, size=c)
    Lg = rng.normal(size=(c, m))
    jet = ConstituentJet(t=0.0, x=np.zeros(3), f=np.zeros(3), g=np.zeros((3, m)), h=h, grad=np.zeros((c, 3)), ht=np.zeros(c),
                         a=rng.normal(size=c), Lg=Lg)
    w = rng.uniform(0.2, 4.0, size=c)
    return ConsolidatedState(jet, w, ExponentialKernel(), Linear(1.0), -np.ones(m), np.ones(m), 0.1, 50.0, 0.05)


def test_projector_is_the_orthogonal_projector_onto_the_range_of_Lg(rng):
    for _ in range(10):
        Lg = rng.normal(size=(10, 2))
        Q = projector(Lg)
        np.testing.assert_allclose(Q, Q.T, atol=1e-12)
        np.testing.assert_allclose(Q @ Q, Q, atol=1e-10)
        np.testing.assert_allclose(Q @ Lg, Lg, atol=1e-10)
        assert np.trace(Q) == pytest.approx(2.0)


def test_controllability_gradients_match_finite_differences(rng):
    """∂h_p/∂w (the row the author's code marked "NEEDS DEBUGGING") and ∂h_p/∂h are exact."""
    law = QPWeightAdaptation()
    kernel = ExponentialKernel()
    for _ in range(10):
        st = _state(rng)
        ctl = law.controllability(st)

        def h_p_of_w(w, st=st):
            return law.controllability(ConsolidatedState(st.jet, w, kernel, st.alpha, st.lower, st.upper, 0.1, 50.0, 0.05)).h_p

        def h_p_of_h(h, st=st):
            jet = ConstituentJet(t=0.0, x=st.jet.x, f=st.jet.f, g=st.jet.g, h=h, grad=st.jet.grad, ht=st.jet.ht, a=st.jet.a, Lg=st.jet.Lg)
            return law.controllability(ConsolidatedState(jet, st.w, kernel, st.alpha, st.lower, st.upper, 0.1, 50.0, 0.05)).h_p

        scale = 1.0 + np.abs(ctl.grad_w).max()
        assert np.abs(numerical_jacobian(h_p_of_w, st.w) - ctl.grad_w).max() / scale < 1e-6
        assert np.abs(numerical_jacobian(h_p_of_h, st.jet.h) - ctl.grad_h).max() / (1.0 + np.abs(ctl.grad_h).max()) < 1e-6
        # (6.26): ½pᵀQp = ½‖pᵀ𝐋_g (𝐋_gᵀ𝐋_g)^{-1/2}‖², zero iff ∂H/∂x·g = −pᵀ𝐋_g = 0
        pL = ctl.p @ st.jet.Lg
        assert ctl.h_p + law.eps == pytest.approx(0.5 * pL @ np.linalg.solve(st.jet.Lg.T @ st.jet.Lg, pL), rel=1e-9)


def _scene_states(rng, n):
    """ConsolidatedStates of the warehouse robots' conditions at random scenes, with random weights."""
    out = []
    for k in range(n):
        env = WarehouseEnv(randomize=True)
        filt = make_filter(env, "c-cbf")
        filt.reset(seed=k)
        ctx = StepContext.build(env.safety_spec, 0.0, env.state, np.zeros(6), env.dt)
        for cond in filt.conditions:
            cond.rows(ctx)
            st = cond._last[0]
            w = rng.uniform(0.15, 4.0, size=st.w.shape)
            out.append(ConsolidatedState(st.jet, w, st.kernel, st.alpha, st.lower, st.upper, st.w_min, st.w_max, st.dt))
    return out


def test_weight_qp_respects_its_constraints(rng):
    law = QPWeightAdaptation()
    for st in _scene_states(rng, 3):
        rates = law.rates(st)
        v = rates.mu
        assert rates.diagnostics["weight_qp_status"] == "optimal"
        assert np.all(v + law.alpha_w * (st.w - st.w_min) >= -1e-8)  # (6.21b)
        assert np.all(-v + law.alpha_w * (st.w_max - st.w) >= -1e-8)  # (6.21c)
        assert np.all(rates.nu == 0.0)
        # (6.21d): the controllability row holds at v*
        ctl = law.controllability(st)
        q_dot = law._q_dot(st, ctl.Q)
        h_p_dot = ctl.grad_h @ st.jet.a + ctl.grad_w @ v + 0.5 * ctl.p @ q_dot @ ctl.p
        assert h_p_dot + law.alpha_p * ctl.h_p >= -1e-8
    np.testing.assert_allclose(law.nominal_rate(np.array([1.0, 3.0, 0.5, 200.0])), [0.0, -0.2, 0.05, -5.0])


def test_q_dot_is_the_derivative_of_Q_along_the_drift(rng):
    law = QPWeightAdaptation()
    for st in _scene_states(rng, 1):
        ctl = law.controllability(st)
        jet, d = st.jet, 1e-4
        central = []
        for s in (d, -d):
            x2 = jet.x + s * jet.f
            grads = np.array([c.grad(jet.t + s, x2) for c in jet.constraints])
            central.append(projector(grads @ jet.model.g(x2)[:, jet.g_columns]))
        np.testing.assert_allclose(law._q_dot(st, ctl.Q), (central[0] - central[1]) / (2 * d), atol=1e-4 * (1 + np.abs(central[0]).max()))


def test_bad_law_options_and_inapplicable_envs_raise():
    with pytest.raises(ConfigError):
        QPWeightAdaptation(alpha_w=0.0)
    with pytest.raises(UnknownNameError):
        make_filter(gym.make("safe_envs/Warehouse-v0", disable_env_checker=True), "c-cbf", weight_adaptation="nope")
    # off a multi-agent scene c-cbf is the single-agent consolidated CBF, not the per-agent form
    single = make_filter(gym.make("safe_envs/PotentialWell-v0", disable_env_checker=True), "c-cbf")
    assert type(single.conditions[0]).__name__ == "ConsolidatedCBF"


def test_worst_case_term_is_the_box_support_of_the_others_inputs(rng):
    env = WarehouseEnv()
    env.reset(seed=0)
    tight, loose = (make_filter(env, "c-cbf", worst_case_others=w) for w in (True, False))
    tight.reset(seed=0)
    x = env.state
    spec = env.safety_spec
    ctx = StepContext.build(spec, 0.0, x, np.zeros(6), env.dt)
    for c_tight, c_loose in zip(tight.conditions, loose.conditions):
        c_loose.reset(0.0, x)
        r_tight, r_loose = c_tight.rows(ctx), c_loose.rows(ctx)
        np.testing.assert_allclose(r_tight.A_u, r_loose.A_u)
        own = c_tight.own_columns
        assert np.all(r_tight.A_u[0, np.setdiff1d(np.arange(6), own)] == 0.0)  # only the ego's controls
        st = c_tight._last[0]
        g_all = spec.metadata["agents_model"].g(x)
        others = c_tight.other_columns
        support = float(np.abs(st.grad_x @ g_all[:, others]) @ spec.metadata["agent_input_bounds"][others])
        assert r_tight.b[0] - r_loose.b[0] == pytest.approx(support, rel=1e-12)
        assert support > 0


def test_centralized_and_pettingzoo_filters_agree_for_the_same_seed():
    """The Gym view's one QP is the three robots' decentralized QPs side by side."""
    central = _gym(randomize=True)
    records = _run_gym(central, 60, seed=4)
    pz = make_filter(parallel_env(randomize=True), "c-cbf", record_timing=False)
    pz.reset(seed=4)
    scene = pz.env.scene
    policy = make_agent(None, scene)
    for info, reports, _ in records:
        u = policy.act(scene.state, scene.t)
        _, _, _, _, infos = pz.step({a: u[2 * i : 2 * i + 2] for i, a in enumerate(scene.robot_names)})
        for i, a in enumerate(scene.robot_names):
            np.testing.assert_allclose(infos[a]["safety"]["u_safe"], info["safety"]["u_safe"][2 * i : 2 * i + 2], atol=1e-8)
            assert pz.filters[a].conditions[0].last_report["H"] == pytest.approx(reports[i]["H"], abs=1e-9)
    np.testing.assert_allclose(scene.state, central.unwrapped.state, atol=1e-7)


def _check_run(records, w_min, start_safe):
    """Safety property and weight bounds along one run (see the tests below)."""
    checked = 0
    for info, reports, weights in records:
        lowest = min(info["constraints"].values())
        if start_safe and info["safety"]["status"] == "optimal":  # a feasible QP from a safe state keeps every constituent safe
            assert lowest >= -1e-6, {k: v for k, v in info["constraints"].items() if v < 0}
            checked += 1
        start_safe = lowest >= 0.0
        for rep, w in zip(reports, weights):
            assert np.all(w >= w_min)  # (6.21b): w stays above its lower bound
            if rep["weight_qp_status"] == "optimal":
                assert rep["controllability"] > 0.0  # ∂H/∂x·g ≠ 0 (6.19)
    return checked


def test_safety_and_weight_bounds_along_a_random_scene():
    records = _run_gym(_gym(randomize=True, horizon=15.0), 300, seed=11)
    assert _check_run(records, w_min=0.1, start_safe=True) > 250


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_safety_and_weight_bounds_over_random_scenes_with_the_slip_cbf(seed):
    """With h_β = (π/3)² − β² added (``slip_limit``) the bicycle stays away from β = ±π/2.

    Under the thesis's ten constituents alone the robots can drive β towards ±π/2 (where (6.55) is
    singular) and the property fails there (docs/warehouse.md §Study reports how often).
    """
    records = _run_gym(_gym(randomize=True, slip_limit=np.pi / 3), 800, seed=100 + seed)
    assert _check_run(records, w_min=0.1, start_safe=True) > 500
