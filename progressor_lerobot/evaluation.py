"""Closed-loop evaluation of a trained policy in its sim task, through the stock ``lerobot-eval``.

:func:`evaluate_policy` runs ``lerobot-eval --env.type=progressor_sim`` (the env plugin under
``envs/``) in a subprocess and parses the ``eval_info.json`` it writes, so that what the benchmark
reports is exactly what a user gets from the CLI.

Seeds. ``lerobot-eval --seed S`` resets episode ``i`` with seed ``S + i``; the plugin seeds
Meta-World with ``2**32 + S + i``. Every demonstration the recorder writes (any ``--seed``) uses a
32-bit seed, so evaluation rollouts never start from a training configuration. Within the
evaluation space, keep tuning and reporting apart: :data:`VALIDATION_SEED_START` (0) for choices
such as omega or training steps, :data:`TEST_SEED_START` (1000, LeRobot's default) for the
reported success rates; both ranges stay disjoint while ``n_episodes <= 1000``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

ENV_TYPE = "progressor_sim"
# Meta-World seed = SEED_OFFSET + lerobot-eval seed (the plugin's default seed_offset).
SEED_OFFSET = 2**32
VALIDATION_SEED_START = 0
TEST_SEED_START = 1000


def _lerobot_eval_command() -> list[str]:
    """The stock CLI of the running interpreter's environment (``python -m`` if it is not on disk)."""
    script = Path(sys.executable).parent / "lerobot-eval"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "lerobot.scripts.lerobot_eval"]


def _flag(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return "null" if value is None else str(value)


def eval_command(
    policy_path: str | Path,
    task: str,
    n_episodes: int,
    seed: int,
    output_dir: str | Path,
    *,
    batch_size: int = 1,
    device: str = "cpu",
    image_size: int | None = None,
    episode_length: int | None = None,
    success_at: str = "any_step",
    policy_overrides: Mapping[str, Any] | None = None,
    extra_args: Sequence[str] = (),
) -> list[str]:
    """The ``lerobot-eval`` command line :func:`evaluate_policy` runs (see there for the arguments)."""
    cmd = [
        *_lerobot_eval_command(),
        f"--policy.path={policy_path}",
        f"--env.type={ENV_TYPE}",
        f"--env.task={task}",
        f"--env.success_at={success_at}",
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={batch_size}",
        f"--seed={seed}",
        f"--policy.device={device}",
        f"--output_dir={output_dir}",
    ]
    if image_size is not None:
        cmd.append(f"--env.image_size={image_size}")
    if episode_length is not None:
        cmd.append(f"--env.episode_length={episode_length}")
    cmd += [f"--policy.{k}={_flag(v)}" for k, v in (policy_overrides or {}).items()]
    cmd += list(extra_args)
    return cmd


def parse_eval_info(eval_info: dict, seed: int | None, n_episodes: int) -> dict:
    """Success rate, per-episode outcomes and video paths from lerobot-eval's ``eval_info.json``."""
    tasks = eval_info.get("per_task") or []
    if len(tasks) != 1:
        raise ValueError(f"expected one evaluated task in eval_info.json, found {len(tasks)}")
    metrics = tasks[0]["metrics"]
    successes = [bool(s) for s in metrics["successes"]]
    if len(successes) != n_episodes:
        raise ValueError(f"eval_info.json has {len(successes)} episodes, expected {n_episodes}")
    per_episode = [
        {
            "episode": i,
            # lerobot-eval seeds episode i with seed + i (batches are consecutive seed ranges).
            "seed": None if seed is None else seed + i,
            "env_seed": None if seed is None else SEED_OFFSET + seed + i,
            "success": ok,
            "sum_reward": float(metrics["sum_rewards"][i]),
            "max_reward": float(metrics["max_rewards"][i]),
        }
        for i, ok in enumerate(successes)
    ]
    overall = eval_info.get("overall", {})
    return {
        "success_rate": sum(successes) / len(successes),
        "n_success": sum(successes),
        "n_episodes": len(successes),
        "per_episode": per_episode,
        "video_paths": list(metrics.get("video_paths") or []),
        "eval_s": overall.get("eval_s"),
    }


def evaluate_policy(
    policy_path: str | Path,
    task: str,
    n_episodes: int,
    seed: int = TEST_SEED_START,
    *,
    output_dir: str | Path,
    batch_size: int = 1,
    device: str = "cpu",
    image_size: int | None = None,
    episode_length: int | None = None,
    success_at: str = "any_step",
    policy_overrides: Mapping[str, Any] | None = None,
    extra_args: Sequence[str] = (),
    timeout_s: float | None = None,
) -> dict:
    """Roll ``policy_path`` out ``n_episodes`` times in sim ``task`` with the stock ``lerobot-eval``.

    Args:
        policy_path: a ``pretrained_model`` folder written by ``lerobot-train`` (ACT, RWR-ACT, ...).
        task: a sim task name (``drawer-open``, ``drawer-close``, ``push-block``, ``pick-place``).
        n_episodes: number of rollouts; episode ``i`` uses seed ``seed + i`` (see module docstring).
        seed: first evaluation seed: :data:`TEST_SEED_START` for reported numbers,
            :data:`VALIDATION_SEED_START` for tuning.
        output_dir: where lerobot-eval writes ``eval_info.json``, ``videos/`` (up to 10 rollouts,
            fixed camera) and where ``eval.log`` keeps its output. A stale ``eval_info.json`` is
            removed first, so what is parsed is always this run's.
        batch_size: parallel envs (``--eval.batch_size``); 1 runs them one after the other.
        image_size / episode_length: ``None`` takes them from the checkpoint and its training
            dataset (the plugin's defaults); pass values only to override.
        success_at: ``any_step`` (Meta-World's criterion, the episode ends at success) or
            ``last_step`` (successful at the end of the full episode, the recorder's check).
        policy_overrides: inference-time policy settings, e.g. ``{"n_action_steps": 30}``.
        extra_args: further ``lerobot-eval`` flags, passed unchanged.
        timeout_s: kill lerobot-eval after this many seconds.

    Returns:
        ``success_rate`` (fraction in [0, 1]), ``n_success``, ``n_episodes``, ``per_episode``
        (episode, seed, env_seed, success, sum_reward, max_reward), ``video_paths``,
        ``eval_info_path``, ``log_path``, ``command`` and ``wall_s``.
    """
    from progressor_lerobot.sim.tasks import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown sim task {task!r}; expected one of {sorted(TASKS)}")
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    from lerobot_env_progressor_sim.checkpoint import check_checkpoint_dir

    policy_path = check_checkpoint_dir(policy_path).resolve()
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    info_path = output_dir / "eval_info.json"
    info_path.unlink(missing_ok=True)
    shutil.rmtree(output_dir / "videos", ignore_errors=True)

    cmd = eval_command(
        policy_path,
        task,
        n_episodes,
        seed,
        output_dir,
        batch_size=batch_size,
        device=device,
        image_size=image_size,
        episode_length=episode_length,
        success_at=success_at,
        policy_overrides=policy_overrides,
        extra_args=extra_args,
    )
    env = {**os.environ}
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("HF_HUB_OFFLINE", "1")
    log_path = output_dir / "eval.log"
    log.info("evaluating %s on %s: %d episodes from seed %d (log: %s)", policy_path, task, n_episodes, seed, log_path)
    start = time.perf_counter()
    with open(log_path, "w") as log_file:
        proc = subprocess.run(cmd, stdout=log_file, stderr=subprocess.STDOUT, env=env, timeout=timeout_s)
    wall_s = time.perf_counter() - start
    if proc.returncode != 0 or not info_path.is_file():
        tail = "".join(log_path.read_text(errors="replace").splitlines(keepends=True)[-25:])
        raise RuntimeError(
            f"lerobot-eval exited with code {proc.returncode} (command: {' '.join(cmd)}); "
            f"last lines of {log_path}:\n{tail}"
        )
    result = parse_eval_info(json.loads(info_path.read_text()), seed, n_episodes)
    result.update(
        eval_info_path=str(info_path),
        log_path=str(log_path),
        command=cmd,
        wall_s=wall_s,
        task=task,
        policy_path=str(policy_path),
    )
    log.info("%s on %s: %d/%d successful (%.0f s)", policy_path.parent.name, task, result["n_success"], n_episodes, wall_s)
    return result
