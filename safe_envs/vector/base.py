"""The scaffolding every native vector env shares: N sub-envs of one scenario on stacked numpy arrays.

A native vector env is built around a *template*, one single env of the scenario holding the resolved
config, the safety spec and the action maps, and steps N copies of that scenario at once. What every
such env does the same way lives here:

* **seeding** — ``reset(seed=s)`` gives sub-env i the generator a single env owns after
  ``reset(seed=s + i)`` (a list gives one seed each; ``None`` leaves a running generator alone and
  seeds a new one from OS entropy), so the same seeds give the same draws as N single envs;
* **partial resets** — ``reset(options={"reset_mask": m})`` resets only the sub-envs of the mask;
* **NEXT_STEP autoreset** (Gymnasium's default for vector envs): the step after a sub-env ends resets
  it, ignores its action and returns reward 0, ``terminated = truncated = False``;
  ``pending_reset`` says which sub-envs the next step resets;
* **infos** as dicts of arrays with ``_key`` masks (every key is set for every sub-env): ``t``,
  ``constraints`` (every constraint's value), ``cost`` (1 where some constraint is negative), plus
  the scenario's own keys;
* the batched views filters read: ``state`` (N, n), ``t`` (N,), ``action_to_control`` /
  ``control_to_action``, ``check_actions``.

A scenario supplies :meth:`_reset_envs` (x(0) of the masked sub-envs, drawn from their generators
only), :meth:`_advance` (the stepped states of all sub-envs), :meth:`_rewards`, and optionally
:meth:`_terminated`, :meth:`_extra_info` and :meth:`_on_reseed`.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from safe_envs.dynamics.integrators import euler_step
from safe_envs.env import SafeControlEnv, validate_action
from safe_envs.errors import ConfigError

SeedArg = int | Sequence[int | None] | None


class NativeVectorEnv(gym.vector.VectorEnv, abc.ABC):
    """N sub-envs of the single env class :attr:`single_env_class`, stepped together (see the module docstring).

    Attributes filters use: ``state`` (N, n), ``t`` (N,), ``safety_spec``, ``dt``, ``max_steps``,
    ``config``, ``template`` (the single env holding the resolved config and spec),
    ``action_to_control`` / ``control_to_action`` (batched), ``pending_reset``, ``check_actions``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}
    #: the scenario's single env (its template is built from the same config)
    single_env_class: ClassVar[type[SafeControlEnv]]

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: dict | str | None = None, **kwargs: Any) -> None:
        if int(num_envs) != num_envs or int(num_envs) < 1:
            raise ConfigError(f"num_envs must be a positive integer, got {num_envs}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.num_envs = int(num_envs)
        #: one single env holds the resolved config, spec and action maps shared by every sub-env
        self.template = self.single_env_class(render_mode=None, config=config, **kwargs)
        self.render_mode = render_mode
        self.config = self.template.config
        self.safety_spec = self.template.safety_spec
        self.dt = self.template.dt
        self.max_steps = self.template.max_steps
        self.single_observation_space = self.template.observation_space
        self.single_action_space = self.template.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._u_lo, self._u_hi = self.template._u_lo, self.template._u_hi
        self._state: np.ndarray | None = None
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.pending_reset = np.zeros(self.num_envs, dtype=bool)
        self._generators: list[np.random.Generator] | None = None
        #: (N, n) the true ẋ of every sub-env at the start of the last step (see :meth:`_integrate`)
        self.state_derivative: np.ndarray | None = None

    # ------------------------------------------------------------------ batched views
    @property
    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("call reset() before reading the state")
        return self._state.copy()

    @property
    def t(self) -> np.ndarray:
        """Every sub-env's time steps·dt — the same float product the single env forms."""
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

    # ------------------------------------------------------------------ scenario hooks
    @abc.abstractmethod
    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        """Write x(0) of every masked sub-env into ``self._state``, drawing only from its own generator."""

    @abc.abstractmethod
    def _advance(self, x: np.ndarray, u: np.ndarray, active: np.ndarray) -> np.ndarray:
        """The states (N, n) after one step of every sub-env from x under the clipped controls u.

        Rows outside ``active`` are discarded; a scenario that draws randomness per step draws it for
        the active sub-envs only (a resetting sub-env's single env would not step)."""

    @abc.abstractmethod
    def _rewards(self, x: np.ndarray, u: np.ndarray, stepped: np.ndarray) -> np.ndarray:
        """(N,) rewards of the step x → stepped (``self.steps`` still counts the steps before it)."""

    def _terminated(self, x: np.ndarray) -> np.ndarray:
        """(N,) sub-envs whose episode ends at x before the horizon; none by default."""
        return np.zeros(self.num_envs, dtype=bool)

    def _extra_info(self) -> dict[str, np.ndarray]:
        """The scenario's own info keys at the current states, as arrays over sub-envs."""
        return {}

    def _on_reseed(self, indices: np.ndarray) -> None:
        """Called after the sub-envs ``indices`` got fresh generators (e.g. to drop prefetched draws)."""

    # ------------------------------------------------------------------ Gymnasium vector API
    def _seed(self, seed: SeedArg, mask: np.ndarray) -> None:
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
            self._on_reseed(np.arange(self.num_envs))
            return
        fresh = np.array([i for i in np.flatnonzero(mask) if seeds[i] is not None], dtype=np.int64)
        for i in fresh:
            self._generators[i] = seeding.np_random(seeds[i])[0]
        self._on_reseed(fresh)

    def _restart(self, mask: np.ndarray, options: dict | None) -> None:
        self._reset_envs(mask, options)
        self.steps[mask] = 0
        self.pending_reset[mask] = False

    def reset(self, *, seed: SeedArg = None, options: dict | None = None):
        if options is not None and not isinstance(options, dict):
            raise ConfigError(f"reset options must be a dict, got {type(options).__name__}")
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)), dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ConfigError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        self._seed(seed, mask)
        if self._state is None:
            self._state = np.empty((self.num_envs, self.safety_spec.model.state_dim))
            mask = np.ones(self.num_envs, dtype=bool)
        self._restart(mask, options)
        return self._state.copy(), self._info()

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        u = np.minimum(np.maximum(self.action_to_control(self.check_actions(actions)), self._u_lo), self._u_hi)
        resetting = self.pending_reset.copy()
        active = ~resetting
        x = self._state
        stepped = self._advance(x, u, active)
        reward = np.where(active, self._rewards(x, u, stepped), 0.0)
        self._state = np.where(active[:, None], stepped, x)
        self.steps[active] += 1
        if resetting.any():
            self._restart(resetting, None)
        terminated = active & self._terminated(self._state)
        truncated = active & ~terminated & (self.steps >= self.max_steps)
        self.pending_reset = terminated | truncated
        return self._state.copy(), reward, terminated, truncated, self._info()

    def _info(self) -> dict[str, Any]:
        ones = np.ones(self.num_envs, dtype=bool)
        t = self.t
        h = {c.name: np.asarray(c.value(t, self._state), dtype=float) for c in self.safety_spec.constraints}
        violated = np.any(np.stack(list(h.values())) < 0.0, axis=0)
        info: dict[str, Any] = {
            "t": t,
            "constraints": {**h, **{f"_{name}": ones for name in h}},
            "cost": np.where(violated, 1.0, 0.0),
        }
        info.update(self._extra_info())
        for key in list(info):
            info[f"_{key}"] = ones
        return info

    # ------------------------------------------------------------------ shared helpers
    def _integrate(self, derivative, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step of the template's integrator (Euler or RK4) on stacked states, with a batched
        ``derivative(x, u)``; also stores ẋ at the step start in ``state_derivative`` (N, n), as the
        single env does (forward Euler is x + dt·ẋ: the same float operations)."""
        self.state_derivative = derivative(x, u)
        if self.template._integrator is euler_step:
            return x + self.dt * self.state_derivative
        return self.template._integrator(derivative, x, u, self.dt)

    def _at_unique_steps(self, steps: np.ndarray, value_at_time) -> np.ndarray:
        """value_at_time(k·dt) for every sub-env's step count k, evaluated once per distinct k on floats
        (so a time-only signal — a reference — carries the single env's exact float arithmetic)."""
        distinct, where = np.unique(steps, return_inverse=True)
        values = np.asarray([value_at_time(float(k) * self.dt) for k in distinct], dtype=float)
        return values[where.reshape(steps.shape)]
