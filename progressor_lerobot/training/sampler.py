"""Triplet sampling for PROGRESSOR: (initial, current, goal) frames of one video and their target.

For a video, frames ``i < j < g`` with ``g - i <= max_gap`` are drawn, ``j`` uniform strictly between
``i`` and ``g``. The target is ``Normal(delta, sigma_t)`` with ``delta = (j - i) / (g - i)`` and
``sigma_t = max(1 / (g - i), eps)``. A *distractor* current frame comes from a different video
(target mean -1, same sigma), teaching the model that an unrelated frame is no progress.

:class:`TripletDataset` turns the sampler into an infinite stream of augmented tensors for a
``torch.utils.data.DataLoader`` with workers.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from progressor_lerobot.training.corpora import Video

log = logging.getLogger(__name__)

DISTRACTOR_MEAN = -1.0


@dataclass(frozen=True)
class Triplet:
    """Indices of one training triplet and its target."""

    video: int
    i: int
    j: int
    g: int
    delta: float
    sigma: float
    # A frame of another video for the distractor triplet (video index, frame index), or None.
    distractor: tuple[int, int] | None = None


def progress_target(i: int, j: int, g: int, eps: float = 0.1) -> tuple[float, float]:
    """``(delta, sigma_t)`` of a triplet: ``((j - i) / (g - i), max(1 / (g - i), eps))``."""
    gap = g - i
    if not (i < j < g):
        raise ValueError(f"a triplet needs i < j < g, got {(i, j, g)}")
    return (j - i) / gap, max(1.0 / gap, eps)


class TripletSampler:
    """Draws :class:`Triplet` s from a list of videos.

    A video is chosen with probability proportional to its length (every frame is equally likely to
    start a triplet), then ``i``, ``g`` with ``2 <= g - i <= max_gap`` and ``j`` in between.
    """

    def __init__(self, lengths: Sequence[int], max_gap: int = 2000, eps: float = 0.1,
                 distractors: bool = True, seed: int = 0):
        lengths = np.asarray(lengths, dtype=np.int64)
        if max_gap < 2:
            raise ValueError(f"max_gap must be >= 2 (a triplet spans at least 3 frames), got {max_gap}")
        usable = lengths >= 3
        if not usable.any():
            raise ValueError(f"no video has the 3 frames a triplet needs (lengths: {lengths.tolist()[:10]})")
        self.lengths = lengths
        self.max_gap = int(max_gap)
        self.eps = float(eps)
        # A distractor must come from another video: impossible with a single one.
        self.distractors = distractors and int((lengths > 0).sum()) >= 2
        if distractors and not self.distractors:
            log.warning("one video only: distractor triplets (a frame of another video) are disabled")
        # Starts available per video: i can be 0 .. L-3.
        weights = np.where(usable, lengths - 2, 0).astype(np.float64)
        self.video_probs = weights / weights.sum()
        self.frame_probs = lengths / lengths.sum()
        self.rng = np.random.default_rng(seed)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def sample(self) -> Triplet:
        rng = self.rng
        v = int(rng.choice(len(self.lengths), p=self.video_probs))
        length = int(self.lengths[v])
        i = int(rng.integers(0, length - 2))
        g_max = min(i + self.max_gap, length - 1)
        g = int(rng.integers(i + 2, g_max + 1))
        j = int(rng.integers(i + 1, g))
        delta, sigma = progress_target(i, j, g, self.eps)
        distractor = None
        if self.distractors:
            # Another video, every frame equally likely.
            probs = self.frame_probs.copy()
            probs[v] = 0.0
            probs /= probs.sum()
            dv = int(rng.choice(len(self.lengths), p=probs))
            distractor = (dv, int(rng.integers(0, self.lengths[dv])))
        return Triplet(video=v, i=i, j=j, g=g, delta=delta, sigma=sigma, distractor=distractor)

    def __iter__(self) -> Iterator[Triplet]:
        while True:
            yield self.sample()


# A transform takes uint8 frames (k, 3, H, W) of one triplet and returns uint8 (k, 3, S, S).
FrameTransform = Callable[[torch.Tensor], torch.Tensor]


def triplet_tensors(videos: Sequence[Video], t: Triplet, transform: FrameTransform,
                    goal_video: Video | None = None) -> dict[str, torch.Tensor]:
    """Decode and transform one triplet: ``o_i, o_j, o_g`` (and ``o_d``) uint8 (3, S, S), targets.

    ``goal_video``: if given, ``o_g`` is its final frame instead of frame ``g`` (push-back triplets of
    a non-expert trajectory judged against an expert goal).
    """
    video = videos[t.video]
    frames = video.frames([t.i, t.j, t.g])
    if goal_video is not None:
        frames[2] = _match_size(goal_video.frames([len(goal_video) - 1]), frames.shape[1:3])[0]
    stack = [frames]
    if t.distractor is not None:
        dv, df = t.distractor
        stack.append(_match_size(videos[dv].frames([df]), frames.shape[1:3]))
    chw = torch.from_numpy(np.concatenate(stack)).permute(0, 3, 1, 2)
    out = transform(chw)
    batch = {"o_i": out[0], "o_j": out[1], "o_g": out[2],
             "delta": torch.tensor(t.delta, dtype=torch.float32),
             "sigma": torch.tensor(t.sigma, dtype=torch.float32)}
    if t.distractor is not None:
        batch["o_d"] = out[3]
    return batch


def _match_size(frames: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Resize frames (k, H, W, 3) to ``hw`` so that frames of differently sized videos can be stacked."""
    if frames.shape[1:3] == tuple(hw):
        return frames
    import cv2

    return np.stack([cv2.resize(f, (hw[1], hw[0]), interpolation=cv2.INTER_AREA) for f in frames])


class TripletDataset(IterableDataset):
    """An endless stream of transformed triplets; each DataLoader worker draws its own random stream.

    ``seed`` should differ between processes of a multi-GPU run (pass ``seed + rank``).
    ``goal_videos``: if given, every triplet's goal frame is the last frame of one of them, chosen at random.
    """

    def __init__(self, videos: Sequence[Video], transform: FrameTransform, max_gap: int = 2000, eps: float = 0.1,
                 distractors: bool = True, seed: int = 0, goal_videos: Sequence[Video] | None = None):
        super().__init__()
        self.videos = list(videos)
        self.transform = transform
        self.sampler = TripletSampler([len(v) for v in self.videos], max_gap=max_gap, eps=eps,
                                      distractors=distractors, seed=seed)
        self.seed = seed
        self.goal_videos = list(goal_videos) if goal_videos else None

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        info = get_worker_info()
        worker = info.id if info is not None else 0
        self.sampler.reseed(self.seed * 1000 + worker)
        goal_rng = np.random.default_rng(self.seed * 1000 + worker + 7)
        if info is not None:
            # Reproducible crops per worker; the main process's own generator is left alone.
            torch.manual_seed(self.seed * 1000 + worker)
        for t in self.sampler:
            goal = None
            if self.goal_videos:
                goal = self.goal_videos[int(goal_rng.integers(len(self.goal_videos)))]
            yield triplet_tensors(self.videos, t, self.transform, goal_video=goal)


def fixed_triplets(lengths: Sequence[int], n: int, max_gap: int = 2000, eps: float = 0.1,
                   seed: int = 1234) -> list[Triplet]:
    """A reproducible evaluation set of ``n`` triplets (no distractors)."""
    sampler = TripletSampler(lengths, max_gap=max_gap, eps=eps, distractors=False, seed=seed)
    return [sampler.sample() for _ in range(n)]
