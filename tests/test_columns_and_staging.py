"""Column writing, atomic staging and recipe resolution: the shared plumbing of every command."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from progressor_lerobot import columns, staging
from progressor_lerobot.recipes import RecipeError, resolve_dataset
from progressor_lerobot.synthetic import make_synthetic_dataset


def tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_synthetic_dataset(tmp_path_factory.mktemp("ds") / "syn", n_correct=2, n_failed=2, length=10,
                                  image_size=32)


def test_add_replace_remove_columns(dataset, tmp_path):
    root = tmp_path / "copy"
    frames = columns.frame_table(dataset)
    assert list(frames["index"]) == list(range(40))
    assert list(frames.groupby("episode_index")["episode_success"].first()) == [1, 0, 1, 0]

    reward = np.linspace(-1, 1, 40)
    columns.write_frame_columns(dataset, {"reward.progressor": reward, "reward.progressor.mu": reward * 2},
                                output_root=root, provenance={"annotator": "progressor"})
    assert columns.reward_columns(dataset) == []  # the source is untouched
    assert columns.reward_columns(root) == ["reward.progressor", "reward.progressor.mu"]
    got = columns.read_frame_columns(root, ["reward.progressor"])["reward.progressor"]
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, reward.astype(np.float32))
    assert columns.read_provenance(root)["reward.progressor"] == {"annotator": "progressor"}

    columns.write_frame_columns(root, {"reward.progressor": reward + 1}, remove=["reward.progressor.mu"])
    assert columns.reward_columns(root) == ["reward.progressor"]
    assert "reward.progressor.mu" not in columns.read_provenance(root)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/synthetic", root=root)
    assert ds[7]["reward.progressor"].item() == pytest.approx(reward[7] + 1, abs=1e-6)
    assert ds.meta.stats["reward.progressor"]["max"][0] == pytest.approx(2.0)
    assert ds.meta.stats["reward.progressor"]["mean"][0] == pytest.approx(1.0, abs=1e-6)
    assert ds.meta.features["reward.progressor"]["shape"] == (1,)
    # videos are shared with the source, not re-encoded
    vid = next((root / "videos").rglob("*.mp4"))
    assert vid.read_bytes() == (dataset / vid.relative_to(root)).read_bytes()


def test_bad_columns_write_nothing(dataset):
    before = tree_digest(dataset)
    with pytest.raises(ValueError, match="non-finite"):
        columns.write_frame_columns(dataset, {"reward.x": np.full(40, np.nan)})
    with pytest.raises(ValueError, match="has 3 values but"):
        columns.write_frame_columns(dataset, {"reward.x": np.zeros(3)})
    with pytest.raises(ValueError, match="cannot be replaced"):
        columns.write_frame_columns(dataset, {"observation.images.fixed": np.zeros(40)})
    with pytest.raises(KeyError, match="not in dataset"):
        columns.read_frame_columns(dataset, ["reward.nope"])
    assert tree_digest(dataset) == before
    assert not list(dataset.parent.glob(".*staging*"))


def test_staging_failure_and_stale_folders(dataset, tmp_path):
    target = tmp_path / "target"
    staging.copy_dataset(dataset, target)
    before = tree_digest(target)
    with pytest.raises(RuntimeError, match="boom"):
        with staging.staged_dataset(target, copy_from=target) as stage:
            (stage / "meta" / "info.json").write_text("{}")
            raise RuntimeError("boom")
    assert tree_digest(target) == before
    # a folder left by a killed writer (its pid no longer exists) is removed by the next run
    stale = target.parent / f".{target.name}.staging-999999999"
    stale.mkdir()
    with staging.staged_dataset(target, copy_from=target):
        pass
    assert not stale.exists()
    assert tree_digest(target) == before
    with pytest.raises(FileExistsError, match="--overwrite"):
        with staging.staged_dataset(target):
            pass


def test_resolve_dataset(dataset, monkeypatch, tmp_path):
    monkeypatch.setenv("PROGRESSOR_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(RecipeError) as err:
        resolve_dataset("sim_drawer_open")
    msg = str(err.value)
    assert "make_sim_demos.py --task drawer-open" in msg and "Recipes:" in msg and "ur5_drawer_open" in msg
    with pytest.raises(RecipeError, match="no LeRobot dataset for --repo 'local/unknown'"):
        resolve_dataset("local/unknown")
    recipe = resolve_dataset("sim_drawer_open", root=dataset)
    assert recipe.repo_id == "local/sim_drawer_open" and recipe.camera == "observation.images.fixed"
    assert recipe.goal.episode is None and recipe.goal.frame == -1
    plain = resolve_dataset("local/synthetic", root=dataset)
    assert plain.dataset_root() == dataset and plain.recipe_file is None
    # a recipe's relative root lives under $PROGRESSOR_DATA
    staging.copy_dataset(dataset, tmp_path / "data" / "sim_drawer_open")
    monkeypatch.setenv("PROGRESSOR_DATA", str(tmp_path / "data"))
    assert resolve_dataset("sim_drawer_open").dataset_root() == tmp_path / "data" / "sim_drawer_open"
