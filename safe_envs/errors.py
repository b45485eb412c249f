"""Named errors raised by safe-envs.

Every error a user can trigger with bad input derives from :class:`SafeEnvsError`, so a caller can
catch the whole family, and each subclass also derives from the builtin it specializes
(``ValueError``/``KeyError``) so generic handlers keep working.
"""

from __future__ import annotations


class SafeEnvsError(Exception):
    """Base class of every safe-envs error."""


class InvalidActionError(SafeEnvsError, ValueError):
    """An action had the wrong shape, dtype, or non-finite entries."""


class EpisodeOverError(SafeEnvsError, RuntimeError):
    """``step()`` was called after the episode terminated or was truncated, without ``reset()``."""


class ConfigError(SafeEnvsError, ValueError):
    """A configuration (kwargs or YAML) was malformed: unknown key, wrong type, bad value."""


class UnknownNameError(SafeEnvsError, KeyError):
    """A name (filter, agent, study, estimator) that is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly.
        return str(self.args[0]) if self.args else ""


class MissingModelTermError(SafeEnvsError, ValueError):
    """A model or constraint lacks a term a condition needs (regressor, diffusion, Hessian, ∂f/∂x)."""
