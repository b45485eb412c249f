"""PPO training throughput with and without the safety filter, on K envs (``safe-envs train --n-envs K``).

    PYTHONPATH=. python benchmarks/rl_training.py [--env-id ...] [--filter ra-cbf] [--n-envs 8]
        [--timesteps 8192] [--rounds 3] [--config configs/rl/stochastic-robot-short.yaml]

Candidates: {native vector env + batched filter, native bare} and {SB3 DummyVecEnv of filtered
single envs, of bare single envs}. Each round trains one fresh PPO model per candidate for the same
number of steps, the candidates interleaved, so a slow spell of a shared machine hits every
candidate of that round (after one short untimed run of each, which pays the imports and first
calls); the table gives per candidate the median over rounds of the wall and the
process CPU time per step and the steps per second, and the filter's share of a training step,
(t_filtered − t_bare) / t_filtered, from the medians of the same vec-env kind.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def measure(env_id: str, filter_name: str, kind: str, n_envs: int, timesteps: int, env_kwargs: dict, seed: int) -> tuple[float, float]:
    """(wall, CPU) seconds of ``train`` for ``timesteps`` steps (model, monitor and figure writing included)."""
    from agents.sb3 import train

    with tempfile.TemporaryDirectory() as out:
        wall, cpu = time.perf_counter(), time.process_time()
        train(env_id, filter_name, "PPO", timesteps, seed, Path(out), env_kwargs=env_kwargs, n_envs=n_envs, vec_env=kind, progress_bar=False)
        return time.perf_counter() - wall, time.process_time() - cpu


def main(argv: list[str] | None = None) -> None:
    import torch

    import safe_envs  # noqa: F401  (registers the ids)
    from safe_envs.config import load_yaml

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="safe_envs/StochasticRobot-v0")
    parser.add_argument("--filter", default="ra-cbf")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--timesteps", type=int, default=8192)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--config", default="configs/rl/stochastic-robot-short.yaml")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # one core per training, as on a shared 2-core machine
    env_kwargs = load_yaml(args.config) if args.config else {}
    candidates = [(kind, name) for kind in ("native", "dummy") for name in (args.filter, "none")]
    times: dict[tuple[str, str], list[tuple[float, float]]] = {c: [] for c in candidates}
    for kind, name in candidates:  # warm-up, untimed: imports, plan building, torch's first calls
        measure(args.env_id, name, kind, args.n_envs, 64 * args.n_envs, env_kwargs, seed=0)
    for r in range(args.rounds):
        for kind, name in candidates:
            times[(kind, name)].append(measure(args.env_id, name, kind, args.n_envs, args.timesteps, env_kwargs, seed=r))
            wall, cpu = times[(kind, name)][-1]
            print(f"round {r + 1}: {kind:6s} {name:8s} wall {wall:7.2f} s  CPU {cpu:7.2f} s", flush=True)
    print(f"\n{args.env_id}, PPO, K = {args.n_envs}, {args.timesteps} steps per run, median of {args.rounds} rounds")
    print("| vec env | filter | wall µs/step | CPU µs/step | steps/s (wall) | steps/s (CPU) | filter share (CPU) |")
    print("|---|---|---|---|---|---|---|")
    for kind, name in candidates:
        wall = statistics.median(w for w, _ in times[(kind, name)]) / args.timesteps * 1e6
        cpu = statistics.median(c for _, c in times[(kind, name)]) / args.timesteps * 1e6
        share = ""
        if name != "none":
            bare = statistics.median(c for _, c in times[(kind, "none")]) / args.timesteps * 1e6
            share = f"{(cpu - bare) / cpu:.0%}"
        print(f"| {kind} | {name} | {wall:.0f} | {cpu:.0f} | {1e6 / wall:.0f} | {1e6 / cpu:.0f} | {share} |")


if __name__ == "__main__":
    main()
