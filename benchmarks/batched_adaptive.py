"""Batched adaptive filters: µs per filtered state-step of the batched filter (native vector env) against the
single filter in a loop, on ShootTheGap-v0.

A state-step here is one whole filtered env step of one sub-env: the rows (with the estimator's θ̂ and
error box), the QP, the fallback on infeasible sub-envs, the env step and the estimator update — what an
adaptive filter costs per step, since its estimator advances every step. Candidates per filter:

* ``batched``: ``make_filter(vector_env, name).step`` on B sub-envs, µs per sub-env;
* ``single``: ``make_filter(env, name).step`` of one single env (compiled step), µs per step;
* with ``--daqp-fallback``, also ``B=… daqp fallback``: the batched filter whose relax fallback solves every
  infeasible sub-env by DAQP, one problem each (``batched_relax_min`` = ∞) — the fallback before the
  batched one, interleaved with it.

Both start from ``reset(seed=0)`` (sub-env i of the vector env is the single env seeded i) with
``initial_state_noise`` 0.3 and Δt = 10⁻³, take ``WARM`` untimed steps with the zero nominal input (the
thesis's), and are then timed over ``STEPS`` steps; the rounds interleave the candidates, and each keeps its
best process CPU time (and wall time) per state-step. The fraction of infeasible sub-env steps in the timed
steps is reported: an infeasible sub-env goes to the relax fallback — in the batched filter all of them at
once (:mod:`wrappers.qp.batched_relax`), DAQP for any problem that solver does not certify; the batched
cells give the fallback's share of the process CPU time and how many relaxed problems each solver took
(over the warm-up and the timed steps).

Run ``python benchmarks/batched_adaptive.py [--quick] [--daqp-fallback]`` (``--quick``: B = 100, one round).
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

ENV_ID = "safe_envs/ShootTheGap-v0"
CONFIG = {"dt": 1e-3, "horizon": 1.0, "initial_state_noise": 0.3}
HARD = {"relaxation": None, "clf": None}
#: label: (filter, options) — the rows (3.51) alone (2 variables), and the thesis QP (3.60) (5 variables)
CASES = {
    "robust-adaptive-cbf (3.51)": ("robust-adaptive-cbf", HARD),
    "pro (3.51)": ("pro", HARD),
    "bla (3.51)": ("bla", HARD),
    "lsm (3.51)": ("lsm", HARD),
    "tay (aCBF)": ("tay", HARD),
    "robust-adaptive-cbf (3.60)": ("robust-adaptive-cbf", {}),
}
SIZES = (1000, 10_000)
WARM, STEPS, SINGLE_STEPS, ROUNDS = 20, 3, 300, 3


def _batched(name, options, batch, daqp_fallback=False):
    venv = make_filter(gym.make_vec(ENV_ID, num_envs=batch, vectorization_mode="vector_entry_point", config=CONFIG), name, **options)
    if daqp_fallback:
        venv.batched_relax_min = np.inf
    _time_fallback(venv)
    venv.reset(seed=0)
    zero = np.zeros((batch, 2))
    for _ in range(WARM):
        venv.step(zero)
    venv.fallback_cpu = 0.0  # the timed rounds only
    infeasible = []

    def run():
        for _ in range(STEPS):
            infeasible.append(float(np.mean(venv.step(zero)[4]["safety"]["status"] == "infeasible")))

    return run, batch * STEPS, infeasible, venv


def _time_fallback(venv) -> None:
    """Accumulate the process CPU time of the batched filter's relax fallback in ``venv.fallback_cpu``
    (one timer per call, on the instance only)."""
    relaxed = venv._relaxed
    venv.fallback_cpu = 0.0

    def timed(*args):
        start = process_time()
        try:
            return relaxed(*args)
        finally:
            venv.fallback_cpu += process_time() - start

    venv._relaxed = timed


def _single(name, options):
    env = make_filter(gym.make(ENV_ID, config=CONFIG), name, **options)
    zero = np.zeros(2)
    infeasible = []

    def run():
        env.reset(seed=0)
        for _ in range(WARM):
            env.step(zero)
        start, start_cpu = perf_counter(), process_time()
        bad = 0
        for _ in range(SINGLE_STEPS):
            bad += env.step(zero)[4]["safety"]["status"] == "infeasible"
        infeasible.append(bad / SINGLE_STEPS)
        return perf_counter() - start, process_time() - start_cpu  # the timed steps only

    return run, SINGLE_STEPS, infeasible, None


def main(quick: bool = False, daqp_fallback: bool = False) -> None:
    sizes = (100,) if quick else SIZES
    rounds = 1 if quick else ROUNDS
    print(f"load average at start: {Path('/proc/loadavg').read_text().split()[:3]}", flush=True)
    total = process_time()
    for label, (name, options) in CASES.items():
        runs = {"single": _single(name, options)}
        for batch in sizes:
            runs[f"B={batch}"] = _batched(name, options, batch)
            if daqp_fallback:
                runs[f"B={batch} daqp fallback"] = _batched(name, options, batch, daqp_fallback=True)
        best = {key: (np.inf, np.inf) for key in runs}
        spent = dict.fromkeys(runs, 0.0)
        case_cpu = process_time()
        for _ in range(rounds):
            for key, (run, per, _, _) in runs.items():
                start, start_cpu = perf_counter(), process_time()
                inner = run()
                spent[key] += process_time() - start_cpu
                wall, cpu = inner if inner is not None else (perf_counter() - start, process_time() - start_cpu)
                best[key] = (min(best[key][0], wall / per * 1e6), min(best[key][1], cpu / per * 1e6))
        single_cpu = best["single"][1]
        cells = []
        for key, (wall, cpu) in best.items():
            _, _, infeasible, venv = runs[key]
            cell = f"{key}: {cpu:.3g} µs CPU ({wall:.3g} wall), infeasible {float(np.mean(infeasible)):.2f}"
            if venv is not None:
                cell += (
                    f", single/batched {single_cpu / cpu:.2f}x, fallback {venv.fallback_cpu / spent[key]:.0%} of its CPU"
                    f" (timed rounds), relaxed problems batched {venv.relax_counts['batched']} / daqp {venv.relax_counts['daqp']}"
                )
            cells.append(cell)
        print(f"{label}: " + "; ".join(cells) + f"; case CPU {process_time() - case_cpu:.1f} s (timed rounds)", flush=True)
    print(f"benchmark process CPU {process_time() - total:.1f} s", flush=True)


if __name__ == "__main__":
    main(quick="--quick" in sys.argv, daqp_fallback="--daqp-fallback" in sys.argv)
