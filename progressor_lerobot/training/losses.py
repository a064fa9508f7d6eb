"""PROGRESSOR objectives: KL(target || prediction) for expert and distractor triplets, and push-back.

All are closed-form Gaussian KLs. The prediction is the model's ``Normal``; targets are built from
the sampled triplet (``delta``, ``sigma_t``), or for push-back from the model's own stop-gradient
prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.distributions import Normal

from progressor_lerobot.training.sampler import DISTRACTOR_MEAN


def gaussian_kl(mu_p: Tensor, sigma_p: Tensor, mu_q: Tensor, sigma_q: Tensor) -> Tensor:
    """Elementwise ``KL(N(mu_p, sigma_p^2) || N(mu_q, sigma_q^2))``."""
    return torch.log(sigma_q / sigma_p) + (sigma_p**2 + (mu_p - mu_q) ** 2) / (2 * sigma_q**2) - 0.5


def progress_kl(pred: Normal, delta: Tensor, sigma_t: Tensor) -> Tensor:
    """Per-sample ``KL(N(delta, sigma_t^2) || pred)``: the expert triplet objective."""
    return gaussian_kl(delta, sigma_t, pred.mean, pred.stddev)


def distractor_kl(pred: Normal, sigma_t: Tensor) -> Tensor:
    """Per-sample KL to ``N(-1, sigma_t^2)``: a frame of another video is negative progress."""
    return gaussian_kl(torch.full_like(sigma_t, DISTRACTOR_MEAN), sigma_t, pred.mean, pred.stddev)


def push_back_loss(pred: Normal, beta: float = 0.9, sigma: Tensor | None = None,
                   reduction: str = "mean") -> Tensor:
    """The paper's push-back objective for non-expert triplets.

    Target: the stop-gradient ``N(beta * mu, sigma_pb^2)`` of the model's own prediction, so each step
    lowers the predicted progress of non-expert frames by a factor ``beta``. ``sigma_pb`` is the
    predicted sigma (detached) as in the authors' code, or ``sigma`` when given (the paper's
    ``1 / (g - i)``).
    """
    target_mu = beta * pred.mean.detach()
    target_sigma = pred.stddev.detach() if sigma is None else sigma.to(pred.mean)
    kl = gaussian_kl(target_mu, target_sigma, pred.mean, pred.stddev)
    if reduction == "mean":
        return kl.mean()
    if reduction == "none":
        return kl
    raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")


@dataclass
class LossOutput:
    loss: Tensor
    # Detached scalars; kept as tensors so that a GPU step does not wait on .item() every iteration.
    metrics: dict[str, Tensor]

    def floats(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.metrics.items()}


def pretrain_loss(model, batch: dict[str, Tensor], distractor_weight: float = 0.05) -> LossOutput:
    """Expert KL plus ``distractor_weight`` times the distractor KL, on one batch of float frames.

    The distractor frames (``o_d``) are encoded in the same pass as the triplet, so BatchNorm sees
    one batch.
    """
    o_i, o_j, o_g = batch["o_i"], batch["o_j"], batch["o_g"]
    b = o_i.shape[0]
    has_d = distractor_weight > 0 and "o_d" in batch
    frames = [o_i, o_j, o_g] + ([batch["o_d"]] if has_d else [])
    emb = model.embed(torch.cat(frames, dim=0))
    e_i, e_j, e_g = emb[:b], emb[b:2 * b], emb[2 * b:3 * b]
    pred = model.head(e_i, e_j, e_g)
    kl = progress_kl(pred, batch["delta"], batch["sigma"]).mean()
    loss = kl
    metrics = {"kl": kl.detach(),
               "abs_err": (pred.mean.detach() - batch["delta"]).abs().mean(),
               "sigma": pred.stddev.detach().mean()}
    if has_d:
        pred_d = model.head(e_i, emb[3 * b:], e_g)
        d_kl = distractor_kl(pred_d, batch["sigma"]).mean()
        loss = loss + distractor_weight * d_kl
        metrics["distractor_kl"] = d_kl.detach()
        metrics["distractor_mu"] = pred_d.mean.detach().mean()
    metrics["loss"] = loss.detach()
    return LossOutput(loss=loss, metrics=metrics)
