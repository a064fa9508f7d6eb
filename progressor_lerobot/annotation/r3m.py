"""The R3M annotator (Nair et al., 2022, used as a frozen reward by the PROGRESSOR paper).

phi is R3M's ResNet encoder (2048-d); the reward is the goal-distance reward shared with VIP
(:class:`~progressor_lerobot.annotation.base.GoalDistanceAnnotator`): r_j = S(o_j, g) - S(o_{j-1}, g),
S(o, g) = -||phi(o) - phi(g)||_2, r_0 = 0, or S itself with ``--baseline-reward distance``.
``--checkpoint``: the authors' ``model.pt`` or a directory saved by ``scripts/pretrain_baseline.py``.
"""

from __future__ import annotations

from progressor_lerobot.annotation.base import GoalDistanceAnnotator, register_annotator


@register_annotator
class R3MAnnotator(GoalDistanceAnnotator):
    name = "r3m"
    kind = "r3m"
