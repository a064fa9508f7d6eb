"""Self-supervised pretraining of PROGRESSOR on video corpora (the paper's recipe by default).

Triplets ``i < j < g`` of one video (``g - i <= 2000``) are trained towards
``N((j - i) / (g - i), max(1 / (g - i), 0.1)^2)`` with ``KL(target || prediction)``; distractor
triplets (current frame from another video, target mean -1) are added with weight 0.05. Adam at a
constant 2e-4, batch 128, 30k iterations.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from progressor_lerobot.models.progressor import Progressor, ProgressorConfig, preprocess_frames
from progressor_lerobot.training.augment import AugmentConfig, FrameAugment, SharedTransform
from progressor_lerobot.training.checkpoint import check_output_dir, load_checkpoint
from progressor_lerobot.training.corpora import Video
from progressor_lerobot.training.losses import LossOutput, pretrain_loss
from progressor_lerobot.training.loop import endless, make_loader, save_final_model, to_device, train_loop
from progressor_lerobot.training.sampler import Triplet, TripletDataset, fixed_triplets

log = logging.getLogger(__name__)


@dataclass
class PretrainConfig:
    """Pretraining hyper-parameters; the defaults are the paper's (one GPU, or several via accelerate)."""

    model: str = "epic"  # a Progressor preset: epic | metaworld | small | tiny
    batch_size: int = 128  # global: split across processes under accelerate launch
    steps: int = 30_000
    lr: float = 2e-4
    max_gap: int = 2000
    eps: float = 0.1
    distractor_weight: float = 0.05
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    num_workers: int = 8
    held_out_fraction: float = 0.05  # of the videos, never trained on, for the |mu - delta| metric
    held_out_triplets: int = 256
    log_every: int = 50
    eval_every: int = 1000
    save_every: int = 5000
    seed: int = 0

    @classmethod
    def small(cls) -> PretrainConfig:
        """A CPU-sized run: ResNet18 at 64 px, batch 32, 2000 steps."""
        return cls(model="small", batch_size=32, steps=2000, num_workers=2, held_out_fraction=0.1,
                   held_out_triplets=128, log_every=10, eval_every=200, save_every=500)

    @classmethod
    def preset(cls, name: str) -> PretrainConfig:
        presets = {"paper": cls, "small": cls.small}
        if name not in presets:
            raise ValueError(f"unknown --config {name!r}; expected one of {sorted(presets)}")
        return presets[name]()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def augment_batch(batch: dict[str, torch.Tensor], augment: FrameAugment | None) -> dict[str, torch.Tensor]:
    """Per-frame augmentations of every frame of a device batch, in one vectorised call."""
    if augment is None or not augment.config.per_frame:
        return batch
    keys = [k for k in ("o_i", "o_j", "o_g", "o_d") if k in batch]
    b = batch[keys[0]].shape[0]
    out = augment(torch.cat([batch[k] for k in keys], dim=0))
    return {**batch, **{k: out[n * b:(n + 1) * b] for n, k in enumerate(keys)}}


class PretrainObjective(nn.Module):
    """Wraps the network so that ``accelerate``/DDP sees the whole loss computation as one forward."""

    def __init__(self, model: Progressor, distractor_weight: float, augment: AugmentConfig | None = None):
        super().__init__()
        self.model = model
        self.distractor_weight = distractor_weight
        self.augment = FrameAugment(augment) if augment is not None and augment.per_frame else None

    def forward(self, batch: dict[str, torch.Tensor]) -> LossOutput:
        if self.training:
            batch = augment_batch(batch, self.augment)
        return pretrain_loss(self.model, batch, self.distractor_weight)


def split_held_out(videos: Sequence[Video], fraction: float, seed: int = 0) -> tuple[list[Video], list[Video]]:
    """(train, held-out) by whole videos; at least one held-out video when ``fraction > 0`` and 3+ videos."""
    videos = list(videos)
    n_held = int(round(fraction * len(videos)))
    if fraction > 0 and len(videos) >= 3:
        n_held = max(1, n_held)
    n_held = min(n_held, max(0, len(videos) - 2))  # keep two training videos, for distractors
    order = np.random.default_rng(seed).permutation(len(videos))
    held = {int(k) for k in order[:n_held]}
    return [v for k, v in enumerate(videos) if k not in held], [v for k, v in enumerate(videos) if k in held]


class HeldOutSet:
    """Fixed triplets of held-out videos, decoded once at the model's input size (no augmentation)."""

    def __init__(self, videos: Sequence[Video], image_size: int, n: int, max_gap: int, eps: float, seed: int = 1234,
                 goal_videos: Sequence[Video] | None = None):
        self.triplets: list[Triplet] = fixed_triplets([len(v) for v in videos], n, max_gap, eps, seed)
        rng = np.random.default_rng(seed)
        frames = []
        for t in self.triplets:
            f = videos[t.video].frames([t.i, t.j, t.g])
            if goal_videos:
                goal = goal_videos[int(rng.integers(len(goal_videos)))]
                f = np.concatenate([f[:2], _resized_like(goal.frames([len(goal) - 1]), f.shape[1:3])])
            frames.append((preprocess_frames(f, image_size) * 255).round().to(torch.uint8))
        stack = torch.stack(frames)  # (n, 3 frames, 3, S, S)
        self.o_i, self.o_j, self.o_g = stack[:, 0], stack[:, 1], stack[:, 2]
        self.delta = torch.tensor([t.delta for t in self.triplets], dtype=torch.float32)

    def __len__(self) -> int:
        return len(self.triplets)

    @torch.no_grad()
    def predict(self, model: Progressor, batch_size: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, sigma) of every triplet, on the CPU."""
        device = next(model.parameters()).device
        mus, sigmas = [], []
        for s in range(0, len(self), batch_size):
            sl = slice(s, s + batch_size)
            dist = model(*(x[sl].to(device).float() / 255.0 for x in (self.o_i, self.o_j, self.o_g)))
            mus.append(dist.mean.float().cpu())
            sigmas.append(dist.stddev.float().cpu())
        return torch.cat(mus), torch.cat(sigmas)

    def evaluate(self, model: Progressor) -> dict[str, float]:
        """Mean |mu - delta|, Spearman(mu, delta) and mean sigma."""
        from scipy.stats import spearmanr

        mu, sigma = self.predict(model)
        rho = spearmanr(mu.numpy(), self.delta.numpy()).statistic if len(self) > 2 else float("nan")
        return {"abs_err": float((mu - self.delta).abs().mean()), "spearman": float(rho),
                "mu": float(mu.mean()), "sigma": float(sigma.mean())}


def _resized_like(frames: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    from progressor_lerobot.training.sampler import _match_size

    return _match_size(frames, hw)


def load_pretrained(source: str | Path) -> Progressor:
    """A network from a ``save_pretrained`` folder (or a pretraining run folder: its ``model/``, else its
    latest checkpoint), a Hub id or an authors' release ``.pth`` file."""
    from progressor_lerobot.models.loading import resolve_pretrained_dir

    path = Path(source).expanduser()
    if path.is_file():
        if path.suffix not in (".pth", ".pt"):
            raise FileNotFoundError(f"{path}: expected an authors' release .pth/.pt file or a folder written by "
                                    "save_pretrained (config.json + model.safetensors)")
        return Progressor.from_official_checkpoint(path)
    if path.is_dir():
        directory = resolve_pretrained_dir(path)
        if directory is None or not (directory / "model.safetensors").is_file():
            raise FileNotFoundError(f"{path} has no config.json + model.safetensors: expected a folder written by "
                                    "save_pretrained, or a pretraining output folder (with model/ or checkpoints/); "
                                    f"it holds {sorted(p.name for p in path.iterdir())[:8]}")
        return Progressor.from_pretrained(directory)
    if str(source).startswith((".", "/", "~")) or str(source).count("/") != 1:
        raise FileNotFoundError(f"no pretrained model at {path}")
    try:
        return Progressor.from_pretrained(str(source))
    except (OSError, ValueError) as err:
        raise FileNotFoundError(f"cannot load a pretrained Progressor from {source!r}: no such local folder, and the "
                                f"Hub lookup failed ({type(err).__name__}: {err})") from None


def build_model(name_or_config: str | ProgressorConfig, init_from: str | Path | None = None) -> Progressor:
    """A fresh network of the given preset, or the one stored at ``init_from``."""
    return Progressor(name_or_config) if init_from is None else load_pretrained(init_from)


def pretrain(videos: Sequence[Video], config: PretrainConfig, output_dir: str | Path, resume: bool = False,
             held_out: Sequence[Video] | None = None, init_from: str | Path | None = None,
             accelerator=None) -> tuple[Path, list[dict[str, float]]]:
    """Pretrain on ``videos``; return the final model folder (``output_dir/model``) and the logged records.

    ``held_out``: evaluation videos; by default ``config.held_out_fraction`` of ``videos`` is set aside.
    """
    from accelerate import Accelerator

    accelerator = accelerator or Accelerator()
    output_dir = Path(output_dir)
    existing = check_output_dir(output_dir, resume)
    output_dir.mkdir(parents=True, exist_ok=True)

    train_videos, held = (list(videos), list(held_out)) if held_out is not None else \
        split_held_out(videos, config.held_out_fraction, config.seed)
    if len(train_videos) < 1:
        raise ValueError("no training videos")
    torch.manual_seed(config.seed)
    model = build_model(config.model, init_from)
    size = model.config.image_size
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    start = 0
    if existing is not None:
        state = load_checkpoint(existing, model, optimizer)
        start = state.step
        log.info("resuming from %s (step %d)", existing, start)
    if start >= config.steps:
        log.info("already at step %d of %d", start, config.steps)

    per_process = max(1, config.batch_size // accelerator.num_processes)
    rank_seed = config.seed + 1000 * (accelerator.process_index + 1) + start  # new stream after a resume
    dataset = TripletDataset(train_videos, SharedTransform(size, config.augment), max_gap=config.max_gap,
                             eps=config.eps, distractors=config.distractor_weight > 0, seed=rank_seed)
    loader = make_loader(dataset, per_process, config.num_workers, pin_memory=accelerator.device.type == "cuda")
    objective = PretrainObjective(model, config.distractor_weight, config.augment)
    objective, optimizer = accelerator.prepare(objective, optimizer)
    stream = endless(loader)
    device = accelerator.device

    evaluate = None
    if held and accelerator.is_main_process:
        held_set = HeldOutSet(held, size, config.held_out_triplets, config.max_gap, config.eps)
        evaluate = held_set.evaluate
        log.info("%d training videos, %d held-out videos (%d triplets)", len(train_videos), len(held), len(held_set))

    history = train_loop(
        accelerator=accelerator, objective=objective, model=model, optimizer=optimizer,
        batches=lambda: (to_device(next(stream), device),), start_step=start, steps=config.steps,
        output_dir=output_dir, config={"pretrain": config.to_dict(), "model": dataclasses.asdict(model.config)},
        log_every=config.log_every, eval_every=config.eval_every, save_every=config.save_every,
        evaluate=evaluate, desc="pretraining",
    )
    final = save_final_model(accelerator, model, output_dir)
    return final, history
