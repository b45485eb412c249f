"""Quadrotor lemniscate tracking in wind (thesis §3.4.2, constant wind; §4.4.1, gusts).

Plant: the 12-D rigid body of (3.61) (:mod:`safe_envs.dynamics.quadrotor`), state
χ = [x, y, z, u, v, w, φ, θ, ψ, p, q, r], input [F, τφ, τθ, τψ], with aerodynamic drag Δ(χ)C_d whose
coefficients C_d are unknown to the controller:

    χ̇ = f(χ) + g(χ)u + Δ(χ)C_d                           (3.61), wind="constant"
    χ̇ = f(χ) + g(χ)u + Δ(χ)C_d + [0; d_a(t, χ); 0]       (4.54), wind="gusts"

d_a = (K_Δ‖v_r*‖/M·diag(v_r*) − Δ_a(χ))C_d with v_r* = Rᵀ(v_w + v_G(t, p)) − v_q, v_G a seeded gust
field (:class:`safe_envs.disturbances.GustField`, drawn from ``self.np_random`` at each reset).

Safe set (α = π/2):
    h₁(χ) = 1 − ((z − c_z)/p_z)^{n_z}            (3.63)  altitude in (c_z − p_z, c_z + p_z)
    h₂(χ) = cos φ cos θ − cos α                  (3.64)  thrust within α of the vertical
Both have relative degree 2 (u enters their second derivative only).

Task: the reference of the author's nominal tracker (docs/sources.md §4.3): climb to z = 2,
then, from the first time z > 1, the Gerono lemniscate x = A sin(2πf t'), y = A sin(2πf t')cos(2πf t').
Reward −dt·‖p − p_ref‖; ``info["tracking_error"]`` is the horizontal error ‖p_xy − p_ref,xy‖ (0 before
the switch, when the horizontal reference is the current position); ``info["tracking"]`` says
whether the lemniscate has started.

Numbers (AscTec Hummingbird, wind, C_d, Θ, Δt, horizon, actuation limits): docs/sources.md §4.1, §4.2;
docs/quadrotor.md §Parameters lists each with its source.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.disturbances import GustField
from safe_envs.dynamics.quadrotor import QuadrotorModel
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.expressions import SourceContext
from safe_envs.spec import InputBounds, SafetySpec

WIND_MODES = ("constant", "gusts")


def _power(s: str, k: int) -> str:
    """s**k as source; s**1 is written s (pow(s, 1) returns s exactly: s is representable)."""
    return s if k == 1 else f"{s} ** {k}"


class AltitudeBand(Constraint):
    """h₁ = 1 − ((z − c_z)/p_z)^{n_z} (3.63) on the altitude z = χ[2]; relative degree 2."""

    relative_degree = 2

    def __init__(self, name: str, center: float, half_width: float, power: int, index: int = 2) -> None:
        if not half_width > 0:
            raise ConfigError(f"altitude half-width p_z must be positive, got {half_width}")
        if int(power) != power or power < 2 or power % 2:
            raise ConfigError(f"the altitude exponent n_z must be an even integer ≥ 2, got {power}")
        self.name, self.center, self.half_width, self.power, self.index = name, float(center), float(half_width), int(power), index

    def value(self, t, x):
        s = (np.asarray(x)[..., self.index] - self.center) / self.half_width
        return 1.0 - s**self.power

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        s = (x[..., self.index] - self.center) / self.half_width
        out = np.zeros(x.shape)
        out[..., self.index] = -self.power * s ** (self.power - 1) / self.half_width
        return out

    def hessian(self, t, x):
        x = np.asarray(x, dtype=float)
        s = (x[..., self.index] - self.center) / self.half_width
        out = np.zeros(x.shape + (x.shape[-1],))
        out[..., self.index, self.index] = -self.power * (self.power - 1) * s ** (self.power - 2) / self.half_width**2
        return out

    def sparse_derivatives_floats(self, x) -> tuple[float, list[tuple[int, float]], list[tuple[int, int, float]]]:
        """(h, the nonzero entries (i, ∂h/∂χ_i), the nonzero entries (i, j, ∂²h/∂χ_i∂χ_j)) of (3.63) at one
        state on floats: h = 1 − s^n, ∂h/∂z = −n s^{n−1}/p_z, ∂²h/∂z² = −n(n−1)s^{n−2}/p_z², s = (z − c_z)/p_z."""
        n, pz = self.power, self.half_width
        s = (float(x[self.index]) - self.center) / pz
        i = self.index
        return 1.0 - s**n, [(i, -n * s ** (n - 1) / pz)], [(i, i, -n * (n - 1) * s ** (n - 2) / (pz * pz))]

    def sparse_derivatives_expression(self, x: list[str], code: SourceContext):
        """:meth:`sparse_derivatives_floats` as source in the state variables ``x`` (the same float
        operations; s once per step), for the compiled Remark 3.7 row."""
        n, pz, i = self.power, code.constant(self.half_width), self.index
        s = self._scaled_source(x, code)
        grad = f"{code.constant(-n)} * {_power(s, n - 1)} / {pz}"
        pz2 = self.half_width * self.half_width
        if n == 2:  # s**0 = 1.0 exactly: the second derivative is the constant −2·1.0/p_z², folded here
            hess = code.constant(-2 * 1.0 / pz2)
        else:
            hess = f"{code.constant(-n * (n - 1))} * {_power(s, n - 2)} / {code.constant(pz2)}"
        return f"1.0 - {s} ** {n}", [(i, grad)], [(i, i, hess)]

    def _scaled_source(self, x: list[str], code: SourceContext) -> str:
        """s = (z − c_z)/p_z as a once-per-step variable."""
        i, pz = self.index, code.constant(self.half_width)
        return code.once(("altitude", x[i], self.center, self.half_width), f"({x[i]} - {code.constant(self.center)}) / {pz}")

    def expression(self, x: list[str], code: SourceContext):
        s, pz = self._scaled_source(x, code), code.constant(self.half_width)
        grad = ["0.0"] * len(x)
        grad[self.index] = f"{code.constant(-float(self.power))} * {s} ** {self.power - 1} / {pz}"
        return f"1.0 - {s} ** {self.power}", grad, "0.0"


class TiltLimit(Constraint):
    """h₂ = cos φ cos θ − cos α (3.64) on the Euler angles φ = χ[6], θ = χ[7]; relative degree 2."""

    relative_degree = 2

    def __init__(self, name: str, alpha: float, phi_index: int = 6, theta_index: int = 7) -> None:
        if not 0 < alpha <= math.pi:
            raise ConfigError(f"the tilt limit α must be in (0, π], got {alpha}")
        self.name, self.alpha, self.i, self.j = name, float(alpha), phi_index, theta_index
        self.cos_alpha = math.cos(self.alpha)

    def value(self, t, x):
        x = np.asarray(x)
        return np.cos(x[..., self.i]) * np.cos(x[..., self.j]) - self.cos_alpha

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        a, b = x[..., self.i], x[..., self.j]
        out[..., self.i] = -np.sin(a) * np.cos(b)
        out[..., self.j] = -np.cos(a) * np.sin(b)
        return out

    def hessian(self, t, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape + (x.shape[-1],))
        a, b = x[..., self.i], x[..., self.j]
        out[..., self.i, self.i] = -np.cos(a) * np.cos(b)
        out[..., self.j, self.j] = -np.cos(a) * np.cos(b)
        out[..., self.i, self.j] = out[..., self.j, self.i] = np.sin(a) * np.sin(b)
        return out

    def sparse_derivatives_floats(self, x) -> tuple[float, list[tuple[int, float]], list[tuple[int, int, float]]]:
        """(h, nonzero ∂h/∂χ entries, nonzero ∂²h/∂χ² entries) of (3.64) at one state on floats:
        ∂h/∂φ = −sφcθ, ∂h/∂θ = −cφsθ, ∂²h/∂φ² = ∂²h/∂θ² = −cφcθ, ∂²h/∂φ∂θ = sφsθ."""
        a, b = float(x[self.i]), float(x[self.j])
        sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
        i, j = self.i, self.j
        return (
            ca * cb - self.cos_alpha,
            [(i, -sa * cb), (j, -ca * sb)],
            [(i, i, -ca * cb), (j, j, -ca * cb), (i, j, sa * sb), (j, i, sa * sb)],
        )

    def sparse_derivatives_expression(self, x: list[str], code: SourceContext):
        """:meth:`sparse_derivatives_floats` as source (the same float operations), on sines and
        cosines computed once per step and shared with the model's (3.61) terms."""
        a, b = x[self.i], x[self.j]
        sa, ca, sb, cb = self._trig_source(x, code)
        # the keys of the model's cφcθ and sφsθ (safe_envs.dynamics.quadrotor.attitude_source)
        cc = code.once(("quadrotor", "cfct", a, b), f"{ca} * {cb}")
        ss = code.once(("quadrotor", "sfst", a, b), f"{sa} * {sb}")
        # −sφ·cθ = −(sφcθ) and −cφ·sθ = −(cφsθ) exactly (negation commutes with rounding): the model's products
        sc = code.once(("quadrotor", "sfct", a, b), f"{sa} * {cb}")
        cs = code.once(("quadrotor", "cfst", a, b), f"{ca} * {sb}")
        # the negations under the model's keys too: −sφcθ and −cφcθ computed once per step for both
        neg_sc = code.once(("quadrotor", "-sfct", a, b), f"-{sc}")
        neg_cc = code.once(("quadrotor", "-cfct", a, b), f"-{cc}")
        i, j = self.i, self.j
        return (
            f"{cc} - {code.constant(self.cos_alpha)}",
            [(i, neg_sc), (j, f"-{cs}")],
            [(i, i, neg_cc), (j, j, neg_cc), (i, j, ss), (j, i, ss)],
        )

    def _trig_source(self, x: list[str], code: SourceContext) -> tuple[str, str, str, str]:
        """(sin φ, cos φ, sin θ, cos θ) as once-per-step variables, under the keys of the model's
        (3.61) terms (safe_envs.dynamics.quadrotor.attitude_source), so the step computes each once."""
        a, b = x[self.i], x[self.j]
        return tuple(code.once(("quadrotor", fn, v), f"math.{fn}({v})") for v, fn in ((a, "sin"), (a, "cos"), (b, "sin"), (b, "cos")))

    def expression(self, x: list[str], code: SourceContext):
        sa, ca, sb, cb = self._trig_source(x, code)
        grad = ["0.0"] * len(x)
        grad[self.i] = f"-{sa} * {cb}"
        grad[self.j] = f"-{ca} * {sb}"
        return f"{ca} * {cb} - {code.constant(self.cos_alpha)}", grad, "0.0"


class GeronoLemniscate:
    """The reference of the nominal tracker: hover at altitude ``altitude`` until the first time
    z > ``switch_altitude``, then x = A sin(ωt'), y = A sin(ωt')cos(ωt') = (A/2) sin(2ωt'), ω = 2πf,
    t' = t − t_switch, at that altitude. Before the switch the horizontal reference is the current
    position (no horizontal correction, only damping) — docs/sources.md §4.3.
    """

    def __init__(self, amplitude: float, frequency: float, altitude: float, switch_altitude: float) -> None:
        if not (amplitude > 0 and frequency > 0):
            raise ConfigError(f"lemniscate amplitude and frequency must be positive, got {amplitude}, {frequency}")
        self.amplitude, self.omega = float(amplitude), 2.0 * math.pi * float(frequency)
        self.altitude, self.switch_altitude = float(altitude), float(switch_altitude)

    def lemniscate(self, tau: float) -> tuple[list[float], list[float], list[float]]:
        """(position, velocity, acceleration) in xy at time ``tau`` after the switch."""
        A, w = self.amplitude, self.omega
        s, c, s2, c2 = math.sin(w * tau), math.cos(w * tau), math.sin(2 * w * tau), math.cos(2 * w * tau)
        return [A * s, 0.5 * A * s2], [A * w * c, A * w * c2], [-A * w * w * s, -2.0 * A * w * w * s2]

    def target(self, t: float, t_switch: float | None, x: np.ndarray) -> tuple[list[float], list[float], list[float]]:
        """(p_ref, v_ref, a_ref) in 3-D at time t; before the switch xy hold the current position."""
        if t_switch is None:
            return [float(x[0]), float(x[1]), self.altitude], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        p, v, a = self.lemniscate(t - t_switch)
        return [p[0], p[1], self.altitude], [v[0], v[1], 0.0], [a[0], a[1], 0.0]

    def switched(self, x: np.ndarray) -> bool:
        return float(x[2]) > self.switch_altitude


class QuadrotorLemniscateEnv(SafeControlEnv):
    """``safe_envs/QuadrotorLemniscate-v0``: track a figure-eight in wind under altitude/tilt limits.

    Observation: χ (12-D). Action: [F, τφ, τθ, τψ] (physical, or [-1, 1]⁴ with
    ``normalize_actions``). Never terminated early; truncated at ``horizon``.
    ``info``: ``constraints`` (h₁ "altitude", h₂ "attitude"), ``cost``, ``reference`` (p_ref),
    ``tracking_error`` (horizontal), ``tracking`` (lemniscate started), ``wind`` (the gust
    velocity v_G at the quadrotor, zeros for constant wind).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    task_outcome_keys = ("tracking",)

    @classmethod
    def default_config(cls):
        config = super().default_config()
        mass, g = 0.71, 9.81
        f_max = 4.0 * mass * g  # F_max = 4Mg (docs/sources.md §4.1)
        k1, k2, arm = 0.1, 0.1, 0.17
        config.update(
            {
                "dt": 1e-4,  # the author's step (docs/sources.md §4.1)
                "horizon": 15.0,  # s, ibid.
                "mass": mass,  # kg, AscTec Hummingbird
                "inertia": [0.00365, 0.00368, 0.00703],  # J_x, J_y, J_z [kg m²]
                "gravity": g,
                "k_delta": 0.03,  # K_Δ of the drag regressor (3.61); docs/sources.md §4.1
                "wind_velocity": [10.0, -8.0, -5.0],  # v_w, inertial [m/s] (§3.4.2.2 prints it as "v_r"; docs/sources.md §4.1)
                "drag_true": [0.5, 0.9, 0.1],  # C_d*, unknown to the controller (docs/sources.md §4.1)
                "drag_bounds": [[0.0, 0.0, 0.0], [2.0, 2.0, 2.0]],  # Θ
                # actuation: F ∈ [0, 4Mg]; τφ, τθ ≤ arm·F_max/4; τψ ≤ 2k₂·F_max/(4k₁)
                "thrust_max": f_max,
                "torque_max": [arm * f_max / 4.0, arm * f_max / 4.0, 2.0 * k2 * f_max / (4.0 * k1)],
                "altitude_center": 2.25,  # c_z: the author's value, consistent with λ_min(Γ) = 63.16 of §4.4.1 (thesis text: 2.5); docs/sources.md §4.2
                "altitude_half_width": 2.5,  # p_z (3.63)
                "altitude_power": 2,  # n_z (3.63)
                "tilt_limit": math.pi / 2.0,  # α (3.64)
                "initial_state": [0.0] * 12,  # χ(0) = 0
                "initial_state_noise": 0.0,  # random starts: x, y ± noise, z ∈ [0, noise], φ, θ ± 0.1·noise
                "wind": "constant",  # "constant" (3.61) | "gusts" (4.54)
                # gust field v_G (docs/quadrotor.md §Gusts): per-component RMS, modes, correlation length/time
                "gusts": {"amplitude": 2.0, "n_modes": 32, "length_scale": 2.0, "time_scale": 2.0},
                # reference of the nominal tracker (docs/sources.md §4.3)
                "reference": {"amplitude": 3.0, "frequency": 0.1, "altitude": 2.0, "switch_altitude": 1.0},
                "agent": {"name": "quadrotor-tracker"},
            }
        )
        return config

    def _build_spec(self) -> SafetySpec:
        c = self.config
        if c["wind"] not in WIND_MODES:
            raise ConfigError(f"wind must be one of {WIND_MODES}, got {c['wind']!r}")
        model = QuadrotorModel(c["mass"], c["inertia"], c["gravity"], c["k_delta"], c["wind_velocity"])
        self.drag_true = np.asarray(c["drag_true"], dtype=float)
        lo, hi = (np.asarray(b, dtype=float) for b in c["drag_bounds"])
        if self.drag_true.shape != (3,) or np.any(self.drag_true < lo) or np.any(self.drag_true > hi):
            raise ConfigError(f"drag_true must be 3 numbers inside drag_bounds, got {c['drag_true']}")
        self.reference = GeronoLemniscate(**c["reference"])
        torque = np.asarray(c["torque_max"], dtype=float)
        bounds = InputBounds(np.array([0.0, *(-torque)]), np.array([float(c["thrust_max"]), *torque]))
        constraints = (
            AltitudeBand("altitude", c["altitude_center"], c["altitude_half_width"], c["altitude_power"]),
            TiltLimit("attitude", c["tilt_limit"]),
        )
        self._wind = [float(v) for v in c["wind_velocity"]]
        self.gust_field: GustField | None = None
        return SafetySpec(model=model, constraints=constraints, input_bounds=bounds, parameter_bounds=InputBounds(lo, hi))

    def _initial_state(self, options):
        x0 = np.asarray(self.config["initial_state"], dtype=float)
        if options and "initial_state" in options:
            x0 = np.asarray(options["initial_state"], dtype=float)
        if x0.shape != (12,):
            raise ConfigError(f"initial_state must have 12 entries, got {x0.shape}")
        noise = float(self.config["initial_state_noise"])
        if noise > 0:
            x0 = x0.copy()
            x0[0:2] += self.np_random.uniform(-noise, noise, size=2)
            x0[2] += self.np_random.uniform(0.0, noise)
            x0[6:8] += self.np_random.uniform(-0.1 * noise, 0.1 * noise, size=2)
        self._gust_memo: tuple[tuple, list[float]] = ((), [])
        if self.config["wind"] == "gusts":
            self.gust_field = GustField(self.np_random, dim=3, **self.config["gusts"])
        self._t_switch = 0.0 if self.reference.switched(x0) else None
        return x0

    def gust_velocity(self, t: float, x: np.ndarray) -> list[float]:
        """v_G(t, p) at the quadrotor's position (zeros for constant wind)."""
        if self.gust_field is None:
            return [0.0, 0.0, 0.0]
        key = (float(t), float(x[0]), float(x[1]), float(x[2]))
        if key != self._gust_memo[0]:  # info at (t + Δt, χ⁺) and the next step's plant ask for the same value
            self._gust_memo = (key, self.gust_field.velocity(t, np.asarray(x[0:3], dtype=float)).tolist())
        return list(self._gust_memo[1])

    def gust_speed_bound(self) -> float | None:
        """A sure bound G ≥ ‖v_G(t, p)‖ for this episode's gust field: ‖(Σ_k |w_k,c|)_c‖ (the norm of
        :attr:`GustField.component_bounds`); None for constant wind. What (4.28) assumes the robust
        controller is told (‖d‖ ≤ C), not a value of the field."""
        if self.gust_field is None:
            return None
        return float(np.linalg.norm(self.gust_field.component_bounds))

    def gust_disturbance_bound(self, x) -> np.ndarray:
        """Componentwise bound on the unmodelled disturbance [0; d_a; 0] of (4.54) at χ = ``x``
        (:meth:`QuadrotorModel.gust_drag_bound_floats` with G = :meth:`gust_speed_bound` and C̄_d the
        upper corner of Θ); zeros for constant wind."""
        out = np.zeros(12)
        G = self.gust_speed_bound()
        if G is not None:
            upper = self.safety_spec.parameter_bounds.upper
            out[3:6] = self.safety_spec.model.gust_drag_bound_floats(x, G, upper)
        return out

    def plant_derivative(self, x, u):
        """χ̇ of (3.61) with the true C_d, plus the gust disturbance d_a of (4.54) for wind="gusts"."""
        model = self.safety_spec.model
        out = model.drift_floats(x)
        F, tx, ty, tz = (float(v) for v in u)
        out[5] -= F / model.mass
        out[9] += tx / model.jx
        out[10] += ty / model.jy
        out[11] += tz / model.jz
        wind = self._wind
        if self.gust_field is not None:
            vg = self.gust_velocity(self.t, x)
            wind = [wind[0] + vg[0], wind[1] + vg[1], wind[2] + vg[2]]
        drag = model.drag_floats(x, wind)
        cd = self.drag_true
        out[3] += drag[0] * cd[0]
        out[4] += drag[1] * cd[1]
        out[5] += drag[2] * cd[2]
        return np.array(out)

    def _post_step(self, x):
        if self._t_switch is None and self.reference.switched(x):
            self._t_switch = self.t + self.dt
        return x

    def _tracking(self) -> tuple[list[float], float]:
        x = self._state
        p_ref, _, _ = self.reference.target(self.t, self._t_switch, x)
        return p_ref, math.hypot(x[0] - p_ref[0], x[1] - p_ref[1])

    def _reward(self, x, u, x_next):
        p_ref, _, _ = self.reference.target(self.t + self.dt, self._t_switch, x_next)
        return -self.dt * math.sqrt(sum((x_next[i] - p_ref[i]) ** 2 for i in range(3)))

    def _extra_info(self):
        p_ref, err = self._tracking()
        return {
            "reference": p_ref,
            "tracking_error": err,
            "tracking": self._t_switch is not None,
            "wind": self.gust_velocity(self.t, self._state),
        }

    def _draw(self, ax):
        traj = np.asarray(self._trajectory)
        ref = self.reference
        tau = np.linspace(0.0, 2.0 * math.pi / ref.omega, 200)
        lem = np.array([ref.lemniscate(s)[0] for s in tau])
        ax.plot(lem[:, 0], lem[:, 1], "k--", lw=1.0, label="reference")
        ax.plot(traj[:, 0], traj[:, 1], "b-", lw=1.5, label="quadrotor")
        ax.plot(traj[-1, 0], traj[-1, 1], "bo")
        ax.set_xlim(-5.0, 5.0)
        ax.set_ylim(-5.0, 5.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"t = {self.t:.2f} s, z = {traj[-1, 2]:.2f} m (safe band {self.config['altitude_center'] - self.config['altitude_half_width']:.2f}"
                     f"–{self.config['altitude_center'] + self.config['altitude_half_width']:.2f} m)", fontsize=8)
