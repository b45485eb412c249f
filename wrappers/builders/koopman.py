"""Plans for the Chapter 4 Koopman filters on plants ẋ = f + g u + d(x) (4.28).

* ``koopman-robust`` — (4.48) with the FxT Koopman-generator law (4.39) and its bound ξ(t) (4.43);
* ``koopman-robust-adaptive`` — (4.51) with the same estimator;
* ``koopman-naive`` — the same estimator, d̂ taken as exact (no ξ);
* ``dd-km`` / ``dd-kg`` — d̂ taken as exact from the data-driven Koopman matrix [119] / generator
  [122] on the last 500 samples (§4.4.2).

All take the CBF-QP (4.53) (objective ½‖u − u⁰‖², the input box), the barriers of
:func:`wrappers.cbf.koopman.koopman_barriers` (FF form (2.17) of circular obstacles with the Chapter 2
horizon unless ``horizon`` or the scenario's ``filter_facts["koopman"]`` say otherwise) and
α(h) = ``alpha``·h. Estimator gains go in
``estimator_options`` (see :class:`~wrappers.estimators.koopman.KoopmanGeneratorEstimator`,
:mod:`wrappers.estimators.data_driven_koopman`). When the env publishes a noisy sensor reading
(``measurement_noisy``), the estimator reads it.

On a native vector env the plan is the single-env plan of its template (the same config, facts and
spec), except that a noisy env's estimator is handed the vector env's stacked sensor reading: the
vector front-end replaces its parts by their batched forms (:mod:`wrappers.cbf.koopman_batched`,
:mod:`wrappers.estimators.koopman_batched`), whose estimators read that reading per sub-env.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from safe_envs.config import merge_config
from safe_envs.constraints.future_focused import Horizon
from safe_envs.errors import ConfigError
from wrappers.builders.adaptive import make_estimator
from wrappers.builders.stochastic import batch_template
from wrappers.cbf.class_k import Linear
from wrappers.cbf.koopman import KoopmanCBF, koopman_barriers
from wrappers.plan import FilterPlan, QPOptions, filter_target, qp_option_defaults, resolve_plan_options

_HORIZON = dataclasses.asdict(Horizon())  # the Chapter 2 τ̄, k, ε of (2.18)–(2.19)


def _defaults(**extra: Any) -> dict[str, Any]:
    return {
        **qp_option_defaults(),
        "horizon": dict(_HORIZON),  # FF-CBF τ̄, k, ε of (2.18)–(2.19)
        "alpha": 1.0,  # α(h) = alpha·h (§4.4.2: α(h) = h)
        "constraints": None,  # subset of constraint names (default: all)
        "estimator_options": {},
        **extra,
    }


def _plan(env, name: str, mode: str, estimator: str, options: dict, extra: dict | None = None) -> FilterPlan:
    target, batched = batch_template(env)
    base = filter_target(target, name)
    spec = base.safety_spec
    if spec.model.has_regressor or spec.model.is_stochastic:
        raise ConfigError(
            f"{name!r} identifies an additive disturbance d(x) of a deterministic plant (4.28); "
            f"{type(base).__name__}'s model has a parametric or stochastic term"
        )
    opts = resolve_plan_options(target, name, _defaults(**(extra or {})), options, groups=("koopman",))
    horizon = Horizon(**merge_config(_HORIZON, opts["horizon"], where=f"{name}.horizon"))
    try:
        barriers = koopman_barriers(spec, horizon, opts["constraints"])
    except ConfigError as exc:
        raise ConfigError(f"{name!r} does not apply to {type(base).__name__}: {exc}") from exc
    est_options = dict(opts["estimator_options"])
    if getattr(base, "measurement_noisy", False):
        est_options.setdefault("sensor", env.unwrapped.sensor if batched else base.sensor)
    estimator = make_estimator(estimator, spec, est_options, f"{name}.estimator_options")
    kwargs = {"omega": opts["omega"]} if "omega" in opts else {}
    cond = KoopmanCBF(barriers, estimator, mode, alpha=Linear(float(opts["alpha"])), **kwargs)
    return FilterPlan(name, (cond,), estimators=(estimator,), qp=QPOptions.from_options(opts))


def plan_koopman_robust(env, **options: Any) -> FilterPlan:
    """Robust CBF (4.48) with the FxT Koopman-generator identification (4.39), bound ξ(t) (4.43)."""
    return _plan(env, "koopman-robust", "robust", "koopman-fxts", options)


def plan_koopman_robust_adaptive(env, **options: Any) -> FilterPlan:
    """Robust-adaptive CBF (4.51) on h_r = h − ½ξᵀΩ⁻¹ξ (4.50); ``omega`` = Ω's diagonal (default 1e6·I)."""
    return _plan(env, "koopman-robust-adaptive", "robust-adaptive", "koopman-fxts", options, {"omega": 1e6})


def plan_koopman_naive(env, **options: Any) -> FilterPlan:
    """The FxT Koopman estimate d̂ taken as exact (no error bound)."""
    return _plan(env, "koopman-naive", "naive", "koopman-fxts", options)


def plan_dd_km(env, **options: Any) -> FilterPlan:
    """DD-KM: d̂ from the EDMD Koopman matrix [119] on the last 500 samples, taken as exact."""
    return _plan(env, "dd-km", "naive", "edmd-koopman-matrix", options)


def plan_dd_kg(env, **options: Any) -> FilterPlan:
    """DD-KG: d̂ from EDMD on the Koopman generator [122] on the last 500 samples, taken as exact."""
    return _plan(env, "dd-kg", "naive", "edmd-koopman-generator", options)
