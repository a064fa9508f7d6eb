"""Push-back refinement: the paper's adversarial refinement of a pretrained PROGRESSOR.

Triplets from non-expert trajectories (failed demonstrations, policy rollouts) are trained towards
the stop-gradient ``N(beta * mu, sigma_pb^2)`` of the model's own prediction, which lowers the
progress it assigns to non-expert frames, while expert triplets keep their usual objective so
that the model is not biased toward the non-expert data.

By default a non-expert triplet is judged against an expert goal (the final frame of an expert
video), as rewards are computed at annotation time; ``non_expert_goal="own"`` uses frame ``g`` of
the trajectory itself.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from progressor_lerobot.models.progressor import Progressor
from progressor_lerobot.training.augment import AugmentConfig, FrameAugment, SharedTransform
from progressor_lerobot.training.checkpoint import check_output_dir, load_checkpoint
from progressor_lerobot.training.corpora import Video
from progressor_lerobot.training.losses import LossOutput, pretrain_loss, push_back_loss
from progressor_lerobot.training.loop import endless, make_loader, save_final_model, to_device, train_loop
from progressor_lerobot.training.pretrain import HeldOutSet, augment_batch, load_pretrained, split_held_out
from progressor_lerobot.training.sampler import TripletDataset

log = logging.getLogger(__name__)
SIGMA_SOURCES = ("predicted", "gap")
GOAL_SOURCES = ("expert", "own")


@dataclass
class RefineConfig:
    steps: int = 2000
    batch_size: int = 64  # expert triplets per step (global)
    non_expert_batch_size: int = 64
    lr: float = 2e-4
    beta: float = 0.9
    # "predicted": sigma_pb is the model's own (detached) sigma, as the authors' code;
    # "gap": max(1 / (g - i), eps), as the paper writes it (eps keeps long gaps from exploding the loss).
    sigma: str = "predicted"
    push_back_weight: float = 1.0
    distractor_weight: float = 0.05
    non_expert_goal: str = "expert"
    max_gap: int = 2000
    eps: float = 0.1
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    num_workers: int = 4
    held_out_fraction: float = 0.05
    held_out_triplets: int = 256
    log_every: int = 25
    eval_every: int = 250
    save_every: int = 1000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sigma not in SIGMA_SOURCES:
            raise ValueError(f"sigma must be one of {SIGMA_SOURCES}, got {self.sigma!r}")
        if self.non_expert_goal not in GOAL_SOURCES:
            raise ValueError(f"non_expert_goal must be one of {GOAL_SOURCES}, got {self.non_expert_goal!r}")

    @classmethod
    def small(cls) -> RefineConfig:
        return cls(steps=300, batch_size=32, non_expert_batch_size=32, num_workers=2, held_out_triplets=128,
                   log_every=10, eval_every=50, save_every=100)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class RefineObjective(nn.Module):
    """Expert objective plus ``push_back_weight`` times the push-back loss, in one encoder pass."""

    def __init__(self, model: Progressor, config: RefineConfig):
        super().__init__()
        self.model = model
        self.config = config
        self.augment = FrameAugment(config.augment) if config.augment.per_frame else None

    def forward(self, expert: dict[str, torch.Tensor], non_expert: dict[str, torch.Tensor]) -> LossOutput:
        cfg = self.config
        if self.training:
            expert, non_expert = augment_batch(expert, self.augment), augment_batch(non_expert, self.augment)
        exp = pretrain_loss(self.model, expert, cfg.distractor_weight)
        pred = self.model(non_expert["o_i"], non_expert["o_j"], non_expert["o_g"])
        pb = push_back_loss(pred, beta=cfg.beta, sigma=non_expert["sigma"] if cfg.sigma == "gap" else None)
        loss = exp.loss + cfg.push_back_weight * pb
        metrics = {**{f"expert_{k}": v for k, v in exp.metrics.items()},
                   "push_back": pb.detach(), "non_expert_mu": pred.mean.detach().mean(), "loss": loss.detach()}
        return LossOutput(loss=loss, metrics=metrics)


def refine(pretrained: str | Path, expert_videos: Sequence[Video], non_expert_videos: Sequence[Video],
           config: RefineConfig, output_dir: str | Path, resume: bool = False,
           accelerator=None) -> tuple[Path, list[dict[str, float]]]:
    """Refine ``pretrained`` (a ``save_pretrained`` folder, Hub id or official ``.pth``) with push-back.

    Returns the refined model folder (``output_dir/model``) and the logged records.
    """
    from accelerate import Accelerator

    if not non_expert_videos:
        raise ValueError("push-back needs non-expert videos (failed demonstrations or rollouts)")
    accelerator = accelerator or Accelerator()
    output_dir = Path(output_dir)
    existing = check_output_dir(output_dir, resume)
    output_dir.mkdir(parents=True, exist_ok=True)

    torch.manual_seed(config.seed)
    model = load_pretrained(pretrained)
    size = model.config.image_size
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    start = 0
    if existing is not None:
        start = load_checkpoint(existing, model, optimizer).step
        log.info("resuming from %s (step %d)", existing, start)

    train_expert, held_expert = split_held_out(expert_videos, config.held_out_fraction, config.seed)
    n = accelerator.num_processes
    seed = config.seed + 1000 * (accelerator.process_index + 1) + start
    transform = SharedTransform(size, config.augment)
    expert_data = TripletDataset(train_expert, transform, max_gap=config.max_gap, eps=config.eps,
                                 distractors=config.distractor_weight > 0, seed=seed)
    goals = train_expert if config.non_expert_goal == "expert" else None
    non_expert_data = TripletDataset(non_expert_videos, transform, max_gap=config.max_gap, eps=config.eps,
                                     distractors=False, seed=seed + 500, goal_videos=goals)
    pin = accelerator.device.type == "cuda"
    workers_each = max(0, config.num_workers // 2) if config.num_workers > 1 else config.num_workers
    expert_stream = endless(make_loader(expert_data, max(1, config.batch_size // n), workers_each, pin))
    non_expert_stream = endless(make_loader(non_expert_data, max(1, config.non_expert_batch_size // n),
                                            workers_each, pin))
    objective, optimizer = accelerator.prepare(RefineObjective(model, config), optimizer)
    device = accelerator.device

    evaluate = None
    if accelerator.is_main_process:
        held_sets = {"non_expert": HeldOutSet(non_expert_videos, size, config.held_out_triplets, config.max_gap,
                                              config.eps, goal_videos=goals)}
        if held_expert:
            held_sets["expert"] = HeldOutSet(held_expert, size, config.held_out_triplets, config.max_gap, config.eps)

        def evaluate(m: Progressor) -> dict[str, float]:
            out = {}
            for name, held in held_sets.items():
                out.update({f"{name}_{k}": v for k, v in held.evaluate(m).items()})
            return out

    history = train_loop(
        accelerator=accelerator, objective=objective, model=model, optimizer=optimizer,
        batches=lambda: (to_device(next(expert_stream), device), to_device(next(non_expert_stream), device)),
        start_step=start, steps=config.steps, output_dir=output_dir,
        config={"refine": config.to_dict(), "pretrained": str(pretrained), "model": dataclasses.asdict(model.config)},
        log_every=config.log_every, eval_every=config.eval_every, save_every=config.save_every,
        evaluate=evaluate, desc="push-back refinement",
    )
    final = save_final_model(accelerator, model, output_dir)
    return final, history
