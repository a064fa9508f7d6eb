"""Training of the R3M and VIP baselines on the same corpora as Progressor.

The paper compares Progressor with R3M and VIP as frozen reward models. Their released weights were
trained on Ego4D; to compare on equal data, this module trains each objective from scratch on any
corpus (a list of videos: ``name``, ``len()``, ``frames(indices) -> (k, H, W, 3) uint8``).

R3M (Nair et al., 2022, "R3M: A Universal Visual Representation for Robot Manipulation", CoRL), the
time-contrastive part of its objective: for frames ``s0 < s1 < s2`` of one video, with similarity
``S(a, b) = -||phi(a) - phi(b)||_2``,

    L_tcn = -1/2 [ log softmax(S(s2, s1) | S(s2, s0), S(s2, n2_1..k))
                 + log softmax(S(s0, s1) | S(s0, s2), S(s0, n0_1..k)) ]

where the ``n`` are the same-position frames of other videos in the batch (k = ``num_negatives``, 3 in
the release), plus the L1 and L2 penalties ``l1_weight * mean ||phi||_1 + l2_weight * mean ||phi||_2``
over the encoded frames (1e-5 each in the release's config). LEFT OUT: the language term (R3M's
video-language alignment with a DistilBERT sentence encoder and a learned reward head), since the
corpora here carry no per-video narrations; the release's 2 extra frames (start and end, used only by
that term) are therefore not encoded. Two small departures: ``s2 > s1`` strictly (the release allows
``s2 = s1``, a pair that carries no ordering), and negatives are other batch elements taken by rolling
the batch rather than by a random permutation that may pair an element with itself.

VIP (Ma et al., 2023, "VIP: Towards Universal Visual Reward and Representation via Value-Implicit
Pre-Training", ICLR), its value-implicit objective with the self-supervised reward ``r = -1`` until the
goal: for a sub-trajectory ``start < goal`` of one video and a transition ``(s, s+1)`` inside it, with
``V(o; g) = -||phi(o) - phi(g)||_2``,

    L_vip = (1 - gamma) * mean[-V(start; goal)] + log mean exp[-(r + gamma * V(s+1; goal) - V(s; goal))]

plus the same log-mean-exp term for ``(s, s+1)`` pairs of other batch elements against this goal
(``num_negatives`` of them, 3 in the release's Ego4D config), plus L1/L2 penalties (1e-3 each there);
gamma = 0.98. Sampling follows the release: start in [0, T-3], goal in [start+1, T-1], s in
[start, goal-1]. Nothing of VIP's objective is left out; log-mean-exp is computed stably instead of
``log(eps + mean(exp(.)))``.

Augmentation, as both releases' ``rctraj`` option: one random resized crop (scale 0.2-1) shared by all
frames of a sample. Optimiser: Adam, lr 1e-4, batch 32, as both releases.

The run itself (accelerate, progress bar, metrics.jsonl, checkpoints, resume) is Progressor's
pretraining loop (:mod:`.loop`, :mod:`.checkpoint`), so both kinds of model train and save the same way.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from scipy.stats import spearmanr
from torch import Tensor, nn
from torch.utils.data import IterableDataset, get_worker_info

from progressor_lerobot.models.r3m import R3M, R3MConfig, ResNetRewardEncoder, resize_crop
from progressor_lerobot.models.vip import VIP, VIPConfig
from progressor_lerobot.training.checkpoint import STATE_FILE, check_output_dir, load_checkpoint
from progressor_lerobot.training.corpora import Video
from progressor_lerobot.training.losses import LossOutput
from progressor_lerobot.training.loop import endless, make_loader, save_final_model, train_loop
from progressor_lerobot.training.pretrain import split_held_out

log = logging.getLogger(__name__)

METHODS = ("r3m", "vip")
# Frames per video both objectives need: three distinct time steps.
MIN_VIDEO_LENGTH = 3


# ---- objectives ------------------------------------------------------------------------------------

@dataclass
class R3MObjective:
    """Weights of R3M's loss terms (the release's ``config_rep.yaml``) and its number of negatives."""

    tcn_weight: float = 1.0
    l1_weight: float = 1e-5
    l2_weight: float = 1e-5
    num_negatives: int = 3


@dataclass
class VIPObjective:
    """VIP's discount, penalties and negatives (the release's ``config_vip_ego4d.yaml``)."""

    gamma: float = 0.98
    l1_weight: float = 1e-3
    l2_weight: float = 1e-3
    num_negatives: int = 3


def goal_distance(a: Tensor, b: Tensor) -> Tensor:
    """``||a - b||_2`` along the last axis; both objectives' similarity is its negative."""
    return torch.linalg.vector_norm(a - b, dim=-1)


def lp_penalties(embeddings: Tensor) -> tuple[Tensor, Tensor]:
    """Mean L1 and mean L2 norm of embeddings (N, D): R3M's and VIP's sparsity/compactness penalties."""
    return embeddings.abs().sum(-1).mean(), torch.linalg.vector_norm(embeddings, dim=-1).mean()


def _negatives(x: Tensor, count: int) -> list[Tensor]:
    # Rolling by 1..count pairs every element with a different batch element (never itself).
    return [x.roll(k, dims=0) for k in range(1, min(count, x.shape[0] - 1) + 1)]


def _log_mean_exp(x: Tensor) -> Tensor:
    return torch.logsumexp(x, dim=0) - math.log(x.numel())


def r3m_loss(e0: Tensor, e1: Tensor, e2: Tensor, objective: R3MObjective) -> LossOutput:
    """R3M's time-contrastive loss with L1/L2 penalties, for embeddings (B, D) of frames s0 < s1 < s2."""
    s01, s02, s12 = -goal_distance(e0, e1), -goal_distance(e0, e2), -goal_distance(e1, e2)
    neg2 = [-goal_distance(e2, n) for n in _negatives(e2, objective.num_negatives)]
    neg0 = [-goal_distance(e0, n) for n in _negatives(e0, objective.num_negatives)]
    # Column 0 holds the positive: s1 must be nearer than s0 to s2, and nearer than s2 to s0.
    toward_end = -F.log_softmax(torch.stack([s12, s02, *neg2], dim=-1), dim=-1)[:, 0]
    toward_start = -F.log_softmax(torch.stack([s01, s02, *neg0], dim=-1), dim=-1)[:, 0]
    tcn = ((toward_end + toward_start) / 2).mean()
    l1, l2 = lp_penalties(torch.cat([e0, e1, e2]))
    loss = objective.tcn_weight * tcn + objective.l1_weight * l1 + objective.l2_weight * l2
    aligned = ((s02 < s12) & (s01 > s02)).float().mean()
    metrics = {"loss": loss, "tcn": tcn, "l1": l1, "l2": l2, "aligned": aligned}
    return LossOutput(loss=loss, metrics={k: v.detach() for k, v in metrics.items()})


def vip_loss(e_start: Tensor, e_goal: Tensor, e_s: Tensor, e_next: Tensor, objective: VIPObjective) -> LossOutput:
    """VIP's value-implicit loss (reward -1 before the goal) with L1/L2 penalties, embeddings (B, D)."""
    gamma, reward = objective.gamma, -1.0
    v_start = -goal_distance(e_start, e_goal)
    v_s, v_next = -goal_distance(e_s, e_goal), -goal_distance(e_next, e_goal)
    value = (1 - gamma) * -v_start.mean() + _log_mean_exp(-(reward + gamma * v_next - v_s))
    pairs = list(zip(_negatives(e_s, objective.num_negatives), _negatives(e_next, objective.num_negatives)))
    if pairs:
        # Transitions of other videos towards this goal: their values must also satisfy the Bellman target.
        v_neg = [(-goal_distance(n_s, e_goal), -goal_distance(n_next, e_goal)) for n_s, n_next in pairs]
        value = value + _log_mean_exp(torch.cat([-(reward + gamma * vn - vs) for vs, vn in v_neg]))
    l1, l2 = lp_penalties(torch.cat([e_start, e_goal, e_s, e_next]))
    loss = value + objective.l1_weight * l1 + objective.l2_weight * l2
    metrics = {"loss": loss, "vip": value, "l1": l1, "l2": l2, "start_goal_distance": -v_start.mean()}
    return LossOutput(loss=loss, metrics={k: v.detach() for k, v in metrics.items()})


# ---- sampling --------------------------------------------------------------------------------------

def sample_r3m_indices(length: int, rng: np.random.Generator) -> tuple[int, int, int]:
    """Frames ``s0 < s1 < s2`` of a video of ``length`` frames (s1 uniform, then s0 and s2 around it)."""
    s1 = int(rng.integers(1, length - 1))
    return int(rng.integers(0, s1)), s1, int(rng.integers(s1 + 1, length))


def sample_vip_indices(length: int, rng: np.random.Generator) -> tuple[int, int, int, int]:
    """``(start, goal, s, s + 1)`` with ``start < goal`` and ``start <= s < goal``, as VIP's release samples."""
    start = int(rng.integers(0, length - 2))
    goal = int(rng.integers(start + 1, length))
    s = int(rng.integers(start, goal))
    return start, goal, s, s + 1


SAMPLERS: dict[str, Callable[[int, np.random.Generator], tuple[int, ...]]] = {
    "r3m": sample_r3m_indices, "vip": sample_vip_indices}


def load_frames(video: Video, indices: Sequence[int]) -> Tensor:
    """Frames at ``indices`` (any order, repeats allowed) as uint8 (k, 3, H, W); each distinct frame decoded once."""
    unique, inverse = np.unique(np.asarray(indices), return_inverse=True)
    frames = np.asarray(video.frames([int(i) for i in unique]))
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] != len(unique):
        raise ValueError(f"video {video.name!r}: frames({len(unique)} indices) returned shape {frames.shape}, "
                         f"expected ({len(unique)}, H, W, 3)")
    return torch.from_numpy(np.ascontiguousarray(frames[inverse])).permute(0, 3, 1, 2)


def shared_random_resized_crop(pixels: Tensor, size: int, scale: tuple[float, float],
                               rng: np.random.Generator) -> Tensor:
    """One RandomResizedCrop (aspect 3/4-4/3) applied to all frames (k, 3, H, W), output (k, 3, size, size)."""
    h, w = pixels.shape[-2:]
    for _ in range(10):
        area = h * w * rng.uniform(*scale)
        aspect = math.exp(rng.uniform(math.log(3 / 4), math.log(4 / 3)))
        ch, cw = round(math.sqrt(area / aspect)), round(math.sqrt(area * aspect))
        if 0 < ch <= h and 0 < cw <= w:
            top, left = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
            break
    else:  # as torchvision: fall back to the central square
        ch = cw = min(h, w)
        top, left = (h - ch) // 2, (w - cw) // 2
    crop = pixels[..., top:top + ch, left:left + cw].float()
    return F.interpolate(crop, size=(size, size), mode="bilinear", antialias=True, align_corners=False)


def sample_clip(video: Video, method: str, image_size: int, rng: np.random.Generator, augment: bool = True,
                crop_scale: tuple[float, float] = (0.2, 1.0)) -> Tensor:
    """The frames of one training sample, uint8 (K, 3, S, S): K = 3 (R3M: s0, s1, s2) or 4 (VIP: start,
    goal, s, s + 1). Without augmentation each frame gets the encoders' own Resize + CenterCrop, so
    training sees what annotation will."""
    pixels = load_frames(video, SAMPLERS[method](len(video), rng))
    if augment:
        pixels = shared_random_resized_crop(pixels, image_size, crop_scale, rng)
    else:
        pixels = resize_crop(pixels.float(), image_size)
    return pixels.round().clamp_(0, 255).to(torch.uint8)


def sample_batch(videos: Sequence[Video], method: str, batch_size: int, image_size: int, rng: np.random.Generator,
                 augment: bool = True, crop_scale: tuple[float, float] = (0.2, 1.0)) -> Tensor:
    """``batch_size`` clips of uniformly chosen videos (as both releases choose them), uint8 (B, K, 3, S, S)."""
    return torch.stack([sample_clip(videos[int(rng.integers(len(videos)))], method, image_size, rng, augment,
                                    crop_scale) for _ in range(batch_size)])


class ClipDataset(IterableDataset):
    """An endless stream of ``{"frames": uint8 (K, 3, S, S)}`` clips; each DataLoader worker draws its own."""

    def __init__(self, videos: Sequence[Video], method: str, image_size: int, augment: bool,
                 crop_scale: tuple[float, float], seed: int):
        self.videos, self.method, self.image_size = list(videos), method, image_size
        self.augment, self.crop_scale, self.seed = augment, crop_scale, seed

    def __iter__(self) -> Iterator[dict[str, Tensor]]:
        info = get_worker_info()
        rng = np.random.default_rng([self.seed, info.id if info is not None else 0])
        while True:
            video = self.videos[int(rng.integers(len(self.videos)))]
            yield {"frames": sample_clip(video, self.method, self.image_size, rng, self.augment, self.crop_scale)}


class BaselineObjective(nn.Module):
    """The configured objective on a batch of clips, all frames encoded in one pass (one BatchNorm batch)."""

    def __init__(self, model: ResNetRewardEncoder, method: str, r3m: R3MObjective, vip: VIPObjective):
        super().__init__()
        self.model, self.method, self.r3m, self.vip = model, method, r3m, vip

    def forward(self, frames: Tensor) -> LossOutput:
        b, k = frames.shape[:2]
        emb = self.model(frames.flatten(0, 1).float()).view(b, k, -1)
        if self.method == "r3m":
            return r3m_loss(emb[:, 0], emb[:, 1], emb[:, 2], self.r3m)
        return vip_loss(emb[:, 0], emb[:, 1], emb[:, 2], emb[:, 3], self.vip)


# ---- evaluation ------------------------------------------------------------------------------------

@torch.no_grad()
def goal_distance_spearman(model: ResNetRewardEncoder, videos: Sequence[Video], max_frames: int = 32) -> float:
    """Mean over videos of Spearman(frame index, ||phi(o_t) - phi(o_T)||): near -1 when the distance to the
    last frame falls steadily along the video, as a reward encoder trained on such videos should make it."""
    was_training = model.training
    model.eval()
    values = []
    for video in videos:
        idx = np.unique(np.linspace(0, len(video) - 1, min(len(video), max_frames)).round().astype(int))
        emb = model.embed(load_frames(video, idx))
        rho = spearmanr(idx, goal_distance(emb, emb[-1:]).cpu().numpy()).statistic
        if np.isfinite(rho):
            values.append(float(rho))
    model.train(was_training)
    return float(np.mean(values)) if values else float("nan")


class HeldOutClips:
    """Fixed clips of held-out videos (no augmentation) and the videos themselves, for evaluation."""

    def __init__(self, videos: Sequence[Video], config: BaselineTrainConfig, n: int = 64, seed: int = 1234):
        self.videos = list(videos)
        self.clips = sample_batch(self.videos, config.method, n, config.image_size, np.random.default_rng(seed),
                                  augment=False)
        self.config = config

    @torch.no_grad()
    def evaluate(self, model: ResNetRewardEncoder) -> dict[str, float]:
        """The objective's loss on the fixed clips and :func:`goal_distance_spearman` on the videos."""
        objective = BaselineObjective(model, self.config.method, self.config.r3m, self.config.vip)
        device = next(model.parameters()).device
        losses = [objective(chunk.to(device)).loss for chunk in self.clips.split(self.config.batch_size)]
        return {"loss": float(torch.stack(losses).mean()), "spearman": goal_distance_spearman(model, self.videos)}


# ---- configuration ---------------------------------------------------------------------------------

@dataclass
class BaselineTrainConfig:
    """Everything a baseline training run depends on; recorded in every checkpoint."""

    method: str = "r3m"
    depth: int = 50
    hidden_dim: int = 1024  # VIP's projection width (ignored by R3M)
    image_size: int = 224
    batch_size: int = 32  # global: split across processes under accelerate launch
    steps: int = 30_000
    lr: float = 1e-4
    augment: bool = True
    crop_scale: tuple[float, float] = (0.2, 1.0)
    r3m: R3MObjective = field(default_factory=R3MObjective)
    vip: VIPObjective = field(default_factory=VIPObjective)
    num_workers: int = 8
    held_out_fraction: float = 0.05  # of the videos, never trained on
    held_out_clips: int = 256
    log_every: int = 50
    eval_every: int = 1000
    save_every: int = 5000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        for name in ("batch_size", "steps", "log_every", "eval_every", "save_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        self.crop_scale = tuple(self.crop_scale)

    @classmethod
    def preset(cls, name: str, method: str, **overrides: Any) -> BaselineTrainConfig:
        """``default``: the releases' ResNet50 at 224 px, batch 32, Adam lr 1e-4, for one GPU (or several via
        accelerate), for Progressor's 30k iterations so that the comparison spends equal compute (the
        releases ran far longer on Ego4D). ``small``: ResNet18 at 64 px, batch 16, lr 3e-4, 2000 steps, for a CPU."""
        if name == "default":
            base = cls(method=method)
        elif name == "small":
            base = cls(method=method, depth=18, hidden_dim=256, image_size=64, batch_size=16, steps=2000, lr=3e-4,
                       num_workers=2, held_out_fraction=0.1, held_out_clips=64, log_every=10, eval_every=200,
                       save_every=500)
        else:
            raise ValueError(f"unknown config {name!r}; expected 'small' or 'default'")
        return dataclasses.replace(base, **overrides)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def build_model(config: BaselineTrainConfig) -> ResNetRewardEncoder:
    """A freshly initialised encoder of the configured method."""
    if config.method == "r3m":
        return R3M(R3MConfig(depth=config.depth, image_size=config.image_size))
    return VIP(VIPConfig(depth=config.depth, hidden_dim=config.hidden_dim, image_size=config.image_size))


# ---- the run ---------------------------------------------------------------------------------------

def usable_videos(videos: Sequence[Video], what: str = "corpus") -> list[Video]:
    """Videos long enough for both objectives; a clear error if none are."""
    kept = [v for v in videos if len(v) >= MIN_VIDEO_LENGTH]
    if not kept:
        lengths = sorted({len(v) for v in videos})[:10]
        raise ValueError(f"the {what} has no video of at least {MIN_VIDEO_LENGTH} frames "
                         f"({len(videos)} videos, lengths {lengths})")
    if len(kept) < len(videos):
        log.warning("%s: skipping %d videos shorter than %d frames", what, len(videos) - len(kept), MIN_VIDEO_LENGTH)
    return kept


def _check_resumable(saved: dict[str, Any], config: BaselineTrainConfig, model: ResNetRewardEncoder,
                     where: Path) -> None:
    saved_method = saved.get("baseline", {}).get("method")
    if saved_method != config.method:
        raise ValueError(f"cannot resume {where}: it trains {saved_method!r}, not {config.method!r}")
    saved_model = saved.get("model", {})
    if saved_model != dataclasses.asdict(model.config):
        raise ValueError(f"cannot resume {where}: it holds {saved_model}, but this run builds "
                         f"{dataclasses.asdict(model.config)} (keep --config/--depth/--image-size as they were)")


@dataclass
class TrainResult:
    model: ResNetRewardEncoder
    model_dir: Path
    history: list[dict[str, float]]
    start_step: int


def train_baseline(videos: Sequence[Video], config: BaselineTrainConfig, output_dir: str | Path,
                   resume: bool = False, held_out: Sequence[Video] | None = None, accelerator=None) -> TrainResult:
    """Train R3M or VIP (``config.method``) on ``videos``; checkpoints under ``output_dir/checkpoints``,
    the final encoder in ``output_dir/model`` (both loadable with ``load_reward_encoder``).

    ``held_out``: evaluation videos; by default ``config.held_out_fraction`` of ``videos`` is set aside.
    ``resume`` continues from the latest checkpoint; without it an output folder that already holds
    checkpoints is refused, so a run is never overwritten by accident.
    """
    from accelerate import Accelerator

    accelerator = accelerator or Accelerator()
    output_dir = Path(output_dir)
    existing = check_output_dir(output_dir, resume)
    output_dir.mkdir(parents=True, exist_ok=True)

    videos = usable_videos(videos)
    train_videos, held = (list(videos), usable_videos(held_out, "held-out set")) if held_out is not None else \
        split_held_out(videos, config.held_out_fraction, config.seed)
    torch.manual_seed(config.seed)
    model = build_model(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    start = 0
    if existing is not None:
        _check_resumable(json.loads((existing / STATE_FILE).read_text()).get("config", {}),
                         config, model, existing)
        start = load_checkpoint(existing, model, optimizer).step
        log.info("resuming from %s (step %d)", existing, start)
    if start >= config.steps:
        log.info("already at step %d of %d", start, config.steps)

    per_process = max(1, config.batch_size // accelerator.num_processes)
    # A new stream per process, and after a resume (rather than replaying the first steps' clips).
    rank_seed = config.seed + 1000 * (accelerator.process_index + 1) + start
    dataset = ClipDataset(train_videos, config.method, config.image_size, config.augment, config.crop_scale,
                          rank_seed)
    loader = make_loader(dataset, per_process, config.num_workers, pin_memory=accelerator.device.type == "cuda")
    objective = BaselineObjective(model, config.method, config.r3m, config.vip)
    objective, optimizer = accelerator.prepare(objective, optimizer)
    stream = endless(loader)
    device = accelerator.device

    evaluate = None
    if held and accelerator.is_main_process:
        evaluate = HeldOutClips(held, config, n=config.held_out_clips).evaluate
        log.info("%d training videos, %d held-out videos", len(train_videos), len(held))

    history = train_loop(
        accelerator=accelerator, objective=objective, model=model, optimizer=optimizer,
        batches=lambda: (next(stream)["frames"].to(device, non_blocking=True),), start_step=start,
        steps=config.steps, output_dir=output_dir,
        config={"baseline": config.to_dict(), "model": dataclasses.asdict(model.config)},
        log_every=config.log_every, eval_every=config.eval_every, save_every=config.save_every,
        evaluate=evaluate, desc=f"pretraining {config.method}",
    )
    final = save_final_model(accelerator, model, output_dir)
    return TrainResult(model=model.eval(), model_dir=final, history=history, start_step=start)


__all__ = [
    "BaselineObjective",
    "BaselineTrainConfig",
    "ClipDataset",
    "HeldOutClips",
    "METHODS",
    "R3MObjective",
    "TrainResult",
    "VIPObjective",
    "build_model",
    "goal_distance",
    "goal_distance_spearman",
    "lp_penalties",
    "r3m_loss",
    "sample_batch",
    "sample_clip",
    "sample_r3m_indices",
    "sample_vip_indices",
    "train_baseline",
    "vip_loss",
]
