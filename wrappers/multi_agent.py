"""Decentralized safety filters for PettingZoo ``ParallelEnv``s (thesis (2.7)).

``make_parallel_filter(parallel_env, name, **options)`` (called by ``wrappers.make_filter`` for a
ParallelEnv) plans, for every agent, the named filter on the env's single-agent view
``parallel_env.agent_env(agent)`` — the joint model with only the constraints
that involve the agent, and the agent's own controls as the QP's free controls. Each step, agent
i's QP (2.7) sees its own nominal u_i⁰ and, because the agents do not communicate, the others'
inputs as zero (they sit in the drift); only the ego's L_g terms enter its rows (2.7c). The safe
u_i of every agent is then applied together. ``infos[agent]["safety"]`` every step and
``infos[agent]["safety_episode"]`` on the agent's last step come from :mod:`wrappers.diagnostics`,
as for the single-env filter.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Measurement
from wrappers.diagnostics import EpisodeTotals
from wrappers.filter import SafetyFilter
from wrappers.registry import make_plan


class ParallelSafetyFilter(BaseParallelWrapper):
    """Every agent behind its own SafetyFilter; ``infos[agent]["safety"]`` per agent and step."""

    def __init__(self, env, filters: dict) -> None:
        super().__init__(env)
        self.filters = dict(filters)
        self._views = {a: env.agent_env(a) for a in env.possible_agents}
        self.totals = {a: EpisodeTotals() for a in env.possible_agents}

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        for agent, filt in self.filters.items():
            view = self._views[agent]
            filt.reset_filter(view.t, view.state)
            self.totals[agent].reset()
        return obs, infos

    def step(self, actions):
        safe, diags = {}, {}
        any_view = next(iter(self._views.values()))
        t, x = any_view.t, any_view.state
        m = any_view.safety_spec.model.control_dim
        for agent in self.env.agents:
            view = self._views[agent]
            ctrl = view.control_indices
            u_nom = np.zeros(m)  # the others' inputs are unknown to agent i: predicted zero
            u_nom[ctrl] = np.asarray(actions[agent], dtype=float)
            u, diag = self.filters[agent].filter(t, x, u_nom)
            safe[agent] = u[ctrl]
            diag["u_nominal"], diag["u_safe"] = diag["u_nominal"][ctrl], diag["u_safe"][ctrl]
            diags[agent] = diag
        obs, rewards, terms, truncs, infos = self.env.step(safe)
        for agent, diag in diags.items():
            info = infos.setdefault(agent, {})
            info["safety"] = diag
            totals = self.totals[agent]
            totals.add(diag["intervened"], diag["status"] != "optimal", info.get("cost", 0.0))
            if terms.get(agent, False) or truncs.get(agent, False):
                info["safety_episode"] = totals.snapshot()
        self._observe(t, x, safe, any_view)
        return obs, rewards, terms, truncs, infos

    def _observe(self, t: float, x: np.ndarray, safe: dict, view) -> None:
        """Hand every agent's estimators and stateful conditions what was measured over the step."""
        if not any(f.estimators or f.observers for f in self.filters.values()):
            return
        u = np.zeros(view.safety_spec.model.control_dim)
        for agent, u_i in safe.items():
            u[self._views[agent].control_indices] = u_i
        measurement = Measurement(t=t, x=x, u=u, x_next=view.state, dt=view.dt)
        for filt in self.filters.values():
            for part in filt.estimators:
                part.update(measurement)
            for cond in filt.observers:
                cond.observe(measurement)


def make_parallel_filter(parallel_env, name: str, **options: Any) -> ParallelSafetyFilter:
    """Give every agent of ``parallel_env`` its own decentralized filter ``name`` (see the module docstring)."""
    if not hasattr(parallel_env, "agent_env"):
        raise ConfigError(
            f"decentralized filters need a ParallelEnv exposing agent_env(agent) (its single-agent view); "
            f"{type(parallel_env).__name__} has none"
        )
    filters = {}
    for agent in parallel_env.possible_agents:
        view = parallel_env.agent_env(agent)
        filters[agent] = SafetyFilter(view, make_plan(view, name, **options))
    return ParallelSafetyFilter(parallel_env, filters)
