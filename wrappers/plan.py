"""Filter plans: a filter name resolves to data, and one front-end per env kind wraps it.

A plan function ``plan_x(env, **options) -> FilterPlan`` (one per filter name, listed in
:mod:`wrappers.registry`) reads the env's published facts and the caller's options and returns
what the QP holds: its conditions, the estimators they query, and the QP options. It builds no
wrapper. :func:`wrappers.make_filter` hands the plan to the front-end of the env's kind — the
single-env :class:`~wrappers.filter.SafetyFilter`, the batched vector filter, or one
decentralized filter per PettingZoo agent. ``plan_a + plan_b`` is one QP holding both.

Option precedence (lowest first), resolved by :func:`resolve_plan_options`:

1. the plan's defaults (``qp_option_defaults()`` plus its own);
2. the env's ``filter_facts["qp"]`` — QP-level facts every plan reads (which controls the QP
   decides, a shared relaxation or CLF block), for the keys the plan has;
3. the env's ``filter_facts[group]`` for each condition-type group the plan reads (e.g.
   ``"stochastic"``: the thesis's α, β of (5.6)), again only for keys the plan has;
4. the user's ``config["filters"][name]`` (the env carries it, never reads it);
5. ``**options``.

Unknown options (not in the defaults) are :class:`~safe_envs.errors.ConfigError`\\ s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, Mapping, Protocol, Sequence

import numpy as np

from safe_envs.config import merge_config
from safe_envs.errors import ConfigError

if TYPE_CHECKING:
    from safe_envs.spec import SafetySpec
    from wrappers.cbf.base import Condition
    from wrappers.estimators.base import Estimator


class FilterTarget(Protocol):
    """What a filter needs from the env under it (``env.unwrapped`` of a safe-envs env).

    ``safety_spec`` (known model, constraints, bounds), ``state`` and ``t`` (the true state the
    filter acts on), ``dt``, ``config`` (whose ``"filters"`` map holds the user's per-filter
    options), ``filter_facts`` (the scenario's QP-level facts, see the module docstring), and
    ``state_derivative`` (the perfect rate sensor, read only by estimators that say so by name).
    """

    safety_spec: "SafetySpec"
    dt: float
    config: Mapping[str, Any]
    filter_facts: Mapping[str, Mapping[str, Any]]
    state_derivative: np.ndarray | None

    @property
    def state(self) -> np.ndarray: ...

    @property
    def t(self) -> float: ...


def qp_option_defaults() -> dict[str, Any]:
    """The options every filter takes (the one list of them): the QP objective, solver, fallback."""
    return {
        "control_weights": None,  # W of the objective ½(u − u_nom)ᵀW(u − u_nom) (default: identity)
        "solver": "auto",  # "auto" | "closed-form" | "daqp" | "clarabel" | any qpsolvers backend
        "solver_options": {},
        "fallback": "relax",  # on an infeasible QP: "relax" | "zero" | "hold" | "nominal" | "raise" | callable
        "record_timing": True,  # False puts None in solve_time_s (deterministic infos for check_env)
        "free_controls": None,  # indices of the controls the QP decides (others: bounded nominal)
        "compile_step": True,  # fuse rows + QP into one generated function when possible
    }


@dataclass(frozen=True)
class QPOptions:
    """The QP-level options of a plan (see :func:`qp_option_defaults`)."""

    control_weights: tuple[float, ...] | None = None
    solver: str = "auto"
    solver_options: Mapping[str, Any] = field(default_factory=dict)
    fallback: Any = "relax"
    record_timing: bool = True
    free_controls: tuple[int, ...] | None = None
    compile_step: bool = True
    relax_weight: float = 1e6

    @classmethod
    def from_options(cls, opts: Mapping[str, Any]) -> "QPOptions":
        """The QP options held in resolved plan options ``opts`` (other keys are the plan's own)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in opts.items() if k in names}
        if kw.get("control_weights") is not None:
            kw["control_weights"] = tuple(float(w) for w in np.asarray(kw["control_weights"], dtype=float).ravel())
        if kw.get("free_controls") is not None:
            kw["free_controls"] = tuple(int(i) for i in kw["free_controls"])
        kw["solver_options"] = dict(kw.get("solver_options") or {})
        return cls(**kw)


@dataclass(frozen=True)
class FilterPlan:
    """What one QP holds: conditions (rows), the estimators they query, and the QP options.

    ``a + b`` is one QP with the conditions and estimators of both (never two sequential
    projections); the QP options and the objective come from ``a``.
    """

    name: str
    conditions: tuple["Condition", ...]
    estimators: tuple["Estimator", ...] = ()
    qp: QPOptions = QPOptions()

    def __post_init__(self) -> None:
        object.__setattr__(self, "conditions", tuple(self.conditions))
        object.__setattr__(self, "estimators", tuple(self.estimators))

    def __add__(self, other: "FilterPlan") -> "FilterPlan":
        if not isinstance(other, FilterPlan):
            return NotImplemented
        return FilterPlan(
            f"{self.name}+{other.name}",
            self.conditions + other.conditions,
            self.estimators + tuple(e for e in other.estimators if all(e is not s for s in self.estimators)),
            self.qp,
        )

    def with_qp(self, **changes: Any) -> "FilterPlan":
        return replace(self, qp=replace(self.qp, **changes))


def filter_target(env: Any, name: str) -> FilterTarget:
    """``env.unwrapped`` if it is a safe-envs env a filter can sit on, else a clear ConfigError."""
    base = getattr(env, "unwrapped", env)
    missing = [a for a in ("safety_spec", "dt", "config", "filter_facts") if not hasattr(base, a)]
    if missing:
        raise ConfigError(
            f"filter {name!r} needs a safe-envs environment (one publishing a SafetySpec and its filter facts); "
            f"{type(base).__name__} lacks {', '.join(missing)}"
        )
    return base


def resolve_plan_options(
    env: Any, name: str, defaults: Mapping[str, Any], options: Mapping[str, Any], groups: Sequence[str] = ()
) -> dict[str, Any]:
    """Merge the option sources of the module docstring, lowest precedence first."""
    base = filter_target(env, name)
    facts = base.filter_facts
    merged = dict(defaults)
    for group in ("qp", *groups):
        published = facts.get(group, {})
        relevant = {k: v for k, v in published.items() if k in merged}
        merged = merge_config(merged, relevant, where=f"filter_facts.{group}")
    user = (base.config.get("filters") or {}).get(name, {})
    merged = merge_config(merged, user, where=f"filters.{name} (config)")
    return merge_config(merged, options, where=f"filters.{name}")
