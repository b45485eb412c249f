"""LQR gains via scipy's continuous-time algebraic Riccati solver."""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K = R⁻¹BᵀP with P the stabilizing solution of AᵀP + PA − PBR⁻¹BᵀP + Q = 0."""
    P = solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def double_integrator_lqr_gain(Q: np.ndarray, R: np.ndarray, dim: int = 2) -> np.ndarray:
    """LQR gain of the planar double integrator ζ = [p, ṗ], ζ̇ = [[0, I], [0, 0]]ζ + [0; I]μ (Appendix A)."""
    A = np.zeros((2 * dim, 2 * dim))
    A[:dim, dim:] = np.eye(dim)
    B = np.zeros((2 * dim, dim))
    B[dim:, :] = np.eye(dim)
    return lqr_gain(A, B, np.asarray(Q, dtype=float), np.asarray(R, dtype=float))
