"""The estimator protocol: objects updated once per step from measured data.

Estimators (the Chapter 3–4 adaptation laws and the literature baselines) keep their own filter
states and are queried by robust-adaptive conditions for the estimate θ̂ and its error bound
η(t) (componentwise, ‖θ̃_i‖ ≤ η_i(t)). They never read the plant's hidden truth; the one
exception, the thesis's "perfect rate measurement" scheme, reads ``Measurement.xdot`` and must
say so in its name.
"""

from __future__ import annotations

import abc

import numpy as np

from wrappers.cbf.base import Measurement


class Estimator(abc.ABC):
    """An online parameter estimator."""

    name: str = "estimator"

    @abc.abstractmethod
    def reset(self, t: float, x: np.ndarray) -> None:
        """Re-initialize at the start of an episode."""

    @abc.abstractmethod
    def update(self, measurement: Measurement) -> None:
        """Advance the estimator by one step of measured data."""

    @property
    @abc.abstractmethod
    def theta_hat(self) -> np.ndarray:
        """The current estimate θ̂."""

    def error_bound(self, t: float) -> np.ndarray:
        """η(t): componentwise bound on |θ̂ − θ*| (infinite if the estimator gives none)."""
        return np.full(np.shape(self.theta_hat), np.inf)

    def error_bound_rate(self, t: float) -> np.ndarray:
        """η̇(t)."""
        return np.zeros(np.shape(self.theta_hat))
