"""Stable-Baselines3 adapters: a trained SB3 model as a nominal policy, and training behind a filter.

SB3 stores the policy's own action in its buffers, not the filtered one (ECOSYSTEM.md §8), so a
filter in the loop is part of the environment the agent learns: the agent learns the MDP induced
by the shield. The episode totals the filter reports (interventions, infeasible steps, cost) are
copied to flat ``info`` keys so that ``Monitor(info_keywords=...)`` logs them per episode.

Requires the ``rl`` extra (stable-baselines3, with torch installed CPU-only first).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Policy
from safe_envs.errors import ConfigError, UnknownNameError

ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")
#: flat per-episode keys written by :class:`EpisodeSafetyTotals` (logged by SB3's Monitor)
EPISODE_KEYS = ("episode_cost", "episode_interventions", "episode_infeasible_steps")


def _algorithm(name: str):
    if name not in ALGORITHMS:
        raise UnknownNameError(f"unknown SB3 algorithm {name!r}; available: {', '.join(ALGORITHMS)}")
    try:
        import stable_baselines3
    except ImportError as exc:
        raise ConfigError("SB3 support needs the 'rl' extra: pip install torch (CPU build) then pip install -e '.[rl]'") from exc
    return getattr(stable_baselines3, name)


class SB3Policy(Policy):
    """A trained SB3 model acting on the env's observation; returns actions of the env's action space."""

    uses_observation = True

    def __init__(self, model: Any = None, path: str | Path | None = None, algorithm: str = "PPO", deterministic: bool = True):
        if (model is None) == (path is None):
            raise ConfigError("SB3Policy needs exactly one of model= or path=")
        self.model = model if model is not None else _algorithm(algorithm).load(str(path), device="cpu")
        self.deterministic = bool(deterministic)

    def act(self, obs, t):
        action, _ = self.model.predict(np.asarray(obs), deterministic=self.deterministic)
        return action


class EpisodeSafetyTotals(gym.Wrapper):
    """Copies ``info["safety_episode"]`` (or, unfiltered, the summed ``info["cost"]``) to flat keys at episode end."""

    def reset(self, **kwargs):
        self._cost = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._cost += float(info.get("cost", 0.0))
        if terminated or truncated:
            totals = info.get("safety_episode", {})
            info["episode_cost"] = float(totals.get("cost_sum", self._cost))
            info["episode_interventions"] = int(totals.get("interventions", 0))
            info["episode_infeasible_steps"] = int(totals.get("infeasible_steps", 0))
        return obs, reward, terminated, truncated, info


def make_training_env(env_id: str, filter_name: str = "none", env_kwargs: dict | None = None,
                      filter_options: dict | None = None, monitor_file: str | None = None) -> gym.Env:
    """``env_id`` with normalized actions (SB3's recommendation), the named filter, totals and a Monitor."""
    from stable_baselines3.common.monitor import Monitor

    from wrappers.registry import make_filter

    kwargs = {"normalize_actions": True, **(env_kwargs or {})}
    env = make_filter(gym.make(env_id, **kwargs), filter_name, **(filter_options or {}))
    return Monitor(EpisodeSafetyTotals(env), filename=monitor_file, info_keywords=EPISODE_KEYS)


def train(
    env_id: str,
    filter_name: str = "none",
    algorithm: str = "PPO",
    timesteps: int = 10_000,
    seed: int = 0,
    out: str | Path = "runs/train",
    env_kwargs: dict | None = None,
    filter_options: dict | None = None,
    algorithm_options: dict | None = None,
) -> Path:
    """Train an SB3 agent behind a safety filter; writes ``model.zip``, ``monitor.csv`` and ``training.png``."""
    cls = _algorithm(algorithm)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_training_env(env_id, filter_name, env_kwargs, filter_options, monitor_file=str(out / "monitor"))
    model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **(algorithm_options or {}))
    model.learn(total_timesteps=int(timesteps), progress_bar=False)
    model.save(str(out / "model"))
    (out / "training.json").write_text(
        json.dumps({"env_id": env_id, "filter": filter_name, "algorithm": algorithm, "timesteps": int(timesteps),
                    "seed": seed, "env_kwargs": env_kwargs or {}, "filter_options": filter_options or {}}, indent=2)
    )
    plot_training(out / "monitor.monitor.csv", out / "training.png", title=f"{algorithm} on {env_id} behind '{filter_name}'")
    env.close()
    return out / "model.zip"


def plot_training(monitor_csv: Path, path: Path, title: str = "") -> Path | None:
    """Episode return and episode cost against environment steps, from SB3's monitor file."""
    from safe_envs.app.plotting import new_figure, save_figure

    rows = [line.split(",") for line in Path(monitor_csv).read_text().splitlines()[2:] if line]
    if not rows:
        return None
    data = np.array([[float(v) for v in r[:4]] for r in rows])  # r, l, t, episode_cost
    steps = np.cumsum(data[:, 1])
    fig, axes = new_figure(1, 2, size=(10, 3.5))
    axes[0][0].plot(steps, data[:, 0])
    axes[0][0].set_title("episode return")
    axes[0][1].plot(steps, data[:, 3], color="tab:red")
    axes[0][1].set_title("episode cost (steps with some h < 0)")
    for ax in axes[0]:
        ax.set_xlabel("environment steps")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
