#!/usr/bin/env python
"""Train the R3M or VIP baseline reward encoder on the same corpora as Progressor pretraining.

R3M: its time-contrastive objective with L1/L2 embedding penalties (no language term). VIP: its
value-implicit objective. Both from scratch, so that Progressor, R3M and VIP can be compared on equal
data (see progressor_lerobot/training/baselines.py for the objectives and what was left out).

Examples:
    # CPU, small config (ResNet18 at 64 px), on the correct demos of a LeRobot dataset
    python scripts/pretrain_baseline.py --method vip --config small --corpus lerobot:local/drawer_open \\
        --output-dir outputs/vip_drawer
    # one GPU, the releases' settings (ResNet50 at 224 px), EPIC-KITCHENS P01-P07
    python scripts/pretrain_baseline.py --method r3m --corpus epic:/data/EPIC-KITCHENS --device cuda \\
        --output-dir outputs/r3m_epic
    # several GPUs
    accelerate launch scripts/pretrain_baseline.py --method r3m --corpus epic:/data/EPIC-KITCHENS ...

The encoder ends up in OUTPUT_DIR/model (checkpoints in OUTPUT_DIR/checkpoints/step_*); annotate with
    python scripts/annotate_rewards.py --repo ... --model vip --checkpoint OUTPUT_DIR/model
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from progressor_lerobot.training.baselines import METHODS, BaselineTrainConfig, train_baseline
from progressor_lerobot.training.checkpoint import check_output_dir
from progressor_lerobot.training.corpora import CorpusError, add_corpus_args, corpus_from_args

# Flags that override a field of the chosen --config preset when given.
OVERRIDES = ("depth", "hidden_dim", "image_size", "batch_size", "steps", "lr", "num_workers", "log_every",
             "eval_every", "save_every", "seed", "held_out_fraction")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--method", required=True, choices=METHODS,
                   help="which objective to train: r3m (time-contrastive + L1/L2) or vip (value-implicit)")
    add_corpus_args(p)
    add_corpus_args(p, prefix="held-out-", required=False)
    p.add_argument("--output-dir", required=True,
                   help="folder for checkpoints/, metrics.jsonl and the final model/; refused if it already holds "
                        "checkpoints, unless --resume")
    p.add_argument("--config", choices=("small", "default"), default="default",
                   help="default: the releases' ResNet50 at 224 px, batch 32, lr 1e-4, 30k steps (one GPU); "
                        "small: ResNet18 at 64 px, batch 16, lr 3e-4, 2000 steps (CPU)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the latest checkpoint in --output-dir (same --method and architecture; "
                        "--steps may be raised to train longer)")
    p.add_argument("--device", default=None,
                   help="cpu or cuda (default: what accelerate picks: a GPU if there is one)")
    g = p.add_argument_group("overrides of the --config preset")
    g.add_argument("--depth", type=int, choices=(18, 34, 50), help="ResNet depth")
    g.add_argument("--hidden-dim", type=int, help="VIP only: width of the fc projection (released: 1024)")
    g.add_argument("--image-size", type=int, help="input size S in pixels (frames go to SxS; released: 224)")
    g.add_argument("--batch-size", type=int, help="clips per step (each of 3 frames for R3M, 4 for VIP)")
    g.add_argument("--steps", type=int, help="total optimiser steps (counting those done before a --resume)")
    g.add_argument("--lr", type=float, help="Adam learning rate")
    g.add_argument("--no-augment", dest="augment", action="store_false", default=None,
                   help="turn off the random resized crop (scale 0.2-1) shared by the frames of a clip")
    g.add_argument("--num-workers", type=int, help="DataLoader workers decoding frames (0: in the main process)")
    g.add_argument("--held-out-fraction", type=float,
                   help="fraction of the videos kept out of training for evaluation (distance-to-goal Spearman; "
                        "ignored with --held-out-corpus)")
    g.add_argument("--log-every", type=int, help="steps between log lines / metrics.jsonl records")
    g.add_argument("--eval-every", type=int, help="steps between held-out evaluations")
    g.add_argument("--save-every", type=int, help="steps between checkpoints")
    g.add_argument("--seed", type=int, help="random seed")
    return p


def config_from_args(args: argparse.Namespace) -> BaselineTrainConfig:
    """The --config preset with the explicitly given overrides applied."""
    overrides = {name: getattr(args, name) for name in OVERRIDES if getattr(args, name) is not None}
    if args.augment is not None:
        overrides["augment"] = args.augment
    return BaselineTrainConfig.preset(args.config, args.method, **overrides)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = config_from_args(args)
        check_output_dir(args.output_dir, args.resume)  # before the (possibly long) corpus loading
        videos = corpus_from_args(args)
        held_out = corpus_from_args(args, prefix="held-out-") if args.held_out_corpus else None
    except (CorpusError, FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    accelerator = None
    if args.device is not None:
        from accelerate import Accelerator

        accelerator = Accelerator(cpu=args.device == "cpu")
    logging.getLogger(__name__).info("config: %s", dataclasses.asdict(config))
    try:
        result = train_baseline(videos, config, args.output_dir, resume=args.resume, held_out=held_out,
                                accelerator=accelerator)
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{config.method} encoder written to {result.model_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
