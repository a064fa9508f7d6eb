"""The annotator interface: a frozen reward model that turns one episode's frames into reward columns.

Each annotator is its own module in this package (``progressor.py``, ``r3m.py``, ``vip.py``) that
subclasses :class:`Annotator` and registers itself with :func:`register_annotator`. The command
(``scripts/annotate_rewards.py``) only knows this interface, so adding an annotator means adding a
module here, nothing else.

The life of an annotator in one run::

    annotator = get_annotator("vip").load(checkpoint, device, options, column="reward.vip")
    annotator.prepare(goal_frame)                 # the goal is encoded once per dataset
    for episode in episodes:
        columns = annotator.annotate_episode(batches_of_frames)   # every frame encoded once
    annotator.provenance()                        # what to record next to the columns

:class:`EmbeddingAnnotator` implements the "encode every frame exactly once, then score the
embeddings" part shared by all encoder-based reward models; :class:`GoalDistanceAnnotator` adds the
goal-distance reward that R3M and VIP share.
"""

from __future__ import annotations

import hashlib
import importlib
import pkgutil
from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

REWARD_PREFIX = "reward."
BASELINE_REWARDS = ("difference", "distance")


class AnnotationError(ValueError):
    """Bad input to the annotation command (dataset, camera, goal, checkpoint) or a bad model output."""


@dataclass
class AnnotatorOptions:
    """Reward options of the command; each annotator uses the ones that concern it.

    ``alpha``: Progressor's uncertainty penalty, reward = mu - alpha * entropy.
    ``baseline_reward``: R3M/VIP reward, ``difference`` (S(o_j, g) - S(o_{j-1}, g), r_0 = 0, the
    paper's) or ``distance`` (S(o_j, g) itself), with S(o, g) = -||phi(o) - phi(g)||_2.
    """

    alpha: float = 0.4
    baseline_reward: str = "difference"

    def __post_init__(self) -> None:
        if self.baseline_reward not in BASELINE_REWARDS:
            raise AnnotationError(f"--baseline-reward must be one of {BASELINE_REWARDS}, got {self.baseline_reward!r}")


class Annotator(ABC):
    """A frozen reward model writing per-frame float32 columns.

    Subclasses set ``name`` (the ``--model`` value and the default column ``reward.<name>``) and
    implement :meth:`load`, :meth:`prepare`, :meth:`annotate_episode` and :meth:`provenance`.
    """

    name: ClassVar[str]
    #: Suffixes of extra columns written beside the main one (``reward.progressor.mu`` ...).
    extra_suffixes: ClassVar[tuple[str, ...]] = ()

    def __init__(self, column: str | None = None):
        self.column = column or f"{REWARD_PREFIX}{self.name}"

    @property
    def columns(self) -> list[str]:
        """Every column this annotator writes: the main one first, then ``<column>.<suffix>``."""
        return [self.column, *(f"{self.column}.{s}" for s in self.extra_suffixes)]

    @classmethod
    @abstractmethod
    def load(cls, checkpoint: str | None, device: torch.device, options: AnnotatorOptions,
             column: str | None = None) -> Annotator:
        """Load the frozen model from ``checkpoint``; raise :class:`AnnotationError` for the wrong kind of file."""

    @abstractmethod
    def prepare(self, goal_frame: Tensor) -> None:
        """Remember the dataset's goal, a uint8 frame (3, H, W); called once before any episode."""

    @abstractmethod
    def annotate_episode(self, batches: Iterable[Tensor]) -> dict[str, np.ndarray]:
        """Rewards of one episode from its frames, given in order as uint8 batches (B, 3, H, W).

        Returns ``{column: float32 array (T,)}`` for every name in :attr:`columns`.
        """

    @abstractmethod
    def provenance(self) -> dict:
        """JSON-able record of the model and options (checkpoint and its sha256, alpha, ...)."""


class EmbeddingAnnotator(Annotator):
    """An annotator whose model is a frame encoder plus a cheap function of the embeddings.

    Each frame goes through :meth:`embed` exactly once; the episode's embeddings (small: T x D) are
    kept and :meth:`score` turns them into rewards. The goal embedding is computed once in
    :meth:`prepare`.
    """

    def __init__(self, column: str | None = None, device: torch.device | str = "cpu"):
        super().__init__(column)
        self.device = torch.device(device)
        self.goal_embedding: Tensor | None = None

    @abstractmethod
    def embed(self, frames: Tensor) -> Tensor:
        """Embeddings (B, D) of uint8 frames (B, 3, H, W) already on :attr:`device`."""

    @abstractmethod
    def score(self, embeddings: Tensor) -> dict[str, Tensor]:
        """``{column: (T,)}`` from the episode's embeddings (T, D) and :attr:`goal_embedding`."""

    @torch.inference_mode()
    def prepare(self, goal_frame: Tensor) -> None:
        goal = goal_frame.unsqueeze(0) if goal_frame.ndim == 3 else goal_frame
        self.goal_embedding = self.embed(goal.to(self.device))[0]

    @torch.inference_mode()
    def annotate_episode(self, batches: Iterable[Tensor]) -> dict[str, np.ndarray]:
        if self.goal_embedding is None:
            raise RuntimeError(f"{type(self).__name__}.prepare(goal_frame) must be called before annotate_episode")
        parts = [self.embed(b.to(self.device, non_blocking=True)) for b in batches]
        if not parts:
            raise AnnotationError("an episode with no frames cannot be annotated")
        scores = self.score(torch.cat(parts))
        return {k: v.detach().float().cpu().numpy().astype(np.float32) for k, v in scores.items()}


def goal_similarity(embeddings: Tensor, goal: Tensor) -> Tensor:
    """S(o, g) = -||phi(o) - phi(g)||_2 for each row of ``embeddings`` (T, D); shape (T,)."""
    return -torch.linalg.vector_norm(embeddings - goal.unsqueeze(0), dim=-1)


def goal_distance_reward(embeddings: Tensor, goal: Tensor, mode: str = "difference") -> Tensor:
    """The R3M/VIP reward of an episode: S(o_j, g) - S(o_{j-1}, g) with r_0 = 0, or S itself (``distance``)."""
    s = goal_similarity(embeddings, goal)
    if mode == "distance":
        return s
    if mode != "difference":
        raise AnnotationError(f"baseline reward must be one of {BASELINE_REWARDS}, got {mode!r}")
    return torch.cat([s.new_zeros(1), s[1:] - s[:-1]])


class GoalDistanceAnnotator(EmbeddingAnnotator):
    """R3M- and VIP-style annotators: a frozen encoder ``phi`` and the goal-distance reward.

    Subclasses set ``name`` and ``kind`` (the key of ``models.loading.load_reward_encoder``).
    """

    kind: ClassVar[str]

    def __init__(self, encoder: torch.nn.Module, checkpoint: str, options: AnnotatorOptions,
                 column: str | None = None, device: torch.device | str = "cpu"):
        super().__init__(column, device)
        self.encoder = encoder.to(self.device).eval()
        self.checkpoint = checkpoint
        self.options = options

    @classmethod
    def load(cls, checkpoint: str | None, device: torch.device, options: AnnotatorOptions,
             column: str | None = None) -> GoalDistanceAnnotator:
        if not checkpoint:
            raise AnnotationError(
                f"--model {cls.name} needs --checkpoint: the authors' released model.pt, or a directory written "
                f"by `python scripts/pretrain_baseline.py --method {cls.kind}`")
        from progressor_lerobot.models.loading import load_reward_encoder

        try:
            encoder = load_reward_encoder(cls.kind, checkpoint, device)
        except Exception as err:  # noqa: BLE001 - any load failure means "not a usable checkpoint"
            raise AnnotationError(
                f"--checkpoint {checkpoint} is not a usable {cls.name.upper()} checkpoint: {err}") from err
        return cls(encoder, str(checkpoint), options, column, device)

    def embed(self, frames: Tensor) -> Tensor:
        return self.encoder.embed(frames).float()

    def score(self, embeddings: Tensor) -> dict[str, Tensor]:
        return {self.column: goal_distance_reward(embeddings, self.goal_embedding, self.options.baseline_reward)}

    def provenance(self) -> dict:
        return {
            "annotator": self.name,
            "checkpoint": self.checkpoint,
            "checkpoint_sha256": checkpoint_sha256(self.checkpoint),
            "reward": self.options.baseline_reward,
            "formula": ("S(o_j,g) - S(o_{j-1},g), r_0 = 0" if self.options.baseline_reward == "difference"
                        else "S(o_j,g)") + ", S(o,g) = -||phi(o) - phi(g)||_2",
        }


def checkpoint_sha256(checkpoint: str | Path) -> str | None:
    """sha256 of a checkpoint file, or of a saved directory's files (names and bytes, sorted).

    ``None`` for a hub id that is not a local path (the id and revision identify it instead).
    """
    path = Path(checkpoint)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
    else:
        return None
    digest = hashlib.sha256()
    for f in files:
        if path.is_dir():
            digest.update(str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------

_REGISTRY: dict[str, type[Annotator]] = {}
# Modules of this package that are infrastructure, not annotators.
_NOT_ANNOTATORS = {"base", "frames", "pipeline"}


def register_annotator(cls: type[Annotator]) -> type[Annotator]:
    """Class decorator: make ``cls`` available as ``--model cls.name``."""
    existing = _REGISTRY.get(cls.name)
    if existing is not None and existing is not cls:
        raise ValueError(f"two annotators named {cls.name!r}: {existing.__module__} and {cls.__module__}")
    _REGISTRY[cls.name] = cls
    return cls


def _discover() -> None:
    """Import every annotator module of this package so that it registers itself."""
    package = importlib.import_module(__package__)
    for info in pkgutil.iter_modules(package.__path__):
        if info.name not in _NOT_ANNOTATORS and not info.name.startswith("_"):
            importlib.import_module(f"{__package__}.{info.name}")


def available_annotators() -> list[str]:
    """Names accepted by ``--model``."""
    _discover()
    return sorted(_REGISTRY)


def get_annotator(name: str) -> type[Annotator]:
    """The annotator class registered as ``name``."""
    _discover()
    if name not in _REGISTRY:
        raise AnnotationError(f"unknown annotator {name!r}; available: {sorted(_REGISTRY)}")
    return _REGISTRY[name]
