"""``make_filter(vector_env, "none")``: the batched ``none`` filter (u = clip(u_nom) per sub-env, no rows)
on every native vector env is bit for bit Gymnasium's SyncVectorEnv of single envs behind the single
``none`` filter, for the same seeds and actions, across autoresets."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.errors import ConfigError, InvalidActionError
from wrappers import make_filter
from wrappers.vector_filter import VectorSafetyFilter

N = 4
#: the single filter's per-step diagnostics that the batched one reports too (solve_time_s is a timing)
SAFETY_KEYS = ("u_nominal", "u_safe", "intervened", "status", "fallback")

#: the env's own entries that numpy's hypot computes to one ulp of math.hypot's (the vector envs' own
#: property, docs/scale.md and tests/test_vector_envs.py; the filter adds no difference)
ULP_KEYS = {
    "safe_envs/ShootTheGap-v0": ("reward",),
    "safe_envs/DoubleIntegratorLemniscate-v0": ("reward", "tracking_error"),
}

#: (env id, env kwargs, scale of the random actions relative to the action bound); each case runs two
#: episodes and three steps (autoresets between), and its actions leave the box so the clip acts
CASES = [
    ("safe_envs/ShootTheGap-v0", {"config": {"horizon": 0.002}}, 3.0),
    ("safe_envs/ShootTheGap-v0", {"config": {"horizon": 0.002, "initial_state_noise": 0.3, "integrator": "rk4"}, "normalize_actions": True}, 1.5),
    ("safe_envs/StochasticRobot-v0", {"config": {"dt": 0.01, "horizon": 0.1}}, 2.0),
    ("safe_envs/StochasticRobot-v0", {"config": {"dt": 0.01, "horizon": 0.1}, "normalize_actions": True}, 1.5),
    ("safe_envs/PotentialWell-v0", {"config": {"dt": 0.05, "horizon": 2.0}}, 3.0),
    ("safe_envs/PotentialWell-v0", {"config": {"dt": 0.05, "horizon": 2.0, "integrator": "rk4", "divergence_limit": 3.0}}, 1.2),
    ("safe_envs/DoubleIntegratorLemniscate-v0", {"config": {"horizon": 0.02}}, 2.0),
    ("safe_envs/DoubleIntegratorLemniscate-v0", {"config": {"horizon": 0.02, "integrator": "rk4", "measurement_noise": {"state_std": 0.1, "rate_std": 0.2}}}, 2.0),
]


def _floats(value):
    """An info entry as floats (a sync vector env keeps the single env's lists in an object array)."""
    value = np.asarray(value)
    return np.array(value.tolist(), dtype=float) if value.dtype == object else value.astype(float)


def _assert_equal(a, b, key, env_id):
    if key in ULP_KEYS.get(env_id, ()):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0, err_msg=key)
    else:
        np.testing.assert_array_equal(a, b, err_msg=key)


def _assert_env_infos_equal(ia, ib, env_id):
    """The env's own info keys, bit for bit but for :data:`ULP_KEYS` (both vector envs report every key for
    every sub-env)."""
    for key in ib:
        if key.startswith("_") or key in ("safety", "safety_episode"):
            continue
        if isinstance(ib[key], dict):  # the constraint values
            assert ia[key].keys() == ib[key].keys(), key
            for name in ib[key]:
                np.testing.assert_array_equal(ia[key][name], ib[key][name], err_msg=f"{key}.{name}")
        else:
            _assert_equal(_floats(ia[key]), _floats(ib[key]), key, env_id)


def _stepped(sync_info) -> np.ndarray:
    """The sub-envs whose single filter stepped (a sync vector env leaves out the key when none did)."""
    return sync_info.get("_safety", np.zeros(N, dtype=bool))


def _assert_safety_equal(batched, sync, u_nom_box):
    """info["safety"]: where the sync env's single filter stepped (its mask), every shared key equal; the
    sub-envs it reset instead report "autoreset" with the clipped nominal and no intervention."""
    sa = batched["safety"]
    assert sa["conditions"] == {} and sa["solve_time_s"] is not None
    stepped = _stepped(sync)
    if stepped.any():
        sb = sync["safety"]
        assert sb["conditions"] == {}
        for key in SAFETY_KEYS:
            a, b = np.asarray(sa[key]), np.asarray(sb[key])
            if a.dtype.kind == "f":
                np.testing.assert_array_equal(a[stepped], _floats(b[stepped]), err_msg=key)
            else:
                assert a[stepped].tolist() == b[stepped].tolist(), key
    resetting = ~stepped
    assert np.all(sa["status"][resetting] == "autoreset")
    assert not np.any(sa["intervened"][resetting]) and all(f is None for f in sa["fallback"][resetting])
    np.testing.assert_array_equal(sa["u_safe"][resetting], u_nom_box[resetting])


def _assert_episode_totals_equal(ia, ib):
    assert ("safety_episode" in ia) == ("safety_episode" in ib)
    if "safety_episode" not in ib:
        return
    ended = ib["_safety_episode"]
    np.testing.assert_array_equal(ia["_safety_episode"], ended)
    totals = {key: value for key, value in ib["safety_episode"].items() if not key.startswith("_")}
    assert ia["safety_episode"].keys() == totals.keys()
    for key, value in totals.items():
        np.testing.assert_array_equal(ia["safety_episode"][key][ended], _floats(value[ended]), err_msg=key)


@pytest.mark.parametrize("env_id,kwargs,scale", CASES)
def test_batched_none_is_single_none_filters_bit_for_bit(env_id, kwargs, scale, rng):
    venv = make_filter(gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", **kwargs), "none")
    sync = gym.make_vec(env_id, num_envs=N, vectorization_mode="sync", wrappers=[lambda env: make_filter(env, "none")], **kwargs)
    assert isinstance(venv, VectorSafetyFilter) and venv.conditions == () and venv.labels == ()
    base = venv.unwrapped
    lo, hi = base.template.safety_spec.input_bounds.lower, base.template.safety_spec.input_bounds.upper
    a, ia = venv.reset(seed=11)
    b, ib = sync.reset(seed=11)
    np.testing.assert_array_equal(a, b)
    bound = venv.single_action_space.high
    ended = clipped = autoresets = 0
    steps = 2 * base.max_steps + 3
    for _ in range(steps):
        actions = rng.uniform(-scale, scale, (N, bound.size)) * bound
        pending = base.pending_reset.copy()
        u_nom_box = np.minimum(np.maximum(base.action_to_control(actions), lo), hi)
        a, ra, ta, tra, ia = venv.step(actions)
        b, rb, tb, trb, ib = sync.step(actions)
        np.testing.assert_array_equal(a, b)
        _assert_equal(ra, rb, "reward", env_id)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(tra, trb)
        np.testing.assert_array_equal(pending, ~_stepped(ib))  # the sync env reset exactly these sub-envs
        _assert_env_infos_equal(ia, ib, env_id)
        _assert_safety_equal(ia, ib, u_nom_box)
        _assert_episode_totals_equal(ia, ib)
        ended += int((ta | tra).sum())
        autoresets += int(pending.sum())
        clipped += int(np.sum(np.any(ia["safety"]["u_safe"] != ia["safety"]["u_nominal"], axis=-1) & ~pending))
    # the run proves something only if sub-envs ended, were reset by the next step, and the clip acted
    assert ended >= N and autoresets >= N and clipped >= steps // 4


def test_potential_well_sub_envs_fall_into_a_well_and_the_batched_none_still_matches(rng):
    """Two sub-envs pushed at full input into the wells terminate (diverged) and autoreset: the model is
    never evaluated there (no overflow warning under -W error) and the outputs still match."""
    env_id, config = "safe_envs/PotentialWell-v0", {"dt": 0.05, "horizon": 2.0}
    venv = make_filter(gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", config=config), "none")
    sync = gym.make_vec(env_id, num_envs=N, vectorization_mode="sync", config=config, wrappers=[lambda env: make_filter(env, "none")])
    venv.reset(seed=3)
    sync.reset(seed=3)
    terminated = 0
    for _ in range(2 * venv.unwrapped.max_steps + 3):
        actions = rng.uniform(-1.0, 1.0, (N, 1))
        actions[:2] = [[5.0], [-5.0]]  # clipped to ±1: enough to fall over a well
        a, ra, ta, tra, ia = venv.step(actions)
        b, rb, tb, trb, ib = sync.step(actions)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(tra, trb)
        _assert_safety_equal(ia, ib, np.clip(actions, -1.0, 1.0))
        _assert_episode_totals_equal(ia, ib)
        terminated += int(ta.sum())
    assert terminated >= 2


def test_batched_none_rejects_bad_actions():
    venv = make_filter(gym.make_vec("safe_envs/StochasticRobot-v0", num_envs=3, vectorization_mode="vector_entry_point"), "none")
    venv.reset(seed=0)
    bad = np.zeros((3, 2))
    bad[1, 0] = np.nan
    with pytest.raises(InvalidActionError, match="finite"):
        venv.step(bad)
    with pytest.raises(InvalidActionError):
        venv.step(np.zeros((2, 2)))  # one sub-env short
    with pytest.raises(InvalidActionError):
        venv.step(np.zeros(6))


def test_batched_none_qp_options():
    """Diagonal weights do not change a box projection (the single none clips too); ``record_timing=False``
    gives None timings; an option the batched filter cannot honour is refused by name."""
    make = lambda: gym.make_vec("safe_envs/PotentialWell-v0", num_envs=2, vectorization_mode="vector_entry_point")
    filtered = make_filter(make(), "none", record_timing=False, control_weights=[4.0])
    filtered.reset(seed=0)
    safety = filtered.step(np.array([[3.0], [-0.5]]))[4]["safety"]
    assert safety["solve_time_s"] is None
    np.testing.assert_array_equal(safety["u_safe"], [[1.0], [-0.5]])
    with pytest.raises(ConfigError, match="free_controls"):
        make_filter(make(), "none", free_controls=[0])
    with pytest.raises(ConfigError, match="fallback"):
        make_filter(make(), "none", fallback="hold")
