"""Relabelling episode_success on an existing dataset, in place and atomically."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from progressor_lerobot.labeling import LabelError, label_episodes, parse_episode_list, success_per_episode
from progressor_lerobot.synthetic import make_synthetic_dataset

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "label_episodes.py"
REPO = "local/test_label"
N_EPISODES, LENGTH = 6, 8


def _load_cli():
    spec = importlib.util.spec_from_file_location("label_episodes_cli", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    # 3 correct + 3 failed, alternating correct/failed: labels 1,0,1,0,1,0.
    root = tmp_path_factory.mktemp("label") / "ds"
    return make_synthetic_dataset(root, repo_id=REPO, n_correct=3, n_failed=3, length=LENGTH, image_size=32, seed=1)


def _per_episode_success(root: Path) -> list[int]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root)
    hf = ds.hf_dataset.with_format("numpy")
    ep = np.asarray(hf["episode_index"])
    success = np.asarray(hf["episode_success"]).reshape(-1)
    labels = []
    for e in range(ds.meta.total_episodes):
        values = set(success[ep == e].tolist())
        assert len(values) == 1, f"episode {e} has mixed labels {values}"
        labels.append(values.pop())
    return labels


def test_parse_episode_list():
    assert parse_episode_list("3,5,7") == [3, 5, 7]
    assert parse_episode_list(" 7, 3,3, 10-12 ") == [3, 7, 10, 11, 12]
    assert parse_episode_list("") == []
    with pytest.raises(LabelError, match="'x' is not an episode index"):
        parse_episode_list("1,x")
    with pytest.raises(LabelError, match="'5-2'"):
        parse_episode_list("5-2")


def test_success_per_episode():
    np.testing.assert_array_equal(success_per_episode(5, [1, 3], listed_are_correct=False), [1, 0, 1, 0, 1])
    np.testing.assert_array_equal(success_per_episode(5, [1, 3], listed_are_correct=True), [0, 1, 0, 1, 0])
    with pytest.raises(LabelError, match=r"unknown episode index\(es\) \[5, 9\]; the dataset has episodes 0\.\.4"):
        success_per_episode(5, [1, 5, 9], listed_are_correct=False)


def test_relabel_failed_then_correct(dataset):
    assert _per_episode_success(dataset) == [1, 0, 1, 0, 1, 0]
    video_before = sorted(p.stat().st_ino for p in (dataset / "videos").rglob("*.mp4"))

    labels = label_episodes(dataset, failed=[0, 4])
    assert labels.tolist() == [0, 1, 1, 1, 0, 1]
    assert _per_episode_success(dataset) == [0, 1, 1, 1, 0, 1]

    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["features"]["episode_success"]["dtype"] == "int64"
    assert info["features"]["episode_success"]["shape"] == [1]
    stats = json.loads((dataset / "meta" / "stats.json").read_text())["episode_success"]
    assert stats["mean"] == pytest.approx([4 / 6]) and stats["min"] == [0] and stats["max"] == [1]
    # Videos are not re-encoded by a relabel.
    assert sorted(p.stat().st_ino for p in (dataset / "videos").rglob("*.mp4")) == video_before

    label_episodes(dataset, correct=[5])
    assert _per_episode_success(dataset) == [0, 0, 0, 0, 0, 1]
    assert not any(p.name.startswith(".ds") for p in dataset.parent.iterdir())


def test_cli_relabels_and_refuses_bad_input(dataset, capsys):
    cli = _load_cli()
    assert cli.main(["--repo", REPO, "--root", str(dataset), "--failed", "1,3-4"]) == 0
    assert "failed: [1, 3, 4]" in capsys.readouterr().out
    assert _per_episode_success(dataset) == [1, 0, 1, 0, 0, 1]
    data_before = {p: p.read_bytes() for p in (dataset / "data").rglob("*.parquet")}

    # Unknown episodes: clear error with the valid range, dataset untouched.
    assert cli.main(["--repo", REPO, "--root", str(dataset), "--correct", "2,6,40"]) == 2
    err = capsys.readouterr().err
    assert f"unknown episode index(es) [6, 40]; the dataset has episodes 0..{N_EPISODES - 1}" in err
    assert {p: p.read_bytes() for p in (dataset / "data").rglob("*.parquet")} == data_before
    assert _per_episode_success(dataset) == [1, 0, 1, 0, 0, 1]

    # A dataset that does not exist.
    assert cli.main(["--repo", "local/nowhere", "--root", str(dataset.parent / "nowhere"), "--failed", "1"]) == 2
    assert "no LeRobot dataset for --repo 'local/nowhere'" in capsys.readouterr().err

    # --failed and --correct are mutually exclusive, and one is required.
    with pytest.raises(SystemExit):
        cli.main(["--repo", REPO, "--root", str(dataset), "--failed", "1", "--correct", "2"])
    assert "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--repo", REPO, "--root", str(dataset)])
    assert "one of the arguments --failed --correct is required" in capsys.readouterr().err


def test_labels_a_dataset_without_episode_success(tmp_path):
    from progressor_lerobot.columns import write_frame_columns

    src = make_synthetic_dataset(tmp_path / "src", repo_id=REPO, n_correct=1, n_failed=1, length=LENGTH, seed=2)
    plain = write_frame_columns(src, {}, remove=["episode_success"], output_root=tmp_path / "plain")
    assert "episode_success" not in json.loads((plain / "meta" / "info.json").read_text())["features"]

    assert label_episodes(plain, correct=[1]).tolist() == [0, 1]
    assert _per_episode_success(plain) == [0, 1]
    with pytest.raises(LabelError, match="give exactly one of --failed or --correct"):
        label_episodes(plain, failed=[0], correct=[1])
