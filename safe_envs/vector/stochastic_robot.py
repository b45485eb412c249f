"""Native vector env of ``safe_envs/StochasticRobot-v0``: N independent trials of (5.9) stepped with numpy.

``gym.make_vec("safe_envs/StochasticRobot-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Per-trial equivalence with single envs: sub-env i owns the generator a single env would own after
``reset(seed=seeds[i])`` and draws from it exactly the two standard normals per step the single env
draws, so the same seeds and actions give bit-identical states. The draws are fetched in blocks of
steps per generator (a block of k·2 normals equals k draws of 2 from the same generator), which keeps
the Python loop over generators to once per block instead of once per step. Seeding, partial resets,
NEXT_STEP autoreset and the info layout are :class:`~safe_envs.vector.base.NativeVectorEnv`'s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.scenarios.stochastic_robot import (
    StochasticRobotEnv,
    draw_scene,
    goal_distance,
    plant_step,
)
from safe_envs.vector.base import NativeVectorEnv

#: noise prefetched per block, in float64 entries over all sub-envs: 32 MB, reused block after block (a
#: larger fresh buffer costs more in first-touch page faults than it saves in per-generator calls)
_BLOCK_ENTRIES = 1 << 22


class StochasticRobotVectorEnv(NativeVectorEnv):
    """N trials of Example 5.1 (see :class:`~safe_envs.scenarios.stochastic_robot.StochasticRobotEnv`)."""

    single_env_class = StochasticRobotEnv

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: dict | str | None = None, **kwargs: Any) -> None:
        super().__init__(num_envs, render_mode, config, **kwargs)
        self.noise_scale = self.template.noise_scale
        self.goal = self.template.goal
        n = self.num_envs
        self._block = max(1, min(self.max_steps, _BLOCK_ENTRIES // (2 * n)))
        self._noise = np.empty((n, self._block, 2))
        self._cursor = np.full(n, self._block, dtype=np.int64)  # ≥ block: that sub-env's buffer is spent

    # ------------------------------------------------------------------ noise
    def _on_reseed(self, indices: np.ndarray) -> None:
        self._cursor[indices] = self._block  # a new generator's stream starts afresh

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

    # ------------------------------------------------------------------ scenario hooks
    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        z0 = np.asarray(self.config["initial_state"] if not (options and "initial_state" in options) else options["initial_state"], dtype=float)
        self._state[mask] = z0

    def _advance(self, x: np.ndarray, u: np.ndarray, active: np.ndarray) -> np.ndarray:
        return plant_step(x, u, self._draw_noise(active), self.dt, self.noise_scale)

    def _rewards(self, x: np.ndarray, u: np.ndarray, stepped: np.ndarray) -> np.ndarray:
        return -self.dt * goal_distance(stepped, self.goal)

    def _extra_info(self) -> dict[str, np.ndarray]:
        h = self.safety_spec.constraints[0].value(0.0, self._state)
        return {"barrier": 1.0 - h, "goal_reached": goal_distance(self._state, self.goal) <= self.config["goal_radius"]}

    def render(self):
        """All sub-envs' current positions over the scene of Fig. 5.1 (``rgb_array``)."""
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from safe_envs.rendering import render_frame

        def draw(ax):
            draw_scene(ax, self.config)
            ax.plot(self._state[:, 0], self._state[:, 1], "b.", ms=2)

        return render_frame(draw)
