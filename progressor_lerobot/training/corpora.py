"""Video corpora for self-supervised reward-model training, behind one small interface.

A *video* has a ``name``, a length (``len(video)`` frames) and ``frames(indices)`` returning
uint8 RGB frames (k, H, W, 3). Three kinds of corpus are read:

- ``epic:DIR``: EPIC-KITCHENS as distributed, ``DIR/rgb_frames/P01/P01_01/frame_0000000001.jpg``
  (``DIR`` may also be the ``rgb_frames`` folder itself), filtered by participant;
- ``videos:DIR``: a folder of video files (mp4, webm, avi, mkv, mov), one video each;
- ``lerobot:REPO``: a LeRobot dataset (a recipe name, a repo id, ``REPO@ROOT`` or a dataset folder),
  one camera, one video per episode, by default only the correct demonstrations
  (``episode_success == 1``).

:func:`add_corpus_args` / :func:`corpus_from_args` are the shared CLI for every trainer (Progressor,
R3M, VIP), so that all of them read data the same way.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from tqdm import tqdm

log = logging.getLogger(__name__)

CORPUS_KINDS = ("epic", "videos", "lerobot")
VIDEO_EXTENSIONS = (".mp4", ".webm", ".avi", ".mkv", ".mov")
EPISODE_FILTERS = ("success", "failed", "all")
# The paper pretrained on these EPIC-KITCHENS participants (~1.29M frames).
PAPER_PARTICIPANTS = "P01-P07"


class CorpusError(ValueError):
    """A ``--corpus`` argument names something that does not exist or holds no usable video."""


@runtime_checkable
class Video(Protocol):
    """What the triplet sampler needs from a video."""

    name: str

    def __len__(self) -> int: ...

    def frames(self, indices: Sequence[int]) -> np.ndarray:
        """uint8 RGB frames (len(indices), H, W, 3)."""
        ...


def _to_hwc_uint8(frames: torch.Tensor | np.ndarray) -> np.ndarray:
    """(k, 3, H, W) or (k, H, W, 3) uint8 -> (k, H, W, 3) uint8 numpy."""
    arr = frames.numpy() if isinstance(frames, torch.Tensor) else np.asarray(frames)
    if arr.ndim == 4 and arr.shape[1] == 3 and arr.shape[-1] != 3:
        arr = arr.transpose(0, 2, 3, 1)
    return np.ascontiguousarray(arr, dtype=np.uint8)


@dataclass
class InMemoryVideo:
    """Frames already decoded into memory (tests, small corpora after :func:`preload`)."""

    name: str
    data: np.ndarray  # (T, H, W, 3) uint8

    def __len__(self) -> int:
        return len(self.data)

    def frames(self, indices: Sequence[int]) -> np.ndarray:
        return self.data[np.asarray(indices, dtype=np.int64)]


@dataclass
class FrameFolderVideo:
    """A video stored as one JPEG/PNG per frame (the EPIC-KITCHENS ``rgb_frames`` layout)."""

    name: str
    paths: list[Path]

    def __len__(self) -> int:
        return len(self.paths)

    def frames(self, indices: Sequence[int]) -> np.ndarray:
        import cv2

        out = []
        for i in indices:
            bgr = cv2.imread(str(self.paths[i]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise OSError(f"cannot read frame {self.paths[i]}")
            out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        return np.stack(out)


class FileVideo:
    """One video file, decoded with torchcodec (exact frame indexing), falling back to OpenCV."""

    def __init__(self, path: str | Path, name: str | None = None):
        self.path = Path(path)
        self.name = name or self.path.stem
        self._decoder = None  # opened lazily: DataLoader workers must not share a decoder
        self._length = self._count_frames()

    def _open(self):
        # A decoder opened by another process (inherited through fork by a DataLoader worker) shares its file
        # handle with that process: reopen one private to this process, as _decode does for LeRobot videos.
        if self._decoder is None or getattr(self, "_pid", None) != os.getpid():
            from torchcodec.decoders import VideoDecoder

            self._decoder = VideoDecoder(str(self.path), dimension_order="NHWC")
            self._pid = os.getpid()
        return self._decoder

    def _count_frames(self) -> int:
        try:
            n = self._open().metadata.num_frames
            self._decoder = None
            if n:
                return int(n)
        except Exception as err:  # noqa: BLE001 - torchcodec missing or FFmpeg libraries absent
            log.debug("torchcodec cannot open %s (%s); using OpenCV", self.path, err)
        import cv2

        cap = cv2.VideoCapture(str(self.path))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        if n <= 0:
            raise CorpusError(f"cannot read any frame of {self.path}")
        self._decoder = False  # marks "use OpenCV"
        return n

    def __len__(self) -> int:
        return self._length

    def frames(self, indices: Sequence[int]) -> np.ndarray:
        if self._decoder is not False:
            return _to_hwc_uint8(self._open().get_frames_at([int(i) for i in indices]).data)
        import cv2

        cap = cv2.VideoCapture(str(self.path))
        out = []
        for i in indices:
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, bgr = cap.read()
            if not ok:
                raise OSError(f"cannot decode frame {i} of {self.path}")
            out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        cap.release()
        return np.stack(out)

    def __getstate__(self):
        # Decoders hold native handles; each worker reopens its own.
        state = self.__dict__.copy()
        if state["_decoder"] is not False:
            state["_decoder"] = None
        return state


_DECODER_CACHES: dict[int, object] = {}


def _decode(video_path: Path, timestamps: list[float], tolerance_s: float):
    """LeRobot's decoder with a torchcodec decoder cache private to this process.

    LeRobot's module-wide cache, filled in the parent before DataLoader workers fork, would hand the
    workers decoders that share one file handle (and its offset) with the parent: torchcodec then
    reads garbage ("Invalid data found when processing input").
    """
    from lerobot.datasets.video_utils import (
        VideoDecoderCache,
        decode_video_frames,
        decode_video_frames_torchcodec,
        get_safe_default_video_backend,
    )

    if get_safe_default_video_backend() != "torchcodec":
        return decode_video_frames(video_path, timestamps, tolerance_s=tolerance_s, return_uint8=True)
    cache = _DECODER_CACHES.get(os.getpid())
    if cache is None:
        _DECODER_CACHES.clear()  # inherited from the parent: never touch those decoders
        cache = _DECODER_CACHES[os.getpid()] = VideoDecoderCache()
    return decode_video_frames_torchcodec(video_path, timestamps, tolerance_s, decoder_cache=cache,
                                          return_uint8=True)


@dataclass
class LeRobotEpisodeVideo:
    """One episode of one camera of a LeRobot v3 dataset, decoded from its (shared) video file.

    All requested frames are decoded in one call; LeRobot's decoder cache keeps the file open.
    """

    name: str
    video_path: Path
    from_timestamp: float
    fps: float
    length: int
    success: bool | None = None

    def __len__(self) -> int:
        return self.length

    def frames(self, indices: Sequence[int]) -> np.ndarray:
        timestamps = [self.from_timestamp + int(i) / self.fps for i in indices]
        # Decode each distinct frame once; a triplet may repeat a frame (e.g. j == g at annotation).
        unique = sorted(set(timestamps))
        decoded = _decode(self.video_path, unique, tolerance_s=0.5 / self.fps)
        frames = _to_hwc_uint8(decoded)
        where = {t: k for k, t in enumerate(unique)}
        return frames[[where[t] for t in timestamps]]


def parse_participants(spec: str | None) -> set[str] | None:
    """``"P01-P07"`` or ``"P01,P03"`` (or a mix) -> {"P01", ..., "P07"}; None or "all" -> no filter."""
    if spec is None or spec.strip().lower() in ("", "all"):
        return None
    out: set[str] = set()
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"P(\d+)-P?(\d+)", part)
        if m:
            lo, hi = int(m.group(1)), int(m.group(2))
            width = len(m.group(1))
            out |= {f"P{k:0{width}d}" for k in range(lo, hi + 1)}
        elif re.fullmatch(r"P\d+", part):
            out.add(part)
        else:
            raise CorpusError(f"bad participant spec {part!r}: expected e.g. 'P01-P07' or 'P01,P03'")
    return out


def epic_videos(root: str | Path, participants: str | Iterable[str] | None = PAPER_PARTICIPANTS,
                min_frames: int = 3) -> list[Video]:
    """The videos of an EPIC-KITCHENS ``rgb_frames`` tree, one per ``Pxx/Pxx_yy`` folder."""
    root = Path(root)
    frames_root = root / "rgb_frames" if (root / "rgb_frames").is_dir() else root
    if not frames_root.is_dir():
        raise CorpusError(f"EPIC-KITCHENS corpus: {root} is not a folder (expected {root}/rgb_frames/P01/P01_01/*.jpg)")
    wanted = parse_participants(participants) if isinstance(participants, str) or participants is None \
        else set(participants)
    present = sorted(p.name for p in frames_root.iterdir() if p.is_dir() and re.fullmatch(r"P\d+", p.name))
    chosen = [p for p in present if wanted is None or p in wanted]
    videos: list[Video] = []
    for participant in chosen:
        for vid_dir in sorted((frames_root / participant).iterdir()):
            if not vid_dir.is_dir():
                continue
            paths = sorted(vid_dir.glob("frame_*.jpg")) or sorted(vid_dir.glob("frame_*.png"))
            if len(paths) >= min_frames:
                videos.append(FrameFolderVideo(name=vid_dir.name, paths=paths))
    if not videos:
        raise CorpusError(f"EPIC-KITCHENS corpus {frames_root}: no video folders with frame_*.jpg for participants "
                          f"{sorted(wanted) if wanted else 'all'}; participants present: {present or 'none'}")
    return videos


def video_file_corpus(folder: str | Path, extensions: Sequence[str] = VIDEO_EXTENSIONS,
                      min_frames: int = 3) -> list[Video]:
    """Every video file directly under (or below) ``folder``, one video each."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CorpusError(f"video corpus: {folder} is not a folder of video files")
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in extensions)
    if not paths:
        found = sorted({p.suffix for p in folder.rglob("*") if p.is_file()})
        raise CorpusError(f"video corpus {folder}: no files ending in {list(extensions)}; file types present: {found}")
    videos = [FileVideo(p, name=str(p.relative_to(folder).with_suffix(""))) for p in paths]
    return [v for v in videos if len(v) >= min_frames]


def _episode_success(root: Path, n_episodes: int) -> np.ndarray | None:
    """Per-episode success (max of ``episode_success`` over its frames), or None without that column."""
    import pyarrow.parquet as pq

    files = sorted((root / "data").glob("*/*.parquet"))
    success = np.zeros(n_episodes, dtype=bool)
    for f in files:
        schema = pq.read_schema(f)
        if "episode_success" not in schema.names:
            return None
        table = pq.read_table(f, columns=["episode_index", "episode_success"])
        ep = np.asarray(table.column("episode_index").to_pylist(), dtype=np.int64)
        ok = np.asarray([np.ravel(v)[0] if isinstance(v, (list, tuple, np.ndarray)) else v
                         for v in table.column("episode_success").to_pylist()], dtype=np.int64)
        np.logical_or.at(success, ep[ok == 1], True)
    return success


def _resolve_lerobot(spec: str) -> tuple[str, Path, str | None]:
    """``REPO``, ``REPO@ROOT`` or a dataset folder -> (repo_id, root, recipe camera or None)."""
    repo, _, root = spec.partition("@")
    as_path = Path(repo).expanduser()
    if not root and (as_path / "meta" / "info.json").is_file():
        return f"local/{as_path.name}", as_path, None
    from progressor_lerobot.recipes import RecipeError, resolve_dataset

    try:
        recipe = resolve_dataset(repo, root or None)
    except RecipeError as err:
        raise CorpusError(str(err)) from None
    return recipe.repo_id, recipe.dataset_root(), recipe.camera


def lerobot_videos(spec: str, camera: str | None = None, episodes: str = "success",
                   min_frames: int = 3) -> list[Video]:
    """One video per selected episode of a LeRobot dataset.

    ``episodes``: ``success`` (``episode_success == 1``), ``failed`` (== 0) or ``all``. A dataset
    without an ``episode_success`` column counts as all-correct for ``success`` and fails for ``failed``.
    """
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    if episodes not in EPISODE_FILTERS:
        raise CorpusError(f"episode filter must be one of {EPISODE_FILTERS}, got {episodes!r}")
    repo_id, root, recipe_camera = _resolve_lerobot(spec)
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    key = camera or recipe_camera or "observation.images.fixed"
    if not key.startswith("observation.images."):
        key = "observation.images." + key
    if key not in meta.video_keys:
        raise CorpusError(f"LeRobot dataset {spec}: no video camera {key!r}; cameras: {meta.video_keys}")
    success = _episode_success(Path(root), meta.total_episodes)
    if success is None and episodes == "failed":
        raise CorpusError(f"LeRobot dataset {spec} has no 'episode_success' column, so no episode is known to have "
                          "failed; use --episodes all (or --non-expert-episodes all) for a rollout dataset")
    videos: list[Video] = []
    for row in meta.episodes:
        ep = int(row["episode_index"])
        ok = bool(success[ep]) if success is not None else None
        if (episodes == "success" and ok is False) or (episodes == "failed" and ok is not False):
            continue
        if row["length"] < min_frames:
            continue
        videos.append(LeRobotEpisodeVideo(
            name=f"{repo_id}/episode_{ep:06d}",
            video_path=Path(root) / meta.get_video_file_path(ep, key),
            from_timestamp=float(row[f"videos/{key}/from_timestamp"]),
            fps=float(meta.fps),
            length=int(row["length"]),
            success=ok,
        ))
    if not videos:
        raise CorpusError(f"LeRobot dataset {spec}: no episode with at least {min_frames} frames matches "
                          f"--episodes {episodes} (it has {meta.total_episodes} episodes, "
                          f"{int(success.sum()) if success is not None else 'unknown'} of them correct)")
    return videos


def load_corpus(spec: str, camera: str | None = None, episodes: str = "success",
                participants: str | None = PAPER_PARTICIPANTS) -> list[Video]:
    """Videos of one ``KIND:LOCATION`` corpus spec."""
    kind, sep, location = spec.partition(":")
    if not sep or kind not in CORPUS_KINDS or not location:
        raise CorpusError(f"bad --corpus {spec!r}: expected KIND:LOCATION with KIND one of {list(CORPUS_KINDS)}, "
                          "e.g. epic:/data/EPIC-KITCHENS, videos:/data/clips, lerobot:local/my_dataset")
    if kind == "epic":
        return epic_videos(location, participants)
    if kind == "videos":
        return video_file_corpus(location)
    return lerobot_videos(location, camera=camera, episodes=episodes)


def preload(videos: Sequence[Video], size: int | None = None, desc: str = "preloading") -> list[InMemoryVideo]:
    """Decode every frame of every video into memory, resized (short side + centre crop) to ``size``.

    For corpora that fit in RAM: training then never waits on a decoder.
    """
    from progressor_lerobot.models.progressor import preprocess_frames

    out = []
    for v in tqdm(videos, desc=desc, unit="video", leave=False):
        data = v.frames(range(len(v)))
        if size is not None and data.shape[1:3] != (size, size):
            resized = preprocess_frames(data, size)
            data = (resized * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
        out.append(InMemoryVideo(name=v.name, data=np.ascontiguousarray(data)))
    return out


def add_corpus_args(parser: argparse.ArgumentParser, prefix: str = "", required: bool = True,
                    default_episodes: str = "success") -> argparse.ArgumentParser:
    """Add the corpus flags (``--corpus``, ``--camera``, ``--episodes``, ``--participants``, ``--preload``).

    ``prefix`` gives a second set (e.g. ``non-expert-``) for a second corpus in the same CLI.
    """
    dest = prefix.replace("-", "_")
    group = parser.add_argument_group(f"{prefix or 'training '}corpus")
    group.add_argument(f"--{prefix}corpus", dest=f"{dest}corpus", action="append", required=required,
                       metavar="KIND:LOCATION",
                       help=f"{'a ' + prefix.rstrip('-') if prefix else 'a training'} corpus; repeat to mix several. "
                            "KIND is 'epic' (EPIC-KITCHENS rgb_frames "
                            "tree: epic:/data/EPIC-KITCHENS), 'videos' (a folder of video files) or 'lerobot' "
                            "(a LeRobot dataset: recipe name, repo id, REPO@ROOT or dataset folder)")
    group.add_argument(f"--{prefix}camera", dest=f"{dest}camera", default=None,
                       help="LeRobot corpora: camera key (default: the recipe's camera, else observation.images.fixed)")
    group.add_argument(f"--{prefix}episodes", dest=f"{dest}episodes", choices=EPISODE_FILTERS,
                       default=default_episodes,
                       help="LeRobot corpora: which episodes by episode_success: success (== 1), failed (== 0) "
                            f"or all (default: {default_episodes})")
    group.add_argument(f"--{prefix}participants", dest=f"{dest}participants", default=PAPER_PARTICIPANTS,
                       help="EPIC-KITCHENS corpora: participants to use, e.g. 'P01-P07' (the paper's), "
                            "'P01,P22' or 'all'")
    group.add_argument(f"--{prefix}preload", dest=f"{dest}preload", type=int, default=None, metavar="SIZE",
                       help="decode every frame into RAM once, resized to SIZE px (only for corpora that fit in "
                            "memory; fastest for LeRobot datasets and short clips)")
    return parser


def corpus_from_args(args: argparse.Namespace, prefix: str = "") -> list[Video]:
    """The videos named by the flags of :func:`add_corpus_args` (with the same ``prefix``)."""
    dest = prefix.replace("-", "_")
    specs = getattr(args, f"{dest}corpus") or []
    videos: list[Video] = []
    for spec in specs:
        found = load_corpus(spec, camera=getattr(args, f"{dest}camera"), episodes=getattr(args, f"{dest}episodes"),
                            participants=getattr(args, f"{dest}participants"))
        log.info("corpus %s: %d videos, %d frames", spec, len(found), sum(len(v) for v in found))
        videos += found
    size = getattr(args, f"{dest}preload", None)
    return list(preload(videos, size)) if size else videos
