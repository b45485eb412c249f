"""Batched forms of the quadrotor study's estimators (:mod:`wrappers.estimators.state_predictor`) per sub-env
of a native vector env (the ``sp-cbf`` and ``robust-cbf`` filters on a scenario that has one, e.g.
ShootTheGap-v0):

* the SP estimator (:class:`~wrappers.estimators.state_predictor.StatePredictorEstimator`) is law (3.35) on
  the state predictor (3.26)–(3.32) with the quadrotor's defaults; its single update runs on floats in the
  order of the parent's array update, so its batched form is
  :class:`~wrappers.estimators.fixed_time_batched.BatchedRegressionFixedTimeEstimator` built from it;
* :class:`BatchedFrozenEstimate` — no adaptation ("0-CW"): θ̂ ≡ θ̂(0), η ≡ the width of Θ or 0, Γ per
  sub-env (it sets the constant shrink ½ϑᵀΓ⁻¹ϑ).
"""

from __future__ import annotations

import numpy as np

from wrappers.estimators.base_batched import (
    BatchedDiagonalGainEstimator,
    BatchedMeasurement,
)
from wrappers.estimators.state_predictor import FrozenEstimate


class BatchedFrozenEstimate(BatchedDiagonalGainEstimator):
    """:class:`~wrappers.estimators.state_predictor.FrozenEstimate` per sub-env."""

    def __init__(self, single: FrozenEstimate, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self._eta = single._eta

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if idx.size:
            self._reset_gain(idx, t[idx], x[idx])

    def update(self, mask: np.ndarray, measurement: BatchedMeasurement) -> None:
        """Ċ_d = 0: nothing to do."""

    def error_bound(self, t: np.ndarray) -> np.ndarray:
        return np.full((self.num_envs, self.p), self._eta)

    @classmethod
    def from_single(cls, single: FrozenEstimate, num_envs: int) -> BatchedFrozenEstimate:
        return cls(single, num_envs)
