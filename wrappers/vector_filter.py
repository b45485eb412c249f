"""Batched safety filters for native vector envs: one CBF row per sub-env, solved exactly over the batch.

Each step every sub-env's QP is

    min ½(u − u_nom)ᵀW(u − u_nom)   s.t.   a·u ≥ b,   u_min ≤ u ≤ u_max        (thesis (5.8), W diagonal)

which :func:`wrappers.qp.solve_one_row_box_batch` solves in closed form for the whole batch at once.
The row comes from a batched condition: :class:`BatchedStochasticCBF` (5.6) or
:class:`BatchedRiskAwareCBF` (5.12)–(5.13), built on the same row functions as the single-env
conditions in :mod:`wrappers.cbf.stochastic`, so a batched step equals N single-env filter steps.

The vector env must expose ``state`` (N, n), ``t`` (N,), ``safety_spec``, ``dt``, ``config``,
``pending_reset`` (sub-envs the next step resets, NEXT_STEP autoreset), ``check_actions``,
``action_to_control`` and ``control_to_action`` (see :mod:`safe_envs.vector.stochastic_robot`).

Diagnostics (``info["safety"]``, arrays over sub-envs): ``u_nominal``, ``u_safe``, ``intervened``,
``status``, ``fallback``, ``solve_time_s`` (the whole batch), ``conditions`` {label: {"value",
"residual", "slack"}}; when sub-envs end, ``info["safety_episode"]`` holds their totals (masked by
``info["_safety_episode"]``). On an infeasible row the fallback applies per sub-env: ``"relax"``
(the limit of the single-env relax fallback as its slack weight grows: the box point that does most
for the row, i.e. each u_j at the bound the sign of a_j favours, u_j = clip(u_nom_j) where a_j = 0),
``"nominal"``, ``"zero"`` or ``"raise"``.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.stochastic import (
    RiskAwareParameters,
    RiskAwareSpec,
    RiskSpecificationError,
    drift_integral_increment,
    parse_barrier,
    racbf_row,
    resolve_eta,
    scbf_row,
)
from wrappers.fallback import InfeasibleQPError
from wrappers.qp import solve_one_row_box_batch

BATCH_FALLBACKS = ("relax", "nominal", "zero", "raise")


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
        self._drift = self._lg = self._at = None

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
        """(a (N, m), b (N,), diagnostic value h(I_L) (N,)); keeps L_f B, L_g B and (t, x, f, g) for :meth:`observe`."""
        a, b, h, self._drift, self._lg = racbf_row(
            self.barrier, t, x, f, g, self.drift_integral, self.gamma_now, self._levels, self.margins, self.alpha
        )
        self._at = (t, x, f, g)
        return a, b, h

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """I_L ← I_L + Δt·(L_f B + L_g B·u) [+ ½ΔxᵀΔ∇²BΔx] for the sub-envs that stepped (5.11)."""
        t, x, f, g = self._at
        increment = drift_integral_increment(self.barrier, t, x, f, g, u, dt, self._drift, self._lg, self.second_order_integral)
        self.drift_integral += np.where(stepped, increment, 0.0)


def _one_constraint(spec, name):
    if name is None:
        if len(spec.constraints) != 1:
            raise ConfigError(f"a batched filter has one row: name one constraint of {list(spec.names)}")
        return spec.constraints[0]
    return spec.constraint(name)


class VectorSafetyFilter(gym.vector.VectorWrapper):
    """Minimally modify every sub-env's nominal action so that its single CBF row holds (exact batch QP)."""

    def __init__(self, env: gym.vector.VectorEnv, condition, *, control_weights=None, fallback: str = "relax", record_timing: bool = True, name: str = "cbf") -> None:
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
        self.record_timing = bool(record_timing)
        n, m = base.num_envs, self.spec_.model.control_dim
        w = np.ones(m) if control_weights is None else np.asarray(control_weights, dtype=float)
        if w.shape != (m,) or np.any(w <= 0):
            raise ConfigError(f"control_weights must be {m} positive numbers, got {control_weights}")
        self._d = np.broadcast_to(w, (n, m))
        self._lo, self._hi = self.spec_.input_bounds.lower, self.spec_.input_bounds.upper
        condition.bind(self.spec_, n)
        self._totals = self._zero_totals(n)

    @staticmethod
    def _zero_totals(n):
        return {"steps": np.zeros(n, np.int64), "interventions": np.zeros(n, np.int64), "infeasible_steps": np.zeros(n, np.int64), "cost_sum": np.zeros(n)}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        mask = np.ones(self.base.num_envs, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        self.condition.reset(mask, self.base.t, self.base.state)
        for v in self._totals.values():
            v[mask] = 0
        return obs, info

    def filter(self, t: np.ndarray, x: np.ndarray, u_nominal: np.ndarray):
        """Safe controls (N, m), feasibility mask, the row (a, b) and its diagnostic values, solve time."""
        model = self.spec_.model
        a, b, values = self.condition.row(t, x, model.f(x), model.g(x))
        start = time.perf_counter()
        u, feasible = solve_one_row_box_batch(self._d, u_nominal, a, b, self._lo, self._hi)
        elapsed = time.perf_counter() - start
        if not feasible.all():
            u = self._fallback(u, feasible, u_nominal, a)
        return u, feasible, a, b, values, elapsed

    def _fallback(self, u, feasible, u_nominal, a):
        bad = ~feasible
        if self.fallback == "raise":
            raise InfeasibleQPError(f"{self.name}: batched QP infeasible for {int(bad.sum())} sub-envs")
        clipped = np.minimum(np.maximum(u_nominal, self._lo), self._hi)
        if self.fallback == "relax":
            best = np.where(a > 0, self._hi, np.where(a < 0, self._lo, clipped))
        elif self.fallback == "zero":
            best = np.broadcast_to(np.minimum(np.maximum(0.0, self._lo), self._hi), u.shape)
        else:
            best = clipped
        u[bad] = best[bad]
        return u

    def step(self, actions):
        base = self.base
        u_nom = base.action_to_control(base.check_actions(actions))
        resetting = base.pending_reset.copy()
        stepped = ~resetting
        x, t = base.state, base.t
        u, feasible, a, b, values, elapsed = self.filter(t, x, u_nom)
        clipped = np.minimum(np.maximum(u_nom, self._lo), self._hi)
        u[resetting] = clipped[resetting]
        obs, reward, terminated, truncated, info = self.env.step(base.control_to_action(u))
        self.condition.observe(stepped, base.dt, u)
        if resetting.any():
            self.condition.reset(resetting, base.t, base.state)
            for v in self._totals.values():
                v[resetting] = 0
        intervened = stepped & (np.max(np.abs(u - clipped), axis=1) > 1e-6 * (1.0 + np.max(np.abs(clipped), axis=1)))
        infeasible = stepped & ~feasible
        tot = self._totals
        tot["steps"] += stepped
        tot["interventions"] += intervened
        tot["infeasible_steps"] += infeasible
        tot["cost_sum"] += np.where(stepped, info["cost"], 0.0)
        residual = np.einsum("ij,ij->i", a, u) - b
        info["safety"] = {
            "u_nominal": u_nom,
            "u_safe": u,
            "intervened": intervened,
            "status": np.where(feasible | resetting, "optimal", "infeasible"),
            "fallback": np.where(infeasible, self.fallback, None) if infeasible.any() else np.full(base.num_envs, None, dtype=object),
            "solve_time_s": elapsed if self.record_timing else None,
            "conditions": {self.condition.label: {"value": values, "residual": np.where(feasible, residual, np.nan), "slack": None}},
        }
        info["_safety"] = np.ones(base.num_envs, dtype=bool)
        done = terminated | truncated
        if done.any():
            info["safety_episode"] = {k: v.copy() for k, v in tot.items()}
            info["_safety_episode"] = done
        return obs, reward, terminated, truncated, info


def make_vector_filter(env: gym.vector.VectorEnv, name: str, **options: Any) -> VectorSafetyFilter:
    """The batched ``s-cbf`` or ``ra-cbf`` filter on a native vector env, with the options of the single-env builder.

    Option precedence as :func:`wrappers.make_filter`: builder defaults → the scenario's
    ``config["filters"][name]`` → ``options``. ``eta="empirical"`` samples nominal trials of the
    vector env's single-env template.
    """
    from wrappers.builders.generic import resolve_options
    from wrappers.builders.stochastic import racbf_defaults, racbf_parameters, require_stochastic, scbf_defaults

    base = env.unwrapped
    template = getattr(base, "template", None)
    if template is None:
        raise ConfigError(
            f"batched filters need a safe-envs native vector env (vectorization_mode='vector_entry_point'), got "
            f"{type(base).__name__}; to filter each sub-env of a sync/async vector env instead, pass "
            f"wrappers=[lambda env: make_filter(env, {name!r})] to gymnasium.make_vec"
        )
    require_stochastic(template, name)
    if name == "s-cbf":
        opts = resolve_options(template, name, scbf_defaults(), options)
        constraint = _batched_constraint(template, opts)
        condition = BatchedStochasticCBF(constraint, opts["alpha"], opts["beta"], opts["barrier"])
    elif name == "ra-cbf":
        opts = resolve_options(template, name, racbf_defaults(), options)
        constraint = _batched_constraint(template, opts)
        cname = constraint or template.safety_spec.constraints[0].name
        condition = BatchedRiskAwareCBF(constraint, **racbf_parameters(template, opts, cname))
    else:
        raise ConfigError(f"no batched filter named {name!r}; batched filters: 's-cbf', 'ra-cbf'")
    unsupported = [k for k in ("solver_options", "free_controls") if opts[k]]
    if unsupported or opts["solver"] not in ("auto", "closed-form"):
        raise ConfigError(
            f"the batched filter always solves its one-row QP in closed form over the batch; drop {unsupported or ['solver']}"
        )
    return VectorSafetyFilter(env, condition, control_weights=opts["control_weights"], fallback=opts["fallback"], record_timing=opts["record_timing"], name=name)


def _batched_constraint(template, opts) -> str | None:
    names = opts["constraints"]
    if names is None:
        return None
    if len(names) != 1:
        raise ConfigError(f"a batched filter has one row: give exactly one constraint, got {list(names)}")
    return names[0]
