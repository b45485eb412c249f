"""Batched forms of the Chapter-5 conditions: one row per sub-env of a native vector env.

:class:`BatchedStochasticCBF` (5.6) and :class:`BatchedRiskAwareCBF` (5.12)–(5.13) are built on the
same row functions as the single-env conditions of :mod:`wrappers.cbf.stochastic`, so a batched
step equals N single-env filter steps. The vector front-end (:mod:`wrappers.vector_filter`) solves
their rows in closed form over the batch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.stochastic import RiskAwareParameters, RiskAwareSpec, RiskSpecificationError, parse_barrier, racbf_row, resolve_eta, scbf_row


class BatchedStochasticCBF:
    """The S-CBF row (5.6) for every sub-env (see :class:`wrappers.cbf.stochastic.StochasticCBF`)."""

    name = "s-cbf"

    def __init__(self, constraint_name: str | None = None, alpha: float = 0.1, beta: float = 0.01, barrier: Any = "complement") -> None:
        self.constraint_name = constraint_name
        self.alpha, self.beta = float(alpha), float(beta)
        self.barrier_spec = barrier

    def bind(self, spec, num_envs: int) -> None:
        self.barrier = parse_barrier(_one_constraint(spec, self.constraint_name), self.barrier_spec)
        self.model = spec.model
        self.label = f"{self.name}:{self.barrier.name}"

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Stateless."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, m), b (N,), diagnostic value B (N,))."""
        return scbf_row(self.barrier, t, x, f, g, self.model.diffusion(x), self.alpha, self.beta)

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """Stateless."""


class BatchedRiskAwareCBF(RiskAwareParameters):
    """The RA-CBF row (5.12)–(5.13) for every sub-env, each with its own I_L (5.11) and γ.

    Same parameters as :class:`wrappers.cbf.stochastic.RiskAwareCBF`; ``eta`` as a number, a list
    per level or ``"analytic"``.
    """

    name = "ra-cbf"

    def bind(self, spec, num_envs: int) -> None:
        self.barrier = parse_barrier(_one_constraint(spec, self.constraint_name), self.barrier_spec)
        self.model = spec.model
        self.label = f"{self.name}:{self.barrier.name}"
        self.risk = RiskAwareSpec(self.rho_d, resolve_eta(self.eta_spec, self.barrier, spec.model, self.levels), self.levels, self.horizon, self.convention)
        self._levels = np.asarray(self.levels)
        k = len(self.levels)
        self.drift_integral = np.zeros(num_envs)
        self.gamma_now = np.full(num_envs, np.nan if self.gamma is None else self.gamma)
        self.margins = np.zeros((num_envs, k))
        if self.gamma is not None:
            self.margins[:] = self.risk.check(self.gamma)
        self._drift = self._lg = None

    @property
    def eta(self) -> tuple[float, ...]:
        return self.risk.eta

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """I_L = 0 and γ = B(x₀) (unless given) for the masked sub-envs; admissibility checked per distinct γ."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        b0 = self.barrier.value(t[idx], x[idx])
        if self.gamma is None:
            gammas, inverse = np.unique(b0, return_inverse=True)
            margins = np.stack([self.risk.check(float(gm)) for gm in gammas])
            self.gamma_now[idx] = b0
            self.margins[idx] = margins[inverse.ravel()]
        elif np.any(b0 > self.gamma + 1e-12):
            raise RiskSpecificationError(f"B(x₀) = {float(b0.max()):.6g} exceeds γ = {self.gamma} (5.5)")
        self.drift_integral[idx] = 0.0

    def row(self, t, x, f, g):
        """(a (N, m), b (N,), diagnostic value h(I_L) (N,)); keeps L_f B, L_g B for :meth:`observe`."""
        a, b, h, self._drift, self._lg = racbf_row(
            self.barrier, t, x, f, g, self.drift_integral, self.gamma_now, self._levels, self.margins, self.alpha
        )
        return a, b, h

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """I_L ← I_L + Δt·(L_f B + L_g B·u) for the sub-envs that stepped (5.11)."""
        rate = self._drift + np.einsum("ij,ij->i", self._lg, u)
        self.drift_integral += np.where(stepped, dt * rate, 0.0)


def _one_constraint(spec, name):
    if name is None:
        if len(spec.constraints) != 1:
            raise ConfigError(f"a batched filter has one row: name one constraint of {list(spec.names)}")
        return spec.constraints[0]
    return spec.constraint(name)
