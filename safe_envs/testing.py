"""Finite-difference checks of exact derivatives — for our tests and for users' own constraints."""

from __future__ import annotations

from typing import Callable

import numpy as np


def numerical_jacobian(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of fn at x: shape fn(x).shape + x.shape."""
    x = np.asarray(x, dtype=float)
    f0 = np.asarray(fn(x), dtype=float)
    out = np.zeros(f0.shape + x.shape)
    for i in np.ndindex(x.shape):
        dx = np.zeros_like(x)
        dx[i] = eps
        out[(...,) + i] = (np.asarray(fn(x + dx)) - np.asarray(fn(x - dx))) / (2 * eps)
    return out


def relative_error(exact: np.ndarray, approx: np.ndarray) -> float:
    exact, approx = np.asarray(exact, float), np.asarray(approx, float)
    return float(np.max(np.abs(exact - approx)) / (1.0 + np.max(np.abs(exact))))


def constraint_derivative_errors(constraint, t: float, x: np.ndarray, eps: float = 1e-6, hessian: bool = True) -> dict:
    """Relative errors of ∂h/∂x, ∂h/∂t and (if provided and asked) ∂²h/∂x² against central differences."""
    from safe_envs.errors import MissingModelTermError

    errors = {
        "grad": relative_error(constraint.grad(t, x), numerical_jacobian(lambda y: constraint.value(t, y), x, eps)),
        "time": relative_error(
            constraint.time_derivative(t, x),
            (constraint.value(t + eps, x) - constraint.value(t - eps, x)) / (2 * eps),
        ),
    }
    if hessian:
        try:
            H = constraint.hessian(t, x)
        except MissingModelTermError:
            return errors
        errors["hessian"] = relative_error(H, numerical_jacobian(lambda y: constraint.grad(t, y), x, eps))
    return errors
