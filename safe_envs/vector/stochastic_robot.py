"""Native vector env of ``safe_envs/StochasticRobot-v0``: N independent trials of (5.9) stepped with numpy.

``gym.make_vec("safe_envs/StochasticRobot-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Per-trial equivalence with single envs: sub-env i owns the generator a single env would own after
``reset(seed=seeds[i])`` and draws from it exactly the two standard normals per step the single env
draws, so the same seeds and actions give bit-identical states. The draws are fetched in blocks of
steps per generator (a block of k·2 normals equals k draws of 2 from the same generator), which keeps
the Python loop over generators to once per block instead of once per step.

Gymnasium vector API: batched spaces, infos as dicts of arrays with ``_key`` masks, and
``metadata["autoreset_mode"] = NEXT_STEP`` (the step after a sub-env ends resets it and ignores
its action; ``pending_reset`` says which sub-envs that step will reset).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from safe_envs.env import validate_action
from safe_envs.errors import ConfigError
from safe_envs.scenarios.stochastic_robot import StochasticRobotEnv, draw_scene, goal_distance, plant_step

#: noise prefetched per block, in float64 entries over all sub-envs: 32 MB, reused block after block (a
#: larger fresh buffer costs more in first-touch page faults than it saves in per-generator calls)
_BLOCK_ENTRIES = 1 << 22


class StochasticRobotVectorEnv(gym.vector.VectorEnv):
    """N trials of Example 5.1 (see :class:`~safe_envs.scenarios.stochastic_robot.StochasticRobotEnv`).

    Attributes filters use: ``state`` (N, 2) true states, ``t`` (N,) times, ``safety_spec``, ``dt``,
    ``max_steps``, ``config``, ``action_to_control`` / ``control_to_action`` (element-wise, batched),
    ``pending_reset``. ``reset(seed=s)`` seeds sub-env i with s + i (a list gives one seed each).
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: dict | str | None = None, **kwargs: Any) -> None:
        if int(num_envs) < 1:
            raise ConfigError(f"num_envs must be at least 1, got {num_envs}")
        self.num_envs = int(num_envs)
        #: one single env holds the resolved config, spec and action maps shared by every sub-env
        self.template = StochasticRobotEnv(render_mode=None, config=config, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.config = self.template.config
        self.safety_spec = self.template.safety_spec
        self.dt = self.template.dt
        self.max_steps = self.template.max_steps
        self.noise_scale = self.template.noise_scale
        self.goal = self.template.goal
        self.single_observation_space = self.template.observation_space
        self.single_action_space = self.template.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._u_lo, self._u_hi = self.template._u_lo, self.template._u_hi
        n = self.num_envs
        self._state: np.ndarray | None = None
        self.steps = np.zeros(n, dtype=np.int64)
        self.pending_reset = np.zeros(n, dtype=bool)
        self._generators: list[np.random.Generator] | None = None
        self._block = max(1, min(self.max_steps, _BLOCK_ENTRIES // (2 * n)))
        self._noise = np.empty((n, self._block, 2))
        self._cursor = np.full(n, self._block, dtype=np.int64)  # ≥ block: that sub-env's buffer is spent

    # ------------------------------------------------------------------ batched views
    @property
    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("call reset() before reading the state")
        return self._state.copy()

    @property
    def t(self) -> np.ndarray:
        return self.steps * self.dt

    @property
    def np_random_generators(self) -> list[np.random.Generator]:
        if self._generators is None:
            raise RuntimeError("call reset() before reading the generators")
        return self._generators

    def action_to_control(self, actions: np.ndarray) -> np.ndarray:
        return self.template.action_to_control(actions)

    def control_to_action(self, u: np.ndarray) -> np.ndarray:
        return self.template.control_to_action(u)

    def check_actions(self, actions: Any) -> np.ndarray:
        """Validate a batch of actions (numeric, shape (N, m), finite); raises :class:`InvalidActionError`."""
        return validate_action(actions, self.action_space.shape, what="actions")

    # ------------------------------------------------------------------ noise
    def _draw_noise(self, active: np.ndarray) -> np.ndarray:
        """The next two standard normals of every active sub-env's generator (N, 2); zeros elsewhere."""
        spent = np.flatnonzero(active & (self._cursor >= self._block))
        for i in spent:
            self._generators[i].standard_normal(out=self._noise[i])
        self._cursor[spent] = 0
        if active.all() and self._cursor[0] == self._cursor[-1] and np.all(self._cursor == self._cursor[0]):
            xi = self._noise[:, self._cursor[0]].copy()  # the common case: every sub-env at the same place in its block
        else:
            rows = np.arange(self.num_envs)
            xi = np.where(active[:, None], self._noise[rows, np.minimum(self._cursor, self._block - 1)], 0.0)
        self._cursor[active] += 1
        return xi

    # ------------------------------------------------------------------ Gymnasium vector API
    def _seed(self, seed: int | Sequence[int | None] | None, mask: np.ndarray) -> None:
        if seed is None:
            seeds: Sequence[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ConfigError(f"reset(seed=...) needs {self.num_envs} seeds, got {len(seeds)}")
        if self._generators is None:
            self._generators = [seeding.np_random(s)[0] for s in seeds]
            self._cursor[:] = self._block
            return
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._generators[i] = seeding.np_random(seeds[i])[0]
                self._cursor[i] = self._block  # the new generator's stream starts afresh

    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        z0 = np.asarray(self.config["initial_state"] if not (options and "initial_state" in options) else options["initial_state"], dtype=float)
        self._state[mask] = z0
        self.steps[mask] = 0
        self.pending_reset[mask] = False

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)), dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ConfigError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        self._seed(seed, mask)
        if self._state is None:
            self._state = np.empty((self.num_envs, 2))
            mask = np.ones(self.num_envs, dtype=bool)
        self._reset_envs(mask, options)
        return self._state.copy(), self._info()

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        u = np.minimum(np.maximum(self.action_to_control(self.check_actions(actions)), self._u_lo), self._u_hi)
        resetting = self.pending_reset.copy()
        active = ~resetting
        x = self._state
        xi = self._draw_noise(active)
        stepped = plant_step(x, u, xi, self.dt, self.noise_scale)
        reward = np.where(active, -self.dt * goal_distance(stepped, self.goal), 0.0)
        self._state = np.where(active[:, None], stepped, x)
        self.steps[active] += 1
        if resetting.any():
            self._reset_envs(resetting, None)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = active & (self.steps >= self.max_steps)
        self.pending_reset = terminated | truncated
        return self._state.copy(), reward, terminated, truncated, self._info()

    def _info(self) -> dict[str, Any]:
        ones = np.ones(self.num_envs, dtype=bool)
        safe_set = self.safety_spec.constraints[0]
        h = safe_set.value(0.0, self._state)
        constraints = {safe_set.name: h, f"_{safe_set.name}": ones}
        return {
            "t": self.t,
            "_t": ones,
            "constraints": constraints,
            "_constraints": ones,
            "cost": np.where(h < 0.0, 1.0, 0.0),
            "_cost": ones,
            "barrier": 1.0 - h,
            "_barrier": ones,
            "goal_reached": goal_distance(self._state, self.goal) <= self.config["goal_radius"],
            "_goal_reached": ones,
        }

    def render(self):
        """All sub-envs' current positions over the scene of Fig. 5.1 (``rgb_array``)."""
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from safe_envs.rendering import render_frame

        def draw(ax):
            draw_scene(ax, self.config)
            ax.plot(self._state[:, 0], self._state[:, 1], "b.", ms=2)

        return render_frame(draw)
