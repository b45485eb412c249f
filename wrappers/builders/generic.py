"""Plans of the generic filters ``none``, ``cbf`` and ``blr`` (any control-affine scenario).

Each plan reads its defaults, the scenario's facts (group ``"qp"``: a shared ``relaxation`` or
``clf`` block, ``free_controls``), the user's ``config["filters"][name]`` and the caller's options
(:func:`wrappers.plan.resolve_plan_options`), and builds condition objects from the env's SafetySpec.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf import FixedTimeCLF, KnownParameters, RelaxedCBF, WorstCaseParameters, ZeroingCBF, parse_class_k
from wrappers.cbf.clf_batched import BatchedFixedTimeCLF
from wrappers.cbf.exponential import ExponentialCBF
from wrappers.cbf.exponential_batched import BatchedExponentialCBF
from wrappers.cbf.zeroing_batched import BatchedRelaxedCBF, BatchedZeroingCBF
from wrappers.plan import FilterPlan, QPOptions, qp_option_defaults, resolve_plan_options


#: the scenario fact groups the zeroing-CBF plans read: relaxed rows (3.60e), the FxT-CLF block (3.60d),
#: class-K gains, exponential-CBF gains
CBF_FACT_GROUPS = ("relaxed_rows", "clf", "class_k", "exponential")


def cbf_defaults() -> dict[str, Any]:
    return {
        "alpha": "linear:1.0",  # class-K α of (2.4); ignored when `relaxation` is set
        "relaxation": None,  # {"delta_min", "weight"}: relaxed rows (3.60e) instead of (2.4)
        "clf": None,  # {"settling_time", "mu", "weight"}: FxT-CLF row (3.60d)
        "l0": None,  # exponential CBF gains (ḧ + l1 ḣ + l0 h ≥ 0) for relative-degree-2 constraints
        "l1": None,
        "parameters": "nominal",  # models with Δ(x)θ: "nominal" (θ̂ = nominal_theta) | "worst_case" (over Θ)
        "nominal_theta": None,  # default θ̂ = 0
        "constraints": None,  # subset of constraint names (default: all)
        **qp_option_defaults(),
    }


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


def required_block(block: Any, keys: tuple[str, ...], where: str) -> dict[str, Any]:
    """A gains block with exactly ``keys`` (its numbers live with the scenario that publishes them)."""
    if not isinstance(block, dict):
        raise ConfigError(f"{where} must be a mapping with the keys {list(keys)}, got {block!r}")
    unknown, missing = sorted(set(block) - set(keys)), [k for k in keys if k not in block]
    if unknown or missing:
        raise ConfigError(f"{where}: unknown key(s) {unknown}, missing key(s) {missing}; valid keys: {list(keys)}")
    return dict(block)


def fixed_time_clf(block: Any, treatment) -> FixedTimeCLF:
    """The FxT-CLF row (3.60d) of a ``clf`` block {settling_time, mu, weight}."""
    clf = required_block(block, ("settling_time", "mu", "weight"), "clf")
    return FixedTimeCLF(clf["settling_time"], clf["mu"], clf["weight"], parameters=treatment)


def cbf_conditions(opts: dict, treatment, spec, name: str = "cbf") -> list:
    names = opts["constraints"]
    conditions = []
    names = list(spec.names if names is None else names)
    second = [n for n in names if spec.constraint(n).relative_degree == 2]
    if second:
        # L_g h ≡ 0 makes (2.4) void on these: they get exponential rows, the others keep (2.4) / (3.60e)
        if opts["l0"] is None or opts["l1"] is None:
            raise ConfigError(
                f"'{name}': constraints {second} have relative degree 2, where the standard row (2.4) has L_g h = 0: "
                f"give the exponential CBF gains l0, l1 (the scenario publishes none)"
            )
        conditions.append(ExponentialCBF(second, opts["l0"], opts["l1"]))
        names = [n for n in names if n not in second]
    if names:
        if opts["relaxation"] is not None:
            relax = required_block(opts["relaxation"], ("delta_min", "weight"), "relaxation")
            conditions.append(RelaxedCBF(names, relax["delta_min"], relax["weight"], parameters=treatment))
        else:
            conditions.append(ZeroingCBF(names, parse_class_k(opts["alpha"]), parameters=treatment))
    if opts["clf"] is not None:
        conditions.append(fixed_time_clf(opts["clf"], treatment))
    return conditions


def qp_plan(name: str, conditions, opts: dict, estimators=()) -> FilterPlan:
    """The plan of resolved options ``opts`` (which hold every :func:`~wrappers.plan.qp_option_defaults` key)."""
    return FilterPlan(name, tuple(conditions), tuple(estimators), QPOptions.from_options(opts))


def plan_none(env: gym.Env, **options: Any) -> FilterPlan:
    """No conditions: the QP is the projection of u_nom onto 𝒰 (diagnostics stay uniform)."""
    opts = resolve_plan_options(env, "none", qp_option_defaults(), options)
    return qp_plan("none", [], opts)


def plan_cbf(env: gym.Env, **options: Any) -> FilterPlan:
    """Standard CBF-QP on the nominal model (θ̂ = nominal_theta, default 0); on a native vector env the
    batched conditions of :func:`batched_cbf_conditions`."""
    from wrappers.builders.stochastic import batch_template  # stochastic builds on this module

    target, batched = batch_template(env)
    opts = resolve_plan_options(target, "cbf", cbf_defaults(), options, groups=CBF_FACT_GROUPS)
    treatment = parameter_treatment(target, opts["parameters"], opts["nominal_theta"])
    if batched:
        return qp_plan("cbf", batched_cbf_conditions(opts, treatment, target.unwrapped.safety_spec), opts)
    return qp_plan("cbf", cbf_conditions(opts, treatment, target.unwrapped.safety_spec), opts)


def batched_cbf_conditions(opts: dict, treatment, spec, name: str = "cbf") -> list:
    """The batched conditions of the cbf / blr plan, as :func:`cbf_conditions` builds the single ones:
    (2.4) — or the relaxed rows (3.60e) with ``relaxation`` — on relative-degree-1 constraints, or the
    exponential rows on relative-degree-2 ones (one kind per filter), and the FxT-CLF row (3.60d) with
    ``clf``."""
    names = list(spec.names if opts["constraints"] is None else opts["constraints"])
    second = [n for n in names if spec.constraint(n).relative_degree == 2]
    if second and len(second) < len(names):
        raise ConfigError(
            f"'{name}': the batched filter takes one kind of CBF row; constraints {second} have relative degree 2 and "
            f"{[n for n in names if n not in second]} relative degree 1: choose one kind with constraints=[...]"
        )
    if second:
        if opts["l0"] is None or opts["l1"] is None:
            raise ConfigError(
                f"'{name}': constraints {second} have relative degree 2, where the standard row (2.4) has L_g h = 0: "
                f"give the exponential CBF gains l0, l1 (the scenario publishes none)"
            )
        conditions = [BatchedExponentialCBF(second, opts["l0"], opts["l1"])]
    elif opts["relaxation"] is not None:
        relax = required_block(opts["relaxation"], ("delta_min", "weight"), "relaxation")
        conditions = [BatchedRelaxedCBF(opts["constraints"], relax["delta_min"], relax["weight"], parameters=treatment)]
    else:
        conditions = [BatchedZeroingCBF(opts["constraints"], parse_class_k(opts["alpha"]), parameters=treatment)]
    if opts["clf"] is not None:
        clf = required_block(opts["clf"], ("settling_time", "mu", "weight"), "clf")
        conditions.append(BatchedFixedTimeCLF(clf["settling_time"], clf["mu"], clf["weight"], parameters=treatment))
    return conditions


def plan_blr(env: gym.Env, **options: Any) -> FilterPlan:
    """Purely robust CBF-QP: φ_h = min over Θ, φ_V = max over Θ (Black et al. [189], "BLR" of §3.4.1);
    on a native vector env the same rows batched (:func:`batched_cbf_conditions`) with the worst-case φ_h."""
    from wrappers.builders.stochastic import batch_template  # stochastic builds on this module

    target, batched = batch_template(env)
    spec = target.unwrapped.safety_spec
    if not spec.model.has_regressor:
        raise ConfigError(
            f"'blr' is a robust filter against parametric uncertainty Δ(x)θ; "
            f"{type(target.unwrapped).__name__} has no parametric regressor"
        )
    defaults = cbf_defaults()
    defaults["parameters"] = "worst_case"
    opts = resolve_plan_options(target, "blr", defaults, options, groups=CBF_FACT_GROUPS)
    treatment = parameter_treatment(target, opts["parameters"], opts["nominal_theta"])
    if batched:
        return qp_plan("blr", batched_cbf_conditions(opts, treatment, spec, "blr"), opts)
    return qp_plan("blr", cbf_conditions(opts, treatment, spec, "blr"), opts)
