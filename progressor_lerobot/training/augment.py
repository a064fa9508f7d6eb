"""Triplet augmentations of the PROGRESSOR release, each behind a flag.

Shared across the frames of a triplet (so that progress stays comparable): a random resized crop
(scale 0.2-1) and a horizontal flip; these run in the DataLoader workers (:class:`SharedTransform`),
which also bring every frame to the model's input size.

Per frame: colour jitter (0.4, 0.4, 0.2, 0.1) with p = 0.8, grayscale with p = 0.2 and a Gaussian
blur. These run batched on the training device (:class:`FrameAugment`), every frame with its own
random parameters: done per frame with torchvision they cost ~10 ms a frame on a CPU core, which
would make the data pipeline the bottleneck. Jitter is applied in the fixed order brightness,
contrast, saturation, hue (torchvision permutes the order at random).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor
from torchvision.transforms import v2

from progressor_lerobot.models.progressor import preprocess_frames


@dataclass
class AugmentConfig:
    resized_crop: bool = True
    crop_scale: tuple[float, float] = (0.2, 1.0)
    hflip: bool = True
    color_jitter: bool = True
    jitter: tuple[float, float, float, float] = (0.4, 0.4, 0.2, 0.1)  # brightness, contrast, saturation, hue
    jitter_p: float = 0.8
    grayscale: bool = True
    grayscale_p: float = 0.2
    blur: bool = True
    blur_p: float = 0.5
    blur_sigma: tuple[float, float] = (0.1, 2.0)

    def __post_init__(self) -> None:
        self.crop_scale = tuple(self.crop_scale)
        self.jitter = tuple(self.jitter)
        self.blur_sigma = tuple(self.blur_sigma)

    @classmethod
    def none(cls) -> AugmentConfig:
        return cls(resized_crop=False, hflip=False, color_jitter=False, grayscale=False, blur=False)

    @property
    def per_frame(self) -> bool:
        return self.color_jitter or self.grayscale or self.blur


class SharedTransform:
    """uint8 frames (k, 3, H, W) of one triplet -> uint8 (k, 3, S, S), with one crop and flip for all k."""

    def __init__(self, image_size: int, config: AugmentConfig | None = None):
        self.image_size = image_size
        self.config = config = config or AugmentConfig()
        # v2 transforms draw one set of parameters per call, so a (k, 3, H, W) stack shares them.
        self.crop = v2.RandomResizedCrop(image_size, scale=config.crop_scale, antialias=True) \
            if config.resized_crop else None
        self.flip = v2.RandomHorizontalFlip(0.5) if config.hflip else None

    def __call__(self, frames: Tensor) -> Tensor:
        if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[1] != 3:
            raise ValueError(f"expected uint8 frames (k, 3, H, W), got {frames.dtype} {tuple(frames.shape)}")
        if self.crop is not None:
            x = self.crop(frames)
        elif frames.shape[-2:] == (self.image_size, self.image_size):
            x = frames
        else:
            x = (preprocess_frames(frames, self.image_size) * 255).round().to(torch.uint8)
        if self.flip is not None:
            x = self.flip(x)
        return x.contiguous()


def _gray(x: Tensor) -> Tensor:
    """ITU-R 601 luma (N, 1, H, W), as torchvision's rgb_to_grayscale."""
    return (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)


def _rgb_to_hsv(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    r, g, b = x.unbind(1)
    maxc, _ = x.max(1)
    minc, _ = x.min(1)
    delta = maxc - minc
    s = torch.where(maxc > 0, delta / maxc.clamp_min(1e-8), torch.zeros_like(maxc))
    dc = delta.clamp_min(1e-8)
    rc, gc, bc = (maxc - r) / dc, (maxc - g) / dc, (maxc - b) / dc
    h = torch.where(maxc == r, bc - gc, torch.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = torch.where(delta > 0, (h / 6.0) % 1.0, torch.zeros_like(h))
    return h, s, maxc


def _hsv_to_rgb(h: Tensor, s: Tensor, v: Tensor) -> Tensor:
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.long() % 6
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    # For each hue sextant, which of (v, p, q, t) is r, g and b.
    table = torch.tensor([[0, 3, 1], [2, 0, 1], [1, 0, 3], [1, 2, 0], [3, 1, 0], [0, 1, 2]], device=h.device)
    cand = torch.stack([v, p, q, t], dim=1)  # (N, 4, H, W)
    idx = table[i].permute(0, 3, 1, 2)  # (N, 3, H, W)
    return torch.gather(cand, 1, idx)


def adjust_hue(x: Tensor, shift: Tensor) -> Tensor:
    """Rotate the hue of each frame (N, 3, H, W) in [0, 1] by ``shift`` (N,) turns."""
    h, s, v = _rgb_to_hsv(x)
    return _hsv_to_rgb((h + shift.view(-1, 1, 1)) % 1.0, s, v)


def color_jitter(x: Tensor, brightness: Tensor, contrast: Tensor, saturation: Tensor, hue: Tensor) -> Tensor:
    """Per-frame factors (N,) applied as torchvision's adjust_* functions, in that order."""
    x = (x * brightness.view(-1, 1, 1, 1)).clamp(0, 1)
    m = _gray(x).mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - m) * contrast.view(-1, 1, 1, 1) + m).clamp(0, 1)
    g = _gray(x)
    x = ((x - g) * saturation.view(-1, 1, 1, 1) + g).clamp(0, 1)
    return adjust_hue(x, hue)


def gaussian_blur(x: Tensor, sigma: Tensor, kernel_size: int) -> Tensor:
    """Separable Gaussian blur of each frame with its own ``sigma`` (N,); reflect padding."""
    n, c, h, w = x.shape
    half = kernel_size // 2
    pos = torch.arange(-half, half + 1, device=x.device, dtype=x.dtype)
    k = torch.exp(-(pos[None] ** 2) / (2 * sigma[:, None].to(x.dtype) ** 2))
    k = (k / k.sum(1, keepdim=True)).repeat_interleave(c, dim=0)  # (N*C, K)
    y = F.pad(x.reshape(1, n * c, h, w), (half, half, half, half), mode="reflect")
    y = F.conv2d(y, k[:, None, :, None], groups=n * c)
    y = F.conv2d(y, k[:, None, None, :], groups=n * c)
    return y.reshape(n, c, h, w)


class FrameAugment:
    """Per-frame colour jitter, grayscale and blur of a batch of float frames (N, 3, S, S) in [0, 1]."""

    def __init__(self, config: AugmentConfig | None = None):
        self.config = config or AugmentConfig()

    def __call__(self, x: Tensor, generator: torch.Generator | None = None) -> Tensor:
        cfg = self.config
        n, dev = x.shape[0], x.device

        def uniform(lo: float, hi: float) -> Tensor:
            return torch.rand(n, device=dev, generator=generator) * (hi - lo) + lo

        def coin(p: float) -> Tensor:
            return torch.rand(n, device=dev, generator=generator) < p

        if cfg.color_jitter:
            b, c, s, h = cfg.jitter
            jittered = color_jitter(x, uniform(max(0, 1 - b), 1 + b), uniform(max(0, 1 - c), 1 + c),
                                    uniform(max(0, 1 - s), 1 + s), uniform(-h, h))
            x = torch.where(coin(cfg.jitter_p).view(-1, 1, 1, 1), jittered, x)
        if cfg.grayscale:
            x = torch.where(coin(cfg.grayscale_p).view(-1, 1, 1, 1), _gray(x).expand_as(x), x)
        if cfg.blur:
            size = x.shape[-1]
            kernel = max(3, int(0.1 * size) | 1)  # ~10% of the image, odd, as SimCLR-style pipelines
            # A vanishing sigma makes the kernel a delta: frames that skip the blur pass through unchanged.
            sigma = torch.where(coin(cfg.blur_p), uniform(*cfg.blur_sigma), torch.full((n,), 1e-3, device=dev))
            x = gaussian_blur(x, sigma, kernel)
        return x.clamp(0, 1)


def add_augment_args(parser) -> None:
    """``--no-augment`` and one ``--no-<augmentation>`` flag per augmentation."""
    g = parser.add_argument_group("augmentations (all on by default, as in the release)")
    g.add_argument("--no-augment", action="store_true", help="turn every augmentation off")
    g.add_argument("--no-crop", action="store_true", help="no random resized crop (scale 0.2-1), shared by the triplet")
    g.add_argument("--no-flip", action="store_true", help="no horizontal flip, shared by the triplet")
    g.add_argument("--no-color-jitter", action="store_true",
                   help="no per-frame colour jitter (0.4, 0.4, 0.2, 0.1), applied with p 0.8")
    g.add_argument("--no-grayscale", action="store_true", help="no per-frame grayscale (p 0.2)")
    g.add_argument("--no-blur", action="store_true", help="no per-frame Gaussian blur (p 0.5, sigma 0.1-2)")


def augment_from_args(args) -> AugmentConfig:
    if args.no_augment:
        return AugmentConfig.none()
    return AugmentConfig(resized_crop=not args.no_crop, hflip=not args.no_flip, color_jitter=not args.no_color_jitter,
                         grayscale=not args.no_grayscale, blur=not args.no_blur)
