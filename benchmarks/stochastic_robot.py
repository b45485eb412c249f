"""Benchmark: one Table 5.1 / 5.2 row of the stochastic robot — native vector env + batched filter vs a loop of single envs.

    python benchmarks/stochastic_robot.py [--trials 100000] [--loop-trials 20] [--workers 1]

Measures, in one run on this machine: the wall time of a full N-trial row (1000 steps each) per
filter through the study's own chunk runner, its cost per trial-step, and the cost per trial-step
of the same closed loop on single envs behind the single-env SafetyFilter (``--loop-trials``
episodes, extrapolated per trial-step); prints the ratio. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym

import safe_envs  # noqa: F401
from agents.registry import make_agent
from safe_envs.app.rollout import run_episode
from safe_envs.app.studies.stochastic_robot import run_chunk
from wrappers import make_filter

ENV_ID = "safe_envs/StochasticRobot-v0"
ROWS = {"s-cbf": {"alpha": 0.1, "beta": 0.01}, "ra-cbf": {"rho_d": 0.01, "gamma": 0.5}}


def vector_row(name: str, trials: int, chunk: int, workers: int) -> float:
    keys = [{"cbf": name, "row": 0, "seed": 0, "start": s, "size": min(chunk, trials - s), "options": ROWS[name]} for s in range(0, trials, chunk)]
    start = time.perf_counter()
    if workers > 1:
        from joblib import Parallel, delayed

        Parallel(n_jobs=workers)(delayed(run_chunk)(k, {}, 2.0) for k in keys)
    else:
        for k in keys:
            run_chunk(k, {}, 2.0)
    return time.perf_counter() - start


def single_loop(name: str, episodes: int) -> float:
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True), name, **ROWS[name])
    policy = make_agent(None, env)
    start = time.perf_counter()
    for k in range(episodes):
        run_episode(env, policy, seed=k)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100_000)
    parser.add_argument("--chunk", type=int, default=10_000)
    parser.add_argument("--loop-trials", type=int, default=20)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    steps = gym.make(ENV_ID, disable_env_checker=True).unwrapped.max_steps
    out = {"trials": args.trials, "steps": steps, "workers": args.workers, "rows": {}}
    for name in ROWS:
        vec_s = vector_row(name, args.trials, args.chunk, args.workers)
        loop_s = single_loop(name, args.loop_trials)
        vec_us = vec_s / (args.trials * steps) * 1e6
        loop_us = loop_s / (args.loop_trials * steps) * 1e6
        out["rows"][name] = {
            "vector_row_s": vec_s,
            "vector_us_per_trial_step": vec_us,
            "single_loop_us_per_trial_step": loop_us,
            "single_loop_row_s_extrapolated": loop_us * args.trials * steps * 1e-6,
            "speedup": loop_us / vec_us,
        }
        print(
            f"{name}: {args.trials} trials × {steps} steps in {vec_s:.1f} s ({vec_us:.3f} µs/trial-step, workers={args.workers}); "
            f"single-env loop {loop_us:.1f} µs/trial-step → ×{loop_us / vec_us:.0f}"
        )
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
