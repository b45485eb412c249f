"""Batched safety filters for native vector envs: the CBF rows of every sub-env, solved exactly over the batch.

Each step every sub-env's QP is

    min ½(u − u_nom)ᵀW(u − u_nom) + Σ_j ½w_j(z_j − z̄_j)²   s.t.   A_u u + A_z z ≥ b  (k rows),
        u_min ≤ u ≤ u_max,  z_min ≤ z ≤ z_max                                   (thesis (2.7), (3.60), (5.8), W diagonal)

with z the conditions' extra variables (none for the hard rows; δ_i of the relaxed rows (3.60e), δ₀ of
the FxT-CLF row (3.60d)).

Without conditions (the ``none`` filter) there are no rows and no z: the QP is the projection of u_nom
onto the input box, u = clip(u_nom) per sub-env (W diagonal), always feasible (status ``"optimal"``, as
the single ``none`` filter reports), with no model evaluation and the same diagnostics and episode
totals as every batched filter (``conditions`` empty).

With one row and no z, :func:`wrappers.qp.solve_one_row_box_batch` solves it in closed form for the
whole batch (any number of controls); with several rows or some z :func:`wrappers.qp.batched.solve_rows_box_batch`
solves it exactly by active-set enumeration (a case split for two controls, KKT working sets of
:mod:`wrappers.qp.batched_kkt` for more). The rows come from batched
conditions: (5.6) or (5.12)–(5.13) (:mod:`wrappers.cbf.stochastic_batched`, one row), the standard
CBF rows (2.4) or the relaxed rows (3.60e) (:mod:`wrappers.cbf.zeroing_batched`, one row per
constraint), the exponential rows (:mod:`wrappers.cbf.exponential_batched`) or the FxT-CLF row (3.60d)
(:mod:`wrappers.cbf.clf_batched`), each built on the same row functions as its single-env condition, so
a batched step equals N single-env filter steps.

A batched condition has ``bind(spec, num_envs)``, ``reset(mask, t, x)``, ``observe(stepped, dt, u)``
and ``row(t, x, f, g)`` returning ``(a, b, values)``: a (N, m), b (N,), values (N,) for one row
(``label`` names it), or a (N, k, m), b (N, k), values (N, k) for k rows (``labels`` names them). A
condition with extra variables also has ``extra_variables()`` (DecisionVariables, as the single
condition's) and its ``row`` returns ``(a_u, a_z, b, values)`` with a_z (N, k, e). A condition with
``safety_critical = False`` (the CLF row) gets no slack in the relax fallback, as in the single filter.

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
single-env relax fallback itself (every safety-critical row softened by a slack penalized by
``relax_weight``·s²), solved for the infeasible sub-envs at once by the batched dual active-set method
(:mod:`wrappers.qp.batched_relax`) when there are at least :data:`BATCHED_RELAX_MIN` of them, by daqp
one sub-env each otherwise and for any problem the batched solver does not certify; its slacks are
reported.

**Sub-envs pending autoreset.** On the step after a sub-env ends, Gymnasium's NEXT_STEP autoreset resets
it and ignores its action, and its state is the one it ended in — possibly diverged (PotentialWell's
e^{kx²} overflows there). For those sub-envs the filter neither evaluates the model at that state nor
solves their QP: the rows are evaluated at the sub-env's episode start state instead (where its
conditions were reset, so every model and condition accepts it; those rows are discarded — the conditions'
rows are per sub-env, so no other sub-env's row changes), only the other sub-envs' QPs are solved, and
the estimators read that stand-in state (they skip those sub-envs anyway). Their diagnostics:
``status`` ``"autoreset"``, ``fallback`` None, ``u_safe`` = the nominal control clipped to the input
box (what was sent; ignored), ``intervened`` False, and NaN ``value``, ``residual`` and (where reported)
``slack``. Every other sub-env's output is bit for bit what it would be without them (tests/test_vector_autoreset.py).
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from wrappers.diagnostics import EpisodeTotals, intervened, safety_info
from wrappers.estimators.base_batched import BatchedMeasurement
from wrappers.fallback import InfeasibleQPError
from wrappers.qp import make_solver, solve_one_row_box_batch
from wrappers.qp.batched import solve_rows_box_batch
from wrappers.qp.batched_relax import solve_relaxed_batch

BATCH_FALLBACKS = ("relax", "nominal", "zero", "raise")

BATCHED_RELAX_MIN = 128
"""From this many infeasible sub-envs in one step the relax fallback solves them batched; fewer go to daqp one
by one, which is faster there: the batched solver costs ≈ 4–6 ms per call whatever the count (CPU per
problem, batched / daqp: 48 / 62 µs at 100 problems of BLA's rows (3.51), 75 / 69 µs on the thesis QP
(3.60); 6.5 / 58 and 14 / 67 µs at 1000; docs/scale.md). Both give the same answer (tests/test_batched_relax.py)."""


class VectorSafetyFilter(gym.vector.VectorWrapper):
    """Minimally modify every sub-env's nominal action so that its CBF rows hold (exact batch QP).

    ``conditions``: one batched condition or a sequence of them (e.g. the relaxed rows (3.60e) and the
    FxT-CLF row (3.60d)), or none at all (the ``none`` filter: u = clip(u_nom)); their rows stack in
    order, and their extra variables (δ_i, δ₀) follow the controls in the decision vector [u; z], each
    with its own bounds and cost ½w(z − z̄)² (as
    :class:`wrappers.layout.QPLayout` lays out the single filter's QP).

    ``estimators``: batched estimators (:mod:`wrappers.estimators.fixed_time_batched`, …) the conditions
    read; as in the single filter they are reset before the conditions (per sub-env: at ``reset`` and for
    the sub-envs an autoreset restarts) and updated after every step with the data of the sub-envs that
    stepped (:class:`~wrappers.estimators.base_batched.BatchedMeasurement`).
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        conditions,
        *,
        control_weights=None,
        fallback: str = "relax",
        relax_weight: float = 1e6,
        record_timing: bool = True,
        name: str = "cbf",
        estimators=(),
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
        self.conditions = tuple(conditions) if isinstance(conditions, (list, tuple)) else (conditions,)
        self.name = name
        self.estimators = tuple(estimators)
        self.fallback = fallback
        self.relax_weight = float(relax_weight)
        self.record_timing = bool(record_timing)
        n, m = base.num_envs, self.spec_.model.control_dim
        w = np.ones(m) if control_weights is None else np.asarray(control_weights, dtype=float)
        if w.shape != (m,) or np.any(w <= 0):
            raise ConfigError(f"control_weights must be {m} positive numbers, got {control_weights}")
        self._w = w
        self._d_u = np.broadcast_to(w, (n, m))
        self._lo, self._hi = self.spec_.input_bounds.lower, self.spec_.input_bounds.upper
        labels, hard = [], []
        for condition in self.conditions:
            condition.bind(self.spec_, n)
            own = tuple(condition.labels) if hasattr(condition, "labels") else (condition.label,)
            labels += own
            hard += [getattr(condition, "safety_critical", True)] * len(own)
        self._extras = tuple(v for c in self.conditions for v in (c.extra_variables() if hasattr(c, "extra_variables") else ()))
        #: no rows (the ``none`` filter): the QP is the projection of u_nom onto the input box, u = clip(u_nom)
        self._no_rows = not labels
        #: one row and no extra variable: the closed form of the one-row-plus-box QP
        self._one_row = len(labels) == 1 and not self._extras
        self._label = labels[0] if self._one_row else None
        #: row labels when the QP has several rows or extra variables (none: empty); None on the closed-form path
        self.labels: tuple[str, ...] | None = None if self._one_row else tuple(labels)
        self._hard = np.array(hard, dtype=bool)
        extras = self._extras
        self._d = np.concatenate([w, [v.weight for v in extras]])
        self._lb = np.concatenate([self._lo, [v.lower for v in extras]])
        self._ub = np.concatenate([self._hi, [v.upper for v in extras]])
        self._z_target = np.array([v.target for v in extras], dtype=float)
        self._relax_solver = None if self._one_row or self._no_rows else make_solver("daqp")
        #: relaxed sub-env problems solved so far by the batched solver, and by daqp (too few to batch, or not certified)
        self.relax_counts = {"batched": 0, "daqp": 0}
        #: fewest infeasible sub-envs whose relaxed problems are solved batched (:data:`BATCHED_RELAX_MIN`)
        self.batched_relax_min = BATCHED_RELAX_MIN
        self.totals = EpisodeTotals(n)
        #: each sub-env's state at its last (auto)reset: where its rows are evaluated while it awaits autoreset
        self._start_states: np.ndarray | None = None

    @property
    def condition(self):
        """The filter's batched condition, when it has exactly one (the stochastic filters' η, etc.)."""
        if len(self.conditions) != 1:
            raise AttributeError(f"{self.name} has {len(self.conditions)} batched conditions; read .conditions")
        return self.conditions[0]

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        mask = np.ones(self.base.num_envs, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        self._restart(mask)
        return obs, info

    def _restart(self, mask: np.ndarray) -> None:
        """New episodes of the masked sub-envs: estimators first, then conditions (the single filter's
        order: a condition's reset check reads the estimator's η(0)), then the episode totals."""
        t, x = self.base.t, self.base.state
        if self._start_states is None:
            self._start_states = np.array(x, dtype=float)
        self._start_states[mask] = x[mask]
        for estimator in self.estimators:
            estimator.reset(mask, t, x)
        for condition in self.conditions:
            condition.reset(mask, t, x)
        self.totals.reset(mask)

    def evaluation_states(self, pending: np.ndarray) -> np.ndarray:
        """The stacked states the rows are evaluated at: the env's, with each sub-env pending autoreset at
        its episode start state (module docstring, *Sub-envs pending autoreset*)."""
        x = self.base.state
        if not pending.any():
            return x
        x = np.array(x, dtype=float)
        x[pending] = self._start_states[pending]
        return x

    def rows(self, t: np.ndarray, x: np.ndarray):
        """Every condition's rows at the stacked states, over the decision vector [u; z]:
        a (N, K, m + e), b (N, K), values (N, K); K = 0 without conditions (the model is not evaluated)."""
        if self._no_rows:
            num = len(x)
            return np.zeros((num, 0, self._d.size)), np.zeros((num, 0)), np.zeros((num, 0))
        model = self.spec_.model
        f, g = model.f(x), model.g(x)
        parts = [condition.row(t, x, f, g) for condition in self.conditions]
        if len(parts) == 1 and not self._extras:
            a, b, values = parts[0]
            return (a[:, None], b[:, None], values[:, None]) if a.ndim == 2 else (a, b, values)
        m = self._w.size
        num, total = len(x), self._hard.size
        a = np.zeros((num, total, m + len(self._extras)))
        b = np.empty((num, total))
        values = np.empty((num, total))
        r = e = 0
        for part in parts:
            a_u, a_z, b_i, v_i = part if len(part) == 4 else (part[0], None, part[1], part[2])
            if a_u.ndim == 2:  # a one-row condition
                a_u, b_i, v_i = a_u[:, None], b_i[:, None], v_i[:, None]
                a_z = None if a_z is None else a_z[:, None]
            k = b_i.shape[1]
            a[:, r : r + k, :m] = a_u
            if a_z is not None:
                a[:, r : r + k, m + e : m + e + a_z.shape[2]] = a_z
                e += a_z.shape[2]
            b[:, r : r + k], values[:, r : r + k] = b_i, v_i
            r += k
        return a, b, values

    def filter(self, t: np.ndarray, x: np.ndarray, u_nominal: np.ndarray, pending: np.ndarray | None = None):
        """Safe controls (N, m), feasibility mask, the rows (a, b) over [u; z], their diagnostic values,
        the decision vectors z (N, m + e) of the QP (NaN where infeasible), the fallback's slacks (N, K)
        or None, and the solve time.

        ``pending`` (N,) marks sub-envs whose action is ignored (pending autoreset): their QP is not solved
        (u = u_nominal clipped to the box, feasible, z NaN); x should hold a state their rows accept
        (:meth:`evaluation_states`)."""
        a, b, values = self.rows(t, x)
        if pending is None or not pending.any():
            u, feasible, z, slack, elapsed = self._solve(u_nominal, a, b)
            return u, feasible, a, b, values, z, slack, elapsed
        live = np.flatnonzero(~pending)
        u = np.minimum(np.maximum(u_nominal, self._lo), self._hi)
        feasible = np.ones(len(x), dtype=bool)
        z = np.full((len(x), self._d.size), np.nan)
        slack = None
        elapsed = 0.0
        if live.size:
            u_l, feasible_l, z_l, slack_l, elapsed = self._solve(u_nominal[live], a[live], b[live])
            u[live], feasible[live], z[live] = u_l, feasible_l, z_l
            if slack_l is not None:
                slack = np.full(b.shape, np.nan)
                slack[live] = slack_l
        return u, feasible, a, b, values, z, slack, elapsed

    def _solve(self, u_nominal: np.ndarray, a: np.ndarray, b: np.ndarray):
        """(u, feasible, z, slack, solve time) of the batch QP on the given sub-envs' rows, the fallback applied."""
        start = time.perf_counter()
        if self._no_rows:  # the box is the whole feasible set: always feasible, as the single filter's QP
            u = np.minimum(np.maximum(u_nominal, self._lo), self._hi)
            return u, np.ones(len(u), dtype=bool), u, None, time.perf_counter() - start
        if self._one_row:
            d_u = self._d_u if len(u_nominal) == len(self._d_u) else np.broadcast_to(self._w, u_nominal.shape)
            u, feasible = solve_one_row_box_batch(d_u, u_nominal, a[:, 0], b[:, 0], self._lo, self._hi)
            z = u
        else:
            z_nom = np.concatenate([u_nominal, np.broadcast_to(self._z_target, (len(u_nominal), self._z_target.size))], axis=1)
            z, feasible = solve_rows_box_batch(self._d, z_nom, a, b, self._lb, self._ub)
            u = z[:, : self._w.size].copy()
        elapsed = time.perf_counter() - start
        slack = None
        if not feasible.all():
            u, slack = self._fallback(u, feasible, u_nominal, a, b)
        return u, feasible, z, slack, elapsed

    def _fallback(self, u, feasible, u_nominal, a, b):
        bad = ~feasible
        if self.fallback == "raise":
            raise InfeasibleQPError(f"{self.name}: batched QP infeasible for {int(bad.sum())} sub-envs")
        clipped = np.minimum(np.maximum(u_nominal, self._lo), self._hi)
        zero = np.broadcast_to(np.minimum(np.maximum(0.0, self._lo), self._hi), u.shape)
        slack = None
        if self.fallback == "relax" and self._one_row:
            a = a[:, 0]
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
        """The single-env relax fallback (:mod:`wrappers.fallback`, ``"relax"``) for the infeasible sub-envs:
        every safety-critical row gets a slack s ≥ 0 penalized by ½·w·‖s‖², the objective and bounds of
        [u; z] unchanged. All of them at once by :func:`wrappers.qp.batched_relax.solve_relaxed_batch`; a
        problem it does not certify goes to daqp, the single filter's solver, one problem each (counted in
        ``relax_counts``), as are all of them when they are fewer than ``batched_relax_min``; "zero"
        where daqp fails too."""
        num, k = b.shape
        m = self._w.size
        hard = np.flatnonzero(self._hard)
        best = np.array(zero)
        slack = np.full((num, k), np.nan)
        todo = np.flatnonzero(bad)
        if todo.size < self.batched_relax_min:
            self.relax_counts["daqp"] += todo.size
            self._relaxed_by_daqp(todo, u_nominal, a, b, best, slack)
            return best, slack
        z_nom = np.concatenate([u_nominal[todo], np.broadcast_to(self._z_target, (todo.size, self._z_target.size))], axis=1)
        solved = solve_relaxed_batch(self._d, z_nom, a[todo], b[todo], self._lb, self._ub, hard, self.relax_weight)
        done = todo[solved.certified]
        best[done] = solved.z[solved.certified, :m]
        slack[done] = 0.0
        slack[done[:, None], hard] = solved.slack[solved.certified]
        rest = todo[~solved.certified]
        self.relax_counts["batched"] += done.size
        self.relax_counts["daqp"] += rest.size
        if rest.size:
            self._relaxed_by_daqp(rest, u_nominal, a, b, best, slack)
        return best, slack

    def _relaxed_by_daqp(self, rows, u_nominal, a, b, best, slack) -> None:
        """The relaxed problems of the sub-envs ``rows`` by daqp, one each; writes ``best`` and ``slack``
        where daqp finds the optimum (elsewhere they keep "zero" and NaN)."""
        k = b.shape[1]
        n, m = self._d.size, self._w.size
        hard = np.flatnonzero(self._hard)
        ns = hard.size
        P = np.zeros((n + ns, n + ns))
        P[:n, :n] = np.diag(self._d)
        P[n:, n:] = np.eye(ns) * self.relax_weight
        lb = np.concatenate([self._lb, np.zeros(ns)])
        ub = np.concatenate([self._ub, np.full(ns, np.inf)])
        soft = np.zeros((k, ns))
        soft[hard, np.arange(ns)] = 1.0
        q_z = -self._d[m:] * self._z_target
        for i in rows:
            q = np.concatenate([-self._w * u_nominal[i], q_z, np.zeros(ns)])
            sol = self._relax_solver.solve(P, q, np.hstack([a[i], soft]), b[i], lb, ub)
            if sol.status == "optimal":
                best[i] = sol.x[:m]
                slack[i] = 0.0
                slack[i, hard] = sol.x[n:]

    def _conditions_info(self, a, b, z, values, feasible, slack, pending) -> dict[str, dict[str, Any]]:
        """Each row's value and residual a·z − b (NaN where infeasible or pending autoreset) and slack."""
        if self._no_rows:
            return {}
        solved = feasible & ~pending
        if pending.any():  # rows evaluated at the stand-in state say nothing about the sub-env
            values = np.where(pending[:, None], np.nan, values)
        if self.labels is None:
            residual = np.einsum("ij,ij->i", a[:, 0], z) - b[:, 0]
            return {self._label: {"value": values[:, 0], "residual": np.where(solved, residual, np.nan), "slack": None}}
        residual = np.einsum("ikj,ij->ik", a, z) - b
        residual = np.where(solved[:, None], residual, np.nan)
        return {
            label: {"value": values[:, r], "residual": residual[:, r], "slack": None if slack is None else slack[:, r]}
            for r, label in enumerate(self.labels)
        }

    def step(self, actions):
        base = self.base
        u_nom = base.action_to_control(base.check_actions(actions))
        resetting = base.pending_reset.copy()
        stepped = ~resetting
        x, t = self.evaluation_states(resetting), base.t
        u, feasible, a, b, values, z, slack, elapsed = self.filter(t, x, u_nom, resetting)
        clipped = np.minimum(np.maximum(u_nom, self._lo), self._hi)
        obs, reward, terminated, truncated, info = self.env.step(base.control_to_action(u))
        if self.estimators:
            measured = BatchedMeasurement(t, x, u, base.state, base.dt, getattr(base, "state_derivative", None))
            for estimator in self.estimators:
                estimator.update(stepped, measured)
        for condition in self.conditions:
            condition.observe(stepped, base.dt, u)
        if resetting.any():
            self._restart(resetting)
        changed = stepped & intervened(u, clipped)
        infeasible = stepped & ~feasible
        self.totals.add(changed, infeasible, info["cost"], stepped)
        info["safety"] = safety_info(
            u_nom,
            u,
            changed,
            np.where(resetting, "autoreset", np.where(feasible, "optimal", "infeasible")),
            np.where(infeasible, self.fallback, None) if infeasible.any() else np.full(base.num_envs, None, dtype=object),
            elapsed if self.record_timing else None,
            self._conditions_info(a, b, z, values, feasible, slack, resetting),
        )
        info["_safety"] = np.ones(base.num_envs, dtype=bool)
        done = terminated | truncated
        if done.any():
            info["safety_episode"] = self.totals.snapshot()
            info["_safety_episode"] = done
        return obs, reward, terminated, truncated, info


def make_vector_filter(env: gym.vector.VectorEnv, name: str, **options: Any) -> VectorSafetyFilter:
    """The batched filter ``name`` on a native vector env.

    The registry's plan: plan functions that know vector envs build batched conditions directly (``cbf``,
    ``blr``, ``s-cbf``, ``ra-cbf``); for the others the plan is made on the env's single-env template (same
    config, so the same options and gains) and each of its estimators and conditions is replaced by its
    batched form (:func:`batched_plan_parts`). A filter with a part that has none raises ConfigError.
    """
    from wrappers.registry import make_plan

    if getattr(env.unwrapped, "template", None) is None:
        raise ConfigError(
            f"batched filters need a safe-envs native vector env (vectorization_mode='vector_entry_point'), got "
            f"{type(env.unwrapped).__name__}; to filter each sub-env of a sync/async vector env instead, pass "
            f"wrappers=[lambda env: make_filter(env, {name!r})] to gymnasium.make_vec"
        )
    per_sub_env = (
        f"to filter each sub-env of a sync/async vector env instead, pass "
        f"wrappers=[lambda env: make_filter(env, {name!r})] to gymnasium.make_vec"
    )
    where = type(env.unwrapped).__name__
    vector_reason = None
    try:
        plan = make_plan(env, name, **options)
    except ConfigError as exc:
        # a plan function without a vector branch reads the vector env as a single-env target and fails
        # there (no filter_facts); any other error is its vector branch's own reason, kept for the message
        vector_reason = None if "filter_facts" in str(exc) else exc
        plan = None
    try:
        if plan is None:  # the single-env plan on the template, converted part by part below
            plan = make_plan(env.unwrapped.template, name, **options)
        conditions, estimators = batched_plan_parts(plan, env.unwrapped.num_envs)
    except ConfigError as exc:
        reason = str(exc) if vector_reason is None else f"{vector_reason}; its single-env plan: {exc}"
        raise ConfigError(f"filter {name!r} has no batched form on {where} ({reason}); {per_sub_env}") from exc
    qp = plan.qp
    unsupported = [k for k in ("solver_options", "free_controls") if getattr(qp, k)]
    if unsupported or qp.solver not in ("auto", "closed-form"):
        raise ConfigError(
            f"the batched filter always solves its QP exactly over the batch (closed form for one row, "
            f"active-set enumeration for several); drop {unsupported or ['solver']}"
        )
    return VectorSafetyFilter(
        env,
        conditions,
        control_weights=qp.control_weights,
        fallback=qp.fallback,
        relax_weight=qp.relax_weight,
        record_timing=qp.record_timing,
        name=plan.name,
        estimators=estimators,
    )


def batched_plan_parts(plan, num_envs: int) -> tuple[list, list]:
    """(batched conditions, batched estimators) of a plan: conditions that are batched already (they have
    ``row``) are kept; every other estimator and condition is replaced by its batched form, built from it
    (same options), the conditions reading the batched estimators that replace their estimators. Forms are
    looked up by exact type, so a subclass that changes the math never inherits its parent's batched form.
    Raises ConfigError naming the first estimator or condition without one."""
    from wrappers.cbf.baselines import (
        AdaptiveBarrierCBF,
        DisturbanceRobustCBF,
        DisturbanceRobustCLF,
    )
    from wrappers.cbf.baselines_batched import (
        BatchedAdaptiveBarrierCBF,
        BatchedDisturbanceRobustCBF,
        BatchedDisturbanceRobustCLF,
    )
    from wrappers.cbf.clf import FixedTimeCLF
    from wrappers.cbf.clf_batched import BatchedFixedTimeCLF
    from wrappers.cbf.consolidated import ConsolidatedCBF
    from wrappers.cbf.consolidated_batched import BatchedConsolidatedCBF
    from wrappers.cbf.exponential import ExponentialCBF
    from wrappers.cbf.exponential_batched import BatchedExponentialCBF
    from wrappers.cbf.high_order import BreedenHighOrderCBF
    from wrappers.cbf.high_order_batched import BatchedBreedenHighOrderCBF
    from wrappers.cbf.koopman import KoopmanCBF
    from wrappers.cbf.koopman_batched import BatchedKoopmanCBF
    from wrappers.cbf.relaxed_first_order import RelaxedFirstOrderCBF
    from wrappers.cbf.robust_adaptive import RobustAdaptiveCBF
    from wrappers.cbf.robust_adaptive_batched import (
        BatchedRobustAdaptiveCBF,
        batched_treatment,
    )
    from wrappers.estimators.baselines import (
        CLFGradientAdaptation,
        PiecewiseConstantDisturbanceEstimator,
        RaCBFAdaptation,
    )
    from wrappers.estimators.baselines_batched import (
        BatchedCLFGradientAdaptation,
        BatchedPiecewiseConstantDisturbanceEstimator,
        BatchedRaCBFAdaptation,
    )
    from wrappers.estimators.data_driven_koopman import (
        DataDrivenKoopmanGenerator,
        DataDrivenKoopmanMatrix,
    )
    from wrappers.estimators.fixed_time import (
        FilteredFixedTimeEstimator,
        RegressionFixedTimeEstimator,
    )
    from wrappers.estimators.fixed_time_batched import (
        BatchedFilteredFixedTimeEstimator,
        BatchedRegressionFixedTimeEstimator,
    )
    from wrappers.estimators.koopman import KoopmanGeneratorEstimator
    from wrappers.estimators.koopman_batched import (
        BatchedDataDrivenKoopman,
        BatchedKoopmanGeneratorEstimator,
    )
    from wrappers.estimators.state_predictor import (
        FrozenEstimate,
        StatePredictorEstimator,
    )
    from wrappers.estimators.state_predictor_batched import BatchedFrozenEstimate

    estimator_forms = {
        RegressionFixedTimeEstimator: BatchedRegressionFixedTimeEstimator,
        FilteredFixedTimeEstimator: BatchedFilteredFixedTimeEstimator,
        RaCBFAdaptation: BatchedRaCBFAdaptation,
        CLFGradientAdaptation: BatchedCLFGradientAdaptation,
        PiecewiseConstantDisturbanceEstimator: BatchedPiecewiseConstantDisturbanceEstimator,
        StatePredictorEstimator: BatchedRegressionFixedTimeEstimator,  # (3.35) on the predictor, on floats
        FrozenEstimate: BatchedFrozenEstimate,
        KoopmanGeneratorEstimator: BatchedKoopmanGeneratorEstimator,
        DataDrivenKoopmanMatrix: BatchedDataDrivenKoopman,
        DataDrivenKoopmanGenerator: BatchedDataDrivenKoopman,
    }
    estimators: dict[int, Any] = {}
    for est in plan.estimators:
        form = estimator_forms.get(type(est))
        if form is None:
            raise ConfigError(f"estimator {getattr(est, 'name', '?')!r} ({type(est).__name__}) has no batched form")
        estimators[id(est)] = form(est, num_envs)

    def estimator_of(cond):
        batched = estimators.get(id(cond.estimator))
        if batched is None:
            raise ConfigError(f"{type(cond).__name__}: its estimator is not one of the plan's estimators")
        return batched

    condition_forms = {
        RobustAdaptiveCBF: lambda c: BatchedRobustAdaptiveCBF(c, estimator_of(c), batched_treatment(c.parameters, estimators)),
        FixedTimeCLF: lambda c: BatchedFixedTimeCLF.from_single(c, batched_treatment(c.parameters, estimators)),
        ExponentialCBF: lambda c: BatchedExponentialCBF(c.constraint_names, c.l0, c.l1),
        ConsolidatedCBF: lambda c: BatchedConsolidatedCBF(c, num_envs),
        BreedenHighOrderCBF: lambda c: BatchedBreedenHighOrderCBF(c),
        AdaptiveBarrierCBF: lambda c: BatchedAdaptiveBarrierCBF(c, batched_treatment(c.parameters, estimators)),
        DisturbanceRobustCBF: lambda c: BatchedDisturbanceRobustCBF(c, estimator_of(c)),
        DisturbanceRobustCLF: lambda c: BatchedDisturbanceRobustCLF(c, estimator_of(c)),
        RelaxedFirstOrderCBF: lambda c: BatchedRobustAdaptiveCBF.from_relaxed_first_order(
            c, estimator_of(c), batched_treatment(c.parameters, estimators)
        ),
        KoopmanCBF: lambda c: BatchedKoopmanCBF(c, None if c.estimator is None else estimator_of(c)),
    }
    conditions = []
    for cond in plan.conditions:
        if hasattr(cond, "row"):
            conditions.append(cond)
            continue
        form = condition_forms.get(type(cond))
        if form is None:
            raise ConfigError(f"condition {type(cond).__name__} has no batched form")
        conditions.append(form(cond))
    return conditions, list(estimators.values())
