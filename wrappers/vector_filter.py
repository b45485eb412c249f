"""Batched safety filters for native vector envs: the CBF rows of every sub-env, solved exactly over the batch.

Each step every sub-env's QP is

    min ½(u − u_nom)ᵀW(u − u_nom)   s.t.   A u ≥ b  (k rows),   u_min ≤ u ≤ u_max      (thesis (2.7), (5.8), W diagonal)

With one row (k = 1) :func:`wrappers.qp.solve_one_row_box_batch` solves it in closed form for the
whole batch (any number of controls); with several rows :func:`wrappers.qp.batched.solve_rows_box_batch`
solves it exactly by active-set enumeration (a case split for two controls, KKT working sets of
:mod:`wrappers.qp.batched_kkt` for more). The rows come from a batched
condition: (5.6) or (5.12)–(5.13) (:mod:`wrappers.cbf.stochastic_batched`, one row) or the standard
CBF rows (2.4) (:mod:`wrappers.cbf.zeroing_batched`, one row per constraint), each built on the same
row functions as its single-env condition, so a batched step equals N single-env filter steps.

A batched condition has ``bind(spec, num_envs)``, ``reset(mask, t, x)``, ``observe(stepped, dt, u)``
and ``row(t, x, f, g)`` returning ``(a, b, values)``: a (N, m), b (N,), values (N,) for one row
(``label`` names it), or a (N, k, m), b (N, k), values (N, k) for k rows (``labels`` names them).

The vector env must expose ``state`` (N, n), ``t`` (N,), ``safety_spec``, ``dt``, ``config``,
``pending_reset`` (sub-envs the next step resets, NEXT_STEP autoreset), ``check_actions``,
``action_to_control`` and ``control_to_action`` (see :mod:`safe_envs.vector.stochastic_robot`).

Diagnostics (``info["safety"]``, arrays over sub-envs): ``u_nominal``, ``u_safe``, ``intervened``,
``status``, ``fallback``, ``solve_time_s`` (the whole batch), ``conditions`` {label: {"value",
"residual", "slack"}}; when sub-envs end, ``info["safety_episode"]`` holds their totals (masked by
``info["_safety_episode"]``). On an infeasible QP the fallback applies per sub-env: ``"nominal"``,
``"zero"``, ``"raise"`` or ``"relax"``. One row: ``"relax"`` is the limit of the single-env relax
fallback as its slack weight grows (the box point that does most for the row, i.e. each u_j at the
bound the sign of a_j favours, u_j = clip(u_nom_j) where a_j = 0). Several rows: ``"relax"`` is the
single-env relax fallback itself (every row softened by a slack penalized by ``relax_weight``·s²),
solved by daqp for the infeasible sub-envs only; its slacks are reported.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from wrappers.diagnostics import EpisodeTotals, intervened, safety_info
from wrappers.fallback import InfeasibleQPError
from wrappers.qp import make_solver, solve_one_row_box_batch
from wrappers.qp.batched import solve_rows_box_batch

BATCH_FALLBACKS = ("relax", "nominal", "zero", "raise")


class VectorSafetyFilter(gym.vector.VectorWrapper):
    """Minimally modify every sub-env's nominal action so that its CBF rows hold (exact batch QP)."""

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        condition,
        *,
        control_weights=None,
        fallback: str = "relax",
        relax_weight: float = 1e6,
        record_timing: bool = True,
        name: str = "cbf",
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        for attr in ("state", "t", "safety_spec", "pending_reset", "check_actions"):
            if not hasattr(type(base), attr) and not hasattr(base, attr):
                raise ConfigError(f"VectorSafetyFilter needs a safe-envs native vector env (missing {attr!r}), got {type(base).__name__}")
        if fallback not in BATCH_FALLBACKS:
            raise ConfigError(f"batched fallback must be one of {BATCH_FALLBACKS}, got {fallback!r}")
        self.base = base
        self.spec_ = base.safety_spec
        self.condition = condition
        self.name = name
        self.fallback = fallback
        self.relax_weight = float(relax_weight)
        self.record_timing = bool(record_timing)
        n, m = base.num_envs, self.spec_.model.control_dim
        w = np.ones(m) if control_weights is None else np.asarray(control_weights, dtype=float)
        if w.shape != (m,) or np.any(w <= 0):
            raise ConfigError(f"control_weights must be {m} positive numbers, got {control_weights}")
        self._w = w
        self._d = np.broadcast_to(w, (n, m))
        self._lo, self._hi = self.spec_.input_bounds.lower, self.spec_.input_bounds.upper
        condition.bind(self.spec_, n)
        labels = tuple(condition.labels) if hasattr(condition, "labels") else (condition.label,)
        #: a multi-row condition that binds to a single row takes the one-row closed form too
        self._squeeze = hasattr(condition, "labels") and len(labels) == 1
        self._label = labels[0]
        #: row labels of a multi-row condition; None for one row (closed-form path)
        self.labels: tuple[str, ...] | None = labels if len(labels) > 1 else None
        self._relax_solver = make_solver("daqp") if self.labels is not None else None
        self.totals = EpisodeTotals(n)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        mask = np.ones(self.base.num_envs, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        self.condition.reset(mask, self.base.t, self.base.state)
        self.totals.reset(mask)
        return obs, info

    def filter(self, t: np.ndarray, x: np.ndarray, u_nominal: np.ndarray):
        """Safe controls (N, m), feasibility mask, the rows (a, b), their diagnostic values, the
        fallback's slacks (N, k) or None, and the solve time."""
        model = self.spec_.model
        a, b, values = self.condition.row(t, x, model.f(x), model.g(x))
        if self._squeeze:
            a, b, values = a[:, 0], b[:, 0], values[:, 0]
        start = time.perf_counter()
        if self.labels is None:
            u, feasible = solve_one_row_box_batch(self._d, u_nominal, a, b, self._lo, self._hi)
        else:
            u, feasible = solve_rows_box_batch(self._d, u_nominal, a, b, self._lo, self._hi)
        elapsed = time.perf_counter() - start
        slack = None
        if not feasible.all():
            u, slack = self._fallback(u, feasible, u_nominal, a, b)
        return u, feasible, a, b, values, slack, elapsed

    def _fallback(self, u, feasible, u_nominal, a, b):
        bad = ~feasible
        if self.fallback == "raise":
            raise InfeasibleQPError(f"{self.name}: batched QP infeasible for {int(bad.sum())} sub-envs")
        clipped = np.minimum(np.maximum(u_nominal, self._lo), self._hi)
        zero = np.broadcast_to(np.minimum(np.maximum(0.0, self._lo), self._hi), u.shape)
        slack = None
        if self.fallback == "relax" and self.labels is None:
            best = np.where(a > 0, self._hi, np.where(a < 0, self._lo, clipped))
        elif self.fallback == "relax":
            best, slack = self._relaxed(bad, u_nominal, a, b, zero)
        elif self.fallback == "zero":
            best = zero
        else:
            best = clipped
        u[bad] = best[bad]
        return u, slack

    def _relaxed(self, bad, u_nominal, a, b, zero):
        """The single-env relax fallback for the infeasible sub-envs: min ½(u−u_nom)ᵀW(u−u_nom) + ½·w·‖s‖²
        s.t. A u + s ≥ b, s ≥ 0, u in the box (daqp, one problem each); "zero" where even that fails."""
        num, k = b.shape
        m = self._w.size
        best = np.array(zero)
        slack = np.full((num, k), np.nan)
        P = np.zeros((m + k, m + k))
        P[:m, :m] = np.diag(self._w)
        P[m:, m:] = np.eye(k) * self.relax_weight
        lb = np.concatenate([self._lo, np.zeros(k)])
        ub = np.concatenate([self._hi, np.full(k, np.inf)])
        for i in np.flatnonzero(bad):
            A2 = np.hstack([a[i], np.eye(k)])
            q = np.concatenate([-self._w * u_nominal[i], np.zeros(k)])
            sol = self._relax_solver.solve(P, q, A2, b[i], lb, ub)
            if sol.status == "optimal":
                best[i], slack[i] = sol.x[:m], sol.x[m:]
        return best, slack

    def _conditions_info(self, a, b, u, values, feasible, slack) -> dict[str, dict[str, Any]]:
        if self.labels is None:
            residual = np.einsum("ij,ij->i", a, u) - b
            return {self._label: {"value": values, "residual": np.where(feasible, residual, np.nan), "slack": None}}
        residual = np.einsum("ikj,ij->ik", a, u) - b
        residual = np.where(feasible[:, None], residual, np.nan)
        return {
            label: {"value": values[:, r], "residual": residual[:, r], "slack": None if slack is None else slack[:, r]}
            for r, label in enumerate(self.labels)
        }

    def step(self, actions):
        base = self.base
        u_nom = base.action_to_control(base.check_actions(actions))
        resetting = base.pending_reset.copy()
        stepped = ~resetting
        x, t = base.state, base.t
        u, feasible, a, b, values, slack, elapsed = self.filter(t, x, u_nom)
        clipped = np.minimum(np.maximum(u_nom, self._lo), self._hi)
        u[resetting] = clipped[resetting]
        obs, reward, terminated, truncated, info = self.env.step(base.control_to_action(u))
        self.condition.observe(stepped, base.dt, u)
        if resetting.any():
            self.condition.reset(resetting, base.t, base.state)
            self.totals.reset(resetting)
        changed = stepped & intervened(u, clipped)
        infeasible = stepped & ~feasible
        self.totals.add(changed, infeasible, info["cost"], stepped)
        info["safety"] = safety_info(
            u_nom,
            u,
            changed,
            np.where(feasible | resetting, "optimal", "infeasible"),
            np.where(infeasible, self.fallback, None) if infeasible.any() else np.full(base.num_envs, None, dtype=object),
            elapsed if self.record_timing else None,
            self._conditions_info(a, b, u, values, feasible, slack),
        )
        info["_safety"] = np.ones(base.num_envs, dtype=bool)
        done = terminated | truncated
        if done.any():
            info["safety_episode"] = self.totals.snapshot()
            info["_safety_episode"] = done
        return obs, reward, terminated, truncated, info


def make_vector_filter(env: gym.vector.VectorEnv, name: str, **options: Any) -> VectorSafetyFilter:
    """The batched filter ``name`` on a native vector env: the registry's plan, whose conditions must
    have batched forms (the plan functions build them when handed a vector env)."""
    from wrappers.registry import make_plan

    if getattr(env.unwrapped, "template", None) is None:
        raise ConfigError(
            f"batched filters need a safe-envs native vector env (vectorization_mode='vector_entry_point'), got "
            f"{type(env.unwrapped).__name__}; to filter each sub-env of a sync/async vector env instead, pass "
            f"wrappers=[lambda env: make_filter(env, {name!r})] to gymnasium.make_vec"
        )
    plan = make_plan(env, name, **options)
    if len(plan.conditions) != 1 or not hasattr(plan.conditions[0], "row"):
        raise ConfigError(
            f"filter {name!r} has no batched form (a batched filter is one batched condition per sub-env: cbf, s-cbf, ra-cbf); "
            f"to filter each sub-env of a sync/async vector env instead, pass "
            f"wrappers=[lambda env: make_filter(env, {name!r})] to gymnasium.make_vec"
        )
    qp = plan.qp
    unsupported = [k for k in ("solver_options", "free_controls") if getattr(qp, k)]
    if unsupported or qp.solver not in ("auto", "closed-form"):
        raise ConfigError(
            f"the batched filter always solves its QP exactly over the batch (closed form for one row, "
            f"active-set enumeration for several); drop {unsupported or ['solver']}"
        )
    return VectorSafetyFilter(
        env,
        plan.conditions[0],
        control_weights=qp.control_weights,
        fallback=qp.fallback,
        relax_weight=qp.relax_weight,
        record_timing=qp.record_timing,
        name=plan.name,
    )
