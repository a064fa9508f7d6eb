"""The PROGRESSOR reward model, computing exactly what the authors' released networks compute.

A shared image encoder embeds the initial, current and goal frames; each embedding is L2-normalised,
the three are concatenated as (initial, current, goal), scaled by 16 and fed to a trunk of two
residual MLP blocks with two scalar heads: the mean ``mu`` of the predicted progress and a raw value
``s`` giving ``sigma = softplus(0.693 * s) / 0.693``. The output is ``Normal(mu, sigma)``.

Two released variants exist (``epic``: ResNet34 at 224 px; ``metaworld``: ResNet18 with a 3x3
stride-1 stem at 84 px). Attribute names reproduce the release's state_dict keys (``model.*``,
``proj.0.*``, ``proj.1.*``, ``fc_mu``, ``fc_log_var``) so its ``.pth`` files load strictly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from huggingface_hub import PyTorchModelHubMixin
from torch import Tensor, nn
from torch.distributions import Normal

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# The release's sigma parameterisation: softplus(beta * s) / beta with beta = 0.693 (~ln 2), so s = 0 gives sigma ~1.
SIGMA_BETA = 0.693
# Keeps Normal() valid if softplus underflows; far below any sigma the model can usefully predict.
MIN_SIGMA = 1e-6
OFFICIAL_VARIANTS = ("epic", "metaworld")


@dataclass
class ProgressorConfig:
    """Architecture of a Progressor network.

    ``backbone`` is ``resnet34`` / ``resnet18`` (torchvision, no pretrained weights) or ``convnet``,
    a small CNN for CPU tests. ``small_stem`` replaces the ResNet's 7x7 stride-2 stem with a 3x3
    stride-1 convolution, as the Meta-World release did for 84 px inputs.
    """

    name: str = "epic"
    backbone: str = "resnet34"
    small_stem: bool = False
    image_size: int = 224
    embed_dim: int = 128
    fc_hidden: int = 512
    trunk_dims: tuple[int, ...] = (2048, 256)
    embed_scale: float = 16.0
    # The release's state_dict cannot say whether the Meta-World network kept the ResNet max-pool (it has no
    # weights); the description keeps it. Set False if a release's rewards show otherwise.
    stem_maxpool: bool = True
    convnet_channels: tuple[int, ...] = (16, 32, 64, 64)

    def __post_init__(self) -> None:
        # JSON round trips turn tuples into lists.
        self.trunk_dims = tuple(int(d) for d in self.trunk_dims)
        self.convnet_channels = tuple(int(c) for c in self.convnet_channels)
        if self.backbone not in ("resnet34", "resnet18", "convnet"):
            raise ValueError(f"backbone must be 'resnet34', 'resnet18' or 'convnet', got {self.backbone!r}")
        if len(self.trunk_dims) < 1:
            raise ValueError("trunk_dims needs at least one block")

    @classmethod
    def epic(cls) -> ProgressorConfig:
        """The EPIC-KITCHENS release: ResNet34, 224 px, trunk 384 -> 2048 -> 256."""
        return cls(name="epic", backbone="resnet34", image_size=224, trunk_dims=(2048, 256))

    @classmethod
    def metaworld(cls) -> ProgressorConfig:
        """The Meta-World release: ResNet18 with a 3x3 stride-1 stem, 84 px, trunk 384 -> 512 -> 256."""
        return cls(name="metaworld", backbone="resnet18", small_stem=True, image_size=84, trunk_dims=(512, 256))

    @classmethod
    def small(cls) -> ProgressorConfig:
        """A ResNet18 at 64 px for CPU pretraining runs that should still transfer to real images."""
        return cls(name="small", backbone="resnet18", small_stem=False, image_size=64, trunk_dims=(512, 256))

    @classmethod
    def tiny(cls) -> ProgressorConfig:
        """A few-hundred-kB network at 32 px for unit tests on the CPU."""
        return cls(name="tiny", backbone="convnet", image_size=32, fc_hidden=128, trunk_dims=(256, 64))

    @classmethod
    def from_name(cls, name: str) -> ProgressorConfig:
        presets = {"epic": cls.epic, "metaworld": cls.metaworld, "small": cls.small, "tiny": cls.tiny}
        if name not in presets:
            raise ValueError(f"unknown Progressor variant {name!r}; expected one of {sorted(presets)}")
        return presets[name]()


class ResidualBlock(nn.Module):
    """``fc2(LayerNorm(ReLU(fc1(x)))) + skip(x)``, the release's trunk block."""

    def __init__(self, in_dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden)
        self.norm = nn.LayerNorm(hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.skip = nn.Linear(in_dim, hidden) if in_dim != hidden else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.norm(F.relu(self.fc1(x)))) + self.skip(x)


class SmallConvNet(nn.Module):
    """A small strided CNN with a ResNet-like ``fc`` slot, for fast CPU tests (not a released variant)."""

    def __init__(self, channels: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            c_in = c
        self.features = nn.Sequential(*layers)
        self.out_dim = c_in
        self.fc: nn.Module = nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.fc(torch.flatten(F.adaptive_avg_pool2d(self.features(x), 1), 1))


def build_encoder(config: ProgressorConfig) -> nn.Module:
    """The frame encoder: a backbone whose final ``fc`` is Linear(F, hidden) -> ReLU -> Linear(hidden, embed_dim)."""
    if config.backbone == "convnet":
        net: nn.Module = SmallConvNet(config.convnet_channels)
        feat_dim = net.out_dim
    else:
        builder = torchvision.models.resnet34 if config.backbone == "resnet34" else torchvision.models.resnet18
        # Trained from scratch in the release: no ImageNet weights (and no download).
        net = builder(weights=None)
        if config.small_stem:
            net.conv1 = nn.Conv2d(3, 64, kernel_size=3, stride=1, padding=1, bias=False)
        if not config.stem_maxpool:
            net.maxpool = nn.Identity()
        feat_dim = net.fc.in_features
    net.fc = nn.Sequential(nn.Linear(feat_dim, config.fc_hidden), nn.ReLU(inplace=True),
                           nn.Linear(config.fc_hidden, config.embed_dim))
    return net


def _resolve_config(variant: str | ProgressorConfig | Mapping[str, Any]) -> ProgressorConfig:
    if isinstance(variant, ProgressorConfig):
        return variant
    if isinstance(variant, str):
        return ProgressorConfig.from_name(variant)
    if isinstance(variant, Mapping):
        # config.json written by save_pretrained stores the full dataclass as a dict.
        known = {f.name for f in dataclasses.fields(ProgressorConfig)}
        return ProgressorConfig(**{k: v for k, v in variant.items() if k in known})
    raise TypeError(f"variant must be a name, a ProgressorConfig or a dict, got {type(variant).__name__}")


class CheckpointError(ValueError):
    """A file is not a Progressor checkpoint of a known layout."""


class Progressor(
    nn.Module,
    PyTorchModelHubMixin,
    library_name="progressor-lerobot",
    tags=["progressor", "reward-model", "robotics"],
):
    """PROGRESSOR: predicts the progress of frame ``o_j`` between ``o_i`` and ``o_g`` as a Normal."""

    def __init__(self, variant: str | ProgressorConfig | dict = "epic"):
        super().__init__()
        self.config = _resolve_config(variant)
        # Save the full architecture in config.json whatever was passed, so from_pretrained rebuilds it.
        self._hub_mixin_config = {"variant": dataclasses.asdict(self.config)}
        c = self.config
        self.model = build_encoder(c)
        dims = (3 * c.embed_dim, *c.trunk_dims)
        self.proj = nn.Sequential(*(ResidualBlock(a, b) for a, b in zip(dims[:-1], dims[1:])))
        self.fc_mu = nn.Linear(dims[-1], 1)
        self.fc_log_var = nn.Linear(dims[-1], 1)
        # Non-persistent: the release's state_dict has no normalisation buffers.
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def image_size(self) -> int:
        return self.config.image_size

    def embed(self, frames: Tensor) -> Tensor:
        """L2-normalised embeddings (N, embed_dim) of frames (N, 3, H, W) in [0, 1]."""
        x = (frames - self.pixel_mean) / self.pixel_std
        return F.normalize(self.model(x), dim=-1)

    def head(self, e_i: Tensor, e_j: Tensor, e_g: Tensor) -> Normal:
        """The predicted progress Normal from normalised embeddings of initial, current and goal frames."""
        x = torch.cat([e_i, e_j, e_g], dim=-1) * self.config.embed_scale
        h = self.proj(x)
        mu = self.fc_mu(h).squeeze(-1)
        sigma = F.softplus(SIGMA_BETA * self.fc_log_var(h).squeeze(-1)) / SIGMA_BETA
        return Normal(mu, sigma.clamp_min(MIN_SIGMA))

    def forward(self, o_i: Tensor, o_j: Tensor, o_g: Tensor) -> Normal:
        """Normal over progress, batch (B,), for frames (B, 3, H, W) in [0, 1] at ``config.image_size``."""
        b = o_i.shape[0]
        # One encoder pass over the stacked triplet: BatchNorm then sees the same batch as the release's.
        e = self.embed(torch.cat([o_i, o_j, o_g], dim=0))
        return self.head(e[:b], e[b:2 * b], e[2 * b:])

    def reward(self, o_i: Tensor, o_j: Tensor, o_g: Tensor, alpha: float = 0.4) -> Tensor:
        """The paper's reward ``mu - alpha * H(Normal)``, shape (B,)."""
        return reward_from_normal(self(o_i, o_j, o_g), alpha)

    @classmethod
    def _from_pretrained(cls, *, strict: bool = True, **kwargs):  # type: ignore[override]
        # The mixin defaults to strict=False; a partial load must never pass silently.
        return super()._from_pretrained(strict=strict, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):  # type: ignore[override]
        # A model.safetensors that does not fit config.json gets the same short missing / unexpected key
        # report as a release file, instead of torch's list of every key.
        if strict:
            from safetensors import safe_open

            with safe_open(model_file, framework="pt") as f:
                shapes = {k: f.get_slice(k).get_shape() for k in f.keys()}
            check_state_dict_keys(model, {k: torch.empty(s, device="meta") for k, s in shapes.items()},
                                  source=str(model_file))
        return super()._load_as_safetensor(model, model_file, map_location, strict)

    @classmethod
    def from_official_checkpoint(cls, path: str | Path, map_location: str | torch.device = "cpu") -> Progressor:
        """Load an authors' release ``.pth`` (any of its layouts), inferring the variant; eval mode."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint file at {path}")
        try:
            obj = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as err:  # noqa: BLE001 - any unpickling failure means "not a weights file"
            raise CheckpointError(f"{path} is not a weights-only torch checkpoint ({type(err).__name__}: {err})") from None
        state = extract_state_dict(obj, source=str(path))
        variant = infer_official_variant(state, source=str(path))
        model = cls(variant)
        check_state_dict_keys(model, state, source=str(path))
        model.load_state_dict(state, strict=True)
        return model.eval()


def reward_from_normal(dist: Normal, alpha: float = 0.4) -> Tensor:
    """``mu - alpha * entropy``: rewards progress, penalises uncertainty."""
    return dist.mean - alpha * dist.entropy()


def extract_state_dict(obj: Any, source: str = "checkpoint") -> dict[str, Tensor]:
    """The model state_dict inside a release file: bare, ``{'model_state_dict': ...}`` or ``{'state_dict': ...}``.

    DistributedDataParallel's ``module.`` prefix is removed.
    """
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{source}: expected a dict of tensors, got {type(obj).__name__}")
    for wrapper in ("model_state_dict", "state_dict"):
        if wrapper in obj and isinstance(obj[wrapper], Mapping):
            obj = obj[wrapper]
            break
    state = {}
    for key, value in obj.items():
        if not isinstance(value, Tensor):
            raise CheckpointError(
                f"{source}: entry {key!r} is a {type(value).__name__}, not a tensor; expected a state_dict, "
                f"or a dict with 'model_state_dict' or 'state_dict' (top-level keys: {sorted(map(str, obj))[:6]})")
        state[key[len("module."):] if key.startswith("module.") else key] = value
    return state


def infer_official_variant(state: Mapping[str, Tensor], source: str = "checkpoint") -> str:
    """``epic`` (7x7 stem) or ``metaworld`` (3x3 stem), read from ``model.conv1.weight``."""
    conv = state.get("model.conv1.weight")
    if conv is None or conv.ndim != 4:
        keys = list(state)[:5]
        raise CheckpointError(f"{source}: no 'model.conv1.weight' convolution, so this is not a Progressor release "
                              f"checkpoint (first keys: {keys})")
    kernel = conv.shape[-1]
    if kernel == 7:
        return "epic"
    if kernel == 3:
        return "metaworld"
    raise CheckpointError(f"{source}: model.conv1.weight has a {kernel}x{kernel} kernel; expected 7 (epic) or 3 (metaworld)")


def check_state_dict_keys(model: nn.Module, state: Mapping[str, Tensor], source: str = "checkpoint",
                          show: int = 5) -> None:
    """Raise :class:`CheckpointError` naming a few missing, unexpected and mis-shaped keys, if any."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
              for k, v in expected.items() if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if not (missing or unexpected or shapes):
        return
    name = getattr(getattr(model, "config", None), "name", type(model).__name__)
    parts = [f"{source} does not match the Progressor '{name}' network:"]
    for label, items in (("missing", missing), ("unexpected", unexpected), ("wrong shape", shapes)):
        if items:
            more = f" (+{len(items) - show} more)" if len(items) > show else ""
            parts.append(f"  {len(items)} {label} keys, e.g. {items[:show]}{more}")
    raise CheckpointError("\n".join(parts))


def preprocess_frames(frames: np.ndarray | Tensor, image_size: int) -> Tensor:
    """Frames of any size to the model's input: float (N, 3, S, S) in [0, 1].

    Accepts uint8 or float, (N, H, W, 3) or (N, 3, H, W) (or one frame without N). Resizes the short
    side to ``image_size`` then centre-crops, as the release's Resize + CenterCrop did for EPIC.
    """
    x = torch.as_tensor(np.ascontiguousarray(frames) if isinstance(frames, np.ndarray) else frames)
    if x.ndim == 3:
        x = x.unsqueeze(0)
    if x.ndim != 4 or 3 not in (x.shape[1], x.shape[-1]):
        raise ValueError(f"expected frames (N, H, W, 3) or (N, 3, H, W), got shape {tuple(x.shape)}")
    if x.shape[1] != 3:
        x = x.permute(0, 3, 1, 2)
    x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
    h, w = x.shape[-2:]
    if min(h, w) != image_size:
        scale = image_size / min(h, w)
        new_hw = (max(image_size, round(h * scale)), max(image_size, round(w * scale)))
        x = F.interpolate(x, size=new_hw, mode="bilinear", antialias=True, align_corners=False)
    h, w = x.shape[-2:]
    top, left = (h - image_size) // 2, (w - image_size) // 2
    return x[:, :, top:top + image_size, left:left + image_size].clamp(0.0, 1.0).contiguous()


__all__ = [
    "CheckpointError",
    "Progressor",
    "ProgressorConfig",
    "ResidualBlock",
    "check_state_dict_keys",
    "extract_state_dict",
    "infer_official_variant",
    "preprocess_frames",
    "reward_from_normal",
]
