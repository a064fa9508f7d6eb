"""The Progressor network: release compatibility, outputs, Hub round trip, preprocessing."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from progressor_lerobot.models.progressor import (
    CheckpointError,
    Progressor,
    ProgressorConfig,
    preprocess_frames,
)

MANIFEST = Path(__file__).resolve().parents[2] / "shared" / "reference" / "progressor_official_keys.json"
if not MANIFEST.exists():  # a checkout elsewhere: fall back to the absolute location of the shared folder
    MANIFEST = Path("/work/shared/reference/progressor_official_keys.json")
VARIANTS = {"epic": "epic_resnet34", "metaworld": "metaworld_resnet18"}
needs_manifest = pytest.mark.skipif(not MANIFEST.exists(), reason="official key manifest not available")


def manifest_state_dict(entry: str, seed: int = 0) -> dict[str, torch.Tensor]:
    """A state_dict with the release's keys, shapes and dtypes, random values of a plausible kind."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for item in json.loads(MANIFEST.read_text())[entry]["state_dict"]:
        shape, kind = item["shape"], item["kind"]
        if kind == "count":
            value = torch.tensor(1234, dtype=torch.int64)
        elif kind == "running_var":
            value = torch.rand(shape, generator=g) + 0.5
        elif kind == "norm_weight":
            value = 1 + 0.1 * torch.randn(shape, generator=g)
        else:
            value = 0.05 * torch.randn(shape, generator=g)
        state[item["key"]] = value
    return state


LAYOUTS = {
    "bare": lambda sd: sd,
    "bare_ddp": lambda sd: {"module." + k: v for k, v in sd.items()},
    # As the authors' pretraining code saved it (DDP model), optimizer state included.
    "pretrain_ddp": lambda sd: {"model_state_dict": {"module." + k: v for k, v in sd.items()},
                                "optimizer_state_dict": {"state": {}, "param_groups": [{"lr": 2e-4, "params": [0]}]},
                                "epoch": 3, "scaler_state_dict": {"scale": 65536.0}},
    "pretrain": lambda sd: {"model_state_dict": sd, "epoch": 3},
    # As the Meta-World code saved it.
    "metaworld": lambda sd: {"state_dict": sd, "optim_state_dict": {"state": {}, "param_groups": []}},
    "metaworld_ddp": lambda sd: {"state_dict": {"module." + k: v for k, v in sd.items()}},
}


@pytest.fixture(scope="module", params=list(VARIANTS))
def official(request, tmp_path_factory):
    """(variant, state_dict) with the release's keys."""
    return request.param, manifest_state_dict(VARIANTS[request.param])


@needs_manifest
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_state_dict_matches_release_manifest_in_order(variant):
    manifest = json.loads(MANIFEST.read_text())[VARIANTS[variant]]
    model = Progressor(variant)
    ours = [(k, list(v.shape)) for k, v in model.state_dict().items()]
    theirs = [(e["key"], e["shape"]) for e in manifest["state_dict"]]
    assert ours == theirs
    assert model.config.image_size == manifest["resolution"]


@needs_manifest
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_official_checkpoint_loads_strictly_in_every_layout(official, layout, tmp_path):
    variant, state = official
    path = tmp_path / f"{variant}_{layout}.pth"
    torch.save(LAYOUTS[layout](state), path)
    model = Progressor.from_official_checkpoint(path)
    assert model.config.name == variant
    assert not model.training
    loaded = model.state_dict()
    assert set(loaded) == set(state)
    for key in ("model.conv1.weight", "proj.0.fc1.weight", "fc_log_var.bias", "model.bn1.running_var"):
        torch.testing.assert_close(loaded[key], state[key], rtol=0, atol=0)
    assert int(loaded["model.bn1.num_batches_tracked"]) == 1234


@needs_manifest
def test_wrong_checkpoint_lists_missing_and_unexpected_keys(tmp_path):
    state = manifest_state_dict("metaworld_resnet18")
    del state["fc_mu.weight"], state["proj.1.skip.bias"]
    state["decoder.weight"] = torch.zeros(3)
    path = tmp_path / "wrong.pth"
    torch.save({"state_dict": state}, path)
    with pytest.raises(CheckpointError) as err:
        Progressor.from_official_checkpoint(path)
    msg = str(err.value)
    assert "missing" in msg and "fc_mu.weight" in msg and "proj.1.skip.bias" in msg
    assert "unexpected" in msg and "decoder.weight" in msg
    assert "Traceback" not in msg


@needs_manifest
def test_wrong_shape_is_reported(tmp_path):
    state = manifest_state_dict("metaworld_resnet18")
    state["proj.0.fc1.weight"] = torch.zeros(2048, 384)
    path = tmp_path / "shape.pth"
    torch.save(state, path)
    with pytest.raises(CheckpointError, match=r"wrong shape.*proj\.0\.fc1\.weight"):
        Progressor.from_official_checkpoint(path)


def test_not_a_checkpoint_gets_a_clear_error(tmp_path):
    text = tmp_path / "notes.pth"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match="not a weights-only torch checkpoint"):
        Progressor.from_official_checkpoint(text)
    other = tmp_path / "other.pth"
    torch.save({"encoder.weight": torch.zeros(2, 2)}, other)
    with pytest.raises(CheckpointError, match="model.conv1.weight"):
        Progressor.from_official_checkpoint(other)
    listy = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], listy)
    with pytest.raises(CheckpointError, match="expected a dict"):
        Progressor.from_official_checkpoint(listy)
    with pytest.raises(FileNotFoundError):
        Progressor.from_official_checkpoint(tmp_path / "absent.pth")


def test_metaworld_stem_is_3x3_stride_1_without_bias():
    conv = Progressor("metaworld").model.conv1
    assert (conv.kernel_size, conv.stride, conv.padding, conv.bias) == ((3, 3), (1, 1), (1, 1), None)
    assert conv.out_channels == 64


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    model = Progressor(ProgressorConfig.tiny()).eval()
    # Non-trivial head outputs: the default init gives mu ~ 0 for every input.
    with torch.no_grad():
        model.fc_mu.bias.fill_(0.3)
        model.fc_log_var.bias.fill_(-1.0)
    return model


def frames(n: int, size: int, seed: int) -> torch.Tensor:
    return torch.rand(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


def test_forward_shapes_and_reward_by_hand(tiny):
    s = tiny.config.image_size
    o_i, o_j, o_g = frames(5, s, 1), frames(5, s, 2), frames(5, s, 3)
    with torch.no_grad():
        dist = tiny(o_i, o_j, o_g)
        reward = tiny.reward(o_i, o_j, o_g)
        reward_1 = tiny.reward(o_i, o_j, o_g, alpha=1.0)
    assert dist.mean.shape == dist.stddev.shape == reward.shape == (5,)
    entropy = 0.5 * torch.log(2 * math.pi * math.e * dist.stddev**2)
    torch.testing.assert_close(reward, dist.mean - 0.4 * entropy)
    torch.testing.assert_close(reward_1, dist.mean - entropy)
    assert tiny.embed(o_i).shape == (5, 128)


def test_head_of_embed_equals_forward_and_the_release_formula(tiny):
    s = tiny.config.image_size
    o_i, o_j, o_g = frames(4, s, 4), frames(4, s, 5), frames(4, s, 6)
    with torch.no_grad():
        dist = tiny(o_i, o_j, o_g)
        e_i, e_j, e_g = tiny.embed(o_i), tiny.embed(o_j), tiny.embed(o_g)
        split = tiny.head(e_i, e_j, e_g)
        # By hand: ImageNet normalisation, encoder, L2 norm, concat * 16, trunk, heads.
        mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
        emb = [F.normalize(tiny.model((o - mean) / std), dim=-1) for o in (o_i, o_j, o_g)]
        x = torch.cat(emb, dim=-1) * 16
        for block in tiny.proj:
            x = block.fc2(block.norm(torch.relu(block.fc1(x)))) + block.skip(x)
        mu = tiny.fc_mu(x)[:, 0]
        sigma = F.softplus(0.693 * tiny.fc_log_var(x)[:, 0]) / 0.693
    torch.testing.assert_close(split.mean, dist.mean)
    torch.testing.assert_close(split.stddev, dist.stddev)
    torch.testing.assert_close(dist.mean, mu, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(dist.stddev, sigma, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(e_i.norm(dim=-1), torch.ones(4))


def test_save_and_from_pretrained_round_trip(tiny, tmp_path):
    tiny.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "model.safetensors").is_file()
    config = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert config["variant"]["backbone"] == "convnet" and config["variant"]["image_size"] == 32
    loaded = Progressor.from_pretrained(tmp_path / "ckpt")
    assert loaded.config == tiny.config and not loaded.training
    s = tiny.config.image_size
    x = frames(3, s, 7)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x, x.flip(0), x).mean, tiny(x, x.flip(0), x).mean)


def test_from_pretrained_is_strict(tmp_path):
    Progressor("tiny").save_pretrained(tmp_path / "a")
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())
    cfg["variant"]["trunk_dims"] = [128, 64]
    (tmp_path / "a" / "config.json").write_text(json.dumps(cfg))
    # Weights that do not fit config.json: the short key report of CheckpointError, not torch's list of every key.
    with pytest.raises(CheckpointError,
                       match=r"model.safetensors does not match.*\n.*wrong shape keys, e.g. \['proj.0.fc1"):
        Progressor.from_pretrained(tmp_path / "a")


def test_unknown_variant_names_the_choices():
    with pytest.raises(ValueError, match="epic.*metaworld"):
        Progressor("resnet50")


def test_preprocess_frames_resizes_short_side_and_center_crops():
    rng = np.random.default_rng(0)
    hwc = rng.integers(0, 256, (2, 48, 96, 3), dtype=np.uint8)
    hwc[:, :, :24] = 0  # the left quarter is cropped away; the centre is not black
    out = preprocess_frames(hwc, 32)
    assert out.shape == (2, 3, 32, 32) and out.dtype == torch.float32
    assert 0.0 <= float(out.min()) and float(out.max()) <= 1.0
    assert float(out[:, :, :, :4].mean()) > 0.3
    chw = preprocess_frames(torch.from_numpy(hwc).permute(0, 3, 1, 2), 32)
    torch.testing.assert_close(chw, out)
    as_float = preprocess_frames(hwc.astype(np.float32) / 255.0, 32)
    torch.testing.assert_close(as_float, out, atol=1e-5, rtol=0)
    same = preprocess_frames(hwc[:, 8:40, 24:56], 32)  # already square at size: identity up to /255
    torch.testing.assert_close(same, torch.from_numpy(hwc[:, 8:40, 24:56]).permute(0, 3, 1, 2).float() / 255)
    assert preprocess_frames(hwc[0], 32).shape == (1, 3, 32, 32)
    with pytest.raises(ValueError, match="expected frames"):
        preprocess_frames(np.zeros((2, 48, 48, 4), np.uint8), 32)
