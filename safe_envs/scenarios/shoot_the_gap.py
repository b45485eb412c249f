""""Shoot the gap": a 2-D single integrator with parametric uncertainty (thesis §3.4.1).

Dynamics (3.58):  ż = u + Δ(z)θ*,  z = [x, y],  u = [u_x, u_y],  |u_j| ≤ ū = 2.5.

* full-rank regressor   Δ_F(z) = K_Δ·diag(1 + sin²(2πf₁x), 1 + cos²(2πf₂y)),  K_Δ = ū/3, f₁ = 1, f₂ = 4
* rank-deficient        Δ_D(z) = k_D·[[−ax, −2ax], [−ax/2, −ax]],  a = ½,  k_D = 1 (thesis) or K_Δ (the
  author's code scales Δ_D by K_Δ, docs/sources.md §11 #11: ``rank_deficient_gain``)

True parameters θ* = (−1, 1), admissible set Θ = [−10, 10]² (docs/sources.md §3.1). The filter's
known model has Δ but not θ*.

Safe set: outside two ellipses (3.59) h_i(z) = ((x − x_i)/a₁)² + ((y − y_i)/a₂)² − 1 with
a₁ = 1, a₂ = 4.99, centers (1, −6) and (1, 4): a vertical gap of 0.02 m at x = 1 (docs/sources.md §3.2).

Goal: the origin, with the CLF V(z) = K_V(x² + y²), K_V = 1 (§3.4.1.2).

Initial state (not published by the thesis or its code): z₀ = (2, −2), on the straight line from
the goal through the centre of the gap (1, −1), so that the gap *is* the direct route.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.config_schema import Rule, choice, nonnegative, positive
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.constraints import EllipseExterior, QuadraticForm

REGRESSORS = ("full_rank", "rank_deficient")


class SingleIntegratorWithRegressor(ControlAffineModel):
    """ż = u + Δ(z)θ with Δ = Δ_F or Δ_D of §3.4.1.1 (f = 0, g = I)."""

    state_dim = 2
    control_dim = 2
    param_dim = 2

    def __init__(self, regressor: str, k_delta: float, f1: float, f2: float, a: float, rank_deficient_gain: float):
        if regressor not in REGRESSORS:
            raise ConfigError(f"regressor must be one of {REGRESSORS}, got {regressor!r}")
        self.kind = regressor
        self.k_delta, self.f1, self.f2, self.a = k_delta, f1, f2, a
        self.k_d = rank_deficient_gain

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        shape = np.shape(x)[:-1]
        return np.eye(2) if not shape else np.tile(np.eye(2), shape + (1, 1))

    def f_jacobian(self, x):
        return np.zeros(np.shape(x) + (2,))

    def g_jacobian(self, x):
        return np.zeros(np.shape(x)[:-1] + (2, 2, 2))

    def regressor(self, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape[:-1] + (2, 2))
        px, py = x[..., 0], x[..., 1]
        if self.kind == "full_rank":
            out[..., 0, 0] = self.k_delta * (1.0 + np.sin(2 * math.pi * self.f1 * px) ** 2)
            out[..., 1, 1] = self.k_delta * (1.0 + np.cos(2 * math.pi * self.f2 * py) ** 2)
        else:
            ax = self.k_d * self.a * px
            out[..., 0, 0], out[..., 0, 1] = -ax, -2.0 * ax
            out[..., 1, 0], out[..., 1, 1] = -0.5 * ax, -ax
        return out

    def expressions(self, x, code):
        return ["0.0", "0.0"], [["1.0", "0.0"], ["0.0", "1.0"]]

    def regressor_expressions(self, x, code):
        constant = code.constant
        px, py = x
        if self.kind == "full_rank":
            k = constant(self.k_delta)
            s = f"math.sin({constant(2 * math.pi * self.f1)} * {px})"
            c = f"math.cos({constant(2 * math.pi * self.f2)} * {py})"
            return [[f"{k} * (1.0 + {s} ** 2)", "0.0"], ["0.0", f"{k} * (1.0 + {c} ** 2)"]]
        c = self.k_d * self.a
        return [[f"{constant(-c)} * {px}", f"{constant(-2.0 * c)} * {px}"], [f"{constant(-0.5 * c)} * {px}", f"{constant(-c)} * {px}"]]

    def regressor_jacobian(self, x):
        """∂Δ/∂z, shape (..., 2, 2, 2), entry [i, j, k] = ∂Δ_ij/∂z_k."""
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape[:-1] + (2, 2, 2))
        px, py = x[..., 0], x[..., 1]
        if self.kind == "full_rank":
            w1, w2 = 2 * math.pi * self.f1, 2 * math.pi * self.f2
            out[..., 0, 0, 0] = self.k_delta * w1 * np.sin(2 * w1 * px)
            out[..., 1, 1, 1] = -self.k_delta * w2 * np.sin(2 * w2 * py)
        else:
            c = self.k_d * self.a
            out[..., 0, 0, 0], out[..., 0, 1, 0] = -c, -2.0 * c
            out[..., 1, 0, 0], out[..., 1, 1, 0] = -0.5 * c, -c
        return out


class ShootTheGapEnv(SafeControlEnv):
    """``safe_envs/ShootTheGap-v0``: reach the origin through a 0.02 m gap under unknown θ*.

    Observation: z = [x, y]. Action: u = [u_x, u_y] (physical, or [-1, 1]² with
    ``normalize_actions``). Reward: −dt·‖z‖ (progress to the goal). The episode is truncated
    at ``horizon``; it is never terminated early (safety violations are costs, not endings).
    ``info["goal_reached"]``: ‖z‖ ≤ ``goal_tolerance``.
    """

    task_outcome_keys = ("goal_reached",)
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 1e-4,  # docs/sources.md §3.1 (the author's simulation step)
                "horizon": 4.0,  # s, ibid.
                "regressor": "full_rank",
                "u_max": 2.5,
                "k_delta": 2.5 / 3.0,  # K_Δ = ū/3
                "f1": 1.0,
                "f2": 4.0,
                "a": 0.5,
                "rank_deficient_gain": 1.0,  # thesis Δ_D; the author's code used K_Δ (≈ 0.833)
                "theta_true": [-1.0, 1.0],
                "theta_bounds": [[-10.0, -10.0], [10.0, 10.0]],
                "ellipse_centers": [[1.0, -6.0], [1.0, 4.0]],
                "ellipse_axes": [1.0, 4.99],
                "clf_gain": 1.0,  # K_V
                "goal": [0.0, 0.0],
                "goal_tolerance": 0.1,
                "initial_state": [2.0, -2.0],
                "initial_state_noise": 0.0,  # half-width of a uniform perturbation of z₀ (robustness sweeps)
                "filter_facts": {
                    # the CLF-CBF-QP (3.60) every controller of §3.4.1 shares: relaxed rows δ_i ≥ 1 with
                    # p_i = 10 (3.60e), the FxT-CLF row with T = 4, μ = 5 and weight q₀ = 100 (3.60d)
                    "relaxed_rows": {"relaxation": {"delta_min": 1.0, "weight": 10.0}},
                    "clf": {"clf": {"settling_time": 4.0, "mu": 5.0, "weight": 100.0}},
                },
                # the thesis's controllers are minimum-norm CLF-CBF-QPs: the nominal input is zero
                "agent": {"name": "zero"},
            }
        )
        return config

    @classmethod
    def config_rules(cls):
        """Ranges and shapes of §3.4.1's numbers (the rest follows from the defaults' types)."""
        return {
            **super().config_rules(),
            "regressor": choice(*REGRESSORS),
            "u_max": positive(),
            "k_delta": positive(),
            "a": positive(),
            "rank_deficient_gain": positive(),
            "theta_true": Rule("array", shape=(2,)),
            "theta_bounds": Rule("array", shape=(2, 2)),
            "ellipse_centers": Rule("array", shape=(None, 2)),
            "ellipse_axes": positive("array", shape=(2,)),
            "clf_gain": positive(),
            "goal": Rule("array", shape=(2,)),
            "goal_tolerance": positive(),
            "initial_state": Rule("array", shape=(2,)),
            "initial_state_noise": nonnegative(),
        }

    def _build_spec(self) -> SafetySpec:
        c = self.config
        model = SingleIntegratorWithRegressor(
            c["regressor"], float(c["k_delta"]), float(c["f1"]), float(c["f2"]), float(c["a"]), float(c["rank_deficient_gain"])
        )
        self.theta_true = np.asarray(c["theta_true"], dtype=float)
        lo, hi = (np.asarray(b, dtype=float) for b in c["theta_bounds"])
        if self.theta_true.shape != (2,) or np.any(self.theta_true < lo) or np.any(self.theta_true > hi):
            raise ConfigError(f"theta_true must be 2 numbers inside theta_bounds, got {c['theta_true']}")
        obstacles = tuple(
            EllipseExterior(f"obstacle_{i + 1}", center, c["ellipse_axes"]) for i, center in enumerate(c["ellipse_centers"])
        )
        self.goal = np.asarray(c["goal"], dtype=float)
        return SafetySpec(
            model=model,
            constraints=obstacles,
            input_bounds=InputBounds.symmetric([c["u_max"], c["u_max"]]),
            lyapunov=QuadraticForm("V", self.goal, float(c["clf_gain"])),
            parameter_bounds=InputBounds(lo, hi),
        )

    def _initial_state(self, options):
        z0 = np.asarray(self.config["initial_state"], dtype=float)
        if options and "initial_state" in options:
            z0 = np.asarray(options["initial_state"], dtype=float)
        noise = float(self.config["initial_state_noise"])
        if noise > 0:
            z0 = z0 + self.np_random.uniform(-noise, noise, size=2)
        return z0

    def plant_derivative(self, x, u):
        model = self.safety_spec.model
        return u + model.regressor(x) @ self.theta_true

    def _distance_to_goal(self, x) -> float:
        return math.hypot(x[0] - self.goal[0], x[1] - self.goal[1])

    def _reward(self, x, u, x_next):
        return -self.dt * self._distance_to_goal(x_next)

    def _extra_info(self):
        return {"goal_reached": self._distance_to_goal(self._state) <= self.config["goal_tolerance"]}

    def _draw(self, ax):
        from matplotlib.patches import Ellipse

        a1, a2 = self.config["ellipse_axes"]
        for center in self.config["ellipse_centers"]:
            ax.add_patch(Ellipse(center, 2 * a1, 2 * a2, color="0.6"))
        traj = np.asarray(self._trajectory)
        ax.plot(traj[:, 0], traj[:, 1], "b-", lw=1.5)
        ax.plot(*traj[-1], "bo")
        ax.plot(*self.goal, "g*", ms=12)
        ax.set_xlim(-1.0, 3.0)
        ax.set_ylim(-3.0, 1.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
