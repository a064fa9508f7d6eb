"""RWR-ACT, PROGRESSOR's reward-weighted ACT, as a LeRobot policy plugin.

LeRobot's CLIs import this package (its distribution name starts with ``lerobot_policy_``), which
registers ``--policy.type=rwr_act``; LeRobot finds ``modeling_rwr_act.RWRACTPolicy`` and
``processor_rwr_act.make_rwr_act_pre_post_processors`` by naming convention.
"""

from .cli import PRESETS_DIR
from .configuration_rwr_act import RWRACTConfig
from .modeling_rwr_act import RWRACTPolicy
from .processor_rwr_act import make_rwr_act_pre_post_processors

__all__ = ["PRESETS_DIR", "RWRACTConfig", "RWRACTPolicy", "make_rwr_act_pre_post_processors"]
