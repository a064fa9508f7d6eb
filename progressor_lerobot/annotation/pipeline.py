"""Annotate a LeRobot dataset with a frozen reward model: the logic behind ``scripts/annotate_rewards.py``.

1. Resolve ``--repo`` through the ``datasets/`` recipes (camera, goal rule), else as a dataset id.
2. Choose one goal image for the whole dataset (by default the final frame of the first episode
   with ``episode_success == 1``, the paper's rule, the same for every annotator), or with
   ``--goal-pool`` one per episode from a reference dataset whose scene matches (``goal_pool.py``).
3. Stream the camera's frames episode by episode (decoded ahead in a thread, see ``frames.py``);
   the annotator encodes every frame exactly once and scores the embeddings.
4. Write the reward columns, their stats and a provenance record in one atomic step
   (``columns.write_frame_columns``): on any error nothing is written.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from progressor_lerobot.annotation.base import (
    REWARD_PREFIX,
    AnnotationError,
    Annotator,
    AnnotatorOptions,
    checkpoint_sha256,
    get_annotator,
)
from progressor_lerobot.annotation.frames import EpisodeSpan, FrameReader, FrameStream, episode_spans
from progressor_lerobot.annotation.goal_pool import MATCH_SIZE, GoalPool

log = logging.getLogger(__name__)

CAMERA_PREFIX = "observation.images."


class PushError(RuntimeError):
    """The annotation was written, but ``--push-to-hub`` failed."""


@dataclass
class AnnotateConfig:
    """Options of one annotation run (the command's flags)."""

    repo: str
    root: str | Path | None = None
    model: str = "progressor"
    checkpoint: str | None = None
    camera: str | None = None          # None: the recipe's camera
    goal_episode: int | None = None    # None: the recipe's rule (first correct episode)
    goal_frame: int | None = None      # None: the recipe's rule (-1, the final frame)
    goal_image: str | Path | None = None
    goal_pool: str | Path | None = None  # a reference dataset: per-episode goals of matching scenes
    alpha: float = 0.4
    baseline_reward: str = "difference"
    batch_size: int = 32
    device: str = "auto"
    column: str | None = None          # None: reward.<model>
    output_repo: str | None = None
    output_root: str | Path | None = None
    overwrite: bool = False            # allow replacing an existing --output-root
    push_to_hub: bool = False
    prefetch: int = 2
    progress: bool = True


@dataclass
class EpisodeAnnotation:
    """One annotated episode, handed to ``on_episode`` callbacks (e.g. the rerun viewer)."""

    episode_index: int
    success: bool | None
    rewards: dict[str, np.ndarray]
    root: Path
    camera: str
    dataset_from_index: int
    main_column: str
    span: EpisodeSpan
    fps: float

    def frames(self) -> np.ndarray:
        """The episode's frames of :attr:`camera`, (T, H, W, 3) uint8, decoded again on demand.

        The stream keeps no frames (memory stays bounded), so a viewer that wants them pays one
        more decode of this episode.
        """
        return FrameReader(self.fps).read(self.span, 0, self.span.length).permute(0, 2, 3, 1).numpy()


@dataclass
class AnnotationSummary:
    output_root: Path
    columns: list[str]
    frames: int
    episodes: int
    seconds: float
    mean_reward_correct: float | None
    mean_reward_failed: float | None
    goal: dict
    provenance: dict = field(repr=False, default_factory=dict)
    #: Wall seconds per stage: setup (dataset, model, goal), annotate (decode + encode + score), write.
    stage_seconds: dict[str, float] = field(default_factory=dict)

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")

    def format(self) -> str:
        def fmt(x: float | None) -> str:
            return "n/a" if x is None else f"{x:+.4f}"

        return (f"annotated {self.frames} frames in {self.episodes} episodes in {self.seconds:.1f} s "
                f"({self.frames_per_second:.1f} frames/s) -> {', '.join(self.columns)} in {self.output_root}\n"
                f"mean {self.columns[0]}: correct episodes {fmt(self.mean_reward_correct)}, "
                f"failed episodes {fmt(self.mean_reward_failed)}")


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise AnnotationError(f"--device {device} asked for, but torch sees no CUDA device here; use --device cpu")
    return torch.device(device)


def resolve_camera(features: dict, camera: str) -> str:
    """The full feature name of ``camera`` (``fixed`` or ``observation.images.fixed``), checked."""
    cameras = [k for k, v in features.items() if v.get("dtype") in ("video", "image")]
    key = camera if camera in features else CAMERA_PREFIX + camera
    if key not in cameras:
        raise AnnotationError(f"camera {camera!r} is not in this dataset; its cameras are {cameras}")
    if features[key]["dtype"] != "video":
        raise AnnotationError(f"camera {key!r} is stored as images, not video; only video cameras are supported")
    return key


def check_column(name: str, features: dict, provenance: dict) -> None:
    """A reward column may replace a column this toolkit wrote, never one of the dataset's own."""
    if not name or name.endswith("."):
        raise AnnotationError(f"--column must be a non-empty name, got {name!r}")
    if name in features and not name.startswith(REWARD_PREFIX) and name not in provenance:
        raise AnnotationError(f"--column {name!r} is an existing feature of the dataset that is not a reward column; "
                              f"choose another name (default: {REWARD_PREFIX}<model>)")


def _resolve_index(k: int, length: int, what: str) -> int:
    if not -length <= k < length:
        raise AnnotationError(f"{what} {k} is out of range: the episode has {length} frames "
                              f"(valid: 0..{length - 1}, or -{length}..-1 from the end)")
    return k % length


def load_goal_image(path: str | Path) -> Tensor:
    """A goal image file as uint8 (3, H, W) RGB."""
    from PIL import Image

    path = Path(path)
    if not path.is_file():
        raise AnnotationError(f"--goal-image {path} does not exist")
    try:
        with Image.open(path) as img:
            array = np.asarray(img.convert("RGB"))
    except Exception as err:  # noqa: BLE001 - any PIL failure means "not an image"
        raise AnnotationError(f"--goal-image {path} is not a readable image: {err}") from err
    return torch.from_numpy(array.copy()).permute(2, 0, 1).contiguous()


def choose_goal(cfg: AnnotateConfig, rule, spans: list[EpisodeSpan], success: dict[int, bool] | None,
                reader: FrameReader) -> tuple[Tensor, dict]:
    """The goal frame (3, H, W) uint8 and a record of how it was chosen.

    Precedence: ``--goal-image``, then ``--goal-episode/--goal-frame``, then the recipe's goal rule;
    an unset episode means the first correct demonstration, an unset frame its final frame.
    """
    image = cfg.goal_image or rule.image
    if image:
        return load_goal_image(image), {"image": str(image), "image_sha256": checkpoint_sha256(image)}
    by_index = {s.episode_index: s for s in spans}
    episode = cfg.goal_episode if cfg.goal_episode is not None else rule.episode
    frame = cfg.goal_frame if cfg.goal_frame is not None else rule.frame
    how = "given"
    if episode is None:
        if success is None:
            raise AnnotationError("the dataset has no episode_success column, so the default goal (final frame of the "
                                  "first correct episode) is undefined; pass --goal-episode N or --goal-image FILE")
        correct = [e for e in sorted(success) if success[e]]
        if not correct:
            raise AnnotationError(f"no episode has episode_success == 1 (all {len(success)} are failures), so the "
                                  "default goal is undefined; pass --goal-episode N or --goal-image FILE")
        episode, how = correct[0], "first episode with episode_success == 1"
    if episode not in by_index:
        raise AnnotationError(f"--goal-episode {episode} is out of range: the dataset has episodes "
                              f"{min(by_index)}..{max(by_index)}")
    span = by_index[episode]
    k = _resolve_index(int(frame), span.length, f"goal frame of episode {episode}:")
    return reader.read_frame(span, k), {"episode": int(episode), "frame": int(k), "rule": how}


def _output_root(cfg: AnnotateConfig, source: Path) -> Path | None:
    if cfg.output_root is not None:
        return Path(cfg.output_root)
    if cfg.output_repo is not None:
        # A copy beside the source, named like the new repo id (local/foo -> <parent>/foo).
        return source.parent / cfg.output_repo.split("/")[-1]
    return None


def _tracked(batches: Iterator[Tensor], bar) -> Iterator[Tensor]:
    for b in batches:
        yield b
        bar.update(len(b))


def annotate_dataset(cfg: AnnotateConfig, *, annotator: Annotator | None = None,
                     on_episode: Callable[[EpisodeAnnotation], None] | None = None) -> AnnotationSummary:
    """Run one annotation (see the module docstring); return its summary.

    ``annotator``: use this already-built annotator instead of loading ``cfg.model`` (tests,
    benchmarks). ``on_episode``: called after each episode, before anything is written.
    Raises :class:`AnnotationError` (or ``RecipeError``) on bad input; then nothing is written.
    """
    from progressor_lerobot import __version__
    from progressor_lerobot.columns import episode_success, frame_table, read_provenance, write_frame_columns
    from progressor_lerobot.recipes import resolve_dataset

    t0 = time.perf_counter()
    recipe = resolve_dataset(cfg.repo, cfg.root)
    root = recipe.dataset_root()
    info = json.loads((root / "meta" / "info.json").read_text())
    features = info["features"]
    camera = resolve_camera(features, cfg.camera or recipe.camera)
    if cfg.batch_size < 1:
        raise AnnotationError(f"--batch-size must be >= 1, got {cfg.batch_size}")
    device = resolve_device(cfg.device)
    out = _output_root(cfg, root)
    if out is not None and out.exists() and not cfg.overwrite and out.absolute() != root.absolute():
        raise AnnotationError(f"the output folder {out} already exists; pass --overwrite to replace it")

    table = frame_table(root)
    total = int(info["total_frames"])
    if len(table) != total or not np.array_equal(table["index"].to_numpy(), np.arange(total)):
        raise AnnotationError(f"{root}: frame index is not 0..{total - 1}; cannot place per-frame columns")
    success = episode_success(table)

    spans = episode_spans(root, camera)
    reader = FrameReader(info["fps"])
    if cfg.goal_pool is not None:
        given = [f for f, v in (("--goal-episode", cfg.goal_episode), ("--goal-frame", cfg.goal_frame),
                                ("--goal-image", cfg.goal_image)) if v is not None]
        if given:
            raise AnnotationError(f"--goal-pool chooses a goal per episode; it cannot be combined with {given}")
        pool = GoalPool.load(cfg.goal_pool, camera, root)
        pool_of = pool.match(spans, reader)
        goal = {"rule": "final frame of the pool episode whose first frame is nearest (pixels at "
                        f"{MATCH_SIZE} px) to the episode's first frame", "pool": str(pool.root),
                "pool_episode": {str(e): pool.episodes[k] for e, k in pool_of.items()}}
    else:
        pool, pool_of = None, {}
        goal_frame, goal = choose_goal(cfg, recipe.goal, spans, success, reader)

    if annotator is None:
        options = AnnotatorOptions(alpha=cfg.alpha, baseline_reward=cfg.baseline_reward)
        annotator = get_annotator(cfg.model).load(cfg.checkpoint, device, options, column=cfg.column)
    prior = read_provenance(root)
    for name in annotator.columns:
        check_column(name, features, prior)
    if pool is None:
        annotator.prepare(goal_frame)

    log.info("annotating %d frames in %d episodes of %s (camera %s, goal %s) with %s on %s, videos decoded by %s",
             total, len(spans), root, camera, goal if pool is None else goal["rule"], annotator.name, device,
             reader.backend)
    t_setup = time.perf_counter()
    values = {c: np.zeros(total, dtype=np.float32) for c in annotator.columns}
    stream = FrameStream(spans, reader, cfg.batch_size, cfg.prefetch, pin_memory=device.type == "cuda")
    bar = tqdm(total=total, unit="frame", desc=f"{annotator.name} {recipe.name}", disable=not cfg.progress)
    with stream, bar:
        prepared = None
        for span, batches in stream:
            if pool is not None and pool_of[span.episode_index] != prepared:
                prepared = pool_of[span.episode_index]
                annotator.prepare(pool.goals[prepared])
            result = annotator.annotate_episode(_tracked(batches, bar))
            _check_result(result, annotator, span)
            sl = slice(span.dataset_from_index, span.dataset_from_index + span.length)
            for c in annotator.columns:
                values[c][sl] = result[c]
            if on_episode is not None:
                label = None if success is None else success[span.episode_index]
                on_episode(EpisodeAnnotation(span.episode_index, label, result, root, camera, span.dataset_from_index,
                                             annotator.column, span, float(info["fps"])))

    t_annotate = time.perf_counter()
    provenance = {
        **annotator.provenance(),
        "columns": annotator.columns,
        "dataset": recipe.repo_id,
        "camera": camera,
        "goal": goal,
        "tool": "progressor-lerobot",
        "tool_version": __version__,
        "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    written = write_frame_columns(root, values, output_root=out, provenance=provenance, overwrite=cfg.overwrite)
    t_write = time.perf_counter()
    seconds = t_write - t0

    if cfg.push_to_hub:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        repo_id = cfg.output_repo or recipe.repo_id
        try:
            LeRobotDataset(repo_id, root=written).push_to_hub()
        except Exception as err:  # noqa: BLE001 - network, auth and hub errors all mean "not pushed"
            raise PushError(f"the annotated dataset was written to {written}, but pushing it to the Hub as "
                            f"{repo_id} failed: {err}") from err

    main = values[annotator.column]
    means = {}
    for label, want in (("correct", True), ("failed", False)):
        picked = [s for s in spans if success is not None and success[s.episode_index] == want]
        chosen = [main[s.dataset_from_index:s.dataset_from_index + s.length] for s in picked]
        means[label] = float(np.concatenate(chosen).mean()) if chosen else None
    summary = AnnotationSummary(Path(written), annotator.columns, total, len(spans), seconds,
                                means["correct"], means["failed"], goal, provenance,
                                {"setup": t_setup - t0, "annotate": t_annotate - t_setup,
                                 "write": t_write - t_annotate})
    log.debug("%s", summary.format())
    return summary


def _check_result(result: dict[str, np.ndarray], annotator: Annotator, span: EpisodeSpan) -> None:
    missing = [c for c in annotator.columns if c not in result]
    if missing:
        raise RuntimeError(f"annotator {annotator.name} returned no {missing} for episode {span.episode_index}")
    for c in annotator.columns:
        v = result[c]
        if v.shape != (span.length,):
            raise RuntimeError(f"annotator {annotator.name} returned {c} of shape {v.shape} for episode "
                               f"{span.episode_index} of {span.length} frames")
        bad = np.flatnonzero(~np.isfinite(v))
        if len(bad):
            raise AnnotationError(f"annotator {annotator.name} produced non-finite {c} in episode {span.episode_index} "
                                  f"at frames {bad[:10].tolist()}{' ...' if len(bad) > 10 else ''}; "
                                  "nothing was written "
                                  "(is the checkpoint corrupt or trained at another resolution?)")


__all__ = ["AnnotateConfig", "AnnotationSummary", "EpisodeAnnotation", "PushError", "annotate_dataset"]
