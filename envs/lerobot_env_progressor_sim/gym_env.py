"""The gym entry point ``lerobot-eval`` builds: :class:`SimTaskEnv` plus evaluation-only behaviour.

``SimTaskEnv`` (``progressor_lerobot.sim.env``, also used by the recorder) already observes the
world in LeRobot's env convention (``pixels/<cam>`` uint8 HWC, ``agent_pos`` float32), so the
evaluation adds only what recording must not do:

- **held-out seeds**: ``reset(seed=k)`` seeds Meta-World with ``seed_offset + k``. The recorder
  derives every episode's seed from a 32-bit hash (``record.episode_env_seed``), so all training
  demonstrations use seeds below ``2**32``; with the default offset ``2**32`` no evaluation seed
  can ever equal a training one, whatever ``--seed`` is given to ``lerobot-eval``;
- **success criterion**: ``any_step`` ends the episode at the first step the env reports success
  (Meta-World's and LeRobot's convention); ``last_step`` runs the whole episode and reports
  success only at its last step (the recorder's check of a correct demonstration);
- **cheap videos**: ``render()`` returns the fixed camera's last observed frame instead of
  rendering the scene a third time per step;
- LeRobot's ``FreezeAfterEpisodeEnd``, so the vector env's same-step autoreset does not rebuild a
  finished episode (and the video's last frame is the final state, not the next episode's start).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.envs.utils import FreezeAfterEpisodeEnd

SUCCESS_CRITERIA = ("any_step", "last_step")
# Every seed the recorder can draw is a uint32 (see the module docstring).
DEFAULT_SEED_OFFSET = 2**32


class EvalSimTask(gym.Wrapper):
    """Seed offset, success criterion and cached render around a ``SimTaskEnv`` (see module doc)."""

    def __init__(self, env: gym.Env, seed_offset: int, success_at: str, video_camera: str) -> None:
        super().__init__(env)
        if success_at not in SUCCESS_CRITERIA:
            raise ValueError(f"success_at must be one of {SUCCESS_CRITERIA}, got {success_at!r}")
        if seed_offset < 0:
            raise ValueError(f"seed_offset must be >= 0, got {seed_offset}")
        self.seed_offset = seed_offset
        self.success_at = success_at
        self.video_camera = video_camera
        self._frame: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        env_seed = None if seed is None else self.seed_offset + int(seed)
        obs, info = self.env.reset(seed=env_seed, options=options)
        self._frame = obs["pixels"][self.video_camera]
        if env_seed is not None:
            info = {**info, "env_seed": env_seed}
        return obs, info

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._frame = obs["pixels"][self.video_camera]
        success = bool(info.get("is_success", False))
        if self.success_at == "any_step":
            terminated = terminated or success
        else:
            # Only the final frame counts, as in the recorder's verification of a correct demonstration.
            terminated = False
            success = success and truncated
        info = {**info, "is_success": success}
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        if self._frame is None:
            raise RuntimeError("call reset() before render()")
        return self._frame.copy()


def make_sim_env(
    task: str,
    image_size: int,
    episode_length: int,
    success_at: str = "any_step",
    seed_offset: int = DEFAULT_SEED_OFFSET,
    video_camera: str = "fixed",
) -> gym.Env:
    """Gym entry point of ``progressor_sim/SimTask-v0`` (``episode_length``: steps until truncation)."""
    # Imported here: the plugin is imported by every LeRobot CLI, MuJoCo only when an env is built.
    from progressor_lerobot.sim.env import SimTaskEnv

    # SimTaskEnv's own terminate_on_success stays off: the success criterion is applied above.
    env = SimTaskEnv(task, image_size=image_size, max_episode_steps=episode_length, terminate_on_success=False)
    if video_camera not in env.cameras:
        env.close()
        raise ValueError(f"video_camera {video_camera!r} is not one of the env's cameras {sorted(env.cameras)}")
    return FreezeAfterEpisodeEnd(EvalSimTask(env, seed_offset, success_at, video_camera))
