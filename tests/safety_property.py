"""The safety property of every (env, filter) pair, as a reusable runner.

Property (forward invariance of the safe set, sampled): on a step that starts in the safe set
(every h_i ≥ 0) and whose QP reported ``"optimal"``, no constraint may be below −1e-6 after the
step — for a filter with a guarantee on the env's plant (:func:`guarantee`). The runner drives each pair from random starts
close to a constraint boundary with adversarial nominal actions — the input in 𝒰 that decreases
the closest constraint fastest, u_j = the bound of 𝒰 opposite to the sign of (∂h/∂x·g)_j, for most
steps, a uniform draw from 1.5·𝒰 otherwise — and counts the violating steps.

Every registered env id and every filter name is covered (names that do not apply raise
ConfigError at construction and are reported as not applicable), so envs and filters added later
are checked without editing this file. ``python -m tests.safety_property STEPS`` prints the table
of docs/reliability.md.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import safe_envs
from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.errors import ConfigError
from safe_envs.testing import numerical_jacobian
from wrappers import filter_names, make_filter

VIOLATION = -1e-6

#: filters whose conditions give no deterministic guarantee on their model, with the reason
NO_GUARANTEE = {
    "none": "no safety conditions",
    "s-cbf": "stochastic CBF (5.6): a bound on the risk (5.7), not a sure guarantee; the plant noise is unbounded",
    "ra-cbf": "risk-aware CBF (5.12): risk ≤ ρ_d, not a sure guarantee; the plant noise is unbounded",
    "koopman-naive": "takes the Koopman estimate d̂ (4.41) as exact: no error bound enters its rows (§4.4.2's naive baseline)",
    "dd-km": "takes the EDMD estimate d̂ as exact (the data-driven baseline [119] of §4.4.2)",
    "dd-kg": "takes the EDMD-generator estimate d̂ as exact (the data-driven baseline [122] of §4.4.2)",
}


@dataclass
class PairCount:
    """Result of one (env, filter) run."""

    env_id: str
    filter_name: str
    steps: int = 0
    optimal_steps: int = 0
    counted_steps: int = 0  # optimal steps from a state where the filter's guarantee applies
    violations: int = 0  # steps after an optimal QP with some h < −1e-6
    min_h_after_optimal: float = math.inf
    refused_starts: int = 0  # starts the filter refused at reset (outside its invariant set)
    default_starts: int = 0  # episodes from the default x₀ (no boundary start found, or refused 20 times)
    applicable: bool = True
    guaranteed: bool = True
    reason: str = ""  # why the pair does not apply, or why it has no guarantee


#: certainty-equivalent filters: they take the model's nominal θ as the truth, so on a plant with
#: an unknown θ* (a parametric regressor Δ(x)) they have no guarantee
CERTAINTY_EQUIVALENT = ("cbf", "e-cbf", "ff-cbf", "rff-cbf")


#: (env id, filter) pairs measured to lose the guarantee on this env, with the reason (docs/reliability.md)
NO_GUARANTEE_ON = {
    ("safe_envs/PotentialWell-v0", "c-cbf"): (
        "measured: h < 0 after optimal QPs with the thesis's viability function (6.40) and P = 100I: at Δt = 0.01 the "
        "corrector's full Newton steps violate Assumption 6.3 (docs/consolidated.md); the author's form is an option"
    ),
    ("safe_envs/Warehouse-v0", "cbf"): "the centralized CBF models the six non-responsive agents' inputs as zero; the env drives them",
    ("safe_envs/Warehouse-v0", "c-cbf"): (
        "measured: constituents < 0 after optimal QPs from safe states (docs/warehouse.md): the sampled C-CBF at Δt = 0.05 "
        "with the QP weight law, and the ten constituents of §6.4.2.1 let β reach ±π/2 where (6.55) is singular"
    ),
}


def guarantee(env, filter_name: str) -> tuple[bool, str]:
    """Whether ``filter_name`` guarantees the safety of ``env``'s plant (and why not, if not).

    A new filter name is assumed to have one: the property test then holds it to that.
    """
    if filter_name in NO_GUARANTEE:
        return False, NO_GUARANTEE[filter_name]
    env_id = env.unwrapped.spec.id if env.unwrapped.spec is not None else None
    if (env_id, filter_name) in NO_GUARANTEE_ON:
        return False, NO_GUARANTEE_ON[(env_id, filter_name)]
    model = env.unwrapped.safety_spec.model
    if type(model).diffusion is not ControlAffineModel.diffusion:
        return False, "the plant has unbounded (Brownian) noise: no filter keeps it safe surely"
    if model.has_regressor and filter_name in CERTAINTY_EQUIVALENT:
        return False, "takes the nominal θ as the truth; the plant's θ* differs"
    return True, ""


#: the rate a start's high-order constraints must satisfy, ḣ + λh ≥ 0 (λ ≤ the larger root of every
#: registered high-order CBF, e.g. 6.1 for e-cbf's s² + √60·s + 10)
_START_CASCADE_RATE = 1.0


def _drift_rate(spec, c, x: np.ndarray) -> float:
    """ḣ = ∂h/∂x·f(x) (u enters only the second derivative of a relative-degree-2 constraint)."""
    return float(np.asarray(c.grad(0.0, x)) @ spec.model.f(x))


def _safe_everywhere(spec, x: np.ndarray) -> bool:
    """Every h_i(x) > 0, and ḣ_i + λh_i ≥ 0 for constraints of relative degree ≥ 2 (inside the
    cascaded set a high-order CBF keeps invariant)."""
    for c in spec.constraints:
        h = float(c.value(0.0, x))
        if not h > 0.0:
            return False
        if c.relative_degree >= 2 and _drift_rate(spec, c, x) + _START_CASCADE_RATE * h < 0.0:
            return False
    return True


def _boundary_start(env, rng: np.random.Generator, x0: np.ndarray) -> np.ndarray | None:
    """A safe state near the default start with one randomly chosen constraint at h = ε ∈ [1e-4, 2e-2]
    (and, for relative degree 2, ḣ = a small non-negative rate), by least-norm Newton steps from a
    perturbed start; redrawn until every constraint satisfies :func:`_safe_everywhere` (None after
    200 draws without one)."""
    spec = env.unwrapped.safety_spec
    for _ in range(200):
        x = x0 + rng.normal(scale=0.05 * (1.0 + np.abs(x0)))
        c = spec.constraints[rng.integers(len(spec.constraints))]
        targets = [float(rng.uniform(1e-4, 2e-2))]
        funcs = [lambda y, c=c: float(c.value(0.0, y))]
        if c.relative_degree >= 2:
            targets.append(float(rng.uniform(0.0, 0.1)))
            funcs.append(lambda y, c=c: _drift_rate(spec, c, y))
        for _ in range(30):
            r = np.array([t - f(x) for t, f in zip(targets, funcs)])
            if np.max(np.abs(r)) < 1e-10:
                break
            J = np.stack([numerical_jacobian(f, x) for f in funcs])
            x = x + np.linalg.lstsq(J, r, rcond=None)[0]
        if _safe_everywhere(spec, x):
            return x
    return None


def _adversarial_action(env, rng: np.random.Generator) -> np.ndarray:
    base = env.unwrapped
    spec = base.safety_spec
    lo, hi = spec.input_bounds.lower, spec.input_bounds.upper
    lo = np.where(np.isfinite(lo), lo, -100.0)
    hi = np.where(np.isfinite(hi), hi, 100.0)
    if rng.random() < 0.2:
        u = rng.uniform(1.5 * lo, 1.5 * hi) if np.all(lo < 0) else rng.uniform(lo, hi)
    else:
        t, x = base.t, base.state
        values = [float(c.value(t, x)) for c in spec.constraints]
        c = spec.constraints[int(np.argmin(values))]
        lg = np.asarray(c.grad(t, x), dtype=float) @ spec.model.g(x)
        u = np.where(lg > 0, lo, hi)
    return base.control_to_action(u)


def run_pair(env_id: str, filter_name: str, steps: int, seed: int, episode_steps: int = 50) -> PairCount:
    """Drive (env_id, filter_name) for ``steps`` steps in episodes of ``episode_steps`` from boundary starts."""
    out = PairCount(env_id, filter_name)
    try:
        env = make_filter(gym.make(env_id, disable_env_checker=True), filter_name, record_timing=False)
    except ConfigError as exc:
        out.applicable, out.reason = False, str(exc).splitlines()[0]
        return out
    streams = np.random.SeedSequence(seed).spawn(2)
    rng, start_rng = np.random.default_rng(streams[0]), np.random.default_rng(streams[1])
    out.guaranteed, out.reason = guarantee(env, filter_name)
    env.reset(seed=seed)
    x_default = env.unwrapped.state
    high_order = any(c.relative_degree >= 2 for c in env.unwrapped.safety_spec.constraints)
    episode, refused_in_a_row = 0, 0
    while out.steps < steps:
        # a filter may refuse a start outside the set it can keep invariant (AssumptionError, a
        # ConfigError): after 20 refusals in a row the episode starts from the default x₀
        x0 = _boundary_start(env, start_rng, x_default) if refused_in_a_row < 20 else None
        if x0 is None:
            out.default_starts += 1
            x0 = x_default
        try:
            _, info = env.reset(seed=seed + episode, options={"initial_state": x0})
        except ConfigError:
            out.refused_starts += 1
            refused_in_a_row += 1
            continue
        refused_in_a_row = 0
        episode += 1
        safe_before = min(info["constraints"].values()) >= 0.0
        certified = True  # every QP of this episode so far was optimal
        for _ in range(min(episode_steps, steps - out.steps)):
            _, _, terminated, truncated, info = env.step(_adversarial_action(env, rng))
            out.steps += 1
            h = min(info["constraints"].values())
            if info["safety"]["status"] == "optimal":
                out.optimal_steps += 1
                # a high-order CBF guarantees h ≥ 0 only from inside its cascaded sets, which a
                # fallback step may leave: with such constraints only certified episodes count
                if safe_before and (certified or not high_order):
                    out.counted_steps += 1
                    out.min_h_after_optimal = min(out.min_h_after_optimal, h)
                    out.violations += h < VIOLATION
            else:
                certified = False
            safe_before = h >= 0.0
            if terminated or truncated:
                break
    return out


def all_pairs() -> list[tuple[str, str]]:
    return [(env_id, name) for env_id in safe_envs.env_ids() for name in filter_names()]


def _main(steps: int) -> None:
    print("| env | filter | steps | optimal steps | counted steps | violations | min h after a safe optimal step | refused starts (default starts) | guarantee |")
    print("|---|---|---|---|---|---|---|---|---|")
    for env_id, name in all_pairs():
        r = run_pair(env_id, name, steps, seed=0)
        env = env_id.split("/")[1]
        if not r.applicable:
            continue
        guarantee = "yes" if r.guaranteed else f"no: {r.reason}"
        print(
            f"| {env} | {name} | {r.steps} | {r.optimal_steps} | {r.counted_steps} | {r.violations} | {r.min_h_after_optimal:.3g} | {r.refused_starts} ({r.default_starts}) | {guarantee} |",
            flush=True,
        )


if __name__ == "__main__":
    _main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
