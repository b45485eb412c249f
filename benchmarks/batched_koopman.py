"""Batched Koopman filters: µs per filtered state-step of the batched filter (native vector env) against the
single filter in a loop, on DoubleIntegratorLemniscate-v0 (thesis §4.4.2).

A state-step is one whole filtered env step of one sub-env: the rows (d̂(x) of (4.41) and, for the robust
filters, ξ(t) of (4.43)), the QP, the relax fallback on infeasible sub-envs, the env step and the estimator
update. Candidates per filter:

* ``batched``: ``make_filter(vector_env, name).step`` on B sub-envs, µs per sub-env;
* ``single``: ``make_filter(env, name).step`` of one single env (its float step), µs per step.

Both start from ``reset(seed=0)`` (sub-env i is the single env seeded i), take ``WARM`` untimed steps with
the zero nominal input, and are then timed over their steps; the rounds interleave the candidates and each
keeps its best process CPU time (and wall time) per state-step. DD-KM is left out: its refit is a matrix
logarithm (4.27) per sub-env (one scipy ``logm`` each, ≈ 10 ms), so batching cannot save its cost.

Run ``python benchmarks/batched_koopman.py`` (``--quick``: B = 100, one round).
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

ENV_ID = "safe_envs/DoubleIntegratorLemniscate-v0"
CONFIG = {"horizon": 1.0}
#: label: (filter, options)
CASES = {
    "koopman-naive": ("koopman-naive", {}),
    "koopman-robust (printed ξ)": ("koopman-robust", {}),
    "koopman-robust-adaptive (corollary-3.2 ξ)": ("koopman-robust-adaptive", {"estimator_options": {"bound_form": "corollary-3.2"}}),
    "dd-kg": ("dd-kg", {}),
}
WARM, STEPS, SINGLE_STEPS, ROUNDS = 20, 4, 100, 3


def _timed(step, count):
    cpu, wall = process_time(), perf_counter()
    for _ in range(count):
        step()
    return process_time() - cpu, perf_counter() - wall


def _batched(name, options, batch):
    venv = make_filter(gym.make_vec(ENV_ID, num_envs=batch, vectorization_mode="vector_entry_point", config=CONFIG), name, **options)
    venv.reset(seed=0)
    zero = np.zeros((batch, 2))
    for _ in range(WARM):
        venv.step(zero)
    infeasible = []

    def step():
        _, _, _, _, info = venv.step(zero)
        infeasible.append(np.mean(info["safety"]["status"] == "infeasible"))

    return step, infeasible


def _single(name, options):
    env = make_filter(gym.make(ENV_ID, config=CONFIG), name, **options)
    env.reset(seed=0)
    zero = np.zeros(2)
    for _ in range(WARM):
        env.step(zero)
    infeasible = []

    def step():
        _, _, _, _, info = env.step(zero)
        infeasible.append(info["safety"]["status"] == "infeasible")

    return step, infeasible


def main(quick: bool = False) -> None:
    batch = 100 if quick else 1000
    rounds = 1 if quick else ROUNDS
    print(f"B = {batch}, {rounds} rounds; µs per state-step, best process CPU (wall)")
    print("| filter | single (loop) | batched B | single / batched | infeasible (single, batched) |")
    print("|---|---|---|---|---|")
    for label, (name, options) in CASES.items():
        batched_step, batched_infeasible = _batched(name, options, batch)
        single_step, single_infeasible = _single(name, options)
        best = {"single": (np.inf, np.inf), "batched": (np.inf, np.inf)}
        for _ in range(rounds):  # interleaved: the load shifts both alike
            cpu, wall = _timed(single_step, SINGLE_STEPS)
            best["single"] = min(best["single"], (cpu / SINGLE_STEPS * 1e6, wall / SINGLE_STEPS * 1e6))
            cpu, wall = _timed(batched_step, STEPS)
            best["batched"] = min(best["batched"], (cpu / (STEPS * batch) * 1e6, wall / (STEPS * batch) * 1e6))
        (s_cpu, s_wall), (b_cpu, b_wall) = best["single"], best["batched"]
        print(
            f"| {label} | {s_cpu:.4g} ({s_wall:.4g}) | {b_cpu:.4g} ({b_wall:.4g}) | {s_cpu / b_cpu:.3g}x "
            f"| {np.mean(single_infeasible):.0%}, {np.mean(batched_infeasible):.0%} |",
            flush=True,
        )


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
