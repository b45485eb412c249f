"""The merge road of thesis §5.3.2 as a highway-env ``RoadNetwork``, and its analytic geometry.

* a two-lane highway along x: lane centres y = 0 (lane 1) and y = 3 (lane 2), lane width w_l = 3 m;
* an on-ramp: one lane of width w_l at the angle θ = 3° to the x-axis whose centre line
  y = x·tanθ meets the centre of lane 1 at the junction x = 0 (traffic flows towards +x).

The same numbers give the highway-env lanes (for the traffic and the renderer) and the analytic
lane descriptions the road barrier uses (:class:`~safe_envs.constraints.road_band.LaneBand`); the tests check they agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import RoadNetwork

from safe_envs.constraints.road_band import LaneBand

HIGHWAY = ("hw_a", "hw_b")  # highway-env node names of the highway segment
RAMP = ("ramp_a", "ramp_b")  # … and of the on-ramp


@dataclass(frozen=True)
class MergeRoad:
    """Geometry of the merge (thesis §5.3.2 numbers; lengths ours, see docs/highway_merge.md §Road)."""

    lane_width: float = 3.0
    lane_centres: tuple[float, float] = (0.0, 3.0)
    ramp_angle_deg: float = 3.0
    highway_start: float = -400.0
    highway_end: float = 600.0
    ramp_length: float = 250.0

    @property
    def ramp_angle(self) -> float:
        return math.radians(self.ramp_angle_deg)

    @property
    def highway_band(self) -> LaneBand:
        """Both highway lanes as one band: centre between the lane centres, half-width = lanes·w_l/2."""
        lo, hi = min(self.lane_centres), max(self.lane_centres)
        return LaneBand(0.5 * (lo + hi), 0.0, 0.5 * (hi - lo) + 0.5 * self.lane_width)

    @property
    def ramp_band(self) -> LaneBand:
        """The on-ramp lane: centre line y = y_1 + x·tanθ (y_1 the centre of lane 1), width w_l."""
        th = self.ramp_angle
        return LaneBand(self.lane_centres[0], math.tan(th), self.lane_width / (2.0 * math.cos(th)))

    @property
    def highway_lower_edge(self) -> float:
        """y of the highway's lower edge; below it the ego is on the ramp (the road barrier's switch)."""
        return min(self.lane_centres) - 0.5 * self.lane_width

    def ramp_point(self, distance: float) -> np.ndarray:
        """The point of the ramp centre line ``distance`` metres before the junction (x = 0)."""
        th = self.ramp_angle
        return np.array([-distance * math.cos(th), self.lane_centres[0] - distance * math.sin(th)])

    def on_road(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether (x, y) lies on the highway or on the ramp (up to the junction x = 0)."""
        hw, rp = self.highway_band, self.ramp_band
        on_hw = np.abs(hw.lateral(x, y)) <= hw.half_height
        on_ramp = (np.abs(rp.lateral(x, y)) <= rp.half_height) & (np.asarray(x) <= 0.0)
        return on_hw | on_ramp

    def network(self) -> RoadNetwork:
        """highway-env lanes: the two highway lanes (no speed limit) and the ramp lane ending at the junction."""
        net = RoadNetwork()
        c, s, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        edges = [(c, s), (n, c)]
        for k, yc in enumerate(sorted(self.lane_centres)):
            net.add_lane(
                *HIGHWAY,
                StraightLane([self.highway_start, yc], [self.highway_end, yc], width=self.lane_width, line_types=edges[k], speed_limit=None),
            )
        start = self.ramp_point(self.ramp_length)
        net.add_lane(
            *RAMP,
            StraightLane(start, self.ramp_point(0.0), width=self.lane_width, line_types=(c, c), speed_limit=None, forbidden=True),
        )
        return net
