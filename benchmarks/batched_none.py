"""Batched ``none`` benchmark: the cost of the clip filter on a native vector env, per sub-env step.

On ``StochasticRobot-v0`` (the RL example's env, 2 controls, |u_j| ≤ 10) with N sub-envs, one pass is
``reset(seed=0)`` and ``STEPS`` steps of pre-drawn actions uniform in [−20, 20]² (so the clip acts on
about half the components). Candidates, interleaved round-robin by
:class:`benchmarks.batched_filter.Timer` (best wall and best process CPU time per candidate):

* ``bare``: the native vector env alone (it clips the control itself);
* ``batched``: the native vector env behind ``make_filter(venv, "none")`` (:class:`~wrappers.vector_filter.VectorSafetyFilter`
  without conditions: u = clip(u_nom) and the info contract);
* ``sync``: Gymnasium's ``SyncVectorEnv`` of N single envs, each behind the single ``none`` filter.

Printed: µs per sub-env step (wall and CPU) and the CPU ratios batched/bare (the filter's overhead) and
sync/batched. Run ``python benchmarks/batched_none.py`` (``--sizes 8,100``, ``--rounds 3``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: F401  (registers the ids)
from benchmarks.batched_filter import Timer
from wrappers import make_filter

ENV_ID = "safe_envs/StochasticRobot-v0"
STEPS = 200


def _pass(venv, actions):
    def run():
        venv.reset(seed=0)
        for act in actions:
            venv.step(act)

    return run


def candidates(num_envs: int) -> dict:
    actions = np.random.default_rng(0).uniform(-20.0, 20.0, (STEPS, num_envs, 2))
    native = lambda: gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")
    sync = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="sync", wrappers=[lambda env: make_filter(env, "none")])
    return {
        "bare": _pass(native(), actions),
        "batched": _pass(make_filter(native(), "none"), actions),
        "sync": _pass(sync, actions),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="8,100", help="comma-separated numbers of sub-envs")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"{ENV_ID}, {STEPS} steps per pass; µs per sub-env step (best of ≥ {args.rounds} interleaved passes)")
    print(f"{'N':>5} {'bare':>8} {'bare_cpu':>9} {'batched':>8} {'batched_cpu':>11} {'sync':>8} {'sync_cpu':>9} {'batched/bare (cpu)':>19} {'sync/batched (cpu)':>19}")
    for n in (int(s) for s in args.sizes.split(",")):
        times = Timer(args.rounds).run(candidates(n))
        per = {name: (wall * 1e6 / (STEPS * n), cpu * 1e6 / (STEPS * n)) for name, (wall, cpu) in times.items()}
        b, f, s = per["bare"], per["batched"], per["sync"]
        print(f"{n:>5} {b[0]:>8.2f} {b[1]:>9.2f} {f[0]:>8.2f} {f[1]:>11.2f} {s[0]:>8.2f} {s[1]:>9.2f} {f[1] / b[1]:>19.2f} {s[1] / f[1]:>19.2f}")


if __name__ == "__main__":
    main()
