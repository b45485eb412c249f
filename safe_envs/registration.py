"""Registration of every env id in Gymnasium (namespace ``safe_envs``) and, if installed, PettingZoo.

Entry points are strings, so registering imports no scenario module. ``register_envs()`` is
idempotent and runs on ``import safe_envs``.
"""

from __future__ import annotations

import gymnasium as gym

NAMESPACE = "safe_envs"

#: (name, entry point, vector entry point or None)
GYM_ENVS: tuple[tuple[str, str, str | None], ...] = (
    ("ShootTheGap-v0", "safe_envs.scenarios.shoot_the_gap:ShootTheGapEnv", "safe_envs.vector.shoot_the_gap:ShootTheGapVectorEnv"),
    ("Intersection-v0", "safe_envs.scenarios.intersection:IntersectionEnv", None),
    ("StochasticRobot-v0", "safe_envs.scenarios.stochastic_robot:StochasticRobotEnv", "safe_envs.vector.stochastic_robot:StochasticRobotVectorEnv"),
    ("PotentialWell-v0", "safe_envs.scenarios.potential_well:PotentialWellEnv", "safe_envs.vector.potential_well:PotentialWellVectorEnv"),
    ("BicycleReachAvoid-v0", "safe_envs.scenarios.bicycle_reach_avoid:BicycleReachAvoidEnv", None),
    ("HighwayMerge-v0", "safe_envs.scenarios.highway_merge:HighwayMergeEnv", None),
    ("QuadrotorLemniscate-v0", "safe_envs.scenarios.quadrotor:QuadrotorLemniscateEnv", None),
    ("Warehouse-v0", "safe_envs.scenarios.warehouse:WarehouseEnv", None),
    ("DoubleIntegratorLemniscate-v0", "safe_envs.scenarios.double_integrator:DoubleIntegratorLemniscateEnv", "safe_envs.vector.double_integrator:DoubleIntegratorLemniscateVectorEnv"),
)

#: (name, PettingZoo ParallelEnv factory) — multi-agent scenarios, registered when pettingzoo is installed
PARALLEL_ENVS: tuple[tuple[str, str], ...] = (
    ("Intersection-v0", "safe_envs.scenarios.intersection_parallel:parallel_env"),
    ("Warehouse-v0", "safe_envs.scenarios.warehouse_parallel:parallel_env"),
)


def env_ids() -> tuple[str, ...]:
    return tuple(f"{NAMESPACE}/{name}" for name, _, _ in GYM_ENVS)


def parallel_env_ids() -> tuple[str, ...]:
    return tuple(f"{NAMESPACE}/{name}" for name, _ in PARALLEL_ENVS)


def register_envs() -> None:
    for name, entry_point, vector_entry_point in GYM_ENVS:
        env_id = f"{NAMESPACE}/{name}"
        if env_id in gym.registry:
            continue
        kwargs = {"vector_entry_point": vector_entry_point} if vector_entry_point else {}
        gym.register(id=env_id, entry_point=entry_point, **kwargs)
    _register_parallel_envs()


def _register_parallel_envs() -> None:
    if not PARALLEL_ENVS:
        return
    try:
        import pettingzoo
        from pettingzoo.env_registry.registration import parallel_registry
    except ImportError:  # pettingzoo is the optional "marl" extra; < 1.27 has no registry
        return
    for name, factory in PARALLEL_ENVS:
        env_id = f"{NAMESPACE}/{name}"
        if env_id not in parallel_registry:
            pettingzoo.register("parallel", env_id, factory)
