"""Floor benchmark of the QP layer: our solvers against the bare solver calls, in one run.

Two cases, each a fixed set of random instances cycled through in order:

* ``one_row_n2``: n = 2, one CBF-like row plus the box [-1, 1]², diagonal P (the row is active in
  about half of the instances);
* ``three_rows_n5``: n = 5, three rows plus a box, diagonal P (so "auto" goes to daqp).

Every call is timed on its own with ``perf_counter_ns`` after a warm-up, and medians are
reported in µs. The floors are the bare algorithms on prebuilt inputs: :func:`solve_one_row_box`
on Python floats for the closed form and ``daqp.solve`` on prebuilt bound vectors for daqp. The
batched closed form is timed per problem at B = 1e3 and 1e5. Run as ``python benchmarks/qp_floor.py``,
or import :func:`measure_qp_floor` for the numbers as a dict.
"""

from __future__ import annotations

import statistics
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from time import perf_counter_ns

import daqp
import numpy as np
import qpsolvers

if __name__ == "__main__":  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wrappers.qp import make_solver, solve_one_row_box, solve_one_row_box_batch  # noqa: E402

INSTANCES = 200
WARMUP = 100


def _median_us(call: Callable[..., object], instances: Sequence[tuple], count: int) -> float:
    """Median wall time of ``call(*instance)`` in µs over ``count`` timed calls, instances cycled."""
    for i in range(WARMUP):
        call(*instances[i % len(instances)])
    times = []
    for i in range(count):
        args = instances[i % len(instances)]
        start = perf_counter_ns()
        call(*args)
        times.append(perf_counter_ns() - start)
    return statistics.median(times) / 1e3


def _one_row_instances(rng: np.random.Generator) -> list[tuple]:
    """(P, q, A, b, lb, ub) with n = 2: the nominal input -q/d is pushed against a random row."""
    problems = []
    for _ in range(INSTANCES):
        d = rng.uniform(0.5, 2.0, 2)
        x_u = rng.uniform(-1.3, 1.3, 2)
        a = rng.normal(0.0, 1.0, 2)
        # Active when b > a·clip(x_u); capped below max over the box of a·x = |a|₁ to stay feasible.
        b = min(a @ x_u + rng.normal(0.0, 0.5), np.abs(a).sum() - 0.1)
        problems.append((np.diag(d), -d * x_u, a[None, :], np.array([b]), -np.ones(2), np.ones(2)))
    return problems


def _three_row_instances(rng: np.random.Generator) -> list[tuple]:
    """(P, q, A, b, lb, ub) with n = 5, three rows satisfiable at a point of the box [-1, 1]⁵."""
    problems = []
    for _ in range(INSTANCES):
        d = rng.uniform(0.5, 2.0, 5)
        A = rng.normal(0.0, 1.0, (3, 5))
        b = A @ rng.uniform(-0.8, 0.8, 5) - rng.exponential(0.3, 3)
        problems.append((np.diag(d), rng.normal(0.0, 2.0, 5), A, b, -np.ones(5), np.ones(5)))
    return problems


def _as_floats(P, q, A, b, lb, ub) -> tuple:
    d = np.diag(P)
    return (d.tolist(), (-q / d).tolist(), A[0].tolist(), float(b[0]), lb.tolist(), ub.tolist())


def _as_daqp(P, q, A, b, lb, ub) -> tuple:
    return (P, q, A, np.concatenate((ub, np.full(b.shape[0], np.inf))), np.concatenate((lb, b)))


def _qpsolvers_clarabel(P, q, A, b, lb, ub):
    return qpsolvers.solve_qp(P, q, -A, -b, lb=lb, ub=ub, solver="clarabel")


def _measure_case(problems: list[tuple], with_closed_form: bool) -> dict[str, float]:
    auto, ours_daqp, ours_clarabel = make_solver("auto"), make_solver("daqp"), make_solver("clarabel")
    raw_daqp = [_as_daqp(*p) for p in problems]
    result: dict[str, float] = {}
    if with_closed_form:
        closed = make_solver("closed-form")
        result["closed form, bare (floats)"] = _median_us(solve_one_row_box, [_as_floats(*p) for p in problems], 20000)
        result["closed-form solver"] = _median_us(closed.solve, problems, 20000)
    result["auto"] = _median_us(auto.solve, problems, 20000)
    result["daqp (ours)"] = _median_us(ours_daqp.solve, problems, 20000)
    result["daqp.solve (bare)"] = _median_us(daqp.solve, raw_daqp, 20000)
    result["clarabel (ours)"] = _median_us(ours_clarabel.solve, problems, 2000)
    with warnings.catch_warnings():
        # qpsolvers warns on every call that it converts the dense matrices for clarabel.
        warnings.simplefilter("ignore")
        result["qpsolvers.solve_qp clarabel"] = _median_us(_qpsolvers_clarabel, problems, 300)
    return result


def _max_disagreement(problems: list[tuple]) -> float:
    """Largest |x_ours - x_daqp.solve| over the instances, to show the timed calls do the same work."""
    worst = 0.0
    solver = make_solver("auto")
    for problem in problems:
        x_ref = daqp.solve(*_as_daqp(*problem))[0]
        worst = max(worst, float(np.max(np.abs(solver.solve(*problem).x - x_ref))))
    return worst


def _measure_batch(rng: np.random.Generator, batch: int, repeats: int) -> float:
    """Per-problem µs of the batched closed form on B random one-row n = 2 problems."""
    d = rng.uniform(0.5, 2.0, (batch, 2))
    x_u = rng.uniform(-1.3, 1.3, (batch, 2))
    a = rng.normal(0.0, 1.0, (batch, 2))
    b = np.minimum(np.einsum("ij,ij->i", a, x_u) + rng.normal(0.0, 0.5, batch), np.abs(a).sum(axis=1) - 0.1)
    lb, ub = -np.ones(2), np.ones(2)
    solve_one_row_box_batch(d, x_u, a, b, lb, ub)
    times = []
    for _ in range(repeats):
        start = perf_counter_ns()
        solve_one_row_box_batch(d, x_u, a, b, lb, ub)
        times.append(perf_counter_ns() - start)
    return statistics.median(times) / 1e3 / batch


def measure_qp_floor(seed: int = 0) -> dict:
    """Median µs per solve for every variant, per case, plus batch timings and ratios.

    Returns ``{"one_row_n2": {label: µs}, "three_rows_n5": {label: µs},
    "batch_per_problem_us": {B: µs}, "ratios": {label: ratio}, "max_disagreement": {case: err}}``.
    """
    rng = np.random.default_rng(seed)
    one_row = _one_row_instances(rng)
    three_rows = _three_row_instances(rng)
    cases = {"one_row_n2": _measure_case(one_row, True), "three_rows_n5": _measure_case(three_rows, False)}
    batch = {size: _measure_batch(rng, size, repeats) for size, repeats in ((1_000, 200), (100_000, 15))}

    one, three = cases["one_row_n2"], cases["three_rows_n5"]
    ratios = {
        "closed-form solver / bare closed form (n=2)": one["closed-form solver"] / one["closed form, bare (floats)"],
        "auto / bare closed form (n=2)": one["auto"] / one["closed form, bare (floats)"],
        "daqp ours / daqp.solve (n=2)": one["daqp (ours)"] / one["daqp.solve (bare)"],
        "auto / daqp.solve (3 rows)": three["auto"] / three["daqp.solve (bare)"],
        "daqp ours / daqp.solve (3 rows)": three["daqp (ours)"] / three["daqp.solve (bare)"],
        "qpsolvers clarabel / clarabel ours (n=2)": one["qpsolvers.solve_qp clarabel"] / one["clarabel (ours)"],
        "qpsolvers clarabel / clarabel ours (3 rows)": three["qpsolvers.solve_qp clarabel"] / three["clarabel (ours)"],
    }
    agreement = {"one_row_n2": _max_disagreement(one_row), "three_rows_n5": _max_disagreement(three_rows)}
    return {**cases, "batch_per_problem_us": batch, "ratios": ratios, "max_disagreement": agreement}


def _print_report(result: dict) -> None:
    labels = list(result["one_row_n2"])
    print(f"{'median µs per solve':<32}{'1 row, n=2':>14}{'3 rows, n=5':>14}")
    for label in labels:
        three = result["three_rows_n5"].get(label)
        three_text = f"{three:14.2f}" if three is not None else f"{'-':>14}"
        print(f"{label:<32}{result['one_row_n2'][label]:14.2f}{three_text}")
    print()
    for size, per_problem in result["batch_per_problem_us"].items():
        print(f"batched closed form, B = {size:>7,}: {per_problem:.4f} µs per problem")
    print()
    for label, ratio in result["ratios"].items():
        print(f"{label:<46}{ratio:8.2f}x")
    print()
    for case, err in result["max_disagreement"].items():
        print(f"max |x_auto - x_daqp.solve| on {case}: {err:.1e}")


if __name__ == "__main__":
    _print_report(measure_qp_floor())
