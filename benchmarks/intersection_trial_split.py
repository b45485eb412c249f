"""Where a study trial's CPU goes: nominal, filter, plant step, the rest (per-part CPU time).

    PYTHONPATH=. python benchmarks/intersection_trial_split.py [--trials 3] [--config configs/intersection.yaml]
        [--against /work/main --rounds 5]

For every row (both scenarios × the config's controllers) it runs trials 0 … trials − 1 of the
study's ``simulate`` with the env's ``step``, the policy's ``act`` and the filter's ``filter``
wrapped by CPU-time counters (``time.process_time``), and prints CPU ms per trial: the whole trial,
the nominal, the filter call, the base env's step (plant, reward, termination, info) and the rest
(the wrapper chain, the trial loop's recording). The counters add ~1 µs per wrapped call.

With ``--against`` the same split runs on this checkout and the other one in two worker processes
(``code_trees.py``), the two alternating row by row for ``--rounds`` rounds; it prints the medians
and, from the totals, what 6000 trials (1000 per row) cost on two free cores at these CPU costs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from intersection import study_options  # noqa: E402

from safe_envs.app.studies import intersection as study  # noqa: E402
from safe_envs.config import load_yaml  # noqa: E402


class _Counter:
    """Wraps one bound method; accumulates its CPU seconds."""

    def __init__(self, fn) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        t0 = time.process_time()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.process_time() - t0


def row_split(config: str, controller: str, scenario: str, trials: int) -> dict[str, float]:
    """CPU ms per trial of one row by part (see the module docstring)."""
    options = study_options(config)
    key = lambda k: {"scenario": scenario, "cbf": controller, "trial": k, "seed": study.trial_seed(0, k)}  # noqa: E731
    study.run_one(key(trials), **options)  # builds the row's env and policy outside the timing
    env, policy, _ = study._setup(scenario, controller, options["env_overrides"], options["filter_options"], options["agent"], options["roles"])
    base = env.unwrapped
    parts = {"nominal": _Counter(policy.act), "filter": _Counter(env.filter), "env": _Counter(base.step)}
    policy.act, env.filter, base.step = parts["nominal"], parts["filter"], parts["env"]
    try:
        t0 = time.process_time()
        for k in range(trials):
            study.run_one(key(k), **options)
        total = time.process_time() - t0
    finally:
        del policy.act, env.filter, base.step
    out = {name: 1e3 * c.seconds / trials for name, c in parts.items()}
    out["total"] = 1e3 * total / trials
    out["rest"] = out["total"] - out["nominal"] - out["filter"] - out["env"]
    return out


PARTS = ("total", "nominal", "filter", "env", "rest")


def compare(config: str, against: str, trials: int, rounds: int) -> None:
    """This checkout against ``against``, interleaved (see the module docstring)."""
    import statistics

    from code_trees import TreeWorker

    root = Path(__file__).resolve().parent.parent
    ours, theirs = TreeWorker(root), TreeWorker(against)
    path = str((root / config).resolve())
    cfg = load_yaml(path)
    totals = {"this": 0.0, "other": 0.0}
    print(f"CPU ms per trial, this / {against} ({trials} trials per row, median of {rounds} interleaved rounds, {config})")
    print(f"  {'scenario':10s} {'controller':10s} " + " ".join(f"{p:>15s}" for p in PARTS) + "   ratio")
    try:
        for scenario in cfg["scenarios"]:
            for controller in cfg["controllers"]:
                runs = {"this": [], "other": []}
                for _ in range(rounds):
                    runs["other"].append(theirs.call("intersection_trial_split:row_split", path, controller, scenario, trials))
                    runs["this"].append(ours.call("intersection_trial_split:row_split", path, controller, scenario, trials))
                med = {side: {p: statistics.median(r[p] for r in rs) for p in PARTS} for side, rs in runs.items()}
                for side in totals:
                    totals[side] += med[side]["total"]
                cells = " ".join(f"{med['this'][p]:7.1f}/{med['other'][p]:<7.1f}" for p in PARTS)
                print(f"  {scenario:10s} {controller:10s} {cells}   {med['other']['total'] / med['this']['total']:.2f}x", flush=True)
    finally:
        ours.close()
        theirs.close()
    # 1000 trials per row on 2 cores: Σ_rows (ms per trial) × 1000 / 2
    print(f"  6000 trials on 2 free cores at these CPU costs: this {totals['this'] / 2:.0f} s, {against} {totals['other'] / 2:.0f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--config", default="configs/intersection.yaml")
    ap.add_argument("--against", help="another checkout (e.g. /work/main): the split on both, interleaved")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    if args.against:
        compare(args.config, args.against, args.trials, args.rounds)
        return
    cfg = load_yaml(args.config)
    print(f"CPU ms per trial ({args.trials} trials per row, {args.config})")
    print(f"  {'scenario':10s} {'controller':10s} {'total':>7s} {'nominal':>8s} {'filter':>7s} {'env':>6s} {'rest':>6s}")
    for scenario in cfg["scenarios"]:
        for controller in cfg["controllers"]:
            s = row_split(args.config, controller, scenario, args.trials)
            print(f"  {scenario:10s} {controller:10s} {s['total']:7.1f} {s['nominal']:8.1f} {s['filter']:7.1f} {s['env']:6.1f} {s['rest']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
