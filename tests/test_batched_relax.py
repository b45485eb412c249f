"""The batched relax fallback (wrappers.qp.batched_relax, used by VectorSafetyFilter._relaxed): the relaxed
QP — every softened row with a slack s ≥ 0 penalized by ½w‖s‖², the objective and bounds of z unchanged —
solved for many problems at once, against DAQP (the single filter's solver) on the same problems, and the
batched filter with it against the batched filter whose fallback solves each sub-env by DAQP."""

import gymnasium as gym
import mpmath
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from tests.test_batched_kkt import _random_problems, _thesis_qp_like
from wrappers import make_filter, vector_filter
from wrappers.qp import make_solver
from wrappers.qp.batched_kkt import BatchedQPShapeError
from wrappers.qp.batched_relax import RelaxedSolutions, solve_relaxed_batch


def _extended(d, z_nom, A, b, lb, ub, soft, weight, k):
    """Problem k of the batch as one QP in [z; s]: P, q, rows, b, bounds (DAQP's form)."""
    m, ns = A.shape[1], len(soft)
    E = np.zeros((m, ns))
    E[soft, np.arange(ns)] = 1.0
    P = np.diag(np.concatenate([d[k], np.full(ns, weight)]))
    q = np.concatenate([-d[k] * z_nom[k], np.zeros(ns)])
    return P, q, np.hstack([A[k], E]), b[k], np.concatenate([lb[k], np.zeros(ns)]), np.concatenate([ub[k], np.full(ns, np.inf)])


def _exact_on_active_set(P, q, A, b, lb, ub, x, tol=1e-8):
    """The minimizer of ½xᵀPx + qᵀx with the constraints active at x held as equalities, by a 40-digit
    solve of its KKT system (the reference where two double-precision solvers disagree)."""
    n = P.shape[0]
    C = np.vstack([A, np.eye(n), -np.eye(n)])
    c = np.concatenate([b, lb, -ub])
    active = np.isfinite(c) & (C @ x - c <= tol * (1.0 + np.abs(np.where(np.isfinite(c), c, 0.0))))
    Ca, ca = C[active], c[active]
    k = Ca.shape[0]
    with mpmath.workdps(40):
        K = mpmath.zeros(n + k, n + k)
        r = mpmath.zeros(n + k, 1)
        for i in range(n):
            K[i, i] = mpmath.mpf(P[i, i])
            r[i] = -mpmath.mpf(q[i])
        for a in range(k):  # P x − C_aᵀλ = −q,  C_a x = c_a
            for j in range(n):
                K[n + a, j] = mpmath.mpf(Ca[a, j])
                K[j, n + a] = -mpmath.mpf(Ca[a, j])
            r[n + a] = mpmath.mpf(ca[a])
        sol = mpmath.lu_solve(K, r)
        return np.array([float(sol[i]) for i in range(n)])


def _check_against_daqp(d, z_nom, A, b, lb, ub, soft, weight, max_uncertified):
    """Every certified problem: DAQP finds it optimal and agrees to 1e-9 (relative to 1 + |x|), or — where
    DAQP's own point is off — ours is within 1e-12 of the 40-digit solve of its active set and DAQP's is
    not. Every problem DAQP calls infeasible (a hard row against the box) is uncertified. Returns the
    number of disagreements DAQP lost."""
    solved = solve_relaxed_batch(d, z_nom, A, b, lb, ub, soft, weight)
    qp = make_solver("daqp")
    uncertified_feasible = daqp_off = 0
    for k in range(len(z_nom)):
        data = _extended(d, z_nom, A, b, lb, ub, soft, weight, k)
        sol = qp.solve(*data)
        if not solved.certified[k]:
            assert np.isnan(solved.z[k]).all() and np.isnan(solved.slack[k]).all()
            uncertified_feasible += sol.status == "optimal"
            continue
        assert sol.status == "optimal", (k, sol.status)
        x = np.concatenate([solved.z[k], solved.slack[k]])
        assert np.all(x >= data[4]) and np.all(x <= data[5])  # inside the box, slacks ≥ 0
        scale = 1.0 + np.abs(sol.x)
        if np.all(np.abs(x - sol.x) <= 1e-9 * scale):
            continue
        exact = _exact_on_active_set(*data, x)
        np.testing.assert_allclose(x, exact, atol=1e-12 * scale.max(), rtol=0)
        assert np.max(np.abs(sol.x - exact)) > 1e-9, k  # the disagreement is DAQP's
        daqp_off += 1
    assert uncertified_feasible <= max_uncertified * len(z_nom)
    return daqp_off


@pytest.mark.parametrize("relaxed", [1, 2, 3])
@pytest.mark.parametrize("capped", [False, True])
@pytest.mark.parametrize("weight", [1e6, 1.0])
def test_thesis_qp_shaped_relaxed_problems_agree_with_daqp(relaxed, capped, weight):
    """(3.60)-shaped problems (two boxed controls, ``relaxed`` rows with their δ_i ≥ 1, capped or not, and
    a CLF row with δ₀ ≥ 0), the relaxed rows softened and the CLF row not (as the filter does): up to 8
    variables. Measured: ≤ 3.1 % left uncertified (r = 3, capped, w = 10⁶; 0 uncapped), every point
    within 10⁻¹² of the 40-digit solve where DAQP's is off by up to 1.2·10⁻⁸."""
    rng = np.random.default_rng(100 * relaxed + 10 * capped + (weight > 1))
    d, z_nom, A, b, lb, ub = _thesis_qp_like(rng, 400, relaxed, capped)
    _check_against_daqp(d, z_nom, A, b, lb, ub, np.arange(relaxed), weight, max_uncertified=0.05)


@pytest.mark.parametrize("n,m", [(2, 3), (2, 5), (3, 3), (5, 3)])
@pytest.mark.parametrize("all_soft", [True, False])
def test_random_relaxed_problems_agree_with_daqp(n, m, all_soft):
    """Random rows and boxes; the last row hard when not ``all_soft`` — then some relaxed problems are
    infeasible (that row against the box), and those are never certified."""
    rng = np.random.default_rng(10 * n + m + 100 * all_soft)
    d, z_nom, A, b, lb, ub = _random_problems(rng, 400, n, m)
    soft = np.arange(m) if all_soft else np.arange(m - 1)
    _check_against_daqp(d, z_nom, A, b, lb, ub, soft, 1e6, max_uncertified=0.05)


def test_degenerate_relaxed_problems():
    """Two copies of one softened row (dependent rows), a row that only its slack can meet (a = 0), a
    nominal exactly on a bound, a box of zero width, and softened rows in reverse order."""
    inf = np.inf
    d = np.array([[1.0, 2.0, 3.0]] * 4)
    z_nom = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, -1.0, 0.5]])
    A = np.array(
        [
            [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
            [[1.0, 2.0, 3.0], [2.0, -1.0, 0.0], [0.0, 1.0, -1.0]],
        ]
    )
    b = np.array([[5.0, 5.0, 1.0], [3.0, 2.0, 1.0], [1.0, 1.0, 0.0], [10.0, 10.0, 10.0]])
    lb = np.array([[-1.0, -1.0, -inf], [-2.0, -2.0, 0.0], [-1.0, -1.0, -1.0], [0.0, 0.0, 0.0]])
    ub = np.array([[1.0, 1.0, inf], [2.0, 2.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.0]])
    for soft in (np.arange(3), np.array([2, 1, 0])):
        assert _check_against_daqp(d, z_nom, A, b, lb, ub, soft, 1e6, max_uncertified=0.0) == 0
    # the slacks follow ``soft``: the same problem with it reversed gives them reversed
    forward = solve_relaxed_batch(d, z_nom, A, b, lb, ub, np.arange(3), 1e6)
    backward = solve_relaxed_batch(d, z_nom, A, b, lb, ub, np.array([2, 1, 0]), 1e6)
    np.testing.assert_allclose(forward.slack, backward.slack[:, ::-1], atol=1e-12)
    # the dependent copies, each with its own slack: z at the corner (1, 1), s = 5 − 2 each
    np.testing.assert_allclose(forward.z[0, :2], [1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(forward.slack[0, :2], [3.0, 3.0], atol=1e-12)


def test_bad_data_is_left_uncertified_and_shapes_are_checked():
    z_nom = np.zeros((3, 2))
    A = np.ones((3, 1, 2))
    A[1, 0, 0] = np.nan
    lb = np.array([[-1.0, -1.0], [-1.0, -1.0], [1.0, -1.0]])
    ub = np.array([[1.0, 1.0], [1.0, 1.0], [0.0, 1.0]])  # problem 2: lb > ub
    solved = solve_relaxed_batch(np.ones(2), z_nom, A, np.ones((3, 1)), lb, ub, [0], 1e6)
    np.testing.assert_array_equal(solved.certified, [True, False, False])
    # z₁ + z₂ + s ≥ 1 with cost ½‖z‖² + ½·10⁶s²: z_j = λ, s = λ/10⁶, 2λ + λ/10⁶ = 1
    np.testing.assert_allclose(solved.z[0], [1.0 / (2.0 + 1e-6)] * 2, atol=1e-15, rtol=1e-13)
    with pytest.raises(BatchedQPShapeError, match="distinct row indices"):
        solve_relaxed_batch(np.ones(2), z_nom, A, np.ones((3, 1)), lb, ub, [1], 1e6)
    with pytest.raises(BatchedQPShapeError, match="slack weight"):
        solve_relaxed_batch(np.ones(2), z_nom, A, np.ones((3, 1)), lb, ub, [0], 0.0)


def _nothing_certified(d, z_nom, A, b, lb, ub, soft, weight):
    batch, n = np.shape(z_nom)
    return RelaxedSolutions(np.full((batch, n), np.nan), np.full((batch, len(soft)), np.nan), np.zeros(batch, dtype=bool))


def _rollout(name, options, batch, steps):
    config = {"dt": 1e-3, "horizon": 1.0, "initial_state_noise": 0.3}
    venv = make_filter(gym.make_vec("safe_envs/ShootTheGap-v0", num_envs=batch, vectorization_mode="vector_entry_point", config=config), name, **options)
    venv.reset(seed=3)
    out = {"u": [], "x": [], "status": [], "fallback": [], "slack": []}
    for _ in range(steps):
        obs, _, _, _, info = venv.step(np.zeros((batch, 2)))
        safety = info["safety"]
        out["u"].append(safety["u_safe"])
        out["x"].append(obs)
        out["status"].append(safety["status"])
        out["fallback"].append(safety["fallback"])
        out["slack"].append(np.stack([c["slack"] for c in safety["conditions"].values()], axis=1))
    return {k: np.array(v) for k, v in out.items()}, venv.relax_counts


@pytest.mark.parametrize(
    "name,options,least_infeasible",
    [
        ("bla", {"relaxation": None, "clf": None}, 0.95),
        ("lsm", {"relaxation": None, "clf": None}, 0.95),
        ("robust-adaptive-cbf", {"relaxation": None, "clf": None}, 0.1),
    ],
)
def test_batched_fallback_equals_the_per_sub_env_daqp_fallback(monkeypatch, name, options, least_infeasible):
    """ShootTheGap early in an episode (BLA's and LSM's error box is still the width of Θ, so their hard
    rows (3.51) are infeasible on nearly every sub-env step): the batched filter with the batched relax
    fallback equals the one whose fallback solves each infeasible sub-env by DAQP — statuses, fallbacks
    and which slacks exist equal, u_safe and slacks to 10⁻⁹, states to 10⁻¹⁰."""
    batch, steps = 24, 25
    monkeypatch.setattr(vector_filter, "BATCHED_RELAX_MIN", 1)  # batched however few are infeasible
    new, counts = _rollout(name, options, batch, steps)
    monkeypatch.setattr(vector_filter, "solve_relaxed_batch", _nothing_certified)
    old, old_counts = _rollout(name, options, batch, steps)
    infeasible = int((new["status"] == "infeasible").sum())
    assert infeasible >= least_infeasible * batch * steps
    assert counts == {"batched": infeasible, "daqp": 0} and old_counts == {"batched": 0, "daqp": infeasible}
    np.testing.assert_array_equal(new["status"], old["status"])
    np.testing.assert_array_equal(new["fallback"], old["fallback"])
    np.testing.assert_array_equal(np.isnan(new["slack"]), np.isnan(old["slack"]))
    np.testing.assert_allclose(new["u"], old["u"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.nan_to_num(new["slack"]), np.nan_to_num(old["slack"]), atol=1e-9, rtol=0)
    np.testing.assert_allclose(new["x"], old["x"], atol=1e-10, rtol=0)
    assert np.nanmax(new["slack"]) > 1e-3  # the fallback relaxed the rows by more than rounding


def test_few_infeasible_sub_envs_go_to_daqp(monkeypatch):
    """Below BATCHED_RELAX_MIN infeasible sub-envs the fallback is the DAQP loop (faster there); at it, batched."""
    options = {"relaxation": None, "clf": None}
    _, counts = _rollout("bla", options, 8, 3)
    assert counts == {"batched": 0, "daqp": 24}
    monkeypatch.setattr(vector_filter, "BATCHED_RELAX_MIN", 8)
    _, counts = _rollout("bla", options, 8, 3)
    assert counts == {"batched": 24, "daqp": 0}
