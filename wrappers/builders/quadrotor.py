"""Plans of the quadrotor study's controllers (thesis §3.4.2.2, §4.4.1): ``sp-cbf`` and ``robust-cbf``.

``sp-cbf`` — the controller (3.62) with the state-predictor FxT estimator "SP"
(:class:`~wrappers.estimators.state_predictor.StatePredictorEstimator`):

* ``structure="thesis"`` (default): one QP over [u, δ₁, δ₂] with the relaxed rows (3.62c–d) as
  printed (:class:`~wrappers.cbf.relaxed_first_order.RelaxedFirstOrderCBF`), r(t, Ĉ_d) from (3.53);
  ``relaxation`` = {delta_min δ̲, weight 2p_i}.
* ``structure="cascaded-hocbf"``: the structure of the author's code — second-order (HO) barrier
  rows on the shrunk h_r (Remark 3.7, :class:`~wrappers.cbf.robust_adaptive.RobustAdaptiveCBF`
  with ``high_order`` = {k1, k0}); the code solved a thrust QP for h₁ and then a torque QP for
  h₂. Here both rows sit in one QP: h₁'s row involves only F and h₂'s only τ, so with the
  separable cost ½‖u − u_nom‖² the one QP is the cascade. ``code`` adds the code's details
  (:mod:`wrappers.cbf.code_cascade`, docs/sources.md §4.2), each off by default:
  ``thrust_multiplier`` (the altitude row's k₁ = 1, k₀ = 1e3 with a multiplier a ∈ [1, 1e6], cost
  1e3·a²), ``attitude_k1_schedule`` (K1 = 2 decaying to 1 after t = 1 s at rate 10) and
  ``torque_thrust_ratio`` (|τφ|, |τθ| ≤ r·F; the code's r = 0.17).
* ``adaptation="sp"`` (default) or ``"none"`` — the thesis's 0-CW: Ĉ_d ≡ 0 and η ≡ width of Θ
  (:class:`~wrappers.estimators.state_predictor.FrozenEstimate`), the same rows otherwise.

``robust-cbf`` — the robust CBF (4.30) without adaptation: the unknown drag Δ(χ)C_d is bounded by its
worst case over Θ in HO rows (h has relative degree 2, so a first-order row (4.30) would not see u);
no shrink. ``gust_bound`` bounds the gust part d_a of (4.54) componentwise by
C(χ) (:meth:`~safe_envs.dynamics.quadrotor.QuadrotorModel.gust_drag_bound_floats`) and adds (4.30)'s
−|∂(L_f h)/∂χ|·C to each row: ``"field"`` (default) with the episode's sure gust-speed bound G
(:meth:`~safe_envs.scenarios.quadrotor.QuadrotorLemniscateEnv.gust_speed_bound`; nothing under
constant wind), a number G [m/s], or ``"none"``.

Both apply to any env with a parametric regressor Δ(x) and a box Θ; otherwise a ConfigError says why.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.config import merge_config
from safe_envs.errors import ConfigError
from wrappers.builders.adaptive import make_estimator
from wrappers.cbf.code_cascade import CodeCascadeCBF, TorqueThrustCone
from wrappers.cbf.relaxed_first_order import RelaxedFirstOrderCBF
from wrappers.cbf.robust_adaptive import ErrorBoxParameters, RobustAdaptiveCBF
from wrappers.cbf.uncertainty import WorstCaseParameters
from wrappers.estimators.state_predictor import FrozenEstimate
from wrappers.plan import FilterPlan, QPOptions, qp_option_defaults, resolve_plan_options

STRUCTURES = ("thesis", "cascaded-hocbf")
ADAPTATIONS = ("sp", "none")
_RELAXATION = {"delta_min": 1.0, "weight": 10.0}
#: the author's attitude HO gains (K1 = α1 + α0 = 2, K0 = α1α0 = 1): a double root at 1 (docs/sources.md §4.2)
_HIGH_ORDER = {"k1": 2.0, "k0": 1.0}
#: the code's details of the cascade, all off (docs/sources.md §4.2)
_CODE = {"thrust_multiplier": False, "attitude_k1_schedule": False, "torque_thrust_ratio": None}
#: the code's thrust row: K1 = 1, K0 = 1e3 on a·h_r, a ∈ [1, 1e6], cost 1e3·a² = ½·2e3·a²
_CODE_MULTIPLIER = {"k1": 1.0, "k0": 1e3, "lower": 1.0, "upper": 1e6, "weight": 2e3}
#: the code's attitude K1: 2 until t = 1 s, then decaying towards 1 at rate 10
_CODE_SCHEDULE = {"k1_end": 1.0, "start": 1.0, "rate": 10.0}


def _spec_with_uncertainty(env: Any, name: str):
    spec = env.unwrapped.safety_spec
    if not spec.model.has_regressor or spec.parameter_bounds is None:
        raise ConfigError(
            f"{name!r} adapts to (or bounds) parametric uncertainty Δ(x)θ over a box Θ; "
            f"{type(env.unwrapped).__name__} publishes no regressor or no Θ"
        )
    return spec


def plan_sp_cbf(env: Any, **options: Any) -> FilterPlan:
    """(3.62) with the SP estimator (module docstring); options ``structure``, ``adaptation``,
    ``estimator_options``, ``relaxation``, ``high_order``, ``code`` (cascaded-hocbf only),
    ``constraints`` and the QP options."""
    defaults = {
        **qp_option_defaults(),
        "structure": "thesis",
        "adaptation": "sp",
        "estimator_options": {},
        "relaxation": dict(_RELAXATION),
        "high_order": dict(_HIGH_ORDER),
        "code": dict(_CODE),
        "constraints": None,
    }
    opts = resolve_plan_options(env, "sp-cbf", defaults, options)
    spec = _spec_with_uncertainty(env, "sp-cbf")
    if opts["structure"] not in STRUCTURES:
        raise ConfigError(f"sp-cbf.structure must be one of {STRUCTURES}, got {opts['structure']!r}")
    if opts["adaptation"] not in ADAPTATIONS:
        raise ConfigError(f"sp-cbf.adaptation must be one of {ADAPTATIONS}, got {opts['adaptation']!r}")
    estimator_name = "sp" if opts["adaptation"] == "sp" else "frozen"
    estimator = make_estimator(estimator_name, spec, opts["estimator_options"], "sp-cbf.estimator_options")
    treatment = ErrorBoxParameters(estimator)
    code = merge_config(_CODE, opts["code"], where="sp-cbf.code")
    if opts["structure"] == "thesis":
        if code != _CODE:
            raise ConfigError("sp-cbf.code (the author's cascade details) applies to structure: cascaded-hocbf only")
        relax = merge_config(_RELAXATION, opts["relaxation"], where="sp-cbf.relaxation")
        conditions = (RelaxedFirstOrderCBF(estimator, opts["constraints"], relax["delta_min"], relax["weight"], treatment),)
    else:
        conditions = _cascade_conditions(estimator, opts, code, treatment)
    return FilterPlan("sp-cbf", conditions, estimators=(estimator,), qp=QPOptions.from_options(opts))


def _cascade_conditions(estimator, opts: dict, code: dict, treatment) -> tuple:
    """The Remark 3.7 rows of ``structure: cascaded-hocbf`` with the selected code details."""
    gains = merge_config(_HIGH_ORDER, opts["high_order"], where="sp-cbf.high_order")
    for key in ("thrust_multiplier", "attitude_k1_schedule"):
        if not isinstance(code[key], bool):
            raise ConfigError(f"sp-cbf.code.{key} must be true or false, got {code[key]!r}")
    if code["thrust_multiplier"] or code["attitude_k1_schedule"]:
        cond = CodeCascadeCBF(
            estimator,
            opts["constraints"],
            high_order=gains,
            parameters=treatment,
            multipliers={"altitude": dict(_CODE_MULTIPLIER)} if code["thrust_multiplier"] else None,
            k1_schedule={"attitude": dict(_CODE_SCHEDULE)} if code["attitude_k1_schedule"] else None,
        )
    else:
        cond = RobustAdaptiveCBF(estimator, opts["constraints"], high_order=gains, parameters=treatment)
    ratio = code["torque_thrust_ratio"]
    if ratio is None:
        return (cond,)
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)):
        raise ConfigError(f"sp-cbf.code.torque_thrust_ratio must be a number (the code's 0.17) or null, got {ratio!r}")
    return (cond, TorqueThrustCone(float(ratio)))


def _gust_bound(env: Any, spec, option):
    """x ↦ C(x) for ``robust-cbf.gust_bound`` (module docstring), or None when there is nothing to bound."""
    base = env.unwrapped
    if option == "none":
        return None
    if not hasattr(base, "gust_disturbance_bound"):
        if option == "field":
            return None  # an env without gusts: no unmodelled disturbance to bound
        raise ConfigError(f"robust-cbf.gust_bound = {option!r} needs an env with a gust model; {type(base).__name__} has none")
    if option == "field":
        return None if base.config["wind"] != "gusts" else base.gust_disturbance_bound
    if isinstance(option, bool) or not isinstance(option, (int, float)) or not option >= 0:
        raise ConfigError(f"robust-cbf.gust_bound must be 'field', 'none' or a speed G ≥ 0 [m/s], got {option!r}")
    model, upper, G = spec.model, spec.parameter_bounds.upper, float(option)

    def bound(x):
        out = np.zeros(model.state_dim)
        out[3:6] = model.gust_drag_bound_floats(x, G, upper)
        return out

    return bound


def plan_robust_cbf(env: Any, **options: Any) -> FilterPlan:
    """Robust CBF (4.30) in HO form: worst case of the drag over Θ and (``gust_bound``) of the gust
    disturbance, no adaptation, no shrink."""
    defaults = {**qp_option_defaults(), "high_order": dict(_HIGH_ORDER), "constraints": None, "gust_bound": "field"}
    opts = resolve_plan_options(env, "robust-cbf", defaults, options)
    spec = _spec_with_uncertainty(env, "robust-cbf")
    gains = merge_config(_HIGH_ORDER, opts["high_order"], where="robust-cbf.high_order")
    frozen = FrozenEstimate(spec, gamma=1.0, error_bound="none")
    bounds = spec.parameter_bounds
    cond = RobustAdaptiveCBF(
        frozen,
        opts["constraints"],
        high_order=gains,
        parameters=WorstCaseParameters(bounds.lower, bounds.upper),
        disturbance_bound=_gust_bound(env, spec, opts["gust_bound"]),
    )
    return FilterPlan("robust-cbf", (cond,), estimators=(frozen,), qp=QPOptions.from_options(opts))
