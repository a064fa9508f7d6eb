"""Training-step time of RWR-ACT against stock ACT, on the same batch and machine, in one run.

A step is what lerobot-train times as ``update_s`` plus the preprocessor: preprocess the batch,
forward, backward, gradient clipping, AdamW step. Both policies get the same architecture, the same
initial weights and the same raw batch. Steps alternate A B B A ... so that drifts of a shared,
noisy machine hit both alike; the ratio reported is the median over rounds of the two steps'
ratio (the ratio of the best steps is printed too), then the loss code alone is timed with the
network stubbed out, which isolates the weighting's own cost. Target: ratio <= 1.02. The CPU
defaults are a reduced ACT (the weighting's cost does not grow with the model, so a smaller model
is the harder case); use ACT's own sizes with a GPU.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/rwr_overhead.py            # CPU, ~1-2 min
    .venv/bin/python benchmarks/rwr_overhead.py --device cuda --batch-size 64 --image-size 224 --dim-model 512 --feedforward 3200 --threads 0
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.act.processor_act import make_act_pre_post_processors
from lerobot_policy_rwr_act import RWRACTConfig, RWRACTPolicy, make_rwr_act_pre_post_processors


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", help="torch device for both policies (default: cpu)")
    p.add_argument("--batch-size", type=int, default=8, help="samples per training step (paper: 64; default 8 for CPU)")
    p.add_argument("--image-size", type=int, default=64, help="side of the square camera images, pixels (default 64)")
    p.add_argument("--cameras", type=int, default=2, help="number of camera views (default 2: fixed and wrist)")
    p.add_argument("--chunk-size", type=int, default=30, help="ACT action chunk length = n_action_steps (default 30, the paper's)")
    p.add_argument("--dim-model", type=int, default=256, help="ACT transformer width (default 256; ACT's own: 512)")
    p.add_argument("--feedforward", type=int, default=1024, help="ACT feed-forward width (default 1024; ACT's own: 3200)")
    p.add_argument("--omega", type=float, default=0.1, help="RWR-ACT temperature omega (default 0.1, the paper's)")
    p.add_argument("--warmup", type=int, default=2, help="untimed warm-up steps of each policy before timing (default 2)")
    p.add_argument("--repeats", type=int, default=20, help="timed training steps of each policy, alternating A B B A (default 20)")
    p.add_argument("--head-iters", type=int, default=200,
                   help="forward+backward iterations per round (5 rounds) when timing the loss code alone, network "
                        "stubbed out (default 200)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: steadier timings on a shared machine; 0: torch's default)")
    return p.parse_args()


def features(args: argparse.Namespace) -> dict:
    cams = {f"observation.images.cam{i}": PolicyFeature(FeatureType.VISUAL, (3, args.image_size, args.image_size))
            for i in range(args.cameras)}
    return dict(
        input_features={**cams, "observation.state": PolicyFeature(FeatureType.STATE, (4,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
    )


def raw_batch(args: argparse.Namespace, cfg: ACTConfig) -> dict[str, torch.Tensor]:
    """A dataloader-like batch (CPU, unnormalised) with padding at some episode ends and rewards."""
    g = torch.Generator().manual_seed(0)
    b, t = args.batch_size, args.chunk_size
    batch = {k: torch.rand(b, *ft.shape, generator=g) for k, ft in cfg.input_features.items()}
    batch["action"] = torch.randn(b, t, 4, generator=g)
    batch["action_is_pad"] = torch.arange(t).expand(b, t) >= torch.randint(1, t + 1, (b, 1), generator=g)
    batch["reward.progressor"] = torch.rand(b, generator=g)
    return batch


def stats_for(cfg: ACTConfig) -> dict:
    out = {}
    for key, ft in {**cfg.input_features, **cfg.output_features}.items():
        shape = (ft.shape[0], 1, 1) if ft.type is FeatureType.VISUAL else ft.shape
        out[key] = {"mean": torch.zeros(shape), "std": torch.ones(shape)}
    return out


def make_stepper(policy, preprocessor, batch):
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-5, weight_decay=1e-4)
    policy.train()
    device = torch.device(policy.config.device)

    def step() -> float:
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        loss, _ = policy.forward(preprocessor(dict(batch)))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optimizer.step()
        optimizer.zero_grad()
        if device.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - start

    return step


class FixedOutputs(torch.nn.Module):
    """Stands in for ACT's network: returns fixed outputs, so only the loss computation is timed."""

    def __init__(self, actions_hat: torch.Tensor, mu: torch.Tensor, log_sigma_x2: torch.Tensor):
        super().__init__()
        self.actions_hat = torch.nn.Parameter(actions_hat.detach().clone())
        self.mu = torch.nn.Parameter(mu.detach().clone())
        self.log_sigma_x2 = torch.nn.Parameter(log_sigma_x2.detach().clone())

    def forward(self, batch):
        return self.actions_hat, (self.mu, self.log_sigma_x2)


def time_loss_heads(policies: dict, batches: dict, iters: int, rounds: int = 5) -> dict[str, float]:
    """Median seconds of forward + backward of each policy's own loss code alone (network stubbed).

    The two losses differ only there, and these steps are ~1000x shorter than a training step, so
    many of them measure the weighting's cost far more precisely than whole steps on a busy machine.
    """
    saved = {}
    for name, policy in policies.items():
        with torch.no_grad():
            policy.train()
            torch.manual_seed(0)
            actions_hat, (mu, log_sigma_x2) = policy.model(
                {**batches[name], "observation.images": [batches[name][k] for k in policy.config.image_features]})
        saved[name] = policy.model
        policy.model = FixedOutputs(actions_hat, mu, log_sigma_x2)
    per_round = {name: [] for name in policies}
    try:
        for r in range(rounds):
            for name in policies if r % 2 == 0 else reversed(list(policies)):
                policy, batch = policies[name], batches[name]
                start = time.perf_counter()
                for _ in range(iters):
                    loss, _ = policy.forward(batch)
                    loss.backward()
                if batch["action"].is_cuda:
                    torch.cuda.synchronize()
                per_round[name].append((time.perf_counter() - start) / iters)
    finally:
        for name, policy in policies.items():
            policy.model = saved[name]
    return {name: statistics.median(t) for name, t in per_round.items()}


def main() -> None:
    args = parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    common = dict(chunk_size=args.chunk_size, n_action_steps=args.chunk_size, dim_model=args.dim_model,
                  dim_feedforward=args.feedforward,
                  pretrained_backbone_weights=None, device=args.device, **features(args))
    act_cfg = ACTConfig(**common)
    rwr_cfg = RWRACTConfig(**common, omega=args.omega)
    torch.manual_seed(0)
    act = ACTPolicy(act_cfg).to(args.device)
    rwr = RWRACTPolicy(rwr_cfg).to(args.device)
    rwr.load_state_dict(copy.deepcopy(act.state_dict()))
    batch = raw_batch(args, act_cfg)
    stats = stats_for(act_cfg)
    preprocessors = {
        "act": make_act_pre_post_processors(act_cfg, stats)[0],
        "rwr_act": make_rwr_act_pre_post_processors(rwr_cfg, stats)[0],
    }
    policies = {"act": act, "rwr_act": rwr}
    steps = {name: make_stepper(policies[name], preprocessors[name], batch) for name in policies}
    n_params = sum(p.numel() for p in act.parameters())
    print(f"device={args.device} threads={torch.get_num_threads()} params={n_params / 1e6:.1f}M "
          f"batch={args.batch_size} cameras={args.cameras}x{args.image_size}px chunk={args.chunk_size}")

    for _ in range(args.warmup):
        for name in steps:
            steps[name]()
    times = {name: [] for name in steps}
    order = list(steps)
    for i in range(args.repeats):
        for name in order if i % 2 == 0 else reversed(order):  # A B, B A, A B, ...
            times[name].append(steps[name]())

    for name, t in times.items():
        print(f"{name:8s} median {statistics.median(t) * 1e3:8.1f} ms  min {min(t) * 1e3:8.1f} ms  "
              f"max {max(t) * 1e3:8.1f} ms")
    # Each round's two steps ran back to back, so their ratio cancels slow drifts of the machine's load;
    # the median over rounds discards the rounds a burst of other work hit one step only.
    paired = statistics.median(r / a for r, a in zip(times["rwr_act"], times["act"]))
    best = min(times["rwr_act"]) / min(times["act"])
    print(f"ratio rwr_act/act: median of paired ratios {paired:.4f}, of best steps {best:.4f}")

    heads = time_loss_heads(policies, {n: preprocessors[n](dict(batch)) for n in policies}, iters=args.head_iters)
    extra = heads["rwr_act"] - heads["act"]
    act_step = statistics.median(times["act"])
    print(f"loss code alone: act {heads['act'] * 1e6:.0f} us, rwr_act {heads['rwr_act'] * 1e6:.0f} us; "
          f"the weighting adds {extra * 1e6:.0f} us = {100 * extra / act_step:.3f}% of an ACT step "
          f"(ratio implied {1 + extra / act_step:.4f})")
    print(f"ratio = {paired:.4f}  target <= 1.02: {'OK' if paired <= 1.02 else 'MISSED'}")


if __name__ == "__main__":
    main()
