"""The training loop shared by pretraining and push-back refinement, on ``accelerate``.

The same code runs on the CPU, one GPU, or several GPUs under ``accelerate launch``: each process
draws its own random triplets (seeded by rank), gradients are averaged by ``Accelerator``. Only
the main process evaluates, logs and writes checkpoints.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, IterableDataset
from tqdm import tqdm

from progressor_lerobot.training.checkpoint import save_checkpoint

log = logging.getLogger(__name__)
FRAME_KEYS = ("o_i", "o_j", "o_g", "o_d")


def make_loader(dataset: IterableDataset, batch_size: int, num_workers: int, pin_memory: bool = False) -> DataLoader:
    """A DataLoader over an endless triplet stream; workers decode and augment in parallel."""
    kwargs: dict[str, Any] = {}
    if num_workers > 0:
        kwargs = {"persistent_workers": True, "prefetch_factor": 4}
    return DataLoader(dataset, batch_size=batch_size, num_workers=num_workers, pin_memory=pin_memory, **kwargs)


def to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """Move a batch to ``device``; uint8 frames become float in [0, 1] there (4x less host-to-device traffic)."""
    out = {}
    for k, v in batch.items():
        v = v.to(device, non_blocking=True)
        out[k] = v.float().div_(255.0) if k in FRAME_KEYS and v.dtype == torch.uint8 else v
    return out


def endless(loader: DataLoader) -> Iterator[dict[str, torch.Tensor]]:
    while True:
        yield from loader


def train_loop(
    *,
    accelerator,
    objective: nn.Module,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    batches: Callable[[], tuple],
    start_step: int,
    steps: int,
    output_dir: Path,
    config: dict[str, Any],
    log_every: int = 50,
    eval_every: int = 1000,
    save_every: int = 5000,
    evaluate: Callable[[nn.Module], dict[str, float]] | None = None,
    desc: str = "training",
) -> list[dict[str, float]]:
    """Run ``objective(*batches())`` for steps ``start_step + 1 .. steps``; return the logged records.

    ``objective`` and ``optimizer`` are already prepared by ``accelerator``; ``model`` is the unwrapped
    network, used for evaluation and checkpoints. Records also go to ``output_dir/metrics.jsonl``.
    """
    main = accelerator.is_main_process
    metrics_file = output_dir / "metrics.jsonl"
    history: list[dict[str, float]] = []
    bar = tqdm(total=steps, initial=start_step, desc=desc, unit="step", disable=not main, dynamic_ncols=True)
    objective.train()
    t_last, n_last = time.perf_counter(), start_step
    if evaluate is not None and main and start_step == 0 and steps > 0:
        # The starting point, so that a run's log shows what training changed.
        model.eval()
        with torch.no_grad():
            record0 = {"step": 0, **{f"heldout_{k}": v for k, v in evaluate(model).items()}}
        objective.train()
        history.append(record0)
        with metrics_file.open("a") as f:
            f.write(json.dumps(record0) + "\n")
    for step in range(start_step + 1, steps + 1):
        out = objective(*batches())
        accelerator.backward(out.loss)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        bar.update(1)
        record: dict[str, float] | None = None
        if step % log_every == 0 or step == steps:
            record = {"step": step, **out.floats()}
            record["neg_loss"] = -record["loss"]
            now = time.perf_counter()
            record["steps_per_s"] = (step - n_last) / max(now - t_last, 1e-9)
            t_last, n_last = now, step
        if evaluate is not None and main and (step % eval_every == 0 or step == steps):
            model.eval()
            with torch.no_grad():
                held = evaluate(model)
            objective.train()
            record = {**(record or {"step": step}), **{f"heldout_{k}": v for k, v in held.items()}}
        if record is not None and main:
            history.append(record)
            bar.set_postfix({k: f"{v:.3g}" for k, v in record.items()
                             if k in ("loss", "abs_err", "heldout_abs_err", "heldout_spearman", "non_expert_mu",
                                      "heldout_expert_abs_err", "heldout_non_expert_mu")})
            with metrics_file.open("a") as f:
                f.write(json.dumps(record) + "\n")
            log.info("step %d: %s", step, ", ".join(f"{k}={v:.4g}" for k, v in record.items() if k != "step"))
        if step % save_every == 0 or step == steps:
            accelerator.wait_for_everyone()
            if main:
                path = save_checkpoint(output_dir, model, optimizer.optimizer if hasattr(optimizer, "optimizer")
                                       else optimizer, step, config)
                log.info("checkpoint %s", path)
    bar.close()
    return history


def save_final_model(accelerator: Any, model: nn.Module, output_dir: Path) -> Path:
    """Write the trained network to ``output_dir/model`` (``save_pretrained``) once every process is done."""
    final = Path(output_dir) / "model"
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        model.save_pretrained(final)
    return final
