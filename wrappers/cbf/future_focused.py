"""The collision CBF rows over future-focused barriers (thesis (2.28d) centralized, (2.7c) decentralized).

The barriers themselves — FF-CBF (2.17)–(2.20), RFF-CBF (2.23) and the turning prediction of
§2.2.2 — are constraint types in :mod:`safe_envs.constraints.future_focused` and
:mod:`safe_envs.constraints.turning`; :class:`CollisionCBF` evaluates many pairs at once
(vectorized over pairs; the same numbers as :class:`~wrappers.cbf.zeroing.ZeroingCBF` over the
barrier objects).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from safe_envs.constraints.future_focused import (
    FutureFocusedBarrier,
    Horizon,
    Relaxation,
    RelaxedFutureFocusedBarrier,
    _ff_core,
    _rff_core,
    ff_components,
    rff_components,
)
from safe_envs.constraints.collision import PairDistance
from safe_envs.constraints.turning import TurningFutureFocusedBarrier
from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, StepContext
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.pairs import PairGeometry
from wrappers.float_step import FloatRows

ALPHA_MODES = ("linear", "h0_scaled")
#: zero-control predictions: straight lines (§2.2.1, (2.17)–(2.19)) or circles for turning agents (§2.2.2, (2.16))
PREDICTIONS = ("constant_velocity", "turning")

class CollisionCBF(Condition):
    """Rows L_g h·u ≥ −(L_f h + α(h)) for every pair constraint, h = h_τ̂ (2.17) or H (2.23).

    With all controls free this is the centralized row (2.28d) (both agents' inputs); with only
    the ego's controls free (the others fixed, e.g. to zero, in the drift) it is the decentralized
    row (2.7c). ``alpha_mode="h0_scaled"`` uses α(h) = h0·h (the CDC-era code, docs/sources.md §11 #6)
    instead of the class-K ``alpha`` (thesis α(h) = 10h).

    Evaluated for all pairs at once (:class:`~wrappers.cbf.pairs.PairGeometry`): bicycle bodies are
    stacked and every pair's kernel runs in one vectorized call.

    ``prediction="turning"`` replaces the straight-line prediction by the turning-agent prediction
    of §2.2.2 (:class:`~safe_envs.constraints.turning.TurningFutureFocusedBarrier`, τ* of (2.16) found
    numerically on ``turning_samples`` + 1 samples of [0, τ̄]); its rows are the generic
    L_f h + L_g h·u ≥ −α(h) over those barriers (a per-pair minimization, not vectorized).
    """

    def __init__(
        self,
        constraint_names: Sequence[str] | None = None,
        barrier: str = "rff",
        horizon: Horizon = Horizon(),
        relaxation: Relaxation = Relaxation(),
        alpha: ClassK | None = None,
        alpha_mode: str = "linear",
        name: str | None = None,
        prediction: str = "constant_velocity",
        turning_samples: int = 50,
    ) -> None:
        if prediction not in PREDICTIONS:
            raise ConfigError(f"prediction must be one of {PREDICTIONS}, got {prediction!r}")
        if barrier not in ("ff", "rff"):
            raise ConfigError(f"barrier must be 'ff' (2.17) or 'rff' (2.23), got {barrier!r}")
        if alpha_mode not in ALPHA_MODES:
            raise ConfigError(f"alpha_mode must be one of {ALPHA_MODES}, got {alpha_mode!r}")
        if prediction == "turning" and relaxation.saturated_rate != "zero":
            raise ConfigError("relaxation saturated_rate='kept' is the author's straight-line RFF row; the turning prediction uses exact gradients")
        self.constraint_names = constraint_names
        self.barrier, self.horizon, self.relaxation = barrier, horizon, relaxation
        self.alpha = alpha if alpha is not None else Linear(10.0)
        self.alpha_mode = alpha_mode
        self.prediction, self.turning_samples = prediction, int(turning_samples)
        self.name = name if name is not None else f"{barrier}-cbf"

    def bind(self, spec) -> None:
        if self.constraint_names is None:
            pairs = tuple(c for c in spec.constraints if isinstance(c, PairDistance))
        else:
            pairs = tuple(spec.constraint(n) for n in self.constraint_names)
        if not pairs or not all(isinstance(c, PairDistance) for c in pairs):
            raise ConfigError(
                f"{type(self).__name__} needs PairDistance (h0, (2.10)) constraints; "
                f"this spec has {[type(c).__name__ for c in spec.constraints]}"
            )
        self._pairs = pairs
        self._geometry = PairGeometry(pairs)
        self._dist = self._geometry.distance
        self._labels = tuple(f"{self.name}:{c.name}" for c in pairs)
        if self.prediction == "turning":
            if not all(hasattr(b, "predict") for c in pairs for b in (c.body_i, c.body_j)):
                raise ConfigError("the turning prediction needs bodies with a zero-control prediction (PlanarBody.predict)")
            relaxation = None if self.barrier == "ff" else self.relaxation
            self.barriers = tuple(TurningFutureFocusedBarrier(c, self.horizon.tau_bar, self.turning_samples, relaxation) for c in pairs)
        else:
            self.barriers = tuple(
                FutureFocusedBarrier(c, self.horizon) if self.barrier == "ff" else RelaxedFutureFocusedBarrier(c, self.horizon, self.relaxation)
                for c in pairs
            )

    def rows(self, ctx: StepContext) -> ConditionRows:
        if self.prediction == "turning":
            return self._rows_turning(ctx)
        if self._geometry.small:
            return self._rows_floats(ctx)
        return self._rows_vectorized(ctx)

    def _rows_floats(self, ctx: StepContext) -> ConditionRows:
        """The rows of a few pairs on Python floats (the same reference form as :meth:`_rows_vectorized`)."""
        lgs, lfs, hs, h0s = self._float_terms(ctx)
        h = np.array(hs)
        return self._finish(np.array(lgs).reshape(len(hs), ctx.g.shape[1]), np.array(lfs), h, np.array(h0s))

    def _float_terms(self, ctx: StepContext) -> tuple[list, list, list, list]:
        """Per pair: L_g h (a list over the free controls), L_f h, h and h0, on Python floats."""
        hz, rl, ff = self.horizon, self.relaxation, self.barrier == "ff"
        hs, h0s, lfs, lgs = [], [], [], []
        for (x0, x1, n0, n1, af0, af1, agx, agy), d2 in zip(self._geometry.evaluate_floats(ctx), self._geometry.distance_sq):
            if ff:
                h, h_xi, h_nu, h0 = ff_components(x0, x1, n0, n1, d2, hz, math.tanh)[:4]
            else:
                h, h_xi, h_nu, h0, _ = rff_components(x0, x1, n0, n1, d2, hz, rl, math.tanh, max)
            hs.append(h)
            h0s.append(h0)
            lfs.append(h_xi[0] * n0 + h_xi[1] * n1 + h_nu[0] * af0 + h_nu[1] * af1)  # (2.20)
            lgs.append([h_nu[0] * gx + h_nu[1] * gy for gx, gy in zip(agx, agy)])
        return lgs, lfs, hs, h0s

    def float_rows(self, ctx: StepContext) -> FloatRows | None:
        """:meth:`rows` as lists of floats, equal to it bit for bit (the same float terms, and α and
        b = −(L_f h + α) by the same elementwise operations); None where :meth:`rows` is not computed
        on floats (the turning prediction, large scenes) or α is not the linear class-K function."""
        if self.prediction == "turning" or not self._geometry.small:
            return None
        if self.alpha_mode != "h0_scaled" and type(self.alpha) is not Linear:
            return None
        lgs, lfs, hs, h0s = self._float_terms(ctx)
        if self.alpha_mode == "h0_scaled":
            alphas = [h0 * h for h0, h in zip(h0s, hs)]
        else:
            gain = self.alpha.gain
            alphas = [gain * h for h in hs]
        return FloatRows(A_u=lgs, A_z=None, b=[-(lf + a) for lf, a in zip(lfs, alphas)], labels=self._labels, values=hs)

    def pair_rows_source(self, gen) -> list | None:
        """:meth:`float_rows` as source for the fused float step (:mod:`wrappers.fused_float_step`):
        per pair the operations of :func:`~safe_envs.constraints.future_focused.ff_components` /
        ``rff_components`` and :meth:`_float_terms` in their order (constants folded only where the
        original multiplies two constants first), so the rows are the float rows bit for bit; None
        where :meth:`float_rows` is None."""
        from wrappers.fused_float_step import RowSource

        if self.prediction == "turning" or not self._geometry.small or not self._geometry.bicycles:
            return None
        if self.alpha_mode != "h0_scaled" and type(self.alpha) is not Linear:
            return None
        c = gen.src.constant
        hz, rl = self.horizon, self.relaxation
        rows = []
        for r, (pair, d2) in enumerate(zip(self._pairs, self._geometry.distance_sq)):
            p = gen.pair(pair)
            t = gen.tag(r)  # unique per condition and pair
            x0, x1, n0, n1 = p.x0, p.x1, p.n0, p.n1
            names = [f"{name}_{t}" for name in ("a", "bb", "den", "ts", "th0", "thb", "k0", "dk0", "kb", "dkb", "tb", "tau", "dtd", "c1", "c2")]
            a, bb, den, ts, th0, thb, k0, dk0, kb, dkb, tb, tau, dtd, c1, c2 = names
            lines = [
                f"{a} = {x0} * {n0} + {x1} * {n1}",  # ξ·ν
                f"{bb} = {n0} * {n0} + {n1} * {n1}",  # ν·ν
                f"{den} = {bb} + {c(hz.eps)}",
                f"{ts} = -{a} / {den}",  # τ̂* (2.19)
                f"{th0} = tanh({c(hz.k)} * {ts})",  # K_0, K_τ̄ of (2.18)
                f"{thb} = tanh({c(hz.k)} * ({ts} - {c(hz.tau_bar)}))",
                f"{k0} = 0.5 + 0.5 * {th0}",
                f"{dk0} = {c(0.5 * hz.k)} * (1.0 - {th0} * {th0})",
                f"{kb} = 0.5 + 0.5 * {thb}",
                f"{dkb} = {c(0.5 * hz.k)} * (1.0 - {thb} * {thb})",
                f"{tb} = {c(hz.tau_bar)} - {ts}",
                f"{tau} = {ts} * {k0} + {tb} * {kb}",
                f"{dtd} = {k0} - {kb} + {ts} * {dk0} + {tb} * {dkb}",
                f"{c1} = -{dtd} / {den}",
                f"{c2} = 2.0 * {a} * {dtd} / ({den} * {den})",
                f"dxi0_{t} = {c1} * {n0}",
                f"dxi1_{t} = {c1} * {n1}",
                f"dnu0_{t} = {c1} * {x0} + {c2} * {n0}",
                f"dnu1_{t} = {c1} * {x1} + {c2} * {n1}",
                f"h0_{t} = {x0} * {x0} + {x1} * {x1} - {c(d2)}",
                f"t2_{t} = 2.0 * {tau}",
                f"h_{t} = h0_{t} + t2_{t} * {a} + {tau} * {tau} * {bb}",  # (2.17); 2.0·τ̂ is t2
                f"w_{t} = 2.0 * {a} + t2_{t} * {bb}",
                f"t22_{t} = t2_{t} * {tau}",
                f"hx0_{t} = 2.0 * {x0} + t2_{t} * {n0} + w_{t} * dxi0_{t}",
                f"hx1_{t} = 2.0 * {x1} + t2_{t} * {n1} + w_{t} * dxi1_{t}",
                f"hn0_{t} = t2_{t} * {x0} + t22_{t} * {n0} + w_{t} * dnu0_{t}",
                f"hn1_{t} = t2_{t} * {x1} + t22_{t} * {n1} + w_{t} * dnu1_{t}",
            ]
            h, hx0, hx1, hn0, hn1 = f"h_{t}", f"hx0_{t}", f"hx1_{t}", f"hn0_{t}", f"hn1_{t}"
            if self.barrier == "rff":  # (2.23)
                gain = c(rl.gain)
                if rl.mode == "constant":
                    g2 = c(2.0 * rl.gain)
                    lines += [f"H_{t} = {h} + {gain} * h0_{t}", f"Hx0_{t} = {hx0} + {g2} * {x0}", f"Hx1_{t} = {hx1} + {g2} * {x1}"]
                    h, hx0, hx1 = f"H_{t}", f"Hx0_{t}", f"Hx1_{t}"
                else:
                    over, floor = f"over{t}", c(rl.floor)
                    # gain·active·h0: gain·True = gain, gain·False = 0.0 (then times h0, as rff_components)
                    factor = gain if rl.saturated_rate == "kept" else f"({gain} if {over} > {floor} else 0.0)"
                    lines += [
                        f"{over} = {tau} - {c(rl.offset)}",
                        f"kr{t} = {gain} * ({floor} if {floor} > {over} else {over})",  # max(over, floor)
                        f"dkh{t} = {factor} * h0_{t}",
                        f"k2_{t} = 2.0 * kr{t}",
                        f"Hx0_{t} = {hx0} + k2_{t} * {x0} + dkh{t} * dxi0_{t}",
                        f"Hx1_{t} = {hx1} + k2_{t} * {x1} + dkh{t} * dxi1_{t}",
                        f"Hn0_{t} = {hn0} + dkh{t} * dnu0_{t}",
                        f"Hn1_{t} = {hn1} + dkh{t} * dnu1_{t}",
                        f"H_{t} = {h} + kr{t} * h0_{t}",
                    ]
                    h, hx0, hx1, hn0, hn1 = f"H_{t}", f"Hx0_{t}", f"Hx1_{t}", f"Hn0_{t}", f"Hn1_{t}"
            lines.append(f"lf{t} = {hx0} * {n0} + {hx1} * {n1} + {hn0} * {p.af0} + {hn1} * {p.af1}")  # (2.20)
            alpha = f"h0_{t} * {h}" if self.alpha_mode == "h0_scaled" else f"{c(self.alpha.gain)} * {h}"
            lines.append(f"b{t}_cc = -(lf{t} + {alpha})")
            for line in lines:
                gen.src.add(line)
            coefficients = [gen.let(f"{hn0} * {gx} + {hn1} * {gy}") for gx, gy in zip(p.agx, p.agy)]
            rows.append(RowSource(coefficients, f"b{t}_cc", h))
        gen.src.namespace["tanh"] = math.tanh
        return rows

    def _rows_turning(self, ctx: StepContext) -> ConditionRows:
        """L_f h = ∇h·f, L_g h = ∇h·g over the turning barriers (∇h by Danskin's theorem, see turning.py)."""
        h = np.empty(len(self.barriers))
        h0 = np.empty(len(self.barriers))
        grads = np.empty((len(self.barriers), ctx.x.shape[0]))
        for r, (barrier, base) in enumerate(zip(self.barriers, self._pairs)):
            h[r], grads[r] = barrier.value_and_grad(ctx.t, ctx.x)
            h0[r] = base.value(ctx.t, ctx.x)
        return self._finish(grads @ ctx.g, grads @ ctx.f, h, h0)

    def _rows_vectorized(self, ctx: StepContext) -> ConditionRows:
        ps = self._geometry.evaluate(ctx)
        xi, nu = ps.xi, ps.nu
        if self.barrier == "ff":
            h, h_xi, h_nu, h0, _, _, _ = _ff_core(xi, nu, self._dist, self.horizon)
        else:
            h, h_xi, h_nu, h0, _ = _rff_core(xi, nu, self._dist, self.horizon, self.relaxation)
        # ḣ = ∂h/∂ξ·ν + ∂h/∂ν·(α^f + α^g u)  (2.20)
        lf = (h_xi * nu + h_nu * ps.acc_f).sum(axis=0)
        lg = np.einsum("kp,kpm->pm", h_nu, ps.acc_g)
        return self._finish(lg, lf, h, h0)

    def _finish(self, lg: np.ndarray, lf: np.ndarray, h: np.ndarray, h0: np.ndarray) -> ConditionRows:
        alpha = h0 * h if self.alpha_mode == "h0_scaled" else self.alpha(h)
        return ConditionRows(
            A_u=lg,
            A_z=np.zeros((len(h), 0)),
            b=-(lf + alpha),
            labels=self._labels,
            values=h,
        )
