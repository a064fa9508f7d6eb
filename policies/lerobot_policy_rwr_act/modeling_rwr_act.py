"""RWR-ACT: ACT whose reconstruction loss is weighted per sample by ``exp(omega * r)``.

With ``e[b, t, d] = |a_hat - a|`` and ``valid[b, t] = not action_is_pad``::

    L1 = sum_{b,t,d} w[b] * e[b,t,d] * valid[b,t] / (number of valid entries, counted as stock ACT does)
    w[b] = exp(omega * r[b])

The VAE's KL term is unchanged. Weights of exactly 1 (``omega = 0``) leave every product unchanged,
so that case reproduces stock ACT's loss bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import ACTION, OBS_IMAGES

from .configuration_rwr_act import RWRACTConfig

REWARD_PREFIX = "reward."


def reward_weights(reward: Tensor, config: RWRACTConfig) -> Tensor:
    """Per-sample weights ``exp(omega * r)`` (B,), with the config's optional standardisation,
    clipping and batch normalisation applied in that order."""
    r = reward
    if config.standardize_reward:
        r = (r - config.reward_mean) / config.reward_std
    w = torch.exp(config.omega * r)
    if config.min_weight is not None or config.max_weight is not None:
        w = w.clamp(min=config.min_weight, max=config.max_weight)
    if config.normalize_weights:
        w = w / w.mean()
    return w


def effective_sample_size(weights: Tensor) -> Tensor:
    """Kish's effective sample size ``(sum w)^2 / sum w^2``: B for equal weights, 1 when one dominates."""
    return weights.sum().square() / weights.square().sum()


def check_reward_column(config: RWRACTConfig, dataset_meta: Any) -> None:
    """Fail at start-up when the dataset lacks ``config.reward_key``, naming the reward columns it has;
    fill ``reward_mean``/``reward_std`` from the dataset's stats when standardisation needs them."""
    features = dataset_meta.features
    if config.reward_key not in features:
        rewards = sorted(k for k in features if k.startswith(REWARD_PREFIX))
        where = getattr(dataset_meta, "root", None) or getattr(dataset_meta, "repo_id", "the dataset")
        raise ValueError(
            f"rwr_act: --policy.reward_key={config.reward_key!r} is not a column of {where}. "
            f"Reward columns in this dataset: {rewards if rewards else 'none'}. "
            "Annotate the dataset with a reward model first, or pass --policy.reward_key=<one of those>."
        )
    if config.standardize_reward and (config.reward_mean is None or config.reward_std is None):
        stats = (getattr(dataset_meta, "stats", None) or {}).get(config.reward_key)
        if not stats or "mean" not in stats or "std" not in stats:
            raise ValueError(
                f"rwr_act: standardize_reward needs the mean/std of {config.reward_key!r}, but the dataset's "
                "meta/stats.json has none. Pass --policy.reward_mean and --policy.reward_std."
            )
        if config.reward_mean is None:
            config.reward_mean = float(torch.as_tensor(stats["mean"]).reshape(-1)[0])
        if config.reward_std is None:
            config.reward_std = float(torch.as_tensor(stats["std"]).reshape(-1)[0])
        if not config.reward_std > 0:
            raise ValueError(
                f"rwr_act: the std of {config.reward_key!r} in the dataset's stats is {config.reward_std}; "
                "a constant reward cannot be standardised (turn standardize_reward off)."
            )


def load_reward_table(dataset_meta: Any, reward_key: str) -> Tensor | None:
    """The dataset's reward column as a tensor indexed by the global frame ``index`` (None when the
    dataset has no local data files). Refuses NaN or infinite rewards, before any training step."""
    import pyarrow.parquet as pq

    root = getattr(dataset_meta, "root", None)
    files = sorted(Path(root).glob("data/*/*.parquet")) if root is not None else []
    if not files:
        return None
    tables = [pq.read_table(f, columns=["index", reward_key]).to_pandas() for f in files]
    index = torch.as_tensor(np.concatenate([t["index"].to_numpy() for t in tables]), dtype=torch.long)
    values = torch.as_tensor(
        np.concatenate([np.stack(t[reward_key].to_numpy()).reshape(len(t)) for t in tables]), dtype=torch.float32
    )
    bad = ~torch.isfinite(values)
    if bad.any():
        raise ValueError(
            f"rwr_act: {int(bad.sum())} of {len(values)} frames of {root} have a NaN or infinite "
            f"{reward_key!r} (first at frame index {int(index[bad][0])}). Fix or re-annotate the reward column."
        )
    # Frames missing from the files stay NaN, which forward() reports if a batch ever asks for one.
    table = torch.full((int(index.max()) + 1,), float("nan"))
    table[index] = values
    return table


class RWRACTPolicy(ACTPolicy):
    """ACT trained with PROGRESSOR's reward-weighted regression loss. Inference is ACT's, unchanged."""

    config_class = RWRACTConfig
    name = "rwr_act"

    def __init__(self, config: RWRACTConfig, dataset_meta: Any | None = None, **kwargs):
        # lerobot-train's make_policy passes the dataset's metadata: the one moment a missing or
        # misspelt reward column can be reported before any training step. Inference has none.
        # The preprocessor carries the reward (processor_rwr_act); this table is the fallback for
        # batches whose preprocessor was reloaded from a checkpoint (--resume, fine-tuning with
        # --policy.path) with LeRobot's stock converter, which drops it. Not a buffer: it stays
        # out of the saved weights, since inference needs no reward.
        table = None
        if dataset_meta is not None:
            check_reward_column(config, dataset_meta)
            table = load_reward_table(dataset_meta, config.reward_key)
        if config.standardize_reward and (config.reward_mean is None or config.reward_std is None):
            raise ValueError(
                "rwr_act: standardize_reward needs reward_mean and reward_std (set them, or build the policy "
                "from a dataset whose stats contain the reward column)."
            )
        super().__init__(config, **kwargs)
        self._reward_table: Tensor | None = table

    def _batch_reward(self, batch: dict[str, Any], batch_size: int) -> Tensor:
        key = self.config.reward_key
        if key not in batch and self._reward_table is not None and "index" in batch:
            index = torch.as_tensor(batch["index"]).reshape(-1).cpu()
            if index.numel() == batch_size and int(index.max()) < len(self._reward_table):
                return self._reward_table[index].to(batch[ACTION].device)
        if key not in batch:
            present = sorted(k for k in batch if k.startswith(REWARD_PREFIX))
            raise KeyError(
                f"rwr_act: the training batch has no {key!r} (reward keys in the batch: {present}). "
                "The reward reaches forward() through this plugin's preprocessor (make_rwr_act_pre_post_processors), "
                "or, when the policy was built from a dataset, by the batch's frame 'index'; this batch has neither."
            )
        reward = torch.as_tensor(batch[key]).to(device=batch[ACTION].device, dtype=torch.float32)
        if reward.numel() != batch_size:
            raise ValueError(
                f"rwr_act: expected one reward per sample ({batch_size}) in {key!r}, got shape "
                f"{tuple(reward.shape)}. The reward must be that of the current frame, not a sequence."
            )
        return reward.reshape(batch_size)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """ACT's loss with the L1 term weighted per sample; logs the batch's weight statistics."""
        batch_size = batch[ACTION].shape[0]
        reward = self._batch_reward(batch, batch_size)
        weights = reward_weights(reward, self.config)

        if self.config.image_features:
            batch = dict(batch)  # shallow copy so that adding a key doesn't modify the original
            batch[OBS_IMAGES] = [batch[key] for key in self.config.image_features]

        actions_hat, (mu_hat, log_sigma_x2_hat) = self.model(batch)

        # Same operations in the same order as ACTPolicy.forward, with one extra factor: weights of
        # exactly 1 leave every element, hence the sum, unchanged.
        abs_err = F.l1_loss(batch[ACTION], actions_hat, reduction="none")
        valid_mask = ~batch["action_is_pad"].unsqueeze(-1)
        num_valid = valid_mask.sum() * abs_err.shape[-1]
        l1_loss = (abs_err * valid_mask * weights[:, None, None]).sum() / num_valid.clamp_min(1)

        # One device-to-host copy for all the statistics (and the NaN check) of the batch.
        finite = torch.isfinite(reward)
        stats = torch.stack([
            weights.mean(), weights.min(), weights.max(), effective_sample_size(weights),
            (~finite).sum().to(weights.dtype), l1_loss.detach(),
        ]).tolist()
        if stats[4] > 0 or not all(math.isfinite(s) for s in stats[:4]):
            raise ValueError(
                f"rwr_act: {int(stats[4])} of {batch_size} rewards in {self.config.reward_key!r} are NaN or "
                f"infinite (or their weights overflow: omega={self.config.omega}, weight max {stats[2]}). "
                "Fix the reward column; a weighted loss would be NaN."
            )

        loss_dict = {
            "l1_loss": stats[5],
            "rwr_w_mean": stats[0],
            "rwr_w_min": stats[1],
            "rwr_w_max": stats[2],
            "rwr_ess": stats[3],
        }
        if self.config.use_vae and log_sigma_x2_hat is not None:
            mean_kld = (
                (-0.5 * (1 + log_sigma_x2_hat - mu_hat.pow(2) - (log_sigma_x2_hat).exp())).sum(-1).mean()
            )
            loss_dict["kld_loss"] = mean_kld.item()
            loss = l1_loss + mean_kld * self.config.kl_weight
        else:
            loss = l1_loss
        return loss, loss_dict
