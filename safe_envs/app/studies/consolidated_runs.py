"""One closed-loop run of a Chapter-6 study (potential well, reach-avoid), recorded step by step.

Shared by :mod:`~safe_envs.app.studies.potential_well` and :mod:`~safe_envs.app.studies.reach_avoid`:
the scenario's nominal agent behind a named filter, recording per step the state, the nominal and
applied controls, every h_i, the QP status and — for the ``c-cbf`` — w, ẇ, H and b_{2c+1} (6.40)
from ``info["safety"]["consolidated"]``. A run stops early when the state leaves ``abort_box``
(a state the plant cannot return from, e.g. past a potential well) or turns non-finite.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def make_filtered(env_id: str, env_options: dict, filter_name: str, filter_options: dict):
    import safe_envs  # noqa: F401  (registers ids in worker processes)
    from wrappers.registry import make_filter

    env = gym.make(env_id, disable_env_checker=True, **env_options)
    return make_filter(env, filter_name, record_timing=False, **filter_options)


def record_run(env, seed: int, abort_box: float | None = None, options: dict | None = None) -> dict[str, Any]:
    """Arrays over the steps (index 0 = the initial state for t, x, h; controls per step)."""
    from agents.registry import make_agent

    base = env.unwrapped
    agent = make_agent(None, env)
    _, info = env.reset(seed=seed, options=options)
    names = list(info["constraints"])
    t, x, h = [base.t], [base.state], [[info["constraints"][n] for n in names]]
    u_nom, u, status, w, w_dot, H, b, goal = [], [], [], [], [], [], [], []
    aborted = None
    done = False
    while not done:
        action = np.asarray(agent.act(base.state, base.t), dtype=float)
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        s = info["safety"]
        t.append(base.t)
        x.append(base.state)
        h.append([info["constraints"][n] for n in names])
        u_nom.append(s["u_nominal"])
        u.append(s["u_safe"])
        status.append(s["status"])
        goal.append(bool(info.get("goal_reached", False)))
        c = s.get("consolidated")
        if c is not None:
            w.append(c["w"])
            w_dot.append(c["w_dot"])
            H.append(c["H"])
            b.append(c["b_viability"] if "b_viability" in c else np.nan)
        state = base.state
        if not np.all(np.isfinite(state)) or (abort_box is not None and np.max(np.abs(state)) > abort_box):
            aborted = float(base.t)
            break
    return {
        "names": names,
        "t": np.asarray(t),
        "x": np.asarray(x),
        "h": np.asarray(h),
        "u_nominal": np.asarray(u_nom),
        "u": np.asarray(u),
        "status": status,
        "goal": np.asarray(goal, dtype=bool),
        "w": np.asarray(w),
        "w_dot": np.asarray(w_dot),
        "H": np.asarray(H),
        "b": np.asarray(b),
        "aborted_at": aborted,
    }


def feasibility(run: dict) -> dict[str, Any]:
    """Feasible steps, the first infeasible time and whether every step was optimal."""
    bad = [k for k, s in enumerate(run["status"]) if s != "optimal"]
    return {
        "steps": len(run["status"]),
        "feasible_steps": len(run["status"]) - len(bad),
        "feasible": not bad and run["aborted_at"] is None,
        "first_infeasible_t": float(run["t"][bad[0]]) if bad else None,
    }


def save_run(path, run: dict) -> None:
    np.savez_compressed(path, **{k: v for k, v in run.items() if isinstance(v, np.ndarray)}, names=np.array(run["names"]))
