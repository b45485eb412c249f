"""Highway traffic on highway-env: IDM vehicles that see our ego as one of theirs.

Coupling (docs/highway_merge.md §Coupling):

* every highway vehicle is a highway-env :class:`~highway_env.vehicle.behavior.IDMVehicle` with its
  own desired time gap (``TIME_WANTED``) and desired speed (its initial speed), lane changes off
  (the thesis's vehicles keep their lane, steering toward ψ_d = 0), every other parameter
  highway-env's default;
* the ego is an :class:`EgoProxy` — a highway-env ``Vehicle`` that is never integrated by
  highway-env: before the traffic acts, the env writes our ego's position, heading ψ and speed v
  into it (:meth:`HighwayTraffic.sync_ego`), and highway-env assigns it the closest lane, so the
  IDM vehicles whose lane it occupies brake for it exactly as for any other vehicle;
* one traffic step is highway-env's ``Road.act()`` then each IDM vehicle's ``step(dt)`` (highway-env's
  ``Road.step`` without its rectangle collision handling: a collision does not stop vehicles here,
  it is counted by the collision barriers' h0 < 0).

:meth:`HighwayTraffic.snapshot` gives what the ego's sensors see of the traffic: positions,
velocities and accelerations of every highway vehicle, as arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from safe_envs.traffic.merge_road import MergeRoad

EGO_COLOR = (50, 120, 255)  # the ego drawn blue, highway vehicles red (as Fig. 5.3)
TRAFFIC_COLOR = (220, 60, 60)


class EgoProxy(Vehicle):
    """Our ego as highway-env sees it: its state is written by the env; highway-env never steps it."""

    def act(self, action=None) -> None:
        """The ego's inputs come from our controller, not from highway-env."""

    def step(self, dt: float) -> None:
        """The ego is integrated by our SDE (5.24); highway-env only reads its state."""


@dataclass
class TrafficSnapshot:
    """The traffic at time ``t``: positions p_j, velocities ṗ_j and accelerations p̈_j, arrays (N, 2).

    Barriers read it (``safe_envs.constraints.moving_vehicle``): between snapshots a vehicle is
    predicted as p_j(t) = p_j + ṗ_j·s + ½p̈_j·s², s = t − ``t``. ``version`` counts the updates
    (the barriers key their cached terms on it).
    """

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    version: int = 0

    @classmethod
    def empty(cls, n: int) -> "TrafficSnapshot":
        z = np.zeros((n, 2))
        return cls(0.0, z.copy(), z.copy(), z.copy())

    def update(self, t: float, positions: np.ndarray, velocities: np.ndarray, accelerations: np.ndarray) -> None:
        """Overwrite in place (barriers hold a reference to this object)."""
        self.t = float(t)
        self.positions[...] = positions
        self.velocities[...] = velocities
        self.accelerations[...] = accelerations
        self.version += 1


class HighwayTraffic:
    """The road, the IDM vehicles and the ego proxy of one episode."""

    def __init__(self, road: MergeRoad) -> None:
        self.geometry = road
        self.network = road.network()
        self.road: Road | None = None
        self.vehicles: list[IDMVehicle] = []
        self.ego: EgoProxy | None = None

    def reset(self, positions: np.ndarray, speeds: np.ndarray, time_gaps: np.ndarray, seed: int, ego_state: np.ndarray) -> None:
        """New vehicles at ``positions`` (N, 2) on the highway, heading along it, at ``speeds`` (also their
        IDM desired speeds), each with its IDM desired time gap; the ego proxy at ``ego_state`` [x y ψ β v]."""
        self.road = Road(self.network, np_random=np.random.RandomState(seed), record_history=False)
        self.vehicles = []
        for p, v, tau in zip(np.asarray(positions, float), np.asarray(speeds, float), np.asarray(time_gaps, float)):
            lane_index = self.network.get_closest_lane_index(p, 0.0)
            vehicle = IDMVehicle(self.road, p.copy(), heading=0.0, speed=float(v), target_lane_index=lane_index, target_speed=float(v), enable_lane_change=False)
            vehicle.TIME_WANTED = float(tau)  # the thesis's per-vehicle time gap τ ~ U[0.25, 0.75]
            vehicle.color = TRAFFIC_COLOR
            self.vehicles.append(vehicle)
        self.ego = EgoProxy(self.road, np.asarray(ego_state[:2], float).copy(), heading=float(ego_state[2]), speed=float(ego_state[4]))
        self.ego.color = EGO_COLOR
        self.road.vehicles = [*self.vehicles, self.ego]

    def sync_ego(self, ego_state: np.ndarray) -> None:
        """Write the ego's [x y ψ β v] into its proxy (position, heading ψ, speed v) and update its lane."""
        self.ego.position = np.array([float(ego_state[0]), float(ego_state[1])])
        self.ego.heading = float(ego_state[2])
        self.ego.speed = float(ego_state[4])
        self.ego.on_state_update()

    def step(self, dt: float) -> None:
        """One highway-env traffic step: every vehicle decides (IDM + lane keeping), then every IDM vehicle moves."""
        self.road.act()
        for vehicle in self.vehicles:
            vehicle.step(dt)

    def accelerations(self) -> np.ndarray:
        """The IDM accelerations (m/s²) each vehicle applied in the last step (zeros before the first)."""
        return np.array([float(v.action["acceleration"]) for v in self.vehicles])

    def snapshot_into(self, snap: TrafficSnapshot, t: float) -> None:
        """Fill ``snap`` with the vehicles' positions, velocities (speed along heading, highway-env's
        ``velocity``) and accelerations (the last IDM command along the heading)."""
        pos = np.array([v.position for v in self.vehicles])
        direction = np.array([v.direction for v in self.vehicles])
        speed = np.array([v.speed for v in self.vehicles])
        snap.update(t, pos, speed[:, None] * direction, self.accelerations()[:, None] * direction)
