"""Rerun recordings of a dataset's rewards: per-episode video beside reward curves, and the paper's summary.

Entity layout (every series on the ``frame`` sequence timeline, the frame index within an episode):

- ``episodes/ep_000003/camera/<cam>``: the decoded camera frames (JPEG), with a static box
  ``.../status`` around the image coloured and labelled by the episode's status;
- ``episodes/ep_000003/reward/<annotator>``: that annotator's reward, in the status colour;
  ``.../mu``, ``.../mu_plus_sigma``, ``.../mu_minus_sigma`` where the dataset has ``reward.<a>.mu``
  and ``reward.<a>.sigma`` (Progressor's predicted Normal: the band is the two thin lines);
- ``summary/raw/<annotator>/{correct,failed}``: mean reward over the episodes of that kind at each
  frame index, with ``.../plus_std`` and ``.../minus_std``;
- ``summary/normalised/<annotator>/{correct,failed}``: the same mean after min-max normalising each
  annotator over the whole dataset, so annotators of different scales share one plot.

:func:`make_blueprint` lays this out: a "Summary" tab first, then one tab per episode with its
cameras on the left and one plot per annotator on the right. :func:`log_annotation` is the entry
point for ``annotate_rewards.py --rerun``, which logs each episode as it is annotated.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from progressor_lerobot.reward_quality import (
    AUX_SUFFIXES,
    REWARD_PREFIX,
    DatasetRewards,
    EpisodeRewards,
)

log = logging.getLogger(__name__)

TIMELINE = "frame"
# Status colours, the same in every view, in the PNG and in the tab names' words.
CORRECT_COLOR = (40, 160, 70)
FAILED_COLOR = (215, 50, 40)
UNKNOWN_COLOR = (120, 120, 120)
STATUS_WORD = {True: "correct", False: "failed", None: "unlabelled"}


def status_color(success: bool | None) -> tuple[int, int, int]:
    return {True: CORRECT_COLOR, False: FAILED_COLOR, None: UNKNOWN_COLOR}[success]


def mix(color: Sequence[int], other: Sequence[int], amount: float) -> tuple[int, int, int]:
    """``color`` moved ``amount`` (0..1) of the way to ``other``."""
    return tuple(int(round(c + (o - c) * amount)) for c, o in zip(color, other))


def shade(color: Sequence[int], k: int) -> tuple[int, int, int]:
    """The k-th variant of a status colour, so that annotators on one normalised plot stay apart."""
    steps = [(0.0, (0, 0, 0)), (0.45, (0, 0, 0)), (0.45, (255, 255, 255)), (0.7, (0, 0, 0)), (0.7, (255, 255, 255))]
    amount, towards = steps[k % len(steps)]
    return mix(color, towards, amount)


def episode_path(episode_index: int) -> str:
    return f"episodes/ep_{episode_index:06d}"


def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def camera_short(camera: str) -> str:
    return camera.removeprefix("observation.images.")


# --------------------------------------------------------------------------------------------- logging


def _send_series(rec: rr.RecordingStream, path: str, frames: np.ndarray, values: np.ndarray, *, color: Sequence[int],
                 name: str, width: float) -> None:
    rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, sequence=np.asarray(frames, dtype=np.int64))],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


def log_episode(rec: rr.RecordingStream, episode: EpisodeRewards, frames: Mapping[str, np.ndarray] | None = None,
                *, jpeg_quality: int | None = 85) -> None:
    """Log one episode's camera frames ``(T, H, W, 3)`` uint8 per camera and its reward curves."""
    base = episode_path(episode.episode_index)
    color = status_color(episode.success)
    word = STATUS_WORD[episode.success]
    band = mix(color, (255, 255, 255), 0.5)
    for annotator, reward in episode.rewards.items():
        path = f"{base}/reward/{_part(annotator)}"
        _send_series(rec, path, episode.frame_index, reward, color=color, name=f"{annotator} ({word})", width=2.5)
        if annotator in episode.mu:
            mu, sigma = episode.mu[annotator], episode.sigma[annotator]
            _send_series(rec, f"{path}/mu", episode.frame_index, mu, color=band, name="mu", width=1.5)
            _send_series(rec, f"{path}/mu_plus_sigma", episode.frame_index, mu + sigma, color=band,
                         name="mu + sigma", width=0.75)
            _send_series(rec, f"{path}/mu_minus_sigma", episode.frame_index, mu - sigma, color=band,
                         name="mu - sigma", width=0.75)
    for camera, images in (frames or {}).items():
        images = np.asarray(images)
        if len(images) != len(episode):
            raise ValueError(f"episode {episode.episode_index}: camera {camera!r} has {len(images)} frames, "
                             f"rewards have {len(episode)}")
        path = f"{base}/camera/{_part(camera_short(camera))}"
        h, w = images.shape[1:3]
        rec.log(f"{path}/status", rr.Boxes2D(array=[0, 0, w, h], array_format=rr.Box2DFormat.XYWH, colors=[color],
                                             labels=[f"episode {episode.episode_index}: {word}"],
                                             radii=[max(0.5, w / 100)]), static=True)
        for t, image in zip(episode.frame_index, images):
            rec.set_time(TIMELINE, sequence=int(t))
            img = rr.Image(image)
            rec.log(path, img.compress(jpeg_quality=jpeg_quality) if jpeg_quality else img)
    rec.reset_time()


@dataclass
class SummaryCurve:
    """Mean and standard deviation over episodes of one kind at each frame index; ``count`` episodes reach it."""

    frame_index: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: np.ndarray


def summary_curve(series: Sequence[np.ndarray]) -> SummaryCurve:
    """Per-frame-index mean/std over ``series`` of possibly different lengths (shorter ones drop out)."""
    longest = max(len(s) for s in series)
    stack = np.full((len(series), longest), np.nan)
    for i, s in enumerate(series):
        stack[i, : len(s)] = s
    count = np.sum(~np.isnan(stack), axis=0)
    mean = np.nanmean(stack, axis=0)
    std = np.sqrt(np.nanmean((stack - mean) ** 2, axis=0))
    return SummaryCurve(np.arange(longest), mean, std, count)


def normaliser(data: DatasetRewards, annotator: str):
    """Min-max normalisation of ``annotator``'s rewards over every frame of the dataset (constant -> 0)."""
    values = np.concatenate([ep.rewards[annotator] for ep in data.episodes])
    lo, hi = float(values.min()), float(values.max())
    scale = hi - lo if hi > lo else 1.0
    return lambda r: (np.asarray(r) - lo) / scale


def summary_curves(data: DatasetRewards, annotator: str, normalised: bool = False) -> dict[bool, SummaryCurve]:
    """Correct (True) and failed (False) summary curves of one annotator; kinds without episodes are absent."""
    norm = normaliser(data, annotator) if normalised else (lambda r: r)
    return {kind: summary_curve([norm(ep.rewards[annotator]) for ep in eps])
            for kind in (True, False) if (eps := data.of_kind(kind))}


def log_summary(rec: rr.RecordingStream, data: DatasetRewards) -> None:
    """Log the correct-vs-failed summary of every annotator, raw and min-max normalised."""
    for k, annotator in enumerate(data.annotators):
        a = _part(annotator)
        for kind, curve in summary_curves(data, annotator).items():
            path = f"summary/raw/{a}/{STATUS_WORD[kind]}"
            color = status_color(kind)
            light = mix(color, (255, 255, 255), 0.5)
            n = len(data.of_kind(kind))
            _send_series(rec, path, curve.frame_index, curve.mean, color=color,
                         name=f"{STATUS_WORD[kind]} mean (n={n})", width=2.5)
            _send_series(rec, f"{path}/plus_std", curve.frame_index, curve.mean + curve.std, color=light,
                         name=f"{STATUS_WORD[kind]} mean + std", width=0.75)
            _send_series(rec, f"{path}/minus_std", curve.frame_index, curve.mean - curve.std, color=light,
                         name=f"{STATUS_WORD[kind]} mean - std", width=0.75)
        for kind, curve in summary_curves(data, annotator, normalised=True).items():
            _send_series(rec, f"summary/normalised/{a}/{STATUS_WORD[kind]}", curve.frame_index, curve.mean,
                         color=shade(status_color(kind), k), name=f"{annotator} {STATUS_WORD[kind]}", width=2.0)


# ------------------------------------------------------------------------------------------- blueprint


@dataclass
class EpisodeLayout:
    """What one episode tab shows."""

    episode_index: int
    success: bool | None
    cameras: list[str]
    annotators: list[str]


def episode_tab(layout: EpisodeLayout) -> rrb.Container:
    base = episode_path(layout.episode_index)
    curves = [rrb.TimeSeriesView(origin=f"{base}/reward/{_part(a)}", name=f"{a} reward") for a in layout.annotators]
    right = rrb.Vertical(*curves) if len(curves) > 1 else curves[0]
    name = f"episode {layout.episode_index} ({STATUS_WORD[layout.success]})"
    if not layout.cameras:
        return rrb.Vertical(right, name=name)
    cams = [rrb.Spatial2DView(origin=f"{base}/camera/{_part(camera_short(c))}", name=camera_short(c))
            for c in layout.cameras]
    left = rrb.Vertical(*cams) if len(cams) > 1 else cams[0]
    return rrb.Horizontal(left, right, column_shares=[2, 3], name=name)


def summary_tab(annotators: Sequence[str]) -> rrb.Container:
    raw = [rrb.TimeSeriesView(origin=f"summary/raw/{_part(a)}", name=f"{a}: mean ± std, correct vs failed")
           for a in annotators]
    contents = [f"+ /summary/normalised/{_part(a)}/{w}" for a in annotators for w in ("correct", "failed")]
    normalised = rrb.TimeSeriesView(origin="summary/normalised", contents=contents,
                                    name="all annotators, min-max normalised over the dataset",
                                    axis_y=rrb.ScalarAxis(range=(-0.05, 1.05)))
    return rrb.Vertical(rrb.Horizontal(*raw), normalised, row_shares=[1, 1], name="Summary: correct vs failed")


def make_blueprint(layouts: Sequence[EpisodeLayout], annotators: Sequence[str] | None = None,
                   fps: float | None = None) -> rrb.Blueprint:
    """Tabs: the summary (when ``annotators`` is given) first and active, then one tab per episode.

    The time panel is set to the ``frame`` timeline (at the dataset's ``fps`` when given), so that
    playing it plays every episode's video and moves the cursor on every plot.
    """
    tabs = ([summary_tab(annotators)] if annotators else []) + [episode_tab(lay) for lay in layouts]
    if not tabs:
        raise ValueError("nothing to lay out: no episodes and no summary")
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="expanded", timeline=TIMELINE, fps=fps), collapse_panels=False)


# ---------------------------------------------------------------------------------- dataset and videos


def video_cameras(root: Path) -> list[str]:
    features = json.loads((Path(root) / "meta" / "info.json").read_text())["features"]
    return [k for k, v in features.items() if v.get("dtype") == "video"]


def resolve_cameras(root: Path, requested: Sequence[str] | None) -> list[str]:
    """``requested`` (``fixed`` or ``observation.images.fixed``) checked against the dataset's video cameras."""
    available = video_cameras(root)
    if requested is None:
        return available
    chosen = [c if c.startswith("observation.images.") else f"observation.images.{c}" for c in requested]
    unknown = [c for c in chosen if c not in available]
    if unknown:
        raise ValueError(f"camera(s) {unknown} not in {root}; its video cameras are {available}")
    return chosen


class EpisodeFrames:
    """Decodes an episode's frames of one camera from the dataset's videos, as LeRobot's reader does."""

    def __init__(self, root: Path, repo_id: str, batch: int = 64):
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        self.root = Path(root)
        self.meta = LeRobotDatasetMetadata(repo_id, root=self.root)
        self.batch = batch

    def __call__(self, episode_index: int, camera: str, timestamps: np.ndarray) -> np.ndarray:
        from lerobot.datasets.video_utils import decode_video_frames

        ep = self.meta.episodes[episode_index]
        start = float(ep[f"videos/{camera}/from_timestamp"])
        path = self.root / self.meta.get_video_file_path(episode_index, camera)
        chunks = []
        for i in range(0, len(timestamps), self.batch):
            query = [start + float(t) for t in timestamps[i: i + self.batch]]
            frames = decode_video_frames(path, query, tolerance_s=1e-4, return_uint8=True)
            chunks.append(frames.permute(0, 2, 3, 1).numpy())  # (T, C, H, W) -> (T, H, W, C)
        return np.concatenate(chunks)


def episode_timestamps(root: Path) -> dict[int, np.ndarray]:
    """Each episode's per-frame ``timestamp`` column (seconds from the episode start), by frame index."""
    from progressor_lerobot.columns import frame_table, read_frame_columns

    table = frame_table(root)
    stamps = np.asarray(read_frame_columns(root, ["timestamp"])["timestamp"], dtype=np.float64).reshape(len(table))
    episodes = table["episode_index"].to_numpy()
    frames = table["frame_index"].to_numpy()
    result = {}
    for e in np.unique(episodes):
        rows = np.flatnonzero(episodes == e)
        result[int(e)] = stamps[rows[np.argsort(frames[rows], kind="stable")]]
    return result


def log_dataset(rec: rr.RecordingStream, data: DatasetRewards, *, summary: DatasetRewards | None = None,
                cameras: Sequence[str] = (), repo_id: str | None = None,
                jpeg_quality: int | None = 85) -> rrb.Blueprint:
    """Log ``data``'s episodes (with frames of ``cameras`` decoded from the videos) and ``summary``'s summary.

    ``summary`` defaults to ``data``; ``repo_id`` is what LeRobot's metadata reader is given.
    Returns the blueprint, which is also sent to ``rec``.
    """
    from tqdm import tqdm

    summary = summary if summary is not None else data
    layouts = [EpisodeLayout(ep.episode_index, ep.success, list(cameras), list(data.annotators)) for ep in data.episodes]
    fps = json.loads((data.root / "meta" / "info.json").read_text()).get("fps")
    blueprint = make_blueprint(layouts, summary.annotators, fps=fps)
    rec.send_blueprint(blueprint)
    log_summary(rec, summary)
    decoder = EpisodeFrames(data.root, repo_id or data.root.name) if cameras else None
    stamps = episode_timestamps(data.root) if cameras else {}
    for ep in tqdm(data.episodes, desc="logging episodes", unit="ep"):
        frames = {cam: decoder(ep.episode_index, cam, stamps[ep.episode_index]) for cam in cameras}
        log_episode(rec, ep, frames, jpeg_quality=jpeg_quality)
    log.info("logged %d episodes (cameras %s) and the summary of %d episodes", len(data.episodes), list(cameras),
             len(summary.episodes))
    return blueprint


# ---------------------------------------------------------------------------- annotate_rewards --rerun

_ANNOTATION_LAYOUTS: dict[str, list[EpisodeLayout]] = {}


def _split_reward_keys(rewards: Mapping[str, np.ndarray]) -> tuple[dict, dict, dict]:
    """``{"progressor": r, "progressor.mu": m, "progressor.sigma": s}`` (``reward.`` prefix optional)."""
    base, mu, sigma = {}, {}, {}
    for key, values in rewards.items():
        name = key.removeprefix(REWARD_PREFIX)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if name.endswith(AUX_SUFFIXES[0]):
            mu[name[: -len(AUX_SUFFIXES[0])]] = values
        elif name.endswith(AUX_SUFFIXES[1]):
            sigma[name[: -len(AUX_SUFFIXES[1])]] = values
        else:
            base[name] = values
    for name in mu:
        base.setdefault(name, mu[name])
    banded = set(mu) & set(sigma)
    return base, {k: mu[k] for k in banded}, {k: sigma[k] for k in banded}


def log_annotation(rec: rr.RecordingStream, episode_index: int, success: bool | None,
                   frames: Mapping[str, np.ndarray] | None, rewards: Mapping[str, np.ndarray], *,
                   frame_index: np.ndarray | None = None, fps: float | None = None, send_blueprint: bool = True,
                   jpeg_quality: int | None = 85) -> None:
    """Log one freshly annotated episode in the same views as ``plot_rewards.py``.

    Args:
        rec: the recording stream (give it sinks first: ``rec.spawn()``, ``rec.save(path)``, ...).
        episode_index: the episode's index in the dataset.
        success: its ``episode_success`` label (None when the dataset has none).
        frames: camera key (``observation.images.fixed`` or ``fixed``) -> frames (T, H, W, 3) uint8; None for none.
        rewards: annotator -> (T,) rewards; keys may carry the column prefix (``reward.progressor``), and
            ``<annotator>.mu`` / ``<annotator>.sigma`` entries add Progressor's mu with a ±sigma band.
        frame_index: frame indices of the T values (default 0..T-1).
        fps: the dataset's frame rate, so that the viewer plays the episode at its real speed.
        send_blueprint: re-send a blueprint with a tab for every episode logged so far to this stream.
        jpeg_quality: JPEG quality of the logged frames; None logs raw pixels.
    """
    episode = annotation_episode(episode_index, success, rewards, frame_index)
    log_episode(rec, episode, frames, jpeg_quality=jpeg_quality)
    if send_blueprint:
        layouts = _ANNOTATION_LAYOUTS.setdefault(rec.get_recording_id(), [])
        layouts[:] = [lay for lay in layouts if lay.episode_index != episode_index]
        layouts.append(EpisodeLayout(episode_index, success, [camera_short(c) for c in (frames or {})],
                                     list(episode.rewards)))
        rec.send_blueprint(make_blueprint(sorted(layouts, key=lambda lay: lay.episode_index), fps=fps))


def log_annotation_summary(rec: rr.RecordingStream, root: Path, episodes: Sequence[EpisodeRewards], *,
                           fps: float | None = None) -> None:
    """After the last :func:`log_annotation`: log the correct-vs-failed summary of ``episodes`` and
    re-send the blueprint with the "Summary" tab first, the layout ``plot_rewards.py`` writes."""
    if not episodes:
        return
    annotators = list(episodes[0].rewards)
    log_summary(rec, DatasetRewards(Path(root), annotators, list(episodes)))
    layouts = sorted(_ANNOTATION_LAYOUTS.get(rec.get_recording_id(), []), key=lambda lay: lay.episode_index)
    rec.send_blueprint(make_blueprint(layouts, annotators, fps=fps))


def annotation_episode(episode_index: int, success: bool | None, rewards: Mapping[str, np.ndarray],
                       frame_index: np.ndarray | None = None) -> EpisodeRewards:
    """An :class:`EpisodeRewards` from ``{column or annotator: (T,)}`` as :func:`log_annotation` takes them."""
    base, mu, sigma = _split_reward_keys(rewards)
    if not base:
        raise ValueError("log_annotation needs at least one reward array")
    lengths = {len(v) for v in base.values()} | {len(v) for v in mu.values()} | {len(v) for v in sigma.values()}
    if len(lengths) != 1:
        raise ValueError(f"episode {episode_index}: reward arrays of different lengths {sorted(lengths)}")
    t = lengths.pop()
    index = np.arange(t) if frame_index is None else np.asarray(frame_index)
    return EpisodeRewards(episode_index, success, index, base, mu, sigma)
