"""Batched ``c-cbf`` and ``ho-cbf``: µs per filtered state-step of the batched filter (native vector env) against the
single filter in a loop.

A state-step is one whole filtered env step of one sub-env: the row (c-cbf: H (6.18), the weight law's rates and,
after the step, the Euler step of w), the QP, the fallback on infeasible sub-envs and the env step. Cases:

* ``c-cbf`` on PotentialWell-v0 (the scenario's thesis gains: α(H) = 0.1H³, the predictor–corrector law (6.35)
  with P = 100), the nominal of §6.4.1.1's task (track 4 sin(2πt/5 + θ) with gain 2, a phase θ = 0.7·i per
  sub-env i, clipped to |u| ≤ 1);
* ``ho-cbf`` on DoubleIntegratorLemniscate-v0 (k = 0.5, a_max = 4), a nominal driving at the disc h1's centre.

Candidates: ``batched`` — ``make_filter(vector_env, name).step`` on B sub-envs, µs per sub-env; ``single`` —
``make_filter(env, name).step`` of one env, µs per step. Both start from ``reset(seed=0)``, take ``WARM`` untimed
steps, then are timed over ``STEPS`` (batched) / ``SINGLE_STEPS`` (single) steps; the rounds interleave the
candidates and each keeps its best process CPU time per state-step (wall time beside it).

Run ``python benchmarks/batched_consolidated.py`` (``--quick``: B = 100, one round).
"""

from __future__ import annotations

import sys
from pathlib import Path
from time import perf_counter, process_time

import gymnasium as gym
import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: F401
from wrappers import make_filter


def _well_nominal(obs: np.ndarray, t: float) -> np.ndarray:
    phase = 0.7 * np.arange(len(obs))
    return np.clip(2.0 * (4.0 * np.sin(2.0 * np.pi * t / 5.0 + phase) - obs[:, 0]), -1.0, 1.0)[:, None]


def _disc_nominal(obs: np.ndarray, t: float) -> np.ndarray:
    return np.clip(60.0 * (np.array([-2.5, 0.0]) - obs[:, 0:2]) - 4.0 * obs[:, 2:4], -100.0, 100.0)


#: label: (env id, config, filter, nominal)
CASES = {
    "c-cbf PotentialWell": ("safe_envs/PotentialWell-v0", {"horizon": 100.0}, "c-cbf", _well_nominal),
    "ho-cbf DoubleIntegrator": ("safe_envs/DoubleIntegratorLemniscate-v0", {"horizon": 100.0, "initial_state": [-2.5, 2.6, 0.5, -4.0]}, "ho-cbf", _disc_nominal),
}
WARM, STEPS, SINGLE_STEPS, ROUNDS = 10, 5, 200, 3


def _batched(env_id, config, name, nominal, batch):
    venv = make_filter(gym.make_vec(env_id, num_envs=batch, vectorization_mode="vector_entry_point", config=config), name)
    obs, _ = venv.reset(seed=0)
    dt = venv.unwrapped.dt
    for k in range(WARM):
        obs = venv.step(nominal(obs, k * dt))[0]

    def run():
        nonlocal obs
        cpu, wall = process_time(), perf_counter()
        for k in range(STEPS):
            obs = venv.step(nominal(obs, (WARM + k) * dt))[0]
        return (process_time() - cpu) / (STEPS * batch), (perf_counter() - wall) / (STEPS * batch)

    return run


def _single(env_id, config, name, nominal):
    env = make_filter(gym.make(env_id, config=config), name)
    obs, _ = env.reset(seed=0)
    dt = env.unwrapped.dt
    for k in range(WARM):
        obs = env.step(nominal(obs[None], k * dt)[0])[0]

    def run():
        nonlocal obs
        cpu, wall = process_time(), perf_counter()
        for k in range(SINGLE_STEPS):
            obs, _, terminated, truncated, _ = env.step(nominal(obs[None], (WARM + k) * dt)[0])
            if terminated or truncated:  # as the vector env's autoreset (a state that fell into a well)
                obs, _ = env.reset()
        return (process_time() - cpu) / SINGLE_STEPS, (perf_counter() - wall) / SINGLE_STEPS

    return run


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    batch, rounds = (100, 1) if quick else (1000, ROUNDS)
    print(f"µs per filtered state-step (process CPU; wall in parentheses), B = {batch}, best of {rounds} interleaved rounds")
    for label, (env_id, config, name, nominal) in CASES.items():
        # a well's state that diverged before its episode ends overflows the drift e^{kx²} (the filter falls back)
        with np.errstate(over="ignore", invalid="ignore"):
            runs = {"batched": _batched(env_id, config, name, nominal, batch), "single": _single(env_id, config, name, nominal)}
            best = {k: (np.inf, np.inf) for k in runs}
            for _ in range(rounds):
                for key, run in runs.items():
                    best[key] = min(best[key], run())
        b, s = best["batched"], best["single"]
        print(
            f"{label}: batched {1e6 * b[0]:.1f} ({1e6 * b[1]:.1f}), single {1e6 * s[0]:.1f} ({1e6 * s[1]:.1f}); "
            f"single/batched (CPU) {s[0] / b[0]:.1f}×"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
