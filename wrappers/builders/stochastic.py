"""Builders for the Chapter-5 filters ``s-cbf`` (5.6) and ``ra-cbf`` (5.12) — any env whose model has σ(x).

Options follow :mod:`wrappers.builders.generic`: builder defaults → the scenario's ``config["filters"][name]``
→ the caller's options. On a deterministic model both names raise :class:`ConfigError` saying why.
``ra-cbf`` options ``rho_d``, ``eta``, ``gamma``, ``levels`` may be mappings {constraint name: value}
when several constraints are filtered (one RA-CBF row each).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from wrappers.builders.generic import build_safety_filter, filter_defaults, resolve_options
from wrappers.cbf.stochastic import RiskAwareCBF, StochasticCBF, eta_empirical, parse_barrier
from wrappers.filter import SafetyFilter


def _common_defaults() -> dict[str, Any]:
    return {
        "constraints": None,  # subset of constraint names (default: all)
        "barrier": "complement",  # B = 1 − h; or "exponential[:k]" for B = e^{−k h}
        **filter_defaults(),
    }


def scbf_defaults() -> dict[str, Any]:
    defaults = _common_defaults()
    defaults.update({"alpha": 0.1, "beta": 0.01})  # (5.6); Table 5.1 row 1
    return defaults


def racbf_defaults() -> dict[str, Any]:
    defaults = _common_defaults()
    defaults.update(
        {
            "rho_d": 0.01,  # the tolerated risk ρ_d of (5.13); Table 5.2 row 1
            "eta": "analytic",  # (5.14): "analytic" | "empirical" | number | one number per level
            "eta_trials": 100,  # "empirical": nominal-policy trials simulated to sample states
            "eta_seed": 0,
            "gamma": None,  # bound on B(x₀) (5.5); None: B(x₀) at each reset
            "horizon": None,  # T of Theorem 5.2; None: the env's horizon
            "alpha": "linear:10.0",  # class-𝒦∞ α of (5.12): unpublished; α = 10 per the author's output name (docs/stochastic.md §Class-K gain)
            "levels": None,  # μ_1 < … < μ_k = 1: cascaded sub-level sets (Theorem 5.4)
            "convention": "thesis",  # level-crossing scale √2ηT ("thesis") or √(2T)η ("brownian")
            "second_order_integral": False,  # add ½ΔxᵀΔ∇²BΔx to I_L (5.11) each step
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
    """States visited by ``trials`` episodes of the scenario's nominal agent on a fresh copy of the env."""
    from agents.registry import make_agent
    from safe_envs.app.rollout import run_episode

    base = env.unwrapped
    sim = type(base)(config=base.config)
    policy = make_agent(None, sim)
    return np.concatenate([run_episode(sim, policy, seed=seed + k).states for k in range(int(trials))])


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
    return StochasticCBF(_constraint_names(env, opts), opts["alpha"], opts["beta"], opts["barrier"])


def racbf_parameters(env: gym.Env, opts: dict, name: str) -> dict[str, Any]:
    """The RA-CBF parameters of constraint ``name`` from resolved options (single-env and batched filters)."""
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
        "second_order_integral": opts["second_order_integral"],
    }


def racbf_conditions(env: gym.Env, opts: dict) -> list[RiskAwareCBF]:
    return [RiskAwareCBF(name, **racbf_parameters(env, opts, name)) for name in _constraint_names(env, opts)]


def build_s_cbf(env: gym.Env, **options: Any) -> SafetyFilter:
    """S-CBF-QP (5.8) with the stochastic CBF condition (5.6)."""
    require_stochastic(env, "s-cbf")
    opts = resolve_options(env, "s-cbf", scbf_defaults(), options)
    return build_safety_filter(env, [scbf_condition(env, opts)], opts, "s-cbf")


def build_ra_cbf(env: gym.Env, **options: Any) -> SafetyFilter:
    """RA-CBF-QP (5.8) with the risk-aware condition (5.12)–(5.13), one row per constraint."""
    require_stochastic(env, "ra-cbf")
    opts = resolve_options(env, "ra-cbf", racbf_defaults(), options)
    return build_safety_filter(env, racbf_conditions(env, opts), opts, "ra-cbf")
