"""The predictor–corrector interior-point weight adaptation of the C-CBF (thesis (6.28)–(6.45)).

The weights track the minimizer of the log-barrier function

    Φ(t, w, x) = J(t, w, x) − (1/s)·Σ_{j=1}^{2c+1} log(−b_j(t, w, x))                        (6.34)

with b_j = w_min − w_j (6.30), b_{j+c} = w_j − w_max (6.31) and the viability constraint

    b_{2c+1} = δ − sup_{u∈𝒰} q·u,   δ = η_μ + η_ν − ∂H/∂t − ∂H/∂x·f − ∂H/∂w·μ^f − α(H),         (6.40)–(6.41)
    q = ∂H/∂x·g + ∂H/∂w·ν^f  (= −(𝐋_gᵀp_h + ν^fᵀp_w), (6.42)),

where sup_{u∈𝒰} q·u = |q|ᵀu_max on the symmetric box (6.27). The law is

    ẇ = μ + ν·u,   μ = −Φ_ww⁻¹(P·Φ_w + Φ_wx·f + Φ_wt),   ν = −Φ_ww⁻¹·Φ_wx·g,                  (6.35)–(6.37)

and μ^f, ν^f are first-order low-pass filtered μ, ν (bandwidth ω_n) that break the algebraic loop
(6.38)–(6.39). Every derivative of b_{2c+1} is exact (chain rule through the kernel partials of
:class:`~wrappers.cbf.consolidated.ExponentialKernel` and the constituent jet), with μ^f, ν^f held
fixed over the step as the thesis does. The initial weights are corrected per Remark 6.2.

The cost J = ½(w − w_d)ᵀQ(w − w_d) is not stated by the thesis; w_d is a constant or, as in the
author's 1-D code, the constituent values h(x) (``desired_weights="constraint-values"``) — see
docs/consolidated.md §Weight adaptation.

Named options for the author's code's forms (docs/sources.md §7, §8), the thesis's form the default:
``viability_form="per-constraint"`` (the 1-D code's b_{2c+1}), ``viability_barrier="code"`` (the
code's b_{2c+1} term log(y)/y^p, y = −b_{2c+1} − ε, in place of log(−b_{2c+1}) in (6.34);
:class:`ViabilityBarrier`) and ``viability_alpha`` (the reach-avoid code's b_{2c+1} uses 1.0·H³
while its C-CBF row uses another α).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.class_k import ClassK
from wrappers.cbf.consolidated import (
    ConsolidatedState,
    WeightAdaptation,
    WeightRates,
    class_k_second_derivative,
    parse_consolidated_alpha,
)

DESIRED = "constraint-values"


@dataclass(frozen=True)
class ViabilityJet:
    """b_{2c+1} (6.40) and its derivatives in w, x, t at one (t, w, x) with μ^f, ν^f fixed."""

    value: float
    grad_w: np.ndarray  # (c,)
    hess_ww: np.ndarray  # (c, c)
    grad_x: np.ndarray  # (n,)
    grad_t: float
    grad_wx: np.ndarray  # (c, n) = ∂(∇_w b)/∂x
    grad_wt: np.ndarray  # (c,)   = ∂(∇_w b)/∂t


def viability(state: ConsolidatedState, mu_f: np.ndarray, nu_f: np.ndarray, eta: float, second_order: bool = True,
              alpha: ClassK | None = None) -> ViabilityJet:
    """b_{2c+1} (6.40) with exact derivatives; ``alpha`` is the α(H) of (6.41) (default: the state's,
    i.e. the C-CBF row's α, as the thesis writes it).

    With φ-partials p (of (6.44)–(6.45)), k_i = a_i + σ·(𝐋_g)_i and m_i = μ^f_i + σ·ν^f_i
    (σ_j the maximizing box vertex of sup q·u, piecewise constant):
    b = η + Σ p_h a + Σ p_w μ^f − α(H) − sup q·u,   ∂b/∂w_i = p_hw,i k_i + p_ww,i m_i + α'(H) p_w,i,
    ∂b/∂h_l = p_hh,l k_l + p_hw,l m_l + α'(H) p_h,l,   ∂b/∂a_l = p_h,l,   ∂b/∂(𝐋_g)_l = p_h,l σ.
    """
    p, jet = state.k, state.jet
    alpha = state.alpha if alpha is None else alpha
    H = state.value
    q = state.control_rate + state.grad_w @ nu_f
    # the maximizing vertex; at q_j = 0 (a kink of sup q·u) the subgradient 0 keeps symmetric problems symmetric
    sigma = np.where(q > 0, state.upper, np.where(q < 0, state.lower, 0.0))
    k = jet.a + jet.Lg @ sigma
    m = mu_f + nu_f @ sigma
    d1 = float(alpha.derivative(H))
    value = eta + float(p.h @ jet.a) + float(p.w @ mu_f) - float(alpha(H)) - state.sup_control(q)
    grad_w = p.hw * k + p.ww * m + d1 * p.w
    if not second_order:
        z = np.zeros(0)
        return ViabilityJet(value, grad_w, np.zeros((0, 0)), z, 0.0, np.zeros((0, 0)), z)
    d2 = class_k_second_derivative(alpha, H)
    hess_ww = np.diag(p.hww * k + p.www * m + d1 * p.ww) - d2 * np.outer(p.w, p.w)
    so = jet.second_order()
    dLs_dx = np.einsum("ijk,j->ik", so["dLg_dx"], sigma)  # ∂(𝐋_g σ)/∂x, (c, n)
    dk_dx = so["da_dx"] + dLs_dx
    dk_dt = so["da_dt"] + so["dLg_dt"] @ sigma
    # ∂(∇_w b)_i/∂h_l: diagonal part plus the α''-coupling through H (∂H/∂h_l = −p_h,l)
    D_h = np.diag(p.hhw * k + p.hww * m + d1 * p.hw) - d2 * np.outer(p.w, p.h)
    grad_wx = D_h @ jet.grad + p.hw[:, None] * dk_dx
    grad_wt = D_h @ jet.ht + p.hw * dk_dt
    db_dh = p.hh * k + p.hw * m + d1 * p.h
    grad_x = db_dh @ jet.grad + p.h @ dk_dx
    grad_t = float(db_dh @ jet.ht + p.h @ dk_dt)
    return ViabilityJet(value, grad_w, hess_ww, grad_x, grad_t, grad_wx, grad_wt)


def per_constraint_viability(state: ConsolidatedState) -> ViabilityJet:
    """The author's 1-D code's b_{2c+1} (docs/sources.md §7): −1 + Σ_i e^{−v_i} with
    v_i = ∂h_i/∂t + L_f h_i + sup_u L_g h_i·u + h_i, each constituent's own viability margin.

    It does not depend on w, so in Φ (6.34) it shifts the value only: its w-derivatives are zero.
    """
    jet = state.jet
    sup = np.sum(np.maximum(jet.Lg * state.lower, jet.Lg * state.upper), axis=1)
    value = -1.0 + float(np.sum(np.exp(-(jet.a + sup + jet.h))))
    c, n = jet.h.shape[0], jet.x.shape[0]
    return ViabilityJet(value, np.zeros(c), np.zeros((c, c)), np.zeros(n), 0.0, np.zeros((c, n)), np.zeros(c))


VIABILITY_FORMS = ("thesis", "per-constraint")
VIABILITY_BARRIERS = ("thesis", "code")


class ViabilityBarrier:
    """The b_{2c+1} term of Φ (6.34): −(1/s)·ψ(y) with y = −b_{2c+1} − ε and ψ(y) = log(y)/y^p.

    p = 0, ε = 0 is the thesis's log(−b_{2c+1}) (6.34). The author's code uses p = 3, ε = 0.1 (1-D,
    docs/sources.md §7) and an exponent 5 with ε = 10⁻⁶ (reach-avoid, docs/sources.md §8). For p > 0
    ψ is not monotone: −ψ is smallest at y = e^{1/p}, so that term pulls −b_{2c+1} toward ε + e^{1/p}
    instead of pushing it ever further from 0, and −ψ is convex only for y < e^{(2p+1)/(p(p+1))}
    (Assumption 6.1's convexity of Φ can then fail; the diagnostics report the smallest eigenvalue).

    y·ψ'(y) = y^{−p}(1 − p·log y),   y²·ψ''(y) = y^{−p}(p(p+1)·log y − 2p − 1)  (for p = 0: 1 and −1).
    """

    def __init__(self, power: float = 0.0, epsilon: float = 0.0) -> None:
        if power < 0 or epsilon < 0:
            raise ConfigError(f"viability barrier power and epsilon must be ≥ 0, got power={power}, epsilon={epsilon}")
        self.power, self.epsilon = float(power), float(epsilon)

    def argument(self, b: float) -> float:
        """y = −b − ε (≤ 0 outside the barrier's domain)."""
        return -b - self.epsilon

    def value(self, y: float) -> float:
        return float(np.log(y)) * y ** (-self.power)

    def factors(self, y: float) -> tuple[float, float]:
        """(y·ψ'(y), y²·ψ''(y)): exactly (1, −1) for the thesis's logarithm, so its Φ derivatives are the
        textbook ∇b/b, ∇b∇bᵀ/b² forms to the last bit."""
        p, log_y = self.power, float(np.log(y))
        scale = y ** (-p)
        return (1.0 - p * log_y) * scale, (p * (p + 1.0) * log_y - 2.0 * p - 1.0) * scale


def _diagonal(name: str, value, c: int) -> np.ndarray:
    v = np.broadcast_to(np.asarray(value, dtype=float), (c,)).copy()
    if np.any(v < 0):
        raise ConfigError(f"predictor-corrector {name} must be non-negative, got {value}")
    return v


class PredictorCorrector(WeightAdaptation):
    """The predictor–corrector interior-point law (6.35)–(6.37) with the viability constraint (6.40).

    Parameters (thesis symbols): ``gain`` P (scalar or diagonal, (6.36)), ``barrier`` s (6.34),
    ``cost_weights`` Q and ``desired_weights`` w_d of J, ``eta_mu``/``eta_nu`` η_μ, η_ν
    (Assumption 6.3), ``filter_bandwidth`` ω_n of the first-order filters for μ^f, ν^f,
    ``viability_floor``: −b_{2c+1} is floored at this value inside the logarithm when the
    viability constraint is violated (log(−b) is undefined there; the step's diagnostics report the
    true b_{2c+1}), ``init_margin``/``init_iterations``/``init_step``: Remark 6.2's correction of w(0)
    (descend b_{2c+1} in w until b_{2c+1} ≤ −init_margin; Φ itself is undefined outside 𝒲),
    ``viability_form``: ``"thesis"`` (6.40) or ``"per-constraint"`` (the author's 1-D code,
    :func:`per_constraint_viability`; docs/sources.md §7), ``viability_barrier``:
    ``"thesis"`` (log(−b_{2c+1}) in (6.34)) or ``"code"`` (:class:`ViabilityBarrier` with
    ``barrier_power`` p and ``barrier_epsilon`` ε, which only that form reads), ``viability_alpha``:
    the α(H) of δ (6.41) as a class-K spec (default None: the C-CBF row's α, as in the thesis).
    """

    name = "predictor-corrector"
    reports_viability = True

    def __init__(
        self,
        gain: float | list = 100.0,
        barrier: float = 1.0,
        cost_weights: float | list = 1.0,
        desired_weights: float | list | str = DESIRED,
        eta_mu: float = 0.01,
        eta_nu: float = 0.01,
        filter_bandwidth: float = 50.0,
        viability_floor: float = 1e-6,
        init_margin: float = 0.1,
        init_iterations: int = 1000,
        init_step: float = 0.1,
        viability_form: str = "thesis",
        viability_barrier: str = "thesis",
        barrier_power: float | None = None,
        barrier_epsilon: float | None = None,
        viability_alpha: str | None = None,
    ) -> None:
        if not barrier > 0:
            raise ConfigError(f"barrier parameter s must be positive (6.34), got {barrier}")
        if not filter_bandwidth > 0:
            raise ConfigError(f"filter_bandwidth must be positive, got {filter_bandwidth}")
        if eta_mu < 0 or eta_nu < 0:
            raise ConfigError("η_μ, η_ν must be non-negative (Assumption 6.3)")
        if not viability_floor > 0:
            raise ConfigError(f"viability_floor must be positive, got {viability_floor}")
        if viability_form not in VIABILITY_FORMS:
            raise ConfigError(f"viability_form must be one of {VIABILITY_FORMS}, got {viability_form!r}")
        self.viability_form = viability_form
        if viability_barrier not in VIABILITY_BARRIERS:
            raise ConfigError(f"viability_barrier must be one of {VIABILITY_BARRIERS}, got {viability_barrier!r}")
        if viability_barrier == "thesis" and (barrier_power is not None or barrier_epsilon is not None):
            raise ConfigError("barrier_power and barrier_epsilon shape the code's b_{2c+1} term: set viability_barrier='code'")
        # the code form's defaults are the 1-D code's p = 3, ε = 0.1 (docs/sources.md §7)
        self.viability_barrier = (
            ViabilityBarrier() if viability_barrier == "thesis"
            else ViabilityBarrier(3.0 if barrier_power is None else barrier_power, 0.1 if barrier_epsilon is None else barrier_epsilon)
        )
        self.viability_alpha = None if viability_alpha is None else parse_consolidated_alpha(viability_alpha)
        if isinstance(desired_weights, str) and desired_weights != DESIRED:
            raise ConfigError(f"desired_weights must be numbers or {DESIRED!r}, got {desired_weights!r}")
        self.gain_value, self.cost_value, self.desired_value = gain, cost_weights, desired_weights
        self.barrier, self.eta = float(barrier), float(eta_mu) + float(eta_nu)
        self.bandwidth, self.floor = float(filter_bandwidth), float(viability_floor)
        self.init_margin, self.init_iterations, self.init_step = float(init_margin), int(init_iterations), float(init_step)

    def bind(self, n_constituents: int, n_controls: int) -> None:
        c = n_constituents
        self.P = _diagonal("gain", self.gain_value, c)
        if not np.all(self.P > 0):
            raise ConfigError(f"the gain P must be positive definite (6.36), got {self.gain_value}")
        self.Q = _diagonal("cost_weights", self.cost_value, c)
        self.desired = None if isinstance(self.desired_value, str) else _diagonal("desired_weights", self.desired_value, c)
        self.mu_f = np.zeros(c)
        self.nu_f = np.zeros((c, n_controls))

    # -- Φ and its derivatives ------------------------------------------------------------------
    def _cost_terms(self, state: ConsolidatedState):
        """∇_w J, ∇_ww J, ∇_wx J, ∇_wt J of J = ½(w − w_d)ᵀQ(w − w_d)."""
        jet = state.jet
        if self.desired is None:
            wd, dwd_dx, dwd_dt = jet.h, jet.grad, jet.ht
        else:
            wd, dwd_dx, dwd_dt = self.desired, np.zeros_like(jet.grad), np.zeros_like(jet.h)
        return self.Q * (state.w - wd), np.diag(self.Q), -self.Q[:, None] * dwd_dx, -self.Q * dwd_dt

    def _viability(self, state: ConsolidatedState, second_order: bool = True) -> ViabilityJet:
        if self.viability_form == "per-constraint":
            return per_constraint_viability(state)
        return viability(state, self.mu_f, self.nu_f, self.eta, second_order, self.viability_alpha)

    def objective(self, state: ConsolidatedState) -> float:
        """Φ(t, w, x) of (6.34) at this step (μ^f, ν^f held), +∞ outside 𝒲."""
        y = self.viability_barrier.argument(self._viability(state, second_order=False).value)
        w = state.w
        lo, hi = w - state.w_min, state.w_max - w
        if (y <= 0 and self.viability_form == "thesis") or np.any(lo <= 0) or np.any(hi <= 0):
            return float("inf")
        wd = state.jet.h if self.desired is None else self.desired
        J = 0.5 * float(np.sum(self.Q * (w - wd) ** 2))
        psi = self.viability_barrier.value(max(y, self.floor))
        return J - (float(np.sum(np.log(lo)) + np.sum(np.log(hi))) + psi) / self.barrier

    def barrier_derivatives(self, state: ConsolidatedState, b: ViabilityJet):
        """(Φ_w, Φ_ww, Φ_wx, Φ_wt) of (6.34) at this step.

        The b_{2c+1} term −(1/s)ψ(y), y = −b − ε (dy/db = −1), written with β = −y (= b_{2c+1} for the
        thesis's ε = 0), r = yψ'(y) and q = y²ψ''(y): ∇_w = −(1/s)·r∇b/β and
        ∇_w∇_z = −(1/s)(r·∇_w∇_z b/β + q·∇_w b ∇_z bᵀ/β²) for z ∈ {w, x, t}; y is floored at
        ``viability_floor`` outside the domain (the derivatives are then those at the floor).
        """
        inv_s = 1.0 / self.barrier
        w = state.w
        lo, hi = w - state.w_min, state.w_max - w
        Jw, Jww, Jwx, Jwt = self._cost_terms(state)
        y = max(self.viability_barrier.argument(b.value), self.floor)
        bb = -y
        r, q = self.viability_barrier.factors(y)
        Phi_w = Jw - inv_s * (1.0 / lo - 1.0 / hi) - inv_s * (r * b.grad_w) / bb
        Phi_ww = Jww + inv_s * np.diag(1.0 / lo**2 + 1.0 / hi**2) - inv_s * (r * b.hess_ww / bb + q * np.outer(b.grad_w, b.grad_w) / bb**2)
        Phi_wx = Jwx - inv_s * (r * b.grad_wx / bb + q * np.outer(b.grad_w, b.grad_x) / bb**2)
        Phi_wt = Jwt - inv_s * (r * b.grad_wt / bb + q * b.grad_w * b.grad_t / bb**2)
        return Phi_w, Phi_ww, Phi_wx, Phi_wt

    def rates(self, state: ConsolidatedState) -> WeightRates:
        b = self._viability(state)
        Phi_w, Phi_ww, Phi_wx, Phi_wt = self.barrier_derivatives(state, b)
        jet = state.jet
        rhs_mu = self.P * Phi_w + Phi_wx @ jet.f + Phi_wt
        rhs_nu = Phi_wx @ jet.g
        try:
            sol = np.linalg.solve(Phi_ww, np.column_stack([rhs_mu, rhs_nu]))
        except np.linalg.LinAlgError:
            sol = np.linalg.lstsq(Phi_ww, np.column_stack([rhs_mu, rhs_nu]), rcond=None)[0]
        mu, nu = -sol[:, 0], -sol[:, 1:]
        eig = float(np.linalg.eigvalsh(0.5 * (Phi_ww + Phi_ww.T)).min())
        return WeightRates(mu, nu, {"b_viability": b.value, "phi_ww_min_eig": eig})

    def observe(self, state: ConsolidatedState, rates: WeightRates, u: np.ndarray, dt: float) -> None:
        """First-order low-pass filters μ^f, ν^f (exact discretization over the step)."""
        k = 1.0 - np.exp(-self.bandwidth * dt)
        self.mu_f = self.mu_f + k * (rates.mu - self.mu_f)
        self.nu_f = self.nu_f + k * (rates.nu - self.nu_f)

    # -- Remark 6.2 ---------------------------------------------------------------------------
    def initial_weights(self, state: ConsolidatedState) -> np.ndarray:
        """Correct w(0) into Int(𝒲(0)): descend b_{2c+1} in w (backtracking) until b ≤ −init_margin."""
        lo, hi = 1.01 * state.w_min, 0.99 * state.w_max
        w = np.clip(state.w, lo, hi)
        if self.viability_form == "per-constraint":  # that b_{2c+1} does not depend on w: nothing to correct
            return w
        make = lambda v: ConsolidatedState(state.jet, v, state.kernel, state.alpha, state.lower, state.upper,
                                           state.w_min, state.w_max, state.dt)
        b = viability(make(w), self.mu_f, self.nu_f, self.eta, second_order=False, alpha=self.viability_alpha)
        step = self.init_step
        for _ in range(self.init_iterations):
            if b.value <= -self.init_margin:
                break
            trial = np.clip(w - step * b.grad_w / max(1.0, float(np.linalg.norm(b.grad_w))), lo, hi)
            bt = viability(make(trial), self.mu_f, self.nu_f, self.eta, second_order=False, alpha=self.viability_alpha)
            if bt.value < b.value:
                w, b, step = trial, bt, step * 1.5
            else:
                step *= 0.5
                if step < 1e-9:
                    break
        return w
