"""The VIP annotator (Ma et al., 2023, used as a frozen reward by the PROGRESSOR paper).

phi is VIP's ResNet50 encoder with its 1024-d projection; the reward is the goal-distance reward
shared with R3M (:class:`~progressor_lerobot.annotation.base.GoalDistanceAnnotator`):
r_j = S(o_j, g) - S(o_{j-1}, g), S(o, g) = -||phi(o) - phi(g)||_2, r_0 = 0, or S itself with
``--baseline-reward distance``. ``--checkpoint``: the authors' ``model.pt`` or a directory saved by
``scripts/pretrain_baseline.py``.
"""

from __future__ import annotations

from progressor_lerobot.annotation.base import GoalDistanceAnnotator, register_annotator


@register_annotator
class VIPAnnotator(GoalDistanceAnnotator):
    name = "vip"
    kind = "vip"
