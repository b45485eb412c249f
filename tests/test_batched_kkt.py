"""The batched KKT-enumeration QP (wrappers.qp.batched_kkt), any number of variables: exact against daqp
and clarabel on random feasible and infeasible problems, with infinite bounds (slack-like variables)."""

import numpy as np
import pytest

from wrappers.qp import make_solver
from wrappers.qp.batched import solve_rows_box_batch
from wrappers.qp.batched_kkt import (
    BatchedQPShapeError,
    solve_qp_box_batch,
    working_sets,
)


def _random_problems(rng, batch, n, m, free_last=False):
    d = rng.uniform(0.2, 5.0, (batch, n))
    z_nom = rng.normal(0.0, 3.0, (batch, n))
    A = rng.normal(size=(batch, m, n))
    b = rng.normal(0.0, 3.0, (batch, m))
    lb = -rng.uniform(0.5, 3.0, (batch, n))
    ub = rng.uniform(0.5, 3.0, (batch, n))
    if free_last:  # a relaxation variable: δ ≥ 0 with no upper bound (3.60e), or wholly free
        lb[:, -1] = np.where(rng.random(batch) < 0.5, 0.0, -np.inf)
        ub[:, -1] = np.inf
    return d, z_nom, A, b, lb, ub


SHAPES = [(1, 2), (2, 3), (3, 0), (3, 1), (3, 3), (3, 5), (4, 3), (4, 5)]


@pytest.mark.parametrize("solver,atol", [("daqp", 1e-8), ("clarabel", 1e-3)])
@pytest.mark.parametrize("n,m", SHAPES)
@pytest.mark.parametrize("free_last", [False, True])
def test_agrees_with_the_single_env_solvers(solver, atol, n, m, free_last):
    rng = np.random.default_rng(1000 * n + 10 * m + free_last)
    batch = 400 if solver == "daqp" else 100
    d, z_nom, A, b, lb, ub = _random_problems(rng, batch, n, m, free_last)
    z, feasible = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    qp = make_solver(solver)
    infeasible = 0
    for k in range(batch):
        sol = qp.solve(np.diag(d[k]), -d[k] * z_nom[k], A[k], b[k], lb[k], ub[k])
        assert (sol.status == "optimal") == feasible[k], (k, sol.status)
        if feasible[k]:
            np.testing.assert_allclose(z[k], sol.x, atol=atol, rtol=1e-10)  # a free δ can be large
        else:
            assert np.isnan(z[k]).all()
            infeasible += 1
    if m > 0 and not free_last:  # the sample holds both kinds of problem (a free δ can make every row hold)
        assert 0 < infeasible < batch


@pytest.mark.parametrize("n,m", [(1, 3), (2, 1), (2, 3), (2, 5)])
def test_equals_the_two_variable_case_split(rng, n, m):
    d, z_nom, A, b, lb, ub = _random_problems(rng, 2000, n, m)
    z, feasible = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    u, ok = solve_rows_box_batch(d, z_nom, A, b, lb, ub)
    np.testing.assert_array_equal(feasible, ok)
    np.testing.assert_allclose(z[feasible], u[ok], atol=1e-9, rtol=0)


def test_more_than_two_variables_dispatch_to_kkt(rng):
    d, z_nom, A, b, lb, ub = _random_problems(rng, 300, 3, 3)
    np.testing.assert_array_equal(solve_rows_box_batch(d, z_nom, A, b, lb, ub)[0], solve_qp_box_batch(d, z_nom, A, b, lb, ub)[0])


def test_degenerate_and_bad_data():
    inf = np.inf
    # three copies of z_0 ≥ 1 (dependent gradients) and z_0 + z_1 + z_2 ≥ 3: the projection (1, 1, 1)
    A = np.array([[[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [1.0, 1.0, 1.0]]])
    z, ok = solve_qp_box_batch(np.ones(3), np.zeros((1, 3)), A, [[1.0, 2.0, 3.0, 3.0]], [-inf] * 3, [inf] * 3)
    assert ok[0] and np.allclose(z[0], [1.0, 1.0, 1.0])
    # z_0 ≥ 1 and −z_0 ≥ 0 contradict; lb > ub; NaN data: all infeasible
    z, ok = solve_qp_box_batch(
        np.ones(3),
        [[0.0, 0, 0], [0.0, 0, 0], [np.nan, 0, 0]],
        np.array([[[1.0, 0, 0], [-1.0, 0, 0]], [[0.0, 0, 0], [0.0, 0, 0]], [[0.0, 0, 0], [0.0, 0, 0]]]),
        [[1.0, 0.0], [-1.0, -1.0], [-1.0, -1.0]],
        [[-2.0] * 3, [1.0, -2.0, -2.0], [-2.0] * 3],
        [[2.0] * 3, [0.0, 2.0, 2.0], [2.0] * 3],
    )
    assert not ok.any() and np.isnan(z).all()


def test_working_sets_skip_bound_pairs():
    sets = working_sets(1, 2, 2)  # constraints: row 0, lb 1, 2, ub 3, 4
    assert not any({1, 3} <= set(w) or {2, 4} <= set(w) for w in sets.tolist())
    assert len(sets) == 10 - 2


def test_shapes_are_checked():
    with pytest.raises(BatchedQPShapeError, match="n ≤ 6"):
        solve_qp_box_batch(np.ones(7), np.zeros((1, 7)), np.zeros((1, 1, 7)), np.zeros((1, 1)), -np.ones(7), np.ones(7))
    with pytest.raises(BatchedQPShapeError, match="positive"):
        solve_qp_box_batch(np.zeros(3), np.zeros((1, 3)), np.zeros((1, 1, 3)), np.zeros((1, 1)), -np.ones(3), np.ones(3))


def test_blocks_do_not_change_the_answer(rng, monkeypatch):
    from wrappers.qp import batched_kkt

    d, z_nom, A, b, lb, ub = _random_problems(rng, 500, 3, 3)
    whole = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    monkeypatch.setattr(batched_kkt, "BLOCK_ENTRIES", 5000)
    blocked = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    np.testing.assert_array_equal(whole[1], blocked[1])
    np.testing.assert_array_equal(whole[0], blocked[0])
