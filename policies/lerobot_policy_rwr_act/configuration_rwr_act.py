"""Configuration of RWR-ACT: LeRobot's ACT with a reward-weighted reconstruction loss.

PROGRESSOR's RWR-ACT weights the L1 loss of each training sample by ``exp(omega * r)``, where ``r``
is the precomputed reward of the sample's current observation frame, read from a per-frame dataset
column (``reward.progressor`` by default). ``omega = 0`` is vanilla ACT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.act.configuration_act import ACTConfig


@PreTrainedConfig.register_subclass("rwr_act")
@dataclass
class RWRACTConfig(ACTConfig):
    """ACT's configuration plus the reward weighting.

    Args:
        omega: Temperature of the weights ``w = exp(omega * r)``. The paper uses 0.1; 0 gives stock
            ACT's loss exactly.
        reward_key: The dataset's per-frame reward column. Only training reads it; inference does not.
        standardize_reward: Replace ``r`` by ``(r - mean) / std`` over the dataset before weighting.
        reward_mean, reward_std: The statistics used by ``standardize_reward``. Left at None, they are
            read at start-up from the dataset's ``meta/stats.json`` entry for ``reward_key``.
        min_weight, max_weight: Clip the weights to this range (None: no bound).
        normalize_weights: Divide the weights by their mean within each batch (after clipping), so
            that omega changes the relative weighting only, not the loss scale.

    The options are all off by default, which is the paper's formulation.
    """

    omega: float = 0.1
    reward_key: str = "reward.progressor"
    standardize_reward: bool = False
    reward_mean: float | None = None
    reward_std: float | None = None
    min_weight: float | None = None
    max_weight: float | None = None
    normalize_weights: bool = False

    def __post_init__(self):
        super().__post_init__()
        if not math.isfinite(self.omega):
            raise ValueError(f"`omega` must be a finite number, got {self.omega}.")
        if not self.reward_key:
            raise ValueError("`reward_key` must name the dataset's per-frame reward column, e.g. 'reward.progressor'.")
        if self.reward_std is not None and not self.reward_std > 0:
            raise ValueError(f"`reward_std` must be > 0, got {self.reward_std}.")
        for name in ("min_weight", "max_weight"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"`{name}` must be > 0 (weights are exponentials), got {value}.")
        if self.min_weight is not None and self.max_weight is not None and self.min_weight > self.max_weight:
            raise ValueError(f"`min_weight` ({self.min_weight}) is larger than `max_weight` ({self.max_weight}).")
