"""Constraint types h_i(t, x) ≥ 0 with exact derivatives: every barrier the scenarios publish.

* :mod:`~safe_envs.constraints.base` — the function protocol (value, ∂/∂x, ∂/∂t, Hessian, expression).
* :mod:`~safe_envs.constraints.geometric` — ellipse exteriors (3.59), quadratic goal functions.
* :mod:`~safe_envs.constraints.speed` — speed limits and envelopes (2.28c).
* :mod:`~safe_envs.constraints.collision` — pair distances h0_ij (2.13) between planar bodies.
* :mod:`~safe_envs.constraints.future_focused`, :mod:`~safe_envs.constraints.turning` — the
  future-focused transformations of h0 (2.17)–(2.23) and the turning prediction (2.16).
"""

from safe_envs.constraints.base import Constraint, FunctionConstraint, ScalarFunction
from safe_envs.constraints.geometric import EllipseExterior, QuadraticForm

__all__ = ["ScalarFunction", "Constraint", "FunctionConstraint", "EllipseExterior", "QuadraticForm"]
