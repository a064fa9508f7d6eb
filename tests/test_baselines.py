"""R3M and VIP baselines: released checkpoint layouts, preprocessing, objectives, training and its CLI."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from progressor_lerobot.models.loading import load_reward_encoder
from progressor_lerobot.models.r3m import IMAGENET_MEAN, IMAGENET_STD, R3M, BaselineCheckpointError
from progressor_lerobot.models.vip import VIP
from progressor_lerobot.synthetic import progress_frames
from progressor_lerobot.training.baselines import (
    BaselineTrainConfig,
    R3MObjective,
    VIPObjective,
    r3m_loss,
    sample_r3m_indices,
    sample_vip_indices,
    train_baseline,
    vip_loss,
)
from progressor_lerobot.training.corpora import InMemoryVideo

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "pretrain_baseline.py"


@pytest.fixture(autouse=True)
def one_thread():
    # Two threads on two shared cores spin against each other (several times slower here); one is plenty.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def release_file(path: Path, key: str, model: torch.nn.Module, extra: dict | None = None) -> Path:
    """A checkpoint in the authors' layout: ``{key: DataParallel state_dict}`` (``module.`` prefixed)."""
    state = {f"module.{k}": v.clone() for k, v in model.state_dict().items()}
    state.update(extra or {})
    torch.save({key: state}, path)
    return path


def frames_u8(n: int = 2, h: int = 40, w: int = 48, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (n, 3, h, w), dtype=np.uint8))


def bar_videos(n: int, seed: int, length: int = 20, size: int = 32) -> list[InMemoryVideo]:
    """Videos of a bar filling linearly from empty to full (progress visible in every frame)."""
    rng = np.random.default_rng(seed)
    return [InMemoryVideo(f"bar{seed}_{i}", progress_frames(np.linspace(0, 1, length), size, rng,
                                                            hue=int(rng.integers(0, 6)))) for i in range(n)]


def assert_same_weights(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


# ---- released layouts ------------------------------------------------------------------------------

@pytest.mark.parametrize("with_language", [False, True])
def test_r3m_release_loads_strictly_and_drops_language_head(tmp_path, with_language):
    torch.manual_seed(0)
    src = R3M(depth=18)
    extra = {"module.lang_enc.model.embeddings.word_embeddings.weight": torch.zeros(4, 3),
             "module.lang_rew.pred.0.weight": torch.zeros(2, 2)} if with_language else None
    path = release_file(tmp_path / "model.pt", "r3m", src, extra)
    assert all(k.startswith("module.convnet.") or "lang_" in k for k in torch.load(path, weights_only=True)["r3m"])

    loaded = R3M.from_release(path)
    assert loaded.config.depth == 18 and loaded.embedding_dim == 512 and not loaded.training
    assert_same_weights(src, loaded)
    via_entry = load_reward_encoder("r3m", path, "cpu")
    x = frames_u8()
    with torch.no_grad():
        assert torch.allclose(src.eval().embed(x), via_entry.embed(x), atol=1e-5)
        assert via_entry.embed(x).shape == (2, 512)


def test_r3m_release_depth_is_inferred(tmp_path):
    loaded = R3M.from_release(release_file(tmp_path / "model.pt", "r3m", R3M(depth=34)))
    assert loaded.config.depth == 34 and loaded.embedding_dim == 512


def test_vip_release_loads_with_its_projection(tmp_path):
    torch.manual_seed(1)
    src = VIP(depth=18, hidden_dim=32)
    path = release_file(tmp_path / "model.pt", "vip", src)
    assert "module.convnet.fc.weight" in torch.load(path, weights_only=True)["vip"]
    loaded = load_reward_encoder("vip", path, "cpu")
    assert isinstance(loaded, VIP) and loaded.config.hidden_dim == 32 and loaded.config.depth == 18
    assert_same_weights(src, loaded)
    with torch.no_grad():
        assert loaded.embed(frames_u8()).shape == (2, 32)


def test_released_architectures():
    r3m, vip = R3M(), VIP()
    assert isinstance(r3m.convnet.fc, torch.nn.Identity) and r3m.embedding_dim == 2048
    assert isinstance(vip.convnet.fc, torch.nn.Linear)
    assert (vip.convnet.fc.in_features, vip.convnet.fc.out_features) == (2048, 1024)
    assert "convnet.layer1.0.conv3.weight" in r3m.state_dict()  # ResNet50 bottleneck blocks


class NotWeights:
    """Any pickled object that is not plain tensors/containers: weights_only must refuse it."""


@pytest.mark.parametrize("case", ["vip_as_r3m", "r3m_as_vip", "progressor", "bare_state_dict", "pickle",
                                  "missing_key", "vip_without_fc", "fc_in_r3m"])
def test_wrong_files_are_rejected_clearly(tmp_path, case):
    path = tmp_path / "model.pt"
    r3m, vip = R3M(depth=18), VIP(depth=18, hidden_dim=8)
    kind, expect = "r3m", ""
    if case == "vip_as_r3m":
        release_file(path, "vip", vip)
        expect = "looks like a VIP release"
    elif case == "r3m_as_vip":
        release_file(path, "r3m", r3m)
        kind, expect = "vip", "looks like an R3M release"
    elif case == "progressor":
        torch.save({"model_state_dict": {"module.model.conv1.weight": torch.zeros(1)}, "epoch": 3}, path)
        expect = "Progressor"
    elif case == "bare_state_dict":
        torch.save({f"module.{k}": v for k, v in r3m.state_dict().items()}, path)
        expect = "{'r3m': state_dict}"
    elif case == "pickle":
        torch.save({"r3m": NotWeights()}, path)
        expect = "not a weights-only torch checkpoint"
    elif case == "missing_key":
        state = {f"module.{k}": v for k, v in r3m.state_dict().items() if not k.startswith("convnet.layer4.1.")}
        torch.save({"r3m": state}, path)
        expect = "missing keys, e.g. ['convnet.layer4.1."
    elif case == "vip_without_fc":
        release_file(path, "vip", r3m)
        kind, expect = "vip", "no 'convnet.fc.weight' projection"
    elif case == "fc_in_r3m":
        release_file(path, "r3m", vip)
        expect = "R3M's fc is the identity"
    with pytest.raises(ValueError) as err:
        load_reward_encoder(kind, path, "cpu")
    assert isinstance(err.value, BaselineCheckpointError)
    assert expect in str(err.value), str(err.value)


def test_wrong_kind_of_saved_folder_and_bad_arguments(tmp_path):
    VIP(depth=18, hidden_dim=8).save_pretrained(tmp_path / "vip")
    with pytest.raises(BaselineCheckpointError, match="expected model_type 'r3m'.*found model_type 'vip'"):
        load_reward_encoder("r3m", tmp_path / "vip")
    (tmp_path / "progressor").mkdir()
    (tmp_path / "progressor" / "config.json").write_text(json.dumps({"variant": {"name": "small"}}))
    (tmp_path / "progressor" / "model.safetensors").write_bytes(b"")
    with pytest.raises(BaselineCheckpointError, match="looks like a saved Progressor model"):
        load_reward_encoder("vip", tmp_path / "progressor")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BaselineCheckpointError, match="expected a folder with config.json"):
        load_reward_encoder("vip", tmp_path / "empty")
    with pytest.raises(ValueError, match="expected one of \\['r3m', 'vip'\\]"):
        load_reward_encoder("progressor", tmp_path / "vip")
    with pytest.raises(FileNotFoundError):
        load_reward_encoder("r3m", tmp_path / "nothing.pt")


def test_save_pretrained_round_trip(tmp_path):
    torch.manual_seed(2)
    src = VIP(depth=18, hidden_dim=16, image_size=48).eval()
    out = src.save_pretrained(tmp_path / "enc")
    config = json.loads((out / "config.json").read_text())
    assert config == {"model_type": "vip", "depth": 18, "hidden_dim": 16, "image_size": 48}
    x = frames_u8(3, 30, 30)
    with torch.no_grad():
        ref = src.embed(x)
        for where in (out, out / "model.safetensors"):
            assert torch.allclose(load_reward_encoder("vip", where).embed(x), ref, atol=1e-6)


# ---- preprocessing ---------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", [R3M, VIP])
def test_uint8_and_float_frames_give_the_same_embedding(cls):
    torch.manual_seed(3)
    model = cls(18).eval()
    x = frames_u8(2, 37, 53)
    with torch.no_grad():
        a, b = model.embed(x), model.embed(x.float() / 255.0)
        c = model.embed(x.numpy())
    assert torch.allclose(a, b, atol=1e-4 * a.abs().max())
    assert torch.equal(a, c)
    with pytest.raises(ValueError, match="expected frames of shape \\(N, 3, H, W\\)"):
        model.embed(x.permute(0, 2, 3, 1))


def test_forward_keeps_released_semantics():
    """R3M's forward: float pixels in [0, 255] at 224 -> /255 -> ImageNet normalisation -> ResNet."""
    torch.manual_seed(4)
    model = R3M(18).eval()
    x = frames_u8(2, 224, 224).float()
    mean, std = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        by_hand = model.convnet((x / 255.0 - mean) / std)
        assert torch.allclose(model(x), by_hand, atol=1e-5)
        # 224x224 frames go through Resize(256) + CenterCrop(224) in embed, as the R3M README's transform does.
        resized = F.interpolate(x, size=(256, 256), mode="bilinear", antialias=True, align_corners=False)
        assert torch.allclose(model.embed(x.to(torch.uint8)), model(resized[..., 16:240, 16:240]), atol=1e-4)


# ---- objectives ------------------------------------------------------------------------------------

def test_samplers_respect_the_releases_orderings():
    rng = np.random.default_rng(0)
    for length in (3, 4, 10):
        for _ in range(200):
            s0, s1, s2 = sample_r3m_indices(length, rng)
            assert 0 <= s0 < s1 < s2 < length
            start, goal, s, nxt = sample_vip_indices(length, rng)
            assert 0 <= start < goal < length and start <= s < goal and nxt == s + 1


def test_r3m_loss_matches_the_formula():
    torch.manual_seed(5)
    e0, e1, e2 = (torch.randn(4, 6) for _ in range(3))
    objective = R3MObjective(tcn_weight=1.0, l1_weight=0.1, l2_weight=0.2, num_negatives=1)
    out = r3m_loss(e0, e1, e2, objective)

    def sim(a, b):
        return -(a - b).norm(dim=-1)
    n2, n0 = e2.roll(1, 0), e0.roll(1, 0)
    end = -torch.log(sim(e2, e1).exp() / (sim(e2, e1).exp() + sim(e2, e0).exp() + sim(e2, n2).exp()))
    start = -torch.log(sim(e0, e1).exp() / (sim(e0, e1).exp() + sim(e0, e2).exp() + sim(e0, n0).exp()))
    allemb = torch.cat([e0, e1, e2])
    expected = ((end + start) / 2).mean() + 0.1 * allemb.abs().sum(-1).mean() + 0.2 * allemb.norm(dim=-1).mean()
    assert math.isclose(out.loss.item(), expected.item(), rel_tol=1e-5)


def test_vip_loss_matches_the_formula():
    torch.manual_seed(6)
    e0, eg, es, en = (torch.randn(5, 4) for _ in range(4))
    gamma = 0.9
    objective = VIPObjective(gamma=gamma, l1_weight=0.0, l2_weight=0.0, num_negatives=2)
    out = vip_loss(e0, eg, es, en, objective)

    def value(o):
        return -(o - eg).norm(dim=-1)
    r = -1.0
    expected = (1 - gamma) * -value(e0).mean() + torch.log(torch.exp(-(r + gamma * value(en) - value(es))).mean())
    neg = torch.cat([-(r + gamma * value(en.roll(k, 0)) - value(es.roll(k, 0))) for k in (1, 2)])
    expected = expected + torch.log(torch.exp(neg).mean())
    assert math.isclose(out.loss.item(), expected.item(), rel_tol=1e-5)


# ---- training --------------------------------------------------------------------------------------

STEPS = 48


def tiny_config(method: str, steps: int) -> BaselineTrainConfig:
    """ResNet18 at 32 px, batch 8: about 0.25 s of CPU a step."""
    return BaselineTrainConfig.preset("small", method, image_size=32, hidden_dim=64, batch_size=8, steps=steps,
                                      lr=3e-4, augment=False, num_workers=0, held_out_clips=32, log_every=1,
                                      eval_every=steps, save_every=steps)


@pytest.mark.parametrize("method", ["r3m", "vip"])
def test_short_cpu_training_lowers_loss_and_orders_heldout_videos(tmp_path, method):
    train, held = bar_videos(8, seed=0), bar_videos(3, seed=1)
    config = tiny_config(method, steps=STEPS)
    result = train_baseline(train, config, tmp_path / "run", held_out=held)
    # The shared loop may add a step-0 held-out record before training; the training records carry "loss".
    losses = np.array([r["loss"] for r in result.history if "loss" in r])
    assert len(losses) == STEPS
    # Batches of 8 make single steps noisy: compare the first and last quarters of the run.
    first, last = losses[:STEPS // 4].mean(), losses[-STEPS // 4:].mean()
    assert last < 0.85 * first, (first, last)
    after = result.history[-1]
    assert np.isfinite(after["heldout_loss"])
    # Held-out videos: the embedding distance to the last frame falls along the video.
    assert after["heldout_spearman"] < -0.8
    # Checkpoint and final model in the project's format, loadable by the annotator's entry point.
    ckpt = tmp_path / "run" / "checkpoints" / f"step_{STEPS:08d}"
    assert {"config.json", "model.safetensors", "optimizer.pt", "training_state.json"} <= {
        p.name for p in ckpt.iterdir()}
    x = torch.from_numpy(held[0].data).permute(0, 3, 1, 2)
    with torch.no_grad():
        ref = result.model.embed(x)
        for where in (result.model_dir, tmp_path / "run", ckpt):
            assert torch.allclose(load_reward_encoder(method, where).embed(x), ref, atol=1e-5)

    with pytest.raises(FileNotFoundError, match="--resume: no checkpoint under"):
        train_baseline(train, config, tmp_path / "fresh", resume=True)
    with pytest.raises(FileExistsError, match="pass --resume"):
        train_baseline(train, config, tmp_path / "run", held_out=held)
    resumed = train_baseline(train, tiny_config(method, steps=STEPS + 2), tmp_path / "run", resume=True, held_out=held)
    assert resumed.start_step == STEPS and [r["step"] for r in resumed.history if "loss" in r] == [STEPS + 1, STEPS + 2]
    assert (tmp_path / "run" / "checkpoints" / f"step_{STEPS + 2:08d}" / "model.safetensors").is_file()
    other = "vip" if method == "r3m" else "r3m"
    with pytest.raises(ValueError, match=f"it trains '{method}', not '{other}'"):
        train_baseline(train, tiny_config(other, steps=40), tmp_path / "run", resume=True)


# ---- the CLI ---------------------------------------------------------------------------------------

def load_cli():
    spec = importlib.util.spec_from_file_location("pretrain_baseline_cli", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_trains_on_a_lerobot_corpus(tmp_path):
    from progressor_lerobot.synthetic import make_synthetic_dataset

    root = make_synthetic_dataset(tmp_path / "ds", "local/bars", n_correct=3, n_failed=1, length=12, image_size=32)
    out = tmp_path / "vip_run"
    rc = load_cli().main(["--method", "vip", "--config", "small", "--corpus", f"lerobot:{root}",
                          "--output-dir", str(out), "--steps", "2", "--batch-size", "4", "--image-size", "32",
                          "--hidden-dim", "16", "--num-workers", "0", "--no-augment", "--device", "cpu"])
    assert rc == 0
    saved = json.loads((out / "model" / "config.json").read_text())
    assert saved == {"model_type": "vip", "depth": 18, "hidden_dim": 16, "image_size": 32}
    state = json.loads((out / "checkpoints" / "step_00000002" / "training_state.json").read_text())
    assert state["config"]["baseline"]["method"] == "vip" and state["config"]["baseline"]["augment"] is False
    assert load_reward_encoder("vip", out).embedding_dim == 16


@pytest.mark.parametrize("argv, expect", [
    (["--corpus", "nowhere:/x"], "expected KIND:LOCATION with KIND one of"),
    (["--corpus", "videos:/definitely/missing"], "is not a folder of video files"),
    (["--corpus", "videos:/x", "--config", "small", "--steps", "0"], "steps must be at least 1, got 0"),
])
def test_cli_bad_input_is_a_clear_error(tmp_path, capsys, argv, expect):
    rc = load_cli().main(["--method", "r3m", "--output-dir", str(tmp_path / "out"), *argv])
    assert rc == 2
    assert expect in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_cli_rejects_an_unknown_method(capsys):
    with pytest.raises(SystemExit) as exit_info:
        load_cli().main(["--method", "clip", "--corpus", "videos:/x", "--output-dir", "/tmp/unused"])
    assert exit_info.value.code == 2
    assert "argument --method: invalid choice: 'clip'" in capsys.readouterr().err
