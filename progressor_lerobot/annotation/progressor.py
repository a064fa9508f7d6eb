"""The Progressor annotator: reward(o_0, o_j, o_goal) = mu - alpha * entropy for every frame j.

The encoder runs once per frame; the initial embedding is the episode's first frame's, the goal
embedding is computed once per dataset, and only the small head sees the triplets. This equals
``Progressor.reward(o_0, o_j, o_goal)`` frame by frame (the model is in eval mode, so BatchNorm
does not depend on the batch). Writes ``<column>`` (the reward), ``<column>.mu`` and
``<column>.sigma``.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor

from progressor_lerobot.annotation.base import (
    AnnotationError,
    AnnotatorOptions,
    EmbeddingAnnotator,
    checkpoint_sha256,
    register_annotator,
)
from progressor_lerobot.paths import PROJECT_ROOT

#: Where ``--checkpoint`` is looked for when omitted: ``$PROGRESSOR_CHECKPOINT``, then these.
DEFAULT_CHECKPOINTS = (
    PROJECT_ROOT / "outputs" / "progressor" / "model",
    PROJECT_ROOT / "runs" / "progressor" / "model",
)
# Inside an output folder of scripts/pretrain_progressor.py, the final model's folder.
FINAL_MODEL_DIR = "model"
OFFICIAL_SUFFIXES = (".pth", ".pt")


def default_checkpoint() -> str:
    """The checkpoint used without ``--checkpoint``; a clear error naming where it looked otherwise."""
    env = os.environ.get("PROGRESSOR_CHECKPOINT")
    candidates = ([Path(env)] if env else []) + list(DEFAULT_CHECKPOINTS)
    for c in candidates:
        if c.exists():
            return str(c)
    raise AnnotationError(
        "--model progressor needs --checkpoint (an official .pth, or a directory / hub id saved by this project); "
        "none given and none found at " + ", ".join(str(c) for c in candidates)
        + " (set $PROGRESSOR_CHECKPOINT to choose a default)")


def load_progressor(checkpoint: str, device: torch.device):
    """An official release ``.pth`` (file) or a ``save_pretrained`` directory / hub id, in eval mode."""
    from progressor_lerobot.models.progressor import Progressor

    path = Path(checkpoint)
    try:
        if path.is_file():
            if path.suffix not in OFFICIAL_SUFFIXES:
                raise ValueError(f"expected an official release file ({'/'.join(OFFICIAL_SUFFIXES)}) "
                                 f"or a directory with config.json + model.safetensors, got the file {path.name!r}")
            model = Progressor.from_official_checkpoint(path)
        else:
            source = str(checkpoint)
            if path.is_dir():
                source = str(_pretrained_dir(path))
            model = Progressor.from_pretrained(source)
    except Exception as err:  # noqa: BLE001 - any load failure means "not a usable checkpoint"
        raise AnnotationError(f"--checkpoint {checkpoint} is not a Progressor checkpoint: {err}") from err
    return model.to(device).eval()


def _pretrained_dir(path: Path) -> Path:
    """A ``save_pretrained`` folder, or the final / latest model inside a pretraining output folder."""
    from progressor_lerobot.training.checkpoint import latest_checkpoint

    for candidate in (path, path / FINAL_MODEL_DIR, latest_checkpoint(path)):
        if candidate is not None and (candidate / "config.json").is_file():
            return candidate
    found = sorted(p.name for p in path.iterdir())[:8]
    raise ValueError(f"directory has no config.json (a Progressor saved by this project has config.json and "
                     f"model.safetensors, or an output folder of pretrain_progressor.py has model/); it holds {found}")


@register_annotator
class ProgressorAnnotator(EmbeddingAnnotator):
    name = "progressor"
    extra_suffixes = ("mu", "sigma")

    def __init__(self, model: torch.nn.Module, checkpoint: str, options: AnnotatorOptions,
                 column: str | None = None, device: torch.device | str = "cpu"):
        super().__init__(column, device)
        self.model = model.to(self.device).eval()
        self.checkpoint = checkpoint
        self.alpha = float(options.alpha)

    @classmethod
    def load(cls, checkpoint: str | None, device: torch.device, options: AnnotatorOptions,
             column: str | None = None) -> ProgressorAnnotator:
        checkpoint = checkpoint or default_checkpoint()
        return cls(load_progressor(checkpoint, device), str(checkpoint), options, column, device)

    def embed(self, frames: Tensor) -> Tensor:
        from progressor_lerobot.models.progressor import preprocess_frames

        return self.model.embed(preprocess_frames(frames, self.model.config.image_size))

    def score(self, embeddings: Tensor) -> dict[str, Tensor]:
        from progressor_lerobot.models.progressor import reward_from_normal

        n = len(embeddings)
        e_0 = embeddings[:1].expand(n, -1)
        e_g = self.goal_embedding.unsqueeze(0).expand(n, -1)
        try:
            dist = self.model.head(e_0, embeddings, e_g)
        except ValueError as err:
            # torch.distributions validates its parameters: a NaN mu or sigma surfaces here.
            if torch.isfinite(embeddings).all() and "invalid values" not in str(err):
                raise
            first_line = str(err).splitlines()[0]
            raise AnnotationError(f"the Progressor model produced non-finite values (NaN/inf) for this episode; "
                                  f"nothing was written (is the checkpoint corrupt?): {first_line}") from err
        mu, sigma = self.columns[1:]
        return {self.column: reward_from_normal(dist, self.alpha), mu: dist.mean, sigma: dist.stddev}

    def provenance(self) -> dict:
        config = self.model.config
        return {
            "annotator": self.name,
            "checkpoint": self.checkpoint,
            "checkpoint_sha256": checkpoint_sha256(self.checkpoint),
            "variant": getattr(config, "name", None),
            "image_size": getattr(config, "image_size", None),
            "alpha": self.alpha,
            "formula": "mu - alpha * entropy(Normal(mu, sigma)) of model(o_0, o_j, o_goal)",
        }
