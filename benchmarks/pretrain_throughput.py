#!/usr/bin/env python
"""Is the data pipeline fast enough to keep a pretraining step busy?

Measures, in one run, triplets/s of (a) the data pipeline alone (DataLoader workers decoding and
cropping triplets) and (b) a full training step (per-frame augmentation, forward, backward, Adam)
on batches already in memory, then prints their ratio. A ratio above 1 means the loader outruns the
model, so data loading is not the bottleneck. Without --corpus it writes a small synthetic LeRobot
dataset (decoded from its videos, as real LeRobot corpora are). The default run takes < 2 minutes
on 2 CPU cores; on a GPU use e.g. --model epic --batch-size 128 --num-workers 8.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time

import torch

from progressor_lerobot.models.progressor import Progressor
from progressor_lerobot.training.augment import AugmentConfig, SharedTransform
from progressor_lerobot.training.corpora import add_corpus_args, corpus_from_args, lerobot_videos
from progressor_lerobot.training.loop import make_loader, to_device
from progressor_lerobot.training.pretrain import PretrainObjective
from progressor_lerobot.training.sampler import TripletDataset


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_corpus_args(p, required=False)
    p.add_argument("--model", default="small", choices=("epic", "metaworld", "small", "tiny"), help="network preset")
    p.add_argument("--batch-size", type=int, default=16, help="triplets per batch")
    p.add_argument("--num-workers", type=int, default=2, help="DataLoader workers")
    p.add_argument("--data-batches", type=int, default=20, help="batches timed for the data pipeline")
    p.add_argument("--train-steps", type=int, default=4, help="training steps timed")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu", help="training device")
    p.add_argument("--synthetic-size", type=int, default=96, help="frame size of the synthetic dataset (px)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)

    model = Progressor(args.model)
    size = model.config.image_size
    with tempfile.TemporaryDirectory() as tmp:
        if args.corpus:
            videos = corpus_from_args(args)
        else:
            from progressor_lerobot.synthetic import make_synthetic_dataset

            root = make_synthetic_dataset(f"{tmp}/ds", "local/throughput", n_correct=6, n_failed=0, length=60,
                                          image_size=args.synthetic_size)
            videos = lerobot_videos(str(root))
        dataset = TripletDataset(videos, SharedTransform(size, AugmentConfig()), seed=0)
        loader = iter(make_loader(dataset, args.batch_size, args.num_workers))
        batch = next(loader)  # worker start-up is not throughput
        t0 = time.perf_counter()
        for _ in range(args.data_batches):
            batch = next(loader)
        data_rate = args.data_batches * args.batch_size / (time.perf_counter() - t0)
        del loader

    device = torch.device(args.device)
    objective = PretrainObjective(model, 0.05, AugmentConfig()).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-4)
    on_device = to_device(batch, device)

    def step() -> None:
        out = objective(on_device)
        out.loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    step()  # warm-up (allocations, cuDNN autotuning)
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(args.train_steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    train_rate = args.train_steps * args.batch_size / (time.perf_counter() - t0)

    print(f"model {args.model} ({size} px), batch {args.batch_size}, {args.num_workers} workers, device {device}")
    print(f"data pipeline: {data_rate:.1f} triplets/s")
    print(f"training step: {train_rate:.1f} triplets/s")
    print(f"ratio data/train: {data_rate / train_rate:.2f} (> 1: data loading is not the bottleneck)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
