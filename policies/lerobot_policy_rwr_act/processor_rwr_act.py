"""Pre/post-processors of RWR-ACT: ACT's, plus a converter that keeps the reward column.

LeRobot's preprocessor first turns the batch into a transition with ``batch_to_transition``, which
keeps only observations, actions, padding flags and a fixed set of complementary keys: a dataset
column such as ``reward.progressor`` would never reach ``forward``. The preprocessor built here
converts with ``RewardCarryingConverter`` instead, which files the reward under the transition's
complementary data; the device step moves it with the rest, and ``transition_to_batch`` puts it
back as a top-level batch key. Inference batches have no reward and pass through unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.policies.act.processor_act import make_act_pre_post_processors
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.converters import batch_to_transition

from .configuration_rwr_act import RWRACTConfig


@dataclass(frozen=True)
class RewardCarryingConverter:
    """``batch_to_transition`` that also carries ``batch[reward_key]`` in the complementary data."""

    reward_key: str

    def __call__(self, batch: dict[str, Any]) -> EnvTransition:
        transition = batch_to_transition(batch)
        if self.reward_key in batch:
            complementary = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
            complementary[self.reward_key] = batch[self.reward_key]
            transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return transition


def make_rwr_act_pre_post_processors(
    config: RWRACTConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """ACT's pipelines (rename, batch, device, normalise / unnormalise, cpu) with the reward kept.

    The saved pipeline JSON is ACT's, so a checkpoint's processors load with LeRobot's stock
    loader for inference (``lerobot-eval --policy.path=...``).
    """
    preprocessor, postprocessor = make_act_pre_post_processors(config, dataset_stats)
    preprocessor.to_transition = RewardCarryingConverter(config.reward_key)
    return preprocessor, postprocessor
