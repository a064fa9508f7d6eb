#!/usr/bin/env python
"""Push-back refinement of a pretrained PROGRESSOR with non-expert trajectories (the paper's section 3).

Non-expert triplets (failed demonstrations, or policy rollouts recorded as a LeRobot dataset) are
trained toward the stop-gradient N(beta * mu, sigma_pb^2) of the model's own prediction, together
with the usual objective on expert triplets.

Examples:
    # failed demos of the same dataset are the non-expert data (episode_success == 0)
    python scripts/refine_progressor.py --pretrained runs/small/model --corpus lerobot:sim_push_block \
        --non-expert lerobot:sim_push_block --output-dir runs/refined
    # every episode of a rollout dataset is non-expert
    python scripts/refine_progressor.py --pretrained runs/small/model --corpus lerobot:sim_push_block \
        --non-expert lerobot:local/rollouts --non-expert-episodes all --output-dir runs/refined
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from progressor_lerobot.training.augment import add_augment_args, augment_from_args
from progressor_lerobot.training.checkpoint import check_output_dir
from progressor_lerobot.training.corpora import CorpusError, EPISODE_FILTERS, add_corpus_args, corpus_from_args, \
    load_corpus, preload
from progressor_lerobot.training.refine import GOAL_SOURCES, SIGMA_SOURCES, RefineConfig, refine


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pretrained", required=True,
                   help="the model to refine: a pretraining run folder (OUTPUT_DIR, or its model/ or a "
                        "checkpoints/step_* inside), a save_pretrained folder, a Hub id, or an authors' release .pth")
    add_corpus_args(p)  # expert corpus
    g = p.add_argument_group("non-expert data")
    g.add_argument("--non-expert", action="append", required=True, metavar="lerobot:REPO",
                   help="a LeRobot dataset of non-expert trajectories; repeat for several")
    g.add_argument("--non-expert-episodes", choices=[e for e in EPISODE_FILTERS if e != "success"], default="failed",
                   help="'failed': its episodes with episode_success == 0 (failed demos); 'all': every episode "
                        "(a dataset of policy rollouts). Default: failed")
    g.add_argument("--non-expert-goal", choices=GOAL_SOURCES, default=None,
                   help="goal frame of non-expert triplets: 'expert' = the final frame of an expert video (as at "
                        "annotation time), 'own' = frame g of the trajectory itself. Default: expert")
    p.add_argument("--output-dir", required=True, help="run folder: checkpoints/, metrics.jsonl and model/")
    p.add_argument("--config", choices=("default", "small"), default="default",
                   help="preset: 'default' (GPU: 2000 steps, batches of 64 + 64) or 'small' (CPU: 300 steps, 32 + 32)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --output-dir")
    p.add_argument("--steps", type=int, default=None, help="total refinement iterations")
    p.add_argument("--batch-size", type=int, default=None, help="expert triplets per step")
    p.add_argument("--non-expert-batch-size", type=int, default=None, help="non-expert triplets per step")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 2e-4)")
    p.add_argument("--beta", type=float, default=None, help="push-back factor: target mean beta * mu (paper: 0.9)")
    p.add_argument("--sigma", choices=SIGMA_SOURCES, default=None,
                   help="push-back target sigma: 'predicted' (the model's own, as the authors' code; default) or "
                        "'gap' (max(1/(g-i), eps), as the paper writes)")
    p.add_argument("--push-back-weight", type=float, default=None, help="weight of the push-back loss (default 1)")
    p.add_argument("--distractor-weight", type=float, default=None, help="weight of expert distractor triplets (0.05)")
    p.add_argument("--max-gap", type=int, default=None, help="largest g - i in frames (2000)")
    p.add_argument("--num-workers", type=int, default=None, help="DataLoader workers per process, both streams")
    p.add_argument("--log-every", type=int, default=None, help="steps between log lines")
    p.add_argument("--eval-every", type=int, default=None, help="steps between evaluations")
    p.add_argument("--save-every", type=int, default=None, help="steps between checkpoints")
    p.add_argument("--seed", type=int, default=None, help="random seed")
    add_augment_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> RefineConfig:
    cfg = RefineConfig.small() if args.config == "small" else RefineConfig()
    overrides = {"steps": args.steps, "batch_size": args.batch_size, "non_expert_batch_size": args.non_expert_batch_size,
                 "lr": args.lr, "beta": args.beta, "sigma": args.sigma, "push_back_weight": args.push_back_weight,
                 "distractor_weight": args.distractor_weight, "non_expert_goal": args.non_expert_goal,
                 "max_gap": args.max_gap, "num_workers": args.num_workers, "log_every": args.log_every,
                 "eval_every": args.eval_every, "save_every": args.save_every, "seed": args.seed}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    return dataclasses.replace(cfg, augment=augment_from_args(args))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        check_output_dir(args.output_dir, args.resume)  # before the (possibly long) corpus loading
        config = config_from_args(args)
        expert = corpus_from_args(args)
        non_expert = []
        for spec in args.non_expert:
            if not spec.startswith("lerobot:"):
                raise CorpusError(f"--non-expert {spec!r}: expected a LeRobot dataset, lerobot:REPO")
            non_expert += load_corpus(spec, camera=args.camera, episodes=args.non_expert_episodes)
        if args.preload:
            non_expert = preload(non_expert, args.preload)
        final, _ = refine(args.pretrained, expert, non_expert, config, args.output_dir, resume=args.resume)
    except (CorpusError, FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"refined model written to {final}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
