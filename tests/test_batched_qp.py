"""The batched multi-row QP (wrappers.qp.batched) is exact: it agrees with daqp and clarabel on
thousands of random feasible and infeasible problems, and with the closed form on one row."""

import numpy as np
import pytest

from wrappers.qp import make_solver, solve_one_row_box_batch
from wrappers.qp.batched import BatchedQPShapeError, solve_rows_box_batch


def _random_problems(rng, batch, n, m):
    d = rng.uniform(0.2, 5.0, (batch, n))
    u_nom = rng.normal(0.0, 3.0, (batch, n))
    A = rng.normal(size=(batch, m, n))
    b = rng.normal(0.0, 3.0, (batch, m))
    lb = -rng.uniform(0.5, 3.0, (batch, n))
    ub = rng.uniform(0.5, 3.0, (batch, n))
    return d, u_nom, A, b, lb, ub


@pytest.mark.parametrize("solver,atol", [("daqp", 1e-9), ("clarabel", 1e-3)])
@pytest.mark.parametrize("n,m", [(1, 1), (1, 3), (2, 0), (2, 1), (2, 3), (2, 5)])
def test_agrees_with_the_single_env_solvers(solver, atol, n, m):
    rng = np.random.default_rng(100 * n + m)
    batch = 1000 if solver == "daqp" else 200
    d, u_nom, A, b, lb, ub = _random_problems(rng, batch, n, m)
    u, feasible = solve_rows_box_batch(d, u_nom, A, b, lb, ub)
    qp = make_solver(solver)
    statuses = []
    for k in range(batch):
        sol = qp.solve(np.diag(d[k]), -d[k] * u_nom[k], A[k], b[k], lb[k], ub[k])
        statuses.append(sol.status)
        assert (sol.status == "optimal") == feasible[k], (k, sol.status)
        if feasible[k]:
            np.testing.assert_allclose(u[k], sol.x, atol=atol, rtol=0)
        else:
            assert np.isnan(u[k]).all()
    if m > 0:  # the sample holds both kinds of problem
        assert 0 < statuses.count("infeasible") < batch


def test_feasible_points_meet_every_row_and_the_box(rng):
    d, u_nom, A, b, lb, ub = _random_problems(rng, 4000, 2, 3)
    u, feasible = solve_rows_box_batch(d, u_nom, A, b, lb, ub)
    assert feasible.any()
    assert np.all(np.einsum("bkj,bj->bk", A, u)[feasible] >= b[feasible] - 1e-7)
    assert np.all((u[feasible] >= lb[feasible]) & (u[feasible] <= ub[feasible]))


def test_one_row_equals_the_closed_form(rng):
    d, u_nom, A, b, lb, ub = _random_problems(rng, 5000, 2, 1)
    u, feasible = solve_rows_box_batch(d, u_nom, A, b, lb, ub)
    v, ok = solve_one_row_box_batch(d, u_nom, A[:, 0], b[:, 0], lb, ub)
    np.testing.assert_array_equal(feasible, ok)
    np.testing.assert_allclose(u[feasible], v[ok], atol=1e-10, rtol=0)


def test_infinite_bounds_parallel_rows_and_bad_data():
    inf = np.inf
    # u ≥ 1 twice (parallel rows) with no box: the answer is the projection u = (1, 0)
    u, ok = solve_rows_box_batch([1.0, 1.0], [[0.0, 0.0]], [[[1.0, 0.0], [2.0, 0.0]]], [[1.0, 2.0]], [-inf, -inf], [inf, inf])
    assert ok[0] and np.allclose(u[0], [1.0, 0.0])
    # u_x ≥ 1 and −u_x ≥ 0 contradict; lb > ub; NaN data: all infeasible
    u, ok = solve_rows_box_batch(
        [1.0, 1.0],
        [[0.0, 0.0], [0.0, 0.0], [np.nan, 0.0]],
        [[[1.0, 0.0], [-1.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]],
        [[1.0, 0.0], [-1.0, -1.0], [-1.0, -1.0]],
        [[-2.0, -2.0], [1.0, -2.0], [-2.0, -2.0]],
        [[2.0, 2.0], [0.0, 2.0], [2.0, 2.0]],
    )
    assert not ok.any() and np.isnan(u).all()


def test_shapes_are_checked():
    with pytest.raises(BatchedQPShapeError, match="n ≥ 1"):
        solve_rows_box_batch(np.ones(1), np.zeros(3), np.zeros((1, 1, 3)), np.zeros((1, 1)), -np.ones(3), np.ones(3))
    with pytest.raises(BatchedQPShapeError, match="A of shape"):
        solve_rows_box_batch(np.ones(2), np.zeros((4, 2)), np.zeros((4, 1, 2)), np.zeros((4, 2)), -np.ones(2), np.ones(2))
    with pytest.raises(BatchedQPShapeError, match="positive"):
        solve_rows_box_batch(np.zeros(2), np.zeros((1, 2)), np.zeros((1, 1, 2)), np.zeros((1, 1)), -np.ones(2), np.ones(2))


def test_blocks_do_not_change_the_answer(rng, monkeypatch):
    from wrappers.qp import batched

    d, u_nom, A, b, lb, ub = _random_problems(rng, 1000, 2, 3)
    whole = solve_rows_box_batch(d, u_nom, A, b, lb, ub)
    monkeypatch.setattr(batched, "BLOCK_PROBLEMS", 77)
    blocked = solve_rows_box_batch(d, u_nom, A, b, lb, ub)
    np.testing.assert_array_equal(whole[1], blocked[1])
    np.testing.assert_array_equal(whole[0], blocked[0])
