#!/usr/bin/env python
"""Record correct and failed Meta-World demonstrations of one task as a LeRobot v3 dataset.

Example:
    python scripts/make_sim_demos.py --task drawer-open --correct 20 --failed 20 --repo local/sim_drawer_open

Correct demonstrations are Meta-World's scripted expert with small action noise, verified
successful by the env's success signal; failed ones are a scripted variant with the task's failure
mode, verified unsuccessful. Episodes alternate correct/failed and all have --episode-length
frames. The same --seed gives the same dataset. Set MUJOCO_GL=egl on a headless machine.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from progressor_lerobot.sim.tasks import CORPUS_TASKS, TASKS


def build_parser() -> argparse.ArgumentParser:
    tasks = ", ".join(f"{name} ({t.env_name}: {t.failure.description})" for name, t in TASKS.items())
    tasks += "; corpus-only tasks (--failed 0): " + ", ".join(f"{n} ({t.env_name})" for n, t in CORPUS_TASKS.items())
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help=f"which task to record; one of: {tasks}")
    p.add_argument("--correct", type=int, default=20, help="number of correct demonstrations, 0 or more (default: 20)")
    p.add_argument("--failed", type=int, default=20, help="number of failed demonstrations, 0 or more; --correct + --failed >= 1 (default: 20)")
    p.add_argument("--repo", default=None,
                   help="LeRobot repo id of the new dataset, e.g. local/sim_drawer_open, or the name of --task's sim "
                        "recipe in datasets/*.yaml (default: the sim recipe of --task, e.g. sim_drawer_open)")
    p.add_argument("--root", default=None,
                   help="folder to write the dataset to (default: the recipe's root when --repo matches a recipe, "
                        "else $HF_LEROBOT_HOME/<repo>)")
    p.add_argument("--episode-length", type=int, default=200,
                   help="frames per episode, 1 to 500 (Meta-World's limit); the expert finishes in about 50-150 "
                        "steps and then holds still, so correct demonstrations need enough of them (default: 200)")
    p.add_argument("--image-size", type=int, default=96,
                   help="height = width in pixels of both camera images, at least 32 (the video encoder's minimum) "
                        "(default: 96)")
    p.add_argument("--seed", type=int, default=0, help="seed of all randomness (positions, noise, failures) (default: 0)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at the target root (without it, an existing root is an error)")
    return p


def resolve_target(task: str, repo: str | None, root: str | None) -> tuple[str, Path]:
    """(repo_id, root) from the flags: a recipe when one matches, else LeRobot's default location.

    A recipe of another sim task, or one for user recordings (``source: user``), is refused: its
    folder is where the reward tools look for that other data.
    """
    from progressor_lerobot.importing import default_root
    from progressor_lerobot.recipes import find_recipe, list_recipes

    if repo is None:
        recipe = next((r for r in list_recipes().values() if r.sim_task == task), None)
        if recipe is None:
            raise ValueError(f"no sim recipe in datasets/ for task {task!r}; pass --repo")
        return recipe.repo_id, Path(root) if root else recipe.dataset_root()
    recipe = find_recipe(repo)
    if recipe is not None and (recipe.source != "sim" or recipe.sim_task != task):
        what = f"sim task {recipe.sim_task!r}" if recipe.source == "sim" else "your own (imported) recordings"
        raise ValueError(
            f"--repo {repo!r} is the recipe {recipe.recipe_file.name} for {what}, not --task {task!r}; "
            "leave --repo out to use the task's own sim recipe, or give a repo id no recipe uses"
        )
    repo_id, default, _ = default_root(repo)
    return repo_id, Path(root) if root else default


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.task not in TASKS and args.task not in CORPUS_TASKS:
        print(f"error: unknown --task {args.task!r}; expected one of {sorted(TASKS)} "
              f"(or, with --failed 0, a corpus-only task: {sorted(CORPUS_TASKS)})", file=sys.stderr)
        return 2
    from progressor_lerobot.sim.record import RecordConfig, make_sim_demos

    try:
        repo_id, root = resolve_target(args.task, args.repo, args.root)
        cfg = RecordConfig(task=args.task, n_correct=args.correct, n_failed=args.failed,
                           episode_length=args.episode_length, image_size=args.image_size, seed=args.seed)
        out = make_sim_demos(cfg, repo_id=repo_id, root=root, overwrite=args.overwrite)
    except (ValueError, FileExistsError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.correct} correct + {args.failed} failed {args.task} demonstrations to {out} (repo {repo_id})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
