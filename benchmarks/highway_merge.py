"""Benchmark: the per-step cost split of a highway-merge trial (traffic vs ego filter) and the study's wall time.

    python benchmarks/highway_merge.py [--steps 400] [--rounds 3] [--trials 20 (0: skip)] [--workers 2]

In one run on this machine, along one recorded closed-loop trial (RA-CBF ego, seed 0), per step (µs,
median over rounds of the per-step mean):

* ``traffic_highway_env``: highway-env's traffic step (``HighwayTraffic.sync_ego`` + ``step``: the
  IDM vehicles' ``act`` and ``step``) — what ``HighwayMerge-v0`` runs;
* ``traffic_batched``: the same step of :class:`~safe_envs.traffic.batched_idm.BatchedIDMTraffic`;
* ``filter_stacked``: ``SafetyFilter.filter(t, z, u_nom)`` of ``ra-cbf`` (11 rows in one vectorized
  condition, QP to DAQP) on the recorded states — rows, solve, diagnostics;
* ``filter_per_constraint``: the same with ``stacked=False`` (11 RiskAwareCBF conditions);
* ``env_step_highway_env`` / ``env_step_batched``: the whole filtered env step on each traffic backend.

Then the study's own trial runner on ``--trials`` trials with ``--workers`` and the extrapolated wall
time of 1000 trials. Ratios are printed; nothing is asserted (the machine is shared: read the ratios).
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from safe_envs.app.studies.base import TrialStore, load_study_config, run_trials
from safe_envs.app.studies.highway_merge import env_config, make_env, run_trial, trial_seeds
from safe_envs.traffic.batched_idm import BatchedIDMTraffic
from safe_envs.traffic.highway_traffic import HighwayTraffic


def record(steps: int):
    """States, nominal inputs and traffic resets of one filtered trial (highway-env traffic)."""
    env, policy = make_env({}, "highway-env", "ra-cbf")
    base = env.unwrapped
    env.reset(seed=0)
    rows = []
    for _ in range(steps):
        u = policy.act(base.state, base.t)
        rows.append((base.t, base.state, u))
        env.step(u)
    return rows


def per_step(fn, n: int, rounds: int) -> float:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) / n * 1e6)
    return statistics.median(times)


def traffic_cost(cls, steps: int, ego_states) -> callable:
    env, _ = make_env({}, "highway-env", None)
    env.reset(seed=0)
    positions, speeds = env.snapshot.positions.copy(), np.array([v.speed for v in env.traffic.vehicles])
    gaps = np.array([v.TIME_WANTED for v in env.traffic.vehicles])
    traffic = cls(env.road)

    def run():
        traffic.reset(positions, speeds, gaps, 0, ego_states[0])
        for z in ego_states[:steps]:
            traffic.sync_ego(z)
            traffic.step(0.01)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    rows = record(args.steps)
    n = len(rows)
    ego = [z for _, z, _ in rows]
    out = {
        "traffic_highway_env": per_step(traffic_cost(HighwayTraffic, n, ego), n, args.rounds),
        "traffic_batched": per_step(traffic_cost(BatchedIDMTraffic, n, ego), n, args.rounds),
    }
    for name, opts in (("filter_stacked", {}), ("filter_per_constraint", {"stacked": False})):
        env, _ = make_env({}, "highway-env", None)
        from wrappers import make_filter

        filt = make_filter(env, "ra-cbf", record_timing=False, **opts)
        filt.reset(seed=0)

        def run(filt=filt):
            for t, z, u in rows:
                filt.filter(t, z, u)

        out[name] = per_step(run, n, args.rounds)
    for traffic in ("highway-env", "batched"):
        env, policy = make_env({}, traffic, "ra-cbf")
        base = env.unwrapped

        def run(env=env, base=base, policy=policy):
            env.reset(seed=0)
            for _ in range(n):
                env.step(policy.act(base.state, base.t))

        out[f"env_step_{traffic.replace('-', '_')}"] = per_step(run, n, args.rounds)
    for k, v in out.items():
        print(f"{k:<24} {v:10.1f} µs/step")
    print(f"traffic highway-env / batched      {out['traffic_highway_env'] / out['traffic_batched']:.1f}×")
    print(f"filter per-constraint / stacked    {out['filter_per_constraint'] / out['filter_stacked']:.1f}×")
    print(f"traffic share of the env step (highway-env traffic)  {out['traffic_highway_env'] / out['env_step_highway_env']:.0%}")
    print(f"filter share of the env step (highway-env traffic)   {out['filter_stacked'] / out['env_step_highway_env']:.0%}")
    if args.trials <= 0:
        print(json.dumps(out))
        return
    cfg = load_study_config("highway-merge")
    env_config(cfg, cfg["configurations"][0])
    keys = [{"config": cfg["configurations"][0]["name"], "trial": i, "seed": s} for i, s in enumerate(trial_seeds(12345, args.trials))]
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_trials(keys, functools.partial(run_trial, cfg=cfg), TrialStore(Path(tmp) / "t.jsonl"), workers=args.workers, desc="bench")
        wall = time.perf_counter() - start
    out["study_wall_s"] = wall
    out["study_projected_1000_trials_s"] = wall / args.trials * 1000
    print(f"study: {args.trials} trials in {wall:.1f} s with {args.workers} workers → 1000 trials ≈ {out['study_projected_1000_trials_s'] / 60:.1f} min")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
