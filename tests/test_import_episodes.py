"""Import of ACT-style HDF5 episodes: round trip through LeRobotDataset, and every bad input refused cleanly."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import h5py
import numpy as np
import pytest

from progressor_lerobot.importing import (
    EpisodeImportError,
    default_root,
    import_episodes,
    natural_key,
    parse_camera_map,
    plan_import,
)

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "import_episodes.py"
T, H, W = 10, 32, 32
WRIST_HW = (24, 32)  # a different size per camera is allowed; per camera it must agree across episodes
STATE_DIM, ACTION_DIM = 7, 4
REPO = "local/test_import"


def _load_cli():
    spec = importlib.util.spec_from_file_location("import_episodes_cli", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def pattern_frames(seed: int, length: int, hw: tuple[int, int]) -> np.ndarray:
    """Smooth moving colour gradients: distinct per episode and per frame, and kind to a lossy codec."""
    h, w = hw
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    frames = np.empty((length, h, w, 3), np.uint8)
    for t in range(length):
        shift = 3.0 * t + 17.0 * seed
        frames[t, ..., 0] = 128 + 100 * np.sin((x + shift) / 9.0)
        frames[t, ..., 1] = 128 + 100 * np.cos((y - shift) / 11.0)
        frames[t, ..., 2] = (40 + 20 * seed + 4 * t) % 256
    return frames


def write_episode(path: Path, seed: int, *, length: int = T, cameras=("top", "wrist"), hw=(H, W),
                  drop: str | None = None, action_length: int | None = None) -> dict:
    rng = np.random.default_rng(seed)
    data = {
        "qpos": rng.normal(size=(length, STATE_DIM)).astype(np.float32),
        "action": rng.normal(size=(action_length or length, ACTION_DIM)).astype(np.float32),
        "images": {c: pattern_frames(seed + 10 * k, length, hw if c != "wrist" else WRIST_HW)
                   for k, c in enumerate(cameras)},
    }
    with h5py.File(path, "w") as f:
        if drop != "/observations/qpos":
            f["/observations/qpos"] = data["qpos"]
        if drop != "/action":
            f["/action"] = data["action"]
        for c, frames in data["images"].items():
            # Chunked and compressed, as real recorders often write it.
            f.create_dataset(f"/observations/images/{c}", data=frames, chunks=(1, *frames.shape[1:]), compression="gzip")
    return data


def make_recordings(src: Path, stems=("episode_1", "episode_2", "episode_10")) -> list[dict]:
    src.mkdir(parents=True, exist_ok=True)
    return [write_episode(src / f"{stem}.hdf5", seed) for seed, stem in enumerate(stems)]


def write_labels(path: Path, rows: list[tuple[str, str]], header: bool = True) -> Path:
    lines = (["episode,label"] if header else []) + [f"{e},{l}" for e, l in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def leftovers(root: Path) -> list[str]:
    """The target and any staging folder of it in its parent."""
    return sorted(p.name for p in root.parent.iterdir() if p.name == root.name or p.name.startswith(f".{root.name}"))


def test_natural_order_and_camera_map_parsing():
    assert sorted(["episode_10", "episode_2", "episode_1"], key=natural_key) == ["episode_1", "episode_2", "episode_10"]
    assert parse_camera_map("top=fixed, wrist=observation.images.wrist") == {"top": "fixed", "wrist": "wrist"}
    with pytest.raises(EpisodeImportError, match="not a contract camera.*'fixed', 'wrist'"):
        parse_camera_map("top=front")
    with pytest.raises(EpisodeImportError, match="maps no HDF5 camera to 'fixed'"):
        parse_camera_map("wrist=wrist")
    with pytest.raises(EpisodeImportError, match="two HDF5 cameras to 'fixed'"):
        parse_camera_map("top=fixed,side=fixed")


def test_default_root_uses_recipe_else_lerobot_home():
    from lerobot.utils.constants import HF_LEROBOT_HOME

    from progressor_lerobot.recipes import list_recipes

    recipe = list_recipes()["ur5_drawer_open"]
    assert default_root("local/ur5_drawer_open") == (recipe.repo_id, recipe.dataset_root(), "open the drawer")
    assert default_root("ur5_drawer_open")[0] == "local/ur5_drawer_open"
    assert default_root("someone/else") == ("someone/else", Path(HF_LEROBOT_HOME) / "someone/else", None)


def test_import_round_trip_through_cli(tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = tmp_path / "rec"
    data = make_recordings(src)
    # Stems, a file name and an index (2 = episode_10 in natural order), labels in every spelling.
    labels = write_labels(tmp_path / "labels.csv", [("episode_1", "correct"), ("episode_2.hdf5", "0"), ("2", "1")])
    # As a spreadsheet might save it: byte-order mark, a comment above the header, upper case.
    labels.write_text("\ufeff# recorded on the UR5\n" + labels.read_text().replace("correct", "CORRECT"), encoding="utf-8")
    root = tmp_path / "out" / "ds"
    rc = _load_cli().main(["--src", str(src), "--labels", str(labels), "--repo", REPO, "--root", str(root),
                           "--fps", "15", "--camera-map", "top=fixed,wrist=wrist", "--task", "open the drawer"])
    assert rc == 0, capsys.readouterr().err
    assert leftovers(root) == ["ds"]

    ds = LeRobotDataset(REPO, root=root)
    assert ds.meta.total_episodes == 3 and ds.meta.total_frames == 3 * T and ds.fps == 15
    assert ds.meta.robot_type == "ur5"
    feats = ds.meta.features
    for key in ("observation.images.fixed", "observation.images.wrist", "observation.state", "action", "episode_success"):
        assert key in feats
    assert tuple(feats["observation.images.fixed"]["shape"]) == (H, W, 3)
    assert tuple(feats["observation.images.wrist"]["shape"]) == (*WRIST_HW, 3)
    assert tuple(feats["observation.state"]["shape"]) == (STATE_DIM,)

    # State, action and labels are exact (read straight from the parquet through LeRobot).
    hf = ds.hf_dataset.with_format("numpy")
    ep_index = np.asarray(hf["episode_index"])
    frame_index = np.asarray(hf["frame_index"])
    state, action = np.stack(hf["observation.state"]), np.stack(hf["action"])
    success = np.asarray(hf["episode_success"]).reshape(-1)
    for e, expected_success in enumerate([1, 0, 1]):
        sel = ep_index == e
        order = np.argsort(frame_index[sel])
        np.testing.assert_array_equal(state[sel][order], data[e]["qpos"])
        np.testing.assert_array_equal(action[sel][order], data[e]["action"])
        assert (success[sel] == expected_success).all()

    # Frames go through a lossy video codec: decoded frames must be close, and closest to their own source.
    for e in range(3):
        start = int(ds.meta.episodes["dataset_from_index"][e])
        for t in (0, T // 2, T - 1):
            item = ds[start + t]
            assert item["task"] == "open the drawer"
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == t
            for key, cam in (("observation.images.fixed", "top"), ("observation.images.wrist", "wrist")):
                decoded = (item[key].permute(1, 2, 0).numpy() * 255.0)
                err = np.abs(decoded - data[e]["images"][cam][t].astype(np.float32)).mean()
                assert err < 8.0, (e, t, key, err)
                other = data[(e + 1) % 3]["images"][cam][t].astype(np.float32)
                assert np.abs(decoded - other).mean() > 2 * err
                # Frame alignment: of all the episode's source frames, frame t is the closest.
                own = data[e]["images"][cam].astype(np.float32)
                assert int(np.abs(own - decoded).mean(axis=(1, 2, 3)).argmin()) == t


def test_existing_target_needs_overwrite(tmp_path):
    src = tmp_path / "rec"
    make_recordings(src, stems=("a", "b"))
    labels = write_labels(tmp_path / "labels.csv", [("a", "failed"), ("b", "correct")], header=False)
    root = tmp_path / "ds"
    root.mkdir()
    (root / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="--overwrite"):
        import_episodes(src, labels, repo_id=REPO, root=root, fps=30, task="t")
    assert (root / "keep.txt").read_text() == "mine"
    import_episodes(src, labels, repo_id=REPO, root=root, fps=30, task="t", overwrite=True)
    assert not (root / "keep.txt").exists() and (root / "meta" / "info.json").is_file()
    assert leftovers(root) == ["ds"]


def _bad_missing_dataset(src: Path, tmp: Path):
    make_recordings(src)
    write_episode(src / "episode_2.hdf5", 5, drop="/action")
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")]), {}


def _bad_image_sizes(src: Path, tmp: Path):
    make_recordings(src)
    write_episode(src / "episode_10.hdf5", 5, hw=(48, 48))
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")]), {}


def _bad_unknown_label(src: Path, tmp: Path):
    make_recordings(src)
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1"), ("episode_7", "0"), ("9", "1")]), {}


def _bad_unlabelled(src: Path, tmp: Path):
    make_recordings(src)
    return write_labels(tmp / "l.csv", [("episode_1", "1"), ("episode_10", "0")]), {}


def _bad_label_value(src: Path, tmp: Path):
    make_recordings(src)
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "yes"), ("2", "1")]), {}


def _bad_duplicate_label(src: Path, tmp: Path):
    make_recordings(src)
    # episode_10 by stem and by its index 2.
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("episode_10", "1"), ("2", "0")]), {}


def _bad_camera(src: Path, tmp: Path):
    make_recordings(src)
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")]), {"camera_map": "cam_high=fixed,wrist=wrist"}


def _bad_length(src: Path, tmp: Path):
    make_recordings(src)
    write_episode(src / "episode_2.hdf5", 5, action_length=T - 1)
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")]), {}


def _bad_narrow_frames(src: Path, tmp: Path):
    make_recordings(src)
    for seed, stem in enumerate(("episode_1", "episode_2", "episode_10")):
        write_episode(src / f"{stem}.hdf5", seed, hw=(32, 16))
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")]), {}


def _bad_stem_clash(src: Path, tmp: Path):
    make_recordings(src)
    write_episode(src / "episode_2.h5", 7)
    return write_labels(tmp / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")]), {}


def _bad_no_files(src: Path, tmp: Path):
    src.mkdir()
    (src / "notes.txt").write_text("x")
    return write_labels(tmp / "l.csv", [("0", "1")]), {}


BAD_CASES = {
    "missing_dataset": (_bad_missing_dataset, [r"episode_2\.hdf5: missing dataset\(s\) \['/action'\]",
                                               r"the file has: /observations/images/top \(10, 32, 32, 3\) uint8",
                                               r"/observations/qpos \(10, 7\) float32"]),
    "image_sizes": (_bad_image_sizes, [r"different image sizes \(H, W\) for camera 'top'",
                                       r"\(48, 48\): \['episode_10\.hdf5'\]", r"\(32, 32\): \['episode_1\.hdf5', 'episode_2\.hdf5'\]"]),
    "unknown_label": (_bad_unknown_label, [r"unknown episode\(s\) \[\"'episode_7' \(line 5\)\", \"'9' \(line 6\)\"\]",
                                           r"\['episode_1', 'episode_2', 'episode_10'\] or an index 0\.\.2"]),
    "unlabelled": (_bad_unlabelled, [r"no label for episode\(s\) \['episode_2 \(index 1\)'\]"]),
    "label_value": (_bad_label_value, [r"1 problem\(s\)",
                                       r"line 3: label 'yes' for '1' is not one of \['correct', '1', 'failed', '0'\]"]),
    "duplicate_label": (_bad_duplicate_label, [r"line 5: episode 'episode_10' \(index 2\) is already labelled on line 4"]),
    "camera": (_bad_camera, [r"episode_1\.hdf5: camera\(s\) \['cam_high'\] from --camera-map not present; "
                             r"cameras found under /observations/images: \['top', 'wrist'\]"]),
    "length": (_bad_length, [r"episode_2\.hdf5: length mismatch", r"/observations/qpos: 10, /action: 9, "
                             r"/observations/images/top: 10, /observations/images/wrist: 10"]),
    "narrow_frames": (_bad_narrow_frames, [r"3 problem\(s\)", r"episode_10\.hdf5: /observations/images/top frames "
                                           r"are 16 pixels wide; the video encoder needs at least 25"]),
    "stem_clash": (_bad_stem_clash, [r"several files share one episode name \(stem\): \['episode_2\.h5', 'episode_2\.hdf5'\]"]),
    "no_files": (_bad_no_files, [r"no episode files \(\*\.hdf5, \*\.h5\) in .*; it holds: \['notes\.txt'\]"]),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_is_refused_and_leaves_nothing(tmp_path, case):
    make, patterns = BAD_CASES[case]
    src = tmp_path / "rec"
    labels, kwargs = make(src, tmp_path)
    root = tmp_path / "out" / "ds"
    with pytest.raises(EpisodeImportError) as info:
        import_episodes(src, labels, repo_id=REPO, root=root, fps=30, task="t", **kwargs)
    message = str(info.value)
    assert "nothing was written" in message
    for pattern in patterns:
        assert __import__("re").search(pattern, message), f"{pattern!r} not in:\n{message}"
    assert not root.exists()
    assert not root.parent.exists() or leftovers(root) == []


def test_all_problems_reported_together(tmp_path):
    src = tmp_path / "rec"
    make_recordings(src)
    write_episode(src / "episode_1.hdf5", 3, drop="/observations/qpos")
    write_episode(src / "episode_2.hdf5", 4, action_length=3)
    labels = write_labels(tmp_path / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")])
    with pytest.raises(EpisodeImportError) as info:
        plan_import(src, labels, "top=fixed,wrist=wrist")
    assert len(info.value.problems) == 2
    assert "episode_1.hdf5: missing dataset(s) ['/observations/qpos']" in info.value.problems[0]
    assert "episode_2.hdf5: length mismatch" in info.value.problems[1]


def test_cli_bad_input_exits_with_clear_error(tmp_path, capsys):
    src = tmp_path / "rec"
    make_recordings(src)
    labels = write_labels(tmp_path / "l.csv", [("0", "1"), ("1", "0"), ("2", "1")])
    root = tmp_path / "ds"
    cli = _load_cli()
    rc = cli.main(["--src", str(src), "--labels", str(labels), "--repo", REPO, "--root", str(root),
                   "--camera-map", "front=fixed", "--task", "t"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "camera(s) ['front'] from --camera-map not present" in err and "['top', 'wrist']" in err
    assert not root.exists()
    # A repo that matches no recipe needs --task.
    rc = cli.main(["--src", str(src), "--labels", str(labels), "--repo", REPO, "--root", str(root)])
    assert rc == 2 and "--task is required" in capsys.readouterr().err
    # A sim recipe holds generated data: importing recordings into it is refused.
    rc = cli.main(["--src", str(src), "--labels", str(labels), "--repo", "sim_drawer_open", "--root", str(root)])
    assert rc == 2 and "is the sim recipe sim_drawer_open.yaml" in capsys.readouterr().err
    assert not root.exists()
