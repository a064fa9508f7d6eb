#!/usr/bin/env python
"""Say whether each reward model in a dataset can tell correct demonstrations from failed ones.

Example:
    python scripts/evaluate_rewards.py --repo sim_drawer_open
    python scripts/evaluate_rewards.py --repo sim_drawer_open --json > quality.json

Per annotator (every reward.* column, or --annotators):
- AUROC mean: AUROC of the per-episode mean reward, correct (positive) vs failed episodes
  (1 = every correct episode scores above every failed one, 0.5 = chance, 0 = inverted);
- AUROC last quarter: the same over the last quarter of each episode's frames;
- Spearman (correct): mean Spearman correlation of reward and frame index over correct episodes
  (1 = the reward only ever rises during a good demonstration);
- contrast at omega: mean exp(omega * r) over frames of correct episodes divided by the same over
  failed episodes, i.e. how much more reward-weighted regression (RWR-ACT) weights correct data;
- omega for contrast 2: the smallest omega > 0 that weights correct data twice as much as failed
  data ("impossible" when none does, with the reason below the table);
- correct / failed: number of episodes of each kind (from episode_success).
"""

from __future__ import annotations

import argparse
import json
import sys

from progressor_lerobot.recipes import RecipeError, resolve_dataset
from progressor_lerobot.reward_quality import (
    PAPER_OMEGA,
    RewardDataError,
    add_dataset_arguments,
    as_json,
    evaluate_rewards,
    markdown_table,
)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"--omega expects a positive number (RWR weights are exp(omega * r)); got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataset_arguments(p, "evaluate")
    p.add_argument("--omega", type=positive_float, default=PAPER_OMEGA,
                   help=f"RWR temperature at which the weight contrast is reported (default: the paper's {PAPER_OMEGA})")
    p.add_argument("--json", action="store_true", help="print JSON instead of markdown: {dataset, omega, annotators: [one object of measures "
                        "per annotator]}")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        recipe = resolve_dataset(args.repo, args.root)
        results = evaluate_rewards(recipe.dataset_root(), args.annotators, repo=args.repo, omega=args.omega)
    except (RecipeError, RewardDataError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"dataset": str(recipe.dataset_root()), "omega": args.omega, "annotators": as_json(results)},
                         indent=2))
    else:
        print(f"Reward quality of {recipe.dataset_root()}\n")
        print(markdown_table(results, args.omega))
    return 0


if __name__ == "__main__":
    sys.exit(main())
