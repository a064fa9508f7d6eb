"""Training checkpoints: model (safetensors + config.json), optimizer state and step, written atomically.

Layout under ``OUTPUT_DIR/checkpoints/step_00001000/``:

- ``config.json`` + ``model.safetensors``: the model, loadable with ``Progressor.from_pretrained``;
- ``optimizer.pt``: the optimizer's state_dict (tensors and numbers only: loads with ``weights_only=True``);
- ``training_state.json``: the step and the training configuration.

``OUTPUT_DIR/checkpoints/latest`` names the newest complete one.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

CHECKPOINTS = "checkpoints"
LATEST = "latest"
OPTIMIZER_FILE = "optimizer.pt"
STATE_FILE = "training_state.json"


@dataclass
class TrainingState:
    step: int
    config: dict[str, Any]


def checkpoint_root(output_dir: str | Path) -> Path:
    return Path(output_dir) / CHECKPOINTS


def save_checkpoint(output_dir: str | Path, model, optimizer: torch.optim.Optimizer, step: int,
                    config: dict[str, Any]) -> Path:
    """Write checkpoint ``step`` (via a temporary folder, so a crash never leaves a half checkpoint)."""
    root = checkpoint_root(output_dir)
    final = root / f"step_{step:08d}"
    tmp = root / f".tmp_step_{step:08d}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    model.save_pretrained(tmp)
    torch.save(optimizer.state_dict(), tmp / OPTIMIZER_FILE)
    (tmp / STATE_FILE).write_text(json.dumps({"step": step, "config": config}, indent=2, default=str))
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    (root / LATEST).write_text(final.name + "\n")
    return final


def latest_checkpoint(output_dir: str | Path) -> Path | None:
    """The newest complete checkpoint folder, or None."""
    root = checkpoint_root(output_dir)
    marker = root / LATEST
    if marker.is_file():
        path = root / marker.read_text().strip()
        if (path / STATE_FILE).is_file():
            return path
    done = sorted(p for p in root.glob("step_*") if (p / STATE_FILE).is_file()) if root.is_dir() else []
    return done[-1] if done else None


def load_checkpoint(path: str | Path, model, optimizer: torch.optim.Optimizer | None = None) -> TrainingState:
    """Load weights (strictly) and optimizer state into the given objects; return the step and config."""
    from safetensors.torch import load_model

    path = Path(path)
    state_file = path / STATE_FILE
    if not state_file.is_file():
        raise FileNotFoundError(f"{path} is not a training checkpoint: no {STATE_FILE}")
    meta = json.loads(state_file.read_text())
    weights = path / "model.safetensors"
    check_weights_fit(model, weights, hint=f"it was trained with the network {meta.get('config', {}).get('model')}; "
                                          "resume with the same --model / --config flags as that run")
    load_model(model, str(weights), strict=True)
    if optimizer is not None:
        optimizer.load_state_dict(torch.load(path / OPTIMIZER_FILE, map_location="cpu", weights_only=True))
    return TrainingState(step=int(meta["step"]), config=meta.get("config", {}))


def check_weights_fit(model, weights: Path, hint: str = "") -> None:
    """Raise a ValueError naming a few missing / unexpected / mis-shaped keys if ``weights`` do not fit ``model``."""
    from safetensors import safe_open

    from progressor_lerobot.models.progressor import CheckpointError, check_state_dict_keys

    if not weights.is_file():
        raise FileNotFoundError(f"{weights.parent} is not a complete checkpoint: no {weights.name}")
    with safe_open(str(weights), framework="pt") as f:
        state = {k: torch.empty(f.get_slice(k).get_shape(), device="meta") for k in f.keys()}
    try:
        check_state_dict_keys(model, state, source=str(weights))
    except CheckpointError as err:
        raise CheckpointError(f"{err}\n{hint}" if hint else str(err)) from None


def check_output_dir(output_dir: str | Path, resume: bool) -> Path | None:
    """The checkpoint to resume from (None for a fresh run); refuses to mix a new run into an old one."""
    existing = latest_checkpoint(output_dir)
    if existing is not None and not resume:
        raise FileExistsError(f"{output_dir} already has checkpoints (latest {existing.name}); pass --resume to "
                              "continue that run, or choose another --output-dir")
    if resume and existing is None:
        raise FileNotFoundError(f"--resume: no checkpoint under {checkpoint_root(output_dir)}")
    return existing
