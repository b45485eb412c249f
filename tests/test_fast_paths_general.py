"""The float step of the filters that used to run the general path only — c-cbf, ho-cbf and the Koopman
filters — equals the general path (``compile_step=False``) bit for bit.

Their rows are the general path's own numpy rows handed to the float step as lists
(``float_rows``), so equality is exact: the same actions, the same ``info["safety"]`` (with the
conditions' own reports) and the same closed-loop states, on steps whose QP is solved and on steps
it is not (the float step then hands the failed solve to the general path's fallback, which must
find the same rows without computing them again).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from agents.registry import make_agent
from wrappers import make_filter
from wrappers.cbf import high_order
from wrappers.cbf.consolidated import ConsolidatedCBF
from wrappers.cbf.high_order import BreedenHighOrderCBF
from wrappers.cbf.koopman import KoopmanCBF
from wrappers.filter import find_filter

#: a small C bound of (4.47), so that ξ(t) (4.43) leaves the robust rows feasible on some steps
_SMALL_C = {"estimator_options": {"disturbance_bound": 0.01}}

#: (env, filter, options): every env the path table lists for these filters, and their row options
CASES = [
    ("PotentialWell-v0", "c-cbf", {}),
    ("PotentialWell-v0", "c-cbf", {"alpha_multiplier": {"target": 1.0, "weight": 1.0, "max": 100.0}}),
    ("PotentialWell-v0", "c-cbf", {"row_scaling": "viability"}),
    ("BicycleReachAvoid-v0", "c-cbf", {}),
    ("DoubleIntegratorLemniscate-v0", "c-cbf", {}),
    ("Warehouse-v0", "c-cbf", {}),
    ("Intersection-v0", "ho-cbf", {}),
    ("BicycleReachAvoid-v0", "ho-cbf", {}),
    ("DoubleIntegratorLemniscate-v0", "ho-cbf", {"level": 2}),
    ("PotentialWell-v0", "koopman-robust", _SMALL_C),
    ("PotentialWell-v0", "koopman-robust-adaptive", _SMALL_C),
    ("PotentialWell-v0", "koopman-naive", {}),
    ("PotentialWell-v0", "dd-km", {}),
    ("PotentialWell-v0", "dd-kg", {}),
    ("Warehouse-v0", "koopman-robust", _SMALL_C),
    ("Warehouse-v0", "dd-km", {}),
    ("DoubleIntegratorLemniscate-v0", "koopman-robust-adaptive", _SMALL_C),
    ("DoubleIntegratorLemniscate-v0", "dd-kg", {}),
]
IDS = [f"{e}-{f}-{i}" for i, (e, f, _) in enumerate(CASES)]


def _pair(env_id: str, name: str, options: dict):
    """(float-step env, general-path env), both filtered, on two identical envs."""
    return [
        make_filter(gym.make(f"safe_envs/{env_id}", disable_env_checker=True), name, record_timing=False, compile_step=fast, **options)
        for fast in (True, False)
    ]


def _count_answers(filt) -> dict:
    """Count what the float step returns: an answer, a failed solve handed to the general path, None."""
    counts = {"answered": 0, "handed": 0, "declined": 0}
    step = filt.float_step.step

    def counting(t, x, u):
        out = step(t, x, u)
        counts["answered" if isinstance(out, tuple) else "declined" if out is None else "handed"] += 1
        return out

    filt.float_step.step = counting
    return counts


def _bounded_box(env):
    lo, hi = env.action_space.low, env.action_space.high
    return np.maximum(lo, -10.0), np.minimum(hi, 10.0)


@pytest.mark.parametrize("env_id,name,options", CASES, ids=IDS)
def test_closed_loop_and_recorded_states_equal_the_general_path(env_id, name, options):
    fast_env, general_env = _pair(env_id, name, options)
    fast, general = find_filter(fast_env), find_filter(general_env)
    assert fast.float_step is not None and fast.compiled_step is None
    assert general.float_step is None and general.compiled_step is None
    counts = _count_answers(fast)
    rng = np.random.default_rng(11)
    lo, hi = _bounded_box(fast_env)
    fast_env.reset(seed=3)
    general_env.reset(seed=3)
    recorded, statuses = [], set()
    for _ in range(80):
        a = rng.uniform(lo, hi)
        out_f, out_g = fast_env.step(a), general_env.step(a)
        assert fast.target.state.tobytes() == general.target.state.tobytes()
        assert repr(out_f[4]["safety"]) == repr(out_g[4]["safety"])  # every float, the reports included
        statuses.add(out_f[4]["safety"]["status"])
        recorded.append((general.target.t, general.target.state.copy()))
        if out_f[2] or out_f[3]:
            break
    # around the recorded states, with larger nominal inputs and growing perturbations until some QPs
    # are infeasible (every case finds some within these scales)
    for scale in (1.0, 3.0, 10.0):
        for t, x in recorded[::2]:
            xp, u = _perturbed(rng, x, scale, lo, hi)
            u_f, d_f = fast.filter(t, xp, u)
            u_g, d_g = general.filter(t, xp, u)
            assert u_f.tobytes() == u_g.tobytes()
            assert repr(d_f) == repr(d_g)
            statuses.add(d_f["status"])
        if counts["handed"]:
            break
    assert counts["answered"] > 0, "the float step never answered: the case does not test it"
    assert counts["handed"] > 0 and statuses - {"optimal"}, "no unsolved QP: the fallback hand-over is not tested"
    assert counts["declined"] == 0 or "error" in statuses


def _perturbed(rng, x: np.ndarray, scale: float, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A state around x and a nominal input up to 3·scale times the (bounded) action box."""
    return x + scale * rng.normal(0.0, 1.0, x.shape) * (0.5 + np.abs(x)), 3.0 * scale * rng.uniform(lo, hi)


#: per filter, the expensive call its rows make once per step: (where it is, the attribute)
_ROW_WORK = {
    "c-cbf": lambda filt: [(c.adaptation, "rates") for c in filt.conditions if isinstance(c, ConsolidatedCBF)],
    "ho-cbf": lambda filt: [(high_order.ConstituentJet, "evaluate")] if any(isinstance(c, BreedenHighOrderCBF) for c in filt.conditions) else [],
    "koopman-robust": lambda filt: [(c.estimator, "disturbance") for c in filt.conditions if isinstance(c, KoopmanCBF)],
}


@pytest.mark.parametrize(
    "env_id,name,options",
    [("Warehouse-v0", "c-cbf", {}), ("PotentialWell-v0", "c-cbf", {}), ("BicycleReachAvoid-v0", "ho-cbf", {}), ("Warehouse-v0", "koopman-robust", _SMALL_C)],
)
def test_a_failed_float_solve_does_not_compute_the_rows_again(env_id, name, options, monkeypatch):
    """The general path, applying the fallback after a failed float solve, reuses the step's rows
    (StepRows) instead of computing them again: for c-cbf a second run of the weight law would also
    change later steps (the QP law (6.25) warm-starts its own solver)."""
    fast_env, _ = _pair(env_id, name, options)
    fast = find_filter(fast_env)
    calls = [0]
    targets = _ROW_WORK[name](fast)
    assert targets
    for owner, attr in targets:
        work = getattr(owner, attr)

        def counting(*args, work=work):
            calls[0] += 1
            return work(*args)

        monkeypatch.setattr(owner, attr, counting)
    counts = _count_answers(fast)
    rng = np.random.default_rng(5)
    lo, hi = _bounded_box(fast_env)
    fast_env.reset(seed=3)
    calls[0] = 0  # reset() may evaluate the law for the initial weights (Remark 6.2)
    steps = 0
    for _ in range(20):
        out = fast_env.step(rng.uniform(lo, hi))
        steps += 1
        if out[2] or out[3]:
            break
    assert calls[0] == steps * len(targets)
    # states around the last one (no observe in between): every filter call computes the rows once,
    # whether the float step solved the QP or handed it to the general path's fallback
    t, x = fast.target.t, fast.target.state.copy()
    filter_calls = 0
    for scale in (1.0, 3.0, 10.0):
        for _ in range(30):
            fast.filter(t, *_perturbed(rng, x, scale, lo, hi))
            filter_calls += 1
        if counts["handed"]:
            break
    assert counts["handed"] > 0
    assert calls[0] == (steps + filter_calls) * len(targets)
    # asked again at the same step, nothing is computed again
    before = calls[0]
    u = np.zeros(fast_env.action_space.shape)
    fast.filter(t, x, u)
    fast.filter(t, x, u)
    assert calls[0] == before + len(targets)


@pytest.mark.parametrize("name,options", [("c-cbf", {}), ("koopman-robust", _SMALL_C)])
def test_pettingzoo_warehouse_per_agent_float_steps_equal_the_general_path(name, options):
    """On the PettingZoo view each robot's filter takes the float step; the scene evolves as with
    ``compile_step=False``, bit for bit."""
    from safe_envs.scenarios.warehouse_parallel import parallel_env

    pzs = [make_filter(parallel_env(randomize=True), name, record_timing=False, compile_step=fast, **options) for fast in (True, False)]
    assert all(f.float_step is not None for f in pzs[0].filters.values())
    assert all(f.float_step is None for f in pzs[1].filters.values())
    for pz in pzs:
        pz.reset(seed=4)
    scene = pzs[1].env.scene
    policy = make_agent(None, scene)
    for _ in range(40):
        u = policy.act(scene.state, scene.t)
        actions = {a: u[2 * i : 2 * i + 2] for i, a in enumerate(scene.robot_names)}
        infos = [pz.step(actions)[4] for pz in pzs]
        assert pzs[0].env.scene.state.tobytes() == scene.state.tobytes()
        assert repr({a: i["safety"] for a, i in infos[0].items()}) == repr({a: i["safety"] for a, i in infos[1].items()})
