#!/usr/bin/env python
"""Pretrain a PROGRESSOR reward model on video corpora (EPIC-KITCHENS frames, video files, LeRobot datasets).

The defaults are the paper's recipe (batch 128, 30k iterations, Adam 2e-4, gap <= 2000, eps 0.1,
distractors weighted 0.05, all augmentations). ``--config small`` is a CPU-sized run.

Examples:
    python scripts/pretrain_progressor.py --corpus epic:/data/EPIC-KITCHENS --output-dir runs/epic
    python scripts/pretrain_progressor.py --config small --corpus lerobot:sim_drawer_open --output-dir runs/small
    accelerate launch --num_processes 4 scripts/pretrain_progressor.py --corpus epic:/data/EPIC --output-dir runs/epic4
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from progressor_lerobot.training.augment import add_augment_args, augment_from_args
from progressor_lerobot.training.checkpoint import check_output_dir
from progressor_lerobot.training.corpora import CorpusError, add_corpus_args, corpus_from_args
from progressor_lerobot.training.pretrain import PretrainConfig, pretrain


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_corpus_args(p)
    add_corpus_args(p, prefix="held-out-", required=False)
    p.add_argument("--output-dir", required=True,
                   help="run folder: checkpoints/step_*/ (model + optimizer + state), metrics.jsonl, and model/ "
                        "(the final network, loadable with Progressor.from_pretrained)")
    p.add_argument("--config", choices=("paper", "small"), default="paper",
                   help="hyper-parameter preset: 'paper' (GPU: epic network, batch 128, 30k steps) or 'small' "
                        "(CPU: ResNet18 at 64 px, batch 32, 2000 steps); the flags below override it")
    p.add_argument("--model", choices=("epic", "metaworld", "small", "tiny"), default=None,
                   help="network preset (default: the --config's): epic = ResNet34 224 px, metaworld = ResNet18 84 px "
                        "with a 3x3 stem, small = ResNet18 64 px, tiny = small CNN 32 px (tests)")
    p.add_argument("--init-from", default=None,
                   help="start from these weights instead of random: a save_pretrained or pretraining run folder, "
                        "a Hub id, or an authors' release .pth (the network then comes from that file)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --output-dir")
    p.add_argument("--steps", type=int, default=None, help="total training iterations (paper: 30000)")
    p.add_argument("--batch-size", type=int, default=None,
                   help="global triplets per step, split across processes (paper: 128)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate, constant (paper: 2e-4)")
    p.add_argument("--max-gap", type=int, default=None, help="largest g - i in frames (paper: 2000)")
    p.add_argument("--eps", type=float, default=None, help="floor of the target sigma max(1/(g-i), eps) (paper: 0.1)")
    p.add_argument("--distractor-weight", type=float, default=None,
                   help="loss weight of distractor triplets (current frame from another video, target -1); "
                        "0 turns them off (paper: 0.05)")
    p.add_argument("--num-workers", type=int, default=None, help="DataLoader worker processes per GPU/process")
    p.add_argument("--held-out-fraction", type=float, default=None,
                   help="fraction of the videos set aside for the held-out |mu - delta| metric (ignored with "
                        "--held-out-corpus)")
    p.add_argument("--log-every", type=int, default=None, help="steps between log lines")
    p.add_argument("--eval-every", type=int, default=None, help="steps between held-out evaluations")
    p.add_argument("--save-every", type=int, default=None, help="steps between checkpoints")
    p.add_argument("--seed", type=int, default=None, help="random seed")
    p.add_argument("--push-to-hub", default=None, metavar="REPO_ID",
                   help="after training, upload the final model to this Hugging Face Hub repo")
    add_augment_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> PretrainConfig:
    cfg = PretrainConfig.preset(args.config)
    overrides = {"model": args.model, "steps": args.steps, "batch_size": args.batch_size, "lr": args.lr,
                 "max_gap": args.max_gap, "eps": args.eps, "distractor_weight": args.distractor_weight,
                 "num_workers": args.num_workers, "held_out_fraction": args.held_out_fraction,
                 "log_every": args.log_every, "eval_every": args.eval_every, "save_every": args.save_every,
                 "seed": args.seed}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    return dataclasses.replace(cfg, augment=augment_from_args(args))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    config = config_from_args(args)
    try:
        check_output_dir(args.output_dir, args.resume)  # before the (possibly long) corpus loading
        videos = corpus_from_args(args)
        held_out = corpus_from_args(args, prefix="held-out-") if args.held_out_corpus else None
        final, _ = pretrain(videos, config, args.output_dir, resume=args.resume, held_out=held_out,
                            init_from=args.init_from)
    except (CorpusError, FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"model written to {final}")
    if args.push_to_hub:
        from progressor_lerobot.models.progressor import Progressor

        try:
            Progressor.from_pretrained(final).push_to_hub(args.push_to_hub)
        except Exception as err:  # noqa: BLE001 - offline, no token, no rights: the model is saved anyway
            print(f"error: could not push {final} to the Hub repo {args.push_to_hub} ({type(err).__name__}: {err}); "
                  f"the model is saved locally, push it later with Progressor.from_pretrained('{final}')"
                  f".push_to_hub('{args.push_to_hub}')", file=sys.stderr)
            return 1
        print(f"pushed to https://huggingface.co/{args.push_to_hub}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
