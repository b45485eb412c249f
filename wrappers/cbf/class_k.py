"""Extended class-𝒦∞ functions α (thesis Definition 2.2), used in the CBF condition (2.4)."""

from __future__ import annotations

import abc
from typing import Any, Callable

import numpy as np

from safe_envs.expressions import SourceContext, product
from safe_envs.errors import ConfigError


class ClassK(abc.ABC):
    """α: ℝ → ℝ, α(0) = 0, strictly increasing."""

    @abc.abstractmethod
    def __call__(self, h):
        ...

    @abc.abstractmethod
    def derivative(self, h):
        """α'(h), needed when α(h) appears inside a higher-order condition."""

    def expression(self, h: str, code: SourceContext) -> str | None:
        """α(h) as Python source in the variable named ``h`` (inlined by the compiled filter step,
        see :mod:`safe_envs.expressions`), or None (the default) to have the step call α."""
        return None


class Linear(ClassK):
    """α(h) = k·h."""

    def __init__(self, gain: float = 1.0) -> None:
        if not gain > 0:
            raise ConfigError(f"class-K gain must be positive, got {gain}")
        self.gain = float(gain)

    def __call__(self, h):
        return self.gain * h

    def derivative(self, h):
        return self.gain * np.ones_like(h)

    def expression(self, h, code):
        return product(code.constant(self.gain), h)  # k = 1: α(h) = h, exactly

    def __repr__(self) -> str:
        return f"Linear({self.gain})"


class Cubic(ClassK):
    """α(h) = k·h³."""

    def __init__(self, gain: float = 1.0) -> None:
        if not gain > 0:
            raise ConfigError(f"class-K gain must be positive, got {gain}")
        self.gain = float(gain)

    def __call__(self, h):
        return self.gain * h**3

    def derivative(self, h):
        return 3.0 * self.gain * h**2

    def expression(self, h, code):
        return product(code.constant(self.gain), f"{h} ** 3")

    def __repr__(self) -> str:
        return f"Cubic({self.gain})"


class Custom(ClassK):
    """A user-supplied α and (optionally) α'; α'(h) defaults to a central difference."""

    def __init__(self, fn: Callable, derivative: Callable | None = None) -> None:
        self.fn, self._derivative = fn, derivative

    def __call__(self, h):
        return self.fn(h)

    def derivative(self, h):
        if self._derivative is not None:
            return self._derivative(h)
        eps = 1e-6 * (1.0 + np.abs(h))
        return (self.fn(h + eps) - self.fn(h - eps)) / (2 * eps)


def parse_class_k(spec: Any) -> ClassK:
    """Build α from config: a ClassK, a callable, ``"linear:10"``, ``"cubic"``, or ``{"kind": ..., "gain": ...}``."""
    if isinstance(spec, ClassK):
        return spec
    if callable(spec):
        return Custom(spec)
    if isinstance(spec, (int, float)):
        return Linear(float(spec))
    if isinstance(spec, str):
        kind, _, gain = spec.partition(":")
        spec = {"kind": kind, "gain": float(gain) if gain else 1.0}
    if isinstance(spec, dict):
        kinds = {"linear": Linear, "cubic": Cubic}
        kind = spec.get("kind", "linear")
        if kind not in kinds:
            raise ConfigError(f"class-K kind must be one of {sorted(kinds)}, got {kind!r}")
        return kinds[kind](float(spec.get("gain", 1.0)))
    raise ConfigError(f"cannot build a class-K function from {spec!r}")
