"""Mapping actions through the wrappers between a filter and its env.

A :class:`~wrappers.filter.SafetyFilter` decides a physical control u, but the agent acts in the
action space of the wrapper chain directly below the filter (e.g. a ``RescaleAction``). The chain
maps the agent's action down to u (each action wrapper's ``action``, then the env's own
normalization) and the safe u back up (the env's inverse, then each wrapper's inverse), so the
filter is correct under any invertible action wrapper and refuses the others by name.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import ClipAction, RescaleAction

from safe_envs.errors import ConfigError


def _inverse(wrapper: gym.ActionWrapper) -> Callable[[np.ndarray], np.ndarray]:
    """The map from the wrapped env's action back to ``wrapper``'s action space."""
    if isinstance(wrapper, ClipAction):
        return lambda a: a  # a control the filter produced lies inside the bounds: clipping is the identity there
    if isinstance(wrapper, RescaleAction):
        outer, inner = wrapper.action_space, wrapper.env.action_space
        scale = (outer.high - outer.low) / (inner.high - inner.low)
        return lambda a: outer.low + (np.asarray(a, dtype=float) - inner.low) * scale
    reverse = getattr(wrapper, "reverse_action", None)
    if callable(reverse):
        return reverse
    raise ConfigError(
        f"the safety filter must map its safe control back through {type(wrapper).__name__}, which has no inverse "
        f"(define reverse_action on it, or put the filter below it: wrap make_filter(env, ...) instead)"
    )


class ActionChain:
    """``to_control(action)`` and ``to_action(u)`` through the wrappers below a filter."""

    def __init__(self, env: gym.Env) -> None:
        self.base = env.unwrapped
        #: the base env's trusted-input path (``SafeControlEnv.trust_next_action``), if it has one
        self._trust: Callable[[np.ndarray], None] | None = getattr(self.base, "trust_next_action", None)
        self._down: list[Callable[[Any], Any]] = []
        self._up: list[Callable[[np.ndarray], np.ndarray]] = []
        layer = env
        while isinstance(layer, gym.Wrapper):
            if isinstance(layer, gym.ActionWrapper):
                self._down.append(layer.action)
                self._up.insert(0, _inverse(layer))
            layer = layer.env

    def to_control(self, action: Any) -> np.ndarray:
        """The physical control of an action in the top wrapper's space, validated by the base env's
        ``check_action`` (the filter's outer boundary: NaN, inf, wrong shapes and non-numbers fail here)."""
        for down in self._down:
            action = down(action)
        base = self.base
        return base.action_to_control(base.check_action(action))

    def to_action(self, u: np.ndarray) -> Any:
        """The action, in the top wrapper's space, whose physical control is ``u``."""
        action = self.base.control_to_action(u)
        for up in self._up:
            action = up(action)
        return action

    def to_trusted_action(self, u: np.ndarray) -> Any:
        """:meth:`to_action` of a control the filter computed from a validated action (finite, of the
        control's shape), offered to the base env's trusted-input path: the env then skips validating
        the action again if it arrives as this very object, i.e. when no action wrapper maps it on
        the way down (any that does hands the env a new array, which it validates as always)."""
        action = self.to_action(u)
        if self._trust is not None:
            self._trust(action)
        return action
