"""Record correct and failed Meta-World demonstrations into a LeRobot dataset.

Correct demonstrations: the task's scripted expert with smooth (Ornstein-Uhlenbeck) action noise,
so that they wobble like teleoperation; once the env reports success the expert carries on for a
few steps, then holds still until the fixed episode length. Failed demonstrations: the scripted
variant of ``tasks.FailureSpec``. Each demonstration is verified with the env's own success
signal (correct: successful at the last frame; failed: never successful) and, when that check
fails, re-recorded from another seed. The per-frame signal is stored as ``next.success`` (after
the frame's action) so the labels can be re-checked from the dataset alone.

Everything random derives from ``(seed, episode_index, attempt)``, so a run is deterministic.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from progressor_lerobot.demo_dataset import DemoEpisode, demo_features, write_demo_dataset
from progressor_lerobot.sim.env import ACTION_NAMES, MAX_PATH_LENGTH, STATE_NAMES, SimTaskEnv
from progressor_lerobot.sim.tasks import SimTask, get_task

log = logging.getLogger(__name__)

FPS = 30
ROBOT_TYPE = "sim_sawyer_metaworld"
NEXT_SUCCESS_KEY = "next.success"
# Raw Meta-World observation layout (what the experts read): object position, and the same in
# the frame-stacked previous observation.
_OBJ = slice(4, 7)
_PREV_OBJ = slice(22, 25)
_GOAL = slice(36, 39)
# Proportional gain (action units per metre) that keeps the hand where it stopped.
_HOLD_GAIN = 10.0
# Closed-gripper steps after which the fingers have shut (on nothing, in a missed grasp).
_GRASP_STEPS = 15


@dataclass
class RecordConfig:
    """What to record. ``episode_length`` frames per episode; ``image_size`` square pixels."""

    task: str
    n_correct: int
    n_failed: int
    episode_length: int = 200
    image_size: int = 96
    seed: int = 0
    # Std of the xyz action noise (action units: 1.0 = 1 cm/step) and its step-to-step correlation.
    noise_std: float = 0.07
    noise_corr: float = 0.9
    # Steps the expert keeps going after the first success before it holds still.
    settle_steps: int = 10
    # Seeds tried per episode before giving up.
    max_attempts: int = 20

    def __post_init__(self) -> None:
        task = get_task(self.task)
        if task.failure is None and self.n_failed:
            raise ValueError(f"{self.task} is a corpus-only task with no scripted failure: record it with "
                             f"--failed 0 (the stand-ins with failures are drawer-open, drawer-close, push-block, "
                             f"pick-place)")
        if self.n_correct < 0 or self.n_failed < 0 or self.n_correct + self.n_failed == 0:
            raise ValueError(f"need at least one episode, got correct={self.n_correct} failed={self.n_failed}")
        if not 1 <= self.episode_length <= MAX_PATH_LENGTH:
            raise ValueError(f"episode_length must be in [1, {MAX_PATH_LENGTH}] (Meta-World's limit), got {self.episode_length}")
        # LeRobot's AV1 encoder (SVT-AV1) crashed on 16x16 frames here; 32 works.
        if self.image_size < 32:
            raise ValueError(f"image_size must be at least 32 pixels (the video encoder's minimum here), got {self.image_size}")


class Demonstrator:
    """The scripted expert, or its failed variant, with smooth action noise; then holds still.

    ``act(raw_obs, success)`` takes Meta-World's raw observation and the env's success signal of
    the previous step, and returns the (unclipped) action.
    """

    def __init__(self, task: SimTask, failed: bool, rng: np.random.Generator, cfg: RecordConfig) -> None:
        self.expert = task.make_expert()
        self.failure = task.failure if failed else None
        self.rng = rng
        self.cfg = cfg
        self.offset = np.zeros(3)
        if self.failure is not None and self.failure.target_offset_dirs:
            dirs = self.failure.target_offset_dirs
            d = np.asarray(dirs[rng.integers(len(dirs))], dtype=np.float64)
            self.offset = d / np.linalg.norm(d) * rng.uniform(*self.failure.offset_range)
        self.noise = np.zeros(3)
        self.last_grip = -1.0
        self.hold_grip: float | None = None  # set once the demonstrator holds still
        self.hold_pos: np.ndarray | None = None
        self.since_success = 0
        self.grasp_steps = 0
        self.start_dist: float | None = None

    def act(self, raw_obs: np.ndarray, success: bool) -> np.ndarray:
        if self.start_dist is None:
            self.start_dist = float(np.linalg.norm(raw_obs[_OBJ][:2] - raw_obs[_GOAL][:2]))
        if self.hold_grip is None:
            self._maybe_finish(raw_obs, success)
        if self.hold_grip is not None:
            # The mocap target runs ahead of the hand; steer it back to where the hand stopped.
            if self.hold_pos is None:
                self.hold_pos = raw_obs[:3].copy()
            delta = _HOLD_GAIN * (self.hold_pos - raw_obs[:3])
            return np.array([*delta, self.hold_grip], dtype=np.float32)

        seen = raw_obs.copy()
        seen[_OBJ] += self.offset
        seen[_PREV_OBJ] += self.offset
        with warnings.catch_warnings():
            # The experts warn whenever their gain saturates the action, i.e. on most steps.
            warnings.simplefilter("ignore", UserWarning)
            action = np.asarray(self.expert.get_action(seen), dtype=np.float64).copy()
        if self.failure is not None and self.failure.halt_after_grasp:
            self.grasp_steps = self.grasp_steps + 1 if action[3] > 0.5 else 0
        a = self.cfg.noise_corr
        self.noise = a * self.noise + np.sqrt(1 - a * a) * self.rng.normal(0.0, self.cfg.noise_std, 3)
        action[:3] += self.noise
        self.last_grip = float(action[3])
        return action.astype(np.float32)

    def _maybe_finish(self, raw_obs: np.ndarray, success: bool) -> None:
        grip = self.last_grip
        if self.failure is None:
            self.since_success = self.since_success + 1 if (success or self.since_success) else 0
            if self.since_success > self.cfg.settle_steps:
                self.hold_grip = grip
            return
        if self.failure.halt_at_progress is not None and self.start_dist:
            dist = float(np.linalg.norm(raw_obs[_OBJ][:2] - raw_obs[_GOAL][:2]))
            if dist <= (1.0 - self.failure.halt_at_progress) * self.start_dist:
                self.hold_grip = grip
        if self.failure.halt_after_grasp and self.grasp_steps >= _GRASP_STEPS:
            self.hold_grip = 1.0


def episode_rng(seed: int, episode: int, attempt: int = 0) -> tuple[int, np.random.Generator]:
    """(env seed, demonstrator RNG) of attempt ``attempt`` at episode ``episode`` of a run with ``seed``.

    The env seed is what :meth:`SimTaskEnv.reset` gets; it is a 32-bit value (evaluation offsets
    its seeds past 2**32 so it never replays a recorded configuration). The generator drives the
    demonstrator's action noise and failure offset.
    """
    ss = np.random.SeedSequence([seed, episode, attempt])
    env_seed = int(ss.generate_state(1)[0])
    return env_seed, np.random.default_rng(ss)


def episode_env_seed(seed: int, episode: int, attempt: int = 0) -> int:
    """The env seed (``SimTaskEnv.reset(seed=...)``) the recorder used for episode ``episode`` of a
    run with ``--seed seed``, on try ``attempt`` (0: the first; a demonstration that failed its check is
    re-recorded with attempt + 1, see :func:`record_episode`). Replaying the dataset's actions from
    this seed reproduces the episode."""
    return episode_rng(seed, episode, attempt)[0]


def rollout(env: SimTaskEnv, demonstrator: Demonstrator, length: int, env_seed: int) -> dict[str, np.ndarray]:
    """Run one episode of ``length`` steps; frames and state are observed before each action."""
    obs, _ = env.reset(seed=env_seed)
    cams = {name: [] for name in obs["pixels"]}
    states, actions, success = [], [], []
    for _ in range(length):
        for name, img in obs["pixels"].items():
            cams[name].append(img)
        states.append(obs["agent_pos"])
        action = demonstrator.act(env.raw_observation, env.is_success)
        obs, _, _, _, info = env.step(action)
        actions.append(info["action"])  # the clipped action that was executed
        success.append(info["is_success"])
    return {
        "images": {name: np.stack(frames) for name, frames in cams.items()},
        "state": np.stack(states),
        "action": np.stack(actions),
        "next_success": np.asarray(success, dtype=np.int64),
    }


def verified(next_success: np.ndarray, correct: bool) -> bool:
    """Correct: successful at the end; failed: never successful."""
    return bool(next_success[-1]) if correct else not next_success.any()


def episode_plan(n_correct: int, n_failed: int) -> list[bool]:
    """Which episodes are correct: alternating correct/failed from a correct one, the rest at the end."""
    plan: list[bool] = []
    c, f = n_correct, n_failed
    while c or f:
        if c:
            plan.append(True)
            c -= 1
        if f:
            plan.append(False)
            f -= 1
    return plan


def record_episode(env: SimTaskEnv, cfg: RecordConfig, index: int, correct: bool) -> DemoEpisode:
    """Record episode ``index``, retrying other seeds until it passes :func:`verified`."""
    task = env.spec_task
    for attempt in range(cfg.max_attempts):
        # Physics alone is ~50x cheaper than rendering two cameras, so check the attempt without
        # images first and render only the one that passes; same seeds give the same rollout.
        env_seed, rng = episode_rng(cfg.seed, index, attempt)
        env.render_frames = False
        try:
            plan = rollout(env, Demonstrator(task, not correct, rng, cfg), cfg.episode_length, env_seed)
        finally:
            env.render_frames = True
        if verified(plan["next_success"], correct):
            env_seed, rng = episode_rng(cfg.seed, index, attempt)
            ep = rollout(env, Demonstrator(task, not correct, rng, cfg), cfg.episode_length, env_seed)
            same = np.array_equal(ep["action"], plan["action"]) and np.array_equal(ep["next_success"], plan["next_success"])
            if not same:
                raise RuntimeError(f"episode {index}: the rendered rollout differs from its check (non-deterministic env)")
            if attempt:
                log.info("episode %d: verified on attempt %d", index, attempt + 1)
            return DemoEpisode(
                images=ep["images"],
                state=ep["state"],
                action=ep["action"],
                success=correct,
                task=task.description,
                state_names=STATE_NAMES,
                action_names=ACTION_NAMES,
                extras={NEXT_SUCCESS_KEY: ep["next_success"][:, None]},
            )
        log.info("episode %d (%s): attempt %d not verified, trying another seed", index,
                 "correct" if correct else "failed", attempt + 1)
    kind = "succeed" if correct else "fail"
    raise RuntimeError(
        f"{task.name}: episode {index} did not {kind} as scripted in {cfg.max_attempts} attempts "
        f"(episode_length={cfg.episode_length}); a correct demonstration may need a longer --episode-length"
    )


def iter_episodes(env: SimTaskEnv, cfg: RecordConfig) -> Iterator[DemoEpisode]:
    for i, correct in enumerate(episode_plan(cfg.n_correct, cfg.n_failed)):
        yield record_episode(env, cfg, i, correct)


def sim_features(image_size: int) -> dict:
    return demo_features(
        (image_size, image_size),
        state_dim=len(STATE_NAMES),
        action_dim=len(ACTION_NAMES),
        state_names=STATE_NAMES,
        action_names=ACTION_NAMES,
        extras={NEXT_SUCCESS_KEY: ("int64", (1,))},
    )


def make_sim_demos(cfg: RecordConfig, repo_id: str, root: str | Path, overwrite: bool = False) -> Path:
    """Record ``cfg`` into the LeRobot dataset ``repo_id`` at ``root``; returns ``root``."""
    task = get_task(cfg.task)
    root = Path(root)
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root} already exists; pass --overwrite to replace it")
    n = cfg.n_correct + cfg.n_failed
    start = time.perf_counter()
    with SimTaskEnv(task, image_size=cfg.image_size, max_episode_steps=cfg.episode_length) as env:
        write_demo_dataset(
            iter_episodes(env, cfg),
            repo_id=repo_id,
            root=root,
            fps=FPS,
            features=sim_features(cfg.image_size),
            robot_type=ROBOT_TYPE,
            overwrite=overwrite,
            total=n,
            desc=f"recording {task.name}",
        )
    elapsed = time.perf_counter() - start
    log.info("recorded %d episodes of %s in %.1f s (%.2f s/episode)", n, task.name, elapsed, elapsed / n)
    return root
