#!/usr/bin/env python
"""Set episode_success on an existing LeRobot dataset: list the failed (or the correct) episodes.

Example:
    python scripts/label_episodes.py --repo local/ur5_drawer_open --failed 3,5,7

The listed episodes get that label and every other episode the opposite one. The dataset is
changed in place, atomically (a failure leaves it as it was).
"""

from __future__ import annotations

import argparse
import logging
import sys

from progressor_lerobot.labeling import LabelError, label_episodes, parse_episode_list
from progressor_lerobot.recipes import RecipeError, resolve_dataset


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", required=True,
                   help="recipe name from datasets/*.yaml or a LeRobot repo id (e.g. local/ur5_drawer_open)")
    p.add_argument("--root", default=None, help="dataset folder (default: the recipe's root, else $HF_LEROBOT_HOME/<repo>)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--failed", metavar="LIST",
                       help="0-based episode indices that failed, e.g. 3,5,7 or 10-12; all others become correct")
    which.add_argument("--correct", metavar="LIST",
                       help="0-based episode indices that are correct; all others become failed")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        recipe = resolve_dataset(args.repo, args.root)
        listed = parse_episode_list(args.failed if args.failed is not None else args.correct)
        if args.failed is not None:
            labels = label_episodes(recipe.dataset_root(), failed=listed)
        else:
            labels = label_episodes(recipe.dataset_root(), correct=listed)
    except (RecipeError, LabelError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    failed = [i for i, v in enumerate(labels) if not v]
    print(f"{recipe.dataset_root()}: {int(labels.sum())} correct, {len(failed)} failed episodes (failed: {failed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
