"""What an evaluation must match, read from a trained policy checkpoint (``.../pretrained_model``).

``lerobot-train`` writes ``config.json`` (the policy config, with the input features it was built
for) and ``train_config.json`` (the whole training config, including the dataset) next to the
weights. From them we learn the camera image size the policy saw and the training dataset's
episode length, so that the evaluation env renders and runs exactly like the data.
Only JSON is read: nothing is unpickled.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

CAMERA_PREFIX = "observation.images."
REQUIRED_FILES = ("config.json", "model.safetensors")


@dataclass(frozen=True)
class CheckpointSpec:
    """Shapes and data facts of a checkpoint (``None`` where the checkpoint does not say)."""

    path: Path
    policy_type: str
    # Camera key -> (C, H, W) as the policy config declares it.
    image_shapes: dict[str, tuple[int, ...]]
    state_dim: int | None
    action_dim: int | None
    chunk_size: int | None
    n_action_steps: int | None
    dataset_repo_id: str | None
    dataset_root: Path | None
    # The training dataset's episode length, when all its episodes have the same length.
    episode_length: int | None

    @property
    def image_size(self) -> int | None:
        """The square image size of the cameras, if all cameras share one (else ``None``)."""
        sizes = {shape[1:] for shape in self.image_shapes.values() if len(shape) == 3}
        if len(sizes) == 1:
            h, w = sizes.pop()
            if h == w:
                return int(h)
        return None


def check_checkpoint_dir(path: str | Path) -> Path:
    """``path`` as a checkpoint folder; a clear error says which files are expected and what exists."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(
            f"policy checkpoint {str(path)!r} is not a folder; expected a `pretrained_model` folder "
            f"written by lerobot-train (with {', '.join(REQUIRED_FILES)})"
        )
    missing = [f for f in REQUIRED_FILES if not (path / f).is_file()]
    if missing:
        found = sorted(p.name for p in path.iterdir())
        hint = ""
        if (path / "pretrained_model").is_dir():
            hint = f"; did you mean {str(path / 'pretrained_model')!r}?"
        raise FileNotFoundError(
            f"policy checkpoint {str(path)!r} lacks {missing} (expected {list(REQUIRED_FILES)}, found {found}){hint}"
        )
    return path


def dataset_episode_length(root: str | Path) -> int | None:
    """The common length of the episodes of the LeRobot v3 dataset at ``root`` (``None`` if they differ)."""
    root = Path(root)
    lengths: list[int] = []
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if files:
        import pyarrow.parquet as pq

        for f in files:
            lengths.extend(int(x) for x in pq.read_table(f, columns=["length"]).column("length").to_pylist())
    else:
        info_file = root / "meta" / "info.json"
        if not info_file.is_file():
            return None
        info = json.loads(info_file.read_text())
        n_ep, n_fr = int(info.get("total_episodes", 0)), int(info.get("total_frames", 0))
        if n_ep and n_fr % n_ep == 0:
            return n_fr // n_ep
        return None
    if not lengths:
        return None
    if len(set(lengths)) != 1:
        log.warning("dataset %s has episodes of different lengths %s", root, sorted(set(lengths)))
        return None
    return lengths[0]


def _dataset_root(root: str | None, repo_id: str | None) -> Path | None:
    """The training dataset's folder: ``--dataset.root`` as given, else LeRobot's cache for the repo id."""
    if root:
        candidate = Path(root).expanduser()
    elif repo_id:
        from lerobot.utils.constants import HF_LEROBOT_HOME

        candidate = Path(HF_LEROBOT_HOME) / repo_id
    else:
        return None
    if not (candidate / "meta" / "info.json").is_file():
        log.info("training dataset folder %s not found; its episode length is unknown", candidate)
        return None
    return candidate.resolve()


def read_checkpoint(path: str | Path) -> CheckpointSpec:
    """Read :class:`CheckpointSpec` from a ``pretrained_model`` folder written by ``lerobot-train``."""
    path = check_checkpoint_dir(path)
    cfg = json.loads((path / "config.json").read_text())
    inputs = cfg.get("input_features") or {}
    outputs = cfg.get("output_features") or {}
    image_shapes = {
        k: tuple(int(x) for x in v["shape"]) for k, v in inputs.items() if k.startswith(CAMERA_PREFIX)
    }
    state = inputs.get("observation.state")
    action = outputs.get("action")

    repo_id = root = episode_length = None
    train_file = path / "train_config.json"
    if train_file.is_file():
        dataset = json.loads(train_file.read_text()).get("dataset") or {}
        repo_id = dataset.get("repo_id")
        root = _dataset_root(dataset.get("root"), repo_id)
        if root is not None:
            episode_length = dataset_episode_length(root)
    return CheckpointSpec(
        path=path,
        policy_type=str(cfg.get("type", "?")),
        image_shapes=image_shapes,
        state_dim=int(state["shape"][0]) if state else None,
        action_dim=int(action["shape"][0]) if action else None,
        chunk_size=cfg.get("chunk_size"),
        n_action_steps=cfg.get("n_action_steps"),
        dataset_repo_id=repo_id,
        dataset_root=root,
        episode_length=episode_length,
    )
