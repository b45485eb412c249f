"""The author's per-vehicle QP targets of the centralized intersection controller (docs/intersection.md §Author-code profile).

The thesis's centralized QP (2.28) pulls every a_i toward its nominal a⁰_i and applies the whole
solution. The author's table code differed in two separately switchable ways:

* **zero-target vehicles** (``uCost(4) = 0``, applied even when every vehicle communicates): in the
  shared QP the target of a_k is 0 instead of a⁰_k, so once the QP has braked vehicle k to rest
  nothing pulls it back up to speed;
* **non-communicating vehicles** (``nNon = 1``: vehicle 4): vehicle k solves its own copy of the
  centralized QP — every other vehicle's target 0, every ω in the drift 0 (the author's zeroed
  nominal) — and applies only its own a_k; the others apply theirs from the shared QP.

Every vehicle applies its bounded nominal ω (the QP decides only the accelerations). The step is
"optimal" only if every QP solved was.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.dynamics.multi_bicycle import accel_indices
from safe_envs.errors import ConfigError


class CentralizedQPRoles:
    """Safe control of a centralized intersection filter under the author's per-vehicle QP targets."""

    def __init__(self, env, zero_target: Sequence[int] = (), non_communicating: Sequence[int] = ()) -> None:
        base = env.unwrapped
        n = int(base.n_vehicles)
        for k in (*zero_target, *non_communicating):
            if not 0 <= int(k) < n:
                raise ConfigError(f"vehicle index {k} out of range for {n} vehicles")
        if getattr(env, "estimators", ()) or getattr(env, "observers", ()):
            raise ConfigError("per-vehicle QP roles re-solve the filter's QP, which needs a filter without estimators or stateful conditions")
        self.env = env
        self.accel = accel_indices(n)
        self.zero_target = tuple(int(k) for k in zero_target)
        self.non_communicating = tuple(int(k) for k in non_communicating)

    @property
    def active(self) -> bool:
        return bool(self.zero_target or self.non_communicating)

    def control(self, t: float, x: np.ndarray, u_nominal: np.ndarray) -> tuple[np.ndarray, dict]:
        """(applied u, diagnostics of the shared QP with ``status`` the worst over every QP solved)."""
        target = np.array(u_nominal, dtype=float)
        for k in self.zero_target:
            target[self.accel[k]] = 0.0
        u, diag = self.env.filter(t, x, target)
        u = u.copy()
        statuses = [diag["status"]]
        for k in self.non_communicating:
            own = np.zeros_like(target)
            own[self.accel[k]] = u_nominal[self.accel[k]]
            u_k, diag_k = self.env.filter(t, x, own)
            u[self.accel[k]] = u_k[self.accel[k]]
            statuses.append(diag_k["status"])
        diag = dict(diag, status=next((s for s in statuses if s != "optimal"), "optimal"), u_nominal=np.asarray(u_nominal, float).copy(), u_safe=u.copy())
        return u, diag

    def step(self, u_nominal: np.ndarray):
        """One env step under the roles: the filter's QPs, then the plant (``info["safety"]`` as the filter's)."""
        base = self.env.unwrapped
        u, diag = self.control(base.t, base.state, u_nominal)
        obs, reward, terminated, truncated, info = self.env.env.step(base.control_to_action(u))
        info["safety"] = diag
        return obs, reward, terminated, truncated, info
