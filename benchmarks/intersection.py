"""Intersection study performance: per-step filter cost and the 6000-trial wall time (thesis §2.3.1).

    python benchmarks/intersection.py [--trials-per-row 50] [--workers 2]

Reports, measured in this one run:
* per controller, the mean cost of one centralized filter step (``SafetyFilter.filter``: rows +
  QP) and of one full env step with the nominal LQR, and the QP solve alone (the floor), plus the
  same QP through qpsolvers→clarabel for the ratio;
* the wall time of ``reproduce("intersection")`` for ``--trials-per-row`` trials on every row with
  ``--workers`` processes, and its linear extrapolation to 1000 trials per row (6000 trials).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from agents.registry import make_agent
from safe_envs.studies.base import reproduce
from wrappers import make_filter
from wrappers.qp import make_solver


def step_costs(controller: str, scenario: str = "left_turn", episodes: int = 5) -> dict:
    env = make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True, scenario=scenario), controller, record_timing=False)
    policy = make_agent(None, env)
    base = env.unwrapped
    filt_t, step_t, qp_t, clarabel_t, n = 0.0, 0.0, 0.0, 0.0, 0
    clarabel = make_solver("qpsolvers:clarabel") if "qpsolvers:clarabel" in __import__("wrappers.qp", fromlist=["x"]).available_solver_names() else None
    daqp = make_solver("daqp")
    for seed in range(episodes):
        env.reset(seed=seed)
        done = False
        while not done:
            t0 = time.perf_counter()
            u_nom = policy.act(base.state, base.t)
            t1 = time.perf_counter()
            env.filter(base.t, base.state, u_nom)
            t2 = time.perf_counter()
            _, _, term, trunc, _ = env.step(u_nom)
            t3 = time.perf_counter()
            done = term or trunc
            step_t += t3 - t2 + t1 - t0  # the step re-runs the filter: count nominal + step
            filt_t += t2 - t1
            if n % 10 == 0:
                qp, _ = env.build_qp(base.t, base.state, u_nom)
                s0 = time.perf_counter()
                daqp.solve(*qp)
                s1 = time.perf_counter()
                qp_t += s1 - s0
                if clarabel is not None:
                    clarabel.solve(*qp)
                    clarabel_t += time.perf_counter() - s1
            n += 1
    k = (n + 9) // 10
    return {
        "steps": n,
        "filter_us": 1e6 * filt_t / n,
        "env_step_with_filter_us": 1e6 * step_t / n,
        "daqp_solve_us": 1e6 * qp_t / k,
        "qpsolvers_clarabel_us": 1e6 * clarabel_t / k if clarabel is not None else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials-per-row", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print("per-step costs (left_turn, 5 episodes each):")
    for controller in ("cbf", "ff-cbf", "rff-cbf"):
        c = step_costs(controller)
        print(
            f"  {controller:8s} filter {c['filter_us']:7.1f} µs | full step (nominal + filter + env) {c['env_step_with_filter_us']:7.1f} µs"
            f" | daqp QP alone {c['daqp_solve_us']:5.1f} µs | qpsolvers→clarabel {c['qpsolvers_clarabel_us']:7.1f} µs"
        )
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        result = reproduce("intersection", out_dir=out, trials=args.trials_per_row, workers=args.workers)
        elapsed = time.perf_counter() - start
    total = result.trials
    per_trial = elapsed / total
    print(f"study: {total} trials ({args.trials_per_row}/row) in {elapsed:.1f} s with {args.workers} workers = {1e3 * per_trial:.1f} ms/trial")
    print(f"extrapolated to 6000 trials (1000/row): {6000 * per_trial / 60:.1f} min (target ≤ 10 min)")


if __name__ == "__main__":
    main()
