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
  floats; otherwise the faster of ``daqp.solve`` and a persistent ``daqp.Model`` (``update`` +
  ``solve``), both on prebuilt arrays;
* ``interface``: what any filter step owes the ``info["safety"]`` contract with no rows and no
  solve — numpy state and action to floats and back, the solve timer, and the diagnostics dict with
  one entry per row (a lower bound for every implementation of this wrapper);
* ``qpsolvers_clarabel``: ``qpsolvers.solve_qp(..., solver="clarabel")`` on the prebuilt QP — what
  a naive implementation pays for the solve alone;
* ``wrapped_step``: the full filtered env step.

Printed ratios: filter_step / floor (target ≤ 2), qpsolvers_clarabel / filter_step (target ≥ 50),
wrapped_step / env_step. Then the whole filtered env step of the Chapter 3 filters (estimator
update included), compiled against the general path. Run ``python benchmarks/filter_step.py``.
"""

from __future__ import annotations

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
        daqp_args = [(P, q, A, np.concatenate([ub, np.full(len(b), np.inf)]), np.concatenate([lb, b])) for P, q, A, b, lb, ub in qps]
        candidates["daqp_solve"] = (daqp.solve, daqp_args)
        candidates["daqp_model"] = (_persistent_daqp(daqp_args[0]), daqp_args)
    result = {"rows": rows, "variables": int(qps[0][0].shape[0]), **_interleaved(candidates)}
    if rows == 1:
        result["floor"], result["floor_name"] = result["closed_form"], "closed form on floats"
    else:
        result["floor"] = min(result["daqp_solve"], result["daqp_model"])
        result["floor_name"] = "daqp.Model update+solve" if result["daqp_model"] < result["daqp_solve"] else "daqp.solve"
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


def main() -> None:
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
            f"clarabel/filter = {r['qpsolvers_clarabel'] / r['filter_step']:.0f}x, "
            f"wrapped/bare step = {r['wrapped_step'] / r['env_step']:.1f}x"
        )
        floors = f"daqp.solve {r['daqp_solve']:.1f}, daqp.Model update+solve {r['daqp_model']:.1f}; " if "daqp_solve" in r else ""
        print(f"{'':12s} {floors}interface alone (numpy <-> floats, timer, info dict) {r['interface']:.1f}")
    print("(all µs, medians; filter = SafetyFilter.filter() on its compiled step; general = compile_step=False)")
    print("targets: filter/floor <= 2x, clarabel/filter >= 50x")
    print("\nChapter 3 filters, whole filtered env step incl. the estimator update (µs, medians):")
    for name, r in measure_adaptive_steps().items():
        print(f"{name:20s} compiled {r['compiled']:7.1f}   general {r['general']:7.1f}   {r['general'] / r['compiled']:.1f}x")


if __name__ == "__main__":
    main()
