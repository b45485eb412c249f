"""Tests of the QP layer (wrappers.qp) against exact and high-accuracy references.

References: quadprog (Goldfarb-Idnani, exact for strictly convex QPs; it raises ValueError when
the constraints are inconsistent) and native clarabel at tight tolerances. All problems are
random from seeded generators; feasible ones are built around a known feasible point, infeasible
ones carry a margin well above every solver's tolerance. No timing assertions here.
"""

from __future__ import annotations

import numpy as np
import pytest
import quadprog

from wrappers.qp import (
    ClosedFormNotApplicable,
    DaqpSolver,
    QPSolution,
    UnknownSolverError,
    available_solver_names,
    make_solver,
    solve_one_row_box,
    solve_one_row_box_batch,
)
from wrappers.qp import closed_form
from wrappers.qp.closed_form import PURE_PYTHON_MAX_N

TIGHT_CLARABEL = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9, "max_iter": 400}


# ---------------------------------------------------------------------------------------------
# references and random problems


def quadprog_reference(P, q, A, b, lb, ub):
    """Exact minimizer via quadprog, or None when quadprog finds the constraints inconsistent."""
    n = q.shape[0]
    eye = np.eye(n)
    # quadprog calls a pair x_i ≥ c, -x_i ≥ -c "inconsistent", so fixed variables are equalities.
    fixed = lb == ub
    has_lb = np.isfinite(lb) & ~fixed
    has_ub = np.isfinite(ub) & ~fixed
    C = np.hstack((eye[:, fixed], A.T, eye[:, has_lb], -eye[:, has_ub]))
    rhs = np.concatenate((lb[fixed], b, lb[has_lb], -ub[has_ub]))
    if C.shape[1] == 0:
        return np.linalg.solve(P, -q)
    try:
        return quadprog.solve_qp(P, -q, C, rhs, int(fixed.sum()))[0]
    except ValueError:
        return None


def exact_reference(P, q, A, b, lb, ub):
    """quadprog's minimizer of a problem known to be feasible; tight clarabel where quadprog's
    dual active set breaks down (it can call a degenerate feasible problem inconsistent)."""
    x = quadprog_reference(P, q, A, b, lb, ub)
    if x is None:
        sol = make_solver("clarabel", **TIGHT_CLARABEL).solve(P, q, A, b, lb, ub)
        assert sol.status == "optimal", sol
        x = sol.x
    return x


def random_box(rng, n, finite_prob=0.8):
    lb = rng.uniform(-3.0, 0.5, n)
    ub = lb + rng.uniform(0.05, 4.0, n)
    fixed = rng.random(n) < 0.03
    ub[fixed] = lb[fixed]
    lb[rng.random(n) > finite_prob] = -np.inf
    ub[rng.random(n) > finite_prob] = np.inf
    return lb, ub


def point_in_box(rng, lb, ub):
    n = lb.shape[0]
    x = rng.normal(0.0, 2.0, n)
    both = np.isfinite(lb) & np.isfinite(ub)
    x[both] = rng.uniform(lb[both], ub[both])
    only_lb = np.isfinite(lb) & ~np.isfinite(ub)
    x[only_lb] = lb[only_lb] + rng.exponential(1.0, only_lb.sum())
    only_ub = ~np.isfinite(lb) & np.isfinite(ub)
    x[only_ub] = ub[only_ub] - rng.exponential(1.0, only_ub.sum())
    return x


def random_row(rng, n):
    a = rng.normal(0.0, 1.0, n)
    a[rng.random(n) < 0.15] = 0.0
    return a


def one_row_problem(rng, n):
    """Feasible: min ½xᵀdiag(d)x + qᵀx s.t. aᵀx ≥ b, lb ≤ x ≤ ub, often with the row active."""
    d = rng.uniform(0.1, 10.0, n)
    q = rng.normal(0.0, 3.0, n)
    lb, ub = random_box(rng, n)
    a = random_row(rng, n)
    slack = 0.0 if rng.random() < 0.3 else rng.exponential(1.0)
    b = a @ point_in_box(rng, lb, ub) - slack
    return np.diag(d), q, a[None, :], np.array([b]), lb, ub


def far_bounds_finite_box(rng, a):
    """A box on which aᵀx is bounded above: the bound each sign of a pushes toward is finite."""
    lb, ub = random_box(rng, a.shape[0])
    lb[(a < 0) & ~np.isfinite(lb)] = -rng.uniform(0.5, 3.0)
    ub[(a > 0) & ~np.isfinite(ub)] = rng.uniform(0.5, 3.0)
    lb = np.minimum(lb, ub)
    return lb, ub


def box_max(a, lb, ub):
    up, down = a > 0, a < 0
    return float((a[up] * ub[up]).sum() + (a[down] * lb[down]).sum())


def one_row_infeasible_problem(rng, n):
    """The row demands more than the box can deliver, by a clear margin."""
    d = rng.uniform(0.1, 10.0, n)
    q = rng.normal(0.0, 3.0, n)
    a = random_row(rng, n)
    lb, ub = far_bounds_finite_box(rng, a)
    b = box_max(a, lb, ub) + rng.uniform(0.05, 2.0)
    return np.diag(d), q, a[None, :], np.array([b]), lb, ub


def random_spd(rng, n):
    if rng.random() < 0.3:
        return np.diag(rng.uniform(0.1, 10.0, n))
    L = rng.normal(0.0, 1.0, (n, n))
    return L @ L.T + 0.1 * np.eye(n)


def multi_row_problem(rng, n, k):
    """Feasible by construction: b = A x_f − slack at a point x_f of the box; few rows tight at x_f."""
    P = random_spd(rng, n)
    q = rng.normal(0.0, 3.0, n)
    lb, ub = random_box(rng, n)
    x_f = point_in_box(rng, lb, ub)
    A = rng.normal(0.0, 1.0, (k, n))
    A[rng.random((k, n)) < 0.3] = 0.0
    slack = rng.exponential(1.0, k)
    tight = rng.permutation(k)[: min(k, max(n - 1, 0))]
    slack[tight[rng.random(tight.shape[0]) < 0.5]] = 0.0
    return P, q, A, A @ x_f - slack, lb, ub


def multi_row_infeasible_problem(rng, n, k):
    """Either two rows that contradict each other or one row the box cannot meet, plus random rows."""
    P, q, A, b, lb, ub = multi_row_problem(rng, n, max(k - 2, 0))
    a = rng.normal(0.0, 1.0, n)
    margin = rng.uniform(0.1, 2.0)
    if rng.random() < 0.5:
        level = rng.normal(0.0, 2.0)
        extra_A = np.stack((a, -a))
        extra_b = np.array([level + margin, -level])
    else:
        lb, ub = far_bounds_finite_box(rng, a)
        extra_A = a[None, :]
        extra_b = np.array([box_max(a, lb, ub) + margin])
    A = np.vstack((A, extra_A))
    b = np.concatenate((b, extra_b))
    order = rng.permutation(A.shape[0])
    return P, q, A[order], b[order], lb, ub


def assert_close(x, ref, tol, what):
    err = float(np.max(np.abs(x - ref)) / (1.0 + np.max(np.abs(ref))))
    assert err <= tol, f"{what}: relative error {err:.2e} > {tol:.0e}\nx   = {x}\nref = {ref}"


# ---------------------------------------------------------------------------------------------
# closed form


def test_closed_form_matches_quadprog_on_thousands_of_feasible_problems():
    rng = np.random.default_rng(1)
    solver = make_solver("closed-form")
    active = 0
    for i in range(3000):
        P, q, A, b, lb, ub = one_row_problem(rng, int(rng.integers(1, 7)))
        sol = solver.solve(P, q, A, b, lb, ub)
        ref = exact_reference(P, q, A, b, lb, ub)
        assert sol.status == "optimal", (i, sol)
        assert sol.solver == "closed-form"
        assert_close(sol.x, ref, 1e-9, f"problem {i}")
        active += abs(A[0] @ sol.x - b[0]) < 1e-9
    assert active > 500  # the row is binding in a good share of the problems


def test_closed_form_matches_tight_clarabel():
    rng = np.random.default_rng(2)
    solver = make_solver("closed-form")
    reference = make_solver("clarabel", **TIGHT_CLARABEL)
    for i in range(300):
        P, q, A, b, lb, ub = one_row_problem(rng, int(rng.integers(1, 7)))
        ref = reference.solve(P, q, A, b, lb, ub)
        assert ref.status == "optimal", (i, ref)
        assert_close(solver.solve(P, q, A, b, lb, ub).x, ref.x, 1e-6, f"problem {i}")


def test_closed_form_numpy_path_for_large_n_matches_quadprog():
    rng = np.random.default_rng(3)
    solver = make_solver("closed-form")
    for i in range(200):
        n = int(rng.integers(PURE_PYTHON_MAX_N + 1, 40))
        P, q, A, b, lb, ub = one_row_problem(rng, n)
        sol = solver.solve(P, q, A, b, lb, ub)
        assert sol.status == "optimal", (i, sol)
        assert_close(sol.x, exact_reference(P, q, A, b, lb, ub), 1e-9, f"problem {i}")
        P, q, A, b, lb, ub = one_row_infeasible_problem(rng, n)
        assert solver.solve(P, q, A, b, lb, ub).status == "infeasible"


def test_closed_form_zero_rows_is_the_clip():
    rng = np.random.default_rng(4)
    solver = make_solver("closed-form")
    for n in (1, 3, 30):
        d = rng.uniform(0.5, 2.0, n)
        q = rng.normal(0.0, 3.0, n)
        lb, ub = random_box(rng, n)
        for A, b in ((None, None), (np.zeros((0, n)), np.zeros(0))):
            sol = solver.solve(np.diag(d), q, A, b, lb, ub)
            assert sol.status == "optimal"
            np.testing.assert_array_equal(sol.x, np.clip(-q / d, lb, ub))


def test_half_space_projection_then_clip_is_wrong_and_closed_form_is_right():
    # min ½|x|² s.t. x1 + x2 ≥ 1, x1 ≤ 0.2. Projecting 0 onto the half-space gives (0.5, 0.5);
    # clipping then gives (0.2, 0.5), which violates the row (0.7 < 1). The true minimizer puts
    # x1 on its bound and lets x2 take up the rest: (0.2, 0.8).
    P, q = np.eye(2), np.zeros(2)
    A, b = np.array([[1.0, 1.0]]), np.array([1.0])
    lb, ub = np.array([-np.inf, -np.inf]), np.array([0.2, np.inf])

    a = A[0]
    shortcut = np.clip(-q + max(0.0, b[0] - a @ -q) / (a @ a) * a, lb, ub)
    assert a @ shortcut < b[0] - 0.2

    for name in ("closed-form", "auto", "daqp", "clarabel"):
        sol = make_solver(name).solve(P, q, A, b, lb, ub)
        assert sol.status == "optimal"
        np.testing.assert_allclose(sol.x, [0.2, 0.8], atol=1e-7)
    assert solve_one_row_box([1.0, 1.0], [0.0, 0.0], [1.0, 1.0], 1.0, [-np.inf, -np.inf], [0.2, np.inf]) == [0.2, 0.8]


def test_closed_form_infeasible_problems():
    rng = np.random.default_rng(5)
    solver = make_solver("closed-form")
    for i in range(2000):
        P, q, A, b, lb, ub = one_row_infeasible_problem(rng, int(rng.integers(1, 7)))
        sol = solver.solve(P, q, A, b, lb, ub)
        assert sol.status == "infeasible" and sol.x is None, (i, sol)
        assert quadprog_reference(P, q, A, b, lb, ub) is None


def test_closed_form_row_met_only_at_the_box_corner():
    # max over the box [-1, 1]² of x1 + x2 is 2: b = 2 leaves only the corner (1, 1), b a hair
    # above 2 (within the relative tolerance) still counts as met there, and b = 2 + 1e-6 does not.
    solver = make_solver("closed-form")
    A = np.array([[1.0, 1.0]])
    for b, status in ((2.0, "optimal"), (2.0 + 1e-14, "optimal"), (2.0 + 1e-6, "infeasible")):
        sol = solver.solve(np.eye(2), np.zeros(2), A, np.array([b]), -np.ones(2), np.ones(2))
        assert sol.status == status, (b, sol)
        if status == "optimal":
            np.testing.assert_array_equal(sol.x, [1.0, 1.0])
        x, feasible = solve_one_row_box_batch(np.ones((1, 2)), np.zeros((1, 2)), A, np.array([b]), -np.ones(2), np.ones(2))
        assert feasible[0] == (status == "optimal")


def test_closed_form_rejects_what_it_cannot_solve():
    solver = make_solver("closed-form")
    with pytest.raises(ClosedFormNotApplicable, match="at most one constraint row"):
        solver.solve(np.eye(2), np.zeros(2), np.ones((2, 2)), np.zeros(2), None, None)
    with pytest.raises(ValueError, match="diagonal P"):
        solver.solve(np.array([[2.0, 0.5], [0.5, 1.0]]), np.zeros(2), np.ones((1, 2)), np.zeros(1), None, None)
    with pytest.raises(ValueError, match="diagonal P"):
        solver.solve(np.full((20, 20), 0.1) + np.eye(20), np.zeros(20), None, None, None, None)
    sol = solver.solve(np.diag([1.0, -1.0]), np.zeros(2), None, None, None, None)
    assert sol.status == "error" and "positive definite" in sol.message


# ---------------------------------------------------------------------------------------------
# batched closed form


def scalar_solution(d, x_u, a, b, lb, ub):
    """The pure-Python closed form on one problem given as numpy rows, as an array or None."""
    x = solve_one_row_box(d.tolist(), x_u.tolist(), a.tolist(), float(b), lb.tolist(), ub.tolist())
    return None if x is None else np.array(x)


def _batch_of_problems(rng, count, n):
    d, x_u, a, b, lb, ub = [], [], [], [], [], []
    for _ in range(count):
        maker = one_row_infeasible_problem if rng.random() < 0.2 else one_row_problem
        P, q, A, bb, lo, hi = maker(rng, n)
        d.append(np.diag(P))
        x_u.append(-q / np.diag(P))
        a.append(A[0])
        b.append(bb[0])
        lb.append(lo)
        ub.append(hi)
    return tuple(np.array(v) for v in (d, x_u, a, b, lb, ub))


def test_batch_equals_scalar_closed_form():
    rng = np.random.default_rng(6)
    for n in range(1, 7):
        d, x_u, a, b, lb, ub = _batch_of_problems(rng, 600, n)
        x, feasible = solve_one_row_box_batch(d, x_u, a, b, lb, ub)
        assert x.shape == (600, n) and feasible.shape == (600,)
        for i in range(600):
            ref = scalar_solution(d[i], x_u[i], a[i], b[i], lb[i], ub[i])
            if ref is None:
                assert not feasible[i] and np.isnan(x[i]).all(), (n, i)
            else:
                assert feasible[i], (n, i)
                assert_close(x[i], ref, 1e-12, f"n={n} row {i}")
        assert 0 < feasible.sum() < 600


def test_batch_broadcasts_bounds_and_handles_large_batches():
    rng = np.random.default_rng(7)
    B, n = 100_000, 2
    d = rng.uniform(0.1, 10.0, (B, n))
    x_u = rng.normal(0.0, 2.0, (B, n))
    a = rng.normal(0.0, 1.0, (B, n))
    b = rng.normal(0.0, 1.5, B)
    lb, ub = np.array([-1.0, -np.inf]), np.array([1.0, 0.5])
    x, feasible = solve_one_row_box_batch(d, x_u, a, b, lb, ub)
    for i in rng.choice(B, 500, replace=False):
        ref = scalar_solution(d[i], x_u[i], a[i], b[i], lb, ub)
        assert (ref is None) == (not feasible[i])
        if ref is not None:
            assert_close(x[i], ref, 1e-12, f"row {i}")
    ok = feasible
    assert (a[ok] * x[ok]).sum(axis=1).min() >= (b[ok] - 1e-9).min()
    assert ((x[ok] >= lb - 1e-12) & (x[ok] <= ub + 1e-12)).all()


def test_batch_matches_clarabel():
    rng = np.random.default_rng(8)
    reference = make_solver("clarabel", **TIGHT_CLARABEL)
    d, x_u, a, b, lb, ub = _batch_of_problems(rng, 200, 3)
    x, feasible = solve_one_row_box_batch(d, x_u, a, b, lb, ub)
    for i in range(200):
        ref = reference.solve(np.diag(d[i]), -d[i] * x_u[i], a[i][None, :], b[i : i + 1], lb[i], ub[i])
        assert (ref.status == "optimal") == bool(feasible[i]), (i, ref)
        if feasible[i]:
            assert_close(x[i], ref.x, 1e-6, f"row {i}")


def test_batch_marks_non_finite_rows_and_empty_boxes_infeasible():
    d, x_u, a = np.ones((4, 2)), np.zeros((4, 2)), np.ones((4, 2))
    b = np.array([0.5, np.nan, 0.5, 0.5])
    x_u[2, 0] = np.nan
    lb, ub = -np.ones((4, 2)), np.ones((4, 2))
    lb[3, 1] = 2.0
    x, feasible = solve_one_row_box_batch(d, x_u, a, b, lb, ub)
    np.testing.assert_array_equal(feasible, [True, False, False, False])
    np.testing.assert_allclose(x[0], [0.25, 0.25])
    assert np.isnan(x[1:]).all()


@pytest.mark.parametrize(("n", "block_elements"), [(60, 1 << 20), (5, 64), (5, 1)])
def test_batch_breakpoint_blocking_does_not_change_results(monkeypatch, n, block_elements):
    monkeypatch.setattr(closed_form, "_BATCH_BLOCK_ELEMENTS", block_elements)
    rng = np.random.default_rng(9)
    d, x_u, a, b, lb, ub = _batch_of_problems(rng, 50, n)
    x, feasible = solve_one_row_box_batch(d, x_u, a, b, lb, ub)
    for i in range(50):
        ref = scalar_solution(d[i], x_u[i], a[i], b[i], lb[i], ub[i])
        assert (ref is None) == (not feasible[i])
        if ref is not None:
            assert_close(x[i], ref, 1e-12, f"row {i}")


# ---------------------------------------------------------------------------------------------
# daqp, clarabel, qpsolvers on multi-row problems


def _random_dims(rng):
    return int(rng.integers(1, 11)), int(rng.integers(0, 21))


def test_daqp_matches_quadprog_on_thousands_of_multi_row_problems():
    rng = np.random.default_rng(10)
    changing = make_solver("daqp")  # dimensions change between calls: re-setup path
    fixed = make_solver("daqp")  # same dimensions every call: update + warm-start path
    for i in range(2500):
        problem = multi_row_problem(rng, *_random_dims(rng))
        ref = exact_reference(*problem)
        sol = changing.solve(*problem)
        assert sol.status == "optimal", (i, sol)
        assert_close(sol.x, ref, 1e-6, f"problem {i}")

        problem = multi_row_problem(rng, 5, 12)
        sol = fixed.solve(*problem)
        assert sol.status == "optimal", (i, sol)
        assert_close(sol.x, exact_reference(*problem), 1e-6, f"fixed-size problem {i}")
    assert fixed.setups == 1


def test_clarabel_native_matches_quadprog():
    rng = np.random.default_rng(11)
    solver = make_solver("clarabel", **TIGHT_CLARABEL)
    for i in range(400):
        problem = multi_row_problem(rng, *_random_dims(rng))
        sol = solver.solve(*problem)
        assert sol.status == "optimal", (i, sol)
        assert_close(sol.x, exact_reference(*problem), 1e-6, f"problem {i}")


def test_clarabel_default_settings_are_close():
    rng = np.random.default_rng(12)
    solver = make_solver("clarabel")
    for i in range(100):
        problem = multi_row_problem(rng, *_random_dims(rng))
        sol = solver.solve(*problem)
        assert sol.status == "optimal", (i, sol)
        assert_close(sol.x, exact_reference(*problem), 1e-3, f"problem {i}")


@pytest.mark.parametrize(
    ("name", "options"),
    [("qpsolvers:daqp", {}), ("qpsolvers:clarabel", TIGHT_CLARABEL), ("qpsolvers:quadprog", {})],
)
def test_qpsolvers_backends_agree(name, options):
    if name not in available_solver_names():
        pytest.skip(f"{name} not installed")
    rng = np.random.default_rng(13)
    solver = make_solver(name, **options)
    for i in range(200):
        problem = multi_row_problem(rng, *_random_dims(rng))
        sol = solver.solve(*problem)
        assert sol.status == "optimal", (i, sol)
        assert sol.solver == name
        assert_close(sol.x, exact_reference(*problem), 1e-6, f"problem {i}")


def test_auto_matches_quadprog_and_dispatches_per_call():
    rng = np.random.default_rng(14)
    solver = make_solver("auto")
    used = set()
    for i in range(1000):
        if i % 2:
            problem = one_row_problem(rng, int(rng.integers(1, 7)))
        else:
            problem = multi_row_problem(rng, *_random_dims(rng))
        sol = solver.solve(*problem)
        assert sol.status == "optimal", (i, sol)
        k, diagonal = problem[2].shape[0], not np.count_nonzero(problem[0] - np.diag(np.diag(problem[0])))
        assert sol.solver == ("closed-form" if k <= 1 and diagonal else "daqp"), (i, k, diagonal)
        used.add(sol.solver)
        assert_close(sol.x, exact_reference(*problem), 1e-6, f"problem {i}")
    assert used == {"closed-form", "daqp"}


def test_auto_sends_one_row_non_diagonal_to_daqp():
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    sol = make_solver("auto").solve(P, np.array([1.0, -1.0]), np.array([[1.0, 1.0]]), np.array([1.0]), None, None)
    assert sol.solver == "daqp" and sol.status == "optimal"


# ---------------------------------------------------------------------------------------------
# infeasible problems, every backend

ALL_NAMES = ["closed-form", "auto", "daqp", "clarabel", "qpsolvers:daqp", "qpsolvers:clarabel", "qpsolvers:quadprog"]

INFEASIBLE_COUNTS = {
    "closed-form": 3000,
    "auto": 3000,
    "daqp": 3000,
    "clarabel": 1500,
    "qpsolvers:daqp": 2000,
    "qpsolvers:clarabel": 1000,
    "qpsolvers:quadprog": 2000,
}


@pytest.mark.filterwarnings("ignore:Clarabel.rs terminated:UserWarning")
@pytest.mark.parametrize("name", list(INFEASIBLE_COUNTS))
def test_infeasible_problems_are_reported_without_x(name):
    if name not in available_solver_names():
        pytest.skip(f"{name} not installed")
    rng = np.random.default_rng(15)
    solver = make_solver(name)
    for i in range(INFEASIBLE_COUNTS[name]):
        if name == "closed-form" or (name == "auto" and i % 2):
            problem = one_row_infeasible_problem(rng, int(rng.integers(1, 7)))
        else:
            problem = multi_row_infeasible_problem(rng, int(rng.integers(1, 11)), int(rng.integers(1, 21)))
        sol = solver.solve(*problem)
        assert sol.status == "infeasible", (i, sol)
        assert sol.x is None
        assert quadprog_reference(*problem) is None


@pytest.mark.parametrize("name", ALL_NAMES)
def test_empty_box_is_infeasible(name):
    sol = make_solver(name).solve(np.eye(2), np.zeros(2), None, None, np.array([0.0, 1.0]), np.array([1.0, 0.5]))
    assert sol.status == "infeasible" and sol.x is None and "empty box" in sol.message


# ---------------------------------------------------------------------------------------------
# bad values, bad names, options

def _base_problem():
    return np.diag([1.0, 2.0]), np.array([-1.0, 0.5]), np.array([[1.0, 1.0]]), np.array([0.5]), -np.ones(2), np.ones(2)


@pytest.mark.parametrize("name", ALL_NAMES)
@pytest.mark.parametrize("field", ["P", "q", "A", "b", "lb", "ub"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_inputs_give_error(name, field, bad):
    if name not in available_solver_names():
        pytest.skip(f"{name} not installed")
    if field in ("lb", "ub") and np.isinf(bad):
        bad = -np.inf if field == "ub" else np.inf  # ±inf bounds are legal; the impossible sign is not
    problem = dict(zip("P q A b lb ub".split(), _base_problem()))
    problem[field] = problem[field].copy()
    problem[field].flat[-1] = bad
    sol = make_solver(name).solve(**problem)
    assert sol.status == "error" and sol.x is None, sol
    assert sol.message


def test_non_finite_in_a_non_diagonal_entry_is_an_error_not_a_rejection():
    P = np.eye(2)
    P[0, 1] = np.nan
    sol = make_solver("closed-form").solve(P, np.zeros(2), None, None, None, None)
    assert sol.status == "error" and "P" in sol.message


def test_unknown_names():
    with pytest.raises(UnknownSolverError) as info:
        make_solver("osqp-fast")
    assert isinstance(info.value, ValueError)
    for valid in ("auto", "closed-form", "daqp", "clarabel", "qpsolvers:daqp"):
        assert valid in str(info.value)
    with pytest.raises(UnknownSolverError):
        make_solver("qpsolvers:not-a-backend")


def test_options_are_forwarded_and_checked():
    solver = make_solver("daqp", primal_tol=1e-9, iter_limit=500)
    assert solver.settings == {"primal_tol": 1e-9, "iter_limit": 500}
    assert solver.solve(*_base_problem()).status == "optimal"
    assert make_solver("auto", primal_tol=1e-9).daqp.settings == {"primal_tol": 1e-9}
    assert make_solver("clarabel", max_iter=50).solve(*_base_problem()).status == "optimal"
    assert make_solver("qpsolvers:clarabel", max_iter=50).solve(*_base_problem()).status == "optimal"
    with pytest.raises(ValueError, match="unknown daqp settings"):
        make_solver("daqp", primal_tolerance=1e-9)
    with pytest.raises(ValueError, match="unknown clarabel settings"):
        make_solver("clarabel", tolerance=1e-9)
    with pytest.raises(ValueError, match="takes no options"):
        make_solver("closed-form", primal_tol=1e-9)


def test_shape_mismatch_raises():
    P, q, A, b, lb, ub = _base_problem()
    for name in ("closed-form", "daqp", "clarabel"):
        solver = make_solver(name)
        with pytest.raises(ValueError, match="b must have shape"):
            solver.solve(P, q, A, np.zeros(2), lb, ub)
        with pytest.raises(ValueError, match="P must have shape"):
            solver.solve(np.eye(3), q, A, b, lb, ub)
        with pytest.raises(ValueError, match="A must have shape"):
            solver.solve(P, q, np.ones((1, 3)), b, lb, ub)


def test_solution_x_only_with_optimal_status():
    with pytest.raises(ValueError):
        QPSolution(None, "optimal", "daqp", 0.0)
    with pytest.raises(ValueError):
        QPSolution(np.zeros(2), "infeasible", "daqp", 0.0)
    sol = make_solver("daqp").solve(*_base_problem())
    assert sol.solve_time_s > 0.0 and sol.message == ""


@pytest.mark.filterwarnings("ignore:QP is unconstrained:UserWarning")
@pytest.mark.parametrize("name", ALL_NAMES)
def test_box_only_and_unconstrained(name):
    if name not in available_solver_names():
        pytest.skip(f"{name} not installed")
    rng = np.random.default_rng(16)
    solver = make_solver(name)
    d = rng.uniform(0.5, 3.0, 4)
    q = rng.normal(0.0, 3.0, 4)
    lb, ub = -np.ones(4), np.ones(4)
    sol = solver.solve(np.diag(d), q, np.zeros((0, 4)), np.zeros(0), lb, ub)
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.x, np.clip(-q / d, lb, ub), atol=1e-6)
    sol = solver.solve(np.diag(d), q, None, None, None, None)
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.x, -q / d, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# daqp model lifecycle


def test_daqp_model_is_set_up_again_when_dimensions_change():
    rng = np.random.default_rng(17)
    solver = DaqpSolver()
    sequence = [(2, 1), (2, 1), (3, 2), (3, 2), (2, 1), (2, 0), (2, 0), (2, 1)]
    expected_setups = [1, 1, 2, 2, 3, 4, 4, 5]
    for (n, k), setups in zip(sequence, expected_setups):
        problem = multi_row_problem(rng, n, k)
        sol = solver.solve(*problem)
        assert sol.status == "optimal"
        assert_close(sol.x, exact_reference(*problem), 1e-9, f"n={n} k={k}")
        assert solver.setups == setups, (n, k, solver.setups)


def test_daqp_model_is_recreated_after_a_failure():
    rng = np.random.default_rng(18)
    solver = DaqpSolver()
    problem = multi_row_problem(rng, 4, 6)
    assert solver.solve(*problem).status == "optimal"
    assert solver.setups == 1
    P, q, A, b, lb, ub = multi_row_problem(rng, 4, 6)
    a, c = A[5].copy(), b[5]
    A[4], b[4] = a, c + 1.0  # a·x ≥ c + 1 ...
    A[5], b[5] = -a, -c  # ... and a·x ≤ c
    assert quadprog_reference(P, q, A, b, lb, ub) is None
    assert solver.solve(P, q, A, b, lb, ub).status == "infeasible"
    problem = multi_row_problem(rng, 4, 6)
    sol = solver.solve(*problem)
    assert sol.status == "optimal" and solver.setups == 2
    assert_close(sol.x, exact_reference(*problem), 1e-9, "after infeasible")

    # A non-convex P is refused by daqp's update; the next (good) problem gets a fresh model.
    P, q, A, b, lb, ub = multi_row_problem(rng, 4, 6)
    bad = solver.solve(-np.eye(4), q, A, b, lb, ub)
    assert bad.status == "error" and bad.x is None
    problem = multi_row_problem(rng, 4, 6)
    sol = solver.solve(*problem)
    assert sol.status == "optimal" and solver.setups == 3
    assert_close(sol.x, exact_reference(*problem), 1e-9, "after error")


def test_daqp_warm_start_survives_bounds_becoming_infinite():
    # Found by random search: warm-starting daqp 0.11 from a working set that holds both lower
    # bounds, after those bounds became -inf, made solve() return exitflag 1 with x = NaN.
    solver = DaqpSolver()
    first = (
        np.diag([1.0, 2.0]), np.array([3.0, 3.0]), np.array([[-1.0, 0.0]]), np.array([-1.0]),
        np.array([-2.0, -1.0]), np.array([2.0, 2.0]),
    )  # fmt: skip
    second = (
        np.diag([3.0, 2.0]), np.array([-3.0, -3.0]), np.array([[-2.0, -1.0]]), np.array([0.0]),
        np.full(2, -np.inf), np.array([2.0, 1.0]),
    )  # fmt: skip
    for problem in (first, second, first, second):
        sol = solver.solve(*problem)
        assert sol.status == "optimal"
        assert_close(sol.x, exact_reference(*problem), 1e-12, "warm start")
    assert solver.setups == 1


def test_daqp_update_path_with_changing_infinite_bounds():
    rng = np.random.default_rng(20)
    solver = DaqpSolver()
    for i in range(3000):
        if rng.random() < 0.3:
            problem = multi_row_infeasible_problem(rng, 4, 8)
            if problem[2].shape[0] != 8:
                continue
            sol = solver.solve(*problem)
            assert sol.status == "infeasible" and sol.x is None, (i, sol)
        else:
            problem = multi_row_problem(rng, 4, 8)
            sol = solver.solve(*problem)
            assert sol.status == "optimal", (i, sol)
            assert_close(sol.x, exact_reference(*problem), 1e-6, f"problem {i}")
    assert solver.setups < 1500  # infeasible problems force a new model; feasible ones reuse it


def test_solvers_do_not_modify_their_inputs():
    rng = np.random.default_rng(19)
    problem = multi_row_problem(rng, 4, 6)
    copies = [np.copy(v) for v in problem]
    for name in ("daqp", "clarabel", "qpsolvers:daqp"):
        solver = make_solver(name)
        for _ in range(3):
            solver.solve(*problem)
    for value, copy in zip(problem, copies):
        np.testing.assert_array_equal(value, copy)
