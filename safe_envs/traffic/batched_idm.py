"""highway-env's IDM traffic re-stated with arrays over the vehicles (for the study's speed only).

:class:`BatchedIDMTraffic` has :class:`~safe_envs.traffic.highway_traffic.HighwayTraffic`'s
interface and performs, for all vehicles at once, what one highway-env step does for each
(highway-env 1.12, ``IDMVehicle.act`` then ``Vehicle.step``; lane changes off):

* lane keeping — ``ControlledVehicle.steering_control`` on the vehicle's lane:
  v_lat = −K_lat·r,  ψ_ref = ψ_lane + clip(arcsin(clip(v_lat/v, ±1)), ±π/4),
  ψ̇_cmd = K_ψ·wrap(ψ_ref − ψ),  δ = arctan(2·tan(arcsin(clip(L/2·ψ̇_cmd/v, ±1)))), clipped to ±π/3;
* IDM — ``IDMVehicle.acceleration`` with the front vehicle ``Road.neighbour_vehicles`` finds (the
  nearest vehicle, ego included, with lane coordinate s_v ≥ s on the vehicle's lane within its
  width/2 + 1 m): a = a_c(1 − (v/v0)^δ) − a_c(d*/d)², d* = d0 + vτ + v·Δv/(2√(a_c·b)), clipped to ±a_max;
* kinematics — ``Vehicle.step``: β = arctan(½tanδ), p += v(cos(ψ+β), sin(ψ+β))Δt, ψ += v·sinβ/(L/2)·Δt,
  v += aΔt; then each vehicle's lane is the closest by highway-env's ``distance_with_heading``.

Speeds use highway-env's ``not_zero`` (|x| ≥ 0.01). ``tests/test_highway_traffic.py`` checks
the accelerations, positions and speeds equal highway-env's to 1e-9 over whole episodes. The env
``HighwayMerge-v0`` always runs highway-env itself; only the study may choose this class.
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from safe_envs.errors import ConfigError
from safe_envs.traffic.highway_traffic import TrafficSnapshot
from safe_envs.traffic.merge_road import MergeRoad

P = IDMVehicle  # the class whose (default) parameters the arrays below use


def _not_zero(x: np.ndarray, eps: float = 1e-2) -> np.ndarray:
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


def _wrap_to_pi(x: np.ndarray) -> np.ndarray:
    return ((x + np.pi) % (2 * np.pi)) - np.pi


class BatchedIDMTraffic:
    """N IDM vehicles and the ego as arrays; same interface as ``HighwayTraffic`` (no renderer)."""

    def __init__(self, road: MergeRoad) -> None:
        self.geometry = road
        lanes = road.network().lanes_list()  # the graph's order: highway-env's argmin picks the first minimum
        self._start = np.array([lane.start for lane in lanes])
        self._dir = np.array([lane.direction for lane in lanes])
        self._lat = np.array([lane.direction_lateral for lane in lanes])
        self._heading = np.array([lane.heading for lane in lanes])
        self._length = np.array([lane.length for lane in lanes])
        self._width = np.array([lane.width for lane in lanes])

    # ------------------------------------------------------------------ state
    def reset(self, positions, speeds, time_gaps, seed: int, ego_state) -> None:
        self.position = np.array(positions, dtype=float)
        self.speed = np.array(speeds, dtype=float)
        self.target_speed = self.speed.copy()
        self.heading = np.zeros(len(self.speed))
        self.time_gap = np.array(time_gaps, dtype=float)
        self.acceleration = np.zeros(len(self.speed))
        self.lane = self._closest_lanes(self.position, np.zeros(len(self.speed)))
        self.target_lane = self.lane.copy()
        self.sync_ego(ego_state)

    def sync_ego(self, ego_state) -> None:
        self.ego_position = np.array([float(ego_state[0]), float(ego_state[1])])
        self.ego_heading = float(ego_state[2])
        self.ego_speed = float(ego_state[4])

    def _local(self, px: np.ndarray, py: np.ndarray, lane: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, r) of the points (px, py) in lanes ``lane`` (broadcast): StraightLane.local_coordinates."""
        dx, dy = px - self._start[lane, 0], py - self._start[lane, 1]
        return dx * self._dir[lane, 0] + dy * self._dir[lane, 1], dx * self._lat[lane, 0] + dy * self._lat[lane, 1]

    def _closest_lanes(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """RoadNetwork.get_closest_lane_index with the heading: argmin |r| + max(s − L, 0) + max(−s, 0) + |wrap(ψ − ψ_lane)|."""
        all_lanes = np.arange(len(self._length))[None, :]
        s, r = self._local(positions[:, 0, None], positions[:, 1, None], all_lanes)
        angle = np.abs(_wrap_to_pi(headings[:, None] - self._heading[None, :]))
        dist = np.abs(r) + np.maximum(s - self._length, 0) + np.maximum(0 - s, 0) + angle
        return np.argmin(dist, axis=1)

    # ------------------------------------------------------------------ one step
    def _steering(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """δ of the lane keeping, from the lateral offsets r in the target lanes and the speeds ``not_zero(v)``."""
        heading_command = np.arcsin(np.clip(-P.KP_LATERAL * r / v, -1, 1))
        heading_ref = self._heading[self.target_lane] + np.clip(heading_command, -np.pi / 4, np.pi / 4)
        rate = P.KP_HEADING * _wrap_to_pi(heading_ref - self.heading)
        slip = np.arcsin(np.clip(P.LENGTH / 2 / v * rate, -1, 1))
        return np.clip(np.arctan(2 * np.tan(slip)), -P.MAX_STEERING_ANGLE, P.MAX_STEERING_ANGLE)

    def _accelerations(self, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
        """IDM accelerations; ``cos``, ``sin`` of the vehicles' headings."""
        n = len(self.speed)
        lane = self.lane
        # Road.vehicles order: the traffic, then the ego (last column)
        px = np.append(self.position[:, 0], self.ego_position[0])
        py = np.append(self.position[:, 1], self.ego_position[1])
        vx = np.append(self.speed * cos, self.ego_speed * np.cos(self.ego_heading))
        vy = np.append(self.speed * sin, self.ego_speed * np.sin(self.ego_heading))
        s_all, r_all = self._local(px[None, :], py[None, :], lane[:, None])  # (n, n + 1) in each vehicle's lane
        s_self = s_all[np.arange(n), np.arange(n)]
        half = self._width[lane][:, None] / 2 + 1.0
        on_lane = (np.abs(r_all) <= half) & (-Vehicle.LENGTH <= s_all) & (s_all < self._length[lane][:, None] + Vehicle.LENGTH)
        on_lane[np.arange(n), np.arange(n)] = False
        ahead = on_lane & (s_all >= s_self[:, None])
        accel = P.COMFORT_ACC_MAX * (1 - np.power(np.maximum(self.speed, 0) / np.abs(_not_zero(self.target_speed)), P.DELTA))
        # the nearest vehicle ahead; among equal s the last in Road.vehicles order (``s_v <= s_front``)
        s_ahead = np.where(ahead, s_all, np.inf)
        front = n - np.argmin(s_ahead[:, ::-1], axis=1)
        rows = np.arange(n)
        has_front = np.isfinite(s_ahead[rows, front])
        d = s_all[rows, front] - s_self
        dv = (vx[:n] - vx[front]) * cos + (vy[:n] - vy[front]) * sin
        gap = P.DISTANCE_WANTED + self.speed * self.time_gap + self.speed * dv / (2 * np.sqrt(-P.COMFORT_ACC_MAX * P.COMFORT_ACC_MIN))
        accel = accel - np.where(has_front, P.COMFORT_ACC_MAX * np.power(gap / _not_zero(np.where(has_front, d, 1.0)), 2), 0.0)
        return np.clip(accel, -P.ACC_MAX, P.ACC_MAX)

    def step(self, dt: float) -> None:
        s, r = self._local(self.position[:, 0], self.position[:, 1], self.target_lane)
        if np.any(s > self._length[self.target_lane] - Vehicle.LENGTH / 2):
            raise ConfigError("a highway vehicle reached the end of its lane; lengthen the road (MergeRoad.highway_end)")
        steering = self._steering(r, _not_zero(self.speed))
        cos, sin = np.cos(self.heading), np.sin(self.heading)
        accel = self._accelerations(cos, sin)
        accel = np.where(self.speed > Vehicle.MAX_SPEED, np.minimum(accel, Vehicle.MAX_SPEED - self.speed), accel)
        accel = np.where(self.speed < Vehicle.MIN_SPEED, np.maximum(accel, Vehicle.MIN_SPEED - self.speed), accel)
        beta = np.arctan(1 / 2 * np.tan(steering))
        course = self.heading + beta
        position = np.empty_like(self.position)
        position[:, 0] = self.position[:, 0] + self.speed * np.cos(course) * dt
        position[:, 1] = self.position[:, 1] + self.speed * np.sin(course) * dt
        self.position = position
        self.heading = self.heading + self.speed * np.sin(beta) / (Vehicle.LENGTH / 2) * dt
        self.speed = self.speed + accel * dt
        self.acceleration = accel
        self.lane = self._closest_lanes(self.position, self.heading)

    def accelerations(self) -> np.ndarray:
        return self.acceleration.copy()

    def snapshot_into(self, snap: TrafficSnapshot, t: float) -> None:
        direction = np.stack([np.cos(self.heading), np.sin(self.heading)], -1)
        snap.update(t, self.position, self.speed[:, None] * direction, self.acceleration[:, None] * direction)
