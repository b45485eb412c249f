"""Animated export of an episode from the envs' ``rgb_array`` frames (GIF through Pillow)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def save_gif(frames: list[np.ndarray], path: str | Path, fps: float = 20.0) -> Path:
    """Write HxWx3 uint8 frames as a looping GIF."""
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000.0 / fps)), loop=0)
    return path


def record_episode(env, policy, path: str | Path, seed: int | None = None, fps: float = 20.0, max_frames: int = 600) -> Path:
    """Run one episode of ``policy`` on ``env`` (``render_mode="rgb_array"``) and save it as a GIF.

    One frame per 1/fps seconds of simulated time (at least one per step), capped at ``max_frames``
    frames spread evenly over the episode, plus the final state.
    """
    base = env.unwrapped
    if getattr(base, "render_mode", None) != "rgb_array":
        raise ValueError("record_episode needs an env made with render_mode='rgb_array'")
    obs, _ = env.reset(seed=seed)
    policy.reset()
    stride = max(1, int(round(1.0 / (fps * base.dt))), int(np.ceil(base.max_steps / max_frames)))
    frames = [env.render()]
    done, step = False, 0
    while not done:
        u = np.asarray(policy.act(obs if policy.uses_observation else base.state, base.t), dtype=float)
        action = u if policy.uses_observation else base.control_to_action(u)
        obs, _, terminated, truncated, _ = env.step(action)
        done, step = terminated or truncated, step + 1
        if step % stride == 0 or done:
            frames.append(env.render())
    return save_gif(frames, path, fps=min(fps, 1.0 / (stride * base.dt)))
