"""Bicycle reach-avoid: reach a goal disk by a deadline past five obstacles (thesis §6.4.1.2).

Dynamics: the dynamic bicycle (6.55) (= (2.8)), z = [x, y, ψ, β, v], u = [ω, a], l_r = 1 m,
|ω| ≤ π/2 rad/s, |a| ≤ 0.5 m/s², Δt = 10⁻², simulated over [0, 5] s (§6.4.1.2).

Eight constraints (thesis numbering):

* h₁…h₅ = s_i·((x − c_x,i)² + (y − c_y,i)² − R²)   obstacles (relative degree 2)
* h₆ = s_v·(S² − v²), S = 2 m/s                       speed (relative degree 1)
* h₇ = s_β·(B² − β²), B = π/3                          slip angle (relative degree 1)
* h₈ = R_g² + R_i²(1 − t/T)² − (x − x_g)² − (y − y_g)²  the shrinking reach set, R_g = 0.1 m,
  R_i = 4 m, T = 5 s (relative degree 2, time-varying)

Obstacle centres and radius, the scales s and x₀ are not in the thesis; they come from the author's
code (docs/sources.md §8): centres (1.05, 1.35), (1.5, 2.5), (2.75, 2.0), (2.25, 0.5),
(1.05, 0.0), R = 0.45; the code scales obstacles by (3, 9, 9, 3, 3) and speed/slip by 5 and shrinks
the reach set linearly — named options (``obstacle_scales``, ``limit_scale``, ``reach_shrink``) with
the thesis's unscaled forms as default. x₀ = [0, 0, atan2(y_g, x_g), β₀ = 0, v₀ = 0.5] (the thesis
writes z₀ in the code's state order, so "0.5, 0.0" is v₀ = 0.5, β₀ = 0).

Reward: −Δt·‖p − p_g‖. ``info["goal_reached"]``: ‖p − p_g‖ ≤ R_g. Truncated at ``horizon``.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.constraints.reach_set import DiskExterior, ShrinkingReachSet
from safe_envs.constraints.state_bounds import SquaredLimit
from safe_envs.dynamics.bicycle import BETA, V, DynamicBicycle
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec


class BicycleReachAvoidEnv(SafeControlEnv):
    """``safe_envs/BicycleReachAvoid-v0``: observation z = [x, y, ψ, β, v], action u = [ω, a]."""

    task_outcome_keys = ("goal_reached",)

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 1e-2,  # §6.4.1.2
                "horizon": 5.0,  # 𝒯 = [0, 5] s
                "lr": 1.0,  # the author's code (docs/sources.md §8)
                "u_max": [math.pi / 2, 0.5],  # [ω̄, ā], ibid.
                "goal": [2.0, 2.0],  # (x_g, y_g)
                "goal_radius": 0.1,  # R_g
                "reach_radius": 4.0,  # R_i
                "deadline": 5.0,  # T
                "reach_shrink": "quadratic",  # thesis (1 − t/T)²; "linear": the author's code
                "speed_limit": 2.0,  # S
                "slip_limit": math.pi / 3,  # B
                "limit_scale": 1.0,  # s_v = s_β; the author's code: 5
                "obstacle_centers": [[1.05, 1.35], [1.5, 2.5], [2.75, 2.0], [2.25, 0.5], [1.05, 0.0]],
                "obstacle_radius": 0.45,
                "obstacle_scales": [1.0, 1.0, 1.0, 1.0, 1.0],  # the author's code: [3, 9, 9, 3, 3]
                "initial_speed": 0.5,
                "initial_heading_offset": 0.0,  # added to atan2(y_g, x_g); the author's code at 4743818: +0.1 inside atan2
                "filter_facts": {
                    "consolidated": {
                        "alpha": "linear:1.0",  # α(H) = H (§6.4.1.2)
                        "w0": 1.0,  # w(0) = 1·𝟏₈
                        "w_min": 0.01,
                        "w_max": 50.0,
                        # the thesis gives no adaptation gains for §6.4.1.2; these are the author's code's
                        # (docs/sources.md §8), with s = 10³ (the intended barrier coefficient; the code used 1/w₈)
                        "adaptation": {
                            "gain": 5e-5,
                            "barrier": 1e3,
                            "cost_weights": [1e9, 1e9, 1e9, 1e9, 1e9, 1e-9, 1e-9, 1e9],
                            "desired_weights": 4.0,
                            "eta_mu": 0.0,
                            "eta_nu": 0.0,
                            "filter_bandwidth": 50.0,
                        },
                    }
                },
                "agent": {
                    "name": "bicycle-lqr",  # Appendix A with the reach-avoid gains (docs/sources.md §8, §10)
                    "speed": 0.25,
                    "slow_down_distance": 2.0,
                    "q_gain": 10.0,
                    "q_max": 10.0,
                    "r": 5.0,
                    "low_speed_eps": 0.01,
                },
            }
        )
        return config

    def _build_spec(self) -> SafetySpec:
        c = self.config
        centers = np.asarray(c["obstacle_centers"], dtype=float)
        scales = np.asarray(c["obstacle_scales"], dtype=float)
        if centers.ndim != 2 or centers.shape[1] != 2 or scales.shape != (len(centers),):
            raise ConfigError("obstacle_centers must be (k, 2) and obstacle_scales one number per obstacle")
        self.goal = np.asarray(c["goal"], dtype=float)
        if self.goal.shape != (2,):
            raise ConfigError(f"goal must be 2 numbers, got {c['goal']}")
        obstacles = tuple(
            DiskExterior(f"h{i + 1}", center, float(c["obstacle_radius"]), float(s)) for i, (center, s) in enumerate(zip(centers, scales))
        )
        k = len(obstacles)
        limits = (
            SquaredLimit(f"h{k + 1}", V, float(c["speed_limit"]), float(c["limit_scale"])),
            SquaredLimit(f"h{k + 2}", BETA, float(c["slip_limit"]), float(c["limit_scale"])),
        )
        reach = ShrinkingReachSet(
            f"h{k + 3}", self.goal, float(c["goal_radius"]), float(c["reach_radius"]), float(c["deadline"]), c["reach_shrink"]
        )
        u_max = np.asarray(c["u_max"], dtype=float)
        if u_max.shape != (2,) or np.any(u_max <= 0):
            raise ConfigError(f"u_max must be two positive numbers, got {c['u_max']}")
        return SafetySpec(model=DynamicBicycle(float(c["lr"])), constraints=obstacles + limits + (reach,), input_bounds=InputBounds.symmetric(u_max))

    def _initial_state(self, options):
        if options and "initial_state" in options:
            return np.asarray(options["initial_state"], dtype=float)
        c = self.config
        heading = math.atan2(self.goal[1], self.goal[0]) + float(c["initial_heading_offset"])
        return np.array([0.0, 0.0, heading, 0.0, float(c["initial_speed"])])

    def plant_derivative(self, x, u):
        model = self.safety_spec.model
        return model.f(x) + model.g(x) @ u

    def _distance_to_goal(self, x) -> float:
        return math.hypot(x[0] - self.goal[0], x[1] - self.goal[1])

    def _reward(self, x, u, x_next):
        return -self.dt * self._distance_to_goal(x_next)

    def _extra_info(self):
        return {"goal_reached": self._distance_to_goal(self._state) <= self.config["goal_radius"]}

    def _draw(self, ax):
        from matplotlib.patches import Circle

        c = self.config
        for center in c["obstacle_centers"]:
            ax.add_patch(Circle(center, c["obstacle_radius"], color="0.3"))
        reach = self.safety_spec.constraints[-1]
        radius = math.sqrt(max(reach.value(self.t, np.array([*self.goal, 0, 0, 0])), 0.0))
        ax.add_patch(Circle(self.goal, radius, fill=False, ls="--", color="0.5"))
        ax.add_patch(Circle(self.goal, c["goal_radius"], fill=False, ls=":", color="g"))
        traj = np.asarray(self._trajectory)
        ax.plot(traj[:, 0], traj[:, 1], "b-", lw=1.5)
        ax.plot(*traj[-1, :2], "bo")
        ax.set_xlim(-0.5, 3.5)
        ax.set_ylim(-0.75, 3.25)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
