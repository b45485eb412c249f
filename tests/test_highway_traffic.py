"""The highway merge's coupling to highway-env: road geometry, IDM, and the batched IDM tested equal to highway-env's."""

import math

import numpy as np
import pytest

pytest.importorskip("highway_env")

from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from safe_envs.traffic.batched_idm import BatchedIDMTraffic  # noqa: E402
from safe_envs.traffic.highway_traffic import HighwayTraffic, TrafficSnapshot  # noqa: E402
from safe_envs.traffic.merge_road import HIGHWAY, RAMP, MergeRoad  # noqa: E402


def test_road_geometry_matches_highway_env_lanes(rng):
    road = MergeRoad()
    net = road.network()
    lanes = [net.get_lane((*HIGHWAY, 0)), net.get_lane((*HIGHWAY, 1))]
    ramp = net.get_lane((*RAMP, 0))
    assert [lane.position(0.0, 0.0)[1] for lane in lanes] == [0.0, 3.0]
    assert all(lane.width == 3.0 for lane in (*lanes, ramp))
    assert math.isclose(ramp.heading, math.radians(3.0))
    np.testing.assert_allclose(ramp.position(ramp.length, 0.0), [0.0, 0.0], atol=1e-12)  # joins lane 1's centre at x = 0
    np.testing.assert_allclose(road.ramp_point(98.75), ramp.position(ramp.length - 98.75, 0.0), atol=1e-9)
    cos_t = math.cos(ramp.heading)
    for p in rng.uniform([-200, -12], [20, 8], size=(400, 2)):
        s, r = ramp.local_coordinates(p)
        # the band's vertical offset is the lane's lateral coordinate / cos θ
        assert math.isclose(road.ramp_band.lateral(*p), r / cos_t, abs_tol=1e-9)
        assert math.isclose(road.highway_band.lateral(*p), lanes[0].local_coordinates(p)[1] - 1.5, abs_tol=1e-12)
        on_hw = any(abs(lane.local_coordinates(p)[1]) <= 1.5 for lane in lanes)
        on_ramp = 0.0 <= s <= ramp.length and abs(r) <= 1.5
        if abs(abs(r) - 1.5) > 1e-6 and abs(p[0]) > 1e-6:
            assert bool(road.on_road(*p)) == (on_hw or on_ramp), p


def test_idm_acceleration_equals_highway_env(rng):
    """The batched IDM's acceleration equals IDMVehicle.acceleration for the same gap, speeds and time gap."""
    road = MergeRoad()
    for _ in range(40):
        gap, v, v_front, tau = rng.uniform(6, 60), rng.uniform(20, 35), rng.uniform(20, 35), rng.uniform(0.25, 0.75)
        ours = BatchedIDMTraffic(road)
        ours.reset([[-50.0, 0.0], [-50.0 + gap, 0.0]], [v, v_front], [tau, 0.5], 0, np.array([-300.0, -8.0, 0.0, 0.0, 25.0]))
        ours.target_speed = np.array([v + 1.0, v_front])
        theirs = HighwayTraffic(road)
        theirs.reset([[-50.0, 0.0], [-50.0 + gap, 0.0]], [v, v_front], [tau, 0.5], 0, np.array([-300.0, -8.0, 0.0, 0.0, 25.0]))
        follower, leader = theirs.vehicles
        follower.target_speed = v + 1.0
        expected = np.clip(follower.acceleration(follower, leader), -IDMVehicle.ACC_MAX, IDMVehicle.ACC_MAX)
        assert abs(ours._accelerations(np.cos(ours.heading), np.sin(ours.heading))[0] - expected) < 1e-9


def _episode(traffic_cls, seed, steps, road):
    rng = np.random.default_rng(seed)
    traffic = traffic_cls(road)
    n = 10
    positions = np.stack([-40.0 + 15.0 * (2 - np.arange(1, n + 1)), np.where(np.arange(1, n + 1) % 2 == 0, 0.0, 3.0)], -1)
    traffic.reset(positions, rng.uniform(29, 31, n), rng.uniform(0.25, 0.75, n), 0, np.array([-98.6, -5.17, math.radians(3), 0.0, 25.0]))
    snap = TrafficSnapshot.empty(n)
    out = []
    ego = np.array([-98.6, -5.17, math.radians(3), 0.0, 25.0])
    for k in range(steps):
        # an ego that cuts into lane 1 (so the IDM vehicles brake for it)
        ego = ego + 0.01 * np.array([ego[4] * math.cos(ego[2]), ego[4] * math.sin(ego[2]), 0.0, 0.0, 1.0])
        ego[2] = 0.12 if ego[1] < 0.0 else 0.0
        traffic.sync_ego(ego)
        traffic.step(0.01)
        traffic.snapshot_into(snap, 0.01 * (k + 1))
        out.append(np.concatenate([traffic.accelerations(), snap.positions.ravel(), snap.velocities.ravel()]))
    return np.array(out)


def test_batched_idm_equals_highway_env_over_an_episode():
    """Accelerations, positions and velocities agree to 1e-9 at every step of a whole T = 4 s episode."""
    road = MergeRoad()
    ours, theirs = _episode(BatchedIDMTraffic, 3, 400, road), _episode(HighwayTraffic, 3, 400, road)
    assert np.max(np.abs(ours - theirs)) < 1e-9
    assert np.min(theirs[:, :10]) < -0.5  # someone braked for the ego: the coupling was exercised
    assert Vehicle.LENGTH == 5.0  # the IDM jam distance d0 = 5 + LENGTH the docs state
