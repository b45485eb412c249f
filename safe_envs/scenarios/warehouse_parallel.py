"""The warehouse as a PettingZoo ``ParallelEnv``: one agent per robot (thesis §6.4.2.1).

Same scene, physics and configuration as :class:`~safe_envs.scenarios.warehouse.WarehouseEnv`
(which it runs inside); the non-responsive agents stay part of the plant. The agent mechanics are
:class:`~safe_envs.parallel_scene.SceneParallelEnv`'s. Agent ``robot_i`` acts with its own
u_i = [ω_i, a_i] and observes the joint state (the robots do not communicate goals or inputs, but see
each other's states). Per agent: reward = its progress towards its goal over the step; info = its 10
constituent constraints, ``cost``, ``reached``, ``reach_time``, ``t``. Robot i's filter view
(:meth:`agent_env`) carries ``metadata["agent"] = i``.
"""

from __future__ import annotations

from safe_envs.parallel_scene import SceneParallelEnv
from safe_envs.scenarios.warehouse import WarehouseEnv


class WarehouseParallelEnv(SceneParallelEnv):
    """``pettingzoo.make("parallel", "safe_envs/Warehouse-v0")``; kwargs as for WarehouseEnv."""

    scene_class = WarehouseEnv
    metadata = {"render_modes": ["rgb_array"], "name": "safe_envs/Warehouse-v0", "render_fps": 20, "is_parallelizable": True}

    def agent_names(self) -> list[str]:
        return list(self.scene.robot_names)

    def agent_constraint_names(self, i: int) -> list[str]:
        return self.scene.robot_constraints[i]

    def agent_extras(self, info: dict, i: int) -> dict:
        return {"reached": info["reached"][i], "reach_time": info["reach_times"][i]}


def parallel_env(**kwargs) -> WarehouseParallelEnv:
    """PettingZoo factory (registered as ``safe_envs/Warehouse-v0``)."""
    return WarehouseParallelEnv(**kwargs)
