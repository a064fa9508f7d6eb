"""Small synthetic demonstration datasets whose progress is visible, for tests and benchmarks.

Each episode shows a bar that fills from left to right on a coloured background. A correct
demonstration fills it completely; a failed one stops at ``fail_fraction`` and holds still, like
the paper's push that stops halfway. No simulator is needed, so these are fast to make.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from progressor_lerobot.demo_dataset import DemoEpisode, demo_features, write_demo_dataset


def progress_frames(progress: np.ndarray, size: int, rng: np.random.Generator, hue: int = 0) -> np.ndarray:
    """Frames (T, size, size, 3) uint8 of a bar filled to ``progress[t]`` in [0, 1], with mild noise."""
    t = len(progress)
    base = np.array([40 + 30 * (hue % 3), 60 + 20 * (hue % 2), 90], dtype=np.float32)
    frames = np.broadcast_to(base, (t, size, size, 3)).copy()
    top, bottom = size // 3, 2 * size // 3
    for k, p in enumerate(progress):
        width = int(round(p * size))
        frames[k, top:bottom, :width] = (230, 200, 40)
    frames += rng.normal(0, 4, frames.shape).astype(np.float32)
    return np.clip(frames, 0, 255).astype(np.uint8)


def synthetic_episode(success: bool, length: int, image_size: int, rng: np.random.Generator,
                      fail_fraction: float = 0.5, task: str = "fill the bar") -> DemoEpisode:
    ramp = np.linspace(0.0, 1.0, length)
    progress = np.minimum(ramp * 1.25, 1.0) if success else np.minimum(ramp * 1.25, fail_fraction)
    hue = int(rng.integers(0, 6))
    fixed = progress_frames(progress, image_size, rng, hue)
    wrist = progress_frames(np.clip(progress + 0.1, 0, 1), image_size, rng, hue + 1)
    state = np.stack([progress, 1 - progress, np.sin(ramp), np.cos(ramp)], axis=1).astype(np.float32)
    action = np.diff(np.concatenate([[0.0], progress]))[:, None].repeat(4, axis=1).astype(np.float32)
    action += rng.normal(0, 0.01, action.shape).astype(np.float32)
    return DemoEpisode(images={"fixed": fixed, "wrist": wrist}, state=state, action=action, success=success, task=task)


def _interleaved_labels(n_correct: int, n_failed: int) -> list[bool]:
    """correct, failed, correct, failed, ... then whichever kind is left over."""
    pairs = min(n_correct, n_failed)
    rest = [n_correct > n_failed] * abs(n_correct - n_failed)
    return [True, False] * pairs + rest


def make_synthetic_dataset(root: str | Path, repo_id: str = "local/synthetic", n_correct: int = 2, n_failed: int = 2,
                           length: int = 20, image_size: int = 32, seed: int = 0, fps: int = 30) -> Path:
    """Write a LeRobot v3 dataset of ``n_correct`` correct then ``n_failed`` failed synthetic episodes.

    Episodes alternate correct/failed, correct first, so that episode 0 is a correct demonstration.
    """
    if image_size < 32:
        # LeRobot's default AV1 encoder (SVT-AV1) crashes the process on smaller frames.
        raise ValueError(f"image_size must be >= 32 for video encoding, got {image_size}")
    rng = np.random.default_rng(seed)
    labels = _interleaved_labels(n_correct, n_failed)
    episodes = (synthetic_episode(success, length, image_size, rng) for success in labels)
    features = demo_features((image_size, image_size), state_dim=4, action_dim=4)
    return write_demo_dataset(episodes, repo_id=repo_id, root=root, fps=fps, features=features,
                              robot_type="synthetic", total=len(labels), desc="synthetic episodes")
