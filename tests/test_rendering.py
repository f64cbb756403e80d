"""Rendering: rgb_array frames show the state, and RecordVideo writes a video."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np


def blue_centroid(frame: np.ndarray) -> np.ndarray:
    """Pixel centroid of the sphere (matplotlib's tab:blue patch)."""
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    mask = (b > 150) & (r < 120) & (g > 90) & (g < 160)
    ys, xs = np.nonzero(mask[:, : frame.shape[1] // 2])  # side view only
    return np.array([xs.mean(), ys.mean()])


def test_rgb_array_frames_follow_the_sphere() -> None:
    env = gym.make("EddySphere-5coil-v0", render_mode="rgb_array")
    env.reset(seed=0, options={"start": [0.0, 0.0, 0.035]})
    first = env.render()
    assert first.shape == (400, 800, 3) and first.dtype == np.uint8
    c0 = blue_centroid(first)
    for _ in range(30):
        env.step(np.zeros(5, np.float32))  # it sinks
    c1 = blue_centroid(env.render())
    assert c1[1] > c0[1] + 5  # lower in the image
    assert abs(c1[0] - c0[0]) < 3
    env.close()


def test_record_video_writes_a_file(tmp_path: Path) -> None:
    env = gym.wrappers.RecordVideo(
        gym.make("EddySphere-4coil-v0", render_mode="rgb_array"),
        str(tmp_path / "videos"),
        episode_trigger=lambda e: True,
        video_length=10,
    )
    env.reset(seed=0)
    for _ in range(12):
        env.step(env.action_space.sample())
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000
