"""Plans of the Chapter 3 filters: ``robust-adaptive-cbf``, ``bla``, ``pro`` and the literature
baselines ``tay``, ``lop``, ``lsm``, ``zha`` (``blr`` lives in :mod:`wrappers.builders.generic`).

Every plan resolves its options with :func:`wrappers.plan.resolve_plan_options`: its defaults, the
scenario's QP facts (e.g. the relaxed rows and FxT-CLF block of the shoot-the-gap QP (3.60)), the
user's config, the caller's options. Each applies to any env whose model has a parametric
regressor Δ(x) and publishes the admissible box Θ; otherwise it raises :class:`ConfigError` saying why.
"""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium as gym

from safe_envs.errors import ConfigError
from wrappers.builders.generic import CBF_FACT_GROUPS, fixed_time_clf, qp_plan, required_block
from wrappers.cbf import WorstCaseParameters, parse_class_k
from wrappers.cbf.baselines import AdaptiveBarrierCBF, DisturbanceRobustCBF, DisturbanceRobustCLF, SoftenedInputBounds
from wrappers.cbf.robust_adaptive import ErrorBoxParameters, EstimatedParameters, RobustAdaptiveCBF
from wrappers.plan import FilterPlan, qp_option_defaults, resolve_plan_options
from wrappers.registry import ESTIMATORS

def _common() -> dict[str, Any]:
    return {
        "constraints": None,  # subset of constraint names (default: all)
        "clf": None,  # {"settling_time", "mu", "weight"}: FxT-CLF row (3.60d)
        **qp_option_defaults(),
    }


def _require_parametric(env: gym.Env, name: str):
    spec = env.unwrapped.safety_spec
    if not spec.model.has_regressor:
        raise ConfigError(f"{name!r} adapts to parametric uncertainty Δ(x)θ; {type(env.unwrapped).__name__} has no parametric regressor")
    if spec.parameter_bounds is None:
        raise ConfigError(f"{name!r} needs the admissible parameter box Θ, which {type(env.unwrapped).__name__} does not publish")
    return spec


def make_estimator(estimator_name: str, spec, options: dict, where: str, **fixed_values):
    """The registered estimator ``estimator_name`` on ``spec`` with its fixed arguments (their values
    replaced by ``fixed_values``) and the user's ``options``; unknown options are a :class:`ConfigError`."""
    entry = ESTIMATORS.get(estimator_name)
    cls, fixed = entry.load(), {**entry.extra["fixed"], **fixed_values}
    params = inspect.signature(cls.__init__).parameters
    unknown = sorted(set(options) - set(params) | (set(options) & set(fixed)))
    if unknown:
        valid = sorted(set(params) - {"self", "spec"} - set(fixed))
        raise ConfigError(f"unknown {where} option(s) {unknown}; valid: {valid}")
    return cls(spec, **fixed, **options)


def _clf(opts, treatment):
    return [] if opts["clf"] is None else [fixed_time_clf(opts["clf"], treatment)]


def _relaxation(opts):
    return None if opts["relaxation"] is None else required_block(opts["relaxation"], ("delta_min", "weight"), "relaxation")


def _robust_adaptive(env, name: str, estimator_name: str | None, options: dict) -> FilterPlan:
    spec = _require_parametric(env, name)
    defaults = {
        **_common(),
        "estimator_options": {},  # gains of the estimator (see wrappers.estimators.fixed_time)
        "alpha": "linear:1.0",  # class-K α of (3.51); ignored when `relaxation` is set
        "relaxation": None,  # {"delta_min", "weight"}: the relaxed rows −δ_i·h_r of (3.60e)
        "high_order": None,  # {"k1", "k0"}: Remark 3.7 rows for relative-degree-2 constraints
    }
    if estimator_name is None:
        defaults["estimator"] = "fxts-predictor"
    opts = resolve_plan_options(env, name, defaults, options, groups=CBF_FACT_GROUPS)
    est_name = estimator_name if estimator_name is not None else opts["estimator"]
    if not ESTIMATORS.get(est_name).extra["robust_adaptive"]:
        usable = [e.name for e in ESTIMATORS.entries() if e.extra["robust_adaptive"]]
        raise ConfigError(
            f"estimator {est_name!r} is the law of {', '.join(ESTIMATORS.get(est_name).extra['used_by'])}; "
            f"{name!r} needs an estimate with an error box (3.53): {', '.join(usable)}"
        )
    estimator = make_estimator(est_name, spec, opts["estimator_options"], f"{name}.estimator_options")
    treatment = ErrorBoxParameters(estimator)  # (3.53); the CLF takes the worst case too (author's code)
    cbf = RobustAdaptiveCBF(
        estimator,
        opts["constraints"],
        alpha=parse_class_k(opts["alpha"]),
        relaxation=_relaxation(opts),
        high_order=opts["high_order"],
        parameters=treatment,
    )
    return qp_plan(name, [cbf, *_clf(opts, treatment)], opts, estimators=(estimator,))


def plan_robust_adaptive_cbf(env: gym.Env, **options: Any) -> FilterPlan:
    """Robust-adaptive CBF (3.51) with a chosen estimator (``estimator=``, default ``fxts-predictor``)."""
    return _robust_adaptive(env, "robust-adaptive-cbf", None, options)


def plan_bla(env: gym.Env, **options: Any) -> FilterPlan:
    """Thesis Proposed Method 1: (3.51) with the Theorem 3.3 filtered estimator (3.18)–(3.22)."""
    return _robust_adaptive(env, "bla", "fxts-filter", options)


def plan_pro(env: gym.Env, **options: Any) -> FilterPlan:
    """Thesis Proposed Method 2: (3.51) with the Theorem 3.4 law (3.35) on the perfect rate measurement (3.25)."""
    return _robust_adaptive(env, "pro", "fxts-perfect-rate", options)


def plan_tay(env: gym.Env, **options: Any) -> FilterPlan:
    """TAY (Taylor & Ames [32]): aCBF rows on h_a (worst case over Θ) and an aCLF with θ̂̇ = Γ(∂V/∂x·Δ)ᵀ.

    Two options reproduce the author's TAY code (docs/sources.md §3.6); the defaults are [32] with the
    thesis's QP (3.60):

    * ``input_relaxation`` (default None: 𝒰 hard, (3.60b)) = ``{"delta_min", "weight"}`` (unset
      entries: the scenario's relaxation block, the δ slots the code reuses) puts the rows on a virtual input allowed outside 𝒰 at a
      price (:class:`~wrappers.cbf.baselines.SoftenedInputBounds`); the applied input is its
      saturation to 𝒰, for which the rows then need not hold.
    * ``clf_parameters``: ``"estimate"`` (default, the aCLF of [32]: θ̂) or ``"worst_case"`` (the
      code's CLF drift, max over Θ; θ̂ is still adapted but no row uses it).
    """
    spec = _require_parametric(env, "tay")
    defaults = {
        **_common(),
        "alpha_a": 1.3,
        "estimator_options": {},
        "input_relaxation": None,
        "clf_parameters": "estimate",
        "relaxation": None,  # not a row option of TAY's aCBF (no class-K term to relax): the δ slots of input_relaxation
    }
    opts = resolve_plan_options(env, "tay", defaults, options, groups=CBF_FACT_GROUPS)
    estimator = make_estimator("acbf-clf-gradient", spec, opts["estimator_options"], "tay.estimator_options")
    bounds = spec.parameter_bounds
    worst_case = WorstCaseParameters(bounds.lower, bounds.upper)
    cbf = AdaptiveBarrierCBF(worst_case, opts["constraints"], opts["alpha_a"])
    if opts["clf_parameters"] == "estimate":
        clf_treatment = EstimatedParameters(estimator)
    elif opts["clf_parameters"] == "worst_case":
        clf_treatment = worst_case
    else:
        raise ConfigError(f"tay.clf_parameters must be 'estimate' or 'worst_case', got {opts['clf_parameters']!r}")
    conditions = [cbf, *_clf(opts, clf_treatment)]
    if opts["input_relaxation"] is not None:
        if not isinstance(opts["input_relaxation"], dict):
            raise ConfigError(f"tay.input_relaxation must be None or a mapping {{delta_min, weight}}, got {opts['input_relaxation']!r}")
        # unset entries take the scenario's δ slots (its relaxation block), which the author's TAY code reuses
        slots = {**(opts["relaxation"] or {}), **opts["input_relaxation"]}
        soft = required_block(slots, ("delta_min", "weight"), "tay.input_relaxation")
        conditions = [
            SoftenedInputBounds(conditions, soft["delta_min"], soft["weight"], opts["control_weights"], opts["free_controls"])
        ]
    return qp_plan("tay", conditions, opts, estimators=(estimator,))


def _lopez(env, name: str, smid: bool, options: dict) -> FilterPlan:
    spec = _require_parametric(env, name)
    defaults = {
        **_common(),
        "relaxation": None,
        "alpha": "linear:1.0",
        "parameters": "worst_case",  # "worst_case": over the (SMID) box, as the author's code | "estimate": θ̂ as in [198]
        "estimator_options": {},
    }
    if smid:
        defaults["smid"] = {}
    opts = resolve_plan_options(env, name, defaults, options, groups=CBF_FACT_GROUPS)
    smid_values = {"smid": dict(opts["smid"])} if smid else {}
    estimator = make_estimator("racbf-smid" if smid else "racbf-gradient", spec, opts["estimator_options"], f"{name}.estimator_options", **smid_values)
    if opts["parameters"] == "worst_case":
        treatment = ErrorBoxParameters(estimator)
    elif opts["parameters"] == "estimate":
        treatment = EstimatedParameters(estimator)
    else:
        raise ConfigError(f"{name}.parameters must be 'worst_case' or 'estimate', got {opts['parameters']!r}")
    cbf = RobustAdaptiveCBF(estimator, opts["constraints"], alpha=parse_class_k(opts["alpha"]), relaxation=_relaxation(opts), parameters=treatment)
    return qp_plan(name, [cbf, *_clf(opts, treatment)], opts, estimators=(estimator,))


def plan_lop(env: gym.Env, **options: Any) -> FilterPlan:
    """LOP (Lopez et al. [198] RaCBF, no SMID): h_r = h − ½ϑᵀΓ⁻¹ϑ with ϑ = width of Θ."""
    return _lopez(env, "lop", False, options)


def plan_lsm(env: gym.Env, **options: Any) -> FilterPlan:
    """LSM (Lopez et al. [198] RaCBF with set-membership identification shrinking Θ and ϑ)."""
    return _lopez(env, "lsm", True, options)


def plan_zha(env: gym.Env, **options: Any) -> FilterPlan:
    """ZHA (Zhao et al. [87] adaptive robust QP): piecewise-constant d̂ with bound γ(t) in CBF and CLF rows."""
    spec = _require_parametric(env, "zha")
    defaults = {**_common(), "relaxation": None, "clf_sign": "robust", "estimator_options": {}}
    opts = resolve_plan_options(env, "zha", defaults, options, groups=CBF_FACT_GROUPS)
    if opts["relaxation"] is None:
        raise ConfigError("zha's barrier rows are the relaxed −δ_i·h rows of [87]: give relaxation={delta_min, weight} (the scenario publishes none)")
    estimator = make_estimator("l1-piecewise-constant", spec, opts["estimator_options"], "zha.estimator_options")
    relax = _relaxation(opts)
    conditions = [DisturbanceRobustCBF(estimator, opts["constraints"], relax["delta_min"], relax["weight"])]
    if opts["clf"] is not None:
        clf = required_block(opts["clf"], ("settling_time", "mu", "weight"), "clf")
        conditions.append(DisturbanceRobustCLF(estimator, clf["settling_time"], clf["mu"], clf["weight"], opts["clf_sign"]))
    return qp_plan("zha", conditions, opts, estimators=(estimator,))
