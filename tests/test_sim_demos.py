"""Sim demonstrations: SimTaskEnv, the scripted correct/failed recorder and make_sim_demos.py.

Kept small for 2 CPU cores: drawer-close (its expert succeeds in ~80 steps), 90-frame episodes,
32x32 images; the determinism check uses 20-frame failed-only datasets.
"""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from progressor_lerobot.demo_dataset import ACTION_KEY, SUCCESS_KEY, STATE_KEY
from progressor_lerobot.paths import PROJECT_ROOT
from progressor_lerobot.sim.env import ACTION_NAMES, STATE_NAMES, SimTaskEnv
from progressor_lerobot.sim.record import (
    NEXT_SUCCESS_KEY,
    ROBOT_TYPE,
    Demonstrator,
    RecordConfig,
    episode_env_seed,
    episode_rng,
    episode_plan,
    record_episode,
    rollout,
    verified,
)
from progressor_lerobot.sim.tasks import TASKS, get_task

SCRIPT = PROJECT_ROOT / "scripts" / "make_sim_demos.py"
TASK = "drawer-close"
LENGTH = 90
SIZE = 32
CAMS = ("observation.images.fixed", "observation.images.wrist")


def _cli():
    spec = importlib.util.spec_from_file_location("make_sim_demos", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frames(root: Path) -> pd.DataFrame:
    return pd.concat([pd.read_parquet(p) for p in sorted((root / "data").glob("**/*.parquet"))], ignore_index=True)


def _tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def sim_ds(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sim") / "sim_drawer_close"
    rc = _cli().main(["--task", TASK, "--correct", "2", "--failed", "2", "--repo", "local/test_sim",
                      "--root", str(root), "--episode-length", str(LENGTH), "--image-size", str(SIZE), "--seed", "0"])
    assert rc == 0
    return root


def test_dataset_loads_with_the_contract(sim_ds):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/test_sim", root=sim_ds)
    assert ds.num_episodes == 4 and ds.num_frames == 4 * LENGTH
    assert ds.fps == 30 and ds.meta.robot_type == ROBOT_TYPE and "sim" in ds.meta.robot_type
    feats = ds.meta.features
    for cam in CAMS:
        assert feats[cam]["dtype"] == "video" and tuple(feats[cam]["shape"]) == (SIZE, SIZE, 3)
    assert feats[STATE_KEY]["dtype"] == "float32" and feats[STATE_KEY]["names"] == list(STATE_NAMES)
    assert feats[ACTION_KEY]["dtype"] == "float32" and feats[ACTION_KEY]["names"] == list(ACTION_NAMES)
    assert feats[SUCCESS_KEY]["dtype"] == "int64" and feats[NEXT_SUCCESS_KEY]["dtype"] == "int64"
    item = ds[LENGTH - 1]
    for cam in CAMS:
        assert tuple(item[cam].shape) == (3, SIZE, SIZE)
    assert tuple(item[STATE_KEY].shape) == (8,) and tuple(item[ACTION_KEY].shape) == (4,)
    assert item["task"] == get_task(TASK).description
    # The two cameras see different things.
    assert not np.allclose(item[CAMS[0]].numpy(), item[CAMS[1]].numpy())


def test_labels_agree_with_the_recorded_success_signal(sim_ds):
    df = _frames(sim_ds)
    labels = []
    for ep, g in df.groupby("episode_index"):
        g = g.sort_values("frame_index")
        assert len(g) == LENGTH
        label = np.unique(np.stack(g[SUCCESS_KEY].to_numpy()))
        assert label.size == 1, f"episode {ep} mixes labels"
        success = np.stack(g[NEXT_SUCCESS_KEY].to_numpy()).ravel()
        if label[0] == 1:
            assert success[-1] == 1, f"correct episode {ep} does not end successful"
        else:
            assert success.sum() == 0, f"failed episode {ep} succeeded at some frame"
        labels.append(int(label[0]))
    assert labels == [1, 0, 1, 0]
    actions = np.stack(df[ACTION_KEY].to_numpy())
    assert actions.shape == (4 * LENGTH, 4) and np.abs(actions).max() <= 1.0


def test_recording_is_deterministic_for_a_seed(sim_ds):
    """Re-recording episode 0 gives the dataset's actions and states bit for bit."""
    df = _frames(sim_ds)
    ep0 = df[df.episode_index == 0].sort_values("frame_index")
    cfg = RecordConfig(task=TASK, n_correct=2, n_failed=2, episode_length=LENGTH, image_size=SIZE, seed=0)
    with SimTaskEnv(TASK, image_size=SIZE, max_episode_steps=LENGTH) as env:
        again = record_episode(env, cfg, index=0, correct=True)
    np.testing.assert_array_equal(again.action, np.stack(ep0[ACTION_KEY].to_numpy()))
    np.testing.assert_array_equal(again.state, np.stack(ep0[STATE_KEY].to_numpy()))
    np.testing.assert_array_equal(again.extras[NEXT_SUCCESS_KEY].ravel(), np.stack(ep0[NEXT_SUCCESS_KEY].to_numpy()).ravel())


def test_episode_env_seed_replays_the_recorded_episode(sim_ds):
    """The public env seed of episode 1 plus the dataset's actions give the dataset's states exactly."""
    seeds = [episode_env_seed(0, e, a) for e in range(4) for a in range(3)]
    assert len(set(seeds)) == len(seeds) and all(0 <= s < 2**32 for s in seeds)
    assert episode_env_seed(0, 1) == episode_rng(0, 1, 0)[0] != episode_env_seed(1, 1)
    ep1 = _frames(sim_ds).query("episode_index == 1").sort_values("frame_index")
    actions, states = np.stack(ep1[ACTION_KEY].to_numpy()), np.stack(ep1[STATE_KEY].to_numpy())
    with SimTaskEnv(TASK, image_size=SIZE, max_episode_steps=LENGTH) as env:
        env.render_frames = False  # physics only
        obs, _ = env.reset(seed=episode_env_seed(0, 1))
        replayed = []
        for action in actions:
            replayed.append(obs["agent_pos"])
            obs, *_ = env.step(action)
    np.testing.assert_array_equal(np.stack(replayed), states)


@pytest.mark.slow
def test_same_seed_same_dataset_through_the_cli(tmp_path, capsys):
    """Run the real CLI (subprocess): same seed -> same parquet and frames; no EGL noise at exit."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def args(name: str) -> list[str]:
        return ["--task", "push-block", "--correct", "0", "--failed", "1", "--repo", f"local/{name}",
                "--root", str(tmp_path / name), "--episode-length", "20", "--image-size", "32", "--seed", "3"]

    out = subprocess.run([sys.executable, str(SCRIPT), *args("a")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "EGL" not in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert _cli().main(args("b")) == 0
    a, b = tmp_path / "a", tmp_path / "b"
    da, db = _frames(a), _frames(b)
    for key in (ACTION_KEY, STATE_KEY, NEXT_SUCCESS_KEY):
        np.testing.assert_array_equal(np.stack(da[key].to_numpy()), np.stack(db[key].to_numpy()))
    fa, fb = LeRobotDataset("local/a", root=a), LeRobotDataset("local/b", root=b)
    for t in (0, 19):
        for cam in CAMS:
            np.testing.assert_array_equal(fa[t][cam].numpy(), fb[t][cam].numpy())
    # Bad input: a real dataset exists and --overwrite is missing -> refused, and left untouched.
    before = _tree_digest(a)
    assert _cli().main(args("a")) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and str(a) in err
    assert _tree_digest(a) == before


def test_unknown_task_lists_the_valid_ones(tmp_path, capsys):
    rc = _cli().main(["--task", "open-the-fridge", "--correct", "1", "--failed", "1", "--repo", "local/x",
                      "--root", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "open-the-fridge" in err
    for name in TASKS:
        assert name in err
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="drawer-open"):
        get_task("nope")


def test_repo_resolves_through_the_recipes_and_refuses_another_tasks_recipe(tmp_path, capsys):
    from progressor_lerobot.recipes import list_recipes

    cli = _cli()
    recipe = list_recipes()["sim_drawer_open"]
    assert cli.resolve_target("drawer-open", None, None) == (recipe.repo_id, recipe.dataset_root())
    assert cli.resolve_target("drawer-open", "sim_drawer_open", str(tmp_path)) == (recipe.repo_id, tmp_path)
    assert cli.resolve_target("drawer-open", "local/mine", str(tmp_path)) == ("local/mine", tmp_path)
    # Another task's sim recipe, or a recipe of the user's own recordings: refused, nothing written.
    for repo, what in (("sim_drawer_open", "sim task 'drawer-open'"), ("local/ur5_push_block", "imported")):
        rc = cli.main(["--task", "push-block", "--correct", "0", "--failed", "1", "--repo", repo,
                       "--root", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert rc == 2 and what in err and "--task 'push-block'" in err, err
    assert not (tmp_path / "x").exists()


def test_existing_output_is_refused_in_process(tmp_path, capsys):
    root = tmp_path / "taken"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    before = _tree_digest(root)
    rc = _cli().main(["--task", TASK, "--correct", "1", "--failed", "0", "--repo", "local/taken", "--root", str(root)])
    assert rc == 2 and "--overwrite" in capsys.readouterr().err
    assert _tree_digest(root) == before


def test_bad_config_values_are_rejected():
    with pytest.raises(ValueError, match="500"):
        RecordConfig(task=TASK, n_correct=1, n_failed=1, episode_length=600)
    with pytest.raises(ValueError, match="at least one episode"):
        RecordConfig(task=TASK, n_correct=0, n_failed=0)
    with pytest.raises(ValueError, match="expected one of"):
        RecordConfig(task="drawer-opn", n_correct=1, n_failed=1)


def test_episode_plan_and_verification_rule():
    assert episode_plan(2, 2) == [True, False, True, False]
    assert episode_plan(3, 1) == [True, False, True, True]
    assert verified(np.array([0, 0, 1, 1]), correct=True)
    assert not verified(np.array([0, 1, 1, 0]), correct=True)
    assert verified(np.zeros(5, dtype=np.int64), correct=False)
    assert not verified(np.array([0, 1, 0, 0]), correct=False)


def test_demonstrators_finish_then_hold_still():
    """Physics only (no rendering): correct demos succeed and then hold; failed ones never succeed."""
    cfg = RecordConfig(task=TASK, n_correct=1, n_failed=1, episode_length=150, image_size=SIZE)
    with SimTaskEnv(TASK, image_size=8, max_episode_steps=150) as env:
        env.render_frames = False
        for correct in (True, False):
            rng = np.random.default_rng(1)
            demo = Demonstrator(get_task(TASK), failed=not correct, rng=rng, cfg=cfg)
            ep = rollout(env, demo, 150, env_seed=11)
            if correct:
                assert ep["next_success"][-1] == 1 and demo.hold_grip is not None
                # Holding: the last 20 commands only correct a drift of millimetres.
                assert np.abs(ep["action"][-20:, :3]).max() < 0.1
            else:
                assert ep["next_success"].sum() == 0


def test_sim_task_env_api():
    with SimTaskEnv("pick-place", image_size=16, max_episode_steps=3) as env:
        obs, info = env.reset(seed=5)
        assert env.observation_space.contains(obs) and info == {"is_success": False}
        assert set(obs["pixels"]) == {"fixed", "wrist"}
        assert obs["pixels"]["fixed"].shape == (16, 16, 3) and obs["pixels"]["fixed"].dtype == np.uint8
        assert obs["agent_pos"].shape == (8,) and obs["agent_pos"].dtype == np.float32
        raw = env.raw_observation
        # The same seed gives the same scene; another seed moves the object.
        obs2, _ = env.reset(seed=5)
        np.testing.assert_array_equal(env.raw_observation, raw)
        np.testing.assert_array_equal(obs2["pixels"]["fixed"], obs["pixels"]["fixed"])
        env.reset(seed=6)
        assert not np.allclose(env.raw_observation[4:7], raw[4:7])
        for t in range(3):
            obs, reward, terminated, truncated, info = env.step(np.array([5.0, 0.0, 0.0, 0.0]))
            assert truncated == (t == 2) and not terminated
        np.testing.assert_array_equal(info["action"], np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32))
        assert isinstance(env.is_success, bool) and env.task_description == get_task("pick-place").description
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(3))
    env.close()  # closing twice is harmless


def test_corpus_only_task_records_correct_demos_and_refuses_failed_ones(tmp_path, capsys):
    """Meta-World tasks other than the four (corpus ``other-tasks``): expert demos only."""
    root = tmp_path / "door"
    rc = _cli().main(["--task", "door-open", "--correct", "1", "--failed", "0", "--repo", "local/door",
                      "--root", str(root), "--episode-length", "110", "--image-size", "32"])
    assert rc == 0
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/door", root=root)
    assert ds.num_episodes == 1 and ds[ds.num_frames - 1]["next.success"].item() == 1
    assert ds[0]["task"] == "open the door"
    capsys.readouterr()
    rc = _cli().main(["--task", "door-open", "--correct", "1", "--failed", "1", "--repo", "local/door2",
                      "--root", str(tmp_path / "door2"), "--episode-length", "110", "--image-size", "32"])
    assert rc == 2 and "corpus-only task" in capsys.readouterr().err
    assert not (tmp_path / "door2").exists()
