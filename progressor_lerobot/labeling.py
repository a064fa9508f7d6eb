"""Set ``episode_success`` on an existing LeRobot dataset from a list of failed (or correct) episodes.

The listed episodes get one label and every other episode the opposite one, so a single list
relabels the whole dataset. The column is written through :mod:`progressor_lerobot.columns`, which
keeps ``meta/info.json`` and the statistics in step and swaps the change in atomically.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from progressor_lerobot.demo_dataset import SUCCESS_KEY

log = logging.getLogger(__name__)


class LabelError(ValueError):
    """An episode list that cannot be applied to the dataset."""


def parse_episode_list(spec: str) -> list[int]:
    """Parse ``3,5,7`` (ranges such as ``10-12`` allowed, inclusive) into sorted unique indices."""
    indices: set[int] = set()
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        lo, sep, hi = item.partition("-")
        try:
            if sep:
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                indices.update(range(a, b + 1))
            else:
                indices.add(int(item))
        except ValueError:
            raise LabelError(
                f"episode list {spec!r}: {item!r} is not an episode index or a range like 10-12"
            ) from None
    return sorted(indices)


def success_per_episode(n_episodes: int, listed: Iterable[int], listed_are_correct: bool) -> np.ndarray:
    """(n_episodes,) int64: the listed episodes get ``listed_are_correct``, the others the opposite."""
    listed = sorted(set(listed))
    unknown = [i for i in listed if not 0 <= i < n_episodes]
    if unknown:
        valid = f"0..{n_episodes - 1}" if n_episodes else "(none: the dataset has no episodes)"
        raise LabelError(f"unknown episode index(es) {unknown}; the dataset has episodes {valid}")
    labels = np.full(n_episodes, int(not listed_are_correct), dtype=np.int64)
    labels[listed] = int(listed_are_correct)
    return labels


def label_episodes(
    root: str | Path,
    *,
    failed: Iterable[int] | None = None,
    correct: Iterable[int] | None = None,
) -> np.ndarray:
    """Rewrite ``episode_success`` of the dataset at ``root``; return the new per-episode labels.

    Pass exactly one of ``failed`` (those episodes get 0, all others 1) or ``correct`` (those get 1,
    all others 0).
    """
    from progressor_lerobot.columns import frame_table, write_frame_columns

    if (failed is None) == (correct is None):
        raise LabelError("give exactly one of --failed or --correct")
    root = Path(root)
    table = frame_table(root)
    episode_index = table["episode_index"].to_numpy()
    n_episodes = int(episode_index.max()) + 1 if len(episode_index) else 0
    listed_are_correct = correct is not None
    per_episode = success_per_episode(n_episodes, correct if listed_are_correct else failed, listed_are_correct)

    if SUCCESS_KEY in table:
        before = table.groupby("episode_index")[SUCCESS_KEY].first().reindex(range(n_episodes)).to_numpy()
        changed = np.flatnonzero(before != per_episode).tolist()
        log.info("relabelling %d of %d episodes: %s", len(changed), n_episodes, changed)
    per_frame = per_episode[episode_index]
    write_frame_columns(
        root,
        {SUCCESS_KEY: per_frame},
        provenance={
            "tool": "label_episodes",
            "listed": "correct" if listed_are_correct else "failed",
            "episodes": np.flatnonzero(per_episode == int(listed_are_correct)).tolist(),
        },
    )
    log.info("%s: %d correct, %d failed episodes", root, int(per_episode.sum()), int(n_episodes - per_episode.sum()))
    return per_episode
