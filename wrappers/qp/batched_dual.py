"""A dual active-set method (Goldfarb–Idnani) for B small diagonal QPs at once, on coordinate-major arrays.

Every problem is the safety-filter QP of thesis (2.7) in the general form of
:mod:`wrappers.qp.batched_kkt` (the thesis QP (3.60) is one: the controls, then δ₁, δ₂, δ₀):

    minimize ½ (z − z_nom)ᵀ D (z − z_nom)   s.t.   A z ≥ b  (m rows),   lb ≤ z ≤ ub,    D = diag(d), d > 0.

**Working sets without p × p systems.** A working set is a set R of rows held as equalities and a set
of bounds held (coordinate j clamped at lb_j or ub_j; F = the free coordinates). Because D is diagonal,
the clamped coordinates drop out of the equality-constrained QP: with z_C at its bounds and
D_F⁻¹ = diag(1/d_j, j ∈ F),

    (A_RF D_F⁻¹ A_RFᵀ) λ_R = b_R − A_R z̄,    z = z̄ + D_F⁻¹ A_Rᵀ λ_R,    z̄ = (z_nom on F, the bounds on C),

a |R| × |R| system (the Schur complement of the bound block of the working set's Gram matrix), never
larger than m × m whatever n; each clamped coordinate's multiplier follows from its own line of the
stationarity D(z − z_nom) = A_Rᵀλ_R + μ_lo − μ_hi. A variable only some rows touch (a relaxation δ)
is just one more coordinate in these sums.

**The method** (D. Goldfarb and A. Idnani, "A numerically stable dual method for solving strictly
convex quadratic programs", Math. Programming 27 (1983)): start from a point that minimizes the cost
subject to its working set with multipliers ≥ 0 — here clip(z_nom, lb, ub) with the bounds z_nom
violates, multipliers μ_j = d_j·|z_nom,j − bound| — and repeat: pick the most violated constraint q
(violation over its D⁻¹-norm); move along the step that keeps the working set's equalities and raises
q's multiplier, which lowers the others at the rates r; a multiplier that reaches 0 first leaves the
working set (a partial step, q still pending), else q joins it. If q's normal lies in the span of the
working set's normals (no primal step) and no multiplier decreases, the problem is infeasible. Every
step keeps the multipliers ≥ 0 and raises the dual objective, so no working set repeats and the method
ends in finitely many steps; when nothing is violated the point is the minimizer. Each problem has
its own working set (masks over its rows and bounds), and a round takes one step on every problem
still open, so a round costs numpy calls over the open problems, a few m × m eliminations included.

:func:`dual_active_set` returns the working sets, never the accumulated points: the caller certifies
each by :func:`certify` (recomputes z and the multipliers from the working set alone and applies the
KKT test of :mod:`wrappers.qp.batched_kkt`), so rounding in the steps can cost a certificate, never
exactness. What the method calls infeasible, or leaves open after :data:`ITERATIONS_PER_CONSTRAINT`
·(m + 2n) rounds, the caller settles another way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FEASIBILITY_RTOL = 1e-9
"""A point meets constraint i when cᵢ·z ≥ cᵢ − FEASIBILITY_RTOL·(1 + |cᵢ| + |cᵢ·z|) (as the other batched solvers)."""

MULTIPLIER_RTOL = 1e-9
"""A certified multiplier counts as non-negative when λᵢ ≥ −MULTIPLIER_RTOL·(1 + max|λ|)."""

SINGULAR_RTOL = 1e-12
"""A working set's system counts as singular when Π pivot/diagonal ≤ SINGULAR_RTOL (its |det| ≤ this × Π diag);
with ``pivotwise`` when some pivot/diagonal ≤ SINGULAR_RTOL (see :func:`_spd_solve`)."""

DEPENDENT_RTOL = 1e-12
"""The pending constraint's normal n lies in the working set's span when nᵀ(projected D⁻¹)n ≤ this × nᵀD⁻¹n."""

ITERATIONS_PER_CONSTRAINT = 3
"""Rounds allowed per constraint (m + 2n of them) before the open problems are handed back."""

OPEN, OPTIMAL, INFEASIBLE = 0, 1, 2
"""Per-problem states of :func:`dual_active_set`."""


def take_columns(v: np.ndarray, columns) -> np.ndarray:
    """The problems ``columns`` (a slice or indices) of a coordinate-major array (…, K), kept C-ordered
    (``v[:, idx]`` would return the transposed layout, and every later inner loop would stride)."""
    if isinstance(columns, slice):
        return v[..., columns]
    return np.take(v, columns, axis=-1)


def take_shared(v: np.ndarray, columns) -> np.ndarray:
    """:func:`take_columns` for d, lb or ub, which may be (…, 1): one value shared by every problem,
    returned as it is (it broadcasts against any number of problems, none included)."""
    return v if v.shape[-1] == 1 else take_columns(v, columns)


def met(lhs: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Elementwise: lhs ≥ c within :data:`FEASIBILITY_RTOL` (c = −∞ is always met)."""
    finite_c = np.where(np.isfinite(c), c, 0.0)
    return lhs >= c - FEASIBILITY_RTOL * (1.0 + np.abs(finite_c) + np.abs(lhs))


def _rows_times(A: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(m, K): a_i·z for A (m, n, K), z (n, K) (or (n, 1))."""
    out = A[:, 0] * z[0]
    for j in range(1, A.shape[1]):
        out += A[:, j] * z[j]
    return out


def _transpose_times(A: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """(n, K): Aᵀλ for A (m, n, K), λ (m, K)."""
    if A.shape[0] == 0:
        return np.zeros(A.shape[1:])
    out = A[0] * lam[0]
    for i in range(1, A.shape[0]):
        out += A[i] * lam[i]
    return out


def _working_system(AW: np.ndarray, A: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(m, m, K): A W Aᵀ on the working rows R (m, K), the identity elsewhere, from AW = A·W (W (n, K):
    1/d_j on the free coordinates, 0 on the clamped ones)."""
    m = A.shape[0]
    g = np.empty((m, m, A.shape[2]))
    for i in range(m):
        g[i, i] = (AW[i] * A[i]).sum(axis=0) * R[i] + ~R[i]
        for k in range(i + 1, m):
            g[i, k] = g[k, i] = (AW[i] * A[k]).sum(axis=0) * (R[i] & R[k])
    return g


def _spd_solve(g: np.ndarray, v: np.ndarray, pivotwise: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """x (m, K) with g x = v for symmetric positive (semi)definite g (m, m, K), by Gaussian elimination
    without pivoting (stable for such g), and the mask (K,) of regular systems: Π pivot/diagonal >
    :data:`SINGULAR_RTOL` (det g = Π pivot; Hadamard's bound is Π diag), or with ``pivotwise`` every
    pivot/diagonal > :data:`SINGULAR_RTOL` (pivot_k/g_kk is the squared sine of the angle between row k
    and the rows before it, in the D⁻¹ metric). Singular systems get x = 0.

    ``pivotwise`` is for the relax fallback's systems (:mod:`wrappers.qp.batched_relax`): a slack of
    weight w adds 1/w to its row's diagonal, so no softened row is dependent, but k softened rows on
    fewer free controls have pivot ratios ≈ 1/(w·g_kk) each, and their product falls below the
    threshold while every row stays clearly independent (w = 10⁶, 5 rows on 2 controls: ≈ 10⁻¹⁸)."""
    m, _, count = g.shape
    g = g.copy()
    x = v.copy()
    ratio = np.ones(count)
    worst = np.ones(count)
    original = [g[k, k].copy() for k in range(m)]
    pivots = []
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(m):
            pivot = g[k, k]
            ratio *= pivot / original[k]
            worst = np.minimum(worst, pivot / original[k])
            pivot = np.where(pivot > 0.0, pivot, 1.0)
            pivots.append(pivot)
            for i in range(k + 1, m):
                factor = g[i, k] / pivot
                g[i, k + 1 :] -= factor * g[k, k + 1 :]
                x[i] -= factor * x[k]
        for k in range(m - 1, -1, -1):
            for j in range(k + 1, m):
                x[k] -= g[k, j] * x[j]
            x[k] /= pivots[k]
    regular = (worst if pivotwise else ratio) > SINGULAR_RTOL
    x[:, ~regular] = 0.0
    return x, regular


@dataclass(frozen=True)
class ColumnQPs:
    """K problems, coordinate-major: ``d``, ``z_nom``, ``lb``, ``ub`` (n, K) — ``d``, ``lb``, ``ub`` may be
    (n, 1), shared by every problem —, ``A`` (m, n, K), ``b`` (m, K). The data must be valid: finite
    z_nom, A, b; d > 0; lb ≤ ub (infinite bounds allowed)."""

    d: np.ndarray
    z_nom: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    @property
    def count(self) -> int:
        return self.z_nom.shape[1]

    def take(self, columns) -> ColumnQPs:
        """The problems ``columns`` (a slice or indices)."""
        return ColumnQPs(
            take_shared(self.d, columns), take_columns(self.z_nom, columns), take_columns(self.A, columns),
            take_columns(self.b, columns), take_shared(self.lb, columns), take_shared(self.ub, columns),
        )


BIG = 1e300
"""Stands in for an infinite bound in the steps' arithmetic (such a bound is never violated, so never
joins a working set); :func:`certify` tests the true bounds."""

COMPRESS_FRACTION = 0.25
"""The open problems are packed together again once this fraction of those held has finished."""


class _DualSearch:
    """The open problems of :func:`dual_active_set`, coordinate-major, and the method's state for each:
    the point z (n, K); the working set ``active`` (m + n, K) — the rows, then one entry per coordinate
    held at a bound, the lower one where ``lo`` (n, K) says so, else the upper one —, its multipliers
    ``mult`` (m + n, K), 0 off the working set; whether a constraint is ``pending`` (K,), and for it its
    ``normal`` (n, K) and ``level`` (K,) (it reads normal·z ≥ level), ‖normal‖²_{D⁻¹} ``ref`` (K,), its
    entry ``slot`` (m + n, K) in the working set, its ``side`` (K,) (+1 a lower bound, −1 an upper one,
    0 a row) and its multiplier so far ``t_q`` (K,). Finished problems are marked ``done`` and packed
    away now and then (:meth:`pack`); ``index`` maps the columns held to the batch, and the outcomes
    land in the ``*_out`` arrays at once.

    Everything runs as numpy operations over the problems. Masks that differ from problem to problem
    multiply (or combine with &, |) rather than select: np.where, argmin/argmax along the first axis
    and gathers cost several times a product on this layout, so the pending constraint is gathered
    once, when chosen, and the blocking constraints are found by comparison with their minimum."""

    def __init__(self, problems: ColumnQPs, pivotwise: bool = False) -> None:
        m, n, count = problems.A.shape
        self.m, self.n = m, n
        self.pivotwise = pivotwise
        self.A, self.b, self.z_nom, self.d = problems.A, problems.b, problems.z_nom, problems.d
        self.inv_d = 1.0 / problems.d
        self.lb, self.ub = np.maximum(problems.lb, -BIG), np.minimum(problems.ub, BIG)
        self.row_norm_sq = sum(problems.A[:, j] ** 2 * self.inv_d[j] for j in range(n))
        # a zero row that is violated makes the problem infeasible: any finite weight will do
        self.inv_row_norm = 1.0 / np.sqrt(np.maximum(self.row_norm_sq, 1e-300))
        self.z = np.minimum(np.maximum(problems.z_nom, self.lb), self.ub)
        self.lo = problems.z_nom < self.lb
        self.active = np.zeros((m + n, count), dtype=bool)
        self.active[m:] = self.lo | (problems.z_nom > self.ub)
        # clip(z_nom) minimizes the cost subject to the bounds z_nom violates: μ_j = d_j·|z_nom,j − bound_j| ≥ 0
        self.mult = np.zeros((m + n, count))
        self.mult[m:] = problems.d * np.abs(problems.z_nom - self.z)
        self.pending = np.zeros(count, dtype=bool)
        self.normal = np.zeros((n, count))
        self.level = np.zeros(count)
        self.ref = np.ones(count)
        self.slot = np.zeros((m + n, count), dtype=bool)
        self.side = np.zeros(count)
        self.t_q = np.zeros(count)
        self.done = np.zeros(count, dtype=bool)
        self.index = np.arange(count)
        self.active_out = self.active.copy()
        self.lo_out = self.lo.copy()
        self.state = np.full(count, OPEN, dtype=np.int8)

    _SHARED = ("d", "inv_d", "lb", "ub")
    _PER_PROBLEM = ("A", "b", "z_nom", "row_norm_sq", "inv_row_norm", "z", "lo", "active", "mult", "pending",
                    "normal", "level", "ref", "slot", "side", "t_q", "done", "index")

    def finish(self, mask: np.ndarray, outcome) -> None:
        """Record the problems ``mask`` with their outcome (a state, or one per column) as done."""
        mask = mask & ~self.done
        if not mask.any():
            return
        where = self.index[mask]
        self.state[where] = outcome[mask] if np.ndim(outcome) else outcome
        self.active_out[:, where] = self.active[:, mask]
        self.lo_out[:, where] = self.lo[:, mask]
        self.done |= mask
        self.pending &= ~mask

    def pack(self) -> int:
        """Drop the finished columns once :data:`COMPRESS_FRACTION` of them has finished; the columns still open."""
        done = int(self.done.sum())
        still_open = self.done.size - done  # counted before packing (which shrinks self.done to the open ones)
        if done and done >= COMPRESS_FRACTION * self.done.size:
            keep = np.flatnonzero(~self.done)
            for name in self._SHARED:
                setattr(self, name, take_shared(getattr(self, name), keep))
            for name in self._PER_PROBLEM:
                setattr(self, name, take_columns(getattr(self, name), keep))
        return still_open

    def choose(self) -> None:
        """For every open problem without a pending constraint: the most violated one (violation over
        its D⁻¹-norm; the first of equals) becomes pending; a problem with none violated is finished as
        OPTIMAL."""
        m, n = self.m, self.n
        need = ~self.pending & ~self.done
        if not need.any():
            return
        free = ~self.active[m:]
        lhs = _rows_times(self.A, self.z)
        scale = np.sqrt(self.d)  # 1 / ‖e_j‖_{D⁻¹}
        # a violation beyond the tolerance is > 0, so masking by a product keeps the maximum exact
        score = np.concatenate(
            [
                (self.b - lhs) * self.inv_row_norm * (~self.active[:m] & ~met(lhs, self.b)),
                (self.lb - self.z) * scale * (free & ~met(self.z, self.lb)),
                (self.z - self.ub) * scale * (free & ~met(-self.z, -self.ub)),
            ]
        )
        worst = score.max(axis=0)
        pick = need & (worst > 0.0)
        hot = (score == worst) & pick
        taken = np.zeros(pick.size, dtype=bool)
        for i in range(hot.shape[0]):  # keep the first of equal violations only
            hot[i] &= ~taken
            taken |= hot[i]
        rows, lower, upper = hot[:m], hot[m : m + n], hot[m + n :]
        keep = ~pick
        self.normal = self.normal * keep + _transpose_times(self.A, rows) + lower - upper
        self.level = self.level * keep + (self.b * rows).sum(axis=0) + (self.lb * lower).sum(axis=0) - (self.ub * upper).sum(axis=0)
        self.ref = self.ref * keep + (self.row_norm_sq * rows).sum(axis=0) + (self.inv_d * (lower | upper)).sum(axis=0)
        self.slot = (self.slot & keep) | np.concatenate([rows, lower | upper])
        self.side = self.side * keep + lower.any(axis=0) - upper.any(axis=0)
        self.t_q = self.t_q * keep
        self.pending |= pick
        self.finish(need & ~pick, OPTIMAL)

    def step(self) -> None:
        """One Goldfarb–Idnani step on every open problem towards adding its pending constraint."""
        m = self.m
        rows, clamped = self.active[:m], self.active[m:]
        W = self.inv_d * ~clamped
        AW = self.A * W
        # the rates r at which the working multipliers fall as q's rises: rows (A_RF D_F⁻¹ A_RFᵀ) r_R = A_RF D_F⁻¹ n
        r_rows, regular = _spd_solve(_working_system(AW, self.A, rows), _rows_times(AW, self.normal) * rows, self.pivotwise)
        r_rows *= rows
        residual = self.normal - _transpose_times(self.A, r_rows)
        dz = W * residual  # the primal step per unit of q's multiplier (0 on clamped coordinates)
        rates = np.concatenate([r_rows, residual * clamped * (2.0 * self.lo - 1.0)])
        curvature = (self.normal * dz).sum(axis=0)
        dependent = curvature <= DEPENDENT_RTOL * self.ref
        t_full = np.where(dependent, np.inf, (self.level - (self.normal * self.z).sum(axis=0)) / curvature)
        # multiplier / rate where a working multiplier falls, +∞ elsewhere (x / +0 with x ≥ 1)
        falls = self.active & (rates > 0.0)
        ratios = (self.mult + ~falls) / np.abs(rates * falls)
        t_partial = ratios.min(axis=0)
        infeasible = regular & dependent & ~(t_partial < np.inf) & self.pending
        moving = regular & ~infeasible & self.pending
        t = np.where(moving, np.minimum(t_full, t_partial), 0.0)
        self.z += t * dz
        self.mult = np.maximum(self.mult - t * rates, 0.0)
        self.t_q = self.t_q + t
        drop = moving & (t_partial <= t_full)
        add = moving & ~drop
        dropped = (ratios == t_partial) & falls & drop  # equal ratios leave together: each multiplier is 0
        added = self.slot & add
        self.active = (self.active & ~dropped) | added
        self.mult = self.mult * ~dropped + added * self.t_q
        bound_added = added[m:]
        self.lo = (self.lo & ~dropped[m:]) | (bound_added & (self.side > 0.0))
        self.z = self.z * ~bound_added + bound_added * (self.level * self.side)  # lower: lb_j; upper: −(−ub_j)
        self.pending &= ~add
        self.finish((infeasible | ~regular) & ~self.done, np.where(infeasible, INFEASIBLE, OPEN))


def dual_active_set(problems: ColumnQPs, pivotwise: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Goldfarb–Idnani method (module docstring) on every problem at once (``pivotwise``: the
    regularity test of :func:`_spd_solve` for the relax fallback's systems).

    Returns the final working sets R (m, K), lo, hi (n, K) and each problem's state (K,): OPTIMAL (no
    constraint violated at the method's point: the working set is to be certified), INFEASIBLE (the
    method's proof, in floating point), OPEN (a singular working system, or the rounds ran out).
    """
    m, n, _ = problems.A.shape
    search = _DualSearch(problems, pivotwise)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(ITERATIONS_PER_CONSTRAINT * (m + 2 * n)):
            search.choose()
            if not search.pack():
                break
            search.step()
    clamped = search.active_out[m:]
    return search.active_out[:m], clamped & search.lo_out, clamped & ~search.lo_out, search.state


def certify(problems: ColumnQPs, R: np.ndarray, lo: np.ndarray, hi: np.ndarray, pivotwise: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The equality-constrained minimizer of each working set (module docstring), recomputed from the
    working set alone, and whether it passes the KKT test: a regular system (``pivotwise``: as in
    :func:`_spd_solve`), every multiplier ≥ 0 (rows and bounds), every row and bound met. Returns
    (z (n, K), certified (K,))."""
    clamped = lo | hi
    z_bar = np.where(lo, problems.lb, np.where(hi, problems.ub, problems.z_nom))
    W = np.where(clamped, 0.0, 1.0 / problems.d)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = _working_system(problems.A * W, problems.A, R)
        lam, regular = _spd_solve(g, np.where(R, problems.b - _rows_times(problems.A, z_bar), 0.0), pivotwise)
        lam = np.where(R, lam, 0.0)
        pull = _transpose_times(problems.A, lam)
        z = z_bar + W * pull
        stationarity = problems.d * (z - problems.z_nom) - pull  # = μ_lo − μ_hi on the clamped coordinates
        mu = np.where(lo, stationarity, np.where(hi, -stationarity, 0.0))
        scale = 1.0 + np.maximum(np.abs(lam).max(axis=0, initial=0.0), np.abs(mu).max(axis=0))
        certified = (
            regular
            & (lam >= -MULTIPLIER_RTOL * scale).all(axis=0)
            & (mu >= -MULTIPLIER_RTOL * scale).all(axis=0)
            & met(_rows_times(problems.A, z), problems.b).all(axis=0)
            & met(z, problems.lb).all(axis=0)
            & met(-z, -problems.ub).all(axis=0)
            & np.isfinite(z).all(axis=0)
        )
    return z, certified
