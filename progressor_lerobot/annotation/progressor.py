"""The Progressor annotator: reward(o_0, o_j, o_goal) = mu - alpha * entropy for every frame j.

The encoder runs once per frame; the initial embedding is the episode's first frame's, the goal
embedding is computed once per dataset, and only the small head sees the triplets. This equals
``Progressor.reward(o_0, o_j, o_goal)`` frame by frame (the model is in eval mode, so BatchNorm
does not depend on the batch). Writes ``<column>`` (the reward), ``<column>.mu`` and
``<column>.sigma``.
"""

from __future__ import annotations

import logging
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

log = logging.getLogger(__name__)

#: Where ``--checkpoint`` is looked for when omitted: ``$PROGRESSOR_CHECKPOINT``, then these, then the
#: newest Progressor trained by the main job (``scripts/benchmark.py`` / ``make demo``, see BENCHMARK_GLOBS).
DEFAULT_CHECKPOINTS = ("outputs/progressor/model", "runs/progressor/model")
#: ``scripts/benchmark.py`` writes <run dir>/<task>/reward_models/progressor/model, the run dir being
#: runs/<name> (``make demo``: runs/smoke) or results/<name> for --scale cpu / paper.
BENCHMARK_GLOBS = tuple(f"{top}/*/*/reward_models/progressor/model" for top in ("runs", "results"))
# Inside an output folder of scripts/pretrain_progressor.py, the final model's folder.
FINAL_MODEL_DIR = "model"
OFFICIAL_SUFFIXES = (".pth", ".pt")
HOW_TO_MAKE_ONE = (
    "make one with `python scripts/pretrain_progressor.py --config small --corpus lerobot:<recipe or dataset folder> "
    "--episodes success --output-dir outputs/progressor` (writes outputs/progressor/model), or with `make demo` "
    "(= `python scripts/benchmark.py --tasks drawer-open --scale smoke`, writes "
    "runs/smoke/drawer_open/reward_models/progressor/model); or pass --checkpoint an official release .pth")


def _is_model_dir(path: Path) -> bool:
    return (path / "config.json").is_file()


def benchmark_checkpoints(project_root: Path = PROJECT_ROOT) -> list[Path]:
    """Progressor models saved by the main job (``scripts/benchmark.py``), newest first."""
    found = {p for pattern in BENCHMARK_GLOBS for p in Path(project_root).glob(pattern) if _is_model_dir(p)}
    return sorted(found, key=lambda p: (p / "config.json").stat().st_mtime, reverse=True)


def default_checkpoint(project_root: Path = PROJECT_ROOT) -> str:
    """The checkpoint used without ``--checkpoint``; a clear error naming where it looked otherwise.

    Order: ``$PROGRESSOR_CHECKPOINT``, ``outputs/progressor/model``, ``runs/progressor/model``, then
    the newest ``runs|results/*/*/reward_models/progressor/model`` written by the main job.
    """
    env = os.environ.get("PROGRESSOR_CHECKPOINT")
    if env:
        return env  # a file, a folder or a hub id: load_progressor says what is wrong with it
    project_root = Path(project_root)
    for c in DEFAULT_CHECKPOINTS:
        if _is_model_dir(project_root / c):
            return str(project_root / c)
    trained = benchmark_checkpoints(project_root)
    if trained:
        return str(trained[0])
    looked = ", ".join((*DEFAULT_CHECKPOINTS, *BENCHMARK_GLOBS))
    raise AnnotationError(
        "--model progressor needs a checkpoint: none was given (--checkpoint), $PROGRESSOR_CHECKPOINT is unset, "
        f"and there is no trained model at {looked} (under {project_root}). " + HOW_TO_MAKE_ONE[0].upper() + HOW_TO_MAKE_ONE[1:])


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
        if not checkpoint:
            checkpoint = default_checkpoint()
            log.info("no --checkpoint given: using %s (see --help for the search order)", checkpoint)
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
