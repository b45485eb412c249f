"""What every batched estimator shares: the measured data of one vector-env step, and θ̂ with its
diagonal gain Γ held per sub-env.

A batched estimator is the batched form of one single-env estimator (it is built *from* that
estimator, so it has the same options and gains): its state lives on stacked arrays over the N
sub-envs of a native vector env, ``reset(mask, t, x)`` restarts the masked sub-envs (an autoreset
restarts only the sub-envs that reset) and ``update(mask, measurement)`` advances the masked ones
(the sub-envs that stepped). Every formula is the single estimator's, evaluated row by row on the
sub-envs of the mask, so sub-env i follows the single estimator of a single env with the same data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.estimators.fixed_time import (
    AssumptionError,
    DiagonalGainEstimator,
    diagonal_gain,
)


@dataclass(frozen=True)
class BatchedMeasurement:
    """The data of one vector-env step (:class:`wrappers.cbf.base.Measurement` per sub-env, stacked)."""

    t: np.ndarray  # (N,) time at the start of the step
    x: np.ndarray  # (N, n) state at t
    u: np.ndarray  # (N, m) control applied over [t, t + dt]
    x_next: np.ndarray  # (N, n) state at t + dt
    dt: float
    #: (N, n) the env's perfect rate sensor (true ẋ at (x, u)), or None; read only by estimators named for it
    xdot: np.ndarray | None = None

    def rows(self, idx: np.ndarray) -> BatchedMeasurement:
        """The measurement of the sub-envs ``idx`` only."""
        xdot = None if self.xdot is None else self.xdot[idx]
        return BatchedMeasurement(self.t[idx], self.x[idx], self.u[idx], self.x_next[idx], self.dt, xdot)


class BatchedDiagonalGainEstimator:
    """θ̂ (N, p) and the diagonal of Γ (N, p) per sub-env, with the options of a single
    :class:`~wrappers.estimators.fixed_time.DiagonalGainEstimator` (θ̂(0), Γ or ``"auto"``, k_Γ).

    ``"auto"`` is the single estimator's initial-state rule Γ = k_Γ·‖θ_max − θ_min‖²/(2 min_i h_i(t, x₀))
    (:func:`wrappers.estimators.fixed_time.initial_state_gain`, docs/sources.md §3.3), per sub-env at its
    own x₀ — the same float operations in the same order.
    """

    def __init__(self, single: DiagonalGainEstimator, num_envs: int) -> None:
        self.single = single
        self.name = single.name
        self.spec = single.spec
        self.p = single.p
        self.num_envs = int(num_envs)
        self.theta0 = np.asarray(single.theta0, dtype=float)
        self.theta_lower, self.theta_upper = single.theta_lower, single.theta_upper
        self.theta = np.tile(self.theta0, (self.num_envs, 1))
        self.gamma_diag = np.full((self.num_envs, self.p), np.nan)  # set at reset (it may depend on x₀)
        option = single._gamma_option
        self._auto = isinstance(option, str) and option == "auto"
        self._fixed_gain = None if self._auto else np.diag(diagonal_gain(option, self.p))
        self._width_sq = float(np.sum((self.theta_upper - self.theta_lower) ** 2))

    @property
    def theta_hat(self) -> np.ndarray:
        """(N, p) the current estimates θ̂."""
        return self.theta.copy()

    @property
    def lower(self) -> np.ndarray:
        """The admissible box Θ (lower corner, (p,)); a set-membership estimator overrides it per sub-env."""
        return self.theta_lower

    @property
    def upper(self) -> np.ndarray:
        return self.theta_upper

    def error_bound(self, t: np.ndarray) -> np.ndarray:
        """(N, p) η: infinite unless the estimator gives a bound (the single estimators' default)."""
        return np.full((self.num_envs, self.p), np.inf)

    def error_bound_rate(self, t: np.ndarray) -> np.ndarray:
        """(N, p) η̇."""
        return np.zeros((self.num_envs, self.p))

    def error_bound_accel(self, t: np.ndarray) -> np.ndarray:
        """(N, p) η̈."""
        return np.zeros((self.num_envs, self.p))

    def _reset_gain(self, idx: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Γ and θ̂(0) of the sub-envs ``idx`` at their states x (rows of ``idx`` only)."""
        if self._auto:
            if not self.single.k_gamma > 0:
                raise ConfigError(f"k_gamma must be positive, got {self.single.k_gamma}")
            h0 = np.min(np.stack([np.asarray(c.value(t, x), dtype=float) for c in self.spec.constraints]), axis=0)
            if not np.all(h0 > 0):
                worst = float(np.min(h0))
                raise AssumptionError(f"Γ from the initial state needs x₀ strictly safe (min h(x₀) > 0), got {worst:.4g}")
            gain = float(self.single.k_gamma) * self._width_sq / (2.0 * h0)
            self.gamma_diag[idx] = gain[:, None]
        else:
            self.gamma_diag[idx] = self._fixed_gain
        self.theta[idx] = self.theta0
