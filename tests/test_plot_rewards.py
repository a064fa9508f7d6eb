"""plot_rewards.py: the .rrd read back with Rerun's own reader holds the dataset's rewards and a blueprint."""

from __future__ import annotations

import io
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pytest

from conftest import load_script
from progressor_lerobot.columns import frame_table, read_frame_columns, write_frame_columns
from progressor_lerobot.synthetic import make_synthetic_dataset

LENGTH = 12


plot_rewards = load_script("plot_rewards")


@pytest.fixture(scope="module")
def annotated(tmp_path_factory) -> Path:
    """2 correct + 2 failed episodes of 12 frames with Progressor (mu, sigma) and VIP reward columns."""
    root = make_synthetic_dataset(tmp_path_factory.mktemp("plot") / "syn", "local/syn", n_correct=2, n_failed=2,
                                  length=LENGTH, image_size=32, seed=1)
    table = frame_table(root)
    t = table["frame_index"].to_numpy().astype(np.float64)
    ok = np.stack(table["episode_success"].to_numpy()).reshape(-1) == 1
    ep = table["episode_index"].to_numpy()
    progress = np.where(ok, t / (LENGTH - 1), np.minimum(t / (LENGTH - 1), 0.5)) + 0.01 * ep
    rng = np.random.default_rng(0)
    write_frame_columns(root, {
        "reward.progressor": progress - 0.05,
        "reward.progressor.mu": progress,
        "reward.progressor.sigma": 0.1 + 0.05 * rng.random(len(t)),
        "reward.vip": -3 * progress + rng.normal(0, 0.1, len(t)),
    })
    return root


def _scalars(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """entity path -> (frame, value) of every Scalars series in the recording, sorted by frame."""
    from rerun.experimental import RrdReader

    parts: dict[str, list] = {}
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        if chunk.is_static or "Scalars:scalars" not in batch.schema.names:
            continue
        frames = batch.column("frame").to_numpy()
        values = np.array([v[0] for v in batch.column("Scalars:scalars").to_pylist()])
        parts.setdefault(chunk.entity_path, []).append((frames, values))
    out = {}
    for entity, pieces in parts.items():
        frames = np.concatenate([p[0] for p in pieces])
        values = np.concatenate([p[1] for p in pieces])
        order = np.argsort(frames, kind="stable")
        out[entity] = (frames[order], values[order])
    return out


def _images(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    from rerun.experimental import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        if "EncodedImage:blob" in batch.schema.names:
            blobs = [bytes(b[0]) for b in batch.column("EncodedImage:blob").to_pylist()]
            out.setdefault(chunk.entity_path, []).extend(zip(batch.column("frame").to_pylist(), blobs))
    return out


def _blueprint(path: Path) -> dict[str, list[str]]:
    """View origins, view names and container names of every blueprint in the file."""
    from rerun.experimental import RrdReader

    reader = RrdReader(path)
    found: dict[str, list[str]] = {"origins": [], "views": [], "containers": []}
    keys = {"ViewBlueprint:space_origin": "origins", "ViewBlueprint:display_name": "views",
            "ContainerBlueprint:display_name": "containers"}
    for store in reader.blueprints():
        for chunk in reader.store(store=store).stream():
            batch = chunk.to_record_batch()
            for column, key in keys.items():
                if column in batch.schema.names:
                    found[key] += [v[0] for v in batch.column(column).to_pylist() if v]
    return found


def _per_episode(root: Path, column: str) -> dict[int, np.ndarray]:
    table = frame_table(root)
    values = read_frame_columns(root, [column])[column].reshape(len(table))
    eps = table["episode_index"].to_numpy()
    return {int(e): values[eps == e][np.argsort(table["frame_index"].to_numpy()[eps == e])] for e in np.unique(eps)}


def test_rrd_holds_the_dataset_rewards_images_summary_and_blueprint(annotated, tmp_path, capsys):
    rrd = tmp_path / "rewards.rrd"
    rc = plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--save", str(rrd), "--camera", "fixed"])
    assert rc == 0, capsys.readouterr().err
    series = _scalars(rrd)

    for column, suffix in [("reward.progressor", ""), ("reward.progressor.mu", "/mu"), ("reward.vip", "")]:
        annotator = column.split(".")[1]
        for ep, expected in _per_episode(annotated, column).items():
            frames, values = series[f"/episodes/ep_{ep:06d}/reward/{annotator}{suffix}"]
            np.testing.assert_array_equal(frames, np.arange(LENGTH))
            # float32 in the dataset, float64 in Rerun: the same numbers exactly.
            np.testing.assert_array_equal(values, expected.astype(np.float64))
    mu, sigma = _per_episode(annotated, "reward.progressor.mu"), _per_episode(annotated, "reward.progressor.sigma")
    for ep in mu:
        base = f"/episodes/ep_{ep:06d}/reward/progressor"
        np.testing.assert_allclose(series[f"{base}/mu_plus_sigma"][1], mu[ep].astype(float) + sigma[ep], rtol=1e-12)
        np.testing.assert_allclose(series[f"{base}/mu_minus_sigma"][1], mu[ep].astype(float) - sigma[ep], rtol=1e-12)
    assert not any("reward/vip/mu" in e for e in series)  # VIP has no mu/sigma columns, so no band

    # Summary: the mean over correct episodes (0 and 2) and over failed ones (1 and 3) at each frame.
    vip = _per_episode(annotated, "reward.vip")
    np.testing.assert_allclose(series["/summary/raw/vip/correct"][1], (vip[0] + vip[2]) / 2, rtol=1e-6)
    np.testing.assert_allclose(series["/summary/raw/vip/failed"][1], (vip[1] + vip[3]) / 2, rtol=1e-6)
    std = np.abs(vip[1] - vip[3]) / 2
    np.testing.assert_allclose(series["/summary/raw/vip/failed/plus_std"][1], (vip[1] + vip[3]) / 2 + std, rtol=1e-5)
    everything = np.concatenate(list(vip.values())).astype(float)
    expected = ((vip[0] + vip[2]) / 2 - everything.min()) / np.ptp(everything)
    np.testing.assert_allclose(series["/summary/normalised/vip/correct"][1], expected, rtol=1e-5, atol=1e-7)

    # Camera frames decoded from the video: one per frame; a correct episode's bar fills up over time.
    from PIL import Image

    images = _images(rrd)
    assert sorted(images) == [f"/episodes/ep_{e:06d}/camera/fixed" for e in range(4)]
    episode0 = sorted(images["/episodes/ep_000000/camera/fixed"])
    assert [t for t, _ in episode0] == list(range(LENGTH))
    first, last = (np.asarray(Image.open(io.BytesIO(blob))) for _, blob in (episode0[0], episode0[-1]))
    assert first.shape == (32, 32, 3)

    def yellow(img):  # the bar is (230, 200, 40) on a bluish background
        return float(np.mean((img[16, :, 0] > 150) & (img[16, :, 2] < 120)))

    assert yellow(first) < 0.2 and yellow(last) > 0.8

    layout = _blueprint(rrd)
    assert "Summary: correct vs failed" in layout["containers"]
    assert {"episode 0 (correct)", "episode 1 (failed)", "episode 2 (correct)", "episode 3 (failed)"} <= set(layout["containers"])
    assert "episodes/ep_000003/camera/fixed" in layout["origins"]
    assert {"episodes/ep_000003/reward/progressor", "episodes/ep_000003/reward/vip", "summary/raw/vip",
            "summary/normalised"} <= set(layout["origins"])
    assert not any("wrist" in o for o in layout["origins"])  # --camera fixed only

    # Rerun's own verifier loads and interprets every chunk, blueprint included.
    verified = subprocess.run([plot_rewards.rerun_executable(), "rrd", "verify", str(rrd)], capture_output=True,
                              text=True, timeout=120)
    assert verified.returncode == 0, verified.stderr


def test_episode_subset_and_no_camera(annotated, tmp_path):
    rrd = tmp_path / "subset.rrd"
    assert plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--save", str(rrd), "--episodes", "1,2",
                              "--annotators", "vip", "--camera", "none"]) == 0
    series = _scalars(rrd)
    episodes = {e.split("/")[2] for e in series if e.startswith("/episodes/")}
    assert episodes == {"ep_000001", "ep_000002"}
    assert not any("progressor" in e for e in series)
    assert "/summary/raw/vip/correct" in series  # the summary still covers every episode
    assert _images(rrd) == {}


def test_png_has_the_requested_size(annotated, tmp_path, capsys):
    from progressor_lerobot.viz.summary_png import png_size

    png = tmp_path / "summary.png"
    assert plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--png", str(png), "--png-size", "900x600"]) == 0
    assert png_size(png) == (900, 600)
    import matplotlib.image

    pixels = matplotlib.image.imread(png)
    assert pixels.shape[:2] == (600, 900)
    assert pixels[..., :3].std() > 0.05  # lines and text, not a blank canvas
    assert not list(tmp_path.glob("*.rrd"))  # --png alone makes no recording


def test_spawn_and_serve_open_the_written_recording(annotated, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(plot_rewards.subprocess, "Popen", lambda cmd, **kw: calls.append(("spawn", cmd)))
    monkeypatch.setattr(plot_rewards.subprocess, "run", lambda cmd, **kw: calls.append(("serve", cmd)))
    assert plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--camera", "none", "--episodes", "0",
                              "--spawn", "--serve", "--web-port", "9123"]) == 0
    (_, spawn), (_, serve) = calls
    rrd = Path(spawn[-1])
    assert rrd.suffix == ".rrd" and rrd.stat().st_size > 0 and serve[-1] == str(rrd)
    assert serve[1:] == ["--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", "9123", str(rrd)]


def test_log_annotation_logs_episodes_as_they_come(tmp_path):
    import rerun as rr

    from progressor_lerobot.viz.rerun_plots import log_annotation

    rrd = tmp_path / "annotate.rrd"
    rec = rr.RecordingStream("test_annotate", recording_id=uuid.uuid4())
    rec.set_sinks(rr.FileSink(str(rrd)))
    frames = np.zeros((5, 8, 8, 3), dtype=np.uint8)
    r = np.linspace(0, 1, 5)
    log_annotation(rec, 7, True, {"observation.images.fixed": frames},
                   {"reward.progressor": r, "reward.progressor.mu": r + 0.1, "reward.progressor.sigma": np.full(5, 0.2)})
    log_annotation(rec, 8, False, None, {"progressor": r[::-1]})
    rec.flush()
    rec.disconnect()
    series = _scalars(rrd)
    np.testing.assert_allclose(series["/episodes/ep_000007/reward/progressor"][1], r)
    np.testing.assert_allclose(series["/episodes/ep_000007/reward/progressor/mu_plus_sigma"][1], r + 0.3)
    np.testing.assert_allclose(series["/episodes/ep_000008/reward/progressor"][1], r[::-1])
    assert len(_images(rrd)["/episodes/ep_000007/camera/fixed"]) == 5
    assert {"episode 7 (correct)", "episode 8 (failed)"} <= set(_blueprint(rrd)["containers"])
    with pytest.raises(ValueError, match="different lengths"):
        log_annotation(rec, 9, True, None, {"progressor": r, "progressor.mu": r[:3], "progressor.sigma": r[:3]})


def test_bad_input_says_what_was_expected(annotated, tmp_path, capsys):
    bare = write_frame_columns(annotated, {}, remove=["reward.progressor", "reward.progressor.mu",
                                                      "reward.progressor.sigma", "reward.vip"],
                               output_root=tmp_path / "bare")
    assert plot_rewards.main(["--repo", "local/syn", "--root", str(bare), "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert "no reward.* columns" in err and "python scripts/annotate_rewards.py --repo local/syn" in err

    assert plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--annotators", "r3m"]) == 2
    err = capsys.readouterr().err
    assert "['r3m']" in err and "['progressor', 'vip']" in err

    assert plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--camera", "top"]) == 2
    assert "observation.images.fixed" in capsys.readouterr().err

    assert plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--episodes", "0,9"]) == 2
    assert "episode(s) [9]" in capsys.readouterr().err

    with pytest.raises(SystemExit):
        plot_rewards.main(["--repo", "local/syn", "--root", str(annotated), "--episodes", "a,b"])
    assert "--episodes expects" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()
