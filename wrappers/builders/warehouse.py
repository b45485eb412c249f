"""``c-cbf`` on a non-communicating multi-agent scene (thesis §6.4.2.1): one C-CBF row per agent.

:func:`wrappers.builders.consolidated.plan_c_cbf` hands over to this plan when the spec publishes
every agent's constituents and the all-agent model (``robot_constraints``, ``agents_model``).

For every agent the filter decides (``spec.metadata["agent"]`` on a PettingZoo agent view; every
robot of ``spec.metadata["robots"]`` on the centralized Gym view) it builds a
:class:`~wrappers.cbf.noncommunicating.NonCommunicatingConsolidatedCBF` over that agent's
constituents (``metadata["robot_constraints"]``), H = 1 − Σ e^{−w_i h_i} (6.18), the C-CBF-QP row
(6.46) with α = ``alpha`` and the others' inputs at their worst case, and weights adapted by the law
named ``weight_adaptation`` (:data:`wrappers.registry.WEIGHT_ADAPTATIONS`; "qp" is (6.21)/(6.25))
with the law's options ``adaptation`` — the same option names and forms as ``c-cbf``
(:mod:`wrappers.builders.consolidated`). The rows of different agents involve only their own controls, so on the Gym view
the one QP is the three robots' decentralized QPs side by side.

Option precedence as in :mod:`wrappers.plan`; the scenario's ``filter_facts["consolidated"]``
carries the warehouse's gains (docs/warehouse.md §Filter).
"""

from __future__ import annotations

from typing import Any

from safe_envs.errors import ConfigError
from wrappers.builders.consolidated import weight_law_factory
from wrappers.cbf.consolidated import parse_consolidated_alpha
from wrappers.cbf.noncommunicating import NonCommunicatingConsolidatedCBF
from wrappers.plan import FilterPlan, QPOptions, qp_option_defaults, resolve_plan_options

NAME = "c-cbf"


def nc_c_cbf_defaults() -> dict[str, Any]:
    """The ``c-cbf`` options that apply per agent (same names and forms), plus the non-communicating ones."""
    return {
        **qp_option_defaults(),
        "alpha": "linear:1.0",  # α of the C-CBF row (6.14), as for c-cbf
        "w0": 1.0,  # w(0) = 1₁₀ (§6.4.2.1)
        "w_min": 0.1,
        "w_max": 50.0,
        "bound_margin": 0.01,
        "weight_adaptation": "qp",  # a WEIGHT_ADAPTATIONS name; "qp" is (6.21)/(6.25)
        "adaptation": {},  # keyword options of that law's class
        "worst_case_others": True,  # False: the others' inputs predicted zero (the communicating baseline)
        "drift_margin": 0.0,  # δ subtracted from every L_f h_i (the author's 0.5)
    }


def plan_noncommunicating_c_cbf(env, **options: Any) -> FilterPlan:
    """The plan of the module docstring; ConfigError if the env publishes no multi-agent spec."""
    options = dict(options)
    law_options = options.pop("adaptation", {})
    opts = resolve_plan_options(env, NAME, nc_c_cbf_defaults(), options, groups=("consolidated",))
    make_law = weight_law_factory(NAME, opts, law_options)
    meta = env.unwrapped.safety_spec.metadata
    if "robot_constraints" not in meta or "agents_model" not in meta:
        raise ConfigError(
            f"filter {NAME!r} needs a multi-agent scene whose spec publishes each agent's constituents "
            "(robot_constraints) and the all-agent model (agents_model), e.g. safe_envs/Warehouse-v0"
        )
    egos = [int(meta["agent"])] if "agent" in meta else [int(i) for i in meta["robots"]]
    conditions = tuple(
        NonCommunicatingConsolidatedCBF(
            make_law(),
            ego,
            meta["robot_constraints"][ego],
            worst_case=opts["worst_case_others"],
            drift_margin=float(opts["drift_margin"]),
            label=f"ccbf:robot_{ego}",
            w0=opts["w0"],
            alpha=parse_consolidated_alpha(opts["alpha"]),
            w_min=float(opts["w_min"]),
            w_max=float(opts["w_max"]),
            bound_margin=float(opts["bound_margin"]),
        )
        for ego in egos
    )
    return FilterPlan(NAME, conditions, qp=QPOptions.from_options(opts))
