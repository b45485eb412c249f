"""The SafetyFilter wrapper: one QP per step from composable CBF condition objects.

The wrapper is the single-env front-end of a :class:`~wrappers.plan.FilterPlan`. Each step it
maps the agent's nominal action to a physical control through the wrappers below it
(:class:`~wrappers.action_chain.ActionChain`), reads the true state of the env under it (a plain
``gymnasium.Wrapper`` — an ``ActionWrapper`` never sees the state; what it reads is the
:class:`~wrappers.plan.FilterTarget` protocol), and solves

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


import gymnasium as gym
import numpy as np

from safe_envs.errors import SafeEnvsError
from wrappers.action_chain import ActionChain
from wrappers.cbf.base import Condition, Measurement, StepContext, diagnostic_labels
from wrappers.compiled_step import CompiledFilterStep
from wrappers.diagnostics import EpisodeTotals, intervened, safety_info
from wrappers.fallback import InfeasibleQPError, resolve_fallback
from wrappers.float_step import FloatFilterStep
from wrappers.layout import QPLayout
from wrappers.plan import FilterPlan, filter_target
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
    """Minimally modify the nominal action so that every condition of ``plan`` holds (one joint QP).

    Variants are new :class:`~wrappers.cbf.base.Condition` objects in a plan, not subclasses of
    this wrapper. The plan is recorded (deep-copied) in ``env.spec``, so ``env.spec.make()``
    rebuilds an independent filter.
    """

    def __init__(self, env: gym.Env, plan: FilterPlan) -> None:
        if find_filter(env) is not None:
            raise FilterCompositionError(
                "this env already has a SafetyFilter; stacking filters gives two sequential projections, "
                "which are not jointly safe — pass all conditions to one SafetyFilter instead"
            )
        if not isinstance(plan, FilterPlan):
            raise TypeError(f"SafetyFilter takes a FilterPlan (wrappers.plan), got {type(plan).__name__}")
        gym.utils.RecordConstructorArgs.__init__(self, plan=plan)
        gym.Wrapper.__init__(self, env)
        self.target = filter_target(env, plan.name)
        self.safety_spec = self.target.safety_spec
        self.plan = plan
        self.name = plan.name
        self.conditions = plan.conditions
        self.estimators = plan.estimators
        for cond in self.conditions:
            cond.bind(self.safety_spec)
        qp = plan.qp
        self.fallback_name, self._backup = resolve_fallback(qp.fallback)
        self.relax_weight = float(qp.relax_weight)
        #: False puts None in solve_time_s, making info deterministic (Gymnasium's check_env compares infos)
        self.record_timing = bool(qp.record_timing)
        self.solver = make_solver(qp.solver, **dict(qp.solver_options))
        self._relax_solver = make_solver("daqp") if qp.solver in ("auto", "closed-form") else self.solver
        self.layout = QPLayout.build(self.safety_spec, self.conditions, qp)
        self.actions = ActionChain(env)
        #: the conditions that override observe() (only they need a Measurement)
        self.observers = [c for c in self.conditions if type(c).observe is not Condition.observe]
        self._last_u = np.zeros(self.safety_spec.model.control_dim)
        self.totals = EpisodeTotals()
        #: the compiled step (see :mod:`wrappers.compiled_step`), or None when a condition or the solver
        #: has no compiled form (or ``compile_step=False``); then every step takes the general path
        self.compiled_step = self._compile_step()
        #: the float step (see :mod:`wrappers.float_step`) of conditions that state their rows on floats
        #: but have no compiled form; None otherwise (or with ``compile_step=False``)
        self.float_step = self._float_step()

    def _float_step(self) -> FloatFilterStep | None:
        if self.compiled_step is not None or not self.plan.qp.compile_step:
            return None
        return FloatFilterStep.build(self.layout, self.conditions, self.solver, self.target.dt, self.record_timing)

    def _compile_step(self) -> CompiledFilterStep | None:
        qp = self.plan.qp
        if not qp.compile_step:
            return None
        compiled = CompiledFilterStep.build_or_reason(self.layout, self.conditions, qp.solver, dict(qp.solver_options), self.record_timing)
        return None if isinstance(compiled, str) else compiled

    def __getstate__(self) -> dict:
        # The generated step binds this filter's arrays, DAQP model and model/constraint methods; a
        # copy regenerates its own instead of sharing them (see __setstate__).
        state = self.__dict__.copy()
        state["compiled_step"] = None
        state["float_step"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.compiled_step = self._compile_step()
        self.float_step = self._float_step()

    # ------------------------------------------------------------------ the filter itself
    def build_qp(self, t: float, x: np.ndarray, u_nominal: np.ndarray):
        """Assemble (P, q, A, b, lb, ub) and the per-condition rows at (t, x)."""
        lay = self.layout
        ctx = StepContext.from_plan(self.safety_spec, t, x, u_nominal, self.target.dt, lay.split)
        parts = [cond.rows(ctx) for cond in self.conditions]
        if lay.n == lay.m:  # no extra variables: the rows are the A_u blocks stacked
            q = -lay.w_u * ctx.u_nominal
            A = np.concatenate([p.A_u for p in parts], dtype=float) if parts else np.zeros((0, lay.n))
            b = np.concatenate([p.b for p in parts], dtype=float) if parts else np.zeros(0)
            return (lay.P, q, A, b, lay.lb, lay.ub), parts
        q = np.concatenate([-lay.w_u * ctx.u_nominal, lay.q_extra])
        k = sum(len(p.b) for p in parts)
        A = np.zeros((k, lay.n))
        b = np.empty(k)
        r = 0
        for part, off in zip(parts, lay.offsets):
            kk = len(part.b)
            A[r : r + kk, : lay.m] = part.A_u
            if part.A_z.shape[1]:
                A[r : r + kk, off : off + part.A_z.shape[1]] = part.A_z
            b[r : r + kk] = part.b
            r += kk
        return (lay.P, q, A, b, lay.lb, lay.ub), parts

    def filter(self, t: float, x: np.ndarray, u_nominal: np.ndarray) -> tuple[np.ndarray, dict]:
        """Return the safe control and its diagnostics for state x at time t (no env step).

        The compiled step answers when it can certify an optimum; otherwise (or without one) the
        general path below builds the QP with numpy, solves it and applies the fallback. A QP the
        compiled step built but could not certify comes with its rows and (from DAQP) its status,
        which the general path takes instead of rebuilding and re-solving. The float step answers
        an optimal step itself and hands a failed solve to the general path, which then applies the
        fallback to it (solving again would start from another warm start).
        """
        sol, qp = None, None
        if self.compiled_step is not None:
            out = self.compiled_step.step(t, np.asarray(x, dtype=float), np.asarray(u_nominal, dtype=float))
            if isinstance(out, tuple):
                return out
            if out is not None:  # an UncertifiedStep
                qp, parts, sol = out.qp, out.parts, out.solution
        if self.float_step is not None:
            out = self.float_step.step(t, np.asarray(x, dtype=float), np.asarray(u_nominal, dtype=float))
            if isinstance(out, tuple):
                return out
            sol = out
        if qp is None:
            qp, parts = self.build_qp(t, x, u_nominal)
        P, q, A, b, lb, ub = qp
        if sol is None:
            sol = self.solver.solve(P, q, A, b, lb, ub)
        fallback, slack, z = None, None, None
        u_nom = np.asarray(u_nominal, dtype=float)
        u_bounded = self.safety_spec.input_bounds.clip(u_nom)  # fixed controls keep their bounded nominal values
        u = u_bounded.copy()
        if sol.status == "optimal":
            z = sol.x
            self.layout.set_free(u, z[: self.layout.m])
        else:
            fallback = self.fallback_name
            u, z, slack = self._apply_fallback(t, x, u, P, q, A, b, lb, ub, parts, sol)
        diag = safety_info(
            u_nom.copy(),
            u.copy(),
            intervened(u, u_bounded),
            sol.status,
            fallback,
            sol.solve_time_s if self.record_timing else None,
            self._row_diagnostics(parts, A, b, z, slack),
        )
        for part, cond in zip(parts, self.conditions):  # a condition's own per-step report (e.g. C-CBF weights)
            if getattr(cond, "reports_extra", False):
                diag.update(part.extra)
        return u, diag

    def _apply_fallback(self, t, x, u_bounded, P, q, A, b, lb, ub, parts, sol: QPSolution):
        """(u, z, slack) of the configured fallback; only the decided (free) controls change."""
        name = self.fallback_name
        if name == "raise":
            raise InfeasibleQPError(f"{self.name} QP {sol.status} at t={t:.4f} ({sol.solver}: {sol.message})")
        u = u_bounded.copy()
        bounds = self.safety_spec.input_bounds
        zero = bounds.clip(np.zeros_like(u))
        free = slice(None) if self.layout.free is None else self.layout.free
        if name == "relax":
            relaxed = self._solve_relaxed(P, q, A, b, lb, ub, parts)
            if relaxed is not None:
                z, slack = relaxed
                self.layout.set_free(u, z[: self.layout.m])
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
        n = self.layout.n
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
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.reset_filter(self.target.t, self.target.state)
        return obs, info

    def reset_filter(self, t: float, x: np.ndarray) -> None:
        """Start a new episode at (t, x): estimators, conditions, solver warm starts and totals."""
        for est in self.estimators:
            est.reset(t, x)
        for cond in self.conditions:
            cond.reset(t, x)
        self.solver.reset()
        self._relax_solver.reset()
        if self.compiled_step is not None:
            self.compiled_step.reset()
        self._last_u = np.zeros_like(self._last_u)
        self.totals.reset()

    def step(self, action):
        target = self.target
        u_nom = self.actions.to_control(action)
        t, x = target.t, target.state
        u, diag = self.filter(t, x, u_nom)
        # the agent's action was validated above (the outer boundary), and a certified QP solution or
        # a built-in fallback derives u from it: the env need not validate it again; a user's backup
        # control is validated by the env as any action
        own = self._backup is None or diag["fallback"] is None
        action_down = self.actions.to_trusted_action(u) if own else self.actions.to_action(u)
        obs, reward, terminated, truncated, info = self.env.step(action_down)
        if self.estimators or self.observers:
            measurement = Measurement(t=t, x=x, u=u, x_next=target.state, dt=target.dt, xdot=target.state_derivative)
            for est in self.estimators:
                est.update(measurement)
            for cond in self.observers:
                cond.observe(measurement)
        self._last_u = u
        self.totals.add(diag["intervened"], diag["status"] != "optimal", info.get("cost", 0.0))
        info["safety"] = diag
        if terminated or truncated:
            info["safety_episode"] = self.totals.snapshot()
        return obs, reward, terminated, truncated, info
