"""Decentralized filtering on PettingZoo envs: every agent's stateful parts see every step."""

import numpy as np

from safe_envs.scenarios.intersection_parallel import parallel_env
from wrappers.cbf.base import Condition, ConditionRows
from wrappers.filter import SafetyFilter
from wrappers.plan import FilterPlan, QPOptions
from wrappers.multi_agent import ParallelSafetyFilter


class CountingCondition(Condition):
    """No rows; records what it is handed after each step."""

    name = "count"

    def __init__(self):
        self.seen = []

    def rows(self, ctx):
        m = ctx.g.shape[-1]
        return ConditionRows(np.zeros((0, m)), np.zeros((0, 0)), np.zeros(0), (), np.zeros(0))

    def observe(self, measurement):
        self.seen.append(measurement)


def test_every_agent_filter_observes_the_joint_step():
    env = parallel_env(horizon=0.2)
    conditions = {a: CountingCondition() for a in env.possible_agents}
    filters = {
        a: SafetyFilter(env.agent_env(a), FilterPlan("cbf", (conditions[a],), qp=QPOptions(free_controls=tuple(env.agent_env(a).control_indices))))
        for a in env.possible_agents
    }
    penv = ParallelSafetyFilter(env, filters)
    penv.reset(seed=0)
    actions = {a: np.array([0.0, 1.0]) for a in penv.agents}
    x0 = penv.env.agent_env(penv.agents[0]).state
    penv.step(actions)
    for cond in conditions.values():
        assert len(cond.seen) == 1
        m = cond.seen[0]
        np.testing.assert_allclose(m.x, x0)
        assert m.u.shape == (2 * len(env.possible_agents),)
        np.testing.assert_allclose(m.u[1::2], 1.0)  # every agent's (bounded) acceleration, in joint order
        assert m.xdot is None  # no rate sensor in the decentralized setting
