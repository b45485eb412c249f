"""The base class of every safe-envs Gymnasium environment (the ARCHITECTURE.md env contract).

Contract of every subclass:

* Gymnasium 1.x API: ``reset(seed=..., options=...) -> (obs, info)``,
  ``step(action) -> (obs, reward, terminated, truncated, info)``; all randomness comes from
  ``self.np_random``, so the same seed gives the same trajectory.
* ``info["constraints"]``: name → h_i(t, x) after the step; ``info["cost"]``: 1.0 if any h_i < 0
  else 0.0 (the Safety-Gymnasium / OmniSafe convention); ``info["t"]``: time after the step.
* ``env.unwrapped.state`` is the true state (a copy), ``env.unwrapped.t`` the time,
  ``env.unwrapped.safety_spec`` the :class:`~safe_envs.spec.SafetySpec` filters use.
* ``render_mode="rgb_array"`` returns an ``HxWx3 uint8`` frame drawn with matplotlib.
* Defaults live in ``default_config()``; kwargs, a dict (``config=``) or a YAML path override them.
* Actions are in the env's action space. With ``normalize_actions=True`` that space is [-1, 1]^m
  and :meth:`action_to_control` / :meth:`control_to_action` map to and from physical units;
  otherwise the action *is* the physical control. The plant saturates u to the input bounds.
* ``step`` validates its action (``check_action``: numeric, the action space's shape, finite), except
  the one object a safety filter announced by ``trust_next_action`` after validating the agent's
  action itself (its trusted-input path: one validation per filtered step).

The env owns the physics and the constraint functions; it never imports ``wrappers``.
"""

from __future__ import annotations

import abc
import itertools
import math
import operator
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_envs.config import resolve_config
from safe_envs.config_schema import Rule, check_value, choice, positive, validate_config
from safe_envs.dynamics.integrators import euler_step, rk4_step
from safe_envs.errors import ConfigError, EpisodeOverError, InvalidActionError
from safe_envs.spec import SafetySpec

_INTEGRATORS = {"euler": euler_step, "rk4": rk4_step}
#: up to this many entries an action's finiteness test sums Python floats instead of calling numpy
_SMALL_ACTION = 64
#: the native float64 dtype (a singleton: `is` tells an action that needs no conversion)
_FLOAT64 = np.dtype(np.float64)
#: the right-hand operands of the cost flag's comparisons h < 0.0
_ZEROS = itertools.repeat(0.0)


def validate_action(action: Any, shape: tuple[int, ...], what: str = "action") -> np.ndarray:
    """``action`` as a float array of ``shape`` with finite real entries, else :class:`InvalidActionError`.

    Integers are real numbers and accepted; complex (whose imaginary part a float cast would drop),
    bool, string and object entries are not.
    """
    if type(action) is np.ndarray and action.dtype is _FLOAT64 and action.shape == shape and len(shape) == 1 and shape[0] <= _SMALL_ACTION:
        # the common case (a filter's or a policy's float64 vector), decided as below without the
        # conversions: asarray would return this object and ravel() its entries in this order
        if math.isfinite(sum(action.tolist())):
            return action
    if type(action) is not np.ndarray or action.dtype.kind != "f":
        try:
            raw = np.asarray(action)
        except (TypeError, ValueError) as exc:
            raise InvalidActionError(f"{what} must be numeric, got {action!r}") from exc
        if raw.dtype.kind not in "iuf":
            raise InvalidActionError(f"{what} must be real numbers (int or float), got {action!r} of dtype {raw.dtype}")
        action = raw
    a = np.asarray(action, dtype=float)
    if a.shape != shape:
        raise InvalidActionError(f"{what} must have shape {shape}, got {a.shape}")
    # a finite sum proves every entry finite; only an overflowing or non-finite sum needs the full
    # test. A small action is summed on Python floats: numpy's reduction costs ~1.5 µs, ten times more.
    total = sum(a.ravel().tolist()) if a.size <= _SMALL_ACTION else a.sum()
    if not math.isfinite(total) and not np.all(np.isfinite(a)):
        raise InvalidActionError(f"{what} must be finite, got {a}")
    return a


class SafeControlEnv(gym.Env, abc.ABC):
    """A continuous-time control-affine plant, stepped at ``dt``, with published safety spec."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    #: the ``info`` keys (from :meth:`_extra_info`) that say how the task went — goal reached,
    #: success, collision —, reported by :meth:`task_outcome` in every run summary
    task_outcome_keys: tuple[str, ...] = ()

    def __init__(self, render_mode: str | None = None, config: dict | str | None = None, **kwargs: Any) -> None:
        defaults = self.default_config()
        self.config = resolve_config(defaults, config, kwargs)
        validate_config(self.config, defaults, self.config_rules())
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        integrator = self.config["integrator"]
        if integrator not in _INTEGRATORS:
            raise ConfigError(f"integrator must be one of {sorted(_INTEGRATORS)}, got {integrator!r}")
        self._integrator = _INTEGRATORS[integrator]
        self.dt = float(self.config["dt"])
        if not self.dt > 0:
            raise ConfigError(f"dt must be positive, got {self.dt}")
        self.max_steps = int(round(float(self.config["horizon"]) / self.dt))
        self.safety_spec: SafetySpec = self._build_spec()
        #: what filter plans read about this scenario's QP (wrappers/plan.py): groups of option values
        self.filter_facts: dict[str, dict[str, Any]] = self._filter_facts()
        bounds = self.safety_spec.input_bounds
        self._u_lo, self._u_hi = bounds.lower, bounds.upper
        if self.config["normalize_actions"]:
            if not (np.all(np.isfinite(self._u_lo)) and np.all(np.isfinite(self._u_hi))):
                raise ConfigError("normalize_actions needs finite input bounds")
            self.action_space = spaces.Box(-1.0, 1.0, shape=self._u_lo.shape, dtype=np.float32)
        else:
            self.action_space = spaces.Box(self._u_lo, self._u_hi, dtype=np.float64)
        self.observation_space = self._build_observation_space()
        self._state: np.ndarray | None = None
        self._episode_over = False
        self.t = 0.0
        self.steps = 0
        #: the true ẋ at the start of the last step (a "perfect rate sensor"; only estimators that say so by name read it)
        self.state_derivative: np.ndarray | None = None
        self._trajectory: list[np.ndarray] = []
        #: the one action object the next step may take unvalidated (see :meth:`trust_next_action`)
        self._trusted_action: np.ndarray | None = None

    # ------------------------------------------------------------------ configuration
    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """Defaults shared by every scenario; subclasses extend this dict."""
        return {
            "dt": 0.01,
            "horizon": 10.0,  # seconds; the episode is truncated after horizon/dt steps
            "integrator": "euler",  # the thesis code's choice (docs/sources.md §0.2)
            "normalize_actions": False,
            "filter_facts": {},  # QP-level facts by condition-type group, read by filter plans (wrappers/plan.py)
            "filters": {},  # the user's per-filter options (by filter name); the env carries them, never reads them
            "agent": {},  # default nominal agent: {"name": ..., **options}
        }

    @classmethod
    def config_rules(cls) -> dict[str, Any]:
        """Rules refining the ones ``default_config()`` implies (safe_envs/config_schema.py); subclasses
        extend this dict with their ranges, choices and exact shapes."""
        return {
            "dt": positive(),
            "horizon": positive(),
            "integrator": choice(*_INTEGRATORS),
            "filter_facts": {},  # required mappings, their keys checked against the defaults
            "filters": {},
            "agent": Rule("mapping"),  # the agent checks its own options (e.g. r: a number or one per input)
        }

    # ------------------------------------------------------------------ scenario hooks
    @abc.abstractmethod
    def _build_spec(self) -> SafetySpec:
        """Build the known model, constraints and input bounds from ``self.config``."""

    def _filter_facts(self) -> dict[str, dict[str, Any]]:
        """The scenario's published filter facts; scenarios that derive some from the spec extend this."""
        return {group: dict(values) for group, values in self.config["filter_facts"].items()}

    @abc.abstractmethod
    def _initial_state(self, options: dict | None) -> np.ndarray:
        """Draw x(0) using ``self.np_random`` only."""

    @abc.abstractmethod
    def plant_derivative(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The *true* ẋ of the simulated plant (may include what filters must not know)."""

    def _build_observation_space(self) -> spaces.Space:
        n = self.safety_spec.model.state_dim
        return spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)

    def _observation(self) -> np.ndarray:
        return self._state.copy()

    def _reward(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> float:
        return 0.0

    def _terminated(self, x: np.ndarray) -> bool:
        return False

    def _extra_info(self) -> dict[str, Any]:
        return {}

    def _integrate(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step of the configured integrator. ``step`` has just stored ẋ(x, u) in
        ``self.state_derivative``; forward Euler reuses it instead of evaluating the plant twice."""
        if self._integrator is euler_step:
            return x + self.dt * self.state_derivative
        return self._integrator(self.plant_derivative, x, u, self.dt)

    def _post_step(self, x: np.ndarray) -> np.ndarray:
        """Hook to normalize the state after integration (e.g. wrap angles)."""
        return x

    def _advance(self, x: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, x_next) of one step from ``x`` under a validated ``action``: its control saturated to the
        input bounds, ẋ(x, u) stored in ``state_derivative``, integrated, then :meth:`_post_step`. A
        scenario may override it with the same computation in one pass (the intersection's native
        Euler step), never with other numbers."""
        u = np.minimum(np.maximum(self.action_to_control(action), self._u_lo), self._u_hi)
        self.state_derivative = self.plant_derivative(x, u)
        return u, self._post_step(self._integrate(x, u))

    # ------------------------------------------------------------------ actions
    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        """Map an action of ``action_space`` to the physical control u."""
        a = np.asarray(action, dtype=float)
        if self.config["normalize_actions"]:
            return self._u_lo + 0.5 * (a + 1.0) * (self._u_hi - self._u_lo)
        return a

    def control_to_action(self, u: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_control`."""
        u = np.asarray(u, dtype=float)
        if self.config["normalize_actions"]:
            return 2.0 * (u - self._u_lo) / (self._u_hi - self._u_lo) - 1.0
        return u

    def check_action(self, action: Any) -> np.ndarray:
        """Validate an action: numeric, the action space's shape, finite. Raises :class:`InvalidActionError`."""
        return validate_action(action, self.action_space.shape)

    def trust_next_action(self, action: np.ndarray) -> None:
        """Let the next :meth:`step` take ``action`` — this very object — without :meth:`check_action`.

        The trusted-input path of a safety filter, which has validated the agent's action at its own
        boundary and computed ``action`` from it (a float64 array of the action space's shape with
        finite entries); validating it again costs a few µs per step. The trust is spent by the next
        step whatever it is given, and a step given any other object (e.g. one an action wrapper
        mapped) validates it as always, so a direct ``step`` is never unchecked.
        """
        self._trusted_action = action

    # ------------------------------------------------------------------ Gymnasium API
    @property
    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("call reset() before reading the state")
        return self._state.copy()

    def constraint_values(self) -> dict[str, float]:
        return self.safety_spec.values(self.t, self._state)

    def _info(self) -> dict[str, Any]:
        constraints = self.constraint_values()
        # cost = 1 iff some h < 0 (NaN counts as not violated, as h < 0.0 says); the comparisons run in
        # C through map, a generator expression costs ~1 µs more per step
        violated = any(map(operator.lt, constraints.values(), _ZEROS))
        return {"t": self.t, "constraints": constraints, "cost": 1.0 if violated else 0.0, **self._extra_info()}

    def control_labels(self) -> list[str]:
        """A short name per control input, for figure legends (scenarios with named inputs override)."""
        return [f"u[{j}]" for j in range(self.safety_spec.model.control_dim)]

    def task_outcome(self) -> dict[str, Any]:
        """The task's outcome at the current state: ``{key: info[key]}`` for :attr:`task_outcome_keys`."""
        info = self._extra_info()
        return {key: info[key] for key in self.task_outcome_keys}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options is not None and not isinstance(options, dict):
            raise ConfigError(f"reset options must be a dict, got {type(options).__name__}")
        if options and "initial_state" in options:
            check_value(Rule("array", shape=(self.safety_spec.model.state_dim,)), options["initial_state"], "options.initial_state")
        self._state = np.asarray(self._initial_state(options), dtype=float).copy()
        self._episode_over = False
        self.t = 0.0
        self.steps = 0
        self.state_derivative = None
        self._trajectory = [self._state.copy()]
        self._trusted_action = None
        return self._observation(), self._info()

    def step(self, action):
        trusted, self._trusted_action = self._trusted_action, None  # spent by this step, even one that raises
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self._episode_over:
            # Gymnasium leaves stepping past the end undefined; here it is an error, not a silent
            # run past the horizon (whose infos would repeat the episode's summary)
            raise EpisodeOverError(
                f"{type(self).__name__}: the episode ended at t = {self.t:.6g} (terminated or truncated); call reset() before step()"
            )
        action = action if action is trusted else self.check_action(action)
        x = self._state
        u, x_next = self._advance(x, action)
        reward = float(self._reward(x, u, x_next))
        self._state = x_next
        self.t = (self.steps + 1) * self.dt
        self.steps += 1
        self._trajectory.append(x_next.copy())
        terminated = bool(self._terminated(x_next))
        truncated = self.steps >= self.max_steps and not terminated
        self._episode_over = terminated or truncated
        return self._observation(), reward, terminated, truncated, self._info()

    # ------------------------------------------------------------------ rendering
    def _draw(self, ax) -> None:
        """Draw the scene on a matplotlib Axes (subclasses override)."""
        traj = np.asarray(self._trajectory)
        ax.plot(traj[:, 0], traj[:, 1], "k-")

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from safe_envs.rendering import render_frame

        return render_frame(self._draw, f"t = {self.t:.2f} s")
