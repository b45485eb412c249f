"""Highway on-ramp merge among IDM traffic (thesis §5.3.2), on highway-env's road and vehicles.

The ego (vehicle 0) is our stochastic bicycle (5.24), z = [x y ψ β v], u = [ω a],
|ω| ≤ ω̄ = π/16 rad/s, |a| ≤ ā = 2 m/s², integrated by Euler–Maruyama at Δt; the 10 highway
vehicles are highway-env IDM vehicles that see the ego as one of theirs (safe_envs.traffic).

* road: two highway lanes (centres y = 0 and 3, w_l = 3 m) and an on-ramp at θ = 3° joining
  lane 1 at x = 0 (:class:`~safe_envs.traffic.merge_road.MergeRoad`);
* the ego starts 98.75 m down the ramp on its centre line, heading along it (ψ₀ = θ, β₀ = 0),
  v_e0 ~ U[24, 26]; T = 4 s;
* vehicles 1…10: 15 m apart in x, vehicle i in lane 1 (y = 0) for even i and lane 2 (y = 3) for
  odd i, v_i0 ~ U[29, 31] (also the IDM desired speed), τ_i ~ U[0.25, 0.75] (IDM time gap);
  vehicle 2 is placed so that it is where the ego's nominal plan puts the ego at the conflict time
  t_c: x_2(0) = x_e(t_c) − v_2·t_c with x_e(t) = x_e0 + v_e0·t + ½ā t² (the LQR nominal accelerates
  at ā toward v_d = 30 m/s and reaches lane 1 around t_c; docs/highway_merge.md §Initial
  conditions; ``tests/test_highway_merge.py`` checks the unfiltered nominal hits vehicle 2);
* noise (5.24): σ_a = A_drag·Δt/m with A_drag = 0.1 + 5v̄ + 0.25v̄² (v̄ = 35 m/s, a force in N,
  divided by the mass m, docs §Noise), σ_ω = σ_a·ω̄/ā; σ_a on v̇, σ_ω on β̇.

Constraints published (``info["constraints"]``): ``road`` h_r (see
:mod:`safe_envs.constraints.road_band`) and ``collision_1`` … ``collision_10``, the rff-CBFs
h_ej with γ(h0) = 0.1h0 (:mod:`safe_envs.constraints.moving_vehicle`). Extra info: ``merged``
(|y − y_1| < 0.25 m, the author's merge test), ``ahead_of`` / ``behind`` (the numbers of the lane-1
vehicles right behind / ahead of the ego, None if none), ``collided`` (some h0 < 0: the ego's
disc of diameter d overlaps a vehicle's), ``off_road`` (the ego's centre off the road).

Observation: z (5) then every vehicle's position and velocity (10 × 4), 45 numbers.

``self.traffic`` is the traffic backend (highway-env's, :class:`~safe_envs.traffic.highway_traffic.HighwayTraffic`);
the study may substitute :class:`~safe_envs.traffic.batched_idm.BatchedIDMTraffic`, tested equal to it.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.constraints.future_focused import Horizon, Relaxation
from safe_envs.constraints.moving_vehicle import TrafficBarrierTerms, VehicleCollisionBarrier
from safe_envs.config import configs_dir, load_yaml
from safe_envs.constraints.road_band import RoadBarrier
from safe_envs.dynamics.stochastic_bicycle import StochasticBicycle
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.traffic.highway_traffic import HighwayTraffic, TrafficSnapshot
from safe_envs.traffic.merge_road import MergeRoad

#: the file ``python -m safe_envs.app.studies.highway_eta`` writes (configs/): the one home of the measured η_i (docs §η)
ETA_FILE = "highway-merge-eta.yaml"
NOISE_CONVENTIONS = ("euler_maruyama", "per_step")


@functools.lru_cache(maxsize=1)
def measured_eta() -> dict[str, list[float]]:
    """η_i of Table 5.3 per kind (``road``, ``collision``) as measured, read from configs/:data:`ETA_FILE`."""
    risk = load_yaml(configs_dir() / ETA_FILE)["env"]["risk"]
    return {kind: [float(v) for v in risk[kind]["eta"]] for kind in ("road", "collision")}


def drag_noise(config: dict, dt: float) -> tuple[float, float]:
    """(σ_ω, σ_a) of §5.3.2: σ_a = A_drag(v̄)·Δt/m, A_drag = c0 + c1v̄ + c2v̄², σ_ω = σ_a·ω̄/ā."""
    c0, c1, c2 = (float(c) for c in config["drag_coefficients"])
    vbar = float(config["drag_speed"])
    sigma_a = (c0 + c1 * vbar + c2 * vbar**2) * dt / float(config["vehicle_mass"])
    return sigma_a * float(config["omega_max"]) / float(config["accel_max"]), sigma_a


class HighwayMergeEnv(SafeControlEnv):
    """``safe_envs/HighwayMerge-v0``: merge from the on-ramp among 10 IDM vehicles (thesis §5.3.2)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    task_outcome_keys = ("merged", "collided", "off_road")

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        config = super().default_config()
        config.update(
            {
                "dt": 0.01,  # not given for §5.3.2; the bicycle studies' step (docs/highway_merge.md §Noise)
                "horizon": 4.0,  # T = 4 s
                "lr": 1.0,  # l_r of (5.24): 1.0 m in all of the author's bicycle code (docs §Parameters)
                "omega_max": math.pi / 16.0,  # ω̄ (rad/s)
                "accel_max": 2.0,  # ā (m/s²)
                "lane_width": 3.0,  # w_l
                "lane_centres": [0.0, 3.0],  # lanes 1 and 2
                "ramp_angle_deg": 3.0,  # θ of the on-ramp
                "ramp_start_distance": 98.75,  # the ego starts this far down the ramp
                "ego_speed": [24.0, 26.0],  # v_e0 ~ U[24, 26]
                "n_vehicles": 10,
                "vehicle_spacing": 15.0,  # m, in x
                "vehicle_speed": [29.0, 31.0],  # v_i0 ~ U[29, 31]
                "time_gap": [0.25, 0.75],  # IDM τ ~ U[0.25, 0.75]
                "conflict_vehicle": 2,  # the vehicle the nominal plan would hit
                "conflict_time": 1.5,  # t_c (s) of the placement rule (docs §Initial conditions)
                "collision_distance": 2.0,  # d = 2R of h0 (2.13) (docs §Parameters)
                "relaxation_gain": 0.1,  # γ(h0) = 0.1·h0 of the rff-CBF
                "tau_bar": 5.0,  # τ̄ of (2.18) (§2.3.1)
                "road_taus": [0.0, 1.0],  # h_r = h_{r,0}(z, 0) + h_{r,0}(z, 1)
                "merge_tolerance": 0.25,  # merged: |y − y_1| < 0.25 m at the end (author's merge test)
                "drag_coefficients": [0.1, 5.0, 0.25],  # A_drag = 0.1 + 5v̄ + 0.25v̄² (N)
                "drag_speed": 35.0,  # v̄ (m/s)
                "vehicle_mass": 1500.0,  # kg, to turn A_drag into an acceleration (our choice, docs §Noise)
                "noise_convention": "euler_maruyama",  # σ√Δt·ξ per step (the SDE (5.24)); "per_step": σ·ξ
                "sigma": None,  # explicit [σ_ω, σ_a] instead of the drag rule
                # the cascaded RA-CBF of §5.3.2: ρ_{d,i} of Table 5.5 and η_i of Table 5.3 as we measured it
                # (``python -m safe_envs.app.studies.highway_eta`` rewrites configs/highway-merge-eta.yaml; docs §η)
                "risk": {
                    "road": {"rho_d": [0.001, 0.1, 0.25, 0.5, 0.6], "eta": measured_eta()["road"]},
                    "collision": {"rho_d": [0.05, 0.15, 0.4, 0.5, 0.6], "eta": measured_eta()["collision"]},
                },
                # B = e^{−h}, μ_i = i/5; the 11 rows computed as one vectorized condition; α(h) = h in (5.12)
                # (the thesis gives no α for §5.3.2; pinned here, not left to the ra-cbf builder's default: docs §The filter)
                "filter_facts": {"risk_aware": {"barrier": "exponential", "levels": [0.2, 0.4, 0.6, 0.8, 1.0], "stacked": True, "alpha": "linear:1.0"}},
                "agent": {"name": "merge-lqr", "speed": 30.0, "target_lane": 0.0, "q": 100.0, "r": 1.0},
            }
        )
        return config

    # ------------------------------------------------------------------ spec
    def _build_spec(self) -> SafetySpec:
        c = self.config
        if c["integrator"] != "euler":
            raise ConfigError("HighwayMerge-v0 integrates its SDE (5.24) with Euler–Maruyama; integrator must be 'euler'")
        if c["noise_convention"] not in NOISE_CONVENTIONS:
            raise ConfigError(f"noise_convention must be one of {NOISE_CONVENTIONS}, got {c['noise_convention']!r}")
        n = int(c["n_vehicles"])
        if not 1 <= int(c["conflict_vehicle"]) <= n:
            raise ConfigError(f"conflict_vehicle must be one of 1…{n}, got {c['conflict_vehicle']}")
        self.road = MergeRoad(float(c["lane_width"]), tuple(float(y) for y in c["lane_centres"]), float(c["ramp_angle_deg"]))
        self.traffic = HighwayTraffic(self.road)
        self.snapshot = TrafficSnapshot.empty(n)
        sigma_omega, sigma_a = drag_noise(c, self.dt) if c["sigma"] is None else (float(c["sigma"][0]), float(c["sigma"][1]))
        self.noise_scale = np.array([sigma_omega, sigma_a]) * (math.sqrt(self.dt) if c["noise_convention"] == "euler_maruyama" else 1.0)
        horizon = Horizon(tau_bar=float(c["tau_bar"]))
        relaxation = Relaxation(float(c["relaxation_gain"]), mode="constant")
        road = RoadBarrier("road", self.road.highway_band, self.road.ramp_band, self.road.highway_lower_edge, c["road_taus"])
        bank = TrafficBarrierTerms(self.snapshot, float(c["collision_distance"]), horizon, relaxation)
        collisions = tuple(VehicleCollisionBarrier(f"collision_{j + 1}", bank, j) for j in range(n))
        return SafetySpec(
            model=StochasticBicycle(sigma_omega, sigma_a, float(c["lr"])),
            constraints=(road, *collisions),
            input_bounds=InputBounds.symmetric([float(c["omega_max"]), float(c["accel_max"])]),
            metadata={"sigma": [sigma_omega, sigma_a], "noise_convention": c["noise_convention"]},
        )

    def _filter_facts(self) -> dict[str, dict[str, Any]]:
        """Group ``risk_aware`` gets ρ_d and η per constraint name: ``road`` from ``risk.road``, every
        ``collision_j`` from ``risk.collision`` (Tables 5.3 and 5.5 have one row for all 10 vehicles)."""
        facts = super()._filter_facts()
        risk = self.config["risk"]
        group = dict(facts.get("risk_aware", {}))
        for key in ("rho_d", "eta"):
            group[key] = {name: list(risk["road" if name == "road" else "collision"][key]) for name in self.safety_spec.names}
        facts["risk_aware"] = group
        return facts

    def _build_observation_space(self) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, shape=(5 + 4 * int(self.config["n_vehicles"]),), dtype=np.float64)

    def _observation(self) -> np.ndarray:
        s = self.snapshot
        return np.concatenate([self._state, s.positions.ravel(), s.velocities.ravel()])

    # ------------------------------------------------------------------ episode
    def _initial_state(self, options):
        c, rng = self.config, self.np_random
        theta = self.road.ramp_angle
        p0 = self.road.ramp_point(float(c["ramp_start_distance"]))
        v_e0 = float(rng.uniform(*c["ego_speed"]))
        z0 = np.array([p0[0], p0[1], theta, 0.0, v_e0])
        n = int(c["n_vehicles"])
        speeds = rng.uniform(*c["vehicle_speed"], size=n)
        gaps = rng.uniform(*c["time_gap"], size=n)
        seed = int(rng.integers(2**31 - 1))
        self.traffic.reset(self.traffic_positions(z0, speeds), speeds, gaps, seed, z0)
        self.traffic.snapshot_into(self.snapshot, 0.0)
        return z0

    def traffic_positions(self, z0: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Vehicle i (1-based) at x_k + s·(k − i), k the conflict vehicle, lane 1 for even i, lane 2 for odd i;
        x_k = x_e(t_c) − v_k·t_c with x_e(t) = x_e0 + v_e0·t + ½ā t² (module docstring)."""
        c = self.config
        k, tc = int(c["conflict_vehicle"]), float(c["conflict_time"])
        x_conflict = z0[0] + z0[4] * tc + 0.5 * float(c["accel_max"]) * tc * tc
        xk = x_conflict - speeds[k - 1] * tc
        lo, hi = sorted(float(y) for y in c["lane_centres"])
        i = np.arange(1, len(speeds) + 1)
        return np.stack([xk + float(c["vehicle_spacing"]) * (k - i), np.where(i % 2 == 0, lo, hi)], axis=-1)

    def plant_derivative(self, x, u):
        """The drift f(z) + g(z)u of (5.24) (the noise enters in :meth:`_integrate`)."""
        return self.safety_spec.model.xdot(x, u)

    def _integrate(self, x, u):
        """Euler–Maruyama for the ego; then the traffic moves one step with the ego seen at the step's start."""
        xi = self.np_random.standard_normal(2)
        z = x + self.dt * self.state_derivative
        z[3] += self.noise_scale[0] * xi[0]
        z[4] += self.noise_scale[1] * xi[1]
        self.traffic.sync_ego(x)
        self.traffic.step(self.dt)
        return z

    def _post_step(self, x):
        self.traffic.sync_ego(x)
        self.traffic.snapshot_into(self.snapshot, (self.steps + 1) * self.dt)
        return x

    # ------------------------------------------------------------------ info
    def separations(self) -> np.ndarray:
        """h0 = ‖p_e − p_j‖² − d² (2.13) for every vehicle, now."""
        z = self._state
        d2 = float(self.config["collision_distance"]) ** 2
        return np.sum((self.snapshot.positions - z[:2]) ** 2, axis=-1) - d2

    def neighbours(self) -> tuple[int | None, int | None]:
        """(ahead_of, behind): numbers of the lane-1 vehicles right behind and right ahead of the ego in x."""
        lane1 = min(float(y) for y in self.config["lane_centres"])
        in_lane = np.flatnonzero(np.abs(self.snapshot.positions[:, 1] - lane1) < 0.5 * float(self.config["lane_width"]))
        dx = self.snapshot.positions[in_lane, 0] - self._state[0]
        behind_me, ahead_me = in_lane[dx < 0], in_lane[dx >= 0]
        ahead_of = int(behind_me[np.argmax(dx[dx < 0])]) + 1 if behind_me.size else None
        behind = int(ahead_me[np.argmin(dx[dx >= 0])]) + 1 if ahead_me.size else None
        return ahead_of, behind

    def _extra_info(self) -> dict[str, Any]:
        z = self._state
        lane1 = min(float(y) for y in self.config["lane_centres"])
        ahead_of, behind = self.neighbours()
        return {
            "merged": bool(abs(z[1] - lane1) < float(self.config["merge_tolerance"])),
            "ahead_of": ahead_of,
            "behind": behind,
            "collided": bool(np.min(self.separations()) < 0.0),
            "off_road": bool(not self.road.on_road(z[0], z[1])),
        }

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from safe_envs.traffic.render import render_traffic

        return render_traffic(self.traffic, (self._state[0] + 30.0, 1.0))
