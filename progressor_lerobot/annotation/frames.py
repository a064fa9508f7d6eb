"""Stream one camera's frames, episode by episode, in batches decoded ahead of the model.

A LeRobot v3 dataset stores each camera as a few mp4 files holding many episodes back to back;
``meta/episodes`` says which file and time span belong to each episode. :class:`FrameStream`
decodes those spans in batches (torchcodec's sequential range decoding where it loads, else
LeRobot's PyAV decoder) in a background thread that stays ``prefetch`` batches ahead, so decoding
overlaps the model's compute and memory stays bounded whatever the dataset's length.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

log = logging.getLogger(__name__)

_END = object()


@dataclass(frozen=True)
class EpisodeSpan:
    """Where one episode's frames of one camera are: video file, start time, frame count, global index."""

    episode_index: int
    length: int
    video_path: Path
    from_timestamp: float
    dataset_from_index: int


def torchcodec_available() -> bool:
    """True when torchcodec imports and its FFmpeg libraries load."""
    try:
        from torchcodec.decoders import VideoDecoder  # noqa: F401
    except Exception:  # noqa: BLE001 - missing FFmpeg libraries raise various errors at import
        return False
    return True


def episode_spans(root: Path, camera: str) -> list[EpisodeSpan]:
    """The spans of every episode of ``camera``, in episode order, from ``meta/episodes``."""
    import pyarrow.parquet as pq

    info = json.loads((root / "meta" / "info.json").read_text())
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root} has no meta/episodes/*/*.parquet: not a LeRobot v3 dataset")
    prefix = f"videos/{camera}/"
    wanted = ["episode_index", "length", "dataset_from_index", *(prefix + k for k in
                                                                  ("chunk_index", "file_index", "from_timestamp"))]
    # Plain pyarrow: LeRobot's load_episodes goes through HF datasets and costs seconds per call.
    rows = [r for f in files for r in pq.read_table(f, columns=wanted).to_pylist()]
    spans = []
    for ep in rows:
        rel = info["video_path"].format(video_key=camera, chunk_index=ep[prefix + "chunk_index"],
                                        file_index=ep[prefix + "file_index"])
        spans.append(EpisodeSpan(
            episode_index=int(ep["episode_index"]),
            length=int(ep["length"]),
            video_path=root / rel,
            from_timestamp=float(ep[prefix + "from_timestamp"]),
            dataset_from_index=int(ep["dataset_from_index"]),
        ))
    return sorted(spans, key=lambda s: s.episode_index)


class FrameReader:
    """Decode frames ``[start, stop)`` of an episode as uint8 (n, 3, H, W); one open video at a time."""

    def __init__(self, fps: float, backend: str | None = None):
        self.fps = float(fps)
        self.backend = backend or ("torchcodec" if torchcodec_available() else "pyav")
        log.debug("decoding videos with %s", self.backend)
        self._path: Path | None = None
        self._decoder = None

    def _torchcodec(self, path: Path):
        if self._path != path:
            from torchcodec.decoders import VideoDecoder

            self._decoder = VideoDecoder(str(path), seek_mode="exact")
            self._path = path
        return self._decoder

    def read(self, span: EpisodeSpan, start: int, stop: int) -> Tensor:
        timestamps = [span.from_timestamp + k / self.fps for k in range(start, stop)]
        tolerance = 0.5 / self.fps
        if self.backend == "torchcodec":
            decoder = self._torchcodec(span.video_path)
            # LeRobot maps a timestamp to a frame the same way (round(ts * average_fps)).
            first = round(timestamps[0] * decoder.metadata.average_fps)
            batch = decoder.get_frames_in_range(first, first + (stop - start))
            frames, pts = batch.data, batch.pts_seconds
            if len(frames) != stop - start or (pts - torch.tensor(timestamps, dtype=pts.dtype)).abs().max() > tolerance:
                raise ValueError(
                    f"{span.video_path}: episode {span.episode_index} frames {start}..{stop - 1} are not in the video "
                    f"at the timestamps meta/episodes gives (got {len(frames)} frames)")
            return frames
        from lerobot.datasets.video_utils import decode_video_frames

        return decode_video_frames(span.video_path, timestamps, tolerance, backend=self.backend, return_uint8=True)

    def read_frame(self, span: EpisodeSpan, k: int) -> Tensor:
        """One frame (3, H, W)."""
        return self.read(span, k, k + 1)[0]


class FrameStream:
    """Iterate ``(span, batches)`` over episodes; ``batches`` yields that episode's uint8 frames in order.

    A daemon thread decodes up to ``prefetch`` batches ahead (across episode boundaries). Decoding
    errors are raised in the consuming thread. Use as a context manager so the thread stops when
    the consumer stops early (an error, Ctrl-C).
    """

    def __init__(self, spans: list[EpisodeSpan], reader: FrameReader, batch_size: int = 32, prefetch: int = 2,
                 pin_memory: bool = False):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.spans = spans
        self.reader = reader
        self.batch_size = batch_size
        self.pin_memory = pin_memory
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self) -> None:
        try:
            for i, span in enumerate(self.spans):
                for start in range(0, span.length, self.batch_size):
                    frames = self.reader.read(span, start, min(start + self.batch_size, span.length))
                    if self.pin_memory:
                        frames = frames.pin_memory()
                    if not self._put((i, frames)):
                        return
                if not self._put((i, _END)):
                    return
        except BaseException as err:  # noqa: BLE001 - handed to the consumer, which re-raises it
            self._put((-1, err))

    def __enter__(self) -> FrameStream:
        self._thread = threading.Thread(target=self._produce, name="frame-decoder", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None

    def _episode_batches(self, i: int) -> Iterator[Tensor]:
        while True:
            j, item = self._queue.get()
            if j == -1:
                raise item
            if j < i:  # leftovers of an episode the consumer did not finish
                continue
            if item is _END:
                return
            yield item

    def __iter__(self) -> Iterator[tuple[EpisodeSpan, Iterator[Tensor]]]:
        if self._thread is None:
            raise RuntimeError("use FrameStream as a context manager (`with FrameStream(...) as stream:`)")
        for i, span in enumerate(self.spans):
            yield span, self._episode_batches(i)
