"""Quadrotor step benchmark: what one closed-loop step of the quadrotor study costs, by part.

All figures come from one run (µs per step, median over ``ROUNDS`` rounds of ``STEPS`` steps each,
candidates interleaved round by round so that machine load hits them alike). Every case first runs
``WARMUP`` unmeasured steps (0.6 s of flight): the SP estimator checks its σ̲(W) premise on
[T_w, (3.33) + T_w] = [0.1, 0.44] s with an SVD per step, a window that is 2 % of a 15 s run.

* ``env``: the bare ``QuadrotorLemniscate-v0`` step (plant on floats, constraint values);
* ``env+tracker``: the same with the ``quadrotor-tracker`` nominal computed each step;
* ``sp-cbf``: the study's SP-CW step — tracker, the (3.62) QP (compiled step) and the SP estimator;
* ``0-cw``: ``sp-cbf`` with ``adaptation: none``;
* ``cascaded``: ``sp-cbf`` with ``structure: cascaded-hocbf`` (Remark 3.7 rows, compiled);
* ``cascaded-gen``: the same on the general path (``compile_step: false``), the compiled form's reference;
* ``robust-cbf``: the (4.30) baseline (HO rows, compiled), constant wind — infeasible on most steps
  of this window, so mostly the general path's "relax" fallback;
* ``sp-wg``: ``sp-cbf`` under gusts;
* ``rb-wg``: ``robust-cbf`` under gusts with its gust bound (general path; every QP infeasible, so
  each step also solves the "relax" fallback QP).

Printed: each figure, its ratio to ``env``, and the implied time of one 150 000-step run.
Run ``python benchmarks/quadrotor_step.py``.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path
from time import perf_counter

import gymnasium as gym

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: E402,F401
from agents.registry import make_agent  # noqa: E402
from wrappers import make_filter  # noqa: E402

STEPS = 1000
ROUNDS = 5
WARMUP = 6000
ENV_ID = "safe_envs/QuadrotorLemniscate-v0"

CASES = {
    "env": None,
    "env+tracker": ("none", {}, "constant"),
    "sp-cbf": ("sp-cbf", {}, "constant"),
    "0-cw": ("sp-cbf", {"adaptation": "none"}, "constant"),
    "cascaded": ("sp-cbf", {"structure": "cascaded-hocbf"}, "constant"),
    "cascaded-gen": ("sp-cbf", {"structure": "cascaded-hocbf", "compile_step": False}, "constant"),
    "robust-cbf": ("robust-cbf", {}, "constant"),
    "sp-wg": ("sp-cbf", {}, "gusts"),
    "rb-wg": ("robust-cbf", {}, "gusts"),
}


class _Loop:
    """One case's env (and tracker), stepped ``STEPS`` steps per call from where it stopped."""

    def __init__(self, case) -> None:
        env = gym.make(ENV_ID, disable_env_checker=True, horizon=1e3, wind="constant" if case is None else case[2])
        if case is None:
            self.env, self.agent = env, None
        else:
            self.env = make_filter(env, case[0], **case[1])
            self.agent = make_agent(None, self.env)
        self.env.reset(seed=0)
        if self.agent is not None:
            self.agent.reset()
        self.hover = [0.71 * 9.81, 0.0, 0.0, 0.0]
        self.advance(WARMUP)

    def advance(self, steps: int) -> None:
        base = self.env.unwrapped
        for _ in range(steps):
            self.env.step(self.hover if self.agent is None else self.agent.act(base.state, base.t))

    def run(self) -> float:
        start = perf_counter()
        self.advance(STEPS)
        return (perf_counter() - start) / STEPS * 1e6


def main() -> None:
    loops = {name: _Loop(case) for name, case in CASES.items()}
    times: dict[str, list[float]] = {name: [] for name in CASES}
    for _ in range(ROUNDS):
        for name, loop in loops.items():
            times[name].append(loop.run())
    env_us = statistics.median(times["env"])
    print(f"{'case':<12} {'µs/step':>9} {'× env':>7} {'150k steps [s]':>15}")
    for name, ts in times.items():
        us = statistics.median(ts)
        print(f"{name:<12} {us:9.1f} {us / env_us:7.2f} {us * 150_000 / 1e6:15.1f}")


if __name__ == "__main__":
    main()
