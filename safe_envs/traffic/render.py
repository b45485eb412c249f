"""Frames of the merge drawn by highway-env's own renderer (pygame, off-screen)."""

from __future__ import annotations

import numpy as np

from safe_envs.traffic.highway_traffic import HighwayTraffic


def render_traffic(traffic: HighwayTraffic, centre, size: tuple[int, int] = (900, 200), scaling: float = 4.0) -> np.ndarray:
    """An ``HxWx3 uint8`` frame of the road and every vehicle (ego in blue) centred on ``centre`` (m)."""
    import pygame
    from highway_env.road.graphics import RoadGraphics, WorldSurface

    if not pygame.font.get_init():
        pygame.font.init()
    surface = WorldSurface(size, 0, pygame.Surface(size))
    surface.scaling = scaling
    surface.centering_position = [0.5, 0.5]
    surface.move_display_window_to(np.asarray(centre, dtype=float))
    RoadGraphics.display(traffic.road, surface)
    RoadGraphics.display_traffic(traffic.road, surface, offscreen=True)
    return np.moveaxis(pygame.surfarray.array3d(surface), 0, 1).copy()
