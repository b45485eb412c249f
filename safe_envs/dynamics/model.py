"""The control-affine model abstraction shared by every scenario and every filter.

A model describes

    ẋ = f(x) + g(x) u  [+ Δ(x) θ]  [+ σ(x) ξ]                       (thesis (2.1), (3.4), (5.1))

with known drift ``f``, input matrix ``g``, an optional parametric regressor ``Δ`` whose
parameters θ are unknown to the controller (Chapter 3), and an optional diffusion ``σ`` driven by
white noise ξ (Chapter 5). All methods accept a leading batch axis: ``x`` of shape ``(..., n)``
returns ``(..., n)`` for ``f``, ``(..., n, m)`` for ``g``, ``(..., n, p)`` for ``Δ`` and
``(..., n, q)`` for ``σ``.

The model a filter receives is the *known* model: the simulated plant may add what the filter must
not know (the true θ*, disturbances, noise realizations), and keeps those to itself.
"""

from __future__ import annotations

import abc

import numpy as np

from safe_envs.expressions import SourceContext
from safe_envs.errors import MissingModelTermError


class ControlAffineModel(abc.ABC):
    """Known control-affine dynamics ẋ = f(x) + g(x)u [+ Δ(x)θ] [+ σ(x)ξ]."""

    state_dim: int
    control_dim: int
    #: number of unknown parameters θ (0: no parametric uncertainty)
    param_dim: int = 0
    #: number of independent noise channels ξ (0: deterministic)
    noise_dim: int = 0

    @abc.abstractmethod
    def f(self, x: np.ndarray) -> np.ndarray:
        """Drift f(x), shape ``(..., n)``."""

    @abc.abstractmethod
    def g(self, x: np.ndarray) -> np.ndarray:
        """Input matrix g(x), shape ``(..., n, m)``."""

    def f_jacobian(self, x: np.ndarray) -> np.ndarray:
        """Exact ∂f/∂x, shape ``(..., n, n)``; needed by higher-order (HO/exponential) CBFs."""
        raise MissingModelTermError(f"{type(self).__name__} does not provide the drift Jacobian ∂f/∂x")

    def g_jacobian(self, x: np.ndarray) -> np.ndarray:
        """Exact ∂g/∂x, shape ``(..., n, m, n)`` (entry [i, j, k] = ∂g_ij/∂x_k)."""
        raise MissingModelTermError(f"{type(self).__name__} does not provide the input-matrix Jacobian ∂g/∂x")

    def regressor(self, x: np.ndarray) -> np.ndarray:
        """Parametric regressor Δ(x), shape ``(..., n, p)`` (thesis (3.4))."""
        raise MissingModelTermError(f"{type(self).__name__} has no parametric regressor Δ(x)")

    def diffusion(self, x: np.ndarray) -> np.ndarray:
        """Diffusion σ(x), shape ``(..., n, q)`` (thesis (5.1))."""
        raise MissingModelTermError(f"{type(self).__name__} is deterministic: it has no diffusion σ(x)")

    def evaluate(self, x: list[float]) -> tuple[list[float], list[list[float]]]:
        """(f(x), g(x)) at one state given as a list of floats (the safety filter's per-step path).

        The compiled filter step calls this for models without :meth:`expressions`; it goes
        through the array methods.
        """
        xa = np.asarray(x, dtype=float)
        return self.f(xa).tolist(), self.g(xa).tolist()

    def evaluate_regressor(self, x: list[float]) -> list[list[float]]:
        """Δ(x) at one state as nested lists of floats (rows over the state), like :meth:`evaluate`."""
        return self.regressor(np.asarray(x, dtype=float)).tolist()

    def expressions(self, x: list[str], code: SourceContext) -> tuple[list[str], list[list[str]]] | None:
        """f(x) and g(x) as Python source in the state variables named ``x``, or None.

        The compiled filter step (:mod:`wrappers.compiled_step`) inlines them and folds the literal
        ``"0.0"``/``"1.0"`` entries away (see :mod:`safe_envs.expressions` for ``code``). None (the
        default): the compiled step calls :meth:`evaluate`.
        """
        return None

    def regressor_expressions(self, x: list[str], code: SourceContext) -> list[list[str]] | None:
        """Δ(x) as Python source, like :meth:`expressions`; None: the compiled step calls :meth:`evaluate_regressor`."""
        return None

    @property
    def has_regressor(self) -> bool:
        return self.param_dim > 0

    @property
    def is_stochastic(self) -> bool:
        return self.noise_dim > 0

    def xdot(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """Deterministic part f(x) + g(x)u [+ Δ(x)θ], batched like the terms themselves."""
        dx = self.f(x) + np.einsum("...ij,...j->...i", self.g(x), u)
        if theta is not None:
            dx = dx + np.einsum("...ij,...j->...i", self.regressor(x), theta)
        return dx
