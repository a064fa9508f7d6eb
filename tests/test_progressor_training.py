"""Progressor training: losses, triplet sampling, augmentations, corpora, pretraining, push-back, CLIs."""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.stats import spearmanr
from torch.distributions import Normal, kl_divergence
from torchvision.transforms.v2 import functional as TF

from progressor_lerobot.models.progressor import Progressor, preprocess_frames
from progressor_lerobot.training.augment import (
    AugmentConfig,
    FrameAugment,
    SharedTransform,
    adjust_hue,
    color_jitter,
    gaussian_blur,
)
from progressor_lerobot.training.checkpoint import latest_checkpoint
from progressor_lerobot.training.corpora import (
    CorpusError,
    FileVideo,
    InMemoryVideo,
    add_corpus_args,
    corpus_from_args,
    epic_videos,
    lerobot_videos,
    load_corpus,
    parse_participants,
    preload,
    video_file_corpus,
)
from progressor_lerobot.training.loop import make_loader, to_device
from progressor_lerobot.training.losses import distractor_kl, gaussian_kl, pretrain_loss, progress_kl, push_back_loss
from progressor_lerobot.training.pretrain import HeldOutSet, PretrainConfig, pretrain
from progressor_lerobot.training.refine import RefineConfig, refine
from progressor_lerobot.training.sampler import TripletDataset, TripletSampler, progress_target

REPO = Path(__file__).resolve().parents[1]
SIZE = 32
VISIBLE = 32  # synthetic correct episodes of 40 frames fill the bar by frame ~31, then hold still


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    # Two OpenMP threads on 2 shared cores thrash (a tiny step got ~15x slower here); one is steady.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ---------------------------------------------------------------- losses


def test_gaussian_kl_is_the_closed_form():
    # KL(N(0, 1) || N(1, 2^2)) = log 2 + (1 + 1) / 8 - 1/2
    value = gaussian_kl(torch.tensor(0.0), torch.tensor(1.0), torch.tensor(1.0), torch.tensor(2.0))
    assert float(value) == pytest.approx(math.log(2) + 0.25 - 0.5, abs=1e-6)
    g = torch.Generator().manual_seed(0)
    mp, mq = torch.randn(50, generator=g), torch.randn(50, generator=g)
    sp, sq = torch.rand(50, generator=g) + 0.05, torch.rand(50, generator=g) + 0.05
    torch.testing.assert_close(gaussian_kl(mp, sp, mq, sq), kl_divergence(Normal(mp, sp), Normal(mq, sq)))
    assert float(gaussian_kl(mp, sp, mp, sp).abs().max()) < 1e-6


def test_progress_and_distractor_kl_targets():
    pred = Normal(torch.tensor([0.2, 0.7]), torch.tensor([0.3, 0.1]))
    delta, sigma = torch.tensor([0.5, 0.7]), torch.tensor([0.1, 0.1])
    torch.testing.assert_close(progress_kl(pred, delta, sigma), kl_divergence(Normal(delta, sigma), pred))
    torch.testing.assert_close(distractor_kl(pred, sigma), kl_divergence(Normal(torch.full((2,), -1.0), sigma), pred))


def test_push_back_loss_lowers_mu_and_uses_a_stop_gradient_target():
    mu = torch.tensor([0.8, 0.4, 0.1], requires_grad=True)
    s = torch.tensor([0.2, 0.5, 0.3], requires_grad=True)
    loss = push_back_loss(Normal(mu, s), beta=0.9)
    # Target N(0.9 mu, s^2) with the same sigma: KL = (0.1 mu)^2 / (2 s^2).
    expected = ((0.1 * mu.detach()) ** 2 / (2 * s.detach() ** 2)).mean()
    assert float(loss.detach()) == pytest.approx(float(expected), rel=1e-5)
    loss.backward()
    # d/dmu = (mu - 0.9 mu) / s^2 / n > 0: gradient descent lowers the predicted progress.
    torch.testing.assert_close(mu.grad, 0.1 * mu.detach() / s.detach() ** 2 / 3)
    assert (mu.grad > 0).all()
    gap_sigma = torch.tensor([0.1, 0.1, 0.1])
    per = push_back_loss(Normal(mu.detach(), s.detach()), beta=0.9, sigma=gap_sigma, reduction="none")
    torch.testing.assert_close(per, kl_divergence(Normal(0.9 * mu.detach(), gap_sigma), Normal(mu.detach(), s.detach())))
    with pytest.raises(ValueError, match="reduction"):
        push_back_loss(Normal(mu, s), reduction="sum")


def test_pretrain_loss_weights_distractors():
    torch.manual_seed(0)
    model = Progressor("tiny").eval()  # eval: BatchNorm gives the same result batched or not
    g = torch.Generator().manual_seed(1)
    batch = {k: torch.rand(4, 3, SIZE, SIZE, generator=g) for k in ("o_i", "o_j", "o_g", "o_d")}
    batch["delta"], batch["sigma"] = torch.tensor([0.1, 0.4, 0.6, 0.9]), torch.full((4,), 0.1)
    with torch.no_grad():
        out = pretrain_loss(model, batch, distractor_weight=0.05)
        kl = progress_kl(model(batch["o_i"], batch["o_j"], batch["o_g"]), batch["delta"], batch["sigma"]).mean()
        d_kl = distractor_kl(model(batch["o_i"], batch["o_d"], batch["o_g"]), batch["sigma"]).mean()
        no_d = pretrain_loss(model, batch, distractor_weight=0.0)
    assert float(out.loss) == pytest.approx(float(kl + 0.05 * d_kl), rel=1e-4)
    assert float(no_d.loss) == pytest.approx(float(kl), rel=1e-4) and "distractor_kl" not in no_d.metrics


# ---------------------------------------------------------------- sampler


def test_sampler_respects_order_gap_bound_and_targets():
    lengths = [5, 50, 3000, 3]
    sampler = TripletSampler(lengths, max_gap=100, eps=0.1, seed=0)
    triplets = [sampler.sample() for _ in range(3000)]
    gaps = []
    for t in triplets:
        assert 0 <= t.i < t.j < t.g < lengths[t.video]
        assert t.g - t.i <= 100
        assert t.delta == pytest.approx((t.j - t.i) / (t.g - t.i))
        assert t.sigma == pytest.approx(max(1 / (t.g - t.i), 0.1))
        dv, df = t.distractor
        assert dv != t.video and 0 <= df < lengths[dv]
        gaps.append(t.g - t.i)
    assert max(gaps) == 100 and min(gaps) == 2
    # Videos are drawn in proportion to their possible starts (length - 2): the 3000-frame one dominates.
    share = np.mean([t.video == 2 for t in triplets])
    assert share == pytest.approx(2998 / (3 + 48 + 2998 + 1), abs=0.02)


def test_sampler_and_target_reject_bad_input():
    with pytest.raises(ValueError, match="i < j < g"):
        progress_target(3, 3, 5)
    with pytest.raises(ValueError, match="3 frames"):
        TripletSampler([2, 1])
    with pytest.raises(ValueError, match="max_gap"):
        TripletSampler([10], max_gap=1)
    assert TripletSampler([10], distractors=True).sample().distractor is None  # one video: none possible


def constant_videos(n: int, length: int = 12, size: int = 16) -> list[InMemoryVideo]:
    """Video k's frames are all grey level 20 * k + frame index: decoded pixels name their source."""
    videos = []
    for k in range(n):
        data = np.zeros((length, size, size, 3), np.uint8)
        data += (20 * k + np.arange(length, dtype=np.uint8))[:, None, None, None]
        videos.append(InMemoryVideo(f"v{k}", data))
    return videos


def test_triplet_dataset_yields_frames_of_the_sampled_video_and_distractors_of_another():
    videos = constant_videos(4)
    ds = TripletDataset(videos, SharedTransform(16, AugmentConfig.none()), max_gap=2000, seed=3)
    it = iter(ds)
    for _ in range(30):
        item = next(it)
        assert item["o_i"].shape == (3, 16, 16) and item["o_i"].dtype == torch.uint8
        vi, fi = divmod(int(item["o_i"][0, 0, 0]), 20)
        vj, fj = divmod(int(item["o_j"][0, 0, 0]), 20)
        vg, fg = divmod(int(item["o_g"][0, 0, 0]), 20)
        vd, _ = divmod(int(item["o_d"][0, 0, 0]), 20)
        assert vi == vj == vg and fi < fj < fg
        assert float(item["delta"]) == pytest.approx((fj - fi) / (fg - fi))
        assert vd != vi


def test_goal_videos_replace_the_goal_frame():
    videos, goals = constant_videos(2), constant_videos(3)[2:]
    ds = TripletDataset(videos, SharedTransform(16, AugmentConfig.none()), distractors=False, goal_videos=goals)
    item = next(iter(ds))
    assert int(item["o_g"][0, 0, 0]) == 40 + 11  # video 2's last frame
    assert "o_d" not in item


# ---------------------------------------------------------------- augmentations


def test_shared_transform_crops_the_triplet_alike():
    frame = np.random.default_rng(0).integers(0, 256, (1, 3, 60, 80), dtype=np.uint8)
    stack = torch.from_numpy(np.repeat(frame, 4, axis=0))
    torch.manual_seed(0)
    out = SharedTransform(SIZE, AugmentConfig())(stack)
    assert out.shape == (4, 3, SIZE, SIZE) and out.dtype == torch.uint8
    assert all(torch.equal(out[0], out[k]) for k in range(1, 4))
    plain = SharedTransform(SIZE, AugmentConfig.none())(stack)
    torch.testing.assert_close(plain[0].float() / 255, preprocess_frames(stack[:1], SIZE)[0], atol=1 / 255 + 1e-6,
                               rtol=0)
    with pytest.raises(ValueError, match="uint8"):
        SharedTransform(SIZE)(stack.float())


def test_batched_colour_ops_match_torchvision():
    x = torch.rand(3, 3, 20, 20, generator=torch.Generator().manual_seed(0))
    ones, zero = torch.ones(3), torch.zeros(3)
    factors = torch.tensor([0.6, 1.0, 1.4])

    def close(a, b):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=0)

    close(color_jitter(x, factors, ones, ones, zero),
                               torch.stack([TF.adjust_brightness(f, float(b)) for f, b in zip(x, factors)]))
    close(color_jitter(x, ones, factors, ones, zero),
                               torch.stack([TF.adjust_contrast(f, float(c)) for f, c in zip(x, factors)]))
    close(color_jitter(x, ones, ones, factors, zero),
                               torch.stack([TF.adjust_saturation(f, float(s)) for f, s in zip(x, factors)]))
    hues = torch.tensor([-0.1, 0.03, 0.1])
    torch.testing.assert_close(adjust_hue(x, hues), torch.stack([TF.adjust_hue(f, float(h)) for f, h in zip(x, hues)]),
                               atol=1e-4, rtol=0)
    sig = torch.tensor([0.5, 1.0, 2.0])
    torch.testing.assert_close(gaussian_blur(x, sig, 5),
                               torch.stack([TF.gaussian_blur(f, [5, 5], [float(s)] * 2) for f, s in zip(x, sig)]),
                               atol=1e-5, rtol=0)


def test_frame_augment_draws_per_frame_and_can_be_turned_off():
    x = torch.rand(1, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(0)).repeat(16, 1, 1, 1)
    out = FrameAugment(AugmentConfig())(x, generator=torch.Generator().manual_seed(1))
    assert out.shape == x.shape and 0 <= float(out.min()) and float(out.max()) <= 1
    distinct = {tuple(np.round(f.mean((1, 2)).numpy(), 4)) for f in out}
    assert len(distinct) > 8  # identical inputs, different random parameters per frame
    off = AugmentConfig(color_jitter=False, grayscale=False, blur=False)
    torch.testing.assert_close(FrameAugment(off)(x), x)
    assert not off.per_frame


# ---------------------------------------------------------------- corpora


def write_epic_tree(root: Path) -> None:
    for participant, video, n in (("P01", "P01_01", 6), ("P01", "P01_02", 4), ("P02", "P02_01", 5),
                                  ("P09", "P09_01", 5)):
        d = root / "rgb_frames" / participant / video
        d.mkdir(parents=True)
        for k in range(1, n + 1):
            img = np.full((24, 40, 3), (10 * k, 100, 200), np.uint8)  # RGB
            cv2.imwrite(str(d / f"frame_{k:010d}.jpg"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def test_epic_corpus_reads_the_distributed_layout(tmp_path):
    write_epic_tree(tmp_path / "EPIC")
    videos = epic_videos(tmp_path / "EPIC", "P01-P02")
    assert [v.name for v in videos] == ["P01_01", "P01_02", "P02_01"]
    assert [len(v) for v in videos] == [6, 4, 5]
    frames = videos[0].frames([0, 5])
    assert frames.shape == (2, 24, 40, 3) and frames.dtype == np.uint8
    assert abs(int(frames[1, 5, 5, 0]) - 60) <= 6 and abs(int(frames[1, 5, 5, 2]) - 200) <= 6  # RGB order kept
    assert len(epic_videos(tmp_path / "EPIC" / "rgb_frames", "all")) == 4
    assert parse_participants("P01-P03,P09") == {"P01", "P02", "P03", "P09"}
    with pytest.raises(CorpusError, match=r"participants present: \['P01', 'P02', 'P09'\]"):
        epic_videos(tmp_path / "EPIC", "P03-P07")
    with pytest.raises(CorpusError, match="not a folder"):
        epic_videos(tmp_path / "missing")
    with pytest.raises(CorpusError, match="bad participant"):
        parse_participants("kitchen1")


def test_video_file_corpus(tmp_path):
    writer = cv2.VideoWriter(str(tmp_path / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (32, 24))
    for k in range(12):
        writer.write(np.full((24, 32, 3), 20 * k, np.uint8))
    writer.release()
    (tmp_path / "notes.txt").write_text("not a video")
    videos = video_file_corpus(tmp_path)
    assert len(videos) == 1 and isinstance(videos[0], FileVideo) and videos[0].name == "clip"
    assert len(videos[0]) == 12
    frames = videos[0].frames([0, 11, 5])
    assert frames.shape == (3, 24, 32, 3) and frames.dtype == np.uint8
    assert frames[0].mean() < frames[2].mean() < frames[1].mean()  # brightness follows the frame index
    with pytest.raises(CorpusError, match=r"file types present: \['.mp4', '.txt'\]"):
        video_file_corpus(tmp_path, extensions=(".webm",))


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory) -> Path:
    from progressor_lerobot.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("synthetic") / "bars", "local/bars", n_correct=16,
                                  n_failed=6, length=40, image_size=SIZE, seed=0)


def test_lerobot_corpus_filters_episodes_by_success(synthetic_root):
    success = lerobot_videos(str(synthetic_root))
    failed = lerobot_videos(str(synthetic_root), episodes="failed")
    assert (len(success), len(failed), len(lerobot_videos(str(synthetic_root), episodes="all"))) == (16, 6, 22)
    # Episodes alternate correct / failed for the first 12, correct first.
    assert [v.name[-2:] for v in failed] == ["01", "03", "05", "07", "09", "11"]
    assert all(v.success for v in success) and not any(v.success for v in failed)
    frames = success[0].frames([0, 39, 20, 39])
    assert frames.shape == (4, SIZE, SIZE, 3) and frames.dtype == np.uint8
    yellow = (frames[..., 0] > 150).mean(axis=(1, 2))  # the bar is yellow (230, 200, 40)
    assert yellow[0] < yellow[2] < yellow[1] and yellow[1] == yellow[3]
    with pytest.raises(CorpusError, match=r"no video camera 'observation.images.top'.*observation.images.fixed"):
        lerobot_videos(str(synthetic_root), camera="top")


def test_loader_workers_decode_lerobot_triplets(synthetic_root):
    videos = lerobot_videos(str(synthetic_root))[:3]
    loader = make_loader(TripletDataset(videos, SharedTransform(24, AugmentConfig()), seed=1), 4, num_workers=1)
    batch = next(iter(loader))
    assert batch["o_i"].shape == batch["o_d"].shape == (4, 3, 24, 24) and batch["o_i"].dtype == torch.uint8
    assert batch["delta"].shape == (4,) and ((batch["delta"] > 0) & (batch["delta"] < 1)).all()
    device_batch = to_device(batch, torch.device("cpu"))
    assert device_batch["o_j"].dtype == torch.float32 and float(device_batch["o_j"].max()) <= 1.0


def test_loader_workers_decode_after_the_parent_did(synthetic_root):
    # Regression: the parent decoding first (held-out set, a preview) filled a decoder cache that forked
    # workers inherited, sharing its file handle; two workers then read garbage from torchcodec
    # ("Invalid data found when processing input"). Each process must open its own decoders.
    videos = lerobot_videos(str(synthetic_root))
    for v in videos:
        v.frames([0, len(v) - 1])
    loader = make_loader(TripletDataset(videos, SharedTransform(SIZE, AugmentConfig.none()), seed=3), 4, num_workers=2)
    batches = [b for _, b in zip(range(10), loader)]
    assert len(batches) == 10
    for b in batches:
        yellow = {k: (b[k][:, 0] > 150).float().mean(dim=(1, 2)) for k in ("o_i", "o_j", "o_g")}
        # The bar only grows along a correct episode: frames decoded in the workers are the requested ones.
        assert (yellow["o_i"] <= yellow["o_j"] + 1e-6).all() and (yellow["o_j"] <= yellow["o_g"] + 1e-6).all()
        assert (yellow["o_g"] > yellow["o_i"]).any()


def test_corpus_cli_flags(synthetic_root, tmp_path):
    parser = add_corpus_args(argparse.ArgumentParser())
    args = parser.parse_args(["--corpus", f"lerobot:{synthetic_root}", "--episodes", "failed", "--preload", "16"])
    videos = corpus_from_args(args)
    assert len(videos) == 6 and isinstance(videos[0], InMemoryVideo) and videos[0].frames([0]).shape == (1, 16, 16, 3)
    with pytest.raises(CorpusError, match="KIND:LOCATION"):
        load_corpus("hdf5:/data")
    with pytest.raises(CorpusError, match="no LeRobot dataset"):
        load_corpus(f"lerobot:{tmp_path}/absent@{tmp_path}/absent")


# ---------------------------------------------------------------- pretraining and push-back


def visible(videos) -> list[InMemoryVideo]:
    """The part of each synthetic episode where the bar still moves (afterwards progress is invisible)."""
    return [InMemoryVideo(v.name, v.data[:VISIBLE]) for v in preload(videos, SIZE)]


@pytest.fixture(scope="module")
def pretrained(synthetic_root, tmp_path_factory):
    videos = visible(lerobot_videos(str(synthetic_root)))
    train, held = videos[:13], videos[13:]
    config = PretrainConfig(model="tiny", batch_size=32, steps=300, lr=5e-4, augment=AugmentConfig.none(),
                            num_workers=0, held_out_triplets=128, log_every=50, eval_every=150, save_every=150)
    out = tmp_path_factory.mktemp("pretrain")
    final, history = pretrain(train, config, out, held_out=held)
    return {"dir": out, "model": final, "history": history, "train": train, "held": held}


def test_pretraining_makes_mu_track_delta_on_held_out_videos(pretrained):
    model = Progressor.from_pretrained(pretrained["model"]).eval()
    mus, deltas = [], []
    for video in pretrained["held"]:
        x = preprocess_frames(video.data, SIZE)
        n = len(x)
        with torch.no_grad():  # the annotation view: initial frame, every frame, final frame
            mus.append(model(x[:1].expand(n, -1, -1, -1), x, x[-1:].expand(n, -1, -1, -1)).mean.numpy())
        deltas.append(np.arange(n) / (n - 1))
    mu, delta = np.concatenate(mus), np.concatenate(deltas)
    assert spearmanr(mu, delta).statistic > 0.9
    assert np.abs(mu - delta).mean() < 0.2
    # Logged: loss, negative loss, held-out |mu - delta| (which fell from its step-0 value).
    history = pretrained["history"]
    assert history[0]["step"] == 0 and history[-1]["step"] == 300
    assert history[-1]["neg_loss"] == -history[-1]["loss"]
    assert history[-1]["heldout_abs_err"] < history[0]["heldout_abs_err"]
    logged = [json.loads(line) for line in (pretrained["dir"] / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logged if "heldout_abs_err" in r] == [0, 150, 300]


def test_pretraining_writes_safetensors_checkpoints(pretrained):
    ckpt = latest_checkpoint(pretrained["dir"])
    assert ckpt.name == "step_00000300"
    assert {p.name for p in ckpt.iterdir()} >= {"config.json", "model.safetensors", "optimizer.pt",
                                               "training_state.json"}
    optim = torch.load(ckpt / "optimizer.pt", weights_only=True)
    assert optim["state"] and optim["param_groups"][0]["lr"] == 5e-4
    state = json.loads((ckpt / "training_state.json").read_text())
    assert state["step"] == 300 and state["config"]["pretrain"]["batch_size"] == 32
    assert (pretrained["dir"] / "checkpoints" / "step_00000150").is_dir()
    assert Progressor.from_pretrained(ckpt).config.name == "tiny"  # a checkpoint is also a model folder


def test_resume_continues_from_the_latest_checkpoint(tmp_path):
    videos = constant_videos(3, length=10)
    config = PretrainConfig(model="tiny", batch_size=4, steps=3, augment=AugmentConfig.none(), num_workers=0,
                            held_out_fraction=0.0, log_every=1, eval_every=10**6, save_every=3)
    pretrain(videos, config, tmp_path)
    with pytest.raises(FileExistsError, match="--resume"):
        pretrain(videos, config, tmp_path)
    _, history = pretrain(videos, PretrainConfig(**{**config.__dict__, "steps": 5}), tmp_path, resume=True)
    assert [r["step"] for r in history] == [4, 5]
    assert latest_checkpoint(tmp_path).name == "step_00000005"
    # The optimizer state came back too: Adam's step counter went on from 3 (a fresh optimizer would say 2).
    optim = torch.load(latest_checkpoint(tmp_path) / "optimizer.pt", weights_only=True)
    assert {float(s["step"]) for s in optim["state"].values()} == {5.0}
    # A checkpoint of another network is refused with the keys that differ, not a traceback.
    with pytest.raises(ValueError, match=r"does not match the Progressor 'small' network(.|\n)*same --model"):
        pretrain(videos, PretrainConfig(**{**config.__dict__, "model": "small", "steps": 6}), tmp_path, resume=True)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        pretrain(videos, config, tmp_path / "fresh", resume=True)


def test_load_pretrained_accepts_a_run_folder_and_rejects_other_files(pretrained, tmp_path):
    from progressor_lerobot.training.pretrain import load_pretrained

    # A pretraining output folder stands for its final model, as annotate_rewards.py --checkpoint takes it.
    model = load_pretrained(pretrained["dir"])
    ref = Progressor.from_pretrained(pretrained["model"])
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), ref.state_dict().values()))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(FileNotFoundError, match="release .pth"):
        load_pretrained(tmp_path / "notes.txt")
    with pytest.raises(FileNotFoundError, match="no config.json"):
        load_pretrained(tmp_path)


def test_push_back_lowers_non_expert_mu_and_keeps_expert_progress(pretrained, synthetic_root, tmp_path):
    non_expert = preload(lerobot_videos(str(synthetic_root), episodes="failed"), SIZE)
    # "own": a failed episode's own later frame is its goal; the bar then looks like real (half) progress.
    config = RefineConfig(steps=100, batch_size=32, non_expert_batch_size=32, lr=2e-4, non_expert_goal="own",
                          augment=AugmentConfig.none(), num_workers=0, held_out_fraction=0.0,
                          log_every=20, eval_every=10**6, save_every=10**6)
    before_model = Progressor.from_pretrained(pretrained["model"]).eval()
    non_set = HeldOutSet(non_expert, SIZE, 128, 2000, 0.1, seed=7)
    exp_set = HeldOutSet(pretrained["held"], SIZE, 128, 2000, 0.1, seed=7)
    before_non, before_exp = non_set.evaluate(before_model), exp_set.evaluate(before_model)
    final, history = refine(pretrained["model"], pretrained["train"], non_expert, config, tmp_path)
    after = Progressor.from_pretrained(final).eval()
    after_non, after_exp = non_set.evaluate(after), exp_set.evaluate(after)
    assert before_non["mu"] > 0.2
    assert after_non["mu"] < 0.8 * before_non["mu"]
    assert after_exp["abs_err"] < before_exp["abs_err"] + 0.05 and after_exp["abs_err"] < 0.2
    assert history[-1]["push_back"] >= 0 and "non_expert_mu" in history[-1]


# ---------------------------------------------------------------- CLIs


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pretrain_cli_runs_and_rejects_bad_input(synthetic_root, tmp_path, capsys):
    cli = load_script("pretrain_progressor")
    args = ["--config", "small", "--model", "tiny", "--corpus", f"lerobot:{synthetic_root}", "--preload", "32",
            "--steps", "2", "--batch-size", "4", "--num-workers", "0", "--no-augment", "--output-dir",
            str(tmp_path / "run")]
    assert cli.main(args) == 0
    assert (tmp_path / "run" / "model" / "model.safetensors").is_file()
    assert cli.main(["--corpus", f"epic:{tmp_path / 'nothing'}", "--output-dir", str(tmp_path / "x")]) == 2
    assert "expected" in capsys.readouterr().err
    config = cli.config_from_args(cli.build_parser().parse_args(["--corpus", "epic:/x", "--output-dir", "o"]))
    assert (config.batch_size, config.steps, config.lr, config.max_gap, config.eps, config.distractor_weight) == \
        (128, 30_000, 2e-4, 2000, 0.1, 0.05)
    assert config.model == "epic" and config.augment == AugmentConfig()


def test_refine_cli_rejects_bad_input(synthetic_root, tmp_path, capsys):
    cli = load_script("refine_progressor")
    base = ["--corpus", f"lerobot:{synthetic_root}", "--output-dir", str(tmp_path / "r")]
    assert cli.main(["--pretrained", str(tmp_path / "missing"), "--non-expert", f"lerobot:{synthetic_root}"] + base) == 2
    assert "no pretrained model" in capsys.readouterr().err
    assert cli.main(["--pretrained", str(tmp_path), "--non-expert", "videos:/tmp"] + base) == 2
    assert "expected a LeRobot dataset" in capsys.readouterr().err
    config = cli.config_from_args(cli.build_parser().parse_args(
        ["--pretrained", "p", "--non-expert", "lerobot:x", "--corpus", "lerobot:y", "--output-dir", "o"]))
    assert (config.beta, config.sigma, config.non_expert_goal) == (0.9, "predicted", "expert")
