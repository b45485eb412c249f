"""Data-driven (EDMD) Koopman baselines of thesis §4.4.2 on a sliding window of samples.

* :class:`DataDrivenKoopmanMatrix` — DD-KM ([119]): the Koopman matrix U solves
  ψᵀ(x_k)U = ψᵀ(x_{k+1}) (4.25) in least squares over the last ``window`` sample pairs,
  U = P_X† P_Y, and the generator is L = log(U)/Δt (4.27) (principal matrix logarithm, real part).
* :class:`DataDrivenKoopmanGenerator` — DD-KG ([122], EDMD on the generator): Lᵀψ(x) = ψ̇ (4.26)
  in least squares, L = P_X† Ṗ with ψ̇_k ≈ (ψ(x_{k+1}) − ψ(x_k))/Δt, the finite difference of the
  lifted states. The thesis's author never implemented DD-KG; this is our implementation from the
  method's definition (docs/koopman.md §Differences).

Both reconstruct d̂ by (4.41) like the FxT law and give no error bound: they are "naive" (d̂
taken as exact). Samples are the measured states (the env's noisy sensor reading when given);
the fit is redone every ``refit_every`` steps once the window holds more pairs than the basis has
functions (before that L̂ = 0).
"""

from __future__ import annotations

import abc
import warnings
from collections import deque

import numpy as np
import scipy.linalg

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.koopman import DisturbanceEstimator, make_basis


def koopman_matrix(PX: np.ndarray, PY: np.ndarray) -> np.ndarray:
    """U = P_X† P_Y: the least-squares solution of ψᵀ(x_k)U = ψᵀ(x_{k+1}) over the rows (4.25)."""
    return np.linalg.lstsq(PX, PY, rcond=None)[0]


LOGM_NORM_SEED = 0
"""Seed of numpy's legacy global generator while :func:`reproducible_logm` runs (see there)."""


def reproducible_logm(U: np.ndarray) -> np.ndarray:
    """``scipy.linalg.logm(U)`` as a deterministic function of U, leaving ``np.random`` as it was.

    scipy's logm (inverse scaling and squaring, Al-Mohy & Higham 2012) picks the number of square roots
    and the Padé degree from estimates of ‖(T − I)^p‖₁, p = 2…5 (T the Schur factor), made by
    ``scipy.sparse.linalg.onenormest``, the Higham–Tisseur block estimator, whose starting and resampled
    columns are random ±1 vectors drawn from numpy's *legacy global* generator (``np.random.randint``).
    So the result depended on that generator's state (unseeded in a fresh process; advanced by every
    call), in the last bits or, where an estimate crosses a threshold, more; and DD-KM drew from a
    generator the env does not own. Here the global generator is seeded with :data:`LOGM_NORM_SEED` for
    the call and the caller's state is restored after it: the same U gives the same bits, whatever ran
    before (thread settings do not matter: tests/test_koopman_determinism.py).
    """
    saved = np.random.get_state()
    try:
        np.random.seed(LOGM_NORM_SEED)
        return scipy.linalg.logm(U)
    finally:
        np.random.set_state(saved)


def generator_from_matrix(U: np.ndarray, dt: float) -> np.ndarray | None:
    """L = log(U)/Δt (4.27), the real part of the principal logarithm; None if it does not exist.

    A deterministic function of U (:func:`reproducible_logm`)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy: "logm result may be inaccurate", "input matrix is exactly singular"
        try:
            logU = reproducible_logm(U)
        except (ValueError, np.linalg.LinAlgError):
            return None
    L = np.real(logU) / dt
    return L if np.all(np.isfinite(L)) else None


class _WindowedKoopman(DisturbanceEstimator):
    """A window of lifted samples ψ(x_k) refitted every ``refit_every`` steps."""

    def __init__(self, spec: SafetySpec, basis: str = "sinusoid", basis_options: dict | None = None, window: int = 500, refit_every: int = 1, sensor=None) -> None:
        if int(window) < 2 or int(refit_every) < 1:
            raise ConfigError(f"window must be ≥ 2 and refit_every ≥ 1, got {window}, {refit_every}")
        self.spec = spec
        self.basis = make_basis(basis, spec.model.state_dim, basis_options)
        self.window, self.refit_every, self.sensor = int(window), int(refit_every), sensor
        N = self.basis.size
        self._L = np.zeros((N, N))
        self._u_last = np.zeros(spec.model.control_dim)
        self._lifted: deque = deque(maxlen=self.window + 1)  # the last `window` pairs (ψ(x_k), ψ(x_{k+1}))
        self._count = 0

    @property
    def generator(self):
        return self._L

    def reset(self, t, x):
        self._L = np.zeros_like(self._L)
        self._u_last = np.zeros_like(self._u_last)
        self._lifted.clear()
        self._count = 0

    def update(self, m: Measurement) -> None:
        x = np.asarray(self.sensor.x, dtype=float) if self.sensor is not None else m.x
        self._lifted.append(self.basis.values(x))
        self._u_last = np.asarray(m.u, dtype=float).copy()
        self._count += 1
        if len(self._lifted) > self.basis.size + 1 and self._count % self.refit_every == 0:
            P = np.asarray(self._lifted)
            L = self._fit(P[:-1], P[1:], m.dt)
            if L is not None:
                self._L = L

    @abc.abstractmethod
    def _fit(self, PX: np.ndarray, PY: np.ndarray, dt: float) -> np.ndarray | None:
        """L̂ from the window's lifted samples (rows of P_X: ψ(x_k), of P_Y: ψ(x_{k+1})), or None to keep the last."""


class DataDrivenKoopmanMatrix(_WindowedKoopman):
    """DD-KM: EDMD Koopman matrix over the window, generator by (4.27)."""

    name = "dd-km"

    def _fit(self, PX, PY, dt):
        return generator_from_matrix(koopman_matrix(PX, PY), dt)


class DataDrivenKoopmanGenerator(_WindowedKoopman):
    """DD-KG: EDMD on the generator with finite differences of the lifted states."""

    name = "dd-kg"

    def _fit(self, PX, PY, dt):
        return np.linalg.lstsq(PX, (PY - PX) / dt, rcond=None)[0]  # P_X† (P_Y − P_X)/Δt
