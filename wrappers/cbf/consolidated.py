"""Consolidated CBFs (thesis Ch. 6): one barrier H from many constraints, with adapted weights.

The C-CBF candidate (6.18) consolidates c constraint functions h_i into

    H(t, w, x) = 1 − Σ_i φ(h_i(t, x), w_i),                                              (6.18)

with φ of class 𝓛𝓛, φ(0, s) = φ(r, 0) = 1 (default φ(h, w) = e^{−wh}). Its zero super-level set
lies inside every S_i while w > 0. The weights w are *filter state*: a
:class:`WeightAdaptation` law states ẇ = μ + ν·u (6.15), control-affine so that the C-CBF
condition (6.14) stays one linear QP row,

    (∂H/∂x·g + ∂H/∂w·ν)·u ≥ −(∂H/∂t + ∂H/∂x·f + ∂H/∂w·μ + α(H)),              (6.14), (6.46)

and the condition integrates w after every env step.

This module holds the mathematics every adaptation law shares:

* :class:`ExponentialKernel` — φ and its partials up to third order;
* :class:`ConstituentJet` — per step, h_i, ∂h_i/∂x, ∂h_i/∂t, the drift rates L_t + L_f, the
  control matrix 𝐋_g (6.43) and (on demand) their x- and t-derivatives;
* :class:`ConsolidatedState` — H, its exact derivatives in x, w, t and the kernel partials (the
  second-order terms of (6.35)–(6.37) are built from these by the adaptation law), for one (t, x, w);
* :class:`WeightAdaptation` — the pluggable law (predictor–corrector (6.35)–(6.37) in
  :mod:`wrappers.cbf.weight_adaptation`; other laws, e.g. the QP law (6.25), plug in the same way);
* :class:`ConsolidatedCBF` — the C-CBF-QP row (6.46) as a stateful :class:`Condition`.

Time-varying constraints need ∂²h/∂t∂x and ∂²h/∂t² for the second-order jet; a constraint
provides them as methods ``time_grad(t, x)`` and ``second_time_derivative(t, x)``
(:class:`safe_envs.constraints.reach_set.ShrinkingReachSet` does).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError, MissingModelTermError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, Measurement, StepContext
from wrappers.cbf.class_k import ClassK, Cubic, Linear, parse_class_k
from wrappers.cbf.step_rows import StepRows
from wrappers.float_step import FloatRows


# --------------------------------------------------------------------------- class-K helpers
class Power(ClassK):
    """α(H) = k·H^p for odd integer p ≥ 1 (the author's reach-avoid code uses p = 5)."""

    def __init__(self, gain: float = 1.0, power: int = 3) -> None:
        if not gain > 0:
            raise ConfigError(f"class-K gain must be positive, got {gain}")
        if int(power) != power or power < 1 or power % 2 == 0:
            raise ConfigError(f"class-K power must be an odd integer ≥ 1, got {power}")
        self.gain, self.power = float(gain), int(power)

    def __call__(self, h):
        return self.gain * h**self.power

    def derivative(self, h):
        return self.gain * self.power * h ** (self.power - 1)

    def second_derivative(self, h):
        p = self.power
        return self.gain * p * (p - 1) * h ** (p - 2) if p > 1 else 0.0 * h

    def __repr__(self) -> str:
        return f"Power({self.gain}, {self.power})"


def parse_consolidated_alpha(spec) -> ClassK:
    """α from config: what :func:`parse_class_k` accepts, plus ``"power<p>:<gain>"`` (k·H^p, p odd)."""
    if isinstance(spec, str) and spec.startswith("power"):
        kind, _, gain = spec.partition(":")
        try:
            power = int(kind[len("power"):])
        except ValueError:
            raise ConfigError(f"class-K {spec!r}: write power<p>:<gain>, e.g. 'power5:0.9'") from None
        return Power(float(gain) if gain else 1.0, power)
    return parse_class_k(spec)


def class_k_second_derivative(alpha: ClassK, h: float) -> float:
    """α''(h) — needed by ∇²_w of the viability function (6.40) through α(H)."""
    if hasattr(alpha, "second_derivative"):
        return float(alpha.second_derivative(h))
    if isinstance(alpha, Linear):
        return 0.0
    if isinstance(alpha, Cubic):
        return 6.0 * alpha.gain * h
    raise ConfigError(f"{alpha!r}: the C-CBF adaptation needs α''(H); use Linear, Cubic or Power")


# --------------------------------------------------------------------------- kernel φ(h, w)
@dataclass(frozen=True)
class KernelPartials:
    """φ and its partial derivatives at (h, w), elementwise over the c constituents."""

    phi: np.ndarray
    h: np.ndarray  # ∂φ/∂h      (p_h of (6.44))
    w: np.ndarray  # ∂φ/∂w      (p_w of (6.45))
    hh: np.ndarray
    hw: np.ndarray
    ww: np.ndarray
    hhw: np.ndarray
    hww: np.ndarray
    www: np.ndarray


class ExponentialKernel:
    """φ(h, w) = e^{−wh}, the thesis's choice for every case study (§6.4.1)."""

    name = "exponential"

    def partials(self, h: np.ndarray, w: np.ndarray) -> KernelPartials:
        e = np.exp(-w * h)
        wh = w * h
        return KernelPartials(
            phi=e,
            h=-w * e,
            w=-h * e,
            hh=w * w * e,
            hw=(wh - 1.0) * e,
            ww=h * h * e,
            hhw=w * (2.0 - wh) * e,
            hww=h * (2.0 - wh) * e,
            www=-(h**3) * e,
        )


# --------------------------------------------------------------------------- constituent jet
@dataclass
class ConstituentJet:
    """The constituents' values and Lie terms at one (t, x), shared by H and the adaptation law.

    First order (always): h (c,), grad (c, n), ht = ∂h/∂t (c,), a = L_t + L_f (c,) and
    Lg = 𝐋_g (c, m) of (6.43). Second order (:meth:`second_order`, computed once on demand):
    hess (c, n, n), grad_ht = ∂²h/∂t∂x (c, n), htt (c,), da_dx (c, n), da_dt (c,),
    dLg_dx (c, m, n) and dLg_dt (c, m).
    """

    t: float
    x: np.ndarray
    f: np.ndarray
    g: np.ndarray
    h: np.ndarray
    grad: np.ndarray
    ht: np.ndarray
    a: np.ndarray
    Lg: np.ndarray
    constraints: tuple = field(repr=False, default=())
    model: object = field(repr=False, default=None)
    g_columns: np.ndarray | None = field(repr=False, default=None)  # the decided controls (None: all)
    _second: dict | None = field(repr=False, default=None)

    @classmethod
    def evaluate(cls, constraints: Sequence, model, t: float, x: np.ndarray, f: np.ndarray, g: np.ndarray,
                 g_columns: np.ndarray | None = None) -> "ConstituentJet":
        grad = np.array([c.grad(t, x) for c in constraints], dtype=float)
        h = np.array([c.value(t, x) for c in constraints], dtype=float)
        ht = np.array([c.time_derivative(t, x) if c.time_varying else 0.0 for c in constraints], dtype=float)
        return cls(t=t, x=np.asarray(x, float), f=f, g=g, h=h, grad=grad, ht=ht, a=ht + grad @ f, Lg=grad @ g,
                   constraints=tuple(constraints), model=model, g_columns=g_columns)

    def second_order(self) -> dict:
        """The x- and t-derivatives of h, ∂h/∂t, a and 𝐋_g that (6.36)–(6.37) need (exact)."""
        if self._second is not None:
            return self._second
        t, x, cons = self.t, self.x, self.constraints
        hess = np.array([c.hessian(t, x) for c in cons], dtype=float)
        n = x.shape[0]
        grad_ht = np.zeros((len(cons), n))
        htt = np.zeros(len(cons))
        for i, c in enumerate(cons):
            if c.time_varying:
                if not (hasattr(c, "time_grad") and hasattr(c, "second_time_derivative")):
                    raise MissingModelTermError(
                        f"constraint {c.name!r} is time-varying: the C-CBF adaptation needs its "
                        "time_grad (∂²h/∂t∂x) and second_time_derivative (∂²h/∂t²)"
                    )
                grad_ht[i] = c.time_grad(t, x)
                htt[i] = float(c.second_time_derivative(t, x))
        Jf = self.model.f_jacobian(x)
        Jg = self.model.g_jacobian(x)  # [i, j, k] = ∂g_ij/∂x_k
        if self.g_columns is not None:
            Jg = Jg[:, self.g_columns, :]
        # a_i = ∂h_i/∂t + ∇h_i·f  ⇒  ∂a_i/∂x = ∇(∂h_i/∂t) + ∇²h_i f + J_fᵀ∇h_i
        da_dx = grad_ht + np.einsum("ikl,k->il", hess, self.f) + self.grad @ Jf
        da_dt = htt + grad_ht @ self.f
        # (𝐋_g)_ij = ∇h_i·g_{:,j}  ⇒  ∂/∂x_k = Σ_l ∂²h_i/∂x_l∂x_k g_lj + Σ_l ∂_l h_i ∂g_lj/∂x_k
        dLg_dx = np.einsum("ilk,lj->ijk", hess, self.g) + np.einsum("il,ljk->ijk", self.grad, Jg)
        dLg_dt = grad_ht @ self.g
        self._second = dict(hess=hess, grad_ht=grad_ht, htt=htt, da_dx=da_dx, da_dt=da_dt, dLg_dx=dLg_dx, dLg_dt=dLg_dt)
        return self._second


# --------------------------------------------------------------------------- H and its derivatives
class ConsolidatedState:
    """H (6.18) and its exact derivatives at one (t, x, w); everything a weight law reads.

    With p_h = ∂φ/∂h (6.44), p_w = ∂φ/∂w (6.45):
    ∂H/∂x = −p_hᵀ∇h, ∂H/∂t = −p_hᵀ∂h/∂t, ∂H/∂w = −p_w, ∂H/∂x·g = −p_hᵀ𝐋_g (proof of Thm 6.2).
    """

    def __init__(self, jet: ConstituentJet, w: np.ndarray, kernel: ExponentialKernel, alpha: ClassK,
                 lower: np.ndarray, upper: np.ndarray, w_min: float, w_max: float, dt: float) -> None:
        self.jet, self.kernel, self.alpha = jet, kernel, alpha
        self.w = np.asarray(w, dtype=float)
        self.lower, self.upper = lower, upper  # input bounds of the decided controls, 𝒰 (6.27)
        self.w_min, self.w_max, self.dt = w_min, w_max, dt
        self.k = kernel.partials(jet.h, self.w)

    @property
    def t(self) -> float:
        return self.jet.t

    @property
    def x(self) -> np.ndarray:
        return self.jet.x

    @property
    def value(self) -> float:
        return 1.0 - float(np.sum(self.k.phi))

    @property
    def grad_x(self) -> np.ndarray:
        return -self.k.h @ self.jet.grad

    @property
    def grad_t(self) -> float:
        return -float(self.k.h @ self.jet.ht)

    @property
    def grad_w(self) -> np.ndarray:
        return -self.k.w

    @property
    def drift_rate(self) -> float:
        """∂H/∂t + ∂H/∂x·f = −p_hᵀ(L_t + L_f)."""
        return -float(self.k.h @ self.jet.a)

    @property
    def control_rate(self) -> np.ndarray:
        """∂H/∂x·g = −p_hᵀ𝐋_g, shape (m,)."""
        return -self.k.h @ self.jet.Lg

    def sup_control(self, c: np.ndarray) -> float:
        """sup_{u∈𝒰} c·u over the input box; |c|ᵀu_max for the symmetric box of (6.27)."""
        return float(np.sum(np.maximum(c * self.lower, c * self.upper)))


# --------------------------------------------------------------------------- weight adaptation protocol
@dataclass(frozen=True)
class WeightRates:
    """ẇ = μ + ν·u (6.15): drift μ (c,), input part ν (c, m), and the law's diagnostics."""

    mu: np.ndarray
    nu: np.ndarray
    diagnostics: dict = field(default_factory=dict)


class WeightAdaptation(abc.ABC):
    """A control-affine weight adaptation law ẇ = μ(t, w, x) + ν(t, w, x)·u (6.15).

    The :class:`ConsolidatedCBF` calls, per episode, :meth:`bind` once (with the number of
    constituents c and controls m), :meth:`initial_weights` at reset; per step, :meth:`rates`
    while building the QP row, then :meth:`observe` with the applied control after the env step
    (filters, integrators and other law state update there). The condition owns w: it integrates
    ẇ by forward Euler over the step and keeps w inside [w_min, w_max].
    """

    #: short name used in diagnostics
    name: str = "weight-adaptation"
    #: whether :meth:`rates` reports a viability value ``diagnostics["b_viability"]`` (b_{2c+1} of (6.40))
    reports_viability: bool = False

    def bind(self, n_constituents: int, n_controls: int) -> None:
        """Check and size the law's parameters; reset its internal state."""

    def initial_weights(self, state: ConsolidatedState) -> np.ndarray:
        """w(0) for the episode, given the state built with the configured w0 (default: w0)."""
        return state.w

    @abc.abstractmethod
    def rates(self, state: ConsolidatedState) -> WeightRates:
        """μ and ν at this step."""

    def observe(self, state: ConsolidatedState, rates: WeightRates, u: np.ndarray, dt: float) -> None:
        """Called once after the env step with the control applied over it."""


class StaticWeights(WeightAdaptation):
    """ẇ ≡ 0: a C-CBF with fixed weights (the non-adaptive baseline of Problem 6.1)."""

    name = "static"

    def rates(self, state):
        c, m = state.w.shape[0], state.jet.Lg.shape[1]
        return WeightRates(np.zeros(c), np.zeros((c, m)))


# --------------------------------------------------------------------------- the C-CBF-QP condition
ROW_SCALINGS = ("none", "viability")
#: the smallest |b_{2c+1}| the ``"viability"`` row scaling divides by (the author's 1-D code, docs/sources.md §7)
ROW_SCALE_FLOOR = 1e-6


class ConsolidatedCBF(Condition):
    """The C-CBF condition (6.14) as one QP row of the C-CBF-QP (6.46); weights are filter state.

    Row: (∂H/∂x·g + ∂H/∂w·ν)·u ≥ −(∂H/∂t + ∂H/∂x·f + ∂H/∂w·μ + α(H)), with (μ, ν) from the
    adaptation law. After each env step w ← clip(w + Δt·(μ + ν·u), [w_lo, w_hi]) where
    w_lo = (1 + bound_margin)·w_min and w_hi = (1 − bound_margin)·w_max keep w strictly inside the
    bounds the log-barrier of (6.34) needs.

    ``alpha_multiplier`` (the author's code, docs/sources.md §8): the row becomes
    Ḣ + a·α(H) ≥ 0 with a ∈ [lower, upper] a QP variable of cost ½·weight·(a − target)² — a
    relaxation (any row is feasible while H > 0 and a may grow), without the thesis's guarantee.

    ``row_scaling`` (the author's 1-D code, docs/sources.md §7): ``"none"`` (the thesis's row) or
    ``"viability"``, the whole row divided by max(10⁻⁶, |b_{2c+1}|) with b_{2c+1} the law's viability
    value (a law reporting none is rejected at bind). A positive factor leaves the feasible set and a
    feasible QP's solution unchanged; it changes what the filter's slack fallback trades off when the
    row is infeasible (slack in units of the scaled row).

    ``rows(...).extra["consolidated"]`` carries w, ẇ (of the previous step), H, the row scale and the
    law's diagnostics (e.g. b_{2c+1} (6.40)).

    The row is a pure function of the step: :meth:`rows` computes it once per (t, x, u_nominal, Δt)
    between two :meth:`observe` calls and returns that same row when asked again
    (:class:`~wrappers.cbf.step_rows.StepRows`: the filter's float step asks first and the general
    path again when the float step's QP was not solved). Asking again must not re-run the law: the QP
    law (6.25) warm-starts its own solver, so a second solve in one step would change later steps.
    :meth:`float_rows` hands the same numbers to the float step (:mod:`wrappers.float_step`) as
    lists, so both paths solve the same QP.
    """

    name = "ccbf"
    #: the filter copies ``rows(...).extra`` into ``info["safety"]``
    reports_extra = True

    def __init__(
        self,
        adaptation: WeightAdaptation,
        w0: float | Sequence[float] = 1.0,
        alpha: ClassK | None = None,
        constraint_names: Sequence[str] | None = None,
        w_min: float = 0.01,
        w_max: float = 50.0,
        bound_margin: float = 0.01,
        kernel: ExponentialKernel | None = None,
        substeps: int = 1,
        alpha_multiplier: DecisionVariable | None = None,
        row_scaling: str = "none",
    ) -> None:
        if not 0 < w_min < w_max:
            raise ConfigError(f"c-cbf weights need 0 < w_min < w_max, got w_min={w_min}, w_max={w_max}")
        if not 0 <= bound_margin < 0.5:
            raise ConfigError(f"bound_margin must be in [0, 0.5), got {bound_margin}")
        if int(substeps) < 1:
            raise ConfigError(f"substeps must be a positive integer, got {substeps}")
        if row_scaling not in ROW_SCALINGS:
            raise ConfigError(f"c-cbf row_scaling must be one of {ROW_SCALINGS}, got {row_scaling!r}")
        self.substeps = int(substeps)
        self.row_scaling = row_scaling
        #: the row's label in ``info["safety"]``
        self.label = f"{self.name}:H"
        #: the author's code's relaxation: α(H) multiplied by a QP variable a ≥ 0 pulled toward a target
        self.alpha_multiplier = alpha_multiplier
        self.adaptation = adaptation
        self.w0 = w0
        self.alpha = alpha if alpha is not None else Linear(1.0)
        self.constraint_names = constraint_names
        self.w_min, self.w_max = float(w_min), float(w_max)
        self.w_lo, self.w_hi = (1.0 + bound_margin) * self.w_min, (1.0 - bound_margin) * self.w_max
        self.kernel = kernel if kernel is not None else ExponentialKernel()
        self.w: np.ndarray | None = None
        self.w_dot = None
        self._last: tuple[ConsolidatedState, WeightRates] | None = None
        #: this step's row (class docstring); cleared by reset and observe, where w and the law move
        self._step_rows = StepRows()

    # -- binding -----------------------------------------------------------------------------
    def bind(self, spec) -> None:
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("c-cbf (ConsolidatedCBF) needs at least one constraint")
        if spec.model.has_regressor or spec.model.is_stochastic:
            raise ConfigError(
                "c-cbf (ConsolidatedCBF) is stated for the deterministic known model ẋ = f + g·u (6.4); "
                f"{type(spec.model).__name__} has an unknown-parameter term Δ(x)θ or a diffusion σ(x)"
            )
        self._spec = spec
        c = len(self._constraints)
        w0 = np.broadcast_to(np.asarray(self.w0, dtype=float), (c,)).copy()
        if np.any(w0 <= self.w_min) or np.any(w0 >= self.w_max):
            raise ConfigError(f"c-cbf initial weights {w0} must lie inside (w_min, w_max) = ({self.w_min}, {self.w_max})")
        self._w0 = w0
        self.labels = tuple(c.name for c in self._constraints)
        if self.row_scaling == "viability" and not self.adaptation.reports_viability:
            raise ConfigError(
                f"c-cbf row_scaling='viability' divides the row by |b_{{2c+1}}|; the weight law {self.adaptation.name!r} has no b_{{2c+1}}"
            )
        self.adaptation.bind(c, spec.input_bounds.lower.shape[0])

    def state(self, t: float, x: np.ndarray, f: np.ndarray, g: np.ndarray, dt: float, w: np.ndarray,
              free: np.ndarray | None = None) -> ConsolidatedState:
        """The :class:`ConsolidatedState` at (t, x, w) with drift f and input matrix g (free columns)."""
        bounds = self._spec.input_bounds
        lo, hi = (bounds.lower, bounds.upper) if free is None else (bounds.lower[free], bounds.upper[free])
        jet = ConstituentJet.evaluate(self._constraints, self._spec.model, t, x, f, g, free)
        return ConsolidatedState(jet, w, self.kernel, self.alpha, lo, hi, self.w_min, self.w_max, dt)

    def extra_variables(self) -> tuple[DecisionVariable, ...]:
        return () if self.alpha_multiplier is None else (self.alpha_multiplier,)

    # -- episode state -------------------------------------------------------------------------
    def reset(self, t: float, x: np.ndarray) -> None:
        model = self._spec.model
        x = np.asarray(x, dtype=float)
        self.adaptation.bind(len(self._constraints), self._spec.input_bounds.lower.shape[0])
        st = self.state(t, x, model.f(x), model.g(x), 0.0, self._w0.copy())
        self.w = np.clip(np.asarray(self.adaptation.initial_weights(st), dtype=float), self.w_lo, self.w_hi)
        self.w_dot = np.zeros_like(self.w)
        self._last = None
        self._step_rows.clear()

    def rows(self, ctx: StepContext) -> ConditionRows:
        key = StepRows.key(ctx)
        cached = self._step_rows.get(key)
        if cached is not None:
            return cached
        if self.w is None:
            self.reset(ctx.t, ctx.x)
        # far outside the safe set e^{−wh} overflows: the row comes out non-finite, the QP layer rejects
        # it and the filter applies its fallback; observe() then leaves the weights as they are
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            st, rates, A_u, A_z, b = self._row(ctx)
            self._last = (st, rates)
            scale = self._row_scale(rates)
            return self._step_rows.put(key, ConditionRows(
                A_u=scale * A_u[None, :], A_z=scale * A_z, b=np.array([scale * b]), labels=(self.label,),
                values=np.array([st.value]), extra={"consolidated": self._report(st, rates, scale)},
            ))

    def float_rows(self, ctx: StepContext) -> FloatRows:
        """:meth:`rows` as lists of floats for the float step (:mod:`wrappers.float_step`): the very
        numbers of this step's row (computed once, class docstring), its report in ``extra``."""
        r = self.rows(ctx)
        A_z = r.A_z.tolist() if r.A_z.shape[1] else None
        return FloatRows(A_u=r.A_u.tolist(), A_z=A_z, b=r.b.tolist(), labels=r.labels, values=r.values.tolist(), extra=r.extra)

    def _row(self, ctx: StepContext) -> tuple[ConsolidatedState, WeightRates, np.ndarray, np.ndarray, float]:
        """(state, rates, A_u (m,), A_z (1, k), b) of the row A_u·u + A_z·z ≥ b of (6.46)."""
        st = self.state(ctx.t, ctx.x, ctx.f, ctx.g, ctx.dt, self.w, ctx.free)
        rates = self.adaptation.rates(st)
        dHdw = st.grad_w
        A = st.control_rate + dHdw @ rates.nu
        H = st.value
        if self.alpha_multiplier is None:
            return st, rates, A, np.zeros((1, 0)), -(st.drift_rate + float(dHdw @ rates.mu) + float(self.alpha(H)))
        # Ḣ + a·α(H) ≥ 0 with the multiplier a a decision variable
        return st, rates, A, np.array([[float(self.alpha(H))]]), -(st.drift_rate + float(dHdw @ rates.mu))

    def _row_scale(self, rates: WeightRates) -> float:
        if self.row_scaling == "none":
            return 1.0
        return 1.0 / max(ROW_SCALE_FLOOR, abs(float(rates.diagnostics["b_viability"])))

    def _report(self, st: ConsolidatedState, rates: WeightRates, scale: float) -> dict:
        """``extra["consolidated"]``: w, ẇ of the previous step, H, the constituents, the row scale, the law's diagnostics."""
        return {
            "w": self.w.tolist(),
            "w_dot": self.w_dot.tolist(),
            "H": st.value,
            "h": st.jet.h.tolist(),
            "row_scale": scale,
            **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in rates.diagnostics.items()},
        }

    def observe(self, measurement: Measurement) -> None:
        self._step_rows.clear()  # the next step's row is a new one (w and the law's state move now)
        if self._last is None:
            return
        st, rates = self._last
        if not (np.all(np.isfinite(rates.mu)) and np.all(np.isfinite(rates.nu))):
            return  # a step the filter could not certify (non-finite row): keep w
        u = np.asarray(measurement.u, dtype=float)
        if st.jet.g_columns is not None:
            u = u[st.jet.g_columns]
        dt = measurement.dt
        h = dt / self.substeps
        x0, dx = np.asarray(measurement.x, float), np.asarray(measurement.x_next, float) - np.asarray(measurement.x, float)
        w_next, sub_rates = self.w, rates
        for k in range(self.substeps):
            if k:  # the law re-evaluated along the step: x, t interpolated linearly, u held
                tau = k / self.substeps
                x = x0 + tau * dx
                model = self._spec.model
                g = model.g(x) if st.jet.g_columns is None else model.g(x)[:, st.jet.g_columns]
                sub = self.state(measurement.t + tau * dt, x, model.f(x), g, dt, w_next, st.jet.g_columns)
                sub_rates = self.adaptation.rates(sub)
            w_next = np.clip(w_next + h * (sub_rates.mu + sub_rates.nu @ u), self.w_lo, self.w_hi)
        self.adaptation.observe(st, rates, u, dt)
        self.w_dot = (w_next - self.w) / dt
        self.w = w_next
        self._last = None
