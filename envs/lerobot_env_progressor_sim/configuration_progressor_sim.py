"""``--env.type=progressor_sim``: the project's Meta-World stand-in tasks for ``lerobot-eval``.

The env observes exactly what the demonstration datasets store (``progressor_lerobot.demo_dataset``):
``pixels/fixed`` and ``pixels/wrist`` (uint8 HWC) and ``agent_pos`` (float32, 7 arm joints +
gripper), which LeRobot's ``preprocess_observation`` turns into ``observation.images.fixed`` /
``observation.images.wrist`` (float32 CHW in [0, 1], as the dataset loader decodes video frames)
and ``observation.state``. The action is the dataset's 4-d end-effector velocity + gripper command.

Image size and episode length default to the trained policy's: when ``lerobot-eval`` is given
``--policy.path``, the checkpoint's ``config.json`` gives the image size and its
``train_config.json`` the training dataset, whose (fixed) episode length is used. Without a
checkpoint they fall back to the recorder's defaults. An explicit ``--env.image_size`` that
differs from what the policy was trained on is an error.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from pathlib import Path

from lerobot.configs import FeatureType, PolicyFeature, parser
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_env_progressor_sim.checkpoint import CheckpointSpec, read_checkpoint
from lerobot_env_progressor_sim.gym_env import DEFAULT_SEED_OFFSET, SUCCESS_CRITERIA

log = logging.getLogger(__name__)

ENV_TYPE = "progressor_sim"
PACKAGE = "lerobot_env_progressor_sim"
GYM_ID = f"{PACKAGE}/SimTask-v0"
CAMERAS = ("fixed", "wrist")


def recorder_default(name: str) -> int:
    """The default of ``RecordConfig.<name>`` (what ``scripts/make_sim_demos.py`` records with)."""
    from progressor_lerobot.sim.record import RecordConfig

    return next(f.default for f in fields(RecordConfig) if f.name == name)


def _policy_checkpoint() -> CheckpointSpec | None:
    """The checkpoint named by ``--policy.path`` on the running CLI's command line, if any."""
    path = parser.get_path_arg("policy")
    if not path:
        return None
    if not Path(path).is_dir():
        # A Hub id: LeRobot resolves it itself; there is no local training config to read.
        log.info("progressor_sim: --policy.path=%s is not a local folder; sizes are not checked", path)
        return None
    return read_checkpoint(path)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class ProgressorSimEnvConfig(EnvConfig):
    # A task of progressor_lerobot.sim.tasks.TASKS: drawer-open, drawer-close, push-block, pick-place.
    task: str = "drawer-open"
    # The datasets' frame rate (the sim steps once per frame); only 30 is valid.
    fps: int = 30
    # Height = width of both cameras. None: the policy checkpoint's, else the recorder's default.
    image_size: int | None = None
    # Steps per episode. None: the training dataset's episode length, else the recorder's default.
    episode_length: int | None = None
    # "any_step": success as soon as the env reports it (the episode ends there);
    # "last_step": success only if the env reports it at the last step of the full episode.
    success_at: str = "any_step"
    # Added to every reset seed; the default keeps evaluation seeds disjoint from every seed the
    # recorder can use (see gym_env.py). 0 replays the recorder's own seeds (debugging only).
    seed_offset: int = DEFAULT_SEED_OFFSET
    # Camera written into lerobot-eval's rollout videos.
    video_camera: str = "fixed"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from progressor_lerobot.sim.env import ACTION_NAMES, STATE_NAMES
        from progressor_lerobot.sim.record import FPS
        from progressor_lerobot.sim.tasks import TASKS

        if self.task not in TASKS:
            raise ValueError(f"unknown progressor_sim task {self.task!r}; expected one of {sorted(TASKS)}")
        if self.fps != FPS:
            raise ValueError(f"progressor_sim runs at the datasets' {FPS} fps, got fps={self.fps}")
        if self.success_at not in SUCCESS_CRITERIA:
            raise ValueError(f"success_at must be one of {list(SUCCESS_CRITERIA)}, got {self.success_at!r}")
        if self.video_camera not in CAMERAS:
            raise ValueError(f"video_camera must be one of {list(CAMERAS)}, got {self.video_camera!r}")

        ckpt = _policy_checkpoint()
        if ckpt is not None:
            self._check_policy(ckpt, state_dim=len(STATE_NAMES), action_dim=len(ACTION_NAMES))
        self._resolve_sizes(ckpt)

        size = (self.image_size, self.image_size, 3)
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(len(ACTION_NAMES),)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(len(STATE_NAMES),)),
            **{f"pixels/{cam}": PolicyFeature(type=FeatureType.VISUAL, shape=size) for cam in CAMERAS},
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{cam}": f"{OBS_IMAGES}.{cam}" for cam in CAMERAS},
        }

    def _check_policy(self, ckpt: CheckpointSpec, state_dim: int, action_dim: int) -> None:
        """The checkpoint must have been trained on data of this env's shapes."""
        known = {f"{OBS_IMAGES}.{cam}" for cam in CAMERAS}
        unknown = sorted(set(ckpt.image_shapes) - known)
        if unknown:
            raise ValueError(
                f"policy {ckpt.path} expects cameras {unknown}; progressor_sim provides {sorted(known)}"
            )
        if ckpt.state_dim not in (None, state_dim) or ckpt.action_dim not in (None, action_dim):
            raise ValueError(
                f"policy {ckpt.path} has state dim {ckpt.state_dim} and action dim {ckpt.action_dim}; "
                f"progressor_sim has state dim {state_dim} and action dim {action_dim}"
            )
        trained = ckpt.image_size
        if self.image_size is not None and trained is not None and self.image_size != trained:
            raise ValueError(
                f"--env.image_size={self.image_size} but policy {ckpt.path} was trained on "
                f"{trained}x{trained} images; leave image_size unset or pass --env.image_size={trained}"
            )

    def _resolve_sizes(self, ckpt: CheckpointSpec | None) -> None:
        if self.image_size is None:
            if ckpt is not None and ckpt.image_size is not None:
                self.image_size, source = ckpt.image_size, "the policy checkpoint"
            else:
                self.image_size, source = recorder_default("image_size"), "the recorder's default"
            log.info("progressor_sim: %dx%d images (%s)", self.image_size, self.image_size, source)
        if self.episode_length is None:
            if ckpt is not None and ckpt.episode_length is not None:
                self.episode_length, source = ckpt.episode_length, f"the training dataset {ckpt.dataset_root}"
            else:
                self.episode_length, source = recorder_default("episode_length"), "the recorder's default"
            log.info("progressor_sim: %d steps per episode (%s)", self.episode_length, source)
        elif ckpt is not None and ckpt.episode_length not in (None, self.episode_length):
            log.warning(
                "progressor_sim: episode_length=%d differs from the training dataset's %d",
                self.episode_length,
                ckpt.episode_length,
            )
        if self.image_size < 8:
            raise ValueError(f"image_size must be at least 8 pixels, got {self.image_size}")
        if not 1 <= self.episode_length <= 500:
            raise ValueError(f"episode_length must be in [1, 500] (Meta-World's limit), got {self.episode_length}")

    @property
    def package_name(self) -> str:
        # Imported by EnvConfig.create_envs when GYM_ID is not registered yet.
        return PACKAGE

    @property
    def gym_id(self) -> str:
        # One gym id for all tasks: the task is a kwarg, validated above with the list of valid ones.
        return GYM_ID

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "image_size": self.image_size,
            "episode_length": self.episode_length,
            "success_at": self.success_at,
            "seed_offset": self.seed_offset,
            "video_camera": self.video_camera,
        }
