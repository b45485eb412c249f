"""Plans of the Chapter-5 filters ``s-cbf`` (5.6) and ``ra-cbf`` (5.12) — any env whose model has σ(x).

Options follow :func:`wrappers.plan.resolve_plan_options`: plan defaults → the scenario's facts
(groups ``"stochastic"`` for s-cbf, ``"risk_aware"`` for ra-cbf) → the user's config → the caller's options. On a deterministic model both names raise :class:`ConfigError` saying why.
``ra-cbf`` options ``rho_d``, ``eta``, ``gamma``, ``levels`` may be mappings {constraint name: value}
when several constraints are filtered (one RA-CBF row each).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from wrappers.builders.generic import qp_plan
from wrappers.cbf.stochastic import RiskAwareCBF, StochasticCBF, eta_empirical, parse_barrier
from wrappers.cbf.stochastic_batched import BatchedRiskAwareCBF, BatchedStochasticCBF
from wrappers.plan import FilterPlan, qp_option_defaults, resolve_plan_options


def _common_defaults() -> dict[str, Any]:
    return {
        "constraints": None,  # subset of constraint names (default: all)
        "barrier": "complement",  # B = 1 − h; or "exponential[:k]" for B = e^{−k h}
        **qp_option_defaults(),
    }


def scbf_defaults() -> dict[str, Any]:
    defaults = _common_defaults()
    defaults.update({"alpha": None, "beta": None})  # α, β of (5.6): the scenario publishes them (group "stochastic")
    return defaults


def racbf_defaults() -> dict[str, Any]:
    defaults = _common_defaults()
    defaults.update(
        {
            "rho_d": None,  # the tolerated risk ρ_d of (5.13): the scenario publishes it (group "risk_aware")
            "eta": "analytic",  # (5.14): "analytic" | "empirical" | number | one number per level
            "eta_trials": 100,  # "empirical": nominal-policy trials simulated to sample states
            "eta_seed": 0,
            "gamma": None,  # bound on B(x₀) (5.5); None: B(x₀) at each reset
            "horizon": None,  # T of Theorem 5.2; None: the env's horizon
            "alpha": "linear:1.0",  # class-𝒦∞ α of (5.12) (not given by the thesis for §5.3.1)
            "levels": None,  # μ_1 < … < μ_k = 1: cascaded sub-level sets (Theorem 5.4)
            "convention": "thesis",  # level-crossing scale √2ηT ("thesis") or √(2T)η ("brownian")
        }
    )
    return defaults


def require_stochastic(env: gym.Env, name: str) -> None:
    model = env.unwrapped.safety_spec.model
    if not model.is_stochastic:
        raise ConfigError(
            f"'{name}' bounds the risk of a stochastic system dx = (f + g u)dt + σ(x)dw (thesis (5.1)); "
            f"{type(env.unwrapped).__name__}'s model {type(model).__name__} is deterministic (no diffusion σ(x))"
        )


def _constraint_names(env: gym.Env, opts: dict) -> tuple[str, ...]:
    spec = env.unwrapped.safety_spec
    names = spec.names if opts["constraints"] is None else tuple(opts["constraints"])
    for n in names:
        spec.constraint(n)
    return names


def pick_for(value: Any, name: str) -> Any:
    """A per-constraint option: ``value[name]`` for a mapping, else the value itself."""
    return value[name] if isinstance(value, dict) else value


def simulated_states(env: gym.Env, trials: int, seed: int) -> np.ndarray:
    """States visited by ``trials`` episodes of the scenario's nominal agent on a fresh copy of the env
    (trial k seeded ``seed + k``), for the empirical η of §5.3.2."""
    from agents.registry import make_agent

    base = env.unwrapped
    sim = type(base)(config=base.config)
    policy = make_agent(None, sim)
    states = []
    for k in range(int(trials)):
        sim.reset(seed=seed + k)
        policy.reset()
        states.append(sim.state)
        done = False
        while not done:
            _, _, terminated, truncated, _ = sim.step(sim.control_to_action(np.asarray(policy.act(sim.state, sim.t), dtype=float)))
            states.append(sim.state)
            done = terminated or truncated
    return np.asarray(states)


def resolve_eta_option(env: gym.Env, opts: dict, name: str, levels) -> Any:
    """η for constraint ``name``: "empirical" → max ‖L_σB‖ over simulated nominal trials (as §5.3.2); else unchanged."""
    eta = pick_for(opts["eta"], name)
    if eta != "empirical":
        return eta
    spec = env.unwrapped.safety_spec
    states = simulated_states(env, opts["eta_trials"], opts["eta_seed"])
    barrier = parse_barrier(spec.constraint(name), opts["barrier"])
    return eta_empirical(barrier, spec.model, states, (1.0,) if levels is None else levels).tolist()


def scbf_condition(env: gym.Env, opts: dict) -> StochasticCBF:
    if opts["alpha"] is None or opts["beta"] is None:
        raise ConfigError("s-cbf needs α and β of (5.6): give alpha= and beta= (the scenario publishes none)")
    return StochasticCBF(_constraint_names(env, opts), opts["alpha"], opts["beta"], opts["barrier"])


def racbf_parameters(env: gym.Env, opts: dict, name: str) -> dict[str, Any]:
    """The RA-CBF parameters of constraint ``name`` from resolved options (single-env and batched filters)."""
    if opts["rho_d"] is None:
        raise ConfigError("ra-cbf needs the tolerated risk ρ_d of (5.13): give rho_d= (the scenario publishes none)")
    levels = pick_for(opts["levels"], name)
    return {
        "rho_d": pick_for(opts["rho_d"], name),
        "eta": resolve_eta_option(env, opts, name, levels),
        "horizon": float(env.unwrapped.config["horizon"] if opts["horizon"] is None else opts["horizon"]),
        "gamma": pick_for(opts["gamma"], name),
        "alpha": opts["alpha"],
        "levels": levels,
        "barrier": opts["barrier"],
        "convention": opts["convention"],
    }


def racbf_conditions(env: gym.Env, opts: dict) -> list[RiskAwareCBF]:
    return [RiskAwareCBF(name, **racbf_parameters(env, opts, name)) for name in _constraint_names(env, opts)]


def batch_template(env: Any) -> tuple[Any, bool]:
    """(the env options are resolved on, whether ``env`` is a native vector env): a vector env's
    facts and spec are its single-env template's, and its conditions are the batched forms."""
    if isinstance(env, gym.vector.VectorEnv):
        return env.unwrapped.template, True
    return env, False


def _one_batched_constraint(names) -> str | None:
    if names is None:
        return None
    if len(names) != 1:
        raise ConfigError(f"a batched filter has one row: give exactly one constraint, got {list(names)}")
    return names[0]


def plan_s_cbf(env: Any, **options: Any) -> FilterPlan:
    """S-CBF-QP (5.8) with the stochastic CBF condition (5.6) (batched on a native vector env)."""
    target, batched = batch_template(env)
    require_stochastic(target, "s-cbf")
    opts = resolve_plan_options(target, "s-cbf", scbf_defaults(), options, groups=("stochastic",))
    if batched:
        if opts["alpha"] is None or opts["beta"] is None:
            raise ConfigError("s-cbf needs α and β of (5.6): give alpha= and beta= (the scenario publishes none)")
        condition = BatchedStochasticCBF(_one_batched_constraint(opts["constraints"]), opts["alpha"], opts["beta"], opts["barrier"])
        return qp_plan("s-cbf", [condition], opts)
    return qp_plan("s-cbf", [scbf_condition(target, opts)], opts)


def plan_ra_cbf(env: Any, **options: Any) -> FilterPlan:
    """RA-CBF-QP (5.8) with the risk-aware condition (5.12)–(5.13), one row per constraint (one
    batched row on a native vector env)."""
    target, batched = batch_template(env)
    require_stochastic(target, "ra-cbf")
    opts = resolve_plan_options(target, "ra-cbf", racbf_defaults(), options, groups=("risk_aware",))
    if batched:
        constraint = _one_batched_constraint(opts["constraints"])
        name = constraint or target.safety_spec.constraints[0].name
        return qp_plan("ra-cbf", [BatchedRiskAwareCBF(constraint, **racbf_parameters(target, opts, name))], opts)
    return qp_plan("ra-cbf", racbf_conditions(target, opts), opts)
