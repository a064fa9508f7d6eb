"""evaluate_rewards.py on reward columns of known values: AUROC, Spearman and RWR contrast computed by hand."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import load_script
from progressor_lerobot.columns import frame_table, write_frame_columns
from progressor_lerobot.reward_quality import auroc, log_contrast, omega_for_contrast
from progressor_lerobot.synthetic import make_synthetic_dataset

LENGTH = 8


evaluate = load_script("evaluate_rewards")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """3 correct (episodes 0, 2, 4) and 3 failed (1, 3, 5) episodes of 8 frames, with known reward columns."""
    root = make_synthetic_dataset(tmp_path_factory.mktemp("eval") / "syn", "local/syn", n_correct=3, n_failed=3,
                                  length=LENGTH, image_size=32, seed=2)
    table = frame_table(root)
    t = table["frame_index"].to_numpy().astype(np.float64)
    ep = table["episode_index"].to_numpy()
    ok = np.stack(table["episode_success"].to_numpy()).reshape(-1) == 1
    rng = np.random.default_rng(3)
    # ties: per-episode constants, correct episodes 1, 2, 2 and failed ones 2, 0, 0
    tie_value = {0: 1.0, 2: 2.0, 4: 2.0, 1: 2.0, 3: 0.0, 5: 0.0}
    last = t >= LENGTH - 2  # the last quarter of 8 frames is frames 6 and 7
    columns = {
        "reward.perfect": np.where(ok, t + 10, 0.5 * t),
        "reward.inverted": -np.where(ok, t + 10, 0.5 * t),
        "reward.random": rng.random(len(t)),
        "reward.ties": np.array([tie_value[e] for e in ep]),
        # worse on average over the episode, but better at the end
        "reward.late": np.where(ok, np.where(last, 1.0, 0.0), np.where(last, 0.0, 0.5)),
    }
    write_frame_columns(root, columns)
    per_episode = {name.removeprefix("reward."): {int(e): v[ep == e].astype(np.float32).astype(np.float64) for e in np.unique(ep)}
                   for name, v in columns.items()}
    return root, per_episode


def _run(capsys, *args) -> tuple[int, str, str]:
    rc = evaluate.main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def _by_hand_auroc(pos, neg) -> float:
    pairs = list(itertools.product(pos, neg))
    return sum(1.0 if p > n else 0.5 if p == n else 0.0 for p, n in pairs) / len(pairs)


def _by_hand_spearman(x, y) -> float:
    """1 - 6 sum d^2 / (n (n^2 - 1)), valid without ties."""
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    n = len(x)
    return 1 - 6 * float(np.sum((rx - ry) ** 2)) / (n * (n * n - 1))


def test_known_columns_give_hand_computed_measures(dataset, capsys):
    root, values = dataset
    rc, out, err = _run(capsys, "--repo", "local/syn", "--root", str(root), "--json")
    assert rc == 0, err
    report = json.loads(out)
    rows = {r["annotator"]: r for r in report["annotators"]}
    assert set(rows) == {"perfect", "inverted", "random", "ties", "late"}
    correct, failed = [0, 2, 4], [1, 3, 5]

    assert rows["perfect"]["auroc_mean"] == 1.0 and rows["perfect"]["auroc_last_quarter"] == 1.0
    assert rows["perfect"]["spearman_correct"] == pytest.approx(1.0)
    assert rows["inverted"]["auroc_mean"] == 0.0 and rows["inverted"]["auroc_last_quarter"] == 0.0
    assert rows["inverted"]["spearman_correct"] == pytest.approx(-1.0)

    rnd = values["random"]
    assert rows["random"]["auroc_mean"] == pytest.approx(
        _by_hand_auroc([rnd[e].mean() for e in correct], [rnd[e].mean() for e in failed]))
    assert rows["random"]["auroc_last_quarter"] == pytest.approx(
        _by_hand_auroc([rnd[e][-2:].mean() for e in correct], [rnd[e][-2:].mean() for e in failed]))
    assert rows["random"]["spearman_correct"] == pytest.approx(
        np.mean([_by_hand_spearman(np.arange(LENGTH), rnd[e]) for e in correct]))

    # ties count one half: (0 + 1 + 1) + 2 * (0.5 + 1 + 1) = 7 of 9 pairs
    assert rows["ties"]["auroc_mean"] == pytest.approx(7 / 9)
    assert rows["ties"]["spearman_correct"] is None  # constant within every episode
    assert rows["ties"]["spearman_episodes"] == 0

    assert rows["late"]["auroc_mean"] == 0.0  # 0.25 for correct episodes against 0.375 for failed ones
    assert rows["late"]["auroc_last_quarter"] == 1.0

    for name in rows:
        assert rows[name]["n_correct"] == 3 and rows[name]["n_failed"] == 3 and rows[name]["n_frames"] == 6 * LENGTH


def test_rwr_contrast_and_the_omega_that_doubles_it(dataset, capsys):
    root, values = dataset
    rc, out, _ = _run(capsys, "--repo", "local/syn", "--root", str(root), "--json", "--annotators", "perfect,inverted,ties")
    rows = {r["annotator"]: r for r in json.loads(out)["annotators"]}
    c = np.concatenate([values["perfect"][e] for e in (0, 2, 4)])
    f = np.concatenate([values["perfect"][e] for e in (1, 3, 5)])
    assert rows["perfect"]["contrast_at_paper_omega"] == pytest.approx(np.exp(0.1 * c).mean() / np.exp(0.1 * f).mean())
    w = rows["perfect"]["omega_for_contrast_2"]
    assert np.exp(w * c).mean() / np.exp(w * f).mean() == pytest.approx(2.0, rel=1e-8)
    # the smallest such omega: the contrast is below 2 just before it
    assert np.exp(0.99 * w * c).mean() / np.exp(0.99 * w * f).mean() < 2.0

    # inverted: correct frames are worse, so no omega > 0 can favour them
    assert rows["inverted"]["omega_for_contrast_2"] is None
    assert "never reaches 2" in rows["inverted"]["omega_note"]
    assert rows["inverted"]["contrast_at_paper_omega"] < 1.0
    # ties: episodes of constant reward 1, 2, 2 (correct) against 2, 0, 0 (failed), so
    # C(w) = (e^w + 2 e^2w) / (e^2w + 2), and C(w) - 2 has the sign of e^w - 4: C = 2 at w = ln 4
    assert rows["ties"]["contrast_at_paper_omega"] == pytest.approx(
        (np.exp(0.1) + 2 * np.exp(0.2)) / (np.exp(0.2) + 2))
    assert rows["ties"]["omega_for_contrast_2"] == pytest.approx(math.log(4.0), rel=1e-8)

    rc, out, _ = _run(capsys, "--repo", "local/syn", "--root", str(root), "--annotators", "perfect,inverted")
    assert rc == 0
    assert "| perfect | 1.000 | 1.000 | 1.000 |" in out
    assert "| inverted | 0.000 | 0.000 | -1.000 |" in out and "impossible" in out
    assert "- inverted: no omega gives contrast 2" in out


def test_measure_functions_edge_cases():
    assert auroc([1, 1], [1]) == 0.5
    with pytest.raises(ValueError, match="positives and negatives"):
        auroc([], [1.0])
    omega, note = omega_for_contrast(np.ones(4), np.ones(3))
    assert omega is None and "same reward" in note
    # one correct frame at 1 among zeros: C(w) = (3 + e^w) / 4, which is 2 at w = ln 5
    omega, _ = omega_for_contrast(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0]))
    assert math.exp(log_contrast(omega, np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0]))) == pytest.approx(2.0)
    assert omega == pytest.approx(math.log(5.0))


def test_bad_input_names_the_fix(dataset, tmp_path, capsys):
    root, _ = dataset
    names = ["reward.perfect", "reward.inverted", "reward.random", "reward.ties", "reward.late"]
    bare = write_frame_columns(root, {}, remove=names, output_root=tmp_path / "bare")
    rc, out, err = _run(capsys, "--repo", "local/syn", "--root", str(bare))
    assert rc == 2 and out == ""
    # The command it names works as written: a dataset id comes with its --root.
    assert "no reward.* columns" in err and f"python scripts/annotate_rewards.py --repo local/syn --root {bare}" in err

    n = len(frame_table(root))
    all_correct = write_frame_columns(root, {"episode_success": np.ones(n, dtype=np.int64)}, output_root=tmp_path / "ok")
    rc, _, err = _run(capsys, "--repo", "local/syn", "--root", str(all_correct))
    assert rc == 2 and "6 correct and 0 failed episodes" in err and "at least one of each" in err
    assert f"label_episodes.py --repo local/syn --root {all_correct} --failed LIST" in err

    all_failed = write_frame_columns(root, {"episode_success": np.zeros(n, dtype=np.int64)}, output_root=tmp_path / "ko")
    rc, _, err = _run(capsys, "--repo", "local/syn", "--root", str(all_failed))
    assert rc == 2 and "0 correct and 6 failed episodes" in err

    rc, _, err = _run(capsys, "--repo", "local/syn", "--root", str(root), "--annotators", "r3m")
    assert rc == 2 and "['r3m']" in err and "perfect" in err

    rc, _, err = _run(capsys, "--repo", "local/nothing_here", "--root", str(tmp_path / "nothing"))
    assert rc == 2 and "no LeRobot dataset" in err
