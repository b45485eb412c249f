"""The ``c-cbf`` plan: the C-CBF-QP (6.46) over all (or some) constraints, weights adapted by a named law.

Options (thesis symbols): ``alpha`` — α of the C-CBF condition (6.14) (``"linear:1"``, ``"cubic:0.1"``
for γH³ of §6.4.1.1, ``"power5:0.9"`` for the author's reach-avoid 0.9·H⁵); ``w0`` — initial weights
(a number or one per constraint); ``w_min``/``w_max`` — the weight bounds of (6.30)–(6.31);
``weight_adaptation`` — a name in the registry :data:`wrappers.registry.WEIGHT_ADAPTATIONS` (default
``"predictor-corrector"``, (6.35)); ``adaptation`` — keyword options of that law's class;
``alpha_multiplier`` and ``row_scaling`` — the author's code's row forms (docs/sources.md §7, §8; off
by default). A scenario publishes its thesis values in ``filter_facts["consolidated"]``.
"""

from __future__ import annotations

from typing import Any, Callable

from safe_envs.config import merge_config
from safe_envs.errors import ConfigError
from wrappers.cbf.base import DecisionVariable
from wrappers.cbf.class_k import parse_class_k
from wrappers.cbf.consolidated import ConsolidatedCBF, WeightAdaptation, parse_consolidated_alpha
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
        "alpha_multiplier": None,  # {"target", "weight", "max"}: the author's code's a·α(H) relaxation (not the thesis)
        "substeps": 1,  # Euler sub-steps of ẇ per env step (docs/consolidated.md §Weight adaptation)
        "row_scaling": "none",  # "viability": the row divided by max(1e-6, |b_{2c+1}|) (the author's 1-D code)
        "weight_adaptation": "predictor-corrector",
        "adaptation": {},  # keyword options of the adaptation law's class
    }


def weight_law_factory(name: str, opts: dict[str, Any], law_options: Any) -> Callable[[], WeightAdaptation]:
    """A constructor of the law ``opts["weight_adaptation"]`` with ``opts["adaptation"]`` (the scenario's
    facts) updated by the caller's ``law_options``; the law's constructor checks the keys, so the caller
    may add keys the facts lack. ConfigError for a non-mapping or an option the law does not take."""
    from wrappers.registry import WEIGHT_ADAPTATIONS

    if not isinstance(law_options, dict) or not isinstance(opts["adaptation"], dict):
        raise ConfigError(f"{name} option 'adaptation' must be a mapping of the law's options, got {law_options!r}")
    merged = merge_config(opts["adaptation"], law_options, strict=False, where=f"filters.{name}.adaptation")
    law_class = WEIGHT_ADAPTATIONS.load(opts["weight_adaptation"])

    def make() -> WeightAdaptation:
        try:
            return law_class(**merged)
        except TypeError as exc:
            raise ConfigError(f"{name} weight adaptation {opts['weight_adaptation']!r}: {exc}") from None

    return make


def plan_c_cbf(env: Any, **options: Any) -> FilterPlan:
    """The C-CBF-QP (6.46) with ẇ from the named weight-adaptation law; on a non-communicating
    multi-agent scene (the spec publishes ``robot_constraints`` and ``agents_model``) one row per agent,
    the others' inputs at their worst case (:mod:`wrappers.builders.warehouse`, §6.4.2.1)."""
    meta = env.unwrapped.safety_spec.metadata
    if "robot_constraints" in meta and "agents_model" in meta:
        from wrappers.builders.warehouse import plan_noncommunicating_c_cbf

        return plan_noncommunicating_c_cbf(env, **options)

    options = dict(options)
    law_options = options.pop("adaptation", {})
    opts = resolve_plan_options(env, "c-cbf", ccbf_defaults(), options, groups=("consolidated",))
    if opts["free_controls"] is not None:
        raise ConfigError("c-cbf decides every control: its adaptation law (6.35) is affine in the full u")
    spec = env.unwrapped.safety_spec
    names = spec.names if opts["constraints"] is None else tuple(opts["constraints"])
    for n in names:
        spec.constraint(n)
    law = weight_law_factory("c-cbf", opts, law_options)()
    multiplier = None
    if opts["alpha_multiplier"] is not None:
        m = merge_config({"target": 1.0, "weight": 1.0, "max": 1e6}, opts["alpha_multiplier"], where="filters.c-cbf.alpha_multiplier")
        if not (float(m["weight"]) > 0 and float(m["max"]) > 0):
            raise ConfigError(f"c-cbf alpha_multiplier needs a positive weight and max, got {m}")
        multiplier = DecisionVariable("alpha_multiplier", 0.0, float(m["max"]), float(m["weight"]), float(m["target"]))
    cond = ConsolidatedCBF(
        law, w0=opts["w0"], alpha=parse_consolidated_alpha(opts["alpha"]), constraint_names=names,
        w_min=opts["w_min"], w_max=opts["w_max"], bound_margin=opts["bound_margin"], substeps=opts["substeps"],
        alpha_multiplier=multiplier, row_scaling=opts["row_scaling"],
    )
    return FilterPlan("c-cbf", (cond,), qp=QPOptions.from_options(opts))


# --------------------------------------------------------------------------- the baselines of §6.4.1.2
#: HO-CBF levels 1–4 (most → least conservative): the linear class-K gain k of Ḣ ≥ −kH (the author's double-integrator code, docs/sources.md §8)
HO_CBF_LEVELS = {1: 0.1, 2: 0.2, 3: 0.5, 4: 0.8}
#: E-CBF levels 1–4: the author's (l1, l0) of H = l1·ḣ + l1·l0·h with Ḣ + H ≥ 0 (docs/sources.md §8), i.e. ḧ + (l0 + 1)ḣ + l0·h ≥ 0
E_CBF_LEVELS = {1: (1.0, 0.25), 2: (2.0, 0.5), 3: (5.0, 1.25), 4: (10.0, 2.5)}


def _split_by_relative_degree(env: Any, name: str, constraints) -> tuple[tuple[str, ...], tuple[str, ...]]:
    spec = env.unwrapped.safety_spec
    names = spec.names if constraints is None else tuple(constraints)
    first = tuple(n for n in names if spec.constraint(n).relative_degree == 1)
    second = tuple(n for n in names if spec.constraint(n).relative_degree == 2)
    other = [n for n in names if n not in first + second]
    if other:
        raise ConfigError(f"'{name}' handles relative degrees 1 and 2; {other} have another relative degree")
    if not second:
        raise ConfigError(
            f"'{name}' is a high-order CBF for relative-degree-2 constraints; {type(env.unwrapped).__name__} has none"
        )
    return first, second


def _level(opts: dict, table: dict, name: str):
    if opts["level"] is None:
        return None
    if opts["level"] not in table:
        raise ConfigError(f"'{name}' level must be one of {sorted(table)}, got {opts['level']!r}")
    return table[opts["level"]]


def plan_ho_cbf(env: Any, **options: Any) -> FilterPlan:
    """Breeden–Panagou HO-CBF rows on the relative-degree-2 constraints, Ḣ ≥ −kH; zeroing rows ḣ ≥ −kh on the others."""
    from wrappers.cbf.high_order import BreedenHighOrderCBF
    from wrappers.cbf.zeroing import ZeroingCBF
    from wrappers.cbf.class_k import Linear

    defaults = {**qp_option_defaults(), "constraints": None, "level": None, "gain": 0.5, "a_max": 4.0}
    opts = resolve_plan_options(env, "ho-cbf", defaults, options, groups=("high_order",))
    first, second = _split_by_relative_degree(env, "ho-cbf", opts["constraints"])
    gain = _level(opts, HO_CBF_LEVELS, "ho-cbf") or float(opts["gain"])
    conds = [BreedenHighOrderCBF(second, gain, float(opts["a_max"]))]
    if first:
        conds.append(ZeroingCBF(first, Linear(gain)))
    return FilterPlan("ho-cbf", tuple(conds), qp=QPOptions.from_options(opts))


def e_cbf_defaults() -> dict[str, Any]:
    return {**qp_option_defaults(), "constraints": None, "level": None, "l0": 0.5, "l1": 2.0, "alpha": "linear:1.0"}


def plan_e_cbf_relative_degree_two(env: Any, **options: Any) -> FilterPlan:
    """Exponential CBF (Nguyen & Sreenath [40]) ḧ + l1·ḣ + l0·h ≥ 0 on every relative-degree-2 constraint
    and zeroing rows ḣ ≥ −α(h) on the relative-degree-1 ones; ``level`` selects the author's gains."""
    from wrappers.cbf.exponential import ExponentialCBF
    from wrappers.cbf.zeroing import ZeroingCBF

    opts = resolve_plan_options(env, "e-cbf", e_cbf_defaults(), options, groups=("high_order",))
    first, second = _split_by_relative_degree(env, "e-cbf", opts["constraints"])
    preset = _level(opts, E_CBF_LEVELS, "e-cbf")
    l1, l0 = (preset[1] + 1.0, preset[1]) if preset is not None else (float(opts["l1"]), float(opts["l0"]))
    conds = [ExponentialCBF(second, l0, l1)]
    if first:
        conds.append(ZeroingCBF(first, parse_class_k(opts["alpha"])))
    return FilterPlan("e-cbf", tuple(conds), qp=QPOptions.from_options(opts))
