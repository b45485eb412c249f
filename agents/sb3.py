"""Stable-Baselines3 adapters: a trained SB3 model as a nominal policy, and training behind a filter.

SB3 stores the policy's own action in its buffers, not the filtered one (ECOSYSTEM.md §8), so a
filter in the loop is part of the environment the agent learns: the agent learns the MDP induced
by the shield. The episode totals the filter reports (interventions, infeasible steps, cost) are
copied to flat ``info`` keys so that ``Monitor(info_keywords=...)`` logs them per episode.

Requires the ``rl`` extra (stable-baselines3, with torch installed CPU-only first).
"""

from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Policy
from agents.run_lock import training_folder_lock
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

    return Monitor(_filtered_single_env(env_id, filter_name, env_kwargs, filter_options), filename=monitor_file, info_keywords=EPISODE_KEYS)


def _filtered_single_env(env_id: str, filter_name: str, env_kwargs: dict | None, filter_options: dict | None) -> gym.Env:
    from wrappers.registry import make_filter

    kwargs = {"normalize_actions": True, **(env_kwargs or {})}
    return EpisodeSafetyTotals(make_filter(gym.make(env_id, **kwargs), filter_name, **(filter_options or {})))


#: how ``train`` runs K envs: ``native`` — our vector env (+ the batched filter) behind
#: :class:`agents.sb3_vec.NativeVecEnv`; ``dummy`` / ``subproc`` — SB3's DummyVecEnv /
#: SubprocVecEnv of K filtered single envs; ``auto`` — for K > 1 native when the env has a vector
#: entry point and the filter a batched form on it, else dummy
VEC_ENVS = ("auto", "native", "dummy", "subproc")


@dataclass
class TrainingEnv:
    """The monitored SB3 ``VecEnv`` of a training run and how it was built."""

    venv: Any
    kind: str  # "native" | "dummy" | "subproc"
    note: str  # why ``auto`` chose it ("" when asked for by name)


def make_training_vec_env(
    env_id: str,
    filter_name: str = "none",
    n_envs: int = 1,
    env_kwargs: dict | None = None,
    filter_options: dict | None = None,
    vec_env: str = "auto",
    monitor_file: str | None = None,
) -> TrainingEnv:
    """K = ``n_envs`` copies of ``env_id`` (normalized actions) behind ``filter_name``, as one
    monitored SB3 ``VecEnv`` (``VecMonitor`` logging :data:`EPISODE_KEYS` per episode)."""
    from stable_baselines3.common.vec_env import VecMonitor

    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ConfigError(f"--n-envs must be an integer ≥ 1, got {n_envs!r}")
    if vec_env not in VEC_ENVS:
        raise UnknownNameError(f"unknown vec env kind {vec_env!r}; available: {', '.join(VEC_ENVS)}")
    kind, note, venv = vec_env, "", None
    if vec_env == "auto" and n_envs == 1:
        # a batch of one is pure array overhead next to the single filter's compiled step (docs/scale.md)
        kind, note = "dummy", "one env: DummyVecEnv of one filtered single env (faster than a batch of one)"
    elif vec_env in ("auto", "native"):
        try:
            venv = _native_vec_env(env_id, filter_name, int(n_envs), env_kwargs, filter_options)
            kind = "native"
        except ConfigError as exc:
            if vec_env == "native":
                raise
            kind, note = "dummy", f"no native batched form ({exc}); using DummyVecEnv of filtered single envs"
    if venv is None:
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        factory = functools.partial(_filtered_single_env, env_id, filter_name, env_kwargs, filter_options)
        venv = (SubprocVecEnv if kind == "subproc" else DummyVecEnv)([factory] * int(n_envs))
    return TrainingEnv(VecMonitor(venv, filename=monitor_file, info_keywords=EPISODE_KEYS), kind, note)


def _native_vec_env(env_id: str, filter_name: str, n_envs: int, env_kwargs: dict | None, filter_options: dict | None):
    """Our native vector env of ``env_id`` behind the batched ``filter_name`` (``none`` too: its clip reports the
    same per-step and per-episode diagnostics as the single ``none`` filter of the dummy path), as an SB3 VecEnv."""
    from agents.sb3_vec import NativeVecEnv
    from wrappers.vector_filter import make_vector_filter

    if gym.spec(env_id).vector_entry_point is None:
        raise ConfigError(f"{env_id} has no native vector env")
    kwargs = {"normalize_actions": True, **(env_kwargs or {})}
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)
    return NativeVecEnv(make_vector_filter(venv, filter_name, **(filter_options or {})))


def default_algorithm_options(algorithm: str, n_envs: int) -> dict:
    """PPO keeps SB3's one-env rollout of 2048 steps in total whatever K: n_steps per env is
    2048/K rounded up to a multiple of the minibatch 64 (so every minibatch is full); others: SB3's."""
    if algorithm != "PPO" or n_envs == 1:
        return {}
    return {"n_steps": 64 * max(1, math.ceil(2048 / (64 * n_envs)))}


@dataclass
class TrainingRun:
    """What ``train`` wrote and measured. ``figure`` is None when no episode finished (nothing to plot)."""

    model: Path
    monitor: Path
    figure: Path | None
    episodes: int
    vec_env: str
    seconds: float
    steps: int  # environment steps taken: ``timesteps`` rounded up to whole rollouts (PPO, A2C)

    @property
    def written(self) -> list[Path]:
        """The files that exist after the run (the monitor only once an episode was logged)."""
        return [p for p in (self.model, self.monitor, self.figure) if p is not None and p.exists()]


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
    n_envs: int = 1,
    vec_env: str = "auto",
    progress_bar: bool = True,
) -> TrainingRun:
    """Train an SB3 agent behind a safety filter on K = ``n_envs`` envs; writes ``model.zip``,
    ``training.json``, ``monitor.csv`` (one row per finished episode) and, if any episode
    finished, ``training.png``."""
    cls = _algorithm(algorithm)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the output folder {out}: {exc}") from exc
    with training_folder_lock(out):
        monitor = out / "monitor.csv"
        built = make_training_vec_env(env_id, filter_name, n_envs, env_kwargs, filter_options, vec_env, monitor_file=str(monitor))
        options = {**default_algorithm_options(algorithm, int(n_envs)), **(algorithm_options or {})}
        model = cls("MlpPolicy", built.venv, seed=seed, device="cpu", verbose=0, **options)
        callback = None
        if progress_bar:
            from agents.sb3_callbacks import TqdmProgress

            callback = TqdmProgress(int(timesteps), desc=f"{algorithm} {env_id.split('/')[-1]} [{filter_name}]")
        start = time.perf_counter()
        model.learn(total_timesteps=int(timesteps), callback=callback, progress_bar=False)
        seconds = time.perf_counter() - start
        model.save(str(out / "model"))
        built.venv.close()
        (out / "training.json").write_text(
            json.dumps({"env_id": env_id, "filter": filter_name, "algorithm": algorithm, "timesteps": int(timesteps),
                        "seed": seed, "n_envs": int(n_envs), "vec_env": built.kind, "env_kwargs": env_kwargs or {},
                        "filter_options": filter_options or {}, "algorithm_options": options, "train_seconds": seconds}, indent=2)
        )
        episodes = len(read_monitor(monitor)["r"])
        figure = plot_training(monitor, out / "training.png", title=f"{algorithm} on {env_id} behind '{filter_name}'") if episodes else None
        return TrainingRun(out / "model.zip", monitor, figure, episodes, built.kind, seconds, int(model.num_timesteps))


def read_monitor(monitor_csv: Path) -> dict[str, np.ndarray]:
    """SB3's monitor file as columns (``r``, ``l``, ``t`` and the info keywords); empty columns when
    the file is missing or holds no episode. ``steps``: environment steps (all sub-envs) at each
    episode's end, the cumulated episode lengths in finishing order."""
    path = Path(monitor_csv)
    lines = path.read_text().splitlines() if path.exists() else []
    header = lines[1].split(",") if len(lines) > 1 else ["r", "l", "t", *EPISODE_KEYS]
    rows = [line.split(",") for line in lines[2:] if line]
    data = np.array([[float(v) for v in r] for r in rows]).reshape(len(rows), len(header))
    columns = {name: data[:, j] for j, name in enumerate(header)}
    columns["steps"] = np.cumsum(columns["l"])
    return columns


def plot_training(monitor_csv: Path, path: Path, title: str = "") -> Path | None:
    """Episode return and episode cost against environment steps, from SB3's monitor file; None
    (and no file) when the monitor holds no finished episode."""
    return plot_learning_curves({"": monitor_csv}, path, title=title)


def plot_learning_curves(monitors: dict[str, Path], path: Path, title: str = "", window: int = 20) -> Path | None:
    """Return and cost per episode against environment steps for several runs (label → monitor
    file): each episode faint, a running mean over ``window`` episodes bold. None (and no file)
    when no monitor holds an episode."""
    from safe_envs.app.plotting import new_figure, save_figure

    runs = {label: read_monitor(csv) for label, csv in monitors.items()}
    runs = {label: cols for label, cols in runs.items() if len(cols["r"])}
    if not runs:
        return None
    fig, axes = new_figure(1, 2, size=(10, 3.5))
    panels = ((axes[0][0], "r", "lower right"), (axes[0][1], "episode_cost", "center right"))
    for k, (label, cols) in enumerate(runs.items()):
        color = f"C{k}" if label else None
        for ax, key, _ in panels:
            line = ax.plot(cols["steps"], cols[key], lw=0.5, alpha=0.3, color=color)[0]
            w = min(window, len(cols[key]))
            mean = np.convolve(cols[key], np.ones(w) / w, mode="valid")
            ax.plot(cols["steps"][w - 1:], mean, lw=1.8, color=line.get_color(), label=label or None)
    axes[0][0].set_title("episode return")
    axes[0][1].set_title("episode cost (steps with some h < 0)")
    for ax, _, place in panels:
        ax.set_xlabel("environment steps")
        if any(label for label in runs):
            ax.legend(fontsize=8, loc=place)  # a fixed place: "best" is slow (and warns) on long runs
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
