"""One entry point to load an R3M or VIP reward encoder from whatever checkpoint a user has.

Accepted: the authors' released ``model.pt`` (``{'r3m': ...}`` / ``{'vip': ...}``), a folder written by
``save_pretrained`` (``config.json`` + ``model.safetensors``; every checkpoint folder of
``scripts/pretrain_baseline.py`` is one), that folder's ``model.safetensors``, or a training output
folder (its final ``model/``, else its latest checkpoint).
"""

from __future__ import annotations

from pathlib import Path

import torch

from progressor_lerobot.models.r3m import CONFIG_NAME, R3M, WEIGHTS_NAME, BaselineCheckpointError, ResNetRewardEncoder
from progressor_lerobot.models.vip import VIP
from progressor_lerobot.training.checkpoint import latest_checkpoint

ENCODERS: dict[str, type[ResNetRewardEncoder]] = {"r3m": R3M, "vip": VIP}
# Where a training run (scripts/pretrain_baseline.py) leaves its final encoder.
FINAL_MODEL_DIR = "model"


def resolve_pretrained_dir(directory: Path) -> Path | None:
    """The folder holding ``config.json`` + ``model.safetensors`` for ``directory``, or None."""
    for candidate in (directory, directory / FINAL_MODEL_DIR, latest_checkpoint(directory)):
        if candidate is not None and (candidate / CONFIG_NAME).is_file():
            return candidate
    return None


def load_reward_encoder(kind: str, checkpoint: str | Path, device: str | torch.device = "cpu",
                        image_size: int = 224) -> ResNetRewardEncoder:
    """An R3M or VIP encoder in eval mode on ``device``, with ``.embed(frames) -> (N, D)``.

    ``kind`` is "r3m" or "vip". ``image_size`` applies to released ``model.pt`` files only (they were
    trained at 224); a saved folder keeps the size it was trained at. A file or folder of the wrong kind
    raises a ValueError (:class:`BaselineCheckpointError`) that says what was expected and what was found.
    """
    if kind not in ENCODERS:
        raise ValueError(f"unknown reward encoder kind {kind!r}; expected one of {sorted(ENCODERS)}")
    cls = ENCODERS[kind]
    path = Path(checkpoint)
    if not path.exists():
        raise FileNotFoundError(f"no {kind} checkpoint at {path}")
    if path.is_dir():
        directory = resolve_pretrained_dir(path)
        if directory is None:
            present = sorted(p.name for p in path.iterdir())[:10]
            raise BaselineCheckpointError(
                f"{path}: expected a folder with {CONFIG_NAME} + {WEIGHTS_NAME} (or a training output folder with "
                f"{FINAL_MODEL_DIR}/ or checkpoints/), or a released model.pt file; found {present}")
        return cls.from_pretrained(directory, device=device)
    if path.suffix == ".safetensors":
        return cls.from_pretrained(path.parent, device=device)
    return cls.from_release(path, image_size=image_size, device=device)


__all__ = ["ENCODERS", "load_reward_encoder", "resolve_pretrained_dir"]
