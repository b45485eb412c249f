"""Intersection study performance: per-step costs and the 6000-trial wall time (thesis §2.3.1).

    python benchmarks/intersection.py [--trials-per-row 40] [--workers 2] [--episodes 5]   (--trials-per-row 0: no study run)
    python benchmarks/intersection.py --against /work/main [--rounds 7] [--trials-per-row 4]   (this checkout vs another)

Everything is measured in this one run (absolute numbers move with the machine's load; the ratios
are what to compare):

* per controller (left_turn, ``--episodes`` seeded trials of the study's setup): the mean cost of
  one study step split into the nominal LQR, the safety filter (``SafetyFilter.filter``: rows + QP
  + diagnostics), the base env step (physics, constraints, exits) and the wrapper rest;
* the collision rows on the same recorded states through the three implementations: the scalar
  path of small scenes, the vectorized path, and the generic conditions over the barrier objects
  (ZeroingCBF over FF/RFF barriers, the Hessian form of the exponential CBF) — the ratios are the
  speed-up of the pair-vectorized code;
* the QP alone: daqp (the filter's backend) and qpsolvers→clarabel on the same problems;
* the filter step on the same states through the path each controller takes by default (the fused
  float step of :mod:`wrappers.fused_float_step`, its native kernel where numba is installed), through
  the same step's CPython source (``SAFE_ENVS_NATIVE=0``) and through the general path, interleaved
  (CPU time);
* with ``--against CHECKOUT`` instead (:mod:`code_trees`: one worker process per checkout, called in
  turn): the filter step of every profile (thesis text, author code) × controller (cbf, e-cbf,
  ff-cbf, rff-cbf) on the same recorded calls (every ``SafetyFilter.filter`` call of two left-turn
  study trials, QP roles included), CPU µs per call, the two checkouts' rounds interleaved (this
  checkout's also with ``SAFE_ENVS_NATIVE=0``: its fused step's CPython source); then the
  CPU ms per study trial of every row (``--trials-per-row`` trials each, rows alternating) and what
  that gives for 6000 trials on two free cores;
* the study: ``reproduce("intersection")`` with ``--trials-per-row`` trials on every row, first in
  one process, then with ``--workers`` processes; ms/trial, the parallel speed-up (which shows
  whether the cores were free), and the extrapolation to 1000 trials per row (6000 trials).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from safe_envs.spec import SafetySpec
from safe_envs.app.studies.base import reproduce
from safe_envs.app.studies.intersection import _setup, trial_seed
from wrappers.cbf.base import StepContext
from wrappers.cbf.exponential import ExponentialCBF
from wrappers.cbf.future_focused import CollisionCBF
from wrappers.cbf.zeroing import ZeroingCBF
from wrappers.filter import find_filter
from wrappers.qp import available_solver_names, make_solver

CONTROLLERS = ("cbf", "ff-cbf", "rff-cbf")


def step_costs(controller: str, episodes: int) -> tuple[dict, list]:
    """Mean µs per study step of each part, and (t, x, u_nominal) samples for the row benchmarks."""
    env, policy, _ = _setup("left_turn", controller, {}, {}, None, {})
    base, filt = env.unwrapped, native_from_the_start(find_filter(env))  # a long run's steady state
    parts = {"nominal": 0.0, "filter": 0.0, "base_env": 0.0, "total": 0.0}
    original_filter, original_step = filt.filter, type(base).step

    def timed_filter(*args):
        t0 = time.perf_counter()
        out = original_filter(*args)
        parts["filter"] += time.perf_counter() - t0
        return out

    def timed_step(self, action):
        t0 = time.perf_counter()
        out = original_step(self, action)
        parts["base_env"] += time.perf_counter() - t0
        return out

    filt.filter, type(base).step = timed_filter, timed_step
    samples, n = [], 0
    try:
        for k in range(episodes):
            env.reset(seed=trial_seed(0, k))
            policy.reset()
            done = False
            while not done:
                t0 = time.perf_counter()
                u = policy.act(base.state, base.t)
                t1 = time.perf_counter()
                if n % 10 == 0:
                    samples.append((base.t, base.state, u))
                _, _, term, trunc, _ = env.step(u)
                t2 = time.perf_counter()
                parts["nominal"] += t1 - t0
                parts["total"] += t2 - t0
                done = term or trunc
                n += 1
    finally:
        del filt.filter
        type(base).step = original_step
    out = {k: 1e6 * v / n for k, v in parts.items()}
    out["wrapper_rest"] = out["total"] - out["nominal"] - out["filter"] - out["base_env"]
    out["steps"] = n
    return out, samples


def _mean_us(fn, items, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for it in items:
            fn(it)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / len(items)


def row_costs(controller: str, samples: list) -> dict:
    """µs per evaluation of the collision rows: scalar path, vectorized path, generic conditions."""
    env, _, _ = _setup("left_turn", controller, {}, {}, None, {})
    filt = find_filter(env)
    spec = filt.safety_spec
    ctxs = [StepContext.from_plan(spec, t, x, u, 0.01, filt.layout.split) for t, x, u in samples]
    cond = next(c for c in filt.conditions if isinstance(c, (CollisionCBF, ExponentialCBF)))
    if isinstance(cond, CollisionCBF):
        scalar, vector = cond._rows_floats, cond._rows_vectorized
        generic = ZeroingCBF(alpha=cond.alpha)
        generic.bind(SafetySpec(spec.model, cond.barriers, spec.input_bounds))
        generic_rows = generic.rows
    else:
        scalar, vector, generic_rows = cond._pair_rows_floats, cond._pair_rows, cond._generic_rows
    qps = [filt.build_qp(t, x, u)[0] for t, x, u in samples]
    daqp = make_solver("daqp")
    clarabel = make_solver("qpsolvers:clarabel") if "qpsolvers:clarabel" in available_solver_names() else None
    return {
        "scalar": _mean_us(scalar, ctxs),
        "vectorized": _mean_us(vector, ctxs),
        "generic": _mean_us(generic_rows, ctxs),
        "daqp": _mean_us(lambda qp: daqp.solve(*qp), qps),
        "clarabel": _mean_us(lambda qp: clarabel.solve(*qp), qps[::5], 1) if clarabel is not None else float("nan"),
    }


def native_from_the_start(filt):
    """``filt`` with its fused step's native kernel taken now (a long study run takes it after its first
    ``NATIVE_AFTER_CALLS`` calls), where this tree has one; returns ``filt``."""
    fused = getattr(filt.float_step, "fused", None)
    if hasattr(fused, "go_native"):
        fused.go_native()
    return filt


def cpython_fused(build):
    """``build()`` with the native kernels off (``SAFE_ENVS_NATIVE=0``): the fused step's CPython source."""
    import os

    from safe_envs.native import NATIVE_ENV

    before = os.environ.get(NATIVE_ENV)
    os.environ[NATIVE_ENV] = "0"
    try:
        return build()
    finally:
        if before is None:
            del os.environ[NATIVE_ENV]
        else:
            os.environ[NATIVE_ENV] = before


def _uncached_setup(*row):
    """The study row's (env, policy, roles), built afresh (not the study's per-process cached one)."""
    import json

    from safe_envs.app.studies.intersection import _cached_setup

    return _cached_setup.__wrapped__(json.dumps(list(row), sort_keys=True))


def filter_step_paths(controller: str, samples: list, rounds: int = 7) -> dict:
    """µs of CPU time per ``SafetyFilter.filter`` call on the same states: the default step (the fused
    float step of :mod:`wrappers.fused_float_step`, native where numba is installed), the same fused
    step in CPython (``SAFE_ENVS_NATIVE=0``) and the general path (``compile_step=False``),
    interleaved round by round; medians over rounds."""
    row = ("left_turn", controller, {}, {}, None, {})
    default = native_from_the_start(find_filter(_setup(*row)[0]))
    cpython = find_filter(cpython_fused(lambda: _uncached_setup(*row))[0])
    general = find_filter(_setup("left_turn", controller, {}, {controller: {"compile_step": False}}, None, {})[0])
    times = {"default": [], "cpython": [], "general": []}
    for _ in range(rounds):
        for name, filt in (("default", default), ("cpython", cpython), ("general", general)):
            t0 = time.process_time()
            for t, x, u in samples:
                filt.filter(t, x, u)
            times[name].append(1e6 * (time.process_time() - t0) / len(samples))
    out = {name: float(np.median(v)) for name, v in times.items()}
    fused = default.float_step.fused if default.float_step is not None else None
    out["path"] = ("native" if fused.native is None else "fused") if fused is not None else "float" if default.float_step is not None else "compiled" if default.compiled_step is not None else "general"
    return out


#: the study profiles compared by --against: (config file, controllers of the filter-step comparison)
PROFILES = {"thesis": "configs/intersection.yaml", "author": "configs/intersection-author.yaml"}
COMPARED = ("cbf", "e-cbf", "ff-cbf", "rff-cbf")


def study_options(config: str, overrides: dict | None = None) -> dict:
    """The options the study's ``run`` hands ``simulate`` for the config file ``config`` (its keys
    replaced by ``overrides``). Restated here, not imported from the study: the benchmarks run it in
    workers on older checkouts too (``code_trees.py``)."""
    from safe_envs.config import load_yaml

    cfg = {**load_yaml(config), **(overrides or {})}
    return dict(
        env_overrides=cfg.get("env", {}),
        filter_options=cfg.get("filters", {}),
        stop_on_infeasible=bool(cfg["stop_on_infeasible"]),
        agent=cfg.get("agent"),
        roles={"zero_target": list(cfg.get("qp_zero_target_vehicles", [])), "non_communicating": list(cfg.get("non_communicating_vehicles", []))},
        redraw_on_first_qp_failure=bool(cfg.get("redraw_on_first_qp_failure", False)),
    )


def recorded_filter_calls(config: str, controller: str, trials: int) -> list:
    """Every (t, x, target) the study's ``simulate`` hands ``SafetyFilter.filter`` in ``trials`` left-turn trials
    (the QP roles' targets and first-QP checks included)."""
    from safe_envs.app.studies.intersection import simulate

    options = study_options(config)
    env, _, _ = _setup("left_turn", controller, options["env_overrides"], options["filter_options"], options["agent"], options["roles"])
    filt = find_filter(env)
    calls, original = [], filt.filter

    def recording(t, x, u):
        calls.append((t, np.array(x, dtype=float), np.array(u, dtype=float)))
        return original(t, x, u)

    filt.filter = recording
    try:
        for k in range(trials):
            simulate({"scenario": "left_turn", "cbf": controller, "trial": k, "seed": trial_seed(0, k)}, **options)
    finally:
        del filt.filter
    return calls


def filter_cpu_us(config: str, controller: str, calls: list, native: bool = True) -> float:
    """CPU µs per ``SafetyFilter.filter`` call over ``calls`` on a fresh filter of the study row (run in a
    worker of :mod:`code_trees`, so on that checkout's code); ``native=False``: the fused step's
    CPython source (a filter built with ``SAFE_ENVS_NATIVE=0``, outside the study's cache)."""
    options = study_options(config)
    row = ("left_turn", controller, options["env_overrides"], options["filter_options"], options["agent"], {})
    filt = native_from_the_start(find_filter(_setup(*row)[0])) if native else find_filter(cpython_fused(lambda: _uncached_setup(*row))[0])
    filt.reset_filter(0.0, calls[0][1])
    t0 = time.process_time()
    for t, x, u in calls:
        filt.filter(t, x, u)
    return 1e6 * (time.process_time() - t0) / len(calls)


def trial_cpu_ms(config: str, controller: str, scenario: str, trials: int) -> float:
    """Mean CPU ms of one study trial (``run_one``) over trials 0 … trials − 1 of a row (in a worker), in
    the steady state of a long run (the fused step's native kernel taken from the first call)."""
    from safe_envs.app.studies.intersection import run_one

    options = study_options(config)
    run_one({"scenario": scenario, "cbf": controller, "trial": trials, "seed": trial_seed(0, trials)}, **options)  # builds the row's env
    native_from_the_start(find_filter(_setup(scenario, controller, options["env_overrides"], options["filter_options"], options["agent"], options["roles"])[0]))
    t0 = time.process_time()
    for k in range(trials):
        run_one({"scenario": scenario, "cbf": controller, "trial": k, "seed": trial_seed(0, k)}, **options)
    return 1e3 * (time.process_time() - t0) / trials


def compare_trees(against: str, rounds: int, trials_per_row: int) -> None:
    """This checkout against ``against`` (e.g. main's): the filter step on the same recorded calls and the
    per-trial CPU of every study row, the two workers' runs alternating round by round (medians)."""
    from code_trees import TreeWorker

    root = Path(__file__).resolve().parent.parent
    ours, theirs = TreeWorker(root), TreeWorker(against)
    try:
        print(f"filter step, this code vs {against} (the calls of 2 left-turn study trials; CPU µs per call, median of {rounds} interleaved rounds):")
        for profile, config in PROFILES.items():
            path = str(root / config)
            for controller in COMPARED:
                calls = recorded_filter_calls(path, controller, 2)
                times = {"ours": [], "cpython": [], "theirs": []}
                for _ in range(rounds):
                    times["theirs"].append(theirs.call("intersection:filter_cpu_us", path, controller, calls))
                    times["ours"].append(ours.call("intersection:filter_cpu_us", path, controller, calls))
                    times["cpython"].append(ours.call("intersection:filter_cpu_us", path, controller, calls, False))
                a, c, b = (float(np.median(times[k])) for k in ("ours", "cpython", "theirs"))
                print(
                    f"  {profile:7s} {controller:8s} {len(calls):5d} calls   this {a:7.1f}   this, SAFE_ENVS_NATIVE=0 {c:7.1f}"
                    f"   {against} {b:7.1f}   ratio {b / a:.2f}x",
                    flush=True,
                )
        if trials_per_row <= 0:
            return
        print(f"study trials, CPU ms per trial ({trials_per_row} trials per row, the two checkouts alternating row by row):")
        for profile, config in PROFILES.items():
            path = str(root / config)
            from safe_envs.config import load_yaml

            totals = {"ours": 0.0, "theirs": 0.0}
            for scenario in ("straight", "left_turn"):
                for controller in load_yaml(path)["controllers"]:
                    b = theirs.call("intersection:trial_cpu_ms", path, controller, scenario, trials_per_row)
                    a = ours.call("intersection:trial_cpu_ms", path, controller, scenario, trials_per_row)
                    totals["ours"] += a
                    totals["theirs"] += b
                    print(f"  {profile:7s} {scenario:10s} {controller:8s} this {a:7.1f}   {against} {b:7.1f}   ratio {b / a:.2f}x", flush=True)
            # 1000 trials per row, 6 rows, 2 cores: Σ_rows (ms per trial) × 1000 / 2
            print(f"  {profile:7s} 6000 trials on 2 free cores at these CPU costs: this {totals['ours'] / 2 / 60:.1f} min, {against} {totals['theirs'] / 2 / 60:.1f} min")
    finally:
        ours.close()
        theirs.close()


def study_time(trials_per_row: int, workers: int) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        result = reproduce("intersection", out_dir=out, trials=trials_per_row, workers=workers)
        return time.perf_counter() - start, result.trials


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials-per-row", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--against", help="another checkout (e.g. /work/main): compare the filter step and the study trials with it, then stop")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    if args.against:
        compare_trees(args.against, args.rounds, args.trials_per_row)
        return
    print(f"per study step (left_turn, {args.episodes} trials each), µs:")
    print("  controller  total   nominal  filter  base env  rest | collision rows: scalar  vectorized  generic (ratio) | QP daqp  clarabel")
    for controller in CONTROLLERS:
        c, samples = step_costs(controller, args.episodes)
        r = row_costs(controller, samples)
        print(
            f"  {controller:9s} {c['total']:6.1f}  {c['nominal']:6.1f}  {c['filter']:6.1f}  {c['base_env']:7.1f}  {c['wrapper_rest']:5.1f}"
            f" |  {r['scalar']:20.1f}  {r['vectorized']:9.1f}  {r['generic']:7.1f} ({r['generic'] / r['scalar']:4.1f}x)"
            f" | {r['daqp']:7.1f}  {r['clarabel']:8.1f}"
        )
    print("filter step, default path vs its CPython source (SAFE_ENVS_NATIVE=0) vs general path (same states, CPU µs per call, interleaved):")
    for controller in CONTROLLERS:
        _, samples = step_costs(controller, 2)
        p = filter_step_paths(controller, samples)
        print(
            f"  {controller:9s} {p['path']:8s} {p['default']:7.1f}   CPython {p['cpython']:7.1f}   general {p['general']:7.1f}"
            f"   ratios {p['cpython'] / p['default']:.2f}x, {p['general'] / p['default']:.2f}x"
        )
    if args.trials_per_row == 0:
        return
    one, total = study_time(args.trials_per_row, 1)
    many, _ = study_time(args.trials_per_row, args.workers)
    print(f"study, {total} trials ({args.trials_per_row}/row): 1 process {1e3 * one / total:.1f} ms/trial;"
          f" {args.workers} workers {1e3 * many / total:.1f} ms/trial (parallel speed-up {one / many:.2f}x)")
    print(f"extrapolated to 6000 trials (1000/row) with {args.workers} workers: {6000 * many / total / 60:.1f} min (target ≤ 10 min)")


if __name__ == "__main__":
    main()
