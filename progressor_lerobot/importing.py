"""Import ACT-style HDF5 recordings (one file per episode) as a demonstration dataset.

Input layout (what ACT/ALOHA-style recorders write, uncompressed images):

- one file per episode, ``*.hdf5`` or ``*.h5`` directly inside the source folder;
- ``/observations/qpos``: (T, D) joint angles plus gripper state, becomes ``observation.state``;
- ``/observations/images/<camera>``: (T, H, W, 3) uint8 frames, one dataset per camera;
- ``/action``: (T, A) commands, becomes ``action``.

Episode order: files are sorted by *natural* order of their stem (digit runs compare as numbers,
so ``episode_2`` comes before ``episode_10``); the position in that order is the episode index
in the written dataset.

Labels file (CSV, one row per episode): ``episode,label``. The header row ``episode,label`` is
optional; blank lines and lines starting with ``#`` are ignored. ``label`` is ``correct`` or ``1``
(a correct demonstration, ``episode_success = 1``) or ``failed`` or ``0`` (``episode_success = 0``),
case-insensitive. ``episode`` is matched first against the file stems (``episode_3`` for
``episode_3.hdf5``; the file name with its suffix is accepted too); a value that is no stem but a
non-negative integer is the episode's index in the sorted order above. Every episode needs exactly
one label.

Everything (files, datasets, shapes, lengths, labels, camera map) is checked before anything is
written, and all problems are reported together; the dataset itself is written by
:func:`progressor_lerobot.demo_dataset.write_demo_dataset`, which stages it so that a failure leaves
nothing behind.
"""

from __future__ import annotations

import csv
import logging
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from progressor_lerobot.demo_dataset import DEFAULT_CAMERAS, DemoEpisode, camera_key, demo_features, write_demo_dataset

log = logging.getLogger(__name__)

QPOS_PATH = "/observations/qpos"
ACTION_PATH = "/action"
IMAGES_GROUP = "/observations/images"
HDF5_SUFFIXES = (".hdf5", ".h5")
CORRECT_LABELS = ("correct", "1")
FAILED_LABELS = ("failed", "0")
DEFAULT_CAMERA_MAP = "top=fixed,wrist=wrist"
# Row-wise reads of chunked (possibly compressed) image datasets would otherwise decompress a chunk
# once per frame when it is larger than h5py's 1 MiB default chunk cache.
_CHUNK_CACHE_BYTES = 64 * 2**20
_MAX_LISTED = 20
# LeRobot's default AV1 encoder (SVT-AV1) kills the process with SIGFPE on frames narrower than
# this (measured with LeRobot 0.6.1: widths 8-24 crash at any height, 25 and up work).
MIN_IMAGE_WIDTH = 25


class EpisodeImportError(ValueError):
    """The recordings, the labels file or the camera map cannot be imported as they are."""

    def __init__(self, problems: Sequence[str], source: str | Path | None = None):
        self.problems = list(problems)
        shown = self.problems[:_MAX_LISTED]
        more = len(self.problems) - len(shown)
        what = f" {source}" if source is not None else ""
        lines = [f"cannot import{what}: {len(self.problems)} problem(s), nothing was written"]
        lines += [f"  - {p}" for p in shown]
        if more:
            lines.append(f"  ... and {more} more")
        super().__init__("\n".join(lines))


@dataclass
class EpisodeFile:
    """What validation learnt about one HDF5 episode (shapes only; frames are read while writing)."""

    path: Path
    length: int
    state_dim: int
    action_dim: int
    image_shapes: dict[str, tuple[int, int]]  # contract camera -> (H, W)

    @property
    def stem(self) -> str:
        return self.path.stem


@dataclass
class ImportPlan:
    """A fully validated import: episodes in dataset order, their labels and the feature spec."""

    episodes: list[EpisodeFile]
    labels: list[bool]
    camera_map: dict[str, str]  # HDF5 camera -> contract camera
    features: dict

    @property
    def total_frames(self) -> int:
        return sum(e.length for e in self.episodes)


def natural_key(text: str) -> list:
    """Sort key comparing digit runs as numbers (``ep2`` < ``ep10``)."""
    return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", text) if part]


def find_episode_files(src: str | Path) -> list[Path]:
    """HDF5 episode files directly inside ``src``, in natural order of their stems."""
    src = Path(src)
    if not src.is_dir():
        raise EpisodeImportError([f"--src {src} is not a folder"])
    files = [p for p in src.iterdir() if p.is_file() and p.suffix.lower() in HDF5_SUFFIXES]
    if not files:
        found = sorted(p.name for p in src.iterdir())[:_MAX_LISTED]
        raise EpisodeImportError(
            [f"no episode files ({', '.join('*' + s for s in HDF5_SUFFIXES)}) in {src}; it holds: {found or '(nothing)'}"]
        )
    stems: dict[str, list[str]] = {}
    for p in files:
        stems.setdefault(p.stem, []).append(p.name)
    clashes = [names for names in stems.values() if len(names) > 1]
    if clashes:
        raise EpisodeImportError([f"{src}: several files share one episode name (stem): {sorted(c)}" for c in clashes])
    return sorted(files, key=lambda p: natural_key(p.stem))


def parse_camera_map(spec: str, allowed: Sequence[str] = DEFAULT_CAMERAS) -> dict[str, str]:
    """Parse ``top=fixed,wrist=wrist`` into {HDF5 camera: contract camera}.

    Every target must be one of the contract's cameras, each used at most once, and ``fixed``
    (the camera reward models read) must be among them.
    """
    mapping: dict[str, str] = {}
    problems = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        src, sep, dst = (s.strip() for s in item.partition("="))
        if not sep or not src or not dst:
            problems.append(f"--camera-map entry {item!r} is not of the form HDF5_CAMERA=CONTRACT_CAMERA")
            continue
        dst = dst.removeprefix("observation.images.")
        if dst not in allowed:
            problems.append(f"--camera-map target {dst!r} (from {item!r}) is not a contract camera; expected one of {list(allowed)}")
        elif dst in mapping.values():
            problems.append(f"--camera-map maps two HDF5 cameras to {dst!r}")
        elif src in mapping:
            problems.append(f"--camera-map names the HDF5 camera {src!r} twice")
        else:
            mapping[src] = dst
    if not problems and "fixed" in allowed and "fixed" not in mapping.values():
        problems.append(f"--camera-map {spec!r} maps no HDF5 camera to 'fixed' (the camera reward models read)")
    if problems:
        raise EpisodeImportError(problems)
    missing = [c for c in allowed if c not in mapping.values()]
    if missing:
        log.warning("--camera-map gives no %s camera; the dataset will lack %s", missing, [camera_key(c) for c in missing])
    return mapping


def _hdf5_contents(f) -> list[str]:
    """Every dataset in an open HDF5 file as 'path (shape dtype)', for error messages."""
    import h5py

    found: list[str] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            found.append(f"/{name} {tuple(obj.shape)} {obj.dtype}")

    f.visititems(visit)
    return found or ["(no datasets)"]


def inspect_episode(path: Path, camera_map: dict[str, str]) -> tuple[EpisodeFile | None, list[str]]:
    """Check one episode file; return what it holds, or None and the problems found."""
    import h5py

    problems: list[str] = []
    name = path.name
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        return None, [f"{name}: not a readable HDF5 file ({e})"]
    with f:
        missing = [p for p in (QPOS_PATH, ACTION_PATH) if not isinstance(f.get(p), h5py.Dataset)]
        if missing:
            problems.append(f"{name}: missing dataset(s) {missing}; the file has: {', '.join(_hdf5_contents(f))}")
        images = f.get(IMAGES_GROUP)
        cameras_found = sorted(images.keys()) if isinstance(images, h5py.Group) else []
        absent = [c for c in camera_map if c not in cameras_found]
        if absent:
            where = f"cameras found under {IMAGES_GROUP}: {cameras_found}" if cameras_found else (
                f"the file has no {IMAGES_GROUP} group; it has: {', '.join(_hdf5_contents(f))}"
            )
            problems.append(f"{name}: camera(s) {absent} from --camera-map not present; {where}")
        if problems:
            return None, problems

        qpos, action = f[QPOS_PATH], f[ACTION_PATH]
        for ds in (qpos, action):
            if ds.ndim != 2 or not np.issubdtype(ds.dtype, np.number):
                problems.append(f"{name}: {ds.name} should be numeric (T, D), found shape {ds.shape} dtype {ds.dtype}")
        lengths = {QPOS_PATH: qpos.shape[0] if qpos.ndim else 0, ACTION_PATH: action.shape[0] if action.ndim else 0}
        shapes: dict[str, tuple[int, int]] = {}
        for cam, target in camera_map.items():
            ds = f[f"{IMAGES_GROUP}/{cam}"]
            if not isinstance(ds, h5py.Dataset) or ds.ndim != 4 or ds.shape[-1] != 3 or ds.dtype != np.uint8:
                got = f"shape {ds.shape} dtype {ds.dtype}" if isinstance(ds, h5py.Dataset) else "a group"
                problems.append(
                    f"{name}: {IMAGES_GROUP}/{cam} should be (T, H, W, 3) uint8 frames, found {got}"
                    " (JPEG-compressed image datasets are not supported; decode them first)"
                )
                continue
            if ds.shape[2] < MIN_IMAGE_WIDTH:
                problems.append(
                    f"{name}: {IMAGES_GROUP}/{cam} frames are {ds.shape[2]} pixels wide; the video encoder needs "
                    f"at least {MIN_IMAGE_WIDTH}"
                )
            lengths[ds.name] = ds.shape[0]
            shapes[target] = (int(ds.shape[1]), int(ds.shape[2]))
        if problems:
            return None, problems
        if len(set(lengths.values())) > 1:
            detail = ", ".join(f"{k}: {v}" for k, v in lengths.items())
            problems.append(f"{name}: length mismatch, every dataset needs the same number of frames T; found {detail}")
            return None, problems
        length = lengths[QPOS_PATH]
        if length == 0:
            return None, [f"{name}: the episode has no frames"]
        for ds in (qpos, action):
            if not np.all(np.isfinite(ds[()])):
                problems.append(f"{name}: {ds.name} contains NaN or infinite values")
        if problems:
            return None, problems
        return EpisodeFile(path, length, int(qpos.shape[1]), int(action.shape[1]), shapes), []


def read_labels(labels_path: str | Path, episodes: Sequence[EpisodeFile]) -> tuple[list[bool] | None, list[str]]:
    """Labels in episode order from the CSV (see the module docstring), or None and the problems."""
    labels_path = Path(labels_path)
    if not labels_path.is_file():
        return None, [f"--labels {labels_path} does not exist"]
    stems = {e.stem: i for i, e in enumerate(episodes)}
    names = {e.path.name: i for i, e in enumerate(episodes)}
    labels: dict[int, bool] = {}
    where: dict[int, int] = {}
    # Episodes named by a bad row are not also reported as unlabelled.
    mentioned: set[int] = set()
    problems: list[str] = []
    unknown: list[str] = []
    first_row = True
    # utf-8-sig: spreadsheet programs often start a CSV with a byte-order mark.
    with labels_path.open(newline="", encoding="utf-8-sig") as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            cells = [c.strip() for c in row]
            if not cells or not any(cells) or cells[0].startswith("#"):
                continue
            is_header = first_row and [c.lower() for c in cells] == ["episode", "label"]
            first_row = False
            if is_header:
                continue
            if len(cells) != 2:
                problems.append(f"{labels_path.name} line {lineno}: expected 2 columns 'episode,label', found {row}")
                continue
            episode, label = cells[0], cells[1].lower()
            if episode in stems:
                index = stems[episode]
            elif episode in names:
                index = names[episode]
            elif episode.isdigit() and int(episode) < len(episodes):
                index = int(episode)
            else:
                unknown.append(f"{episode!r} (line {lineno})")
                continue
            mentioned.add(index)
            if label in CORRECT_LABELS:
                value = True
            elif label in FAILED_LABELS:
                value = False
            else:
                problems.append(
                    f"{labels_path.name} line {lineno}: label {cells[1]!r} for {episode!r} is not one of "
                    f"{list(CORRECT_LABELS + FAILED_LABELS)}"
                )
                continue
            if index in labels:
                problems.append(
                    f"{labels_path.name} line {lineno}: episode {episodes[index].stem!r} (index {index}) "
                    f"is already labelled on line {where[index]}"
                )
                continue
            labels[index], where[index] = value, lineno
    if unknown:
        known = [e.stem for e in episodes]
        shown = known if len(known) <= _MAX_LISTED else known[:_MAX_LISTED] + ["..."]
        problems.append(
            f"{labels_path.name} names unknown episode(s) {unknown}; expected a file stem {shown} "
            f"or an index 0..{len(episodes) - 1}"
        )
    unlabelled = [f"{e.stem} (index {i})" for i, e in enumerate(episodes) if i not in mentioned]
    if unlabelled:
        problems.append(f"{labels_path.name} has no label for episode(s) {unlabelled[:_MAX_LISTED]}")
    if problems:
        return None, problems
    return [labels[i] for i in range(len(episodes))], []


def plan_import(src: str | Path, labels_path: str | Path, camera_map: str | dict[str, str]) -> ImportPlan:
    """Validate recordings, labels and camera map together; raise :class:`EpisodeImportError` listing all problems."""
    mapping = parse_camera_map(camera_map) if isinstance(camera_map, str) else dict(camera_map)
    files = find_episode_files(src)
    problems: list[str] = []
    episodes: list[EpisodeFile] = []
    for path in files:
        ep, found = inspect_episode(path, mapping)
        problems += found
        if ep is not None:
            episodes.append(ep)
    if problems:
        raise EpisodeImportError(problems, src)

    # Every episode must agree on what the LeRobot features say (one shape per feature).
    first = episodes[0]
    for attr, what in (("state_dim", f"{QPOS_PATH} width D"), ("action_dim", f"{ACTION_PATH} width A")):
        seen: dict[int, list[str]] = {}
        for e in episodes:
            seen.setdefault(getattr(e, attr), []).append(e.path.name)
        if len(seen) > 1:
            problems.append(f"episodes differ in {what}: " + "; ".join(f"{k}: {v[:5]}" for k, v in seen.items()))
    for cam, target in mapping.items():
        seen_hw: dict[tuple[int, int], list[str]] = {}
        for e in episodes:
            seen_hw.setdefault(e.image_shapes[target], []).append(e.path.name)
        if len(seen_hw) > 1:
            problems.append(
                f"episodes have different image sizes (H, W) for camera {cam!r}: "
                + "; ".join(f"{k}: {v[:5]}" for k, v in seen_hw.items())
            )
    labels, label_problems = read_labels(labels_path, episodes)
    problems += label_problems
    if problems:
        raise EpisodeImportError(problems, src)

    cameras = [c for c in DEFAULT_CAMERAS if c in mapping.values()]
    features = demo_features(first.image_shapes[cameras[0]], first.state_dim, first.action_dim, cameras=cameras)
    # demo_features gives every camera one size; recorders may use a different size per camera.
    for c in cameras:
        h, w = first.image_shapes[c]
        features[camera_key(c)]["shape"] = (h, w, 3)
    return ImportPlan(episodes=episodes, labels=labels, camera_map=mapping, features=features)


def iter_demo_episodes(plan: ImportPlan, task: str) -> Iterator[DemoEpisode]:
    """Yield the planned episodes; image frames stay in the HDF5 file and are read one at a time."""
    import h5py

    for ep, success in zip(plan.episodes, plan.labels, strict=True):
        with h5py.File(ep.path, "r", rdcc_nbytes=_CHUNK_CACHE_BYTES) as f:
            # h5py datasets support len(), .shape and [t], which is all the writer needs, so an
            # episode of full-size frames never has to sit in memory at once.
            images = {target: f[f"{IMAGES_GROUP}/{cam}"] for cam, target in plan.camera_map.items()}
            yield DemoEpisode(
                images=images,
                state=np.asarray(f[QPOS_PATH][()], dtype=np.float32),
                action=np.asarray(f[ACTION_PATH][()], dtype=np.float32),
                success=success,
                task=task,
            )


def import_episodes(
    src: str | Path,
    labels_path: str | Path,
    *,
    repo_id: str,
    root: str | Path,
    fps: int,
    task: str,
    camera_map: str | dict[str, str] = DEFAULT_CAMERA_MAP,
    robot_type: str = "ur5",
    overwrite: bool = False,
) -> Path:
    """Validate everything, then write the recordings as a LeRobot v3 demonstration dataset at ``root``."""
    root = Path(root)
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root} already exists; pass --overwrite to replace it")
    if fps <= 0:
        raise EpisodeImportError([f"--fps must be positive, got {fps}"])
    if not task.strip():
        raise EpisodeImportError(["--task must describe the task, e.g. 'open the drawer'"])
    plan = plan_import(src, labels_path, camera_map)
    n_ok = sum(plan.labels)
    log.info(
        "importing %d episodes (%d correct, %d failed, %d frames) from %s into %s",
        len(plan.episodes), n_ok, len(plan.labels) - n_ok, plan.total_frames, src, root,
    )
    return write_demo_dataset(
        iter_demo_episodes(plan, task),
        repo_id=repo_id,
        root=root,
        fps=fps,
        features=plan.features,
        robot_type=robot_type,
        overwrite=overwrite,
        total=len(plan.episodes),
        desc="importing episodes",
    )


def default_root(repo: str) -> tuple[str, Path, str | None]:
    """(repo_id, root, task) for ``--repo``: a recipe's when it names one (by name or repo id), else LeRobot's default."""
    from progressor_lerobot.recipes import find_recipe

    recipe = find_recipe(repo)
    if recipe is not None:
        return recipe.repo_id, recipe.dataset_root(), recipe.task
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return repo, Path(HF_LEROBOT_HOME) / repo, None
