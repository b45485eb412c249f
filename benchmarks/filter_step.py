"""Filter-step benchmark: our SafetyFilter against the solver floor and the naive qpsolvers call.

All figures come from one run on the same states. Two cases on ``ShootTheGap-v0``:

* ``clf_cbf_qp`` — the thesis's CLF-CBF-QP (3.60) with the purely robust "blr" treatment of θ:
  5 decision variables (u, δ₀, δ₁, δ₂), 3 rows + bounds → DAQP;
* ``one_row`` — one obstacle, the standard CBF (2.4) with known θ: 2 variables, 1 row + box →
  the exact closed form.

For each case, on states recorded along a closed-loop run, we time (µs; every candidate is timed
once per round, in turn, and each figure is the median over rounds of its per-call median):

* ``env_step``: the bare env step (no filter);
* ``filter_step``: ``SafetyFilter.filter(t, x, u_nom)`` — building every row from the spec,
  solving, fallback logic and diagnostics (what the wrapper adds to an env step), on its default
  compiled step (:mod:`wrappers.compiled_step`);
* ``general_step``: the same with ``compile_step=False`` (rows built with numpy, any solver);
* ``our_solve``: our solver object on the prebuilt QP (with input validation);
* ``floor``: the bare solver on the prebuilt QP — for one row the pure-Python closed form on
  floats; otherwise the fastest of ``daqp.solve``, a persistent ``daqp.Model`` (``update`` +
  ``solve``) and the same update + solve through DAQP's C API from one numba call (where numba and
  daqp 0.11.0 allow it: :func:`_c_path_daqp`), all on prebuilt arrays. Since the compiled steps
  solve through the C API themselves, the floor is that path's cost, not ``daqp.Model``'s Python
  layer (the ``Model`` column shows it);
* ``interface``: what any filter step owes the ``info["safety"]`` contract with no rows and no
  solve — numpy state and action to floats and back, the solve timer, and the diagnostics dict with
  one entry per row (a lower bound for every implementation of this wrapper);
* ``qpsolvers_clarabel``: ``qpsolvers.solve_qp(..., solver="clarabel")`` on the prebuilt QP — what
  a naive implementation pays for the solve alone;
* ``wrapped_step``: the full filtered env step.

Printed ratios: filter_step / (floor + interface) (target ≤ 1.5, issue 17's decision, which
replaces the old filter_step / floor ≤ 2), qpsolvers_clarabel / filter_step (target ≥ 50),
wrapped_step / env_step. Then the whole filtered env step of the Chapter 3 filters (estimator
update included), compiled against the general path.

Last, **every compiled filter** (:func:`measure_every_compiled`): each (env, filter) pair whose
default single-env step is compiled (the table of :mod:`safe_envs.app.filter_paths`), on states of
a closed-loop run with random nominal inputs, keeping the states whose QP the compiled step
certifies (the others go to the general path and its fallback, which is not what is measured).
Per pair, interleaved in one run: the filter step, its solver floor on the same QPs (as above; for
no rows the clipped nominal on floats), the interface alone for its number of rows, and the
general path; the check is filter / (floor + interface) ≤ 1.5. The last column says which step
ran (``native``: the numba kernels of :class:`wrappers.compiled_step.NativeStep`, by the default
rule; ``cpython``: the generated Python source) and, for a DAQP step, the kernel's float operations
and the filter step with the kernel forced on over forced off, in the same rounds (what the rule's
threshold is read from). A pair with no certified state (TAY:
every QP of its run is infeasible) is measured as whole filtered env steps instead, compiled (the
uncertified QP handed to the general path's fallback) against ``compile_step=False``
(:func:`measure_uncertified_steps`).
Run ``python benchmarks/filter_step.py`` (``--every`` for only the last part; ``--every --env
HighwayMerge-v0 --filter cbf`` for only the named pairs, each flag repeatable).
"""

from __future__ import annotations

import copy
import math
import os
import resource
import statistics
import sys
from pathlib import Path
from time import perf_counter, perf_counter_ns

import daqp
import gymnasium as gym
import numpy as np
import qpsolvers

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: E402,F401
from wrappers import make_filter  # noqa: E402
from wrappers.qp import solve_one_row_box  # noqa: E402

STATES = 300
ROUNDS = 9


def _median_us(fn, args_list) -> float:
    """Median µs per call over one pass of ``args_list`` (after a short warm-up)."""
    times = []
    for args in args_list:
        start = perf_counter_ns()
        fn(*args)
        times.append(perf_counter_ns() - start)
    return statistics.median(times) / 1e3


def _interleaved(candidates: dict) -> dict:
    """{name: median µs}: every round times every candidate once, in turn, and the result is the
    median over rounds — so a slow spell of this noisy VM hits all candidates alike, not one ratio side."""
    for fn, args_list in candidates.values():
        for args in args_list[:50]:
            fn(*args)
    rounds = {name: [] for name in candidates}
    for _ in range(ROUNDS):
        for name, (fn, args_list) in candidates.items():
            rounds[name].append(_median_us(fn, args_list))
    return {name: statistics.median(values) for name, values in rounds.items()}


def _persistent_daqp(first):
    """update + solve of one daqp.Model set up on the first QP (P and the box never change here)."""
    model = daqp.Model()
    model.setup(*first)

    def solve(H, f, A, bupper, blower):
        model.update(f=f, A=A, blower=blower)
        return model.solve()

    return solve


def _c_path_daqp(first):
    """The same update + solve through DAQP's C API (``wrappers.qp.daqp_native``), the fastest call of
    the solver from Python we have: one numba call copies the QP's q, A and lower bounds into the
    workspace's bound arrays and runs ``daqp_update_ldp`` + ``daqp_solve``, ``daqp.Model.update(f=, A=,
    blower=)``'s calls. None where the C path is unavailable (numba missing, another daqp)."""
    from wrappers.qp import daqp_native

    if daqp_native.unavailable() is not None:
        return None
    from numba import njit

    from wrappers.qp import _daqp_kernels

    H, f, A, bupper, blower = (np.array(a, dtype=float, order="C") for a in first)
    state = daqp_native.DaqpState(H.shape[0], A.shape[0])
    state.run(daqp_native.SETUP, H, f, A, bupper, blower)
    run_bound = _daqp_kernels.run_bound

    @njit(cache=False)
    def copy_and_solve(s, sense0, f_bound, A_bound, blower_bound, f, A, blower, mask):
        f_bound[:] = f
        A_bound[:, :] = A
        blower_bound[:] = blower
        return run_bound(s, sense0, 1, mask)

    def solve(H_, f_, A_, bupper_, blower_):
        return copy_and_solve(state.state, state.sense0, f, A, blower, f_, A_, blower_, daqp_native.UPDATE_F_A_BLOWER)

    solve(*first)
    return solve


def _interface(rows: int):
    labels = [f"row{r}" for r in range(rows)]

    def step(t, x, u_nominal):
        x, u_nominal = np.asarray(x, dtype=float), np.asarray(u_nominal, dtype=float)
        xs, un = x.tolist(), u_nominal.tolist()
        start = perf_counter()
        solve_time = perf_counter() - start
        u = np.array(un)
        conditions = {label: {"value": xs[0], "residual": 0.0, "slack": None} for label in labels}
        return u, {
            "u_nominal": u_nominal.copy(),
            "u_safe": u.copy(),
            "intervened": False,
            "status": "optimal",
            "fallback": None,
            "solve_time_s": solve_time,
            "conditions": conditions,
        }

    return step


def _case(filter_name: str, options: dict, env_kwargs: dict) -> dict:
    env = make_filter(gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True, **env_kwargs), filter_name, **options)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    samples = []
    for _ in range(STATES):
        u_nom = rng.uniform(-2.5, 2.5, 2)
        samples.append((base.t, base.state, u_nom))
        env.step(u_nom)
    assert env.compiled_step is not None, "the benchmark measures the default, compiled step"
    general = make_filter(
        gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True, **env_kwargs), filter_name, compile_step=False, **options
    )
    general.reset(seed=0)
    qps = [env.build_qp(t, x, u)[0] for t, x, u in samples]
    rows = int(qps[0][2].shape[0])
    bare = gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True, **env_kwargs).unwrapped
    bare.reset(seed=0)
    env.reset(seed=0)
    u0 = np.zeros(2)
    candidates = {
        "filter_step": (env.filter, samples),
        "general_step": (general.filter, samples),
        "our_solve": (env.solver.solve, qps),
        "interface": (_interface(rows), samples),
        "qpsolvers_clarabel": (
            lambda *a: qpsolvers.solve_qp(*a, solver="clarabel"),
            [(P, q, -A, -b, None, None, lb, ub) for P, q, A, b, lb, ub in qps],
        ),
        "env_step": (lambda: bare.step(u0), [()] * STATES),
        "wrapped_step": (lambda: env.step(u0), [()] * STATES),
    }
    if rows == 1:
        floats = [(np.diag(P).tolist(), (-q / np.diag(P)).tolist(), A[0].tolist(), float(b[0]), lb.tolist(), ub.tolist()) for P, q, A, b, lb, ub in qps]
        candidates["closed_form"] = (solve_one_row_box, floats)
    else:
        candidates.update(_floor(qps, False)[1])
    result = {"rows": rows, "variables": int(qps[0][0].shape[0]), **_interleaved(candidates)}
    if rows == 1:
        result["floor"], result["floor_name"] = result["closed_form"], "closed form on floats"
    else:
        fastest = min(FLOOR_NAMES.keys() & result.keys(), key=result.__getitem__)
        result["floor"], result["floor_name"] = result[fastest], FLOOR_NAMES[fastest]
    return result


def measure_filter_step() -> dict:
    return {
        "clf_cbf_qp": _case("blr", {}, {"dt": 1e-4, "horizon": 100.0}),
        "one_row": _case(
            "cbf",
            {"constraints": ["obstacle_1"], "relaxation": None, "clf": None, "nominal_theta": [-1.0, 1.0]},
            {"dt": 1e-4, "horizon": 100.0},
        ),
    }


ADAPTIVE_FILTERS = ("robust-adaptive-cbf", "bla", "pro", "lop", "lsm")


def measure_adaptive_steps(steps: int = 300) -> dict:
    """Full filtered env steps (estimator update included) of the Chapter 3 filters, compiled vs general."""
    u0 = np.zeros(2)
    candidates = {}
    for name in ADAPTIVE_FILTERS:
        for compiled in (True, False):
            env = make_filter(gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True), name, compile_step=compiled)
            env.reset(seed=0)
            candidates[(name, "compiled" if compiled else "general")] = (lambda env=env: env.step(u0), [()] * steps)
    medians = _interleaved(candidates)
    return {name: {kind: medians[(name, kind)] for kind in ("compiled", "general")} for name in ADAPTIVE_FILTERS}


RATIO_TARGET = 1.5
EVERY_STATES = 200


def _nominal_sampler(bounds, rng):
    """Uniform nominal inputs over 1.2 × the input box (±1 where a bound is infinite): some outside 𝒰."""
    lo = np.where(np.isfinite(bounds.lower), bounds.lower, -1.0)
    hi = np.where(np.isfinite(bounds.upper), bounds.upper, 1.0)
    mid, half = 0.5 * (lo + hi), 0.6 * (hi - lo)
    return lambda: rng.uniform(mid - half, mid + half)


def _certified_samples(env, states: int) -> list[tuple]:
    """(t, x, u_nom) along a closed-loop run (reset on termination) whose QP the compiled step certifies."""
    rng = np.random.default_rng(0)
    sample = _nominal_sampler(env.unwrapped.safety_spec.input_bounds, rng)
    env.reset(seed=0)
    recorded = []
    for _ in range(states):
        u_nom = sample()
        recorded.append((env.target.t, env.target.state.copy(), u_nom))
        if any(env.step(env.actions.to_action(u_nom))[2:4]):
            env.reset(seed=len(recorded))
    return [s for s in recorded if isinstance(env.compiled_step.step(s[0], s[1], s[2]), tuple)]


FLOOR_NAMES = {"daqp_c": "DAQP C API", "daqp_model": "daqp.Model update+solve", "daqp_solve": "daqp.solve"}
"""The DAQP floor's candidates: the fastest of them on the same QPs is the floor."""


def _floor(qps: list[tuple], one_row_closed_form: bool) -> tuple:
    """(name, candidates) of the bare solver on the prebuilt QPs (as in :func:`_case`)."""
    rows = int(qps[0][2].shape[0])
    if rows == 0:
        clip = lambda x_u, lo, hi: [min(max(v, a), b) for v, a, b in zip(x_u, lo, hi)]  # noqa: E731
        return "clip on floats", {"floor": (clip, [((-q / np.diag(P)).tolist(), lb.tolist(), ub.tolist()) for P, q, A, b, lb, ub in qps])}
    if rows == 1 and one_row_closed_form:
        floats = [(np.diag(P).tolist(), (-q / np.diag(P)).tolist(), A[0].tolist(), float(b[0]), lb.tolist(), ub.tolist()) for P, q, A, b, lb, ub in qps]
        return "closed form on floats", {"floor": (solve_one_row_box, floats)}
    daqp_args = [(P, q, A, np.concatenate([ub, np.full(len(b), np.inf)]), np.concatenate([lb, b])) for P, q, A, b, lb, ub in qps]
    candidates = {"daqp_solve": (daqp.solve, daqp_args), "daqp_model": (_persistent_daqp(daqp_args[0]), daqp_args)}
    c_path = _c_path_daqp(daqp_args[0])
    if c_path is not None:
        candidates["daqp_c"] = (c_path, daqp_args)
    return "daqp", candidates


def _forced_steps(env, samples: list[tuple], row: dict) -> dict:
    """For a DAQP step: the same filter with its native kernel forced on and forced off (copies with the
    same estimator and condition states), the measurement behind the default rule
    (``wrappers.compiled_step.NATIVE_MIN_OPERATIONS``); records the kernel's operation count in ``row``."""
    if env.compiled_step.section is None:
        return {}
    forced = {}
    for kind, native in (("forced_native", True), ("forced_cpython", False)):
        copied = copy.deepcopy(env)
        copied.compiled_step.use_native(native)
        if native and copied.compiled_step.native is None:
            row["native_reason"] = copied.compiled_step.native_reason
            return {}
        if native:
            row["operations"] = copied.compiled_step.native.operations
        forced[kind] = (copied.filter, samples)
    return forced


def measure_every_compiled(states: int = EVERY_STATES, envs: tuple[str, ...] = (), filters: tuple[str, ...] = ()) -> list[dict]:
    """filter / (floor + interface) for every (env, filter) pair whose default step is compiled
    (only the named envs / filters when ``envs`` / ``filters`` are given)."""
    from safe_envs.app.filter_paths import gym_paths

    out = []
    for pair in gym_paths():
        if pair.path != "compiled" or (envs and pair.env not in envs) or (filters and pair.filter not in filters):
            continue
        env_id = f"safe_envs/{pair.env}"
        env = make_filter(gym.make(env_id, disable_env_checker=True), pair.filter)
        samples = _certified_samples(env, states)
        row = {"env": pair.env, "filter": pair.filter, "certified": len(samples), "states": states}
        if not samples:
            out.append(row)
            continue
        general = copy.deepcopy(env)  # same estimator and condition states (I_L, γ, θ̂) as the compiled filter
        general.compiled_step = None
        qps = [env.build_qp(t, x, u)[0] for t, x, u in samples]
        rows = int(qps[0][2].shape[0])
        floor_name, floor = _floor(qps, env.plan.qp.solver != "daqp")
        candidates = {"filter": (env.filter, samples), "interface": (_interface(rows), samples), "general": (general.filter, samples), **floor}
        row["step"] = "native" if env.compiled_step.native is not None else "cpython"
        candidates.update(_forced_steps(env, samples, row))
        medians = _interleaved(candidates)
        if "forced_native" in medians:
            row["native_over_cpython"] = medians["forced_native"] / medians["forced_cpython"]
        floor_us = min(medians[k] for k in floor)
        if floor_name == "daqp":
            floor_name = FLOOR_NAMES[min(floor, key=medians.__getitem__)]
            row["daqp_model_us"] = medians["daqp_model"]
        row.update(
            variables=int(qps[0][0].shape[0]), rows=rows, floor_name=floor_name, filter_us=medians["filter"], floor_us=floor_us,
            interface_us=medians["interface"], general_us=medians["general"],
            ratio=medians["filter"] / (floor_us + medians["interface"]),
        )
        out.append(row)
    return out


def measure_uncertified_steps(steps: int = 300, envs: tuple[str, ...] = (), filters: tuple[str, ...] = ()) -> dict:
    """Whole filtered env steps of the filters whose compiled step certifies no state of the run (TAY:
    its aCBF rows are infeasible there), compiled (the uncertified QP handed to the general path's
    fallback) against ``compile_step=False``: from ``reset(seed=0)`` with zero nominal input."""
    from safe_envs.app.filter_paths import gym_paths

    candidates = {}
    for pair in gym_paths():
        if pair.path != "compiled" or (envs and pair.env not in envs) or (filters and pair.filter not in filters):
            continue
        env = make_filter(gym.make(f"safe_envs/{pair.env}", disable_env_checker=True), pair.filter)
        if _certified_samples(env, EVERY_STATES):
            continue
        u0 = np.zeros(env.unwrapped.safety_spec.model.control_dim)
        for compiled in (True, False):
            filtered = make_filter(gym.make(f"safe_envs/{pair.env}", disable_env_checker=True), pair.filter, compile_step=compiled)
            filtered.reset(seed=0)
            candidates[(pair.env, pair.filter, compiled)] = (lambda f=filtered, u=u0: f.step(u), [()] * steps)
    medians = _interleaved(candidates)
    return {(e, f): {"compiled": medians[(e, f, True)], "general": medians[(e, f, False)]} for e, f, c in candidates if c}


def print_every_compiled(envs: tuple[str, ...] = (), filters: tuple[str, ...] = ()) -> None:
    start = resource.getrusage(resource.RUSAGE_SELF)
    wall = perf_counter()
    results = measure_every_compiled(envs=envs, filters=filters)
    print(f"\nEvery compiled filter (µs, medians over {ROUNDS} interleaved rounds of the certified states of {EVERY_STATES}):")
    print(
        f"{'env':30s} {'filter':20s} {'vars':>4s} {'rows':>4s} {'cert.':>5s} {'filter':>7s} {'floor':>6s} {'Model':>6s} {'iface':>6s} {'general':>8s}  "
        "filter/(floor+iface); step (kernel float ops, forced native / forced CPython)"
    )
    met = 0
    for r in results:
        if "ratio" not in r:
            print(f"{r['env']:30s} {r['filter']:20s} no certified state among {r['states']}: every step takes the general path")
            continue
        ok = r["ratio"] <= RATIO_TARGET
        met += ok
        print(
            f"{r['env']:30s} {r['filter']:20s} {r['variables']:4d} {r['rows']:4d} {r['certified']:5d} {r['filter_us']:7.1f} {r['floor_us']:6.1f} "
            f"{r.get('daqp_model_us', math.nan):6.1f} {r['interface_us']:6.1f} {r['general_us']:8.1f}  {r['ratio']:.2f}x {'ok' if ok else 'NOT MET'} ({r['floor_name']}); {_step_note(r)}"
        )
    measured = sum("ratio" in r for r in results)
    print(f"target filter/(floor+interface) <= {RATIO_TARGET}x: met by {met} of {measured} measured pairs")
    print("\nFilters with no certified state, whole filtered env step (µs, medians; 300 steps from reset(seed=0), zero nominal):")
    for (env_name, name), r in measure_uncertified_steps(envs=envs, filters=filters).items():
        print(f"{env_name:30s} {name:20s} compiled {r['compiled']:7.1f}   compile_step=False {r['general']:7.1f}   {r['compiled'] / r['general']:.2f}x")
    end = resource.getrusage(resource.RUSAGE_SELF)
    cpu = end.ru_utime - start.ru_utime + end.ru_stime - start.ru_stime
    print(f"wall {perf_counter() - wall:.1f} s, CPU {cpu:.1f} s, load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def _step_note(r: dict) -> str:
    """Which step ran (native kernel or CPython source) and, for a DAQP step, what forcing it measured."""
    if "native_over_cpython" in r:
        return f"{r['step']} ({r['operations']} ops, {r['native_over_cpython']:.2f}x)"
    if "native_reason" in r:
        return f"{r['step']} (no kernel: {r['native_reason']})"
    return f"{r['step']} (closed form or no rows: no kernel)"


def _selected(flag: str) -> tuple[str, ...]:
    """The values of every ``flag VALUE`` pair on the command line (``--env HighwayMerge-v0 --filter cbf``)."""
    args = sys.argv[1:]
    return tuple(args[i + 1] for i, a in enumerate(args[:-1]) if a == flag)


def main() -> None:
    if "--every" in sys.argv[1:]:
        print_every_compiled(_selected("--env"), _selected("--filter"))
        return
    results = measure_filter_step()
    print(
        f"{'case':12s} {'vars':>4s} {'rows':>4s} {'env step':>9s} {'filter':>7s} {'general':>8s} {'our solve':>9s} "
        f"{'floor':>6s} {'qpsolvers-clarabel':>18s}   ratios"
    )
    for name, r in results.items():
        print(
            f"{name:12s} {r['variables']:4d} {r['rows']:4d} {r['env_step']:9.1f} {r['filter_step']:7.1f} {r['general_step']:8.1f} "
            f"{r['our_solve']:9.1f} {r['floor']:6.1f} {r['qpsolvers_clarabel']:18.1f}   "
            f"filter/floor = {r['filter_step'] / r['floor']:.1f}x ({r['floor_name']}), "
            f"filter/(floor+interface) = {r['filter_step'] / (r['floor'] + r['interface']):.2f}x, "
            f"clarabel/filter = {r['qpsolvers_clarabel'] / r['filter_step']:.0f}x, "
            f"wrapped/bare step = {r['wrapped_step'] / r['env_step']:.1f}x"
        )
        floors = "".join(f"{name} {r[key]:.1f}, " for key, name in FLOOR_NAMES.items() if key in r)
        print(f"{'':12s} {floors}interface alone (numpy <-> floats, timer, info dict) {r['interface']:.1f}")
    print("(all µs, medians; filter = SafetyFilter.filter() on its compiled step; general = compile_step=False)")
    print(f"targets: filter/(floor+interface) <= {RATIO_TARGET}x, clarabel/filter >= 50x")
    print("\nChapter 3 filters, whole filtered env step incl. the estimator update (µs, medians):")
    for name, r in measure_adaptive_steps().items():
        print(f"{name:20s} compiled {r['compiled']:7.1f}   general {r['general']:7.1f}   {r['general'] / r['compiled']:.1f}x")
    print_every_compiled()


if __name__ == "__main__":
    main()
