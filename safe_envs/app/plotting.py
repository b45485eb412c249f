"""Figures written by ``safe-envs run`` and the studies (matplotlib, Agg, no global pyplot state)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def new_figure(nrows: int = 1, ncols: int = 1, size=(6.0, 4.0), dpi: int = 110):
    """A (Figure, axes) pair backed by an Agg canvas (thread- and headless-safe)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def save_figure(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def save_run_figure(env, episode, path: str | Path, title: str = "") -> Path:
    """Scene with the last episode's path, constraint values and controls over time."""
    return save_figure(run_figure(env, episode, title), path)


def run_figure(env, episode, title: str = ""):
    """The figure of :func:`save_run_figure` (every time panel with axis labels; long legends outside)."""
    fig, axes = new_figure(1, 3, size=(14.0, 4.2))
    scene, hax, uax = axes[0]
    env.unwrapped._draw(scene)
    scene.set_title("trajectory")
    for name, values in episode.constraints.items():
        hax.plot(episode.t, values, label=name, lw=1.2)
    hax.axhline(0.0, color="k", lw=0.8, ls="--")
    hax.set_xlabel("t [s]")
    hax.set_ylabel("h(t, x)")
    hax.set_title("constraint values (safe ≥ 0)")
    if len(episode.constraints) <= 10:
        hax.legend(fontsize=7)
    else:
        outside_legend(hax, len(episode.constraints))
    tu = episode.t[:-1]
    base = env.unwrapped
    labels = base.control_labels() if hasattr(base, "control_labels") else [f"u[{j}]" for j in range(episode.u_applied.shape[1])]
    for j, label in enumerate(labels):
        line = uax.plot(tu, episode.u_applied[:, j], lw=1.2, label=label)[0]
        uax.plot(tu, episode.u_nominal[:, j], lw=0.8, ls=":", color=line.get_color())
    uax.plot([], [], color="0.3", lw=0.8, ls=":", label="(dotted: nominal)")
    uax.set_xlabel("t [s]")
    uax.set_ylabel("u (applied; nominal dotted)")
    uax.set_title("controls")
    outside_legend(uax, len(labels) + 1)
    if title:
        fig.suptitle(title)
    return fig


def outside_legend(ax, entries: int) -> None:
    """A legend beside the axes (never over the data), in columns of at most 12 entries."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, ncol=max(1, -(-entries // 12)))


def downsample(n: int, max_points: int = 4000) -> np.ndarray:
    """Indices that thin a long trajectory for plotting."""
    step = max(1, n // max_points)
    return np.arange(0, n, step)
