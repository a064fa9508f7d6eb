"""VIP (Ma et al., 2023, "VIP: Towards Universal Visual Reward and Representation via Value-Implicit
Pre-Training") as released.

The released encoder is a torchvision ResNet50 whose ``fc`` is Linear(2048, 1024), so an embedding
is 1024-d. Like R3M it takes pixels in [0, 255], divides by 255 and ImageNet-normalises inside; unlike
R3M its ``forward`` always applies Resize(256) + CenterCrop(224) first, whatever the input size (the
release compares ``obs.shape[1:]``, a ``torch.Size``, with a list, which is never equal), and this
class keeps that. The authors' ``model.pt`` holds ``{'vip': state_dict}`` saved from
``DataParallel(VIP)``: keys ``module.convnet.*`` including ``module.convnet.fc.*``.

Only ResNet50 / 1024 was released; other depths and widths exist here for training on small machines.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from torch import Tensor, nn

from progressor_lerobot.models.r3m import (
    RESNET_DEPTHS,
    BaselineCheckpointError,
    ResNetRewardEncoder,
    infer_resnet_depth,
    resnet_feature_dim,
)


@dataclass
class VIPConfig:
    """VIP's encoder: a ResNet whose ``fc`` projects the pooled feature to ``hidden_dim`` (released: 50, 1024)."""

    depth: int = 50
    hidden_dim: int = 1024
    image_size: int = 224

    def __post_init__(self) -> None:
        if self.depth not in RESNET_DEPTHS:
            raise ValueError(f"VIP depth must be one of {RESNET_DEPTHS}, got {self.depth}")
        if self.hidden_dim < 1:
            raise ValueError(f"VIP hidden_dim must be positive, got {self.hidden_dim}")
        if self.image_size < 16:
            raise ValueError(f"image_size must be at least 16 pixels, got {self.image_size}")


class VIP(ResNetRewardEncoder):
    """VIP's visual encoder: ResNet with ``fc`` = Linear(feature, hidden_dim) (released: 2048 -> 1024)."""

    model_type = "vip"
    release_key = "vip"
    config_class = VIPConfig
    crop_in_forward = True

    def __init__(self, depth: int | VIPConfig = 50, hidden_dim: int = 1024, image_size: int = 224):
        config = depth if isinstance(depth, VIPConfig) else VIPConfig(depth, hidden_dim, image_size)
        super().__init__(config)

    def _make_fc(self) -> nn.Module:
        return nn.Linear(resnet_feature_dim(self.config.depth), self.config.hidden_dim)

    @property
    def embedding_dim(self) -> int:
        return self.config.hidden_dim

    @classmethod
    def config_from_release_state(cls, state: Mapping[str, Tensor], source: str) -> VIPConfig:
        depth = infer_resnet_depth(state, source)
        fc = state.get("convnet.fc.weight")
        if fc is None or fc.ndim != 2:
            raise BaselineCheckpointError(
                f"{source}: no 'convnet.fc.weight' projection; VIP's release carries Linear(2048, 1024) there "
                "(weights without it are R3M's: use R3M.from_release / --model r3m)")
        return VIPConfig(depth=depth, hidden_dim=int(fc.shape[0]))


__all__ = ["VIP", "VIPConfig"]
