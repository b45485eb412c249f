"""Native vector env of ``safe_envs/DoubleIntegratorLemniscate-v0``: N runs of (4.55) in N wind draws.

``gym.make_vec("safe_envs/DoubleIntegratorLemniscate-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Sub-env i follows the arithmetic of :class:`~safe_envs.scenarios.double_integrator.DoubleIntegratorLemniscateEnv`
and owns the generator a single env would own after ``reset(seed=seeds[i])``. It draws from it what the
single env draws, in the same order: at each of its resets one frozen gust field
(:class:`~safe_envs.disturbances.GustField`, built from that generator exactly as the single env
builds it), and, when ``measurement_noise`` is on, the sensor noise of every step it takes. The N
fields are stacked — mode amplitudes (N, K, 2), wavevectors (N, K, 2), phases (N, K) — and the wind
w(p) = cos(p·κ + φ)·a is evaluated with the same matrix products the field uses for one position, so
the wind acceleration d(z) = clip(C_d(w(p) − v), −C, C), hence the states, are bit-identical to N single
envs (tested). The lemniscate reference is the single env's own, on floats, once per distinct step count.

``sensor`` holds the noisy reading (``x``, ``xdot``: (N, 4)) of the state and rate at the start of the
last step, as the single env's :class:`~safe_envs.scenarios.double_integrator.SensorReading`.
"""

from __future__ import annotations

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.scenarios.double_integrator import (
    DoubleIntegratorLemniscateEnv,
    SensorReading,
)
from safe_envs.vector.base import NativeVectorEnv


class DoubleIntegratorLemniscateVectorEnv(NativeVectorEnv):
    """N runs of §4.4.2 (see :class:`~safe_envs.scenarios.double_integrator.DoubleIntegratorLemniscateEnv`).

    Extra infos (arrays over sub-envs): ``disturbance`` (N, 2) the true d(z) (plots only),
    ``reference`` (N, 2) p*(t), ``tracking_error`` (N,), ``collided`` (N,)."""

    single_env_class = DoubleIntegratorLemniscateEnv

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: dict | str | None = None, **kwargs) -> None:
        super().__init__(num_envs, render_mode, config, **kwargs)
        template = self.template
        self.reference = template.reference
        self.drag, self.wind_bound = template.drag, template.wind_bound
        self.sensor = SensorReading()
        self.measurement_noisy = template.measurement_noisy
        modes = int(self.config["wind"]["n_modes"])
        n = self.num_envs
        self._wind_weights = np.zeros((n, modes, 2))
        self._wind_wavevectors = np.zeros((n, modes, 2))
        self._wind_frequencies = np.zeros((n, modes))
        self._wind_phases = np.zeros((n, modes))

    # ------------------------------------------------------------------ wind
    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        """A fresh wind draw per masked sub-env (the single env's own ``_draw_wind`` on that sub-env's
        generator, through Gymnasium's public ``np_random`` setter), then z₀ as the single env sets it."""
        template = self.template
        for i in np.flatnonzero(mask):
            template.np_random = self._generators[i]
            field = template._draw_wind()
            self._wind_weights[i] = field.weights
            self._wind_wavevectors[i] = field.wavevectors
            self._wind_frequencies[i] = field.frequencies
            self._wind_phases[i] = field.phases
        z0 = options["initial_state"] if options and "initial_state" in options else self.config["initial_state"]
        if z0 is None:
            p, v, _ = self.reference(0.0)
            z0 = np.concatenate([p, v])
        z0 = np.asarray(z0, dtype=float)
        if z0.shape != (4,):
            raise ConfigError(f"initial_state must be 4 numbers [x, y, vx, vy], got {z0}")
        self._state[mask] = z0

    def wind(self, x: np.ndarray) -> np.ndarray:
        """w(p) of every sub-env's own field at its position (N, 2): GustField.velocity at t = 0, stacked."""
        # κ stays (N, K, 2) and is read through a transposed view, the memory layout of the field's own
        # p @ κᵀ: matmul then takes the same kernel and rounds the same way (a transposed copy does not)
        arguments = np.matmul(x[:, None, 0:2], np.swapaxes(self._wind_wavevectors, 1, 2))[:, 0] - self._wind_frequencies * 0.0 + self._wind_phases
        return np.matmul(np.cos(arguments)[:, None, :], self._wind_weights)[:, 0]

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """The true wind acceleration d(z) = clip(C_d(w(p) − v), −C, C) on the velocity rows (4.55), (N, 4)."""
        d = np.zeros(x.shape)
        d[:, 2:4] = np.clip(self.drag * (self.wind(x) - x[:, 2:4]), -self.wind_bound, self.wind_bound)
        return d

    def _derivative(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.safety_spec.model.xdot(x, u) + self.disturbance(x)

    # ------------------------------------------------------------------ scenario hooks
    def _advance(self, x: np.ndarray, u: np.ndarray, active: np.ndarray) -> np.ndarray:
        stepped = self._integrate(self._derivative, x, u)
        self._read_sensor(x, active)
        return stepped

    def _read_sensor(self, x: np.ndarray, active: np.ndarray) -> None:
        """The single env's reading after its step: x + σ_x ξ, then ẋ + σ_ẋ ξ', drawn in that order from
        each stepping sub-env's generator (no draw without noise)."""
        template = self.template
        self.sensor.x = x.copy()
        self.sensor.xdot = self.state_derivative.copy()
        if not self.measurement_noisy:
            return
        for i in np.flatnonzero(active):
            rng = self._generators[i]
            if template._noise_x > 0:
                self.sensor.x[i] = x[i] + template._noise_x * rng.standard_normal(4)
            if template._noise_xdot > 0:
                self.sensor.xdot[i] = self.state_derivative[i] + template._noise_xdot * rng.standard_normal(4)

    def _references(self, shift: float) -> np.ndarray:
        """p*(k·dt + shift) for every sub-env's step count k (N, 2), on floats as the single env."""
        return self._at_unique_steps(self.steps, lambda t: self.reference(t + shift)[0] if shift else self.reference(t)[0])

    def _rewards(self, x: np.ndarray, u: np.ndarray, stepped: np.ndarray) -> np.ndarray:
        p = self._references(self.dt)
        return -self.dt * np.hypot(stepped[:, 0] - p[:, 0], stepped[:, 1] - p[:, 1])

    def _extra_info(self) -> dict[str, np.ndarray]:
        p = self._references(0.0)
        h = np.stack([np.asarray(c.value(self.t, self._state)) for c in self.safety_spec.constraints])
        return {
            "disturbance": self.disturbance(self._state)[:, 2:4],
            "reference": p,
            "tracking_error": np.hypot(self._state[:, 0] - p[:, 0], self._state[:, 1] - p[:, 1]),
            "collided": np.any(h < 0.0, axis=0),
        }

    def render(self):
        """All sub-envs' current positions over the discs and the lemniscate (``rgb_array``)."""
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from matplotlib.patches import Circle

        from safe_envs.rendering import render_frame

        def draw(ax):
            for center in self.config["obstacle_centers"]:
                ax.add_patch(Circle(center, self.config["obstacle_radius"], color="0.6"))
            ref = np.array([self.reference(s)[0] for s in np.linspace(0.0, 10.0, 400)])
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8)
            ax.plot(self._state[:, 0], self._state[:, 1], "b.", ms=2)
            ax.set_xlim(-5.0, 5.0)
            ax.set_ylim(-3.5, 3.5)
            ax.set_aspect("equal")

        return render_frame(draw)
