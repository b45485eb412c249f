"""Per-step CPU time of the filters moved from the general path to the float step (issue 17): c-cbf,
ho-cbf and the Koopman filters, float step against ``compile_step=False``.

For each (env, filter) two filtered envs run the same closed loop in lockstep (the env's default
nominal agent, ``reset(seed=r)`` in round r): they are bit-identical (tests/test_fast_paths_general.py),
so both filters see the same states. ``SafetyFilter.filter`` of each is timed with
``time.process_time`` (CPU time of this process, so other processes' load inflates it less than
wall time), the two interleaved step by step with the order alternating. Printed per pair: the
median over rounds of the mean filter CPU time per step (µs) on each path, their ratio, and the
share of steps the float step answered itself (the rest it handed to the general path's fallback:
infeasible QPs, which cost both paths the same rows plus the fallback).

    PYTHONPATH=. python benchmarks/general_fast_paths.py [--rounds 5] [--steps 100] [--only c-cbf]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import gymnasium as gym
import safe_envs  # noqa: F401
from agents.registry import make_agent
from wrappers import make_filter
from wrappers.filter import find_filter

PAIRS = [
    ("PotentialWell-v0", "c-cbf"),
    ("BicycleReachAvoid-v0", "c-cbf"),
    ("DoubleIntegratorLemniscate-v0", "c-cbf"),
    ("Warehouse-v0", "c-cbf"),
    ("Intersection-v0", "ho-cbf"),
    ("BicycleReachAvoid-v0", "ho-cbf"),
    ("DoubleIntegratorLemniscate-v0", "ho-cbf"),
    ("PotentialWell-v0", "koopman-robust"),
    ("PotentialWell-v0", "koopman-robust-adaptive"),
    ("PotentialWell-v0", "koopman-naive"),
    ("PotentialWell-v0", "dd-km"),
    ("PotentialWell-v0", "dd-kg"),
    ("Warehouse-v0", "koopman-robust"),
    ("Warehouse-v0", "dd-kg"),
    ("DoubleIntegratorLemniscate-v0", "koopman-robust-adaptive"),
    ("DoubleIntegratorLemniscate-v0", "dd-km"),
]


class Timed:
    """Wraps a SafetyFilter's ``filter`` to add its CPU time to ``total``; counts float-step answers."""

    def __init__(self, filt) -> None:
        self.total = 0.0
        self.answered = self.asked = 0
        inner = filt.filter

        def timed(t, x, u):
            t0 = time.process_time()
            out = inner(t, x, u)
            self.total += time.process_time() - t0
            return out

        filt.filter = timed
        if filt.float_step is not None:
            step = filt.float_step.step

            def counting(t, x, u):
                out = step(t, x, u)
                self.asked += 1
                self.answered += isinstance(out, tuple)
                return out

            filt.float_step.step = counting


def measure(env_id: str, name: str, rounds: int, steps: int) -> dict:
    envs = [make_filter(gym.make(f"safe_envs/{env_id}", disable_env_checker=True), name, record_timing=False, compile_step=fast) for fast in (True, False)]
    filters = [find_filter(e) for e in envs]
    assert filters[0].float_step is not None and filters[1].float_step is None and filters[1].compiled_step is None
    timers = [Timed(f) for f in filters]
    agent = make_agent(None, envs[1])
    per_round = ([], [])
    done_steps = []
    for r in range(rounds):
        for e in envs:
            e.reset(seed=r)
        before = [tm.total for tm in timers]
        k = 0
        for k in range(1, steps + 1):
            target = filters[1].target
            action = agent.act(target.state, target.t)
            order = (0, 1) if k % 2 else (1, 0)
            outs = {i: envs[i].step(action) for i in order}
            if outs[0][2] or outs[0][3]:
                break
        done_steps.append(k)
        for i in (0, 1):
            per_round[i].append(1e6 * (timers[i].total - before[i]) / k)
    fast, general = (statistics.median(v) for v in per_round)
    answered = timers[0].answered / max(timers[0].asked, 1)
    return {"fast": fast, "general": general, "ratio": general / fast, "answered": answered, "steps": statistics.median(done_steps)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--only", default=None, help="one filter name")
    args = parser.parse_args()
    wall0, cpu0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
    print("| env | filter | steps/round | float step µs | general µs | general / float | float-step answers |")
    print("|---|---|---|---|---|---|---|")
    for env_id, name in PAIRS:
        if args.only is not None and name != args.only:
            continue
        m = measure(env_id, name, args.rounds, args.steps)
        print(f"| {env_id} | `{name}` | {m['steps']:.0f} | {m['fast']:.1f} | {m['general']:.1f} | {m['ratio']:.2f}x | {100 * m['answered']:.0f} % |", flush=True)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[0]
    print(f"\nwall {time.perf_counter() - wall0:.1f} s, CPU {cpu:.1f} s (user + sys of this process), load average {load}, "
          f"{args.rounds} rounds × ≤ {args.steps} steps")


if __name__ == "__main__":
    main()
