"""Reward annotation: scripts/annotate_rewards.py, the annotator interface, Progressor / R3M / VIP annotators."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from progressor_lerobot.annotation.base import AnnotationError, AnnotatorOptions, goal_distance_reward
from progressor_lerobot.annotation.pipeline import AnnotateConfig, annotate_dataset
from progressor_lerobot.annotation.progressor import ProgressorAnnotator
from progressor_lerobot.columns import read_frame_columns, read_provenance
from progressor_lerobot.models.progressor import Progressor, ProgressorConfig, preprocess_frames
from progressor_lerobot.paths import PROJECT_ROOT
from progressor_lerobot.synthetic import make_synthetic_dataset

REPO = "local/annotate_test"
N_CORRECT, N_FAILED, LENGTH = 2, 1, 5
TOTAL = (N_CORRECT + N_FAILED) * LENGTH
PROGRESSOR_COLUMNS = ["reward.progressor", "reward.progressor.mu", "reward.progressor.sigma"]


def _load_cli():
    spec = importlib.util.spec_from_file_location("annotate_rewards", PROJECT_ROOT / "scripts" / "annotate_rewards.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


cli = _load_cli()


def tree_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (the dataset's exact bytes)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def run_cli(*args: str) -> int:
    return cli.main([*args, "--no-progress"])


@pytest.fixture(scope="module")
def base_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("src") / "annotate_test"
    make_synthetic_dataset(root, REPO, n_correct=N_CORRECT, n_failed=N_FAILED, length=LENGTH, image_size=32, seed=3)
    return root


@pytest.fixture
def dataset(base_dataset, tmp_path) -> Path:
    """A private copy of the tiny dataset for a test that writes to it."""
    root = tmp_path / "annotate_test"
    shutil.copytree(base_dataset, root)
    return root


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    """Random-weight checkpoints in each accepted layout."""
    from progressor_lerobot.models.r3m import R3M
    from progressor_lerobot.models.vip import VIP

    d = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    out = {"metaworld_pth": d / "progressor_metaworld.pth"}
    # The official Meta-World layout: {'state_dict': ...} with the release's key names.
    torch.save({"state_dict": Progressor("metaworld").state_dict(), "optim_state_dict": {}}, out["metaworld_pth"])
    for name, seed in (("tiny_a", 1), ("tiny_b", 2)):
        torch.manual_seed(seed)
        out[name] = d / name
        Progressor(ProgressorConfig.tiny()).save_pretrained(out[name])
    torch.manual_seed(3)
    out["r3m"] = R3M(18, image_size=32).save_pretrained(d / "r3m")
    out["vip"] = VIP(18, hidden_dim=32, image_size=32).save_pretrained(d / "vip")
    nan_model = Progressor(ProgressorConfig.tiny())
    with torch.no_grad():
        nan_model.fc_mu.bias.fill_(float("nan"))
    out["nan"] = d / "nan"
    nan_model.save_pretrained(out["nan"])
    return out


def dataset_frames(root: Path, camera: str = "observation.images.fixed") -> torch.Tensor:
    """Every frame of ``camera`` as LeRobot's own loader decodes it: float (N, 3, H, W) in [0, 1]."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root)
    return torch.stack([ds[i][camera] for i in range(len(ds))])


@pytest.fixture(scope="module")
def base_frames(base_dataset) -> torch.Tensor:
    """The fixed camera's frames of the tiny dataset (every copy of it has the same videos)."""
    return dataset_frames(base_dataset)


# ---------------------------------------------------------------------------------------------
# Progressor: values, metadata, training
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def progressor_annotated(base_dataset, checkpoints, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("annotated") / "annotate_test"
    shutil.copytree(base_dataset, root)
    videos_before = {k: v for k, v in tree_hashes(root).items() if k.startswith("videos/")}
    assert run_cli("--repo", REPO, "--root", str(root), "--checkpoint", str(checkpoints["metaworld_pth"]),
                   "--batch-size", "4") == 0
    videos_after = {k: v for k, v in tree_hashes(root).items() if k.startswith("videos/")}
    assert videos_after == videos_before, "videos must be untouched"
    return root


def test_progressor_columns_equal_model_called_frame_by_frame(progressor_annotated, checkpoints):
    # LeRobot's loader on the annotated dataset itself: the videos still decode to the same frames.
    root = progressor_annotated
    cols = read_frame_columns(root, PROGRESSOR_COLUMNS)
    for name in PROGRESSOR_COLUMNS:
        assert cols[name].shape == (TOTAL,) and cols[name].dtype == np.float32
        assert np.isfinite(cols[name]).all()

    model = Progressor.from_official_checkpoint(checkpoints["metaworld_pth"])
    frames = preprocess_frames(dataset_frames(root), model.config.image_size)
    goal = frames[LENGTH - 1: LENGTH]  # final frame of episode 0, the first correct one
    expected_r, expected_mu, expected_sigma = [], [], []
    with torch.inference_mode():
        for ep in range(N_CORRECT + N_FAILED):
            # Each row is one triplet (o_0, o_j, o_goal) through the full model, encoder included.
            o_j = frames[ep * LENGTH:(ep + 1) * LENGTH]
            o_0 = o_j[:1].expand_as(o_j)
            dist = model(o_0, o_j, goal.expand_as(o_j))
            expected_r += (dist.mean - 0.4 * dist.entropy()).tolist()
            expected_mu += dist.mean.tolist()
            expected_sigma += dist.stddev.tolist()
        np.testing.assert_allclose(model.reward(o_0, o_j, goal.expand_as(o_j), alpha=0.4), expected_r[-LENGTH:],
                                   atol=1e-5)
    np.testing.assert_allclose(cols["reward.progressor"], expected_r, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(cols["reward.progressor.mu"], expected_mu, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(cols["reward.progressor.sigma"], expected_sigma, rtol=1e-4, atol=1e-4)


def test_progressor_metadata_stats_and_provenance(progressor_annotated, checkpoints):
    root = progressor_annotated
    info = json.loads((root / "meta" / "info.json").read_text())
    stats = json.loads((root / "meta" / "stats.json").read_text())
    values = read_frame_columns(root, PROGRESSOR_COLUMNS)
    for name in PROGRESSOR_COLUMNS:
        assert info["features"][name]["dtype"] == "float32"
        assert list(info["features"][name]["shape"]) == [1]
        assert stats[name]["mean"][0] == pytest.approx(float(values[name].mean()), abs=1e-5)
        assert stats[name]["min"][0] == pytest.approx(float(values[name].min()), abs=1e-6)

    prov = read_provenance(root)["reward.progressor"]
    assert prov["annotator"] == "progressor"
    assert prov["checkpoint_sha256"] == hashlib.sha256(checkpoints["metaworld_pth"].read_bytes()).hexdigest()
    assert prov["alpha"] == 0.4
    assert prov["camera"] == "observation.images.fixed"
    assert prov["goal"]["episode"] == 0 and prov["goal"]["frame"] == LENGTH - 1
    assert prov["tool_version"] and prov["time"]


@pytest.mark.slow
def test_annotated_dataset_loads_and_act_trains(progressor_annotated, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=progressor_annotated)
    item = ds[LENGTH + 2]
    assert "reward.progressor" in item and torch.isfinite(item["reward.progressor"]).all()

    lerobot_train = Path(sys.executable).parent / "lerobot-train"
    cmd = [str(lerobot_train), f"--dataset.repo_id={REPO}", f"--dataset.root={progressor_annotated}",
           "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--policy.pretrained_backbone_weights=null", "--policy.dim_model=32", "--policy.n_heads=2",
           "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
           "--policy.n_vae_encoder_layers=1", "--policy.latent_dim=8", "--policy.chunk_size=4",
           "--policy.n_action_steps=4", "--wandb.enable=false", "--num_workers=0", "--batch_size=2",
           "--steps=2", "--log_freq=1", "--save_checkpoint=false", f"--output_dir={tmp_path / 'train'}"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert "step:2 " in log and "End of training" in log, log[-3000:]


# ---------------------------------------------------------------------------------------------
# Encode once, atomicity, idempotence, coexistence
# ---------------------------------------------------------------------------------------------

def _counting_annotator(checkpoint: Path) -> tuple[ProgressorAnnotator, list[int]]:
    annotator = ProgressorAnnotator.load(str(checkpoint), torch.device("cpu"), AnnotatorOptions())
    counted: list[int] = []
    embed = annotator.model.embed

    def counting_embed(frames):
        counted.append(len(frames))
        return embed(frames)

    annotator.model.embed = counting_embed
    return annotator, counted


def test_every_frame_encoded_once_whatever_the_batch_size(dataset, checkpoints):
    results = []
    for batch_size in (1, 3, 64):
        annotator, counted = _counting_annotator(checkpoints["tiny_a"])
        cfg = AnnotateConfig(repo=REPO, root=dataset, batch_size=batch_size, progress=False)
        summary = annotate_dataset(cfg, annotator=annotator)
        assert sum(counted) == TOTAL + 1, batch_size  # every frame once, plus the goal
        assert max(counted) <= batch_size
        assert summary.frames == TOTAL and summary.episodes == N_CORRECT + N_FAILED
        results.append(read_frame_columns(dataset, ["reward.progressor"])["reward.progressor"])
    # The numbers do not depend on the batch size (eval mode: no batch statistics).
    for r in results[1:]:
        np.testing.assert_allclose(r, results[0], atol=1e-5)


def test_exception_mid_run_leaves_source_byte_identical(dataset, checkpoints):
    before = tree_hashes(dataset)
    annotator, counted = _counting_annotator(checkpoints["tiny_a"])
    inner = annotator.model.embed

    def failing_embed(frames):
        if len(counted) >= 3:
            raise RuntimeError("injected failure")
        return inner(frames)

    annotator.model.embed = failing_embed
    with pytest.raises(RuntimeError, match="injected failure"):
        annotate_dataset(AnnotateConfig(repo=REPO, root=dataset, batch_size=2, progress=False), annotator=annotator)
    assert len(counted) == 3  # it did fail mid-way, after some batches
    assert tree_hashes(dataset) == before
    assert not [p for p in dataset.parent.iterdir() if ".staging-" in p.name]
    assert not [t for t in threading.enumerate() if t.name == "frame-decoder"]  # the decoding thread stopped


def test_rerun_is_idempotent_and_two_columns_coexist(dataset, checkpoints):
    base = ["--repo", REPO, "--root", str(dataset)]
    assert run_cli(*base, "--checkpoint", str(checkpoints["tiny_a"])) == 0
    first = read_frame_columns(dataset, PROGRESSOR_COLUMNS)
    features_first = json.loads((dataset / "meta" / "info.json").read_text())["features"]
    assert run_cli(*base, "--checkpoint", str(checkpoints["tiny_a"])) == 0
    second = read_frame_columns(dataset, PROGRESSOR_COLUMNS)
    assert json.loads((dataset / "meta" / "info.json").read_text())["features"] == features_first
    for name in PROGRESSOR_COLUMNS:
        np.testing.assert_array_equal(first[name], second[name])

    assert run_cli(*base, "--checkpoint", str(checkpoints["tiny_b"]), "--column", "reward.progressor_b") == 0
    both = read_frame_columns(dataset, [*PROGRESSOR_COLUMNS, "reward.progressor_b", "reward.progressor_b.mu"])
    np.testing.assert_array_equal(both["reward.progressor"], first["reward.progressor"])
    assert not np.allclose(both["reward.progressor_b"], both["reward.progressor"])
    prov = read_provenance(dataset)
    assert prov["reward.progressor"]["checkpoint"] == str(checkpoints["tiny_a"])
    assert prov["reward.progressor_b"]["checkpoint"] == str(checkpoints["tiny_b"])


def test_output_repo_writes_a_copy_and_leaves_source(dataset, checkpoints, tmp_path):
    before = tree_hashes(dataset)
    out = dataset.parent / "annotated_copy"
    run_dir = tmp_path / "pretrain_run"  # an output folder of pretrain_progressor.py holds model/
    shutil.copytree(checkpoints["tiny_a"], run_dir / "model")
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(run_dir),
                   "--output-repo", "local/annotated_copy") == 0
    assert tree_hashes(dataset) == before
    assert read_frame_columns(out, ["reward.progressor"])["reward.progressor"].shape == (TOTAL,)
    # A second copy to the same place is refused before any work, unless --overwrite.
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(run_dir),
                   "--output-repo", "local/annotated_copy") == 2
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(run_dir),
                   "--output-repo", "local/annotated_copy", "--overwrite") == 0


# ---------------------------------------------------------------------------------------------
# R3M and VIP
# ---------------------------------------------------------------------------------------------

def test_r3m_and_vip_rewards_follow_the_formula_and_coexist_with_progressor(dataset, checkpoints, base_frames):
    from progressor_lerobot.models.loading import load_reward_encoder

    base = ["--repo", REPO, "--root", str(dataset)]
    assert run_cli(*base, "--checkpoint", str(checkpoints["tiny_a"])) == 0
    assert run_cli(*base, "--model", "r3m", "--checkpoint", str(checkpoints["r3m"])) == 0
    assert run_cli(*base, "--model", "vip", "--checkpoint", str(checkpoints["vip"])) == 0
    assert run_cli(*base, "--model", "vip", "--checkpoint", str(checkpoints["vip"]),
                   "--baseline-reward", "distance", "--column", "reward.vip_distance") == 0
    cols = read_frame_columns(dataset, [*PROGRESSOR_COLUMNS, "reward.r3m", "reward.vip", "reward.vip_distance"])

    frames = (base_frames * 255).round().to(torch.uint8)
    for kind in ("r3m", "vip"):
        encoder = load_reward_encoder(kind, checkpoints[kind], "cpu")
        with torch.inference_mode():
            phi = encoder.embed(frames)
            goal = encoder.embed(frames[LENGTH - 1: LENGTH])[0]
        s = -torch.linalg.vector_norm(phi - goal, dim=-1).numpy()
        expected = np.concatenate([np.concatenate([[0.0], np.diff(s[e * LENGTH:(e + 1) * LENGTH])])
                                   for e in range(N_CORRECT + N_FAILED)])
        np.testing.assert_allclose(cols[f"reward.{kind}"], expected, atol=1e-4)
        assert np.all(cols[f"reward.{kind}"][::LENGTH] == 0.0)  # r_0 = 0 in every episode
        if kind == "vip":
            np.testing.assert_allclose(cols["reward.vip_distance"], s, atol=1e-4)
    assert read_provenance(dataset)["reward.vip_distance"]["reward"] == "distance"
    assert {"reward.progressor", "reward.r3m", "reward.vip"} <= set(read_provenance(dataset))


def test_frame_stream_matches_pyav_and_lerobot(base_dataset, base_frames):
    from progressor_lerobot.annotation.frames import FrameReader, FrameStream, episode_spans

    spans = episode_spans(base_dataset, "observation.images.fixed")
    assert [s.length for s in spans] == [LENGTH] * (N_CORRECT + N_FAILED)
    expected = (base_frames * 255).round().to(torch.uint8)
    with FrameStream(spans, FrameReader(30), batch_size=2, prefetch=1) as stream:
        streamed = [torch.cat(list(batches)) for _, batches in stream]
    assert torch.equal(torch.cat(streamed), expected)
    pyav = torch.cat([FrameReader(30, backend="pyav").read(s, 0, s.length) for s in spans])
    assert torch.equal(pyav, expected)


def test_rerun_hook_writes_a_recording(dataset, checkpoints, tmp_path):
    if importlib.util.find_spec("progressor_lerobot.viz.rerun_plots") is None:
        pytest.skip("progressor_lerobot.viz.rerun_plots is not in this checkout")
    rrd = tmp_path / "annotation.rrd"
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(checkpoints["tiny_a"]),
                   "--rerun", str(rrd)) == 0
    from rerun.experimental import RrdReader

    # The same per-episode entities as plot_rewards.py, holding the values written to the dataset.
    series, images = {}, {}
    reader = RrdReader(rrd)
    for chunk in reader.store().stream():
        batch = chunk.to_record_batch()
        if not chunk.is_static and "Scalars:scalars" in batch.schema.names:
            series.setdefault(chunk.entity_path, []).extend(v[0] for v in batch.column("Scalars:scalars").to_pylist())
        if "EncodedImage:blob" in batch.schema.names:
            images.setdefault(chunk.entity_path, []).extend(batch.column("frame").to_pylist())
    written = read_frame_columns(dataset, PROGRESSOR_COLUMNS)
    for ep in range(N_CORRECT + N_FAILED):
        base, rows = f"/episodes/ep_{ep:06d}", slice(ep * LENGTH, (ep + 1) * LENGTH)
        np.testing.assert_allclose(series[f"{base}/reward/progressor"], written["reward.progressor"][rows], rtol=1e-6)
        np.testing.assert_allclose(series[f"{base}/reward/progressor/mu"], written["reward.progressor.mu"][rows],
                                   rtol=1e-6)
        assert f"{base}/reward/progressor/mu_plus_sigma" in series
        assert sorted(images[f"{base}/camera/fixed"]) == list(range(LENGTH))
    tabs = set()
    for store in reader.blueprints():
        for chunk in reader.store(store=store).stream():
            batch = chunk.to_record_batch()
            if "ContainerBlueprint:display_name" in batch.schema.names:
                tabs |= {v[0] for v in batch.column("ContainerBlueprint:display_name").to_pylist() if v}
    assert {"episode 0 (correct)", "episode 1 (failed)", "episode 2 (correct)"} <= tabs
    # At the end, the summary tab: the mean over the correct episodes (0 and 2) at each frame.
    assert "Summary: correct vs failed" in tabs
    reward = written["reward.progressor"].reshape(-1)
    np.testing.assert_allclose(series["/summary/raw/progressor/correct"],
                               (reward[:LENGTH] + reward[2 * LENGTH:]) / 2, rtol=1e-5)
    np.testing.assert_allclose(series["/summary/raw/progressor/failed"], reward[LENGTH:2 * LENGTH], rtol=1e-5)


def test_goal_distance_reward_by_hand():
    emb = torch.tensor([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    goal = torch.tensor([0.0, 1.0])
    s = [-1.0, -np.sqrt(9 + 9), 0.0]
    np.testing.assert_allclose(goal_distance_reward(emb, goal, "distance"), s, atol=1e-6)
    np.testing.assert_allclose(goal_distance_reward(emb, goal, "difference"), [0.0, s[1] - s[0], s[2] - s[1]],
                               atol=1e-6)
    np.testing.assert_allclose(goal_distance_reward(emb[:1], goal, "difference"), [0.0])


# ---------------------------------------------------------------------------------------------
# Bad input: a clear error and nothing written
# ---------------------------------------------------------------------------------------------

def _fails(capsys, *args: str) -> str:
    assert run_cli(*args) == 2
    err = capsys.readouterr().err
    assert "nothing was written" in err or "error:" in err
    return err


def test_bad_input_errors_write_nothing(dataset, checkpoints, capsys):
    before = tree_hashes(dataset)
    base = ["--repo", REPO, "--root", str(dataset)]
    tiny = ["--checkpoint", str(checkpoints["tiny_a"])]

    err = _fails(capsys, "--repo", "local/does_not_exist", *tiny)
    assert "Recipes:" in err and "Datasets on disk" in err
    err = _fails(capsys, *base, *tiny, "--camera", "observation.images.top")
    assert "observation.images.fixed" in err and "observation.images.wrist" in err
    err = _fails(capsys, *base, *tiny, "--goal-episode", "7")
    assert "0..2" in err
    err = _fails(capsys, *base, *tiny, "--goal-frame", str(LENGTH))
    assert f"0..{LENGTH - 1}" in err
    err = _fails(capsys, *base, "--checkpoint", str(checkpoints["r3m"]))  # an R3M folder for Progressor
    assert "not a Progressor checkpoint" in err
    err = _fails(capsys, *base, "--model", "vip", "--checkpoint", str(checkpoints["metaworld_pth"]))
    assert "VIP" in err
    err = _fails(capsys, *base, "--model", "r3m", "--checkpoint", str(checkpoints["vip"]))
    assert "r3m" in err.lower()
    err = _fails(capsys, *base, "--model", "r3m")
    assert "--checkpoint" in err
    err = _fails(capsys, *base, "--checkpoint", str(checkpoints["nan"]))
    assert "non-finite" in err
    err = _fails(capsys, *base, *tiny, "--column", "action")
    assert "not a reward column" in err
    assert tree_hashes(dataset) == before


def test_no_correct_episode_and_one_frame_episodes(tmp_path, checkpoints, capsys):
    root = tmp_path / "one_frame"
    make_synthetic_dataset(root, REPO, n_correct=0, n_failed=2, length=1, image_size=32, seed=5)
    before = tree_hashes(root)
    err = _fails(capsys, "--repo", REPO, "--root", str(root), "--checkpoint", str(checkpoints["tiny_a"]))
    assert "episode_success == 1" in err and "--goal-episode" in err
    assert tree_hashes(root) == before

    # One-frame episodes have a defined result: Progressor scores (o_0, o_0, g); R3M/VIP give r_0 = 0.
    base = ["--repo", REPO, "--root", str(root), "--goal-episode", "1"]
    assert run_cli(*base, "--checkpoint", str(checkpoints["tiny_a"])) == 0
    assert run_cli(*base, "--model", "vip", "--checkpoint", str(checkpoints["vip"])) == 0
    cols = read_frame_columns(root, ["reward.progressor", "reward.vip"])
    model = Progressor.from_pretrained(str(checkpoints["tiny_a"])).eval()
    frames = preprocess_frames(dataset_frames(root), model.config.image_size)
    with torch.inference_mode():
        expected = model.reward(frames, frames, frames[1:2].expand(2, -1, -1, -1)).numpy()
    np.testing.assert_allclose(cols["reward.progressor"], expected, atol=1e-4)
    np.testing.assert_array_equal(cols["reward.vip"], [0.0, 0.0])


def test_goal_image_file_is_used(dataset, checkpoints, tmp_path, base_frames):
    from PIL import Image

    goal = (base_frames[LENGTH + 2] * 255).round().byte().permute(1, 2, 0).numpy()
    path = tmp_path / "goal.png"
    Image.fromarray(goal).save(path)
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(checkpoints["tiny_a"]),
                   "--goal-image", str(path)) == 0
    by_image = read_frame_columns(dataset, ["reward.progressor"])["reward.progressor"]
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(checkpoints["tiny_a"]),
                   "--goal-episode", "1", "--goal-frame", "2") == 0
    by_frame = read_frame_columns(dataset, ["reward.progressor"])["reward.progressor"]
    np.testing.assert_allclose(by_image, by_frame, atol=1e-5)  # PNG is lossless: the same goal
    assert read_provenance(dataset)["reward.progressor"]["goal"] == {"episode": 1, "frame": 2, "rule": "given"}


def test_annotator_options_reject_unknown_baseline_reward():
    with pytest.raises(AnnotationError, match="difference"):
        AnnotatorOptions(baseline_reward="ratio")


def test_default_checkpoint_finds_the_main_jobs_model_and_says_how_to_make_one(tmp_path, checkpoints, monkeypatch):
    from progressor_lerobot.annotation import progressor as annotator_module

    monkeypatch.delenv("PROGRESSOR_CHECKPOINT", raising=False)
    with pytest.raises(AnnotationError) as info:
        annotator_module.default_checkpoint(tmp_path)
    message = str(info.value)
    assert "scripts/pretrain_progressor.py" in message and "make demo" in message
    assert "runs/smoke/drawer_open/reward_models/progressor/model" in message

    # What `make demo` (scripts/benchmark.py --scale smoke) writes, and an older run of another scale.
    older = tmp_path / "results" / "cpu" / "push_block" / "reward_models" / "progressor" / "model"
    demo = tmp_path / "runs" / "smoke" / "drawer_open" / "reward_models" / "progressor" / "model"
    for i, path in enumerate((older, demo)):
        shutil.copytree(checkpoints["tiny_a"], path)
        os.utime(path / "config.json", (1_000_000 + i, 1_000_000 + i))
    (tmp_path / "runs" / "x" / "y" / "reward_models" / "progressor" / "model").mkdir(parents=True)  # no config.json
    assert annotator_module.default_checkpoint(tmp_path) == str(demo)

    explicit = tmp_path / "outputs" / "progressor" / "model"
    shutil.copytree(checkpoints["tiny_a"], explicit)
    assert annotator_module.default_checkpoint(tmp_path) == str(explicit)
    monkeypatch.setenv("PROGRESSOR_CHECKPOINT", str(checkpoints["tiny_b"]))
    assert annotator_module.default_checkpoint(tmp_path) == str(checkpoints["tiny_b"])


def test_missing_default_checkpoint_is_a_clear_error(dataset, monkeypatch, capsys):
    from progressor_lerobot.annotation import progressor as annotator_module

    monkeypatch.delenv("PROGRESSOR_CHECKPOINT", raising=False)
    real = annotator_module.default_checkpoint
    monkeypatch.setattr(annotator_module, "default_checkpoint", lambda: real(dataset.parent / "empty_project"))
    before = tree_hashes(dataset)
    err = _fails(capsys, "--repo", REPO, "--root", str(dataset))
    assert "make demo" in err and "pretrain_progressor.py" in err and "nothing was written" in err
    assert tree_hashes(dataset) == before


# ---------------------------------------------------------------------------------------------
# --goal-pool: a goal per episode from another dataset
# ---------------------------------------------------------------------------------------------

def test_goal_pool_scores_each_episode_against_the_nearest_start(dataset, checkpoints, base_dataset, base_frames,
                                                                 tmp_path):
    pool = tmp_path / "pool"
    shutil.copytree(base_dataset, pool)  # same scenes: each correct episode's nearest start is its own copy
    assert run_cli("--repo", REPO, "--root", str(dataset), "--checkpoint", str(checkpoints["tiny_a"]),
                   "--goal-pool", str(pool), "--column", "reward.progressor_matched", "--batch-size", "3") == 0
    goal = read_provenance(dataset)["reward.progressor_matched"]["goal"]
    chosen = {int(e): p for e, p in goal["pool_episode"].items()}
    assert goal["pool"] == str(pool)
    assert chosen[0] == 0 and chosen[2] == 2          # correct episodes (0, 2): their own scene
    assert chosen[1] in (0, 2)                        # the failed one: a correct pool episode, never itself
    reward = read_frame_columns(dataset, ["reward.progressor_matched"])["reward.progressor_matched"]
    model = Progressor.from_pretrained(str(checkpoints["tiny_a"])).eval()
    frames = preprocess_frames(base_frames, model.config.image_size)
    with torch.inference_mode():
        for e in range(N_CORRECT + N_FAILED):
            ep = frames[e * LENGTH:(e + 1) * LENGTH]
            g = frames[chosen[e] * LENGTH + LENGTH - 1]
            expected = model.reward(ep[:1].expand(LENGTH, -1, -1, -1), ep, g.expand(LENGTH, -1, -1, -1)).numpy()
            np.testing.assert_allclose(reward[e * LENGTH:(e + 1) * LENGTH], expected, atol=1e-4)


def test_goal_pool_bad_input_names_the_problem_and_writes_nothing(dataset, checkpoints, tmp_path, capsys):
    before = tree_hashes(dataset)
    base = ["--repo", REPO, "--root", str(dataset), "--checkpoint", str(checkpoints["tiny_a"])]
    err = _fails(capsys, *base, "--goal-pool", str(dataset))
    assert "is the dataset being annotated" in err
    err = _fails(capsys, *base, "--goal-pool", str(tmp_path))
    assert "not a LeRobot dataset folder" in err
    err = _fails(capsys, *base, "--goal-pool", str(tmp_path), "--goal-episode", "0")
    assert "cannot be combined" in err and "--goal-episode" in err
    failed_only = tmp_path / "failed_only"
    make_synthetic_dataset(failed_only, REPO, n_correct=0, n_failed=1, length=LENGTH, image_size=32, seed=4)
    err = _fails(capsys, *base, "--goal-pool", str(failed_only))
    assert "no episode with episode_success == 1" in err
    assert tree_hashes(dataset) == before
