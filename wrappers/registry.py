"""Filter construction by name: ``make_filter(env, name, **options)``.

Option precedence (lowest first): the builder's defaults, the scenario's
``config["filters"][name]`` (its thesis values), then ``**options``. Unknown options are errors.
Builders are imported lazily, so listing names imports nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from safe_envs.errors import UnknownNameError
from wrappers.plan import FilterPlan

#: name → ("module:builder", one-line description). Builders: (env, **options) -> gym.Env.
_FILTERS: dict[str, tuple[str, str]] = {
    "none": ("wrappers.builders.generic:build_none", "no safety conditions: the nominal action, bounded to 𝒰"),
    "cbf": ("wrappers.builders.generic:build_cbf", "standard CBF-QP (2.4) [relaxed rows (3.60e), FxT-CLF row (3.60d)]"),
    "blr": ("wrappers.builders.generic:build_blr", "purely robust CBF-QP, worst case over Θ (Black et al. [189], §3.4.1)"),
    "robust-adaptive-cbf": ("wrappers.builders.adaptive:build_robust_adaptive_cbf", "robust-adaptive CBF (3.51) with a chosen estimator (estimator=, default fxts-predictor)"),
    "bla": ("wrappers.builders.adaptive:build_bla", "thesis Proposed Method 1: (3.51) + FxTS filtered estimator (3.18)-(3.22), Theorem 3.3"),
    "pro": ("wrappers.builders.adaptive:build_pro", "thesis Proposed Method 2: (3.51) + FxTS law (3.35) on the perfect rate measurement (3.25)"),
    "tay": ("wrappers.builders.adaptive:build_tay", "aCBF + aCLF (Taylor & Ames [32], §3.4.1)"),
    "lop": ("wrappers.builders.adaptive:build_lop", "RaCBF without SMID (Lopez et al. [198], §3.4.1)"),
    "lsm": ("wrappers.builders.adaptive:build_lsm", "RaCBF with set-membership identification (Lopez et al. [198], §3.4.1)"),
    "zha": ("wrappers.builders.adaptive:build_zha", "adaptive robust QP, piecewise-constant disturbance estimate (Zhao et al. [87], §3.4.1)"),
    "e-cbf": ("wrappers.builders.collision:build_e_cbf", "exponential CBF on h0 (the 0-CBF of §2.3.1) + speed CBFs"),
    "ff-cbf": ("wrappers.builders.collision:build_ff_cbf", "future-focused CBF (2.17)-(2.20) + speed CBFs"),
    "rff-cbf": ("wrappers.builders.collision:build_rff_cbf", "relaxed future-focused CBF (2.23) + speed CBFs"),
    "s-cbf": ("wrappers.builders.stochastic:build_s_cbf", "stochastic CBF-QP (5.6): generator ≤ −αB + β, risk bound (5.7)"),
    "ra-cbf": ("wrappers.builders.stochastic:build_ra_cbf", "risk-aware CBF-QP (5.12)–(5.13): risk ≤ ρ_d over [0, T] [cascaded levels, Thm 5.4]"),
    "koopman-robust": ("wrappers.builders.koopman:plan_koopman_robust", "robust CBF (4.48) on the FxT Koopman-generator estimate (4.39), bound ξ(t) (4.43)"),
    "koopman-robust-adaptive": ("wrappers.builders.koopman:plan_koopman_robust_adaptive", "robust-adaptive CBF (4.51) on the FxT Koopman-generator estimate (4.39)"),
    "koopman-naive": ("wrappers.builders.koopman:plan_koopman_naive", "CBF with the FxT Koopman estimate d̂ (4.41) taken as exact (§4.4.2)"),
    "dd-km": ("wrappers.builders.koopman:plan_dd_km", "CBF with d̂ from the data-driven Koopman matrix (EDMD [119], (4.25), (4.27)), taken as exact"),
    "dd-kg": ("wrappers.builders.koopman:plan_dd_kg", "CBF with d̂ from EDMD on the Koopman generator ([122], (4.26)), taken as exact"),
}


def filter_names() -> tuple[str, ...]:
    return tuple(_FILTERS)


def describe_filters() -> dict[str, str]:
    return {name: desc for name, (_, desc) in _FILTERS.items()}


def _builder(name: str):
    if name not in _FILTERS:
        raise UnknownNameError(f"unknown filter {name!r}; available: {', '.join(_FILTERS)}")
    module, _, attr = _FILTERS[name][0].partition(":")
    return getattr(importlib.import_module(module), attr)


def make_filter(env: Any, name: str, **options: Any) -> Any:
    """Wrap ``env`` with the filter called ``name``.

    For a Gymnasium env this returns a :class:`~wrappers.filter.SafetyFilter`; for a native vector
    env the batched filter of :mod:`wrappers.vector_filter`; for a PettingZoo ParallelEnv one
    decentralized filter per agent (:mod:`wrappers.multi_agent`). A name that does
    not apply to the env raises a clear error saying why. ``"a+b"`` composes filters into ONE
    QP holding the conditions and estimators of both (never two sequential projections); the
    objective, solver and fallback come from the first, and ``options`` go to every part.
    """
    if isinstance(env, gym.vector.VectorEnv):
        from wrappers.vector_filter import make_vector_filter

        return make_vector_filter(env, name, **options)
    if not isinstance(env, gym.Env) and hasattr(env, "possible_agents"):
        from wrappers.multi_agent import make_parallel_filter

        return make_parallel_filter(env, name, _builder(name) if "+" not in name else _composite_builder(name), **options)
    if "+" in name:
        return _composite_builder(name)(env, **options)
    built = _builder(name)(env, **options)
    if isinstance(built, FilterPlan):
        from wrappers.filter import SafetyFilter

        qp = built.qp
        return SafetyFilter(
            env, built.conditions, estimators=built.estimators, control_weights=qp.control_weights, solver=qp.solver,
            solver_options=dict(qp.solver_options), fallback=qp.fallback, record_timing=qp.record_timing,
            free_controls=qp.free_controls, compile_step=qp.compile_step, relax_weight=qp.relax_weight, name=built.name,
        )
    return built


def _composite_builder(name: str):
    parts = [p.strip() for p in name.split("+")]
    if len(parts) < 2 or not all(parts):
        raise UnknownNameError(f"malformed composite filter name {name!r}; write e.g. 'rff-cbf+cbf'")
    builders = [_builder(p) for p in parts]

    def build(env, **options):
        from wrappers.filter import SafetyFilter

        filters = [b(env, **options) for b in builders]
        first = filters[0]
        return SafetyFilter(
            env,
            [c for f in filters for c in f.conditions],
            estimators=[e for f in filters for e in f.estimators],
            control_weights=first._saved_kwargs["control_weights"],
            solver=first._saved_kwargs["solver"],
            solver_options=first._saved_kwargs["solver_options"],
            fallback=first._saved_kwargs["fallback"],
            record_timing=first.record_timing,
            free_controls=first._saved_kwargs["free_controls"],
            compile_step=first._saved_kwargs["compile_step"],
            name=name,
        )

    return build
