"""Closed-loop evaluation: the ``progressor_sim`` env plugin and ``evaluate_policy`` (stock lerobot-eval).

One tiny sim dataset (2 failed demonstrations of 10 steps, 32x32 images) and a 1-step ACT
checkpoint trained on it with the real ``lerobot-train`` are shared by all tests of this module.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

pytestmark = pytest.mark.slow

TASK = "drawer-open"
IMAGE_SIZE = 32
EPISODE_LENGTH = 10
RECORD_SEED = 0
CHUNK = 5  # chunk_size = n_action_steps of the tiny ACT


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    from progressor_lerobot.sim.record import RecordConfig, make_sim_demos

    root = tmp_path_factory.mktemp("eval_env") / "ds"
    cfg = RecordConfig(
        task=TASK, n_correct=0, n_failed=2, episode_length=EPISODE_LENGTH, image_size=IMAGE_SIZE, seed=RECORD_SEED
    )
    make_sim_demos(cfg, "local/eval_env_test", root)
    return root


@pytest.fixture(scope="module")
def dataset(dataset_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/eval_env_test", root=dataset_root)


@pytest.fixture(scope="module")
def checkpoint(dataset_root) -> Path:
    out = dataset_root.parent / "train"
    cmd = [
        str(Path(sys.executable).parent / "lerobot-train"),
        "--dataset.repo_id=local/eval_env_test",
        f"--dataset.root={dataset_root}",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--policy.latent_dim=8",
        f"--policy.chunk_size={CHUNK}",
        f"--policy.n_action_steps={CHUNK}",
        "--wandb.enable=false",
        "--num_workers=0",
        "--batch_size=2",
        "--steps=1",
        "--save_freq=1",
        f"--output_dir={out}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    path = out / "checkpoints" / "000001" / "pretrained_model"
    assert (path / "model.safetensors").is_file()
    return path


def _make_vec_env(**kwargs):
    import lerobot_env_progressor_sim  # noqa: F401  (what lerobot's CLIs import as a plugin)
    from lerobot.envs import make_env, make_env_config

    cfg = make_env_config("progressor_sim", task=TASK, image_size=IMAGE_SIZE, episode_length=EPISODE_LENGTH, **kwargs)
    envs = make_env(cfg, n_envs=1, use_async_envs=False)
    return cfg, envs["progressor_sim"][0]


def test_env_features_and_observations_match_the_dataset(dataset):
    """Names, shapes, dtypes and value range of what the policy sees equal the dataset loader's."""
    from lerobot.utils.feature_utils import dataset_to_policy_features
    from lerobot.envs import env_to_policy_features, preprocess_observation

    cfg, vec = _make_vec_env()
    try:
        assert isinstance(vec, gym.vector.SyncVectorEnv)
        assert vec.call("_max_episode_steps") == (EPISODE_LENGTH,)
        assert vec.call("task_description") == ("open the drawer",)

        expected = {
            k: (ft.type, tuple(ft.shape))
            for k, ft in dataset_to_policy_features(dataset.meta.features).items()
            if k.startswith("observation.") or k == "action"
        }
        got = {k: (ft.type, tuple(ft.shape)) for k, ft in env_to_policy_features(cfg).items()}
        assert got == expected
        assert set(got) == {"observation.images.fixed", "observation.images.wrist", "observation.state", "action"}

        obs, _ = vec.reset(seed=[0])
        env_obs = preprocess_observation(obs)
        frame = dataset[0]
        assert set(env_obs) == {k for k in frame if k.startswith("observation.")}
        for key, value in env_obs.items():
            assert value.shape == (1, *frame[key].shape), key
            assert value.dtype == frame[key].dtype == torch.float32, key
        for cam in ("fixed", "wrist"):
            img = env_obs[f"observation.images.{cam}"]
            assert img.shape == (1, 3, IMAGE_SIZE, IMAGE_SIZE)
            assert 0.0 <= img.min() and img.max() <= 1.0 and img.max() > 0.1
    finally:
        vec.close()


def test_replaying_a_demonstration_reproduces_its_states_and_frames(dataset):
    """Same seed + the dataset's actions -> the dataset's states exactly and its frames up to codec loss."""
    from lerobot.envs import preprocess_observation
    from progressor_lerobot.sim.record import episode_env_seed

    env_seed = episode_env_seed(RECORD_SEED, 0, 0)  # episode 0, first attempt (failed demos verify at once)
    _, vec = _make_vec_env(seed_offset=0)  # 0: the recorder's own seed space, for this check only
    try:
        obs, info = vec.reset(seed=[env_seed])
        assert int(info["env_seed"][0]) == env_seed
        errors, flipped_errors = [], []
        for t in range(EPISODE_LENGTH):
            frame = dataset[t]
            assert int(frame["episode_index"]) == 0
            env_obs = preprocess_observation(obs)
            np.testing.assert_allclose(env_obs["observation.state"][0], frame["observation.state"], atol=1e-5)
            for cam in ("fixed", "wrist"):
                img, ref = env_obs[f"observation.images.{cam}"][0], frame[f"observation.images.{cam}"]
                errors.append(float((img - ref).abs().mean()))
                flipped_errors.append(float((img.flip(1, 2) - ref).abs().mean()))
            obs, *_ = vec.step(frame["action"].numpy()[None])
        # Codec loss only; a camera that were flipped, swapped or scaled would be far off.
        assert max(errors) < 0.06, errors
        assert max(errors) < 0.5 * min(flipped_errors), (errors, flipped_errors)
    finally:
        vec.close()


def test_evaluation_seeds_are_offset_past_every_recorder_seed():
    from progressor_lerobot.evaluation import SEED_OFFSET
    from progressor_lerobot.sim.record import episode_env_seed

    recorder_seeds = [episode_env_seed(s, e, a) for s in (0, 1, 7) for e in range(40) for a in range(3)]
    assert max(recorder_seeds) < 2**32 <= SEED_OFFSET
    _, vec = _make_vec_env()
    try:
        _, info = vec.reset(seed=[1000])
        assert int(info["env_seed"][0]) == SEED_OFFSET + 1000
    finally:
        vec.close()


class _ScriptedSuccess(gym.Env):
    """Reports success at the steps in ``success_steps``; truncates after ``length`` steps."""

    observation_space = gym.spaces.Dict({"pixels": gym.spaces.Dict({"fixed": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)})})
    action_space = gym.spaces.Box(-1, 1, (4,), np.float32)

    def __init__(self, success_steps: set[int], length: int) -> None:
        self.success_steps, self.length, self.t, self.seeds = success_steps, length, 0, []

    def _obs(self):
        return {"pixels": {"fixed": np.full((8, 8, 3), self.t, np.uint8)}}

    def reset(self, *, seed=None, options=None):
        self.t = 0
        self.seeds.append(seed)
        return self._obs(), {"is_success": False}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, self.t >= self.length, {"is_success": self.t in self.success_steps}


@pytest.mark.parametrize(
    ("success_at", "success_steps", "expected"),
    [
        ("any_step", {2}, [(False, False), (True, True)]),  # ends at the first success
        ("last_step", {2}, [(False, False), (False, False), (False, False), (False, False)]),
        ("last_step", {4}, [(False, False), (False, False), (False, False), (True, False)]),
    ],
)
def test_success_criterion(success_at, success_steps, expected):
    from lerobot_env_progressor_sim.gym_env import EvalSimTask

    inner = _ScriptedSuccess(success_steps, length=4)
    env = EvalSimTask(inner, seed_offset=10, success_at=success_at, video_camera="fixed")
    env.reset(seed=5)
    assert inner.seeds == [15]
    got = []
    for _ in expected:
        _, _, terminated, _, info = env.step(np.zeros(4, np.float32))
        got.append((info["is_success"], terminated))
        assert env.render()[0, 0, 0] == inner.t  # the video frame is the last observed one
    assert got == expected


def test_rollout_executes_action_chunks_open_loop(checkpoint):
    """lerobot-eval's own rollout through the plugin: one policy forward per n_action_steps steps."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs import make_env_pre_post_processors
    from lerobot.policies import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout

    cfg, vec = _make_vec_env()
    try:
        policy_cfg = PreTrainedConfig.from_pretrained(checkpoint)
        policy_cfg.pretrained_path = checkpoint
        assert policy_cfg.n_action_steps == CHUNK and policy_cfg.temporal_ensemble_coeff is None
        policy = make_policy(policy_cfg, env_cfg=cfg)
        policy.eval()
        pre, post = make_pre_post_processors(
            policy_cfg, pretrained_path=checkpoint, preprocessor_overrides={"device_processor": {"device": "cpu"}}
        )
        env_pre, env_post = make_env_pre_post_processors(cfg, policy_cfg)
        calls = []
        policy.model.register_forward_hook(lambda *_: calls.append(1))
        data = rollout(vec, policy, env_pre, env_post, pre, post, seeds=[1000])
        assert data["action"].shape == (1, EPISODE_LENGTH, 4)
        assert len(calls) == -(-EPISODE_LENGTH // CHUNK)  # ceil: a new chunk every CHUNK steps
        assert data["done"][0, -1] and not data["done"][0, :-1].any()  # ran the full episode length
    finally:
        vec.close()


class _ExpertPolicy(torch.nn.Module):
    """Meta-World's scripted expert behind the policy interface lerobot-eval's rollout calls."""

    def __init__(self, vec: gym.vector.SyncVectorEnv) -> None:
        from progressor_lerobot.sim.tasks import get_task

        super().__init__()
        self.vec, self.expert = vec, get_task(TASK).make_expert()

    def reset(self) -> None:
        pass

    def select_action(self, observation: dict) -> torch.Tensor:
        raw = self.vec.envs[0].get_wrapper_attr("raw_observation")
        return torch.as_tensor(self.expert.get_action(raw), dtype=torch.float32)[None]


def test_rollout_reports_the_envs_success():
    """A successful rollout (the scripted expert) is a success in lerobot-eval's rollout, ending early."""
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import rollout
    import lerobot_env_progressor_sim  # noqa: F401
    from lerobot.envs import make_env, make_env_config

    cfg = make_env_config("progressor_sim", task=TASK, image_size=IMAGE_SIZE, episode_length=200)
    vec = make_env(cfg, n_envs=1)["progressor_sim"][0]
    try:
        env_identity = PolicyProcessorPipeline(steps=[])

        def identity(x):
            return x

        data = rollout(vec, _ExpertPolicy(vec), env_identity, env_identity, identity, identity, seeds=[1000])
        n_steps = data["done"].shape[1]
        assert n_steps < 200  # any_step: the episode ended at the first success
        assert data["success"][0, -1] and not data["success"][0, :-1].any()
    finally:
        vec.close()


def test_evaluate_policy_runs_stock_lerobot_eval(checkpoint, tmp_path):
    from progressor_lerobot.evaluation import SEED_OFFSET, evaluate_policy

    result = evaluate_policy(
        checkpoint, TASK, n_episodes=2, seed=1000, output_dir=tmp_path / "eval", episode_length=EPISODE_LENGTH
    )
    assert result["n_episodes"] == 2
    assert 0.0 <= result["success_rate"] <= 1.0
    assert result["success_rate"] == result["n_success"] / 2
    assert [ep["seed"] for ep in result["per_episode"]] == [1000, 1001]
    assert [ep["env_seed"] for ep in result["per_episode"]] == [SEED_OFFSET + 1000, SEED_OFFSET + 1001]
    assert all(isinstance(ep["success"], bool) for ep in result["per_episode"])
    assert len(result["video_paths"]) == 2
    assert all(Path(p).is_file() and Path(p).stat().st_size > 0 for p in result["video_paths"])
    info = json.loads(Path(result["eval_info_path"]).read_text())
    assert info["overall"]["n_episodes"] == 2
    assert info["overall"]["pc_success"] == pytest.approx(100 * result["success_rate"])
    log = Path(result["log_path"]).read_text()
    # Image size came from the checkpoint (the dataset's), not from a flag.
    assert f"{IMAGE_SIZE}x{IMAGE_SIZE} images (the policy checkpoint)" in log
    assert "--env.image_size" not in " ".join(result["command"])


def test_episode_length_and_image_size_are_read_from_the_checkpoint(checkpoint, dataset_root):
    from lerobot_env_progressor_sim.checkpoint import read_checkpoint

    spec = read_checkpoint(checkpoint)
    assert spec.image_size == IMAGE_SIZE
    assert spec.episode_length == EPISODE_LENGTH
    assert spec.dataset_root == dataset_root.resolve()
    assert (spec.state_dim, spec.action_dim, spec.n_action_steps) == (8, 4, CHUNK)


def test_bad_inputs(checkpoint, tmp_path, monkeypatch):
    import draccus
    import lerobot_env_progressor_sim  # noqa: F401
    from lerobot.configs.eval import EvalPipelineConfig
    from progressor_lerobot.evaluation import evaluate_policy

    valid = "['drawer-close', 'drawer-open', 'pick-place', 'push-block']"
    with pytest.raises(ValueError, match="unknown sim task 'drawer-opne'.*" + valid.replace("[", r"\[")):
        evaluate_policy(checkpoint, "drawer-opne", 1, output_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match="lacks.*model.safetensors.*did you mean"):
        evaluate_policy(checkpoint.parent, TASK, 1, output_dir=tmp_path)

    # What lerobot-eval parses: an unknown task names the valid ones.
    monkeypatch.setattr(sys, "argv", ["lerobot-eval"])
    with pytest.raises(draccus.utils.ParsingError) as err:
        draccus.parse(EvalPipelineConfig, args=["--env.type=progressor_sim", "--env.task=drawer-opne"])
    cause = err.value.__cause__
    while cause is not None and not isinstance(cause, ValueError):
        cause = cause.__cause__
    assert cause is not None and "expected one of " + valid in str(cause)

    # An image size other than the policy's is refused, naming both.
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", f"--policy.path={checkpoint}"])
    from lerobot.envs import make_env_config

    with pytest.raises(ValueError, match=f"image_size=64 but policy .* trained on {IMAGE_SIZE}x{IMAGE_SIZE}"):
        make_env_config("progressor_sim", task=TASK, image_size=64)
