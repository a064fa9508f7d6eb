"""``SimTaskEnv``: a Meta-World task that observes the world like the dataset contract.

One environment serves both recording demonstrations (``record.py``) and closed-loop evaluation
of policies (an env plugin for ``lerobot-eval`` can wrap it unchanged). It follows gymnasium's
API and LeRobot's env conventions:

Observation (``reset`` / ``step``), a dict::

    {"pixels": {"fixed": (S, S, 3) uint8, "wrist": (S, S, 3) uint8},   # S = image_size
     "agent_pos": (8,) float32}

``lerobot.envs.utils.preprocess_observation`` turns ``pixels.<cam>`` into
``observation.images.<cam>`` and ``agent_pos`` into ``observation.state``, the contract's names.
``agent_pos`` is the 7 Sawyer arm joint angles (rad, ``right_j0..right_j6`` from ``data.qpos``)
followed by the gripper opening (0 closed .. 1 fully open, Meta-World's normalised finger
distance).

Action: (4,) float32 in [-1, 1]: end-effector velocity command dx, dy, dz (1.0 moves the mocap
target 1 cm per step) and the gripper command (-1 open .. +1 close). Values are clipped.

Seeding: ``reset(seed=k)`` reseeds Meta-World's task sampling, so the same seed gives the same
object and goal positions (and, with the same actions, the same frames); ``reset()`` without a
seed continues the random stream.

Cameras: ``fixed`` is a tripod view in front of the table (:data:`TRIPOD`), ``wrist`` is
Meta-World's ``behindGripper`` camera, which moves with the hand. Any Meta-World camera can be
chosen instead; the ``corner*`` ones render upside-down and are rotated back.

Rendering goes through one ``mujoco.Renderer`` with shadows, reflections, the skybox and
anti-aliasing off (several times faster on a CPU, see PLATFORM.md). Call :meth:`close` (or use
``with``) so the EGL context is released before the interpreter exits.

The episode-time limit: Meta-World refuses more than 500 steps per episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import metaworld
import mujoco
import numpy as np
from gymnasium import spaces

from progressor_lerobot.sim.tasks import SimTask, get_task



@dataclass(frozen=True)
class FreeCamera:
    """A camera that is not in the model: looks at ``lookat`` from ``distance`` m (angles in degrees)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float

    def to_mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance, cam.azimuth, cam.elevation = self.distance, self.azimuth, self.elevation
        return cam


# A tripod in front of the table, to the right of the robot, framing the workspace more tightly
# than Meta-World's own corner cameras (where the pick-place object is a few pixels at 96 px).
TRIPOD = FreeCamera(lookat=(0.0, 0.7, 0.1), distance=1.0, azimuth=140.0, elevation=-30.0)
# Dataset camera name -> Meta-World camera name or a FreeCamera. ``behindGripper`` rides with the
# hand and looks down past the fingers (the wrist camera).
DEFAULT_CAMERAS: dict[str, str | FreeCamera] = {"fixed": TRIPOD, "wrist": "behindGripper"}
# Cameras whose images come out rotated by 180 degrees from mujoco.Renderer.
_UPSIDE_DOWN = frozenset({"corner", "corner2", "corner3"})
ARM_JOINTS = tuple(f"right_j{i}" for i in range(7))
STATE_NAMES = (*ARM_JOINTS, "gripper_opening")
ACTION_NAMES = ("ee_dx", "ee_dy", "ee_dz", "gripper")
# Meta-World raises once an episode exceeds this many steps.
MAX_PATH_LENGTH = 500


class SimTaskEnv(gym.Env):
    """A Meta-World task with two rendered cameras and arm-joint state (see module docstring).

    Args:
        task: a name from ``progressor_lerobot.sim.tasks.TASKS`` (``drawer-open``, ...) or a SimTask.
        image_size: height = width of both camera images, in pixels.
        max_episode_steps: ``step`` reports ``truncated`` once this many steps were taken (<= 500).
        terminate_on_success: report ``terminated`` as soon as the task succeeds (evaluation);
            recording keeps it off so every episode has the same length.
        cameras: dataset camera name -> Meta-World camera name or :class:`FreeCamera`
            (default :data:`DEFAULT_CAMERAS`: ``fixed`` = a tripod view, ``wrist`` = ``behindGripper``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        task: str | SimTask,
        image_size: int = 96,
        max_episode_steps: int = MAX_PATH_LENGTH,
        terminate_on_success: bool = False,
        cameras: dict[str, str | FreeCamera] | None = None,
    ) -> None:
        super().__init__()
        self.spec_task = task if isinstance(task, SimTask) else get_task(task)
        if not 1 <= max_episode_steps <= MAX_PATH_LENGTH:
            raise ValueError(f"max_episode_steps must be in [1, {MAX_PATH_LENGTH}], got {max_episode_steps}")
        if image_size < 8:
            raise ValueError(f"image_size must be at least 8 pixels, got {image_size}")
        self.image_size = image_size
        self._max_episode_steps = max_episode_steps
        self.terminate_on_success = terminate_on_success
        self.cameras = dict(cameras or DEFAULT_CAMERAS)
        self.render_mode = "rgb_array"
        # lerobot-eval reads these two through env.call(...).
        self.task = self.spec_task.name
        self.task_description = self.spec_task.description

        # MT1 gives a task object with the goal visible in the observation (the push and pick-place
        # experts need it); unfreezing the rand vec lets reset(seed) sample new positions.
        mt1 = metaworld.MT1(self.spec_task.env_name, seed=0)
        self._env = mt1.train_classes[self.spec_task.env_name]()
        self._env.set_task(mt1.train_tasks[0])
        self._env._freeze_rand_vec = False
        self._env.seeded_rand_vec = True

        model = self._env.model
        self._qpos_idx = np.array([model.jnt_qposadr[model.joint(j).id] for j in ARM_JOINTS])
        for cam in self.cameras.values():
            if isinstance(cam, str):
                model.camera(cam)  # raises KeyError naming a camera the model lacks
        self._mjv_cams = {cam: cam.to_mjv() for cam in self.cameras.values() if isinstance(cam, FreeCamera)}
        # No multisample anti-aliasing: ~25% cheaper on the software rasteriser, hardly visible.
        model.vis.quality.offsamples = 0
        self._renderer = mujoco.Renderer(model, height=image_size, width=image_size)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            self._renderer.scene.flags[flag] = 0

        image = spaces.Box(0, 255, shape=(image_size, image_size, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({name: image for name in self.cameras}),
                "agent_pos": spaces.Box(-np.inf, np.inf, shape=(len(STATE_NAMES),), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(len(ACTION_NAMES),), dtype=np.float32)
        # False: observations carry black images instead of rendering (physics-only rollouts, e.g.
        # to check a scripted demonstration cheaply before recording it).
        self.render_frames = True
        self._raw_obs: np.ndarray | None = None
        self._success = False
        self._steps = 0

    # -- gymnasium API -------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._env.seed(int(seed))
        self._env.reset()
        # Meta-World moves objects by editing model.body_pos and does not recompute the derived
        # positions, so the first frame would show the previous episode's layout: forward first.
        mujoco.mj_forward(self._env.model, self._env.data)
        self._env._prev_obs = self._env._get_curr_obs_combined_no_goal()
        self._raw_obs = self._env._get_obs()
        self._success = False
        self._steps = 0
        return self._observation(), {"is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        if self._raw_obs is None:
            raise RuntimeError("call reset() before step()")
        action = np.clip(np.asarray(action, dtype=np.float32).reshape(-1), -1.0, 1.0)
        if action.shape != self.action_space.shape:
            raise ValueError(f"expected an action of shape {self.action_space.shape}, got {action.shape}")
        self._raw_obs, reward, _, _, info = self._env.step(action)
        self._steps += 1
        self._success = bool(info.get("success", 0))
        terminated = self.terminate_on_success and self._success
        truncated = self._steps >= self._max_episode_steps
        info = {"is_success": self._success, "task": self.task, "action": action}
        return self._observation(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        """The fixed camera's current image (what lerobot-eval writes into its videos)."""
        return self._render(next(iter(self.cameras.values())))

    def close(self) -> None:
        # Release the GL context explicitly: leaving it to interpreter shutdown prints EGL errors.
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None
        if getattr(self, "_env", None) is not None:
            self._env.close()
            self._env = None

    def __enter__(self) -> SimTaskEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- extras --------------------------------------------------------------------------------

    @property
    def is_success(self) -> bool:
        """Meta-World's success signal after the last step (False right after reset)."""
        return self._success

    @property
    def raw_observation(self) -> np.ndarray:
        """Meta-World's own 39-d observation (hand, gripper, objects, goal): what its experts read."""
        if self._raw_obs is None:
            raise RuntimeError("call reset() first")
        return self._raw_obs.copy()

    @property
    def steps(self) -> int:
        return self._steps

    def _render(self, camera: str | FreeCamera) -> np.ndarray:
        if not self.render_frames:
            return np.zeros((self.image_size, self.image_size, 3), dtype=np.uint8)
        self._renderer.update_scene(self._env.data, camera=self._mjv_cams.get(camera, camera))
        image = self._renderer.render()
        if camera in _UPSIDE_DOWN:
            image = image[::-1, ::-1]
        return np.ascontiguousarray(image)

    def _state(self) -> np.ndarray:
        joints = self._env.data.qpos[self._qpos_idx]
        return np.concatenate([joints, self._raw_obs[3:4]]).astype(np.float32)

    def _observation(self) -> dict:
        return {
            "pixels": {name: self._render(cam) for name, cam in self.cameras.items()},
            "agent_pos": self._state(),
        }
