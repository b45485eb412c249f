"""The SafetyFilter wrapper: one QP per step from composable CBF condition objects.

Each step the wrapper takes the agent's nominal action, reads the true state from
``env.unwrapped.state`` (a plain ``gymnasium.Wrapper`` — an ``ActionWrapper`` never sees the
state), and solves

    min_{u, z}  ½(u − u_nom)ᵀW(u − u_nom) + Σ_j ½w_j(z_j − z̄_j)²
    s.t.        A_u u + A_z z ≥ b      (the rows of every condition)
                u_min ≤ u ≤ u_max,  z_min ≤ z ≤ z_max

(thesis (2.5)/(2.7)/(3.60)). The solution's u is applied; on an infeasible QP or solver error the
configured fallback is applied instead (see :mod:`wrappers.fallback`) and ``info["safety"]`` says
so. Estimators are updated once per step after the env step, from measured data.

Two SafetyFilters stacked as wrappers would be two sequential projections, which are not jointly
safe, so stacking is refused: put all conditions in one filter.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError, SafeEnvsError
from wrappers.cbf.base import Condition, Measurement, StepContext, diagnostic_labels
from wrappers.compiled_step import CompiledFilterStep
from wrappers.estimators.base import Estimator
from wrappers.fallback import InfeasibleQPError, resolve_fallback
from wrappers.qp import QPSolution, make_solver


class FilterCompositionError(SafeEnvsError, ValueError):
    """Raised when a SafetyFilter would wrap another SafetyFilter."""


def find_filter(env: gym.Env) -> "SafetyFilter | None":
    """The SafetyFilter in ``env``'s wrapper chain, if any."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, SafetyFilter):
            return env
        env = env.env
    return None


class SafetyFilter(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Minimally modify the nominal action so that every condition holds (one joint QP).

    Variants are new :class:`~wrappers.cbf.base.Condition` objects, not subclasses of this
    wrapper: its constructor arguments are recorded (deep-copied) in ``env.spec`` so that
    ``env.spec.make()`` rebuilds an independent filter.
    """

    def __init__(
        self,
        env: gym.Env,
        conditions: Sequence[Condition],
        *,
        estimators: Sequence[Estimator] = (),
        control_weights: Sequence[float] | None = None,
        solver: str = "auto",
        solver_options: dict | None = None,
        fallback: Any = "relax",
        relax_weight: float = 1e6,
        record_timing: bool = True,
        free_controls: Sequence[int] | None = None,
        compile_step: bool = True,
        name: str = "cbf",
    ) -> None:
        if find_filter(env) is not None:
            raise FilterCompositionError(
                "this env already has a SafetyFilter; stacking filters gives two sequential projections, "
                "which are not jointly safe — pass all conditions to one SafetyFilter instead"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self,
            conditions=conditions,
            estimators=estimators,
            control_weights=control_weights,
            solver=solver,
            solver_options=solver_options,
            fallback=fallback,
            relax_weight=relax_weight,
            record_timing=record_timing,
            free_controls=free_controls,
            compile_step=compile_step,
            name=name,
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        if not hasattr(base, "safety_spec"):
            raise ConfigError(f"SafetyFilter needs a safe-envs environment publishing a safety_spec, got {type(base).__name__}")
        self.safety_spec = base.safety_spec
        self.name = name
        self.conditions = tuple(conditions)
        self.estimators = tuple(estimators)
        for cond in self.conditions:
            cond.bind(self.safety_spec)
        self.fallback_name, self._backup = resolve_fallback(fallback)
        self.relax_weight = float(relax_weight)
        #: False puts None in solve_time_s, making info deterministic (Gymnasium's check_env compares infos)
        self.record_timing = bool(record_timing)
        self.solver = make_solver(solver, **(solver_options or {}))
        self._relax_solver = make_solver("daqp") if solver in ("auto", "closed-form") else self.solver

        m_all = self.safety_spec.model.control_dim
        w_all = np.ones(m_all) if control_weights is None else np.asarray(control_weights, dtype=float)
        if w_all.shape != (m_all,) or not np.all((w_all > 0) & np.isfinite(w_all)):
            raise ConfigError(f"control_weights must be {m_all} positive numbers, got {control_weights}")
        if free_controls is None:
            self._free = self._fixed = None
            free = np.arange(m_all)
        else:
            free = np.asarray(sorted(set(int(i) for i in free_controls)), dtype=int)
            if free.size == 0 or free[0] < 0 or free[-1] >= m_all:
                raise ConfigError(f"free_controls must be indices in [0, {m_all}), got {free_controls}")
            self._free, self._fixed = free, np.setdiff1d(np.arange(m_all), free)
        m = len(free)
        w_u = w_all[free]
        self._m = m
        self._extras = [cond.extra_variables() for cond in self.conditions]
        offsets, e = [], 0
        for ex in self._extras:
            offsets.append(m + e)
            e += len(ex)
        self._offsets = offsets
        flat = [v for ex in self._extras for v in ex]
        self._n = m + e
        self._P = np.diag(np.concatenate([w_u, [v.weight for v in flat]]))
        self._w_u = w_u
        self._q_extra = -np.array([v.weight * v.target for v in flat])
        bounds = self.safety_spec.input_bounds
        self._lb = np.concatenate([bounds.lower[free], [v.lower for v in flat]])
        self._ub = np.concatenate([bounds.upper[free], [v.upper for v in flat]])
        self.split_plan = StepContext.split_plan(self.safety_spec, self._free, self._fixed)
        #: the conditions that override observe() (only they need a Measurement)
        self.observers = [c for c in self.conditions if type(c).observe is not Condition.observe]
        self._last_u = np.zeros(m_all)
        self._reset_totals()
        #: the compiled step (see :mod:`wrappers.compiled_step`), or None when a condition or the solver
        #: has no compiled form (or ``compile_step=False``); then every step takes the general path
        self.compiled_step = self._compile_step()

    def _compile_step(self) -> CompiledFilterStep | None:
        kwargs = self._saved_kwargs
        return CompiledFilterStep.build(self, kwargs["solver"], kwargs["solver_options"]) if kwargs["compile_step"] else None

    def __getstate__(self) -> dict:
        # The generated step binds this filter's arrays, DAQP model and model/constraint methods; a
        # copy regenerates its own instead of sharing them (see __setstate__).
        state = self.__dict__.copy()
        state["compiled_step"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.compiled_step = self._compile_step()

    # ------------------------------------------------------------------ the filter itself
    def build_qp(self, t: float, x: np.ndarray, u_nominal: np.ndarray):
        """Assemble (P, q, A, b, lb, ub) and the per-condition rows at (t, x)."""
        ctx = StepContext.from_plan(self.safety_spec, t, x, u_nominal, self.env.unwrapped.dt, self.split_plan)
        parts = [cond.rows(ctx) for cond in self.conditions]
        if self._n == self._m:  # no extra variables: the rows are the A_u blocks stacked
            q = -self._w_u * ctx.u_nominal
            A = np.concatenate([p.A_u for p in parts], dtype=float) if parts else np.zeros((0, self._n))
            b = np.concatenate([p.b for p in parts], dtype=float) if parts else np.zeros(0)
            return (self._P, q, A, b, self._lb, self._ub), parts
        q = np.concatenate([-self._w_u * ctx.u_nominal, self._q_extra])
        k = sum(len(p.b) for p in parts)
        A = np.zeros((k, self._n))
        b = np.empty(k)
        r = 0
        for part, off in zip(parts, self._offsets):
            kk = len(part.b)
            A[r : r + kk, : self._m] = part.A_u
            if part.A_z.shape[1]:
                A[r : r + kk, off : off + part.A_z.shape[1]] = part.A_z
            b[r : r + kk] = part.b
            r += kk
        return (self._P, q, A, b, self._lb, self._ub), parts

    def filter(self, t: float, x: np.ndarray, u_nominal: np.ndarray) -> tuple[np.ndarray, dict]:
        """Return the safe control and its diagnostics for state x at time t (no env step).

        The compiled step answers when it can certify an optimum; otherwise (or without one) the
        general path below builds the QP with numpy, solves it and applies the fallback.
        """
        if self.compiled_step is not None:
            out = self.compiled_step.step(t, np.asarray(x, dtype=float), np.asarray(u_nominal, dtype=float))
            if out is not None:
                return out
        (P, q, A, b, lb, ub), parts = self.build_qp(t, x, u_nominal)
        sol = self.solver.solve(P, q, A, b, lb, ub)
        fallback, slack, z = None, None, None
        u_nom = np.asarray(u_nominal, dtype=float)
        u_bounded = self.safety_spec.input_bounds.clip(u_nom)  # fixed controls keep their bounded nominal values
        u = u_bounded.copy()
        if sol.status == "optimal":
            z = sol.x
            self._set_free(u, z[: self._m])
        else:
            fallback = self.fallback_name
            u, z, slack = self._apply_fallback(t, x, u, P, q, A, b, lb, ub, parts, sol)
        diag = {
            "u_nominal": u_nom.copy(),
            "u_safe": u.copy(),
            "intervened": bool(np.abs(u - u_bounded).max() > 1e-6 * (1.0 + np.abs(u_bounded).max())),
            "status": sol.status,
            "fallback": fallback,
            "solve_time_s": sol.solve_time_s if self.record_timing else None,
            "conditions": self._row_diagnostics(parts, A, b, z, slack),
        }
        return u, diag

    def _set_free(self, u: np.ndarray, values: np.ndarray) -> None:
        if self._free is None:
            u[:] = values
        else:
            u[self._free] = values

    def _apply_fallback(self, t, x, u_bounded, P, q, A, b, lb, ub, parts, sol: QPSolution):
        """(u, z, slack) of the configured fallback; only the decided (free) controls change."""
        name = self.fallback_name
        if name == "raise":
            raise InfeasibleQPError(f"{self.name} QP {sol.status} at t={t:.4f} ({sol.solver}: {sol.message})")
        u = u_bounded.copy()
        bounds = self.safety_spec.input_bounds
        zero = bounds.clip(np.zeros_like(u))
        free = slice(None) if self._free is None else self._free
        if name == "relax":
            relaxed = self._solve_relaxed(P, q, A, b, lb, ub, parts)
            if relaxed is not None:
                z, slack = relaxed
                self._set_free(u, z[: self._m])
                return u, z, slack
            u[free] = zero[free]
        elif name == "zero":
            u[free] = zero[free]
        elif name == "hold":
            u[free] = self._last_u[free]
        elif name != "nominal":
            u = bounds.clip(self._backup(t, x, u_bounded))
        return u, None, None

    def _solve_relaxed(self, P, q, A, b, lb, ub, parts):
        """Soften each hard row with a heavily penalized slack; None if even that fails."""
        hard = np.concatenate(
            [np.full(len(p.b), cond.safety_critical) for p, cond in zip(parts, self.conditions)]
        ) if parts else np.zeros(0, bool)
        ns = int(hard.sum())
        n = self._n
        P2 = np.zeros((n + ns, n + ns))
        P2[:n, :n] = P
        P2[n:, n:] = np.eye(ns) * self.relax_weight
        A2 = np.zeros((len(b), n + ns))
        A2[:, :n] = A
        A2[np.flatnonzero(hard), n + np.arange(ns)] = 1.0
        sol = self._relax_solver.solve(
            P2, np.concatenate([q, np.zeros(ns)]), A2, b, np.concatenate([lb, np.zeros(ns)]), np.concatenate([ub, np.full(ns, np.inf)])
        )
        if sol.status != "optimal":
            return None
        slack = np.zeros(len(b))
        slack[hard] = sol.x[n:]
        return sol.x[:n], slack

    @staticmethod
    def _row_diagnostics(parts, A, b, z, slack) -> dict:
        labels = diagnostic_labels([label for part in parts for label in part.labels])
        values = [v for part in parts for v in np.asarray(part.values, dtype=float).tolist()]
        residual = (A @ z - b).tolist() if z is not None else None
        slack = slack.tolist() if slack is not None else None
        return {
            label: {
                "value": values[r],
                "residual": None if residual is None else residual[r],
                "slack": None if slack is None else slack[r],
            }
            for r, label in enumerate(labels)
        }

    # ------------------------------------------------------------------ Gymnasium API
    def _reset_totals(self) -> None:
        self._totals = {"steps": 0, "interventions": 0, "infeasible_steps": 0, "cost_sum": 0.0}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        x, t = base.state, base.t
        for est in self.estimators:
            est.reset(t, x)
        for cond in self.conditions:
            cond.reset(t, x)
        # same seed, same trajectory bit for bit: no warm start carries over from the last episode
        self.solver.reset()
        self._relax_solver.reset()
        if self.compiled_step is not None:
            self.compiled_step.reset()
        self._last_u = np.zeros_like(self._last_u)
        self._reset_totals()
        return obs, info

    def step(self, action):
        base = self.env.unwrapped
        u_nom = base.action_to_control(base.check_action(action))
        t, x = base.t, base.state
        u, diag = self.filter(t, x, u_nom)
        obs, reward, terminated, truncated, info = self.env.step(base.control_to_action(u))
        if self.estimators or self.observers:
            measurement = Measurement(t=t, x=x, u=u, x_next=base.state, dt=base.dt, xdot=base.state_derivative)
            for est in self.estimators:
                est.update(measurement)
            for cond in self.observers:
                cond.observe(measurement)
        self._last_u = u
        tot = self._totals
        tot["steps"] += 1
        tot["interventions"] += diag["intervened"]
        tot["infeasible_steps"] += diag["status"] != "optimal"
        tot["cost_sum"] += float(info.get("cost", 0.0))
        info["safety"] = diag
        if terminated or truncated:
            info["safety_episode"] = dict(tot)
        return obs, reward, terminated, truncated, info
