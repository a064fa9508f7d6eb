"""The dataset contract shared by every part of the toolkit, and the one writer of such datasets.

Feature names (all later code reads these):

- ``observation.images.fixed``: third-person camera, video
- ``observation.images.wrist``: wrist camera, video
- ``observation.state``: float32, arm joint angles plus gripper state
- ``action``: float32, end-effector velocity command plus gripper command
- ``episode_success``: int64 per frame, 1 in a correct demonstration, else 0
- LeRobot's ``task`` string

:func:`write_demo_dataset` streams :class:`DemoEpisode` objects into a LeRobot v3 dataset inside a
staging folder and only moves it into place once ``finalize`` has run (see ``staging.py``).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from progressor_lerobot.staging import staged_dataset

log = logging.getLogger(__name__)

CAMERA_PREFIX = "observation.images."
DEFAULT_CAMERAS = ("fixed", "wrist")
STATE_KEY = "observation.state"
ACTION_KEY = "action"
SUCCESS_KEY = "episode_success"


def camera_key(name: str) -> str:
    return name if name.startswith(CAMERA_PREFIX) else CAMERA_PREFIX + name


@dataclass
class DemoEpisode:
    """One demonstration: per-camera frames (T, H, W, 3) uint8, state (T, D), action (T, A)."""

    images: dict[str, np.ndarray]
    state: np.ndarray
    action: np.ndarray
    success: bool
    task: str
    state_names: Sequence[str] | None = None
    action_names: Sequence[str] | None = None
    # Extra per-frame columns (name -> (T,) or (T, k) array), e.g. the env's success signal.
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.action)


def demo_features(
    image_shape: tuple[int, int],
    state_dim: int,
    action_dim: int,
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    state_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
    extras: dict[str, tuple[str, tuple[int, ...]]] | None = None,
) -> dict:
    """LeRobot feature spec of a demonstration dataset (``extras``: name -> (dtype, shape))."""
    h, w = image_shape
    features: dict = {
        camera_key(c): {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
        for c in cameras
    }
    features[STATE_KEY] = {
        "dtype": "float32",
        "shape": (state_dim,),
        "names": list(state_names) if state_names else [f"state_{i}" for i in range(state_dim)],
    }
    features[ACTION_KEY] = {
        "dtype": "float32",
        "shape": (action_dim,),
        "names": list(action_names) if action_names else [f"action_{i}" for i in range(action_dim)],
    }
    features[SUCCESS_KEY] = {"dtype": "int64", "shape": (1,), "names": None}
    for name, (dtype, shape) in (extras or {}).items():
        features[name] = {"dtype": dtype, "shape": tuple(shape), "names": None}
    return features


def _check_episode(ep: DemoEpisode, index: int, features: dict) -> None:
    t = len(ep)
    if len(ep.state) != t:
        raise ValueError(f"episode {index}: {len(ep.state)} states but {t} actions")
    for cam, frames in ep.images.items():
        key = camera_key(cam)
        if key not in features:
            cams = [k for k in features if k.startswith(CAMERA_PREFIX)]
            raise ValueError(f"episode {index}: camera {key!r} not in the dataset's cameras {cams}")
        expected = tuple(features[key]["shape"])
        if frames.shape[1:] != expected or len(frames) != t:
            raise ValueError(
                f"episode {index}: camera {key!r} has frames of shape {frames.shape}, expected ({t}, *{expected})"
            )


def write_demo_dataset(
    episodes: Iterable[DemoEpisode],
    *,
    repo_id: str,
    root: str | Path,
    fps: int,
    features: dict,
    robot_type: str,
    overwrite: bool = False,
    total: int | None = None,
    desc: str = "writing episodes",
) -> Path:
    """Write ``episodes`` as a LeRobot v3 dataset at ``root``; nothing is left behind on failure."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    with staged_dataset(root, overwrite=overwrite) as stage:
        ds = LeRobotDataset.create(
            repo_id=repo_id, fps=fps, features=features, root=stage, robot_type=robot_type, use_videos=True
        )
        n = 0
        try:
            for i, ep in enumerate(tqdm(episodes, total=total, desc=desc, unit="ep")):
                _check_episode(ep, i, features)
                for t in range(len(ep)):
                    frame = {camera_key(c): frames[t] for c, frames in ep.images.items()}
                    frame[STATE_KEY] = np.asarray(ep.state[t], dtype=np.float32)
                    frame[ACTION_KEY] = np.asarray(ep.action[t], dtype=np.float32)
                    frame[SUCCESS_KEY] = np.array([int(ep.success)], dtype=np.int64)
                    for name, values in ep.extras.items():
                        frame[name] = np.asarray(values[t], dtype=features[name]["dtype"]).reshape(
                            features[name]["shape"]
                        )
                    frame["task"] = ep.task
                    ds.add_frame(frame)
                ds.save_episode()
                n += 1
        finally:
            ds.finalize()
        if n == 0:
            raise ValueError("no episodes to write")
    log.info("wrote %d episodes to %s", n, root)
    return root
