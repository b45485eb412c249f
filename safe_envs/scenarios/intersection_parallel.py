"""The intersection as a PettingZoo ``ParallelEnv``: one agent per vehicle (thesis §2.1, (2.7)).

Same scene, physics and configuration as :class:`~safe_envs.scenarios.intersection.IntersectionEnv`
(which it runs inside); the agent mechanics are :class:`~safe_envs.parallel_scene.SceneParallelEnv`'s.
Agent ``vehicle_i`` acts with its own u_i = [ω_i, a_i]. Per agent: reward = its progress along its
route over the step; info = its constraints (speed rows and pairs it belongs to), ``cost``,
``exited``, ``rejected_ics``, ``t``. The episode ends for all agents together (success, deadlock,
collision, horizon). The decentralized filter's view (:meth:`agent_env`) fixes the others' controls
to zero: the agents do not communicate (docs/sources.md §2.7).
"""

from __future__ import annotations

from safe_envs.parallel_scene import SceneParallelEnv
from safe_envs.scenarios.intersection import IntersectionEnv


class IntersectionParallelEnv(SceneParallelEnv):
    """``pettingzoo.make("parallel", "safe_envs/Intersection-v0")``; kwargs as for IntersectionEnv."""

    scene_class = IntersectionEnv
    metadata = {"render_modes": ["rgb_array"], "name": "safe_envs/Intersection-v0", "render_fps": 20, "is_parallelizable": True}

    def agent_names(self) -> list[str]:
        return [f"vehicle_{i}" for i in range(self.scene.n_vehicles)]

    def agent_constraint_names(self, i: int) -> list[str]:
        return self.scene.agent_constraints[i]

    def agent_extras(self, info: dict, i: int) -> dict:
        return {"exited": info["exited"][i], "rejected_ics": info["rejected_ics"]}


def parallel_env(**kwargs) -> IntersectionParallelEnv:
    """PettingZoo factory (registered as ``safe_envs/Intersection-v0``)."""
    return IntersectionParallelEnv(**kwargs)
