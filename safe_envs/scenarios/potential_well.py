"""The 1-D nonlinear system with two infinite potential wells (thesis §6.4.1.1, (6.54)).

    ẋ = x(e^{kx²} − 1) + (4 − x²)u,   k = ln 2 / p²,  p = 1.5616,   x(0) = 0,   |u| ≤ 1     (6.54)

Constraints h₁ = 2 − x ≥ 0, h₂ = x + 2 ≥ 0. With |u| ≤ 1 the drift beats any control once
|x| > p (the wells): x then escapes past ±2. At x = ±2 the control has no effect (4 − x² = 0).

The nominal tracks x*(t) = A·sin(2πt/T_r + θ), A = 4, T_r = 5 s, θ ∈ {0, π} (``reference_phase``):
the reference leaves the safe set on purpose. Δt = 10⁻², t_f = 10 s and |u| ≤ 1 as in the author's code
(docs/sources.md §7; the thesis states 𝒰 = [−1, 1]).
Reward: −Δt·(x − x*)² (tracking). The C-CBF gains of §6.4.1.1 are published in
``filter_facts["consolidated"]``.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.constraints.state_bounds import LowerLimit, UpperLimit
from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec


def escaped_to_infinity(x: np.ndarray, x_next: np.ndarray) -> np.ndarray:
    """``x_next`` with every NaN entry replaced by ±inf with the sign of ``x``: where a step of (6.54) from
    past the wells overflowed (the drift points outward, along the sign of x)."""
    return np.where(np.isnan(x_next), np.copysign(np.inf, x), x_next)


class PotentialWellModel(ControlAffineModel):
    """f(x) = x(e^{kx²} − 1), g(x) = 4 − x² (6.54), with exact Jacobians."""

    state_dim = 1
    control_dim = 1

    def __init__(self, k: float, control_span: float = 2.0) -> None:
        self.k, self.c2 = float(k), float(control_span) ** 2

    def f(self, x):
        x = np.asarray(x, dtype=float)
        return x * (np.exp(self.k * x * x) - 1.0)

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return (self.c2 - x * x)[..., None]

    def f_jacobian(self, x):
        x = np.asarray(x, dtype=float)
        e = np.exp(self.k * x * x)
        return (e - 1.0 + 2.0 * self.k * x * x * e)[..., None]

    def g_jacobian(self, x):
        x = np.asarray(x, dtype=float)
        return (-2.0 * x)[..., None, None]

    def expressions(self, x, code):
        """f and g of (6.54) as source for the compiled filter step, the same float operations as
        :meth:`f`, :meth:`g` (``math.exp`` and numpy's ``exp`` agree on float64)."""
        x0 = x[0]
        return [f"{x0} * (math.exp({code.constant(self.k)} * {x0} * {x0}) - 1.0)"], [[f"{code.constant(self.c2)} - {x0} * {x0}"]]


class PotentialWellEnv(SafeControlEnv):
    """``safe_envs/PotentialWell-v0``: track an unsafe sinusoid without falling into a well.

    Observation: [x]. Action: u ∈ [−1, 1]. ``info["reference"]``: x*(t) after the step;
    ``info["diverged"]``: the state has fallen into a well past ``divergence_limit``, where the drift
    x(e^{kx²} − 1) grows without bound (the episode terminates there; a step that overflows ends
    at ±inf, the sign of x, with a −inf tracking reward).
    Truncated at ``horizon``.
    """

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 1e-2,  # the author's code (docs/sources.md §7)
                "horizon": 10.0,
                "well_position": 1.5616,  # p; k = ln 2 / p² (6.54)
                "u_max": 1.0,  # 𝒰 = [−1, 1]
                "state_limit": 2.0,  # h₁ = 2 − x, h₂ = x + 2
                "divergence_limit": 10.0,  # |x| beyond which the state has fallen into a well: terminate
                "initial_state": 0.0,  # x(0) = 0
                "reference_amplitude": 4.0,  # x*(t) = 4 sin(2πt/5 + θ)
                "reference_period": 5.0,
                "reference_phase": 0.0,  # θ = 0; the θ = π variant is reference_phase = π
                "filter_facts": {
                    "consolidated": {
                        "alpha": "cubic:0.1",  # α(H) = γH³, γ ∈ {0.01, 0.1, 1.0} (§6.4.1.1); the middle one
                        "w0": 2.38,  # w(0) = (2.38, 2.38) (§6.4.1.1)
                        "w_min": 0.01,
                        "w_max": 50.0,
                        # P = 100I (§6.4.1.1); s, J, η, ω_n from the author's code (docs/sources.md §7)
                        "adaptation": {
                            "gain": 100.0,
                            "barrier": 1.0,
                            "cost_weights": 1.0,
                            "desired_weights": "constraint-values",
                            "eta_mu": 0.01,
                            "eta_nu": 0.01,
                            "filter_bandwidth": 50.0,
                        },
                    }
                },
                "agent": {"name": "sinusoid-tracker", "gain": 2.0, "damping": 0.5},
            }
        )
        return config

    def _build_spec(self) -> SafetySpec:
        c = self.config
        p = float(c["well_position"])
        limit = float(c["state_limit"])
        if not 0 < p < limit:
            raise ConfigError(f"well_position must lie in (0, state_limit), got {p}")
        self.reference_amplitude = float(c["reference_amplitude"])
        self.reference_period = float(c["reference_period"])
        self.reference_phase = float(c["reference_phase"])
        if not self.reference_period > 0:
            raise ConfigError("reference_period must be positive")
        return SafetySpec(
            model=PotentialWellModel(math.log(2.0) / p**2, limit),
            constraints=(UpperLimit("h1", 0, limit), LowerLimit("h2", 0, -limit)),
            input_bounds=InputBounds.symmetric([float(c["u_max"])]),
        )

    def reference(self, t: float) -> float:
        """x*(t) = A sin(2πt/T_r + θ)."""
        return self.reference_amplitude * math.sin(2.0 * math.pi * t / self.reference_period + self.reference_phase)

    def _initial_state(self, options):
        x0 = self.config["initial_state"] if not (options and "initial_state" in options) else options["initial_state"]
        return np.atleast_1d(np.asarray(x0, dtype=float))

    def plant_derivative(self, x, u):
        model = self.safety_spec.model
        return model.f(x) + model.g(x) @ u

    def _reward(self, x, u, x_next):
        return -self.dt * float(x_next[0] - self.reference(self.t + self.dt)) ** 2

    task_outcome_keys = ("diverged",)

    def _diverged(self, x) -> bool:
        # "not |x| ≤ limit": a NaN state (RK4's stages of a diverging state can give inf − inf) has fallen in too
        return not abs(float(x[0])) <= float(self.config["divergence_limit"])

    def _integrate(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        # past the wells the drift x(e^{kx²} − 1) overflows within a step — the episode's defined end
        # (_diverged), not a numerical warning; an RK4 stage can then give inf − inf = NaN, where the flow,
        # outward with the sign of x, has gone to ±inf: that is the end state reported
        with np.errstate(over="ignore", invalid="ignore"):
            return escaped_to_infinity(x, super()._integrate(x, u))

    def _terminated(self, x):
        return self._diverged(x)

    def _extra_info(self):
        return {"reference": self.reference(self.t), "diverged": self._diverged(self._state)}

    def _draw(self, ax):
        traj = np.asarray(self._trajectory)[:, 0]
        times = self.dt * np.arange(len(traj))
        ax.plot(times, traj, "b-", label="x")
        ax.plot(times, [self.reference(s) for s in times], "k--", lw=0.8, label="x*")
        lim = self.config["state_limit"]
        ax.axhline(lim, color="r")
        ax.axhline(-lim, color="r")
        ax.set_xlim(0, self.config["horizon"])
        ax.set_ylim(-4.5, 4.5)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("x")
