"""R3M (Nair et al., 2022, "R3M: A Universal Visual Representation for Robot Manipulation") as released.

The released encoder is a torchvision ResNet (50, or 18/34) whose ``fc`` is the identity, so an
embedding is the 2048-d (ResNet50) or 512-d (18/34) pooled feature. The network takes pixels in
[0, 255] at 224x224, divides by 255 and ImageNet-normalises inside. The authors' ``model.pt`` holds
``{'r3m': state_dict}`` saved from ``DataParallel(R3M)``, so keys read ``module.convnet.*``; checkpoints
trained with the language objective also carry ``module.lang_enc.*`` / ``module.lang_rew.*``, which the
authors' own loader drops for visual use, as :meth:`R3M.from_release` does.

:meth:`R3M.embed` applies the authors' example preprocessing to any frame (Resize(256) on the short side,
CenterCrop(224), as tensors with antialiased bilinear resizing rather than through PIL, so values differ
from PIL's by resampling rounding only), then the released ``forward``.

This module also holds :class:`ResNetRewardEncoder`, the part R3M and VIP share (VIP was built on R3M's
code and uses the same preprocessing, key layout and loading rules); :mod:`.vip` subclasses it.
"""

from __future__ import annotations

import dataclasses
import json
from abc import ABCMeta, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Both releases preprocess with Resize(256) + CenterCrop(224): the short side goes to 256/224 of the
# input size, then the centre is cut out.
RESIZE_RATIO = 256 / 224
RESNET_DEPTHS = (18, 34, 50)
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
# How many keys of each kind an error message shows.
_SHOW = 5
# Top-level keys of checkpoint files one may pass by mistake, and what each one means.
KNOWN_TOP_LEVEL_KEYS = {
    "r3m": "an R3M release (load it with R3M.from_release / --model r3m)",
    "vip": "a VIP release (load it with VIP.from_release / --model vip)",
    "model_state_dict": "a Progressor pretraining checkpoint (Progressor.from_official_checkpoint)",
    "state_dict": "a Progressor Meta-World checkpoint (Progressor.from_official_checkpoint)",
    "fc_mu.weight": "a bare Progressor state_dict (Progressor.from_official_checkpoint)",
    "module.fc_mu.weight": "a bare Progressor state_dict (Progressor.from_official_checkpoint)",
}


class BaselineCheckpointError(ValueError):
    """A file or folder is not an R3M / VIP checkpoint of the expected kind."""


def resnet_feature_dim(depth: int) -> int:
    """Width of the pooled ResNet feature: 2048 for ResNet50 (bottleneck blocks), 512 for 18/34."""
    return 2048 if depth == 50 else 512


def build_resnet(depth: int) -> nn.Module:
    """A randomly initialised torchvision ResNet of the given depth (no ImageNet download)."""
    if depth not in RESNET_DEPTHS:
        raise ValueError(f"ResNet depth must be one of {RESNET_DEPTHS}, got {depth}")
    return getattr(torchvision.models, f"resnet{depth}")(weights=None)


def resize_crop(pixels: Tensor, size: int) -> Tensor:
    """Resize(round(size * 256/224)) on the short side, then CenterCrop(size): the releases' preprocessing."""
    h, w = pixels.shape[-2:]
    short = round(size * RESIZE_RATIO)
    scale = short / min(h, w)
    new_hw = (max(short, round(h * scale)), max(short, round(w * scale)))
    x = F.interpolate(pixels, size=new_hw, mode="bilinear", antialias=True, align_corners=False)
    top, left = (new_hw[0] - size) // 2, (new_hw[1] - size) // 2
    return x[..., top:top + size, left:left + size]


def to_pixels(frames: Tensor | np.ndarray) -> Tensor:
    """Frames (N, 3, H, W), uint8 in [0, 255] or float in [0, 1], as float pixels in [0, 255]."""
    x = torch.from_numpy(np.ascontiguousarray(frames)) if isinstance(frames, np.ndarray) else frames
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"expected frames of shape (N, 3, H, W), got {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        return x.float()
    if not x.is_floating_point():
        raise ValueError(f"expected uint8 frames in [0, 255] or float frames in [0, 1], got dtype {x.dtype}")
    return x.float() * 255.0


def describe_keys(expected: Mapping[str, Tensor], found: Mapping[str, Tensor]) -> str:
    """A few missing, unexpected and mis-shaped keys, for error messages."""
    missing = [k for k in expected if k not in found]
    unexpected = [k for k in found if k not in expected]
    shapes = [f"{k}: file {tuple(found[k].shape)} vs model {tuple(v.shape)}"
              for k, v in expected.items() if k in found and tuple(found[k].shape) != tuple(v.shape)]
    parts = []
    for label, items in (("missing", missing), ("unexpected", unexpected), ("wrong shape", shapes)):
        if items:
            more = f" (+{len(items) - _SHOW} more)" if len(items) > _SHOW else ""
            parts.append(f"{len(items)} {label} keys, e.g. {items[:_SHOW]}{more}")
    return "; ".join(parts)


def read_release_state(path: str | Path, release_key: str) -> dict[str, Tensor]:
    """The state_dict under ``release_key`` in an authors' ``model.pt``, without DataParallel's ``module.``.

    A file of another known kind (the other baseline, a Progressor checkpoint) gets an error saying so.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint file at {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means "not a weights-only file"
        raise BaselineCheckpointError(
            f"{path} is not a weights-only torch checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(obj, Mapping):
        raise BaselineCheckpointError(f"{path}: expected a dict with key {release_key!r}, got {type(obj).__name__}")
    if release_key not in obj:
        hint = next((f"; it looks like {what}" for key, what in KNOWN_TOP_LEVEL_KEYS.items() if key in obj), "")
        top = sorted(map(str, obj))[:_SHOW]
        raise BaselineCheckpointError(
            f"{path}: expected the release layout {{{release_key!r}: state_dict}}, found top-level keys {top}{hint}")
    state = obj[release_key]
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise BaselineCheckpointError(f"{path}: {release_key!r} does not hold a state_dict of tensors")
    return {k.removeprefix("module."): v for k, v in state.items()}


def infer_resnet_depth(state: Mapping[str, Tensor], source: str) -> int:
    """ResNet depth of ``convnet.*`` weights: bottleneck blocks mean 50, else 34 or 18 by layer3's length."""
    if "convnet.conv1.weight" not in state:
        raise BaselineCheckpointError(
            f"{source}: no 'convnet.conv1.weight', so these are not R3M/VIP ResNet weights "
            f"(first keys: {list(state)[:_SHOW]})")
    if "convnet.layer1.0.conv3.weight" in state:
        return 50
    layer3 = {k.split(".")[2] for k in state if k.startswith("convnet.layer3.")}
    return 34 if len(layer3) == 6 else 18


class ResNetRewardEncoder(nn.Module, metaclass=ABCMeta):
    """A released-style ResNet image encoder: what R3M and VIP have in common.

    ``forward`` keeps the releases' semantics (float pixels in [0, 255]); :meth:`embed` is the entry point
    for everything else and accepts uint8 (N, 3, H, W) in [0, 255] or float (N, 3, H, W) in [0, 1] of any
    size, preprocessed as the releases' own pipelines did.
    """

    model_type: ClassVar[str]
    release_key: ClassVar[str]
    config_class: ClassVar[type]
    # VIP's released forward always applies Resize(256) + CenterCrop(224), even to 224x224 input; R3M's
    # expects inputs already at 224 and leaves that to the caller (its README's transform).
    crop_in_forward: ClassVar[bool] = False

    def __init__(self, config: Any):
        super().__init__()
        self.config = config
        self.convnet = build_resnet(config.depth)
        self.convnet.fc = self._make_fc()
        # Non-persistent: the releases' state_dicts have no normalisation buffers.
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255, persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255, persistent=False)

    @abstractmethod
    def _make_fc(self) -> nn.Module:
        """The head that replaces torchvision's ``fc`` (Identity for R3M, the projection for VIP)."""

    @property
    @abstractmethod
    def embedding_dim(self) -> int:
        """Width of :meth:`embed`'s output."""

    @property
    def image_size(self) -> int:
        return self.config.image_size

    def forward(self, pixels: Tensor) -> Tensor:
        """Embeddings (N, D) of float pixels (N, 3, S, S) in [0, 255], S = ``config.image_size`` (224 released)."""
        if self.crop_in_forward:
            pixels = resize_crop(pixels, self.image_size)
        # (x / 255 - mean) / std, with mean and std kept pre-multiplied by 255.
        return self.convnet((pixels - self.pixel_mean) / self.pixel_std)

    def preprocess(self, frames: Tensor | np.ndarray) -> Tensor:
        """Frames as :meth:`embed` accepts them -> the float [0, 255] input of :meth:`forward`, on the model's device."""
        pixels = to_pixels(frames).to(self.pixel_mean.device)
        return pixels if self.crop_in_forward else resize_crop(pixels, self.image_size)

    def embed(self, frames: Tensor | np.ndarray, batch_size: int | None = None) -> Tensor:
        """Embeddings (N, D) of frames (N, 3, H, W): uint8 in [0, 255] or float in [0, 1], any H, W.

        ``batch_size`` bounds how many frames go through the network at once (all at once if None).
        """
        n = frames.shape[0]
        step = batch_size or max(n, 1)
        chunks = [self(self.preprocess(frames[i:i + step])) for i in range(0, n, step)]
        return torch.cat(chunks) if chunks else torch.empty(0, self.embedding_dim, device=self.pixel_mean.device)

    # ---- this project's format -------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` (with ``model_type``) and ``model.safetensors`` into ``directory``."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        config = {"model_type": self.model_type, **dataclasses.asdict(self.config)}
        (directory / CONFIG_NAME).write_text(json.dumps(config, indent=2) + "\n")
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(directory / WEIGHTS_NAME), metadata={"model_type": self.model_type})
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path, device: str | torch.device = "cpu"):
        """Load a folder written by :meth:`save_pretrained`, strictly; eval mode."""
        directory = Path(directory)
        config_path, weights_path = directory / CONFIG_NAME, directory / WEIGHTS_NAME
        if not config_path.is_file() or not weights_path.is_file():
            present = sorted(p.name for p in directory.iterdir()) if directory.is_dir() else "nothing (no such folder)"
            raise BaselineCheckpointError(
                f"{directory}: expected {CONFIG_NAME} and {WEIGHTS_NAME} of a saved {cls.__name__}, found {present}")
        raw = json.loads(config_path.read_text())
        found_type = raw.get("model_type") if isinstance(raw, dict) else None
        if found_type != cls.model_type:
            what = f"model_type {found_type!r}" if found_type else f"no model_type (keys {sorted(raw)[:_SHOW]})"
            if isinstance(raw, dict) and "variant" in raw:
                what += "; it looks like a saved Progressor model"
            raise BaselineCheckpointError(
                f"{config_path}: expected model_type {cls.model_type!r} ({cls.__name__}), found {what}")
        known = {f.name for f in dataclasses.fields(cls.config_class)}
        model = cls(cls.config_class(**{k: v for k, v in raw.items() if k in known}))
        model._load_strict(load_file(str(weights_path)), source=str(weights_path))
        return model.to(device).eval()

    # ---- the authors' release ----------------------------------------------------------------------
    @classmethod
    @abstractmethod
    def config_from_release_state(cls, state: Mapping[str, Tensor], source: str) -> Any:
        """The config (depth, widths) that the released ``state`` was trained with."""

    @classmethod
    def clean_release_state(cls, state: dict[str, Tensor]) -> dict[str, Tensor]:
        """Drop entries the visual encoder has no use for (R3M: its language head)."""
        return state

    @classmethod
    def from_release(cls, path: str | Path, image_size: int = 224, device: str | torch.device = "cpu"):
        """Load the authors' ``model.pt`` (``weights_only=True``), inferring the architecture; strict; eval mode."""
        state = cls.clean_release_state(read_release_state(path, cls.release_key))
        config = dataclasses.replace(cls.config_from_release_state(state, str(path)), image_size=image_size)
        model = cls(config)
        model._load_strict(state, source=str(path))
        return model.to(device).eval()

    def _load_strict(self, state: Mapping[str, Tensor], source: str) -> None:
        problems = describe_keys(self.state_dict(), state)
        if problems:
            raise BaselineCheckpointError(f"{source} does not match {type(self).__name__}({self.config}): {problems}")
        self.load_state_dict(state, strict=True)


@dataclass
class R3MConfig:
    """R3M's encoder. The authors released ResNet18, 34 and 50 (50 is the one papers compare with)."""

    depth: int = 50
    image_size: int = 224

    def __post_init__(self) -> None:
        if self.depth not in RESNET_DEPTHS:
            raise ValueError(f"R3M depth must be one of {RESNET_DEPTHS}, got {self.depth}")
        if self.image_size < 16:
            raise ValueError(f"image_size must be at least 16 pixels, got {self.image_size}")


class R3M(ResNetRewardEncoder):
    """R3M's visual encoder: ResNet with ``fc`` = identity (2048-d for ResNet50, 512-d for 18/34)."""

    model_type = "r3m"
    release_key = "r3m"
    config_class = R3MConfig
    crop_in_forward = False

    def __init__(self, depth: int | R3MConfig = 50, image_size: int = 224):
        super().__init__(depth if isinstance(depth, R3MConfig) else R3MConfig(depth=depth, image_size=image_size))

    def _make_fc(self) -> nn.Module:
        return nn.Identity()

    @property
    def embedding_dim(self) -> int:
        return resnet_feature_dim(self.config.depth)

    @classmethod
    def clean_release_state(cls, state: dict[str, Tensor]) -> dict[str, Tensor]:
        # The language encoder and language reward head serve only R3M's training objective.
        return {k: v for k, v in state.items() if "lang_enc" not in k and "lang_rew" not in k}

    @classmethod
    def config_from_release_state(cls, state: Mapping[str, Tensor], source: str) -> R3MConfig:
        depth = infer_resnet_depth(state, source)
        if "convnet.fc.weight" in state:
            raise BaselineCheckpointError(
                f"{source}: has a 'convnet.fc' projection {tuple(state['convnet.fc.weight'].shape)}, but R3M's fc "
                "is the identity; this looks like VIP weights (use VIP.from_release / --model vip)")
        return R3MConfig(depth=depth)


__all__ = [
    "BaselineCheckpointError",
    "R3M",
    "R3MConfig",
    "ResNetRewardEncoder",
    "RESNET_DEPTHS",
    "build_resnet",
    "infer_resnet_depth",
    "resnet_feature_dim",
    "read_release_state",
    "resize_crop",
    "to_pixels",
]
