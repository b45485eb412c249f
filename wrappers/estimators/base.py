"""The estimator protocol: objects updated once per step from measured data.

Estimators (the Chapter 3–4 adaptation laws and the literature baselines) keep their own filter
states and are queried by robust-adaptive conditions for the estimate θ̂ and its error bound
η(t) (componentwise, ‖θ̃_i‖ ≤ η_i(t)). They never read the plant's hidden truth; the one
exception, the thesis's "perfect rate measurement" scheme, reads ``Measurement.xdot`` and must
say so in its name.
"""

from __future__ import annotations

import abc
import functools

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

    # Float forms, read every step by the compiled filter step (wrappers/compiled_step.py), where a
    # numpy call on a 2-vector costs more than the row it feeds. Each returns exactly the values of
    # its array method; the defaults convert those, estimators override them with float arithmetic.
    def theta_hat_floats(self) -> list[float]:
        """:attr:`theta_hat` as a list of floats."""
        return np.asarray(self.theta_hat, dtype=float).tolist()

    def error_bound_floats(self, t: float) -> tuple[list[float], list[float]]:
        """(η(t), η̇(t)): :meth:`error_bound` and :meth:`error_bound_rate` as lists of floats."""
        return np.asarray(self.error_bound(t), dtype=float).tolist(), np.asarray(self.error_bound_rate(t), dtype=float).tolist()

    def error_bound_accel_floats(self, t: float) -> list[float]:
        """η̈(t) as a list, for estimators with ``error_bound_accel`` (Remark 3.7 rows)."""
        return np.asarray(self.error_bound_accel(t), dtype=float).tolist()

    def box_floats(self) -> tuple[list[float], list[float]]:
        """The admissible box (``lower``, ``upper``) as lists, for estimators that have one."""
        return np.asarray(self.lower, dtype=float).tolist(), np.asarray(self.upper, dtype=float).tolist()

    def fixed_box_floats(self) -> tuple[list[float], list[float]] | None:
        """:meth:`box_floats` when the box never moves (then the compiled step writes it as constants), else None."""
        return None

    def fixed_error_bound_floats(self) -> tuple[list[float], list[float], list[float]] | None:
        """(η, η̇, η̈) when the error bound is the same at every t of every episode (then the compiled step
        writes it as constants, and a shrink ½ηᵀΓ⁻¹η of an η ≡ 0 not at all), else None."""
        return None

    def gamma_inverse_floats(self) -> list[float]:
        """diag(Γ)⁻¹ as a list, for estimators with a diagonal gain ``gamma``."""
        return (1.0 / np.diag(self.gamma)).tolist()

    def gamma_inverse_trace(self) -> float:
        """Tr(Γ⁻¹), for estimators with a diagonal gain ``gamma``."""
        return float(np.sum(1.0 / np.diag(self.gamma)))


STEP_FLOATS = ("eta", "eta_rate", "theta_hat", "gamma_inverse", "gamma_inverse_trace", "lower", "upper")
"""The layout of :meth:`~wrappers.estimators.fixed_time.DiagonalGainEstimator.step_floats`: these
forms in this order, p entries each (one for the trace Tr(Γ⁻¹))."""


def step_float_index(name: str, i: int, p: int) -> int:
    """The position of entry ``i`` of the float form ``name`` (:data:`STEP_FLOATS`) in a step-floats tuple."""
    k = STEP_FLOATS.index(name)
    return k * p + i if k <= STEP_FLOATS.index("gamma_inverse_trace") else k * p + i - (p - 1)


def refreshes_step_floats(method):
    """Mark an estimator's ``reset(t, x)`` or ``update(measurement)`` as ending with the refresh of its
    step-floats snapshot (``_publish_floats(t)``, at the reset time or at the time after the
    measured step): the estimator then pushes its per-step floats once per update, and the
    compiled filter step reads one prebuilt tuple per step instead of calling the float forms.

    The compiled step reads the snapshot only from an estimator whose class's ``reset`` and
    ``update`` both carry this mark (:func:`reads_step_floats`), so a subclass that overrides
    either without it is read through the separate float forms, never through a stale snapshot."""

    if method.__name__ == "reset":

        @functools.wraps(method)
        def reset(self, t, x):
            method(self, t, x)
            self._publish_floats(float(t))

        reset.refreshes_step_floats = True
        return reset

    @functools.wraps(method)
    def update(self, measurement):
        method(self, measurement)
        self._publish_floats(measurement.t + measurement.dt)

    update.refreshes_step_floats = True
    return update


def reads_step_floats(estimator) -> bool:
    """Whether the compiled step may read ``estimator.step_floats(t)`` (see :func:`refreshes_step_floats`)."""
    cls = type(estimator)
    return hasattr(estimator, "step_floats") and all(getattr(getattr(cls, m, None), "refreshes_step_floats", False) for m in ("reset", "update"))
