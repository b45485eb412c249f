"""Running a policy (optionally behind a safety filter) for one episode and recording it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    """Arrays over the steps of one episode (row k is the step from t[k] to t[k] + dt)."""

    t: np.ndarray  # (K + 1,) times, including the initial one
    states: np.ndarray  # (K + 1, n)
    u_nominal: np.ndarray  # (K, m)
    u_applied: np.ndarray  # (K, m)
    constraints: dict[str, np.ndarray]  # name → (K + 1,) values, including the initial state
    rewards: np.ndarray  # (K,)
    costs: np.ndarray  # (K,)
    status: list[str]  # (K,) filter QP status ("optimal" without a filter)
    intervened: np.ndarray  # (K,) bool
    terminated: bool
    truncated: bool
    infos: list[dict] = field(default_factory=list)  # kept only with keep_infos=True
    task: dict[str, Any] = field(default_factory=dict)  # the env's task_outcome() at the end (goal reached, ...)

    @property
    def length(self) -> int:
        return len(self.rewards)

    @property
    def min_constraint(self) -> float:
        return float(min(np.min(v) for v in self.constraints.values())) if self.constraints else float("nan")

    def summary(self) -> dict[str, Any]:
        return {
            "steps": self.length,
            "return": float(np.sum(self.rewards)),
            "cost_sum": float(np.sum(self.costs)),
            "min_constraint": self.min_constraint,
            "min_by_constraint": {k: float(np.min(v)) for k, v in self.constraints.items()},
            "interventions": int(np.sum(self.intervened)),
            "infeasible_steps": int(sum(s != "optimal" for s in self.status)),
            "terminated": self.terminated,
            "truncated": self.truncated,
            "task": dict(self.task),
        }


def run_episode(env, policy, seed: int | None = None, options: dict | None = None, keep_infos: bool = False) -> Episode:
    """Roll out ``policy`` on ``env`` (a safe-envs env, possibly wrapped by a SafetyFilter)."""
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    names = list(info["constraints"])
    ts, xs = [base.t], [base.state]
    hs = {k: [info["constraints"][k]] for k in names}
    u_nom, u_app, rewards, costs, status, intervened, infos = [], [], [], [], [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        u = np.asarray(policy.act(obs if policy.uses_observation else base.state, base.t), dtype=float)
        action = u if policy.uses_observation else base.control_to_action(u)
        obs, reward, terminated, truncated, info = env.step(action)
        safety = info.get("safety")
        u_nom.append(safety["u_nominal"] if safety else base.action_to_control(action))
        u_app.append(safety["u_safe"] if safety else base.action_to_control(action))
        status.append(safety["status"] if safety else "optimal")
        intervened.append(bool(safety["intervened"]) if safety else False)
        rewards.append(reward)
        costs.append(info["cost"])
        ts.append(base.t)
        xs.append(base.state)
        for k in names:
            hs[k].append(info["constraints"][k])
        if keep_infos:
            infos.append(info)
    return Episode(
        t=np.asarray(ts),
        states=np.asarray(xs),
        u_nominal=np.asarray(u_nom),
        u_applied=np.asarray(u_app),
        constraints={k: np.asarray(v) for k, v in hs.items()},
        rewards=np.asarray(rewards),
        costs=np.asarray(costs),
        status=status,
        intervened=np.asarray(intervened, dtype=bool),
        terminated=bool(terminated),
        truncated=bool(truncated),
        infos=infos,
        task=base.task_outcome() if hasattr(base, "task_outcome") else {},
    )
