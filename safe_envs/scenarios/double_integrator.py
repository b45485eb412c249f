"""Koopman fixed-time identification: a double integrator tracking a lemniscate among two
obstacles in an unknown wind (thesis §4.4.2).

Dynamics (4.55):  ẋ = v_x, ẏ = v_y, v̇_x = a_x + d_x(z), v̇_y = a_y + d_y(z),  z = [x, y, v_x, v_y].

* Wind acceleration d_i(z) = C_d(w_i(p) − v_i), i ∈ {x, y}, with w(p) a spatially varying wind
  velocity: one draw per episode of the seeded gust field :class:`safe_envs.disturbances.GustField`
  (frozen in time, so d depends on z only, as (4.28) requires). The thesis bounds
  ‖d‖∞ ≤ C = 10; the plant saturates each d_i to [−C, C] so that this known bound holds for every
  draw (docs/koopman.md §Parameters: the wind amplitude, length scale and C_d are ours — the
  thesis's gust data are not published).
* Obstacles: discs centred on (−2.5, 0) and (2, −1) with R = 1.5 m, h_i(z) = ‖p − c_i‖² − R²
  (§4.4.2); relative degree 2, so the filters use their future-focused form (2.17)
  (:class:`safe_envs.constraints.static_obstacle.FutureFocusedCircle`).
* Reference: the Gerono lemniscate x* = 4 sin(0.2πt), y* = 4 sin(0.2πt)cos(0.2πt) (one figure
  eight in 10 s); Δt = 1e-3 s, t_f = 10 s (§4.4.2).
* Input bounds |a_i| ≤ 100 m/s² (the thesis gives none; the author's Koopman code bounds its
  single integrator's input by 100, docs/koopman.md §Parameters).
* Measurement noise (``measurement_noise``): the thesis injects additive Gaussian noise into the
  measured x and ẋ the identification law reads. The env draws it each step from its own
  ``np_random`` and publishes the reading in :attr:`sensor` (``sensor.x``, ``sensor.xdot``: the
  noisy state and rate at the start of the last step); the true state stays the filter's state.

The initial state is the reference at t = 0 (z₀ = [0, 0, 0.8π, 0.8π]) — not stated by the thesis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safe_envs.constraints.static_obstacle import CircleExterior
from safe_envs.disturbances import GustField
from safe_envs.dynamics.double_integrator import PlanarDoubleIntegrator
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec


@dataclass(frozen=True)
class Lemniscate:
    """x* = A sin(ωt), y* = A sin(ωt)cos(ωt) with derivatives (the §4.4.2 reference, A = 4, ω = 0.2π)."""

    amplitude: float = 4.0
    omega: float = 0.2 * math.pi

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p*, ṗ*, p̈*) at t; y* = (A/2) sin(2ωt)."""
        A, w = self.amplitude, self.omega
        s, c = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        p = np.array([A * s, 0.5 * A * s2])
        v = np.array([A * w * c, A * w * c2])
        a = np.array([-A * w * w * s, -2.0 * A * w * w * s2])
        return p, v, a


class SensorReading:
    """The noisy measurement (x, ẋ) of the state and rate at the start of the env's last step."""

    def __init__(self) -> None:
        self.x: np.ndarray | None = None
        self.xdot: np.ndarray | None = None


class DoubleIntegratorLemniscateEnv(SafeControlEnv):
    """``safe_envs/DoubleIntegratorLemniscate-v0``: track the lemniscate, avoid two discs, unknown wind.

    Observation: z. Action: u = [a_x, a_y]. Reward: −dt·‖p − p*(t)‖. Never terminated early;
    truncated at ``horizon``. ``info``: ``disturbance`` (the true d(z) at the step start, for
    plots only — filters never read it), ``reference`` (p*(t)), ``tracking_error``.
    """

    task_outcome_keys = ("collided",)

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 1e-3,  # §4.4.2
                "horizon": 10.0,  # one figure eight
                "u_max": 100.0,  # docs/koopman.md §Parameters
                "obstacle_centers": [[-2.5, 0.0], [2.0, -1.0]],  # §4.4.2
                "obstacle_radius": 1.5,  # §4.4.2
                "reference": {"amplitude": 4.0, "omega": 0.2 * math.pi},  # §4.4.2
                "wind": {
                    "drag": 1.0,  # C_d [1/s] (ours)
                    "bound": 10.0,  # C: ‖d‖∞ ≤ C (§4.4.2); d is saturated to it
                    "amplitude": 3.0,  # RMS wind speed per component [m/s] (ours)
                    "length_scale": 2.0,  # [m] (ours)
                    "n_modes": 32,
                },
                "measurement_noise": {"state_std": 0.0, "rate_std": 0.0},  # Gaussian, on the sensor reading
                "initial_state": None,  # None: the reference at t = 0
                "filter_facts": {
                    # the Koopman filters use the FF-CBF form (2.17) of h_1, h_2 with the Chapter 2
                    # horizon (their default); α(h) = h (§4.4.2)
                    "koopman": {"alpha": 1.0},
                    # the generic filters on the known model (no disturbance estimate): exponential CBF
                    # rows ḧ + l1 ḣ + l0 h ≥ 0 on the relative-degree-2 discs, both roots at −1, i.e.
                    # α(h) = h in both stages (docs/koopman.md §Parameters)
                    "exponential": {"l0": 1.0, "l1": 2.0},
                },
                "agent": {"name": "lemniscate-tracker"},
            }
        )
        return config

    def _build_spec(self) -> SafetySpec:
        c = self.config
        noise = c["measurement_noise"]
        self._noise_x, self._noise_xdot = float(noise["state_std"]), float(noise["rate_std"])
        if self._noise_x < 0 or self._noise_xdot < 0:
            raise ConfigError(f"measurement_noise stds must be ≥ 0, got {noise}")
        wind = c["wind"]
        self.drag, self.wind_bound = float(wind["drag"]), float(wind["bound"])
        if not (self.drag >= 0 and self.wind_bound > 0):
            raise ConfigError(f"wind needs drag ≥ 0 and bound C > 0, got {wind}")
        self.reference = Lemniscate(float(c["reference"]["amplitude"]), float(c["reference"]["omega"]))
        self.sensor = SensorReading()
        self.wind_field: GustField | None = None
        self._last_disturbance: tuple[bytes, np.ndarray] | None = None  # (state bytes, d) of the last single state
        obstacles = tuple(
            CircleExterior(f"h{i + 1}", center, float(c["obstacle_radius"])) for i, center in enumerate(c["obstacle_centers"])
        )
        return SafetySpec(model=PlanarDoubleIntegrator(), constraints=obstacles, input_bounds=InputBounds.symmetric([c["u_max"]] * 2))

    @property
    def measurement_noisy(self) -> bool:
        """True when the sensor reading carries noise (then estimators should read :attr:`sensor`)."""
        return self._noise_x > 0 or self._noise_xdot > 0

    def _draw_wind(self) -> GustField:
        w = self.config["wind"]
        self._last_disturbance = None  # a new field: forget the last value
        return GustField(
            seed=self.np_random, amplitude=float(w["amplitude"]), n_modes=int(w["n_modes"]),
            length_scale=float(w["length_scale"]), dim=2,
        )

    def _initial_state(self, options):
        self.wind_field = self._draw_wind()
        z0 = self.config["initial_state"]
        if options and "initial_state" in options:
            z0 = options["initial_state"]
        if z0 is None:
            p, v, _ = self.reference(0.0)
            return np.concatenate([p, v])
        z0 = np.asarray(z0, dtype=float)
        if z0.shape != (4,):
            raise ConfigError(f"initial_state must be 4 numbers [x, y, vx, vy], got {z0}")
        return z0

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """The true wind acceleration d(z) = clip(C_d(w(p) − v), −C, C) on the velocity rows (4.55).

        x may be one state or a batch (..., 4). The last single state's value is kept: a step asks
        for d at its start state twice (the integration, then the info of the previous step's end
        state is the same state), and the wind field costs a sum over its modes.
        """
        x = np.asarray(x, dtype=float)
        key = x.tobytes() if x.shape == (4,) else None
        if key is not None and self._last_disturbance is not None and self._last_disturbance[0] == key:
            return self._last_disturbance[1].copy()
        d = np.zeros(x.shape)
        wind = self.wind_field.velocity(0.0, x[..., 0:2])
        d[..., 2:4] = np.clip(self.drag * (wind - x[..., 2:4]), -self.wind_bound, self.wind_bound)
        if key is not None:
            self._last_disturbance = (key, d.copy())
        return d

    def plant_derivative(self, x, u):
        return self.safety_spec.model.xdot(x, u) + self.disturbance(x)

    def step(self, action):
        x = self.state  # the reading is of the state and rate at the start of this step
        out = super().step(action)
        rng = self.np_random
        self.sensor.x = x + self._noise_x * rng.standard_normal(4) if self._noise_x > 0 else x
        xdot = self.state_derivative
        self.sensor.xdot = xdot + self._noise_xdot * rng.standard_normal(4) if self._noise_xdot > 0 else xdot.copy()
        return out

    def _reward(self, x, u, x_next):
        return -self.dt * self._tracking_error(x_next, self.t + self.dt)

    def _tracking_error(self, x, t) -> float:
        p, _, _ = self.reference(t)
        return math.hypot(x[0] - p[0], x[1] - p[1])

    def _extra_info(self):
        p, _, _ = self.reference(self.t)
        return {
            "disturbance": self.disturbance(self._state)[2:4].tolist(),
            "reference": p.tolist(),
            "tracking_error": self._tracking_error(self._state, self.t),
            "collided": any(h < 0.0 for h in self.safety_spec.values(self.t, self._state).values()),
        }

    def _draw(self, ax):
        from matplotlib.patches import Circle

        for center in self.config["obstacle_centers"]:
            ax.add_patch(Circle(center, self.config["obstacle_radius"], color="0.6"))
        ts = np.linspace(0.0, 10.0, 400)
        ref = np.array([self.reference(t)[0] for t in ts])
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8)
        traj = np.asarray(self._trajectory)
        ax.plot(traj[:, 0], traj[:, 1], "b-", lw=1.5)
        ax.plot(*traj[-1, :2], "bo")
        ax.set_xlim(-5.0, 5.0)
        ax.set_ylim(-3.5, 3.5)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
