"""The ``c-cbf`` plan: the C-CBF-QP (6.46) over all (or some) constraints, weights adapted by a named law.

Options (thesis symbols): ``alpha`` — α of the C-CBF condition (6.14) (``"linear:1"``, ``"cubic:0.1"``
for γH³ of §6.4.1.1, ``"power5:0.9"`` for the author's reach-avoid 0.9·H⁵); ``w0`` — initial weights
(a number or one per constraint); ``w_min``/``w_max`` — the weight bounds of (6.30)–(6.31);
``weight_adaptation`` — a name in :data:`wrappers.registry.WEIGHT_ADAPTATIONS` (default
``"predictor-corrector"``, (6.35)); ``adaptation`` — keyword options of that law's class.
A scenario publishes its thesis values in ``filter_facts["consolidated"]``.
"""

from __future__ import annotations

from typing import Any

from safe_envs.config import merge_config
from safe_envs.errors import ConfigError
from wrappers.cbf.class_k import ClassK, parse_class_k
from wrappers.cbf.consolidated import ConsolidatedCBF, Power
from wrappers.plan import FilterPlan, QPOptions, qp_option_defaults, resolve_plan_options


def ccbf_defaults() -> dict[str, Any]:
    return {
        **qp_option_defaults(),
        "constraints": None,  # subset of constraint names (default: all)
        "alpha": "linear:1.0",  # α of (6.14); §6.4.1.2 uses α(H) = H
        "w0": 1.0,  # w(0) before Remark 6.2's correction
        "w_min": 0.01,  # (6.30), §6.4.1.1
        "w_max": 50.0,  # (6.31), §6.4.1.1
        "bound_margin": 0.01,  # w kept in [(1 + m)w_min, (1 − m)w_max] (docs/consolidated.md §Weight adaptation)
        "substeps": 1,  # Euler sub-steps of ẇ per env step (docs/consolidated.md §Weight adaptation)
        "weight_adaptation": "predictor-corrector",
        "adaptation": {},  # keyword options of the adaptation law's class
    }


def parse_ccbf_alpha(spec: Any) -> ClassK:
    """α from config: what :func:`parse_class_k` accepts, plus ``"power<p>:<gain>"`` (k·H^p, p odd)."""
    if isinstance(spec, str) and spec.startswith("power"):
        kind, _, gain = spec.partition(":")
        try:
            power = int(kind[len("power"):])
        except ValueError:
            raise ConfigError(f"class-K {spec!r}: write power<p>:<gain>, e.g. 'power5:0.9'") from None
        return Power(float(gain) if gain else 1.0, power)
    return parse_class_k(spec)


def plan_c_cbf(env: Any, **options: Any) -> FilterPlan:
    """The C-CBF-QP (6.46) with ẇ from the named weight-adaptation law."""
    from wrappers.registry import make_weight_adaptation

    # the law's options are checked by its constructor, so the caller may add keys the facts lack
    options = dict(options)
    law_options = options.pop("adaptation", {})
    opts = resolve_plan_options(env, "c-cbf", ccbf_defaults(), options, groups=("consolidated",))
    if not isinstance(law_options, dict):
        raise ConfigError(f"c-cbf option 'adaptation' must be a mapping of the law's options, got {law_options!r}")
    opts["adaptation"] = merge_config(opts["adaptation"], law_options, strict=False, where="filters.c-cbf.adaptation")
    if opts["free_controls"] is not None:
        raise ConfigError("c-cbf decides every control: its adaptation law (6.35) is affine in the full u")
    spec = env.unwrapped.safety_spec
    names = spec.names if opts["constraints"] is None else tuple(opts["constraints"])
    for n in names:
        spec.constraint(n)
    if not isinstance(opts["adaptation"], dict):
        raise ConfigError(f"c-cbf option 'adaptation' must be a mapping of the law's options, got {opts['adaptation']!r}")
    law = make_weight_adaptation(opts["weight_adaptation"], **opts["adaptation"])
    cond = ConsolidatedCBF(
        law, w0=opts["w0"], alpha=parse_ccbf_alpha(opts["alpha"]), constraint_names=names,
        w_min=opts["w_min"], w_max=opts["w_max"], bound_margin=opts["bound_margin"], substeps=opts["substeps"],
    )
    return FilterPlan("c-cbf", (cond,), qp=QPOptions.from_options(opts))
