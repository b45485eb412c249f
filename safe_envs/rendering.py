"""The envs' ``rgb_array`` frames, drawn with matplotlib on an Agg canvas (no global pyplot state)."""

from __future__ import annotations

import numpy as np


def render_frame(draw, title: str = "", size=(4.0, 4.0), dpi: int = 80) -> np.ndarray:
    """An ``HxWx3 uint8`` frame of what ``draw(ax)`` puts on one Axes (the envs' ``rgb_array`` render)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=dpi, layout="constrained")  # constrained: axis labels are never clipped
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw(ax)
    if title:
        ax.set_title(title)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
