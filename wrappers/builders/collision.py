"""Plans of the multi-agent collision filters ``e-cbf``, ``ff-cbf`` and ``rff-cbf`` (thesis Ch. 2).

Each plans one QP with

* the agent constraints (speed limit / no reversing, (2.28c)): zeroing CBF rows (2.4) with
  α_i = ``speed_alpha`` (10h, the author's speed-CBF gain), optionally the author's slack on the
  linear speed-limit rows (``speed_slack: {max: 1.0, weight: 1.0}``, docs/sources.md §2.4);
* one collision row per PairDistance constraint h0_ij (2.28d):
  ``e-cbf`` the exponential CBF on h0 (l0 = 10, l1 = √60, the "0-CBF" of §2.3.1),
  ``ff-cbf`` the FF-CBF (2.17) with α(h) = 10h, ``rff-cbf`` the RFF-CBF (2.23) with α0 = k0·h0,
  k0 = 0.1·max(τ̂ − 1, 10⁻³); τ̄ = 5 s, k = 1000, ε = 10⁻³ (§2.3.1, docs/sources.md §0.3);
  ``prediction: turning`` uses the turning-agent prediction of §2.2.2 (wrappers/cbf/turning.py).

Which controls the QP decides is ``free_controls``, a QP fact the scenario publishes (the centralized
accelerations-only QP (2.26)–(2.28); the decentralized agent views publish the ego's controls (2.7)).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from safe_envs.constraints.collision import PairDistance
from safe_envs.errors import ConfigError
from safe_envs.constraints.speed import SpeedLimit
from safe_envs.config import merge_config
from wrappers.builders.generic import qp_plan
from wrappers.cbf import ZeroingCBF, parse_class_k
from wrappers.cbf.exponential import ExponentialCBF
from wrappers.cbf.future_focused import CollisionCBF
from safe_envs.constraints.future_focused import Horizon, Relaxation
from wrappers.cbf.slacked import SlackedCBF
from wrappers.plan import FilterPlan, qp_option_defaults, resolve_plan_options


def collision_defaults() -> dict[str, Any]:
    return {
        "tau_bar": 5.0,  # τ̄ (§2.3.1); the author's later code used 4.0 (docs/sources.md §11 #7)
        "k": 1000.0,  # K_δ shape (2.18)
        "eps": 1e-3,  # ε of (2.19)
        "alpha": "linear:10",  # α_ij(h) = 10h (§2.3.1)
        "alpha_mode": "linear",  # | "h0_scaled": α(h) = h0·h, the CDC-era code (§11 #6)
        # α0 of (2.23): k0 = gain·max(τ̂ − offset, floor) ("tau_scaled") | gain ("constant", rovers)
        # saturated_rate: "zero" (exact ∂H) | "kept": the τ̇ term where the max saturates (author's code)
        "relaxation": {"mode": "tau_scaled", "gain": 0.1, "offset": 1.0, "floor": 1e-3, "saturated_rate": "zero"},
        # zero-control prediction: "constant_velocity" (§2.2.1, the thesis's studies) | "turning" (§2.2.2, (2.16))
        "prediction": "constant_velocity",
        "turning_samples": 50,  # samples of [0, τ̄] bracketing the minimizers of D² (turning prediction)
        "l0": None,  # e-cbf: ḧ0 + l1 ḣ0 + l0 h0 ≥ 0; the scenario publishes them (group "exponential")
        "l1": None,
        "speed_alpha": "linear:10",  # α_i of the speed rows (2.28c)
        "speed_slack": None,  # {"max": 1.0, "weight": 1.0}: the author's slack on v_max − v rows
        "collision_constraints": None,  # default: every PairDistance constraint of the spec
        "speed_constraints": None,  # default: every other constraint
        **qp_option_defaults(),
    }


def _split_constraints(env: gym.Env, opts: dict, name: str):
    spec = env.unwrapped.safety_spec
    pairs = [c.name for c in spec.constraints if isinstance(c, PairDistance)]
    if not pairs:
        raise ConfigError(
            f"'{name}' is a multi-agent collision filter: it needs pairwise collision constraints h0_ij (PairDistance); "
            f"{type(env.unwrapped).__name__} has none"
        )
    collision = pairs if opts["collision_constraints"] is None else list(opts["collision_constraints"])
    speed = [n for n in spec.names if n not in pairs] if opts["speed_constraints"] is None else list(opts["speed_constraints"])
    return spec, collision, speed


def _speed_conditions(spec, speed: list[str], opts: dict) -> list:
    if not speed:
        return []
    alpha = parse_class_k(opts["speed_alpha"])
    if opts["speed_slack"] is None:
        return [ZeroingCBF(speed, alpha)]
    slack = merge_config({"max": 1.0, "weight": 1.0}, opts["speed_slack"], where="speed_slack")
    soft = [n for n in speed if isinstance(spec.constraint(n), SpeedLimit)]
    if not soft:
        raise ConfigError("speed_slack softens the linear speed-limit rows; use the scenario's speed_constraint='linear'")
    hard = [n for n in speed if n not in soft]
    conditions = [SlackedCBF(soft, alpha, slack["max"], slack["weight"])]
    if hard:
        conditions.append(ZeroingCBF(hard, alpha))
    return conditions


def _plan(env: gym.Env, name: str, options: dict) -> FilterPlan:
    opts = resolve_plan_options(env, name, collision_defaults(), options, groups=("class_k", "exponential"))
    spec, collision, speed = _split_constraints(env, opts, name)
    if name == "e-cbf":
        if opts["prediction"] != "constant_velocity":
            raise ConfigError("'prediction' is an option of the future-focused filters (ff-cbf, rff-cbf); the e-cbf predicts nothing")
        if opts["l0"] is None or opts["l1"] is None:
            raise ConfigError("e-cbf needs the exponential CBF gains l0, l1 (the scenario publishes none)")
        pair_condition = ExponentialCBF(collision, opts["l0"], opts["l1"])
    else:
        relax = merge_config(collision_defaults()["relaxation"], opts["relaxation"], where="relaxation")
        pair_condition = CollisionCBF(
            collision,
            barrier="ff" if name == "ff-cbf" else "rff",
            horizon=Horizon(float(opts["tau_bar"]), float(opts["k"]), float(opts["eps"])),
            relaxation=Relaxation(float(relax["gain"]), float(relax["offset"]), float(relax["floor"]), relax["mode"], relax["saturated_rate"]),
            alpha=parse_class_k(opts["alpha"]),
            alpha_mode=opts["alpha_mode"],
            name=name,
            prediction=opts["prediction"],
            turning_samples=int(opts["turning_samples"]),
        )
    return qp_plan(name, _speed_conditions(spec, speed, opts) + [pair_condition], opts)


def plan_e_cbf(env: gym.Env, **options: Any) -> FilterPlan:
    """Exponential CBF on every h0_ij (the thesis's 0-CBF) and the speed rows; on an env without pair
    constraints, the exponential CBF of every relative-degree-2 constraint (wrappers/builders/consolidated.py)."""
    spec = getattr(env.unwrapped, "safety_spec", None)
    if spec is not None and not any(isinstance(c, PairDistance) for c in spec.constraints):
        from wrappers.builders.consolidated import plan_e_cbf_relative_degree_two

        return plan_e_cbf_relative_degree_two(env, **options)
    return _plan(env, "e-cbf", options)


def plan_ff_cbf(env: gym.Env, **options: Any) -> FilterPlan:
    """FF-CBF (2.17) on every h0_ij and the speed rows."""
    return _plan(env, "ff-cbf", options)


def plan_rff_cbf(env: gym.Env, **options: Any) -> FilterPlan:
    """RFF-CBF (2.23) on every h0_ij and the speed rows."""
    return _plan(env, "rff-cbf", options)
