"""The batched QP for any number of variables (wrappers.qp.batched_kkt: the dual active-set stage of
wrappers.qp.batched_dual, then the KKT enumeration): exact against daqp and clarabel on random feasible
and infeasible problems, with infinite bounds (slack-like variables) and in the shape of the thesis QP
(3.60); each stage alone gives the same answers."""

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


SHAPES = [(1, 2), (2, 3), (3, 0), (3, 1), (3, 3), (3, 5), (4, 3), (4, 5), (5, 3), (6, 4)]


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


@pytest.mark.parametrize("name,size", [("BLOCK_ENTRIES", 5000), ("DUAL_BLOCK", 37)])
def test_blocks_do_not_change_the_answer(rng, monkeypatch, name, size):
    """The statuses never change; the points only by rounding (numpy's sums over the coordinates of
    K problems may group their terms differently for another K)."""
    from wrappers.qp import batched_kkt

    d, z_nom, A, b, lb, ub = _random_problems(rng, 500, 3, 3)
    whole = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    monkeypatch.setattr(batched_kkt, name, size)
    blocked = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    np.testing.assert_array_equal(whole[1], blocked[1])
    np.testing.assert_allclose(whole[0], blocked[0], atol=1e-12, rtol=1e-12)


def _thesis_qp_like(rng, batch, relaxed, capped):
    """Problems shaped like the thesis QP (3.60): two controls in the box |u_j| ≤ 2.5 with nominals in
    [−4, 4]², ``relaxed`` rows a·u + h δ_i ≥ b each with its own relaxation δ_i ≥ δ_min = 1 (3.60e),
    h > 0, and a CLF row −L_gV·u + δ₀ ≥ b (3.60d) with δ₀ ≥ 0; the costs w(δ − 0)² of random weight.
    ``capped``: the δ_i get a random finite upper bound too, so that some problems are infeasible."""
    m, n = relaxed + 1, 2 + relaxed + 1
    A = np.zeros((batch, m, n))
    A[:, :, :2] = rng.normal(0.0, 3.0, (batch, m, 2))
    A[:, np.arange(relaxed), 2 + np.arange(relaxed)] = rng.uniform(0.05, 5.0, (batch, relaxed))
    A[:, -1, -1] = 1.0
    b = rng.normal(0.0, 10.0, (batch, m))
    d = np.concatenate([np.ones((batch, 2)), rng.uniform(1.0, 100.0, (batch, relaxed + 1))], axis=1)
    z_nom = np.concatenate([rng.uniform(-4.0, 4.0, (batch, 2)), np.zeros((batch, relaxed + 1))], axis=1)
    lb = np.array([-2.5, -2.5] + [1.0] * relaxed + [0.0])
    ub = np.array([2.5, 2.5] + [np.inf] * (relaxed + 1))
    lb, ub = np.broadcast_to(lb, (batch, n)).copy(), np.broadcast_to(ub, (batch, n)).copy()
    if capped:
        ub[:, 2 : 2 + relaxed] = rng.uniform(1.0, 4.0, (batch, relaxed))
    return d, z_nom, A, b, lb, ub


@pytest.mark.parametrize("relaxed", [1, 2, 3])
@pytest.mark.parametrize("capped", [False, True])
def test_the_thesis_qp_shape_agrees_with_daqp(relaxed, capped):
    rng = np.random.default_rng(10 * relaxed + capped)
    batch = 600
    d, z_nom, A, b, lb, ub = _thesis_qp_like(rng, batch, relaxed, capped)
    z, feasible = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    qp = make_solver("daqp")
    for k in range(batch):
        sol = qp.solve(np.diag(d[k]), -d[k] * z_nom[k], A[k], b[k], lb[k], ub[k])
        assert (sol.status == "optimal") == feasible[k], (k, sol.status)
        if feasible[k]:
            np.testing.assert_allclose(z[k, :2], sol.x[:2], atol=1e-9, rtol=0)  # the controls: to 1e-9
            np.testing.assert_allclose(z[k], sol.x, atol=1e-9, rtol=1e-10)  # the δ can be large
    if capped:
        assert 0 < (~feasible).sum() < batch
    else:
        assert feasible.all()  # an uncapped δ can always meet its row


def _dual_stage(d, z_nom, A, b, lb, ub):
    from wrappers.qp.batched_dual import ColumnQPs, certify, dual_active_set

    problems = ColumnQPs(*(np.ascontiguousarray(v.T) for v in (d, z_nom)), np.ascontiguousarray(A.transpose(1, 2, 0)),
                         np.ascontiguousarray(b.T), np.ascontiguousarray(lb.T), np.ascontiguousarray(ub.T))
    R, lo, hi, state = dual_active_set(problems)
    z, certified = certify(problems, R, lo, hi)
    return z.T, state, certified


@pytest.mark.parametrize("n,m,free_last", [(3, 3, True), (5, 3, True), (4, 4, False)])
def test_the_dual_stage_alone_is_right_where_it_decides(n, m, free_last):
    """What the dual active-set stage certifies is DAQP's answer, what it calls infeasible is infeasible,
    and it leaves almost nothing to the enumeration (the speed of the batched QP rests on that)."""
    from wrappers.qp.batched_dual import INFEASIBLE, OPTIMAL

    rng = np.random.default_rng(7 * n + m)
    batch = 500
    d, z_nom, A, b, lb, ub = _random_problems(rng, batch, n, m, free_last)
    z, state, certified = _dual_stage(d, z_nom, A, b, lb, ub)
    decided = (state == OPTIMAL) & certified
    qp = make_solver("daqp")
    for k in range(batch):
        sol = qp.solve(np.diag(d[k]), -d[k] * z_nom[k], A[k], b[k], lb[k], ub[k])
        if decided[k]:
            assert sol.status == "optimal"
            np.testing.assert_allclose(z[k], sol.x, atol=1e-8, rtol=1e-10)
        if state[k] == INFEASIBLE:
            assert sol.status == "infeasible"
    assert (decided | (state == INFEASIBLE)).mean() >= 0.95  # measured: 0.974 at (5, 3), the rest OPEN
    assert 0 < (state == INFEASIBLE).sum() < batch


def test_the_dual_stage_settles_the_thesis_qp_shape():
    from wrappers.qp.batched_dual import OPTIMAL

    d, z_nom, A, b, lb, ub = _thesis_qp_like(np.random.default_rng(3), 4000, 2, capped=False)
    _, state, certified = _dual_stage(d, z_nom, A, b, lb, ub)
    assert ((state == OPTIMAL) & certified).mean() >= 0.999


def test_the_enumeration_alone_gives_the_same_answers(rng, monkeypatch):
    """With no dual rounds every problem goes to the enumeration: the same statuses, the same points."""
    from wrappers.qp import batched_dual

    d, z_nom, A, b, lb, ub = _random_problems(rng, 600, 3, 3, free_last=True)
    both = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    monkeypatch.setattr(batched_dual, "ITERATIONS_PER_CONSTRAINT", 0)
    alone = solve_qp_box_batch(d, z_nom, A, b, lb, ub)
    np.testing.assert_array_equal(both[1], alone[1])
    np.testing.assert_allclose(both[0][both[1]], alone[0][alone[1]], atol=1e-9, rtol=1e-10)


def test_the_dual_stage_keeps_running_after_packing_finished_problems():
    """A problem that finishes at once (its nominal is feasible) packs the batch; the others go on.
    (Packing once returned the open count of the packed arrays as 0, ending every other problem OPEN.)"""
    from wrappers.qp.batched_dual import OPTIMAL

    n = 3
    d, lb, ub = np.ones((2, n)), np.full((2, n), -5.0), np.full((2, n), 5.0)
    z_nom = np.zeros((2, n))
    A = np.array([[[1.0, 0, 0], [0, 1.0, 0]], [[1.0, 1.0, 0], [1.0, -1.0, 1.0]]])
    b = np.array([[-1.0, -1.0], [2.0, 1.0]])  # problem 0: z_nom meets both rows; problem 1: both bind
    z, state, certified = _dual_stage(d, z_nom, A, b, lb, ub)
    np.testing.assert_array_equal(state, [OPTIMAL, OPTIMAL])
    assert certified.all()
    np.testing.assert_allclose(z[1], solve_qp_box_batch(d, z_nom, A, b, lb, ub)[0][1], atol=1e-12)
