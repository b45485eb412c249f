"""ShootTheGap-v0's native vector env and its batched standard-CBF filter (rows (2.4))."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.vector.shoot_the_gap import ShootTheGapVectorEnv
from wrappers import make_filter
from wrappers.fallback import InfeasibleQPError
from wrappers.vector_filter import VectorSafetyFilter

ENV_ID = "safe_envs/ShootTheGap-v0"
PLAIN = {"relaxation": None, "clf": None}  # the hard rows (2.4) only


def _venv(n, **config):
    return gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", config=config)


def _toward_goal(z):
    return np.clip(-2.0 * z, -2.5, 2.5)


@pytest.mark.parametrize("config", [{"horizon": 0.02}, {"horizon": 0.02, "initial_state_noise": 0.3, "integrator": "rk4"}])
def test_vector_env_bit_identical_to_single_envs(config, rng):
    """Against Gymnasium's SyncVectorEnv of single envs (same seeds s + i, NEXT_STEP autoreset), over two episodes."""
    n = 4
    venv, sync = _venv(n, **config), gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", config=config)
    assert isinstance(venv.unwrapped, ShootTheGapVectorEnv) and venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    a, _ = venv.reset(seed=11)
    b, _ = sync.reset(seed=11)
    np.testing.assert_array_equal(a, b)
    for _ in range(2 * venv.unwrapped.max_steps + 3):
        act = rng.uniform(-3.0, 3.0, (n, 2))
        a, ra, ta, tra, ia = venv.step(act)
        b, rb, tb, trb, ib = sync.step(act)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ta | tra, tb | trb)
        np.testing.assert_allclose(ra, rb, rtol=1e-15, atol=0)  # numpy's hypot vs math.hypot: one ulp at most
        np.testing.assert_array_equal(ia["cost"], ib["cost"])
        for name in ("obstacle_1", "obstacle_2"):
            np.testing.assert_array_equal(ia["constraints"][name], ib["constraints"][name])


@pytest.mark.parametrize("name", ["cbf", "blr"])
def test_make_filter_gives_the_batched_thesis_qp_or_the_hard_rows(name):
    """By default the scenario's thesis QP (3.60): relaxed rows (3.60e) with δ_i and the FxT-CLF row with δ₀."""
    thesis = make_filter(_venv(2), name)
    assert isinstance(thesis, VectorSafetyFilter)
    assert [type(c).__name__ for c in thesis.conditions] == ["BatchedRelaxedCBF", "BatchedFixedTimeCLF"]
    assert thesis.labels == ("rcbf:obstacle_1", "rcbf:obstacle_2", "clf:V")
    hard = make_filter(_venv(2), name, **PLAIN)
    assert [type(c).__name__ for c in hard.conditions] == ["BatchedZeroingCBF"]


@pytest.mark.parametrize(
    "name,options",
    [
        ("cbf", {}),
        ("cbf", {"alpha": "linear:5.0", "control_weights": [1.0, 3.0]}),
        ("cbf", {"parameters": "worst_case", "constraints": ["obstacle_1"]}),
        ("blr", {"alpha": "linear:50.0"}),
        ("cbf", {"relaxation": None}),  # (2.4) + the FxT-CLF row (3.60d): 3 decision variables
        ("cbf", {"clf": None, "relaxation": {"delta_min": 1.0, "weight": 10.0}}),  # (3.60e) alone: 4 variables
        ("cbf", {"control_weights": [1.0, 3.0]}),  # the thesis QP (3.60): 5 variables
        ("blr", {}),  # the BLR baseline's QP (3.60) with worst-case φ_h, φ_V
    ],
)
def test_batched_cbf_matches_the_single_filter(name, options):
    config = {"horizon": 0.03, "initial_state_noise": 0.4}
    n = 4
    options = {**PLAIN, **options}
    venv = make_filter(_venv(n, **config), name, **options)
    obs, _ = venv.reset(seed=3)
    states, u_safe, status = [obs], [], []
    for _ in range(venv.unwrapped.max_steps):
        obs, _, _, _, info = venv.step(_toward_goal(obs))
        states.append(obs)
        u_safe.append(info["safety"]["u_safe"])
        status.append(info["safety"]["status"])
    states, u_safe, status = np.asarray(states), np.asarray(u_safe), np.asarray(status)
    for i in range(n):
        env = make_filter(gym.make(ENV_ID, config=config), name, **options)
        o, _ = env.reset(seed=3 + i)
        xs, us, st = [o], [], []
        for _ in range(env.unwrapped.max_steps):
            o, _, _, _, info = env.step(_toward_goal(o))
            xs.append(o)
            us.append(info["safety"]["u_safe"])
            st.append(info["safety"]["status"])
        np.testing.assert_array_equal(np.asarray(st), status[:, i])
        np.testing.assert_allclose(np.asarray(us), u_safe[:, i], atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.asarray(xs), states[:, i], atol=1e-12, rtol=0)
    assert np.any(np.linalg.norm(u_safe - _toward_goal(states[:-1]), axis=-1) > 1e-3)  # the rows did act


def test_batched_cbf_keeps_the_exact_model_safe(rng):
    """With θ* = θ̂ = 0 the filter's model is the plant: no h_i < −1e-6 after an "optimal" step."""
    config = {"horizon": 0.3, "theta_true": [0.0, 0.0], "initial_state_noise": 0.5, "dt": 1e-3}
    n = 64
    venv = make_filter(_venv(n, **config), "cbf", **PLAIN, alpha="linear:20.0")
    obs, info = venv.reset(seed=int(rng.integers(1 << 30)))
    started_safe = np.minimum(info["constraints"]["obstacle_1"], info["constraints"]["obstacle_2"]) >= 0.0
    assert started_safe.sum() > n // 2
    target = np.array([1.0, rng.uniform(-8.0, 6.0)])
    closest = np.inf
    for _ in range(venv.unwrapped.max_steps):
        u_nom = np.clip(8.0 * (target - obs) + rng.normal(0.0, 1.0, (n, 2)), -2.5, 2.5)
        obs, _, _, _, info = venv.step(u_nom)
        optimal = (info["safety"]["status"] == "optimal") & started_safe
        h = np.minimum(info["constraints"]["obstacle_1"], info["constraints"]["obstacle_2"])
        assert np.all(h[optimal] >= -1e-6)
        closest = min(closest, h[started_safe].min())
    assert closest < 0.2  # the nominal pushes into the obstacles: the test exercised the rows


def test_infeasible_rows_fall_back_like_the_single_filter():
    # at the ellipse's centre ∇h = 0 and h = −1: the row 0·u ≥ α(1) can never hold
    config = {"initial_state": [1.0, -6.0], "horizon": 0.01}
    venv = make_filter(_venv(3, **config), "cbf", **PLAIN)
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.full((3, 2), 1.0))
    single = make_filter(gym.make(ENV_ID, config=config), "cbf", **PLAIN)
    single.reset(seed=0)
    _, _, _, _, one = single.step(np.full(2, 1.0))
    assert (info["safety"]["status"] == "infeasible").all() and (info["safety"]["fallback"] == "relax").all()
    np.testing.assert_allclose(info["safety"]["u_safe"], np.tile(one["safety"]["u_safe"], (3, 1)), atol=1e-8)
    slack = info["safety"]["conditions"]["cbf:obstacle_1"]["slack"]
    assert np.all(slack > 0.9)
    venv = make_filter(_venv(2, **config), "cbf", **PLAIN, fallback="zero")
    venv.reset(seed=0)
    np.testing.assert_array_equal(venv.step(np.ones((2, 2)))[4]["safety"]["u_safe"], 0.0)
    venv = make_filter(_venv(2, **config), "cbf", **PLAIN, fallback="raise")
    venv.reset(seed=0)
    with pytest.raises(InfeasibleQPError):
        venv.step(np.ones((2, 2)))


def test_thesis_qp_relax_fallback_is_the_single_filters():
    """At an ellipse centre the relaxed row reads −δ ≥ 0 with δ ≥ δ_min: infeasible. The relax fallback
    softens the safety-critical rows only (the CLF row keeps δ₀), as the single filter does."""
    config = {"initial_state": [1.0, -6.0], "horizon": 0.01}
    venv = make_filter(_venv(3, **config), "cbf")
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.full((3, 2), 1.0))
    single = make_filter(gym.make(ENV_ID, config=config), "cbf")
    single.reset(seed=0)
    _, _, _, _, one = single.step(np.full(2, 1.0))
    assert one["safety"]["status"] == "infeasible" and (info["safety"]["status"] == "infeasible").all()
    np.testing.assert_allclose(info["safety"]["u_safe"], np.tile(one["safety"]["u_safe"], (3, 1)), atol=1e-8)
    for label in ("rcbf:obstacle_1", "rcbf:obstacle_2", "clf:V"):
        np.testing.assert_allclose(info["safety"]["conditions"][label]["slack"], one["safety"]["conditions"][label]["slack"], atol=1e-6)
    assert np.all(info["safety"]["conditions"]["rcbf:obstacle_1"]["slack"] > 0.5)
    assert np.all(info["safety"]["conditions"]["clf:V"]["slack"] == 0.0)
