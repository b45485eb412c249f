"""Stochastic single-integrator robot (thesis Example 5.1, §5.3.1).

Dynamics (5.9):  dz = u dt + diag(σ_x, σ_y) dw,  z = [x, y],  u = [v_x, v_y],  |v_x|, |v_y| ≤ v_max = 10.

* goal: the disc of radius R_g = 0.25 around s_g = (2, 2) (outside the safe set: the reach task
  cannot be completed safely, Fig. 5.1);
* safe set: the disc of radius R_c = 1 around the origin, published as the constraint
  h(z) = 1 − (x² + y²)/R_c² ≥ 0, i.e. B(z) = 1 − h(z) = (x² + y²)/R_c² of Example 5.1;
* z₀ = [1/√2, 0] (B(z₀) = 0.5 = γ), T = 1 s, Δt = 0.001 s;
* noise σ_x = σ_y = 0.3·v_max·Δt ("30 % of the maximum control input");
* nominal input u₀ = −k(z − s_g), k = 2 (the ``proportional`` agent).

Noise convention (``noise_convention``, docs/stochastic.md §Noise):

* ``"euler_maruyama"`` (default): σ is the diffusion of the Itô SDE (5.9), simulated faithfully,
  z ← z + Δt·u + σ·√Δt·ξ, ξ ~ N(0, I); the filters are told this σ, so Chapter 5's theorems apply;
* ``"per_step"``: σ is the per-step standard deviation of the increment, z ← z + Δt·u + σ·ξ — an
  inference from the author's bicycle code (the robot's code was never published). The plant's
  diffusion is then σ/√Δt ≈ 32× the σ the filters are told, so no guarantee of Chapter 5 applies.

What the filters are told (``model_diffusion``): ``"stated"`` (default) publishes σ as written in
(5.9), which gives the thesis's η = 2σ/R_c = 0.006 (docs/stochastic.md §η); ``"effective"`` publishes
the diffusion the simulated increments really have (σ/√Δt under ``per_step``, σ under
``euler_maruyama``), so that the SDE theory of Chapter 5 describes the simulated plant.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.config_schema import Rule, choice, nonnegative, positive
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.constraints import Constraint

NOISE_CONVENTIONS = ("per_step", "euler_maruyama")
MODEL_DIFFUSIONS = ("stated", "effective")


class StochasticSingleIntegrator(ControlAffineModel):
    """dz = u dt + diag(σ) dw (thesis (5.9)): f = 0, g = I, constant diagonal σ."""

    state_dim = 2
    control_dim = 2
    noise_dim = 2
    #: σ(x) does not depend on x (lets η (5.14) be computed in closed form)
    constant_diffusion = True

    def __init__(self, sigma) -> None:
        self.sigma = np.asarray(sigma, dtype=float)
        if self.sigma.shape != (2,) or np.any(self.sigma < 0):
            raise ConfigError(f"sigma must be two non-negative numbers, got {sigma}")
        self._sigma_matrix = np.diag(self.sigma)

    def f(self, x):
        return np.zeros(np.shape(x))

    # g and σ are constant: read-only broadcast views, so a batch of 10⁵ states allocates nothing
    def g(self, x):
        return np.broadcast_to(np.eye(2), np.shape(x)[:-1] + (2, 2))

    def f_jacobian(self, x):
        return np.zeros(np.shape(x) + (2,))

    def g_jacobian(self, x):
        return np.zeros(np.shape(x)[:-1] + (2, 2, 2))

    def diffusion(self, x):
        return np.broadcast_to(self._sigma_matrix, np.shape(x)[:-1] + (2, 2))

    def expressions(self, x, code):
        return ["0.0", "0.0"], [["1.0", "0.0"], ["0.0", "1.0"]]


class DiscInterior(Constraint):
    """Inside a disc: h(x) = 1 − ‖p − c‖²/R² ≥ 0 with p = x[indices] (Example 5.1 with B = 1 − h)."""

    #: ∂²h/∂x² does not depend on x (the S-CBF's Itô term (5.3) is then a constant for a constant σ)
    constant_hessian = True

    def __init__(self, name: str, center, radius: float, indices=(0, 1)) -> None:
        if not radius > 0:
            raise ConfigError(f"disc radius must be positive, got {radius}")
        self.name = name
        self.center = np.asarray(center, dtype=float)
        self.radius = float(radius)
        self.indices = tuple(indices)

    def value(self, t, x):
        d = np.asarray(x)[..., self.indices] - self.center
        return 1.0 - np.einsum("...i,...i->...", d, d) / self.radius**2

    def grad(self, t, x):
        x = np.asarray(x)
        out = np.zeros(x.shape)
        out[..., self.indices] = -2.0 * (x[..., self.indices] - self.center) / self.radius**2
        return out

    def hessian(self, t, x):
        x = np.asarray(x)
        out = np.zeros(x.shape + x.shape[-1:])
        for i in self.indices:
            out[..., i, i] = -2.0 / self.radius**2
        return out

    def expression(self, x, code):
        """h and ∂h/∂x as source, with the operations of :meth:`value` and :meth:`grad` in their order."""
        r2 = code.constant(self.radius**2)
        d = [f"({x[i]} - {code.constant(c)})" for i, c in zip(self.indices, self.center.tolist())]
        grad = ["0.0"] * len(x)
        for i, di in zip(self.indices, d):
            grad[i] = f"-2.0 * {di} / {r2}"
        return f"1.0 - ({' + '.join(f'{di} * {di}' for di in d)}) / {r2}", grad, "0.0"

    def noise_gain_sup(self, sigma: np.ndarray, level: float) -> float:
        """sup ‖∂h/∂x·σ‖ over {x : 1 − h(x) < level} for a constant σ (n × q): the η of (5.14) in closed form.

        ∂h/∂x·σ = −(2/R²)(p − c)ᵀσ_p with σ_p the position rows of σ, and the set is ‖p − c‖ < R√level,
        so the supremum is 2√level·‖σ_p‖₂/R (‖·‖₂ the spectral norm).
        """
        sigma_p = np.asarray(sigma, dtype=float)[list(self.indices), :]
        return 2.0 * math.sqrt(level) * float(np.linalg.norm(sigma_p, 2)) / self.radius


def plant_step(x: np.ndarray, u: np.ndarray, xi: np.ndarray, dt: float, noise_scale: np.ndarray) -> np.ndarray:
    """One step of (5.9) for any leading batch shape: z + Δt·u + noise_scale·ξ.

    The single env and the native vector env both call this, so that equal seeds give bit-equal
    trajectories (element-wise numpy arithmetic does not depend on the batch shape).
    """
    return x + dt * u + noise_scale * xi


def goal_distance(x: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """‖z − s_g‖ for any leading batch shape (one formula for the single and the vector env)."""
    d = x - goal
    return np.sqrt(np.einsum("...i,...i->...", d, d))


class StochasticRobotEnv(SafeControlEnv):
    """``safe_envs/StochasticRobot-v0``: reach a goal outside a disc-shaped safe set under noise (Example 5.1).

    Observation: z = [x, y]. Action: u = [v_x, v_y] (physical, or [-1, 1]² with
    ``normalize_actions``). Reward: −Δt·‖z − s_g‖. Truncated at T (``horizon``); never terminated
    (leaving the safe set is a cost). ``info["barrier"]``: B(z) = (x² + y²)/R_c²;
    ``info["goal_reached"]``: ‖z − s_g‖ ≤ R_g. All noise comes from ``self.np_random``
    (two standard normals per step, nothing else), which the vector env relies on.
    """

    task_outcome_keys = ("goal_reached",)
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 0.001,  # Example 5.1
                "horizon": 1.0,  # T = 1 s
                "v_max": 10.0,  # |v_x|, |v_y| ≤ v_max
                "safe_radius": 1.0,  # R_c
                "goal": [2.0, 2.0],  # s_g
                "goal_radius": 0.25,  # R_g
                "initial_state": [1.0 / math.sqrt(2.0), 0.0],  # B(z₀) = 0.5 = γ
                "noise_fraction": 0.3,  # σ_x = σ_y = 0.3·v_max·Δt
                "sigma": None,  # explicit [σ_x, σ_y] instead of noise_fraction·v_max·Δt
                "noise_convention": "euler_maruyama",  # (5.9) is an Itô SDE; "per_step": docs/stochastic.md §Noise
                "model_diffusion": "stated",  # σ the filters see: "stated" (5.9) or "effective"
                "filter_facts": {
                    # Table 5.1 row 1 (α, β of (5.6)) and Table 5.2 row 1 (ρ_d of (5.13), γ of (5.5));
                    # the study runs every row
                    "stochastic": {"alpha": 0.1, "beta": 0.01},
                    "risk_aware": {"rho_d": 0.01, "gamma": 0.5},
                },
                "agent": {"name": "proportional", "gain": 2.0},  # u₀ = −k(z − s_g), k = 2
            }
        )
        return config

    @classmethod
    def config_rules(cls):
        """Ranges and shapes of Example 5.1's numbers (the rest follows from the defaults' types)."""
        return {
            **super().config_rules(),
            "v_max": positive(),
            "safe_radius": positive(),
            "goal": Rule("array", shape=(2,)),
            "goal_radius": positive(),
            "initial_state": Rule("array", shape=(2,)),
            "noise_fraction": nonnegative(),
            "sigma": nonnegative("array", shape=(2,), optional=True),
            "noise_convention": choice(*NOISE_CONVENTIONS),
            "model_diffusion": choice(*MODEL_DIFFUSIONS),
        }

    def _build_spec(self) -> SafetySpec:
        c = self.config
        if c["integrator"] != "euler":
            raise ConfigError("StochasticRobot-v0 integrates its SDE with Euler–Maruyama; integrator must be 'euler'")
        if c["noise_convention"] not in NOISE_CONVENTIONS:
            raise ConfigError(f"noise_convention must be one of {NOISE_CONVENTIONS}, got {c['noise_convention']!r}")
        if c["model_diffusion"] not in MODEL_DIFFUSIONS:
            raise ConfigError(f"model_diffusion must be one of {MODEL_DIFFUSIONS}, got {c['model_diffusion']!r}")
        v_max = float(c["v_max"])
        if c["sigma"] is None:
            sigma = np.full(2, float(c["noise_fraction"]) * v_max * self.dt)
        else:
            sigma = np.asarray(c["sigma"], dtype=float)
        per_step = c["noise_convention"] == "per_step"
        #: standard deviation of each step's increment
        self.noise_scale = sigma.copy() if per_step else sigma * math.sqrt(self.dt)
        model_sigma = sigma / math.sqrt(self.dt) if (per_step and c["model_diffusion"] == "effective") else sigma
        self.goal = np.asarray(c["goal"], dtype=float)
        return SafetySpec(
            model=StochasticSingleIntegrator(model_sigma),
            constraints=(DiscInterior("safe_set", (0.0, 0.0), float(c["safe_radius"])),),
            input_bounds=InputBounds.symmetric([v_max, v_max]),
            metadata={"noise_convention": c["noise_convention"], "sigma": sigma.tolist()},
        )

    def _initial_state(self, options):
        if options and "initial_state" in options:
            return np.asarray(options["initial_state"], dtype=float)
        return np.asarray(self.config["initial_state"], dtype=float)

    def plant_derivative(self, x, u):
        """The drift f + g u = u of (5.9) (the noise enters in :meth:`_integrate`)."""
        return np.asarray(u, dtype=float).copy()

    def _integrate(self, x, u):
        return plant_step(x, u, self.np_random.standard_normal(2), self.dt, self.noise_scale)

    def barrier(self, x) -> np.ndarray:
        """B(z) = (x² + y²)/R_c² of Example 5.1 (= 1 − h)."""
        return 1.0 - self.safety_spec.constraints[0].value(self.t, x)

    def _reward(self, x, u, x_next):
        return -self.dt * float(goal_distance(x_next, self.goal))

    def _extra_info(self):
        return {
            "barrier": float(self.barrier(self._state)),
            "goal_reached": bool(goal_distance(self._state, self.goal) <= self.config["goal_radius"]),
        }

    def _draw(self, ax):
        draw_scene(ax, self.config)
        traj = np.asarray(self._trajectory)
        ax.plot(traj[:, 0], traj[:, 1], "b-", lw=1.2)
        ax.plot(*traj[-1], "bo", ms=4)


def draw_scene(ax, config: dict) -> None:
    """Fig. 5.1's elements: the safe disc, the goal disc, the initial state."""
    from matplotlib.patches import Circle

    ax.add_patch(Circle((0.0, 0.0), config["safe_radius"], fill=False, ec="g", lw=1.5, label="safe set S (B < 1)"))
    ax.add_patch(Circle(tuple(config["goal"]), config["goal_radius"], color="gold", alpha=0.6, label="goal"))
    ax.plot(*config["initial_state"], "ks", ms=5, label="z₀")
    ax.set_xlim(-1.3, 2.5)
    ax.set_ylim(-1.3, 2.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
