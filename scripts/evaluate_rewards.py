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
from progressor_lerobot.reward_quality import PAPER_OMEGA, RewardDataError, as_json, evaluate_rewards, markdown_table


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", required=True,
                   help="recipe name from datasets/*.yaml (e.g. sim_drawer_open) or a LeRobot repo id")
    p.add_argument("--root", default=None, help="dataset folder (default: the recipe's root, else $HF_LEROBOT_HOME/<repo>)")
    p.add_argument("--annotators", default=None,
                   help="comma-separated annotators to evaluate, e.g. progressor,vip (default: every reward.* column)")
    p.add_argument("--omega", type=float, default=PAPER_OMEGA,
                   help=f"RWR temperature at which the weight contrast is reported (default: the paper's {PAPER_OMEGA})")
    p.add_argument("--json", action="store_true", help="print a JSON list (one object per annotator) instead of markdown")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    annotators = None if args.annotators is None else [a.strip() for a in args.annotators.split(",") if a.strip()]
    try:
        recipe = resolve_dataset(args.repo, args.root)
        results = evaluate_rewards(recipe.dataset_root(), annotators, repo=args.repo, omega=args.omega)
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
