"""Filter construction by name: ``make_filter(env, name, **options)``, and the name tables behind it.

``FILTERS`` maps a filter name to its plan function ``(env, **options) -> FilterPlan``
(:mod:`wrappers.plan`); ``ESTIMATORS`` maps an estimator name to its class and fixed arguments.
Both tables are what ``safe-envs list`` prints and what ``make_filter`` / ``estimator=`` accept,
so the two cannot disagree. Adding a filter is one plan function and one ``FILTERS.register``
line (from any package; see docs/developing.md).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from safe_envs.errors import ConfigError, UnknownNameError
from safe_envs.registry import Registry
from wrappers.plan import FilterPlan

FILTERS = Registry("filter")
for _name, _target, _description in (
    ("none", "generic:plan_none", "no safety conditions: the nominal action, bounded to 𝒰"),
    ("cbf", "generic:plan_cbf", "standard CBF-QP (2.4) [relaxed rows (3.60e), FxT-CLF row (3.60d)]"),
    ("blr", "generic:plan_blr", "purely robust CBF-QP, worst case over Θ (Black et al. [189], §3.4.1)"),
    ("robust-adaptive-cbf", "adaptive:plan_robust_adaptive_cbf", "robust-adaptive CBF (3.51) with a chosen estimator (estimator=, default fxts-predictor)"),
    ("bla", "adaptive:plan_bla", "thesis Proposed Method 1: (3.51) + FxTS filtered estimator (3.18)-(3.22), Theorem 3.3"),
    ("pro", "adaptive:plan_pro", "thesis Proposed Method 2: (3.51) + FxTS law (3.35) on the perfect rate measurement (3.25)"),
    ("tay", "adaptive:plan_tay", "aCBF + aCLF (Taylor & Ames [32], §3.4.1)"),
    ("lop", "adaptive:plan_lop", "RaCBF without SMID (Lopez et al. [198], §3.4.1)"),
    ("lsm", "adaptive:plan_lsm", "RaCBF with set-membership identification (Lopez et al. [198], §3.4.1)"),
    ("zha", "adaptive:plan_zha", "adaptive robust QP, piecewise-constant disturbance estimate (Zhao et al. [87], §3.4.1)"),
    ("e-cbf", "collision:plan_e_cbf", "exponential CBF on h0 (the 0-CBF of §2.3.1) + speed CBFs"),
    ("ff-cbf", "collision:plan_ff_cbf", "future-focused CBF (2.17)-(2.20) + speed CBFs"),
    ("rff-cbf", "collision:plan_rff_cbf", "relaxed future-focused CBF (2.23) + speed CBFs"),
    ("s-cbf", "stochastic:plan_s_cbf", "stochastic CBF-QP (5.6): generator ≤ −αB + β, risk bound (5.7)"),
    ("ra-cbf", "stochastic:plan_ra_cbf", "risk-aware CBF-QP (5.12)–(5.13): risk ≤ ρ_d over [0, T] [cascaded levels, Thm 5.4]"),
    ("ho-cbf", "consolidated:plan_ho_cbf", "input-constrained HO-CBF H = h − ḣ²/(2a_max) (Breeden & Panagou [168]) on relative-degree-2 constraints, levels 1–4 (§6.4.1.2)"),
    ("c-cbf", "consolidated:plan_c_cbf", "consolidated CBF-QP (6.46), H = 1 − Σe^{−w_i h_i} (6.18), weights by a named law (default predictor–corrector (6.35))"),
    ("koopman-robust", "koopman:plan_koopman_robust", "robust CBF (4.48) on the FxT Koopman-generator estimate (4.39), bound ξ(t) (4.43)"),
    ("koopman-robust-adaptive", "koopman:plan_koopman_robust_adaptive", "robust-adaptive CBF (4.51) on the FxT Koopman-generator estimate (4.39)"),
    ("koopman-naive", "koopman:plan_koopman_naive", "CBF with the FxT Koopman estimate d̂ (4.41) taken as exact (§4.4.2)"),
    ("dd-km", "koopman:plan_dd_km", "CBF with d̂ from the data-driven Koopman matrix (EDMD [119], (4.25), (4.27)), taken as exact"),
    ("dd-kg", "koopman:plan_dd_kg", "CBF with d̂ from EDMD on the Koopman generator ([122], (4.26)), taken as exact"),
):
    FILTERS.register(_name, f"wrappers.builders.{_target}", _description)
FILTERS.register("sp-cbf", "wrappers.builders.quadrotor:plan_sp_cbf", "quadrotor controller (3.62) with the state-predictor FxT estimator (3.26)-(3.35) [structure: thesis | cascaded-hocbf; adaptation: sp | none = 0-CW]")
FILTERS.register("robust-cbf", "wrappers.builders.quadrotor:plan_robust_cbf", "robust CBF (4.30) in high-order form: drag worst case over Θ, gust bound C(χ) under gusts, no adaptation")

#: estimator name → class; ``fixed`` are the arguments the name fixes, ``robust_adaptive`` whether
#: ``robust-adaptive-cbf`` may use it (an estimate θ̂ with an error box), ``used_by`` its filters
ESTIMATORS = Registry("estimator")
for _name, _target, _fixed, _robust, _used_by, _description in (
    ("fxts-filter", "fixed_time:FilteredFixedTimeEstimator", {}, True, ("bla",), "FxTS law (3.22) on the filtered regression (3.18)-(3.21), Theorem 3.3 (BLA)"),
    ("fxts-perfect-rate", "fixed_time:RegressionFixedTimeEstimator", {"scheme": "perfect-rate"}, True, ("pro",), "FxTS law (3.35) on the perfect rate measurement (3.25), Theorem 3.4 (PRO); reads the env's perfect rate sensor"),
    ("fxts-finite-difference", "fixed_time:RegressionFixedTimeEstimator", {"scheme": "finite-difference"}, True, (), "FxTS law (3.35) on (3.25) with a finite-difference rate from state measurements"),
    ("fxts-predictor", "fixed_time:RegressionFixedTimeEstimator", {"scheme": "predictor"}, True, (), "FxTS law (3.35) on the state predictor (3.26)-(3.32), Theorem 3.4"),
    ("racbf-gradient", "baselines:RaCBFAdaptation", {}, True, ("lop",), "RaCBF gradient adaptation clipped to Θ (Lopez et al. [198], LOP)"),
    ("racbf-smid", "baselines:RaCBFAdaptation", {"smid": {}}, True, ("lsm",), "RaCBF adaptation with set-membership identification of Θ (Lopez et al. [198], LSM)"),
    ("acbf-clf-gradient", "baselines:CLFGradientAdaptation", {}, False, ("tay",), "aCLF gradient adaptation (Taylor & Ames [32], TAY)"),
    ("l1-piecewise-constant", "baselines:PiecewiseConstantDisturbanceEstimator", {}, False, ("zha",), "piecewise-constant disturbance estimate with error bound (Zhao et al. [87], ZHA)"),
    ("koopman-fxts", "koopman:KoopmanGeneratorEstimator", {}, False, ("koopman-robust", "koopman-robust-adaptive", "koopman-naive"), "Koopman-generator FxT identification (4.39) of a disturbance d(x), reconstruction (4.41), bound ξ(t) (4.43)"),
    ("edmd-koopman-matrix", "data_driven_koopman:DataDrivenKoopmanMatrix", {}, False, ("dd-km",), "EDMD Koopman matrix (4.25) on the last 500 samples, generator by (4.27) ([119], DD-KM)"),
    ("edmd-koopman-generator", "data_driven_koopman:DataDrivenKoopmanGenerator", {}, False, ("dd-kg",), "EDMD on the Koopman generator (4.26) with finite differences of lifted states ([122], DD-KG)"),
):
    ESTIMATORS.register(_name, f"wrappers.estimators.{_target}", _description, fixed=_fixed, robust_adaptive=_robust, used_by=_used_by)
ESTIMATORS.register("sp", "wrappers.estimators.state_predictor:StatePredictorEstimator", "state-predictor FxT law (3.26)-(3.35) with the quadrotor gains (§3.4.2.2), bound (3.33) + T_w and Theorem 4.1", fixed={}, robust_adaptive=True, used_by=("sp-cbf",))
ESTIMATORS.register("frozen", "wrappers.estimators.state_predictor:FrozenEstimate", "no adaptation: θ̂ held at θ̂(0), η held at the width of Θ (0-CW) or at 0 (robust-cbf)", fixed={}, robust_adaptive=False, used_by=("sp-cbf", "robust-cbf"))

#: weight-adaptation laws of the consolidated CBF (Ch. 6), chosen by the ``c-cbf`` option ``weight_adaptation``
WEIGHT_ADAPTATIONS = Registry("weight adaptation law")
WEIGHT_ADAPTATIONS.register("predictor-corrector", "wrappers.cbf.weight_adaptation:PredictorCorrector", "predictor–corrector interior-point law (6.35)–(6.37) with the viability constraint (6.40), §6.2.3")
WEIGHT_ADAPTATIONS.register("static", "wrappers.cbf.consolidated:StaticWeights", "ẇ ≡ 0 (fixed weights)")
WEIGHT_ADAPTATIONS.register("qp", "wrappers.cbf.qp_weight_adaptation:QPWeightAdaptation", "the QP law (6.21)/(6.25) of Theorem 6.2")


def filter_names() -> tuple[str, ...]:
    return FILTERS.names()


def describe_filters() -> dict[str, str]:
    return FILTERS.describe()


def describe_estimators() -> dict[str, str]:
    out = {}
    for entry in ESTIMATORS.entries():
        used = ", ".join(entry.extra["used_by"])
        usable = "robust-adaptive-cbf" if entry.extra["robust_adaptive"] else ""
        where = ", ".join(w for w in (used, usable) if w)
        out[entry.name] = f"{entry.description} [with: {where}]"
    return out


def make_plan(env: Any, name: Any, **options: Any) -> FilterPlan:
    """The plan of filter ``name`` on ``env``; ``"a+b"`` is one plan (one QP) holding both parts."""
    if not isinstance(name, str):
        raise UnknownNameError(f"a filter name must be a string, got {name!r}; available: {', '.join(FILTERS.names())}")
    parts = [p.strip() for p in name.split("+")]
    if not all(parts):
        raise UnknownNameError(f"malformed composite filter name {name!r}; write e.g. 'rff-cbf+cbf'")
    plans = []
    for part in parts:
        plan = FILTERS.load(part)(env, **options)
        if not isinstance(plan, FilterPlan):
            raise ConfigError(f"the plan function of filter {part!r} returned {type(plan).__name__}, not a FilterPlan")
        plans.append(plan)
    total = plans[0]
    for plan in plans[1:]:
        total = total + plan
    return total


def make_filter(env: Any, name: Any, **options: Any) -> Any:
    """Wrap ``env`` with the filter called ``name`` (options override the scenario's facts).

    A Gymnasium env gets a :class:`~wrappers.filter.SafetyFilter`; a native vector env the batched
    filter of :mod:`wrappers.vector_filter`; a PettingZoo ParallelEnv one decentralized filter per
    agent (:mod:`wrappers.multi_agent`). A name that does not apply to the env raises a clear error
    saying why. ``"a+b"`` composes filters into ONE QP holding the conditions and estimators of
    both (never two sequential projections); the QP options come from the first part, and
    ``options`` go to every part.
    """
    if isinstance(env, gym.vector.VectorEnv):
        from wrappers.vector_filter import make_vector_filter

        return make_vector_filter(env, name, **options)
    if not isinstance(env, gym.Env) and hasattr(env, "possible_agents"):
        from wrappers.multi_agent import make_parallel_filter

        return make_parallel_filter(env, name, **options)
    if not isinstance(env, gym.Env):
        raise ConfigError(f"make_filter wraps a Gymnasium env, a native vector env or a PettingZoo ParallelEnv; got {type(env).__name__}")
    from wrappers.filter import SafetyFilter

    try:
        return SafetyFilter(env, make_plan(env, name, **options))
    except ConfigError as exc:  # a condition's bind() knows why, not which filter asked: name it
        if str(name) in str(exc):
            raise
        raise type(exc)(f"filter {name!r} does not apply: {exc}") from exc
