#!/usr/bin/env python
"""Throughput of reward annotation against a bare forward pass of the same encoder.

Builds a synthetic LeRobot dataset (videos) and a random-weight Progressor, then measures in one
run, on the same machine and resolution:

- full: ``annotate_dataset`` end to end (checkpoint load, metadata, goal, video decoding in the
  background thread, encoder, head, writing the columns + stats atomically), frames / s;
- bare: ``model.embed`` alone over the same number of frames, already decoded and preprocessed, in
  batches of the same size (the best the annotation could do), frames / s;

and prints their ratio (target on CPU: >= 0.9). The dataset's frames have the model's input size
by default (same resolution for both). Full runs are interleaved with bare passes and the best of
each kind is compared, so that load from other processes on a shared machine favours neither
side. Python and library import time are not counted in either.

    python benchmarks/annotation_throughput.py                    # ~2 min on 2 CPU cores
    python benchmarks/annotation_throughput.py --episodes 2 --length 30   # a quick smoke run
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import torch


def bare_forward(model, frames: torch.Tensor, batch_size: int, device: torch.device) -> tuple[float, float]:
    """(wall, process CPU) seconds for ``model.embed`` over ``frames`` (already preprocessed) in batches."""
    t0, c0 = time.perf_counter(), time.process_time()
    with torch.inference_mode():
        for i in range(0, len(frames), batch_size):
            model.embed(frames[i:i + batch_size].to(device))
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - t0, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=8, help="episodes in the synthetic dataset (default: 8)")
    p.add_argument("--length", type=int, default=100, help="frames per episode (default: 100)")
    p.add_argument("--image-size", type=int, default=None,
                   help="dataset frame size in pixels (default: the model's input size, so that both measurements "
                        "run at the same resolution)")
    p.add_argument("--repeats", type=int, default=3,
                   help="full runs and as many bare passes, interleaved; the best of each is compared (default: 3)")
    p.add_argument("--variant", default="metaworld",
                   help="Progressor variant: metaworld (ResNet18, 84 px, default), epic (ResNet34, 224 px), "
                        "small, tiny")
    p.add_argument("--batch-size", type=int, default=32, help="frames per batch for both measurements (default: 32)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda (default: auto)")
    p.add_argument("--workdir", default=None, help="where to build the dataset (default: a temporary folder)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)

    from progressor_lerobot.annotation.base import AnnotatorOptions
    from progressor_lerobot.annotation.frames import FrameReader, episode_spans
    from progressor_lerobot.annotation.pipeline import AnnotateConfig, annotate_dataset, resolve_device
    from progressor_lerobot.annotation.progressor import ProgressorAnnotator
    from progressor_lerobot.models.progressor import Progressor, ProgressorConfig, preprocess_frames
    from progressor_lerobot.synthetic import make_synthetic_dataset

    device = resolve_device(args.device)
    config = ProgressorConfig.from_name(args.variant)
    image_size = args.image_size or config.image_size
    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        tmp = Path(tmp)
        n_correct = (args.episodes + 1) // 2
        root = make_synthetic_dataset(tmp / "bench", "local/bench", n_correct=n_correct,
                                      n_failed=args.episodes - n_correct, length=args.length,
                                      image_size=image_size, seed=0)
        torch.manual_seed(0)
        model = Progressor(config).eval()
        if args.variant in ("epic", "metaworld"):
            checkpoint = tmp / f"progressor_{args.variant}.pth"
            torch.save({"state_dict": model.state_dict()}, checkpoint)
        else:
            checkpoint = tmp / "progressor"
            model.save_pretrained(checkpoint)
        model = ProgressorAnnotator.load(str(checkpoint), device, AnnotatorOptions()).model

        # Already-decoded, already-resized frames for the bare pass (not timed).
        fps = json.loads((root / "meta" / "info.json").read_text())["fps"]
        reader = FrameReader(fps)
        spans = episode_spans(root, "observation.images.fixed")
        frames = torch.cat([preprocess_frames(reader.read(s, 0, s.length), model.config.image_size) for s in spans])
        n = len(frames)

        bare_forward(model, frames[: 2 * args.batch_size], args.batch_size, device)  # warm-up
        cfg = AnnotateConfig(repo="local/bench", root=root, checkpoint=str(checkpoint), batch_size=args.batch_size,
                             device=str(device), progress=False)
        # Imports the write step needs, so that the full run is not charged for importing them.
        import datasets  # noqa: F401
        import lerobot.datasets.compute_stats  # noqa: F401
        import lerobot.datasets.feature_utils  # noqa: F401

        # As many bare passes as full runs, alternating which goes first (ABBA...), so that neither side
        # gets more draws or a systematically warmer machine.
        bare_runs, full_runs, summaries = [], [], []
        for k in range(args.repeats):
            if k % 2:
                bare_runs.append(bare_forward(model, frames, args.batch_size, device))
            t0, c0 = time.perf_counter(), time.process_time()
            summaries.append(annotate_dataset(cfg))
            full_runs.append((time.perf_counter() - t0, time.process_time() - c0))
            if not k % 2:
                bare_runs.append(bare_forward(model, frames, args.batch_size, device))

    # Best of each: on a shared machine, load from other processes only ever slows a run down.
    bare, bare_cpu = min(bare_runs)
    best = min(range(len(full_runs)), key=lambda i: full_runs[i][0])
    (full, full_cpu), summary = full_runs[best], summaries[best]
    assert summary.frames == n
    print(f"device: {device}, threads: {torch.get_num_threads()}, variant: {args.variant} "
          f"({model.config.image_size} px), dataset: {args.episodes} episodes x {args.length} frames at "
          f"{image_size} px, batch {args.batch_size}")
    stages = ", ".join(f"{k} {v:.2f} s" for k, v in summary.stage_seconds.items())
    print(f"full annotation: {n} frames in {full:.2f} s = {n / full:.1f} frames/s "
          f"({stages}; CPU time {full_cpu:.2f} s; all runs: {', '.join(f'{w:.2f}' for w, _ in full_runs)} s)")
    print(f"bare encoder forward: {n} frames in {bare:.2f} s = {n / bare:.1f} frames/s "
          f"(CPU time {bare_cpu:.2f} s; all runs: {', '.join(f'{w:.2f}' for w, _ in bare_runs)} s)")
    # Wall clock is what the target is about; CPU time shows the overhead when other processes share the cores.
    print(f"ratio full/bare: {bare / full:.3f} (target >= 0.9; by process CPU time: {bare_cpu / full_cpu:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
