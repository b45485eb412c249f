"""An SB3 ``VecEnv`` over a safe-envs native vector env (bare or behind its batched filter).

Stable-Baselines3 drives K environments through its own ``VecEnv`` API, whose contract differs
from Gymnasium's vector API in three ways this adapter bridges:

* **autoreset** — SB3 expects a sub-env that ends to be reset within the same ``step`` call, its
  last observation moved to ``infos[i]["terminal_observation"]``; our native envs use Gymnasium's
  NEXT_STEP mode (the following step resets and ignores the action). The adapter resets the
  finished sub-envs at once through ``reset(options={"reset_mask": done})``, which keeps every
  sub-env's generator (no reseed), so sub-env i continues the random stream a single env seeded
  ``seed + i`` would continue under SB3's ``DummyVecEnv``;
* **truncation** — ``dones = terminated | truncated``, with ``infos[i]["TimeLimit.truncated"]``
  set when a sub-env was cut by its horizon rather than terminated (PPO bootstraps those);
* **infos** — a list of dicts, not a dict of arrays. Only what SB3 and the monitor read is copied
  per sub-env: at an episode's end the totals of :data:`agents.sb3.EPISODE_KEYS` (from the batched
  filter's ``info["safety_episode"]``, or for a bare env the summed ``info["cost"]``).

Seeding follows SB3: ``seed(s)`` makes the next ``reset()`` seed sub-env i with ``s + i`` — the
native envs' own convention — so a native adapter and a ``DummyVecEnv`` of single envs see the
same noise (tested in ``tests/test_sb3_vec.py``).

Requires the ``rl`` extra (stable-baselines3).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from safe_envs.errors import ConfigError


class NativeVecEnv(VecEnv):
    """SB3's ``VecEnv`` API on one native (possibly filtered) :class:`gymnasium.vector.VectorEnv`.

    Attributes are shared by all sub-envs of a native vector env, so ``get_attr`` returns the one
    value for every index asked; ``set_attr`` and ``env_method`` act on the whole vector env and
    refuse a strict subset of indices (a native env cannot change one sub-env's attribute alone).
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        if not isinstance(venv, gym.vector.VectorEnv):
            raise ConfigError(f"NativeVecEnv wraps a gymnasium VectorEnv, got {type(venv).__name__}")
        self.venv = venv
        self._actions: np.ndarray | None = None
        self._cost = np.zeros(venv.num_envs)
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    # ------------------------------------------------------------------ stepping
    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self._cost[:] = 0.0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return np.asarray(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        obs = np.asarray(obs)
        self._cost += np.asarray(info.get("cost", np.zeros(self.num_envs)), dtype=float)
        done = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            totals = info.get("safety_episode")
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i].update(_episode_totals(totals, i, self._cost[i]))
            reset_obs, _ = self.venv.reset(options={"reset_mask": done})
            obs = obs.copy()
            obs[done] = np.asarray(reset_obs)[done]
            self._cost[done] = 0.0
        return obs, np.asarray(reward, dtype=np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ attributes
    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def _all(self, indices: VecEnvIndices, what: str) -> None:
        if sorted(self._indices(indices)) != list(range(self.num_envs)):
            raise ConfigError(f"{what} acts on the whole native vector env; a subset of sub-envs is not supported")

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._all(indices, "set_attr")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        self._all(indices, "env_method")
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in range(self.num_envs)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # the sub-envs of a native vector env are rows of arrays, never wrapped by a gym.Wrapper
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.venv.render()]


def _episode_totals(totals: dict | None, i: int, cost_sum: float) -> dict[str, Any]:
    """The per-episode keys of :data:`agents.sb3.EPISODE_KEYS` for sub-env ``i``."""
    if totals is None:  # a bare env: no interventions, the summed per-step cost
        return {"episode_cost": float(cost_sum), "episode_interventions": 0, "episode_infeasible_steps": 0}
    return {
        "episode_cost": float(totals["cost_sum"][i]),
        "episode_interventions": int(totals["interventions"][i]),
        "episode_infeasible_steps": int(totals["infeasible_steps"][i]),
    }
