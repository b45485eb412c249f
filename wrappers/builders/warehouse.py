"""The non-communicating C-CBF filter ``nc-c-cbf`` (thesis §6.4.2.1): one C-CBF row per agent.

For every agent the filter decides (``spec.metadata["agent"]`` on a PettingZoo agent view; every
robot of ``spec.metadata["robots"]`` on the centralized Gym view) it builds a
:class:`~wrappers.cbf.noncommunicating.NonCommunicatingConsolidatedCBF` over that agent's
constituents (``metadata["robot_constraints"]``), H = 1 − Σ e^{−w_i h_i} (6.18), the C-CBF-QP row
(6.46) with α(H) = α·H and the others' inputs at their worst case, and weights adapted by the law
named ``weight_adaptation`` (looked up in :data:`wrappers.registry.WEIGHT_ADAPTATIONS`; "qp" is
(6.21)/(6.25)). The rows of different agents involve only their own controls, so on the Gym view
the one QP is the three robots' decentralized QPs side by side.

Option precedence as in :mod:`wrappers.plan`; the scenario's ``filter_facts["consolidated"]``
carries the warehouse's gains (docs/warehouse.md §Filter).
"""

from __future__ import annotations

import importlib
from typing import Any

from safe_envs.errors import ConfigError, UnknownNameError
from wrappers.cbf.class_k import Linear
from wrappers.cbf.noncommunicating import NonCommunicatingConsolidatedCBF
from wrappers.filter import SafetyFilter
from wrappers.plan import FilterPlan, QPOptions, qp_option_defaults, resolve_plan_options

NAME = "nc-c-cbf"

#: options of the weight law "qp" (wrappers/cbf/qp_weight_adaptation.py), passed through by name
QP_LAW_OPTIONS = ("alpha_w", "alpha_p", "controllability_epsilon", "weight_rate_gain", "nominal_weight", "weight_rate_limit", "rate_bound")


def nc_c_cbf_defaults() -> dict[str, Any]:
    return {
        **qp_option_defaults(),
        "weight_adaptation": "qp",  # a WEIGHT_ADAPTATIONS name
        "w0": 1.0,  # w(0) = 1₁₀ (§6.4.2.1)
        "w_min": 0.1,
        "w_max": 50.0,
        "alpha": 1.0,  # α(H) = αH in the C-CBF row (6.46)
        "worst_case_others": True,  # False: the others' inputs predicted zero (communicating baseline)
        "drift_margin": 0.0,  # δ subtracted from every L_f h_i (the author's 0.5)
        "alpha_w": 10.0,
        "alpha_p": 1.0,
        "controllability_epsilon": 1e-8,
        "weight_rate_gain": 0.1,
        "nominal_weight": 1.0,
        "weight_rate_limit": 5.0,
        "rate_bound": None,
    }


def weight_adaptation(name: str, opts: dict):
    """A fresh instance of the weight law ``name`` with the law's options from ``opts``."""
    from wrappers.registry import WEIGHT_ADAPTATIONS

    if name not in WEIGHT_ADAPTATIONS:
        raise UnknownNameError(f"unknown weight_adaptation {name!r}; available: {', '.join(WEIGHT_ADAPTATIONS)}")
    module, _, attr = WEIGHT_ADAPTATIONS[name].partition(":")
    cls = getattr(importlib.import_module(module), attr)
    return cls(**{k: opts[k] for k in QP_LAW_OPTIONS}) if name == "qp" else cls()


def plan_nc_c_cbf(env, **options: Any) -> FilterPlan:
    """The plan of the module docstring; ConfigError if the env publishes no multi-agent spec."""
    opts = resolve_plan_options(env, NAME, nc_c_cbf_defaults(), options, groups=("consolidated",))
    spec = env.unwrapped.safety_spec
    meta = spec.metadata
    if "robot_constraints" not in meta or "agents_model" not in meta:
        raise ConfigError(
            f"filter {NAME!r} needs a multi-agent scene whose spec publishes each agent's constituents "
            "(robot_constraints) and the all-agent model (agents_model), e.g. safe_envs/Warehouse-v0"
        )
    if not opts["alpha"] > 0:
        raise ConfigError(f"{NAME}: alpha must be positive, got {opts['alpha']}")
    egos = [int(meta["agent"])] if "agent" in meta else [int(i) for i in meta["robots"]]
    conditions = tuple(
        NonCommunicatingConsolidatedCBF(
            weight_adaptation(opts["weight_adaptation"], opts),
            ego,
            meta["robot_constraints"][ego],
            worst_case=opts["worst_case_others"],
            drift_margin=float(opts["drift_margin"]),
            label=f"ccbf:robot_{ego}",
            w0=opts["w0"],
            alpha=Linear(float(opts["alpha"])),
            w_min=float(opts["w_min"]),
            w_max=float(opts["w_max"]),
        )
        for ego in egos
    )
    return FilterPlan(NAME, conditions, qp=QPOptions.from_options(opts))


def build_nc_c_cbf(env, **options: Any) -> SafetyFilter:
    """``make_filter`` entry: the SafetyFilter of :func:`plan_nc_c_cbf` (the per-agent filter on PettingZoo)."""
    plan = plan_nc_c_cbf(env, **options)
    qp = plan.qp
    return SafetyFilter(
        env, plan.conditions, estimators=plan.estimators, control_weights=qp.control_weights, solver=qp.solver,
        solver_options=dict(qp.solver_options), fallback=qp.fallback, record_timing=qp.record_timing,
        free_controls=qp.free_controls, compile_step=qp.compile_step, relax_weight=qp.relax_weight, name=plan.name,
    )
