"""Benchmark: the per-step cost split of highway-merge trials (traffic vs ego filter) and the study's time.

    python benchmarks/highway_merge.py [--steps 400] [--rounds 3] [--split-trials 3] [--trials 20 (0: skip)] [--workers 2]

All in one run on this machine; per step, µs of process CPU time (not wall: the machine is shared).

1. Traffic alone, along one recorded closed-loop trial (RA-CBF ego, seed 0), median over rounds:
   ``traffic_highway_env`` — highway-env's step (``HighwayTraffic.sync_ego`` + ``step``: the IDM
   vehicles' ``act`` and ``step``), what ``HighwayMerge-v0`` runs; ``traffic_batched`` — the same step
   of :class:`~safe_envs.traffic.batched_idm.BatchedIDMTraffic` (the study's default).
2. The filter alone on the recorded states: ``filter_stacked`` — ``SafetyFilter.filter(t, z, u_nom)``
   of ``ra-cbf`` (11 rows in one vectorized condition, QP to DAQP); ``filter_per_constraint`` — the
   same with ``stacked=False`` (11 RiskAwareCBF conditions).
3. The split of whole study trials (``--split-trials`` trials, the study's env: batched traffic,
   ``ra-cbf``): CPU time inside each part, per step — ``split_traffic`` (traffic step), ``split_rows``
   (the RA-CBF rows), ``split_qp`` (the DAQP solve), ``split_integrator`` (the I_L update after the
   step), ``split_info`` (``info["constraints"]`` and the merge extras), ``split_nominal`` (the merge
   LQR), ``split_rest`` (everything else: the ego's Euler–Maruyama step, diagnostics, wrappers), and
   ``trial_cpu_s`` (CPU seconds per trial).
4. With ``--trials`` > 0: the study's trial runner on that many trials with ``--workers`` (wall time
   and its projection to 1000 trials).

Ratios are printed; nothing is asserted (the machine is shared: read the ratios).
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from safe_envs.app.studies.base import TrialStore, load_study_config, run_trials
from safe_envs.app.studies.highway_merge import env_config, make_env, run_episode, run_trial, trial_seeds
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
    """Median over rounds of fn's CPU time / n, in µs."""
    times = []
    for _ in range(rounds):
        start = time.process_time()
        fn()
        times.append((time.process_time() - start) / n * 1e6)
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


class _Timers:
    """CPU time spent inside chosen methods of chosen objects (instance attributes shadow the methods)."""

    def __init__(self) -> None:
        self.spent: collections.Counter = collections.Counter()

    def wrap(self, obj, method: str, part: str) -> None:
        inner = getattr(obj, method)

        def timed(*args, **kwargs):
            start = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                self.spent[part] += time.process_time() - start

        setattr(obj, method, timed)


def split(trials: int) -> dict[str, float]:
    """Per-step CPU time of each part over ``trials`` study trials (configuration ρ ≤ 0.01)."""
    cfg = load_study_config("highway-merge")
    env, policy = make_env(env_config(cfg, cfg["configurations"][0]), cfg["traffic"], "ra-cbf")
    base, cond = env.unwrapped, env.conditions[0]
    timers = _Timers()
    timers.wrap(base.traffic, "step", "traffic")
    timers.wrap(cond, "rows", "rows")
    timers.wrap(env.solver, "solve", "qp")
    timers.wrap(cond, "observe", "integrator")
    timers.wrap(base, "_info", "info")
    timers.wrap(policy, "act", "nominal")
    steps = 0
    start = time.process_time()
    for seed in trial_seeds(0, trials):
        steps += len(run_episode(env, policy, seed, 1)["u"])
    total = time.process_time() - start
    out = {f"split_{k}": v / steps * 1e6 for k, v in timers.spent.items()}
    out["split_rest"] = (total - sum(timers.spent.values())) / steps * 1e6
    out["split_total"] = total / steps * 1e6
    out["trial_cpu_s"] = total / trials
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--split-trials", type=int, default=3)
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
    if args.split_trials > 0:
        out.update(split(args.split_trials))
    for k, v in out.items():
        print(f"{k:<24} {v:10.3f} s/trial" if k == "trial_cpu_s" else f"{k:<24} {v:10.1f} µs/step")
    print(f"traffic highway-env / batched      {out['traffic_highway_env'] / out['traffic_batched']:.1f}×")
    print(f"filter per-constraint / stacked    {out['filter_per_constraint'] / out['filter_stacked']:.1f}×")
    print(f"traffic share of the env step (highway-env traffic)  {out['traffic_highway_env'] / out['env_step_highway_env']:.0%}")
    print(f"filter share of the env step (highway-env traffic)   {out['filter_stacked'] / out['env_step_highway_env']:.0%}")
    if args.split_trials > 0:
        parts = ("traffic", "rows", "qp", "integrator", "info", "nominal", "rest")
        print("study trial split: " + ", ".join(f"{p} {out[f'split_{p}'] / out['split_total']:.0%}" for p in parts))
    if args.trials > 0:
        cfg = load_study_config("highway-merge")
        keys = [{"config": cfg["configurations"][0]["name"], "trial": i, "seed": s} for i, s in enumerate(trial_seeds(12345, args.trials))]
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            run_trials(keys, functools.partial(run_trial, cfg=cfg), TrialStore(Path(tmp) / "t.jsonl"), workers=args.workers, desc="bench")
            wall = time.perf_counter() - start
        out["study_wall_s"] = wall
        out["study_projected_1000_trials_s"] = wall / args.trials * 1000
        print(f"study: {args.trials} trials in {wall:.1f} s wall with {args.workers} workers → 1000 trials ≈ {out['study_projected_1000_trials_s'] / 60:.1f} min")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
