"""Native vector env of ``safe_envs/ShootTheGap-v0``: N independent runs of (3.58) stepped with numpy.

``gym.make_vec("safe_envs/ShootTheGap-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Every sub-env follows exactly the arithmetic of :class:`~safe_envs.scenarios.shoot_the_gap.ShootTheGapEnv`
(the single env's ``plant_derivative``, integrator and safe set, evaluated on the stacked states), and
owns the generator a single env would own after ``reset(seed=seeds[i])``: the only randomness, the
optional uniform perturbation of z₀ (``initial_state_noise``), is drawn from it at each of its resets.
So the same seeds and actions give the same states as N single envs. Seeding, partial resets, NEXT_STEP
autoreset and the info layout are :class:`~safe_envs.vector.base.NativeVectorEnv`'s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.scenarios.shoot_the_gap import ShootTheGapEnv
from safe_envs.vector.base import NativeVectorEnv


class ShootTheGapVectorEnv(NativeVectorEnv):
    """N runs of §3.4.1 (see :class:`~safe_envs.scenarios.shoot_the_gap.ShootTheGapEnv`)."""

    single_env_class = ShootTheGapEnv

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: dict | str | None = None, **kwargs: Any) -> None:
        super().__init__(num_envs, render_mode, config, **kwargs)
        self.goal = self.template.goal

    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        """z₀ of the single env's ``_initial_state`` for every masked sub-env, from its own generator."""
        z0 = np.asarray(options["initial_state"] if options and "initial_state" in options else self.config["initial_state"], dtype=float)
        noise = float(self.config["initial_state_noise"])
        for i in np.flatnonzero(mask):
            self._state[i] = z0 + self._generators[i].uniform(-noise, noise, size=2) if noise > 0 else z0

    def _advance(self, x: np.ndarray, u: np.ndarray, active: np.ndarray) -> np.ndarray:
        template = self.template
        template.state_derivative = template.plant_derivative(x, u)  # the single env's Euler step reuses ẋ
        #: the perfect rate sensor of every sub-env (the single env's ``state_derivative``), for PRO's (3.25)
        self.state_derivative = template.state_derivative
        return template._post_step(template._integrate(x, u))

    def _distance(self, x: np.ndarray) -> np.ndarray:
        return np.hypot(x[:, 0] - self.goal[0], x[:, 1] - self.goal[1])

    def _rewards(self, x: np.ndarray, u: np.ndarray, stepped: np.ndarray) -> np.ndarray:
        return -self.dt * self._distance(stepped)

    def _extra_info(self) -> dict[str, np.ndarray]:
        return {"goal_reached": self._distance(self._state) <= self.config["goal_tolerance"]}

    def render(self):
        """All sub-envs' current positions over the two ellipses of (3.59) (``rgb_array``)."""
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from matplotlib.patches import Ellipse

        from safe_envs.rendering import render_frame

        def draw(ax):
            a1, a2 = self.config["ellipse_axes"]
            for center in self.config["ellipse_centers"]:
                ax.add_patch(Ellipse(center, 2 * a1, 2 * a2, color="0.6"))
            ax.plot(self._state[:, 0], self._state[:, 1], "b.", ms=2)
            ax.plot(*self.goal, "g*", ms=12)
            ax.set_xlim(-1.0, 3.0)
            ax.set_ylim(-3.0, 1.0)
            ax.set_aspect("equal")

        return render_frame(draw)
