"""RWR-ACT plugin: the weighted loss against stock ACT and the formula, the reward's path through the
processors, start-up and bad-input errors, the `lerobot` shim and presets, and a real lerobot-train run
whose checkpoint the stock lerobot-eval rolls out in the progressor_sim env plugin."""

from __future__ import annotations

import copy
import functools
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.act.processor_act import make_act_pre_post_processors
from lerobot_policy_rwr_act import PRESETS_DIR, RWRACTConfig, RWRACTPolicy, make_rwr_act_pre_post_processors
from lerobot_policy_rwr_act.cli import ShimError, main, translate
from lerobot_policy_rwr_act.modeling_rwr_act import check_reward_column, load_reward_table, reward_weights

B, CHUNK, D = 4, 5, 3
REWARD = "reward.progressor"
TINY = dict(
    dim_model=32, n_heads=2, dim_feedforward=64, n_encoder_layers=1, n_decoder_layers=1,
    n_vae_encoder_layers=1, latent_dim=8, chunk_size=CHUNK, n_action_steps=CHUNK,
    pretrained_backbone_weights=None, device="cpu",
)
FEATURES = dict(
    input_features={
        "observation.images.fixed": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
    },
    output_features={"action": PolicyFeature(FeatureType.ACTION, (D,))},
)
BIN = Path(sys.executable).parent


@functools.cache
def _templates() -> tuple[ACTPolicy, RWRACTPolicy]:
    torch.manual_seed(0)
    act = ACTPolicy(ACTConfig(**TINY, **FEATURES))
    rwr = RWRACTPolicy(RWRACTConfig(**TINY, **FEATURES))
    rwr.load_state_dict(act.state_dict())
    return act, rwr


def _policies(omega: float) -> tuple[ACTPolicy, RWRACTPolicy]:
    """A stock ACT and an RWR-ACT with identical weights (copies: building ACT's ResNet is slow)."""
    act, rwr = (copy.deepcopy(p) for p in _templates())
    rwr.config.omega = omega
    return act.train(), rwr.train()


def _batch(reward=None) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    pad = torch.zeros(B, CHUNK, dtype=torch.bool)
    pad[1, 3:] = True  # padding at an episode's end, as the dataset produces it
    pad[3, 1:] = True
    return {
        "observation.images.fixed": torch.rand(B, 3, 32, 32, generator=g),
        "observation.state": torch.randn(B, 4, generator=g),
        "action": torch.randn(B, CHUNK, D, generator=g),
        "action_is_pad": pad,
        REWARD: torch.tensor([0.0, 0.5, 1.0, -2.0]) if reward is None else reward,
    }


def _forward(policy, batch, seed=7):
    """forward() with the VAE's and dropout's randomness fixed, and ACT's raw outputs captured."""
    captured = {}

    def hook(_module, _inputs, output):
        actions_hat, (mu, log_sigma_x2) = output
        actions_hat.retain_grad()
        captured.update(actions_hat=actions_hat, mu=mu, log_sigma_x2=log_sigma_x2)

    handle = policy.model.register_forward_hook(hook)
    torch.manual_seed(seed)
    try:
        loss, loss_dict = policy.forward(batch)
    finally:
        handle.remove()
    return loss, loss_dict, captured


def test_omega_zero_is_stock_act_bit_for_bit():
    act, rwr = _policies(omega=0.0)
    batch = _batch()
    stock_loss, stock_dict, _ = _forward(act, dict(batch))
    loss, loss_dict, _ = _forward(rwr, dict(batch))
    assert torch.equal(loss, stock_loss)
    assert loss_dict["l1_loss"] == stock_dict["l1_loss"] and loss_dict["kld_loss"] == stock_dict["kld_loss"]
    assert (loss_dict["rwr_w_mean"], loss_dict["rwr_w_min"], loss_dict["rwr_w_max"]) == (1.0, 1.0, 1.0)
    assert loss_dict["rwr_ess"] == pytest.approx(B)


def test_weighted_loss_matches_formula_and_logs_weight_stats():
    omega = 0.7
    _, rwr = _policies(omega=omega)
    batch = _batch()
    loss, loss_dict, out = _forward(rwr, batch)

    w = torch.exp(omega * batch[REWARD])
    err = (out["actions_hat"] - batch["action"]).abs()
    valid = (~batch["action_is_pad"]).unsqueeze(-1).float()
    n_valid = valid.sum() * D  # 4*5 - 2 - 4 = 14 valid steps, times D
    assert n_valid == 14 * D
    l1 = (w[:, None, None] * err * valid).sum() / n_valid
    kld = (-0.5 * (1 + out["log_sigma_x2"] - out["mu"].pow(2) - out["log_sigma_x2"].exp())).sum(-1).mean()
    expected = l1 + rwr.config.kl_weight * kld
    torch.testing.assert_close(loss, expected, rtol=1e-6, atol=1e-6)

    assert loss_dict["rwr_w_mean"] == pytest.approx(w.mean().item(), rel=1e-6)
    assert loss_dict["rwr_w_min"] == pytest.approx(np.exp(omega * -2.0), rel=1e-6)
    assert loss_dict["rwr_w_max"] == pytest.approx(np.exp(omega * 1.0), rel=1e-6)
    assert loss_dict["rwr_ess"] == pytest.approx((w.sum() ** 2 / (w**2).sum()).item(), rel=1e-6)
    assert 1.0 < loss_dict["rwr_ess"] < B


def test_gradient_of_each_sample_scales_with_its_weight():
    omega = 0.7
    _, flat = _policies(omega=0.0)
    _, weighted = _policies(omega=omega)
    batch = _batch()
    grads = []
    for policy in (flat, weighted):
        loss, _, out = _forward(policy, dict(batch))
        loss.backward()
        grads.append(out["actions_hat"].grad)
    w = torch.exp(omega * batch[REWARD])
    torch.testing.assert_close(grads[1], w[:, None, None] * grads[0], rtol=1e-6, atol=1e-9)
    assert grads[0][3, 1:].abs().sum() == 0  # padded steps get no gradient
    assert (grads[0][0] != 0).all()


def test_weight_options_standardise_clip_normalise():
    r = torch.tensor([0.0, 1.0, 2.0, 3.0])
    cfg = RWRACTConfig(**TINY, omega=1.0, standardize_reward=True, reward_mean=1.0, reward_std=2.0)
    torch.testing.assert_close(reward_weights(r, cfg), torch.exp((r - 1.0) / 2.0))
    cfg = RWRACTConfig(**TINY, omega=1.0, min_weight=2.0, max_weight=5.0)
    torch.testing.assert_close(reward_weights(r, cfg), torch.tensor([2.0, np.e, 5.0, 5.0]))
    cfg = RWRACTConfig(**TINY, omega=1.0, normalize_weights=True)
    w = reward_weights(r, cfg)
    assert w.mean().item() == pytest.approx(1.0) and w[3] / w[0] == pytest.approx(np.exp(3.0), rel=1e-5)


def test_bad_rewards_in_batch_are_errors_not_nan_losses():
    _, rwr = _policies(omega=0.1)
    with pytest.raises(ValueError, match="1 of 4 rewards .* NaN"):
        rwr.forward(_batch(reward=torch.tensor([0.0, float("nan"), 1.0, 0.0])))
    _, rwr0 = _policies(omega=0.0)  # exp(0 * nan) is nan too: omega = 0 must not hide it
    with pytest.raises(ValueError, match="NaN"):
        rwr0.forward(_batch(reward=torch.tensor([0.0, 0.0, float("inf"), 0.0])))
    with pytest.raises(ValueError, match="one reward per sample"):
        rwr.forward(_batch(reward=torch.zeros(B, CHUNK)))
    batch = _batch()
    del batch[REWARD]
    with pytest.raises(KeyError, match="has no 'reward.progressor'"):
        rwr.forward(batch)


def test_start_up_check_names_the_reward_columns_the_dataset_has():
    cfg = RWRACTConfig(**TINY, reward_key="reward.typo")
    meta = SimpleNamespace(features={"action": {}, "reward.progressor": {}, "reward.vip": {}}, root="/data/x",
                           stats={"reward.progressor": {"mean": np.array([0.25]), "std": np.array([0.5])}})
    with pytest.raises(ValueError, match=r"'reward.typo' is not a column of /data/x.*\['reward.progressor', 'reward.vip'\]"):
        check_reward_column(cfg, meta)
    with pytest.raises(ValueError, match="Reward columns in this dataset: none"):
        check_reward_column(cfg, SimpleNamespace(features={"action": {}}, root="/data/y"))
    cfg = RWRACTConfig(**TINY, standardize_reward=True)
    check_reward_column(cfg, meta)
    assert (cfg.reward_mean, cfg.reward_std) == (0.25, 0.5)
    with pytest.raises(ValueError, match="standardize_reward needs reward_mean"):
        RWRACTPolicy(RWRACTConfig(**TINY, **FEATURES, standardize_reward=True))


def _fake_dataset(root: Path, reward: np.ndarray) -> SimpleNamespace:
    """Just enough of a LeRobot dataset (one data parquet file, metadata) for the reward look-ups."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table({"index": np.arange(len(reward))[::-1].copy(), REWARD: reward[::-1].copy()}),
                   root / "data" / "chunk-000" / "file-000.parquet")
    return SimpleNamespace(features={"action": {}, REWARD: {}}, root=root, stats={})


def test_reward_by_frame_index_when_a_stock_preprocessor_dropped_it(tmp_path):
    """--resume and --policy.path rebuild LeRobot's stock preprocessor: the policy then looks the
    reward up by the batch's frame index in the table it read from the dataset at start-up."""
    reward = np.linspace(-1, 1, 10).astype(np.float32)
    meta = _fake_dataset(tmp_path, reward)
    act, _ = _policies(omega=0.0)
    rwr = RWRACTPolicy(RWRACTConfig(**TINY, **FEATURES, omega=0.7), dataset_meta=meta)
    rwr.load_state_dict(act.state_dict())
    assert "_reward_table" not in rwr.state_dict() and len(rwr.state_dict()) == len(act.state_dict())
    batch = _batch()
    index = torch.tensor([9, 0, 4, 5])
    batch[REWARD] = torch.from_numpy(reward[index.numpy()])
    carried, carried_dict, _ = _forward(rwr.train(), dict(batch))
    del batch[REWARD]
    batch["index"] = index
    looked_up, looked_up_dict, _ = _forward(rwr, batch)
    assert torch.equal(looked_up, carried) and looked_up_dict == carried_dict
    assert looked_up_dict["rwr_w_max"] == pytest.approx(np.exp(0.7), rel=1e-6)


def test_nan_reward_in_the_dataset_fails_at_start_up(tmp_path):
    reward = np.zeros(6, dtype=np.float32)
    reward[4] = np.nan
    with pytest.raises(ValueError, match=r"1 of 6 frames .* NaN or infinite 'reward.progressor' \(first at frame index 4\)"):
        load_reward_table(_fake_dataset(tmp_path, reward), REWARD)


def test_preprocessor_carries_the_reward_that_stock_act_drops():
    cfg = RWRACTConfig(**TINY, **FEATURES)
    stats = {
        "observation.images.fixed": {"mean": torch.zeros(3, 1, 1), "std": torch.ones(3, 1, 1)},
        "observation.state": {"mean": torch.zeros(4), "std": torch.ones(4)},
        "action": {"mean": torch.zeros(D), "std": torch.full((D,), 2.0)},
    }
    batch = _batch()
    stock_pre, _ = make_act_pre_post_processors(ACTConfig(**TINY, **FEATURES), stats)
    pre, _ = make_rwr_act_pre_post_processors(cfg, stats)
    assert REWARD not in stock_pre(dict(batch))
    out = pre(dict(batch))
    assert torch.equal(out[REWARD], batch[REWARD])
    torch.testing.assert_close(out["action"], batch["action"] / 2.0)  # the rest is ACT's processing
    # inference batches have no reward: nothing to carry, nothing breaks
    obs = {k: v for k, v in batch.items() if k.startswith("observation.")}
    assert REWARD not in pre(obs)


def test_shim_maps_hydra_style_onto_lerobot_train_flags(capsys):
    assert translate(["train", "policy=rwr_act", "dataset.root=/d", "policy.omega=0.1", "--steps=5"]) == [
        "--policy.type=rwr_act", "--dataset.root=/d", "--policy.omega=0.1", "--steps=5"]
    assert translate(["train", "preset=act_paper"]) == [f"--config_path={PRESETS_DIR / 'act_paper.yaml'}"]
    with pytest.raises(ShimError, match="unknown command 'eval'.*lerobot-eval"):
        translate(["eval", "policy.path=x"])
    with pytest.raises(ShimError, match="cannot read 'rwr_act': expected KEY=VALUE"):
        translate(["train", "rwr_act"])
    with pytest.raises(ShimError, match=r"unknown preset 'paper'; available presets: \['act_paper', 'rwr_act_paper'\]"):
        translate(["train", "preset=paper"])
    assert main(["record"]) == 2 and "lerobot-record" in capsys.readouterr().err
    assert main([]) == 2 and "missing command" in capsys.readouterr().err
    assert main(["--help"]) == 0 and "lerobot-eval" in capsys.readouterr().out
    assert main(["train", "policy=rwr_act", "steps=3", "--dry-run"]) == 0
    assert capsys.readouterr().out.strip() == "lerobot-train --policy.type=rwr_act --steps=3"
    assert (BIN / "lerobot").is_file()  # the console script is installed with the plugin


@pytest.mark.parametrize("preset, omega", [("rwr_act_paper", 0.1), ("act_paper", 0.0)])
def test_presets_parse_into_the_papers_hyperparameters(preset, omega):
    from lerobot.configs.train import TrainPipelineConfig

    flags = translate(["train", f"preset={preset}", "dataset.repo_id=local/x", "policy.device=cpu"])
    config_path = flags[0].removeprefix("--config_path=")
    cfg = TrainPipelineConfig.from_pretrained(config_path, cli_args=flags[1:])
    p = cfg.policy
    assert isinstance(p, RWRACTConfig) and cfg.batch_size == 64
    assert (p.chunk_size, p.n_action_steps, p.temporal_ensemble_coeff, p.optimizer_lr, p.omega) == (
        30, 30, None, 1e-5, omega)


# ---------------------------------------------------------------- end to end, through the real CLI

TRAIN_FLAGS = [
    "--policy.type=rwr_act", "--policy.device=cpu", "--policy.push_to_hub=false",
    "--policy.pretrained_backbone_weights=null", "--wandb.enable=false", "--num_workers=0",
    "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
    "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.n_vae_encoder_layers=1",
    "--policy.latent_dim=8", "--policy.chunk_size=4", "--policy.n_action_steps=4",
    "--batch_size=2", "--log_freq=1", "--seed=0",
]


@pytest.fixture(scope="module")
def annotated_dataset(tmp_path_factory):
    """A tiny sim dataset (so that lerobot-eval's progressor_sim env fits its checkpoints) plus a reward."""
    from progressor_lerobot.columns import frame_table, write_frame_columns
    from progressor_lerobot.sim.record import RecordConfig, make_sim_demos

    base = tmp_path_factory.mktemp("rwr") / "plain"
    # Failed demonstrations verify at any length; 16 frames of 32x32 keep it to a few seconds.
    cfg = RecordConfig(task="drawer-open", n_correct=0, n_failed=2, episode_length=16, image_size=32, seed=0)
    make_sim_demos(cfg, "local/rwr_tiny", base)
    frames = frame_table(base)
    reward = (frames["frame_index"].to_numpy() / 15.0).astype(np.float32)  # in [0, 1]
    annotated = base.parent / "annotated"
    write_frame_columns(base, {REWARD: reward}, output_root=annotated)
    return annotated


def _lerobot_train(dataset: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "HF_LEROBOT_HOME": str(out.parent / "hf")}
    cmd = [str(BIN / "lerobot-train"), "--dataset.repo_id=local/rwr_tiny", f"--dataset.root={dataset}",
           f"--output_dir={out}", *TRAIN_FLAGS, *extra]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)


@pytest.mark.slow
def test_lerobot_train_rwr_act_end_to_end(annotated_dataset, tmp_path):
    out = tmp_path / "run"
    done = _lerobot_train(annotated_dataset, out, "--steps=2", "--save_freq=2", "--policy.omega=0.5")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    log = done.stdout + done.stderr
    # the weights were applied and logged: rewards in [0, 1], omega 0.5 -> weights in [1, e^0.5]
    w_max = [float(line.split("rwr_w_max:")[1].split()[0]) for line in log.splitlines() if "rwr_w_max:" in line]
    assert len(w_max) == 2 and all(1.0 <= w <= np.exp(0.5) + 1e-3 for w in w_max), log[-2000:]

    model_dir = out / "checkpoints" / "000002" / "pretrained_model"
    assert (model_dir / "model.safetensors").is_file() and (model_dir / "policy_preprocessor.json").is_file()
    saved = json.loads((model_dir / "config.json").read_text())
    assert saved["type"] == "rwr_act" and saved["omega"] == 0.5 and saved["reward_key"] == REWARD

    from lerobot.policies.factory import make_pre_post_processors

    policy = RWRACTPolicy.from_pretrained(model_dir)
    assert isinstance(policy.config, RWRACTConfig) and policy.config.omega == 0.5
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    obs = {
        "observation.images.fixed": torch.rand(3, 32, 32),
        "observation.images.wrist": torch.rand(3, 32, 32),
        "observation.state": torch.randn(8),
    }
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, 4) and torch.isfinite(action).all()

    # The stock lerobot-eval loads it (--policy.path) and rolls it out in the progressor_sim env plugin.
    from progressor_lerobot.evaluation import evaluate_policy

    result = evaluate_policy(model_dir, "drawer-open", 1, seed=0, output_dir=tmp_path / "eval", episode_length=10,
                             timeout_s=240)
    assert result["n_episodes"] == 1 and result["success_rate"] in (0.0, 1.0)
    eval_log = Path(result["log_path"]).read_text()
    assert "Imported third-party plugin: lerobot_policy_rwr_act" in eval_log and "progressor_sim_rwr_act" in eval_log

    # --resume reloads LeRobot's stock preprocessor (it drops the reward); training goes on weighted.
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    resumed = subprocess.run(
        [str(BIN / "lerobot-train"), "--resume=true", f"--config_path={model_dir / 'train_config.json'}",
         "--steps=3", "--save_freq=3"], capture_output=True, text=True, env=env, timeout=240)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    step3 = [line for line in (resumed.stdout + resumed.stderr).splitlines() if "step:3 " in line]
    assert step3 and "rwr_w_max:" in step3[0], resumed.stderr[-2000:]
    assert (out / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors").is_file()


@pytest.mark.slow
def test_lerobot_train_refuses_a_reward_key_the_dataset_lacks(annotated_dataset, tmp_path):
    """Through the hydra-style `lerobot train` shim, which runs the real lerobot-train."""
    hydra = [a.removeprefix("--").replace("policy.type=", "policy=") for a in TRAIN_FLAGS]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "HF_LEROBOT_HOME": str(tmp_path / "hf")}
    done = subprocess.run(
        [str(BIN / "lerobot"), "train", "dataset.repo_id=local/rwr_tiny", f"dataset.root={annotated_dataset}",
         f"output_dir={tmp_path / 'run'}", *hydra, "steps=1", "policy.reward_key=reward.progresor"],
        capture_output=True, text=True, env=env, timeout=240)
    assert done.returncode != 0
    assert ("'reward.progresor' is not a column of" in done.stderr
            and "Reward columns in this dataset: ['reward.progressor']" in done.stderr), done.stderr[-2000:]
    assert not (tmp_path / "run" / "checkpoints").exists()
