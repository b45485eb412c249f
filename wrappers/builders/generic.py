"""Builders for the generic filters ``none``, ``cbf`` and ``blr``.

A builder reads its defaults, the scenario's ``config["filters"][name]`` and the caller's
options (in that order of precedence), builds condition objects from the env's SafetySpec, and
returns a :class:`~wrappers.filter.SafetyFilter`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.config import merge_config
from safe_envs.errors import ConfigError
from wrappers.cbf.exponential import ExponentialCBF
from wrappers.cbf import FixedTimeCLF, KnownParameters, RelaxedCBF, WorstCaseParameters, ZeroingCBF, parse_class_k
from wrappers.filter import SafetyFilter


def filter_defaults() -> dict[str, Any]:
    """Options every filter takes: the QP objective, the solver, and what to do when it fails."""
    return {
        "control_weights": None,  # W of the objective (default: identity)
        "solver": "auto",
        "solver_options": {},
        "fallback": "relax",
        "record_timing": True,
        "free_controls": None,  # indices of the controls the QP decides (others: bounded nominal)
        "compile_step": True,  # fuse rows + QP into one generated function when possible (wrappers/compiled_step.py)
    }


def build_safety_filter(env: gym.Env, conditions, opts: dict, name: str, estimators=()) -> SafetyFilter:
    """The SafetyFilter of resolved options ``opts`` (which hold every :func:`filter_defaults` key)."""
    return SafetyFilter(
        env,
        conditions,
        estimators=estimators,
        control_weights=opts["control_weights"],
        solver=opts["solver"],
        solver_options=opts["solver_options"],
        fallback=opts["fallback"],
        record_timing=opts["record_timing"],
        free_controls=opts["free_controls"],
        compile_step=opts["compile_step"],
        name=name,
    )


def cbf_defaults() -> dict[str, Any]:
    return {
        "alpha": "linear:1.0",  # class-K α of (2.4); ignored when `relaxation` is set
        "relaxation": None,  # {"delta_min": 1.0, "weight": 10.0}: relaxed rows (3.60e) instead of (2.4)
        "clf": None,  # {"settling_time": 4.0, "mu": 5.0, "weight": 100.0}: FxT-CLF row (3.60d)
        "exponential": None,  # {"l0": 10.0, "l1": √60}: relative-degree-2 constraints get the exponential CBF row
        "parameters": "nominal",  # models with Δ(x)θ: "nominal" (θ̂ = nominal_theta) | "worst_case" (over Θ)
        "nominal_theta": None,  # default θ̂ = 0
        "constraints": None,  # subset of constraint names (default: all)
        **filter_defaults(),
    }


def resolve_options(env: gym.Env, name: str, defaults: dict, options: dict) -> dict:
    scenario = env.unwrapped.config.get("filters", {}).get(name, {}) if hasattr(env.unwrapped, "config") else {}
    merged = merge_config(defaults, scenario, where=f"filters.{name} (scenario config)")
    return merge_config(merged, options, where=f"filters.{name}")


def parameter_treatment(env: gym.Env, mode: str, nominal_theta):
    spec = env.unwrapped.safety_spec
    if not spec.model.has_regressor:
        return None
    if mode == "nominal":
        theta = np.zeros(spec.model.param_dim) if nominal_theta is None else np.asarray(nominal_theta, float)
        if theta.shape != (spec.model.param_dim,) or not np.all(np.isfinite(theta)):
            raise ConfigError(f"nominal_theta must be {spec.model.param_dim} finite numbers, got {nominal_theta!r}")
        return KnownParameters(theta)
    if mode == "worst_case":
        if spec.parameter_bounds is None:
            raise ConfigError("worst-case parameters need the scenario's parameter bounds Θ (spec.parameter_bounds)")
        return WorstCaseParameters(spec.parameter_bounds.lower, spec.parameter_bounds.upper)
    raise ConfigError(f"parameters must be 'nominal' or 'worst_case', got {mode!r}")


def cbf_conditions(opts: dict, treatment, spec) -> list:
    names = opts["constraints"]
    conditions = []
    if opts["exponential"] is not None:
        # relative-degree-2 constraints (L_g h = 0) get exponential rows; the others keep (2.4) / (3.60e)
        gains = merge_config({"l0": 10.0, "l1": 60.0**0.5}, opts["exponential"], where="exponential")
        names = list(spec.names if names is None else names)
        second = [n for n in names if spec.constraint(n).relative_degree == 2]
        if second:
            conditions.append(ExponentialCBF(second, gains["l0"], gains["l1"]))
        names = [n for n in names if n not in second]
    if names is None or names:
        if opts["relaxation"] is not None:
            relax = merge_config({"delta_min": 1.0, "weight": 10.0}, opts["relaxation"], where="relaxation")
            conditions.append(RelaxedCBF(names, relax["delta_min"], relax["weight"], parameters=treatment))
        else:
            conditions.append(ZeroingCBF(names, parse_class_k(opts["alpha"]), parameters=treatment))
    if opts["clf"] is not None:
        clf = merge_config({"settling_time": 4.0, "mu": 5.0, "weight": 100.0}, opts["clf"], where="clf")
        conditions.append(FixedTimeCLF(clf["settling_time"], clf["mu"], clf["weight"], parameters=treatment))
    return conditions


def build_none(env: gym.Env, **options: Any) -> SafetyFilter:
    """No conditions: the QP is the projection of u_nom onto 𝒰 (diagnostics stay uniform)."""
    opts = resolve_options(env, "none", filter_defaults(), options)
    return build_safety_filter(env, [], opts, "none")


def build_cbf(env: gym.Env, **options: Any) -> SafetyFilter:
    """Standard CBF-QP on the nominal model (θ̂ = nominal_theta, default 0)."""
    opts = resolve_options(env, "cbf", cbf_defaults(), options)
    treatment = parameter_treatment(env, opts["parameters"], opts["nominal_theta"])
    return build_safety_filter(env, cbf_conditions(opts, treatment, env.unwrapped.safety_spec), opts, "cbf")


def build_blr(env: gym.Env, **options: Any) -> SafetyFilter:
    """Purely robust CBF-QP: φ_h = min over Θ, φ_V = max over Θ (SCENARIOS.md §3.6 "BLR")."""
    spec = env.unwrapped.safety_spec
    if not spec.model.has_regressor:
        raise ConfigError(
            f"'blr' is a robust filter against parametric uncertainty Δ(x)θ; "
            f"{type(env.unwrapped).__name__} has no parametric regressor"
        )
    defaults = cbf_defaults()
    defaults["parameters"] = "worst_case"
    opts = resolve_options(env, "blr", defaults, options)
    treatment = parameter_treatment(env, opts["parameters"], opts["nominal_theta"])
    return build_safety_filter(env, cbf_conditions(opts, treatment, spec), opts, "blr")
