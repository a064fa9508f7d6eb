"""Per-episode goal images from a pool of reference demonstrations (``--goal-pool``).

One goal image per dataset (the paper's rule) assumes every episode starts from the same scene, as
on a fixed lab bench. Meta-World, and any setup that moves the objects between episodes, breaks
that: the goal frame then shows the drawer or the block somewhere else than in the episode being
scored, and a model pretrained on (initial, current, goal) frames of *one* video reads that mismatch
as "a frame of another video" (measured on the cpu-scale drawer-open run: AUROC of the mean
Progressor reward 0.23 with one goal, 0.94 with a goal of a matching scene).

With a pool, each episode gets the final frame of the pool episode whose *first* frame is nearest
to its own first frame (pixel distance at a low resolution): only the initial scene is compared,
never anything the episode does later, so the choice cannot leak whether the episode succeeded.
The pool must be another dataset (e.g. separate expert demonstrations), never the one annotated:
there an episode would pick itself and score against its own outcome.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor

from progressor_lerobot.annotation.base import AnnotationError
from progressor_lerobot.annotation.frames import EpisodeSpan, FrameReader, episode_spans
from progressor_lerobot.columns import episode_success, frame_table

#: Side of the thumbnails compared to match scenes: coarse enough to ignore video-coding noise.
MATCH_SIZE = 32


def thumbnail(frames: Tensor) -> Tensor:
    """uint8 (N, 3, H, W) or (3, H, W) -> float (N, 3 * MATCH_SIZE**2) in [0, 1], area-downsampled."""
    x = frames.unsqueeze(0) if frames.ndim == 3 else frames
    x = F.interpolate(x.float() / 255.0, size=(MATCH_SIZE, MATCH_SIZE), mode="area")
    return x.flatten(1)


@dataclass(frozen=True)
class GoalPool:
    """Reference episodes: their first frames (as thumbnails) and their final frames (the goals)."""

    root: Path
    episodes: tuple[int, ...]
    starts: Tensor   # (K, 3 * MATCH_SIZE**2) float
    goals: Tensor    # (K, 3, H, W) uint8

    @classmethod
    def load(cls, pool_root: str | Path, camera: str, dataset_root: Path) -> GoalPool:
        """The pool's correct episodes (all of them when it has no ``episode_success`` column)."""
        root = Path(pool_root)
        if not (root / "meta" / "info.json").is_file():
            raise AnnotationError(f"--goal-pool {pool_root} is not a LeRobot dataset folder (no meta/info.json)")
        if root.resolve() == Path(dataset_root).resolve():
            raise AnnotationError(f"--goal-pool {pool_root} is the dataset being annotated: each episode would pick "
                                  "its own final frame as the goal, i.e. score against its own outcome; pass "
                                  "another dataset (e.g. separate expert demonstrations of the task)")
        info = json.loads((root / "meta" / "info.json").read_text())
        if camera not in info["features"]:
            cams = sorted(k for k, v in info["features"].items() if v.get("dtype") == "video")
            raise AnnotationError(f"--goal-pool {pool_root} has no camera {camera!r} (the annotated camera); "
                                  f"its cameras: {cams}")
        spans = episode_spans(root, camera)
        labels = episode_success(frame_table(root))
        if labels is not None:
            correct = {e for e, ok in labels.items() if ok}
            spans = [s for s in spans if s.episode_index in correct]
            if not spans:
                raise AnnotationError(f"--goal-pool {pool_root} has no episode with episode_success == 1 to take "
                                      "goals from")
        reader = FrameReader(info["fps"])
        starts = torch.cat([thumbnail(reader.read_frame(s, 0)) for s in spans])
        goals = torch.stack([reader.read_frame(s, s.length - 1) for s in spans])
        return cls(root, tuple(s.episode_index for s in spans), starts, goals)

    def nearest(self, first_frame: Tensor) -> int:
        """Position (in :attr:`episodes`) of the pool episode whose first frame is nearest to ``first_frame``."""
        distance = torch.linalg.vector_norm(self.starts - thumbnail(first_frame), dim=1)
        return int(distance.argmin())

    def match(self, spans: list[EpisodeSpan], reader: FrameReader) -> dict[int, int]:
        """``{dataset episode: position in the pool}`` from each episode's first frame."""
        return {s.episode_index: self.nearest(reader.read_frame(s, 0)) for s in spans}

