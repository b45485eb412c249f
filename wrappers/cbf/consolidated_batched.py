"""Batched form of the consolidated CBF condition (``c-cbf``, thesis Ch. 6) for every sub-env of a native vector env.

Per sub-env, with its own weights w (row of an (N, c) array), the row of
:class:`wrappers.cbf.consolidated.ConsolidatedCBF`:

    H = 1 − Σ_i e^{−w_i h_i}                                                              (6.18)
    (∂H/∂x·g + ∂H/∂w·ν)·u ≥ −(∂H/∂x·f + ∂H/∂w·μ + α(H)),   ẇ = μ + ν·u                 (6.14), (6.15), (6.46)

with ∂H/∂x = −p_hᵀ∇h, ∂H/∂w = −p_w (p_h, p_w the kernel partials (6.44)–(6.45)), and after each env step
w ← clip(w + Δt·(μ + ν·u), [w_lo, w_hi]) with the applied control (the single condition's Euler step).

The weight laws, by exact type of the plan's law:

* :class:`~wrappers.cbf.weight_adaptation.PredictorCorrector` (6.35)–(6.37) with the viability constraint (6.40)
  (both ``viability_form``s, both ``viability_barrier``s): :class:`BatchedPredictorCorrector`, on stacked
  arrays — the viability jet, Φ's derivatives (6.34), the c×c solve of (6.36)–(6.37) (numpy's stacked
  ``solve``, one LAPACK ``gesv`` per sub-env as the single law's call), the filters μ^f, ν^f (6.38)–(6.39);
* :class:`~wrappers.cbf.consolidated.StaticWeights`: ẇ ≡ 0 on stacked zeros;
* :class:`~wrappers.cbf.qp_weight_adaptation.QPWeightAdaptation` (6.21)/(6.25): **one single law per
  sub-env, looped over**: the law solves its own weight QP with a DAQP model that warm-starts from its
  previous active set, so each sub-env needs its own solver; the row around it (H, ∂H/∂x·g, ∂H/∂w) is stacked.

Also per sub-env in a loop: Remark 6.2's correction of w(0) at reset (a backtracking descent with a
data-dependent number of iterations), run by the single law's own ``initial_weights`` on the resetting
sub-envs only.

Limits (ConfigError at bind): time-invariant constraints only (no vector env has a time-varying one; the
t-derivatives of (6.36)–(6.37) then vanish and are left out), ``substeps = 1`` (sub-stepping re-evaluates the
law along the step, which needs the step's end state per sub-env), the exponential kernel. The author's code's
row forms ``alpha_multiplier`` (an extra QP variable a) and ``row_scaling = "viability"`` are batched.

Exactness: every elementwise formula is the single one on stacked arrays; the contractions over
constituents, states and controls are numpy ``einsum`` over the batch, which may sum in another order than
the single condition's ``@``. Fed the single filters' states and inputs, the weights came out bit-identical
in every configuration tested but one (1.8·10⁻¹⁴ there); in closed loop the predictor–corrector law amplifies
the last-bit differences of the batched and single QP solvers (docs/scale.md §Batched consolidated and
high-order filters).
"""

from __future__ import annotations

import copy

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.class_k import Cubic, Linear
from wrappers.cbf.consolidated import (
    ROW_SCALE_FLOOR,
    ConsolidatedCBF,
    ExponentialKernel,
    StaticWeights,
)
from wrappers.cbf.qp_weight_adaptation import QPWeightAdaptation
from wrappers.cbf.weight_adaptation import PredictorCorrector


def _class_k_second_derivative(alpha, h: np.ndarray) -> np.ndarray:
    """α''(H) elementwise, for the laws' ∇²_w b_{2c+1} (6.40) (the stacked form of
    :func:`wrappers.cbf.consolidated.class_k_second_derivative`)."""
    if hasattr(alpha, "second_derivative"):
        return np.asarray(alpha.second_derivative(h), dtype=float)
    if isinstance(alpha, Linear):
        return np.zeros_like(h)
    if isinstance(alpha, Cubic):
        return 6.0 * alpha.gain * h
    raise ConfigError(f"{alpha!r}: the C-CBF adaptation needs α''(H); use Linear, Cubic or Power")


class BatchedJet:
    """The constituents at the stacked states, time-invariant constraints: h (N, c), ∇h (N, c, n), the drift
    rates a = L_f h (N, c), 𝐋_g (N, c, m) of (6.43); the second-order terms (∂a/∂x (N, c, n), ∂𝐋_g/∂x
    (N, c, m, n)) on demand, as :class:`~wrappers.cbf.consolidated.ConstituentJet.second_order`."""

    def __init__(self, constraints, model, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray) -> None:
        self.constraints, self.model, self.t, self.x, self.f, self.g = constraints, model, t, x, f, g
        self.grad = np.stack([c.grad(t, x) for c in constraints], axis=1)
        self.h = np.stack([np.asarray(c.value(t, x), dtype=float) for c in constraints], axis=1)
        self.a = np.einsum("ncj,nj->nc", self.grad, f)
        self.Lg = np.einsum("ncj,njm->ncm", self.grad, g)
        self._second: tuple[np.ndarray, np.ndarray] | None = None

    def second_order(self) -> tuple[np.ndarray, np.ndarray]:
        """(∂a/∂x, ∂𝐋_g/∂x): ∂a_i/∂x = ∇²h_i f + J_fᵀ∇h_i, ∂(𝐋_g)_ij/∂x_k = Σ_l ∂²h_i/∂x_l∂x_k g_lj + Σ_l ∂_l h_i ∂g_lj/∂x_k."""
        if self._second is None:
            x = self.x
            hess = np.stack([c.hessian(self.t, x) for c in self.constraints], axis=1)  # (N, c, n, n)
            jf, jg = self.model.f_jacobian(x), self.model.g_jacobian(x)  # (N, n, n), (N, n, m, n)
            da_dx = np.einsum("nikl,nk->nil", hess, self.f) + np.einsum("nik,nkl->nil", self.grad, jf)
            dlg_dx = np.einsum("nilk,nlj->nijk", hess, self.g) + np.einsum("nil,nljk->nijk", self.grad, jg)
            self._second = (da_dx, dlg_dx)
        return self._second


class BatchedState:
    """H (6.18) and its derivatives at the stacked (x, w), as :class:`~wrappers.cbf.consolidated.ConsolidatedState`."""

    def __init__(self, jet: BatchedJet, w: np.ndarray, alpha, lower: np.ndarray, upper: np.ndarray, w_min: float, w_max: float) -> None:
        self.jet, self.w, self.alpha = jet, w, alpha
        self.lower, self.upper, self.w_min, self.w_max = lower, upper, w_min, w_max
        self.k = ExponentialKernel().partials(jet.h, w)
        self.value = 1.0 - np.sum(self.k.phi, axis=1)
        self.grad_w = -self.k.w  # ∂H/∂w = −p_w
        self.drift_rate = -np.einsum("nc,nc->n", self.k.h, jet.a)  # ∂H/∂x·f = −p_hᵀL_f h
        self.control_rate = np.einsum("nc,ncm->nm", -self.k.h, jet.Lg)  # ∂H/∂x·g = −p_hᵀ𝐋_g

    def sup_control(self, q: np.ndarray) -> np.ndarray:
        """sup_{u∈𝒰} q·u over the input box, per sub-env."""
        return np.sum(np.maximum(q * self.lower, q * self.upper), axis=1)


class BatchedPredictorCorrector:
    """The law (6.35)–(6.37) of :class:`~wrappers.cbf.weight_adaptation.PredictorCorrector` per sub-env, on
    stacked arrays: its options from the single law; its state μ^f (N, c), ν^f (N, c, m)."""

    reports_viability = True

    def __init__(self, single: PredictorCorrector, num_envs: int, n_constituents: int, n_controls: int) -> None:
        self.single = single
        single.bind(n_constituents, n_controls)  # sizes P, Q, w_d from the single law's options (named errors)
        self.P, self.Q, self.desired = single.P, single.Q, single.desired
        self.mu_f = np.zeros((num_envs, n_constituents))
        self.nu_f = np.zeros((num_envs, n_constituents, n_controls))

    def reset(self, mask: np.ndarray) -> None:
        """μ^f = 0, ν^f = 0 for the resetting sub-envs (the single condition re-binds its law at reset)."""
        self.mu_f[mask] = 0.0
        self.nu_f[mask] = 0.0

    def _viability(self, st: BatchedState):
        """b_{2c+1} (6.40) and its derivatives (value, ∇_w, ∇²_ww, ∇_x, ∇_w∇_x) per sub-env, μ^f and ν^f held;
        the stacked form of :func:`wrappers.cbf.weight_adaptation.viability` with ∂/∂t = 0."""
        law, p, jet = self.single, st.k, st.jet
        alpha = st.alpha if law.viability_alpha is None else law.viability_alpha
        num, c = st.w.shape
        n = jet.x.shape[1]
        if law.viability_form == "per-constraint":  # the author's 1-D form: independent of w (docs/sources.md §7)
            sup = np.sum(np.maximum(jet.Lg * st.lower, jet.Lg * st.upper), axis=2)
            value = -1.0 + np.sum(np.exp(-(jet.a + sup + jet.h)), axis=1)
            return value, np.zeros((num, c)), np.zeros((num, c, c)), np.zeros((num, n)), np.zeros((num, c, n))
        H = st.value
        q = st.control_rate + np.einsum("nc,ncm->nm", st.grad_w, self.nu_f)
        # the maximizing vertex of sup q·u (σ = 0 at a kink, as the single law)
        sigma = np.where(q > 0, st.upper, np.where(q < 0, st.lower, 0.0))
        k = jet.a + np.einsum("ncm,nm->nc", jet.Lg, sigma)
        m = self.mu_f + np.einsum("ncm,nm->nc", self.nu_f, sigma)
        d1 = np.asarray(alpha.derivative(H), dtype=float)
        value = (
            law.eta + np.einsum("nc,nc->n", p.h, jet.a) + np.einsum("nc,nc->n", p.w, self.mu_f) - alpha(H) - st.sup_control(q)
        )
        grad_w = p.hw * k + p.ww * m + d1[:, None] * p.w
        d2 = _class_k_second_derivative(alpha, H)
        eye = np.eye(c)
        hess_ww = (p.hww * k + p.www * m + d1[:, None] * p.ww)[:, :, None] * eye - d2[:, None, None] * (p.w[:, :, None] * p.w[:, None, :])
        da_dx, dlg_dx = jet.second_order()
        dk_dx = da_dx + np.einsum("nijk,nj->nik", dlg_dx, sigma)  # ∂(a + 𝐋_g σ)/∂x
        # ∂(∇_w b)_i/∂h_l: diagonal part plus the α''-coupling through H (∂H/∂h_l = −p_h,l)
        D_h = (p.hhw * k + p.hww * m + d1[:, None] * p.hw)[:, :, None] * eye - d2[:, None, None] * (p.w[:, :, None] * p.h[:, None, :])
        grad_wx = np.einsum("nil,nlj->nij", D_h, jet.grad) + p.hw[:, :, None] * dk_dx
        db_dh = p.hh * k + p.hw * m + d1[:, None] * p.h
        grad_x = np.einsum("nl,nlj->nj", db_dh, jet.grad) + np.einsum("nl,nlj->nj", p.h, dk_dx)
        return value, grad_w, hess_ww, grad_x, grad_wx

    def rates(self, st: BatchedState) -> tuple[np.ndarray, np.ndarray, dict]:
        """(μ (N, c), ν (N, c, m), diagnostics) of (6.36)–(6.37): μ = −Φ_ww⁻¹(P·Φ_w + Φ_wx·f), ν = −Φ_ww⁻¹Φ_wx·g
        (Φ_wt = 0 for time-invariant constraints and a constant or h-valued w_d)."""
        law, jet = self.single, st.jet
        value, b_w, b_ww, b_x, b_wx = self._viability(st)
        inv_s = 1.0 / law.barrier
        w = st.w
        lo, hi = w - st.w_min, st.w_max - w
        if self.desired is None:  # J's w_d = h(x) (the author's 1-D code)
            Jw, Jwx = self.Q * (w - jet.h), -self.Q[:, None] * jet.grad
        else:
            Jw, Jwx = self.Q * (w - self.desired), np.zeros_like(jet.grad)
        Jww = np.diag(self.Q)
        barrier = law.viability_barrier
        y = np.maximum(-value - barrier.epsilon, law.floor)  # y = −b_{2c+1} − ε, floored (6.34)
        bb = -y
        log_y = np.log(y)
        scale = y ** (-barrier.power)
        r = (1.0 - barrier.power * log_y) * scale  # y·ψ'(y)
        qf = (barrier.power * (barrier.power + 1.0) * log_y - 2.0 * barrier.power - 1.0) * scale  # y²·ψ''(y)
        r1, b1 = r[:, None], bb[:, None]
        r2, q2, b2 = r[:, None, None], qf[:, None, None], bb[:, None, None]
        Phi_w = Jw - inv_s * (1.0 / lo - 1.0 / hi) - inv_s * (r1 * b_w) / b1
        diag = (1.0 / lo**2 + 1.0 / hi**2)[:, :, None] * np.eye(w.shape[1])
        Phi_ww = Jww + inv_s * diag - inv_s * (r2 * b_ww / b2 + q2 * (b_w[:, :, None] * b_w[:, None, :]) / b2**2)
        Phi_wx = Jwx - inv_s * (r2 * b_wx / b2 + q2 * (b_w[:, :, None] * b_x[:, None, :]) / b2**2)
        rhs = np.concatenate(
            [(self.P * Phi_w + np.einsum("nij,nj->ni", Phi_wx, jet.f))[:, :, None], np.einsum("nij,njm->nim", Phi_wx, jet.g)], axis=2
        )
        sol = self._solve(Phi_ww, rhs)
        eig = np.linalg.eigvalsh(0.5 * (Phi_ww + np.swapaxes(Phi_ww, 1, 2))).min(axis=1)
        return -sol[:, :, 0], -sol[:, :, 1:], {"b_viability": value, "phi_ww_min_eig": eig}

    @staticmethod
    def _solve(Phi_ww: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Φ_ww⁻¹·rhs per sub-env; least squares for a singular Φ_ww (the single law's fallback), sub-env by sub-env."""
        try:
            return np.linalg.solve(Phi_ww, rhs)
        except np.linalg.LinAlgError:
            out = np.empty_like(rhs)
            for i in range(len(rhs)):
                try:
                    out[i] = np.linalg.solve(Phi_ww[i], rhs[i])
                except np.linalg.LinAlgError:
                    out[i] = np.linalg.lstsq(Phi_ww[i], rhs[i], rcond=None)[0]
            return out

    def observe(self, mask: np.ndarray, mu: np.ndarray, nu: np.ndarray, dt: float) -> None:
        """The first-order filters μ^f, ν^f (exact discretization over the step) of the masked sub-envs."""
        k = 1.0 - np.exp(-self.single.bandwidth * dt)
        self.mu_f[mask] = self.mu_f[mask] + k * (mu[mask] - self.mu_f[mask])
        self.nu_f[mask] = self.nu_f[mask] + k * (nu[mask] - self.nu_f[mask])


class BatchedStaticWeights:
    """ẇ ≡ 0 (:class:`~wrappers.cbf.consolidated.StaticWeights`) for every sub-env."""

    reports_viability = False

    def __init__(self, single: StaticWeights, num_envs: int, n_constituents: int, n_controls: int) -> None:
        self.shape = (n_constituents, n_controls)

    def reset(self, mask: np.ndarray) -> None:
        """Stateless."""

    def rates(self, st: BatchedState) -> tuple[np.ndarray, np.ndarray, dict]:
        c, m = self.shape
        return np.zeros((len(st.w), c)), np.zeros((len(st.w), c, m)), {}

    def observe(self, mask: np.ndarray, mu: np.ndarray, nu: np.ndarray, dt: float) -> None:
        """Stateless."""


class PerSubEnvQPWeights:
    """The QP law (6.21)/(6.25) of :class:`~wrappers.cbf.qp_weight_adaptation.QPWeightAdaptation`, one copy of the
    single law (and of its warm-started weight-QP solver) per sub-env, each called on its sub-env's single
    :class:`~wrappers.cbf.consolidated.ConsolidatedState` (built by the single condition)."""

    reports_viability = False

    def __init__(self, single: QPWeightAdaptation, num_envs: int, n_constituents: int, n_controls: int, condition: ConsolidatedCBF) -> None:
        self.laws = [copy.deepcopy(single) for _ in range(num_envs)]
        for law in self.laws:
            law.solver.reset()  # a fresh solver per sub-env, as a fresh single filter has
        self.condition = condition

    def reset(self, mask: np.ndarray) -> None:
        """Stateless between steps apart from the solver's warm start, which the single law keeps across episodes too."""

    def rates(self, st: BatchedState) -> tuple[np.ndarray, np.ndarray, dict]:
        jet, mus, nus, status = st.jet, [], [], []
        for i, law in enumerate(self.laws):
            # the law reads no Δt: 0.0 fills the single state's slot
            single = self.condition.state(float(jet.t[i]), jet.x[i], jet.f[i], jet.g[i], 0.0, st.w[i])
            r = law.rates(single)
            mus.append(r.mu)
            nus.append(r.nu)
            status.append(r.diagnostics["weight_qp_status"])
        return np.array(mus), np.array(nus), {"weight_qp_status": np.array(status, dtype=object)}

    def observe(self, mask: np.ndarray, mu: np.ndarray, nu: np.ndarray, dt: float) -> None:
        """The law keeps no state the step changes (its observe is the protocol's no-op)."""


#: batched form of each single weight law, by exact type (a subclass that changes the law has none)
LAW_FORMS = {PredictorCorrector: BatchedPredictorCorrector, StaticWeights: BatchedStaticWeights, QPWeightAdaptation: PerSubEnvQPWeights}


class BatchedConsolidatedCBF:
    """The C-CBF-QP row (6.46) of :class:`~wrappers.cbf.consolidated.ConsolidatedCBF` for every sub-env; the weights
    ``w`` (N, c) and the law's state are per sub-env, reset on reset/autoreset and integrated after each step.

    After each step: ``w``, ``w_dot`` (ẇ of the last step, (N, c)), ``H`` (N,) and ``diagnostics`` (the law's,
    arrays over sub-envs) — what the single condition reports in ``info["safety"]["consolidated"]``."""

    def __init__(self, single: ConsolidatedCBF, num_envs: int) -> None:
        if single.substeps != 1:
            raise ConfigError(f"the batched c-cbf integrates ẇ in one Euler step per env step; got substeps={single.substeps}")
        if type(single.kernel) is not ExponentialKernel:
            raise ConfigError(f"the batched c-cbf has the exponential kernel φ = e^{{−wh}} only, got {type(single.kernel).__name__}")
        if type(single.adaptation) not in LAW_FORMS:
            raise ConfigError(f"weight law {type(single.adaptation).__name__} has no batched form (batched: predictor-corrector, static, qp)")
        self._single, self.num_envs = single, num_envs
        self.name, self.label, self.alpha = single.name, single.label, single.alpha
        self.w_min, self.w_max, self.w_lo, self.w_hi = single.w_min, single.w_max, single.w_lo, single.w_hi
        self.alpha_multiplier, self.row_scaling = single.alpha_multiplier, single.row_scaling
        #: Remark 6.2's w(0) correction runs on this copy of the single law (re-bound before each use, as at a single reset)
        self._init_law = copy.deepcopy(single.adaptation)

    def bind(self, spec, num_envs: int) -> None:
        single = self._single
        single.bind(spec)  # the single condition's checks: known deterministic model, w0 inside (w_min, w_max), row scaling
        self._constraints = single._constraints
        varying = [c.name for c in self._constraints if c.time_varying]
        if varying:
            raise ConfigError(f"the batched c-cbf has rows for time-invariant constraints only; {varying} vary in time")
        self.model = spec.model
        self._lower, self._upper = spec.input_bounds.lower, spec.input_bounds.upper
        c, m = len(self._constraints), self._lower.shape[0]
        form = LAW_FORMS[type(single.adaptation)]
        extra = (single,) if form is PerSubEnvQPWeights else ()
        self.law = form(single.adaptation, num_envs, c, m, *extra)
        if self.alpha_multiplier is not None:
            self.labels = (self.label,)
        self.w = np.tile(single._w0, (num_envs, 1))
        self.w_dot = np.zeros((num_envs, c))
        self.H = np.full(num_envs, np.nan)
        self.diagnostics: dict = {}
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def extra_variables(self):
        return () if self.alpha_multiplier is None else (self.alpha_multiplier,)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """New episodes of the masked sub-envs: the law's state cleared, w(0) = w0 corrected by Remark 6.2 (the
        single law's own ``initial_weights``, sub-env by sub-env), ẇ = 0."""
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        self.law.reset(mask)
        single, law = self._single, self._init_law
        c, m = len(self._constraints), self._lower.shape[0]
        for i in idx:
            xi = np.asarray(x[i], dtype=float)
            law.bind(c, m)
            st = single.state(float(t[i]), xi, self.model.f(xi), self.model.g(xi), 0.0, single._w0.copy())
            self.w[i] = np.clip(np.asarray(law.initial_weights(st), dtype=float), self.w_lo, self.w_hi)
        self.w_dot[idx] = 0.0
        self._last = None

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """One row per sub-env: (a (N, m), b (N,), H (N,)), or with the multiplier a of α(H) as an extra variable
        (a_u (N, 1, m), a_z (N, 1, 1), b (N, 1), H (N, 1))."""
        # far outside the safe set e^{−wh} overflows: the row is non-finite, the batched QP marks that sub-env
        # infeasible and the filter applies its fallback; observe() then keeps that sub-env's weights
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            jet = BatchedJet(self._constraints, self.model, t, x, f, g)
            st = BatchedState(jet, self.w, self.alpha, self._lower, self._upper, self.w_min, self.w_max)
            mu, nu, self.diagnostics = self.law.rates(st)
            self._last = (mu, nu)
            a = st.control_rate + np.einsum("nc,ncm->nm", st.grad_w, nu)
            H = st.value
            self.H = H
            drift = st.drift_rate + np.einsum("nc,nc->n", st.grad_w, mu)
            scale = self._row_scale()
            if self.alpha_multiplier is None:
                return scale[:, None] * a, scale * -(drift + self.alpha(H)), H
            # Ḣ + a·α(H) ≥ 0 with the multiplier a a decision variable (the author's code, docs/sources.md §8)
            return (scale[:, None] * a)[:, None], (scale * self.alpha(H))[:, None, None], (scale * -drift)[:, None], H[:, None]

    def _row_scale(self) -> np.ndarray:
        if self.row_scaling == "none":
            return np.ones(self.num_envs)
        return 1.0 / np.maximum(ROW_SCALE_FLOOR, np.abs(self.diagnostics["b_viability"]))

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """w ← clip(w + Δt·(μ + ν·u), [w_lo, w_hi]) for the sub-envs that stepped with finite rates, then the law's filters."""
        if self._last is None:
            return
        mu, nu = self._last
        self._last = None
        moved = stepped & np.all(np.isfinite(mu), axis=1) & np.all(np.isfinite(nu), axis=(1, 2))
        w_next = np.clip(self.w + dt * (mu + np.einsum("ncm,nm->nc", nu, u)), self.w_lo, self.w_hi)
        self.law.observe(moved, mu, nu, dt)
        self.w_dot[moved] = (w_next[moved] - self.w[moved]) / dt
        self.w[moved] = w_next[moved]
