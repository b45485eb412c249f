"""Native vector env of ``safe_envs/ShootTheGap-v0``: N independent runs of (3.58) stepped with numpy.

``gym.make_vec("safe_envs/ShootTheGap-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Every sub-env follows exactly the arithmetic of :class:`~safe_envs.scenarios.shoot_the_gap.ShootTheGapEnv`
(the single env's ``plant_derivative``, integrator and safe set, evaluated on the stacked states), and
owns the generator a single env would own after ``reset(seed=seeds[i])``: the only randomness, the
optional uniform perturbation of z₀ (``initial_state_noise``), is drawn from it at each of its resets.
So the same seeds and actions give the same states as N single envs.

Gymnasium vector API: batched spaces, infos as dicts of arrays with ``_key`` masks, and
``metadata["autoreset_mode"] = NEXT_STEP`` (the step after a sub-env ends resets it and ignores its
action; ``pending_reset`` says which sub-envs that step will reset).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from safe_envs.env import validate_action
from safe_envs.errors import ConfigError
from safe_envs.scenarios.shoot_the_gap import ShootTheGapEnv


class ShootTheGapVectorEnv(gym.vector.VectorEnv):
    """N runs of §3.4.1 (see :class:`~safe_envs.scenarios.shoot_the_gap.ShootTheGapEnv`).

    Attributes filters use: ``state`` (N, 2), ``t`` (N,), ``safety_spec``, ``dt``, ``max_steps``,
    ``config``, ``template`` (the single env holding the resolved config and spec),
    ``action_to_control`` / ``control_to_action`` (batched), ``pending_reset``, ``check_actions``.
    ``reset(seed=s)`` seeds sub-env i with s + i (a list gives one seed each).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: dict | str | None = None, **kwargs: Any) -> None:
        if int(num_envs) < 1:
            raise ConfigError(f"num_envs must be at least 1, got {num_envs}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.num_envs = int(num_envs)
        self.template = ShootTheGapEnv(render_mode=None, config=config, **kwargs)
        self.render_mode = render_mode
        self.config = self.template.config
        self.safety_spec = self.template.safety_spec
        self.dt = self.template.dt
        self.max_steps = self.template.max_steps
        self.goal = self.template.goal
        self.single_observation_space = self.template.observation_space
        self.single_action_space = self.template.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._u_lo, self._u_hi = self.template._u_lo, self.template._u_hi
        self._state: np.ndarray | None = None
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.pending_reset = np.zeros(self.num_envs, dtype=bool)
        self._generators: list[np.random.Generator] | None = None

    # ------------------------------------------------------------------ batched views
    @property
    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("call reset() before reading the state")
        return self._state.copy()

    @property
    def t(self) -> np.ndarray:
        return self.steps * self.dt

    def action_to_control(self, actions: np.ndarray) -> np.ndarray:
        return self.template.action_to_control(actions)

    def control_to_action(self, u: np.ndarray) -> np.ndarray:
        return self.template.control_to_action(u)

    def check_actions(self, actions: Any) -> np.ndarray:
        """Validate a batch of actions (numeric, shape (N, 2), finite); raises :class:`InvalidActionError`."""
        return validate_action(actions, self.action_space.shape, what="actions")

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
            return
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._generators[i] = seeding.np_random(seeds[i])[0]

    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        """z₀ of the single env's ``_initial_state`` for every masked sub-env, from its own generator."""
        z0 = np.asarray(options["initial_state"] if options and "initial_state" in options else self.config["initial_state"], dtype=float)
        noise = float(self.config["initial_state_noise"])
        for i in np.flatnonzero(mask):
            self._state[i] = z0 + self._generators[i].uniform(-noise, noise, size=2) if noise > 0 else z0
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
        template = self.template
        template.state_derivative = template.plant_derivative(x, u)  # the single env's Euler step reuses ẋ
        stepped = template._post_step(template._integrate(x, u))
        distance = np.hypot(stepped[:, 0] - self.goal[0], stepped[:, 1] - self.goal[1])
        reward = np.where(active, -self.dt * distance, 0.0)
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
        h = {c.name: c.value(self.t, self._state) for c in self.safety_spec.constraints}
        constraints = {**h, **{f"_{name}": ones for name in h}}
        violated = np.any(np.stack(list(h.values())) < 0.0, axis=0)
        distance = np.hypot(self._state[:, 0] - self.goal[0], self._state[:, 1] - self.goal[1])
        return {
            "t": self.t,
            "_t": ones,
            "constraints": constraints,
            "_constraints": ones,
            "cost": np.where(violated, 1.0, 0.0),
            "_cost": ones,
            "goal_reached": distance <= self.config["goal_tolerance"],
            "_goal_reached": ones,
        }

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
