#!/usr/bin/env python
"""Import ACT-style HDF5 recordings (one file per episode) plus a labels CSV as a LeRobot dataset.

Example:
    python scripts/import_episodes.py --src recordings/ --labels labels.csv --repo local/ur5_drawer_open \\
        --fps 30 --camera-map top=fixed,wrist=wrist --task "open the drawer"

Everything is validated before anything is written; on any error nothing is left on disk.
"""

from __future__ import annotations

import argparse
import logging
import sys

from progressor_lerobot.importing import DEFAULT_CAMERA_MAP, EpisodeImportError, default_root, import_episodes


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--src", required=True,
                   help="folder holding one HDF5 file per episode (*.hdf5 or *.h5) with /observations/qpos (T x D), "
                        "/observations/images/<camera> (T x H x W x 3 uint8) and /action (T x A). Episodes are "
                        "ordered by natural sort of the file stems (episode_2 before episode_10).")
    p.add_argument("--labels", required=True,
                   help="CSV with rows 'episode,label' (header optional). episode: a file stem (e.g. episode_3) "
                        "or, if it is no stem, the episode's 0-based index in the sorted order; label: correct|1 "
                        "or failed|0. Every episode needs exactly one label.")
    p.add_argument("--repo", required=True,
                   help="LeRobot repo id of the new dataset (e.g. local/ur5_drawer_open), or a recipe name from "
                        "datasets/*.yaml (then the recipe's repo id is used)")
    p.add_argument("--root", default=None,
                   help="folder to write the dataset to (default: the recipe's root when --repo matches a recipe, "
                        "else $HF_LEROBOT_HOME/<repo>)")
    p.add_argument("--fps", type=int, default=30, help="recording frame rate in Hz (default: 30)")
    p.add_argument("--camera-map", default=DEFAULT_CAMERA_MAP,
                   help="HDF5 camera name = contract camera (fixed or wrist), comma separated; 'fixed' is required "
                        f"(default: {DEFAULT_CAMERA_MAP})")
    p.add_argument("--task", default=None,
                   help="task description stored as LeRobot's task (default: the recipe's task; required otherwise)")
    p.add_argument("--robot-type", default="ur5", help="robot_type written to meta/info.json (default: ur5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at the target root")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    repo_id, root, recipe_task = default_root(args.repo)
    task = args.task or recipe_task
    if not task:
        print(f"error: --repo {args.repo!r} matches no recipe in datasets/, so --task is required", file=sys.stderr)
        return 2
    try:
        out = import_episodes(args.src, args.labels, repo_id=repo_id, root=args.root or root, fps=args.fps,
                              task=task, camera_map=args.camera_map, robot_type=args.robot_type,
                              overwrite=args.overwrite)
    except (EpisodeImportError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {repo_id} to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
