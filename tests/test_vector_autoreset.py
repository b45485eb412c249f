"""The batched filter on sub-envs pending autoreset (wrappers/vector_filter.py, *Sub-envs pending autoreset*).

On PotentialWell (6.54) sub-env 0 starts at x = 9 (inside the divergence limit 10, far outside the safe set
|x| ≤ 2): one Euler step takes it to ≈ 9·10⁸, where it terminates, and f(x) = x(e^{kx²} − 1) overflows
there. The next step Gymnasium resets it and ignores its action; the filter must not evaluate the model at
that state (numpy's overflow warning is an error here) and must leave the other sub-envs bit for bit as in
a run where sub-env 0 never diverged.
"""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from wrappers import make_filter
from wrappers.vector_filter import VectorSafetyFilter

PW = "safe_envs/PotentialWell-v0"
CONFIG = {"horizon": 0.5}  # 50 steps: the long-run sub-envs truncate at the end
FAR_OUT = 9.0


def _nominal(obs, k):
    """Sub-envs 1, 2 swept past the limits ±2 (the rows bind); sub-env 0's action does not matter."""
    target = np.array([0.0, 3.0 * np.sin(0.2 * k), -3.0 * np.cos(0.15 * k)])
    return np.clip(6.0 * (target - obs[:, 0]), -1.0, 1.0)[:, None]


def _run(name, options, start0, steps=30):
    """Every step's (obs, reward, terminated, info["safety"]) of 3 sub-envs, sub-env 0 started at start0."""
    env = make_filter(gym.make_vec(PW, num_envs=3, vectorization_mode="vector_entry_point", config=CONFIG), name, **options)
    assert isinstance(env, VectorSafetyFilter)
    obs, _ = env.reset(seed=3)
    obs, _ = env.reset(options={"reset_mask": np.array([True, False, False]), "initial_state": start0})
    out = []
    for k in range(steps):
        obs, reward, terminated, _, info = env.step(_nominal(obs, k))
        out.append((obs.copy(), reward.copy(), terminated.copy(), info["safety"]))
    return env, out


def _nan_if_none(values):
    return np.full(3, np.nan) if values is None else values


def _same(a, b, msg):
    np.testing.assert_array_equal(a, b, err_msg=msg)


CASES = [
    ("cbf", {}),  # the hard rows (2.4) on h₁, h₂: two rows, the batched enumeration
    ("cbf", {"fallback": "zero"}),
    ("cbf", {"constraints": ["h1"]}),  # one row: the closed form
    ("koopman-naive", {}),  # batched estimators that read the stand-in state
]


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("name,options", CASES)
def test_pending_autoreset_sub_env_is_skipped(name, options):
    env, far = _run(name, options, FAR_OUT)
    _, near = _run(name, options, 0.0)
    ended = [k for k, (_, _, term, _) in enumerate(far) if term[0]]
    assert ended and ended[0] == 0, "sub-env 0 should fall into the well on the first step"
    k = ended[0]
    # the test proves something: the model overflows at the state sub-env 0 ended in
    x_end = far[k][0][0:1]
    with np.errstate(over="raise"), pytest.raises(FloatingPointError):
        env.spec_.model.f(x_end)
    pending = far[k + 1][3]
    assert pending["status"][0] == "autoreset" and pending["fallback"][0] is None
    assert not pending["intervened"][0]
    np.testing.assert_array_equal(pending["u_safe"][0], np.clip(pending["u_nominal"][0], -1.0, 1.0))
    for label, entry in pending["conditions"].items():
        assert np.isnan(entry["value"][0]) and np.isnan(entry["residual"][0]), label
    for other in (far[j][3] for j in range(len(far)) if j != k + 1):
        assert "autoreset" not in set(other["status"].tolist())
    # sub-envs 1 and 2 bit for bit as in the run where sub-env 0 never diverged
    for j, ((o_f, r_f, t_f, s_f), (o_n, r_n, t_n, s_n)) in enumerate(zip(far, near)):
        live = slice(1, 3)
        _same(o_f[live], o_n[live], f"obs step {j}")
        _same(r_f[live], r_n[live], f"reward step {j}")
        _same(t_f[live], t_n[live], f"terminated step {j}")
        for key in ("u_nominal", "u_safe", "intervened", "status", "fallback"):
            _same(np.asarray(s_f[key])[live], np.asarray(s_n[key])[live], f"{key} step {j}")
        for label in s_f["conditions"]:
            for part in ("value", "residual", "slack"):
                # slack is None on a step where no sub-env needed the fallback, else NaN for those that did not
                a, b = (_nan_if_none(s[label][part]) for s in (s_f["conditions"], s_n["conditions"]))
                _same(a[live], b[live], f"{label} {part} step {j}")
    statuses = {str(s) for _, _, _, safety in near for s in safety["status"][1:]}
    assert "optimal" in statuses  # the live sub-envs' QPs were solved


@pytest.mark.filterwarnings("error")
def test_raise_fallback_ignores_a_pending_sub_env():
    """With fallback "raise", an infeasible QP raises — but not for a sub-env whose action is ignored: its QP
    is not solved. Sub-env 0 starts at x = 9 where h₁ < 0 cannot be repaired by |u| ≤ 1; the filter raises
    there on the first step only if that sub-env is live."""
    from wrappers.fallback import InfeasibleQPError

    env = make_filter(gym.make_vec(PW, num_envs=3, vectorization_mode="vector_entry_point", config=CONFIG), "cbf", fallback="raise")
    obs, _ = env.reset(seed=3)
    obs, _ = env.reset(options={"reset_mask": np.array([True, False, False]), "initial_state": FAR_OUT})
    with pytest.raises(InfeasibleQPError):
        env.step(np.zeros((3, 1)))
    # the same start, but sub-env 0 already ended: its pending step is skipped and the live ones are solved
    env.base.pending_reset[:] = [True, False, False]
    _, _, _, _, info = env.step(np.zeros((3, 1)))
    assert info["safety"]["status"].tolist() == ["autoreset", "optimal", "optimal"]
