"""Pins the finding of docs/consolidated.md §Sensitivity to round-off: on the potential well (§6.4.1.1) the
``c-cbf`` closed loop with the thesis's gains amplifies a 10⁻¹⁵ perturbation of w to O(10⁻²) at the author's
Δt = 10⁻² (P·Δt = 1: the forward-Euler step of ẇ (6.35) leaves the viability set 𝒲 (6.40) on the first step),
and contracts it at Δt = 10⁻³ (b_{2c+1} < 0 and every QP feasible throughout); and Remark 6.2's correction of
w(0) is discontinuous at the thesis's x(0) = 0, where sup_u q·u = |q|ū of (6.40) sits at its kink q = 0."""

import numpy as np
import pytest

from agents.registry import make_agent
from safe_envs.app.studies.consolidated_runs import make_filtered

ENV_ID = "safe_envs/PotentialWell-v0"


def _condition(env):
    while not hasattr(env, "conditions"):
        env = env.env
    return env.conditions[0]


def _loop(dt: float, horizon: float, nudge: bool):
    """The study's loop (the scenario's nominal, γ = 0.1, θ = 0); ``nudge``: w × (1 + 10⁻¹⁵) after the first
    step. Returns (w per step, x per step, b_{2c+1} per step, statuses)."""
    env = make_filtered(ENV_ID, {"dt": dt, "horizon": horizon}, "c-cbf", {"alpha": "cubic:0.1"})
    cond, base = _condition(env), env.unwrapped
    agent = make_agent(None, env)
    env.reset(seed=0)
    ws, xs, bs, statuses = [], [], [], []
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.asarray(agent.act(base.state, base.t), dtype=float))
        done = terminated or truncated
        if nudge and not ws:
            cond.w = cond.w * (1.0 + 1e-15)
        ws.append(cond.w.copy())
        xs.append(float(base.state[0]))
        bs.append(info["safety"]["consolidated"]["b_viability"])
        statuses.append(info["safety"]["status"])
    return np.asarray(ws), np.asarray(xs), np.asarray(bs), statuses


def _separation(dt: float, horizon: float):
    w0, x0, b, statuses = _loop(dt, horizon, nudge=False)
    w1, x1, _, _ = _loop(dt, horizon, nudge=True)
    d = np.maximum(np.max(np.abs(w0 - w1), axis=1), np.abs(x0 - x1))
    return d, b, statuses


def test_a_round_off_perturbation_explodes_at_the_authors_time_step():
    d, b, statuses = _separation(1e-2, 0.4)
    assert 0.0 < d[0] < 1e-14  # the nudge itself
    assert d.max() > 1e-6  # amplified by more than 10⁸ within 0.4 s
    # b_{2c+1} of each step's row, at the step's start: inside 𝒲 at t = 0, outside after one full Newton step
    assert b[0] < 0.0 < b[1]
    assert any(s != "optimal" for s in statuses)


def test_a_round_off_perturbation_contracts_at_a_tenth_of_it():
    d, b, statuses = _separation(1e-3, 0.4)
    assert 0.0 < d[0] < 1e-13
    assert d.max() <= 10.0 * d[0]
    assert np.all(b < 0.0)  # Theorem 6.3's premise held at every step
    assert all(s == "optimal" for s in statuses)


@pytest.mark.parametrize("x0", [1e-15, -1e-15])
def test_remark_6_2_correction_is_discontinuous_at_the_symmetric_start(x0):
    """At x(0) = 0 with equal weights q = 0, the maximizing vertex of sup q·u is undefined (our subgradient 0),
    and the corrected w(0) lands far from where any x(0) ≠ 0 sends it."""
    weights = {}
    for start in (0.0, x0):
        env = make_filtered(ENV_ID, {"initial_state": start}, "c-cbf", {})
        env.reset(seed=0)
        weights[start] = _condition(env).w.copy()
    assert weights[0.0][0] == weights[0.0][1]
    assert abs(weights[x0][0] - weights[x0][1]) > 0.1
    assert np.max(np.abs(weights[x0] - weights[0.0])) > 1.0
