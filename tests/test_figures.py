"""Figures as a reader sees them (issue 10): every data panel has axis labels, the intersection's
controls are named per vehicle with a legend beside the data, and rendered frames do not clip
their labels."""

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from agents import make_agent
from safe_envs.app.plotting import run_figure
from safe_envs.app.rollout import run_episode
from wrappers import make_filter


def _episode(env_id, **kw):
    env = make_filter(gym.make(env_id, disable_env_checker=True, horizon=0.05, **kw), "none")
    return env, run_episode(env, make_agent(None, env), seed=0)


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_run_figure_panels_have_labels(env_id):
    env, episode = _episode(env_id)
    fig = run_figure(env, episode)
    scene, h_ax, u_ax = fig.axes[:3]
    for ax in (h_ax, u_ax):
        assert ax.get_xlabel() and ax.get_ylabel()


def test_intersection_controls_are_named_per_vehicle_and_the_legend_is_beside_the_data():
    env, episode = _episode("safe_envs/Intersection-v0")
    fig = run_figure(env, episode)
    u_ax = fig.axes[2]
    labels = [t.get_text() for t in u_ax.get_legend().get_texts()]
    assert labels[:4] == ["ω₁", "a₁", "ω₂", "a₂"] and not any(lab.startswith("u[") for lab in labels)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legend_box = u_ax.get_legend().get_window_extent(renderer)
    axes_box = u_ax.get_window_extent(renderer)
    assert legend_box.x0 >= axes_box.x1  # beside, not over, the plotted lines


@pytest.mark.parametrize("env_id", ["safe_envs/ShootTheGap-v0", "safe_envs/StochasticRobot-v0"])
def test_rendered_frames_do_not_clip_the_y_label(env_id, monkeypatch):
    """The frame's y-label lies inside the canvas (it was cut at the left edge)."""
    from matplotlib.figure import Figure

    figures = []
    original = Figure.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        figures.append(self)

    monkeypatch.setattr(Figure, "__init__", spy)
    env = gym.make(env_id, render_mode="rgb_array", disable_env_checker=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3
    fig = figures[-1]
    ax = fig.axes[0]
    assert ax.get_ylabel()
    box = ax.yaxis.label.get_window_extent(fig.canvas.get_renderer())
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width
    assert np.all(np.isfinite(frame))
