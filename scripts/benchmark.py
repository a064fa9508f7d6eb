#!/usr/bin/env python
"""Reproduce the paper's study on the sim stand-ins, or print the performance table.

Examples:
    python scripts/benchmark.py --tasks drawer-open --scale smoke            # the README's main job
    python scripts/benchmark.py --tasks drawer-open,drawer-close,push-block,pick-place --scale cpu
    python scripts/benchmark.py --perf                                       # ratios of benchmarks/*.py

For each task: record the dataset and a separate expert corpus, pretrain Progressor, R3M and VIP on
the corpus, annotate the dataset with all three, evaluate and plot the rewards, train vanilla ACT
and RWR-ACT per annotator with identical seeds and settings, roll every policy out with the stock
lerobot-eval, and write results.md / results.json. Every stage is one command (listed in
results.md), cached: rerunning the same command resumes where an interrupted run stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from progressor_lerobot.benchmark import CORPORA, SCALES, TASKS, run_benchmark, slug
from progressor_lerobot.paths import PROJECT_ROOT
from progressor_lerobot.perf import GPU_ARGS, run_perf_table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="drawer-open",
                        help=f"comma-separated tasks, from {', '.join(TASKS)} (default: drawer-open)")
    parser.add_argument("--scale", default="smoke", choices=sorted(SCALES),
                        help="tiny: every stage in minutes (CI); smoke: one task, ~7 min on 2 CPU cores (main job); "
                             "cpu: the study on 2 CPU cores in hours; paper: the paper's hyper-parameters (GPU)")
    parser.add_argument("--corpus", default="task-experts", choices=list(CORPORA),
                        help="what the reward models are pretrained on, never the evaluated dataset: "
                             "task-experts = separate expert demonstrations of the same task (the paper's sim "
                             "setting); other-tasks = expert demonstrations of four other Meta-World tasks, one "
                             "set of reward models for every task (zero-shot, like pretraining on human video)")
    parser.add_argument("--run-name", default=None, help="name of the run folder (default: the scale)")
    parser.add_argument("--out", type=Path, default=None,
                        help="run folder (default: runs/<run-name>; results/<run-name> for --scale cpu/paper)")
    parser.add_argument("--policy-seeds", default=None,
                        help="comma-separated training seeds of every policy, e.g. 0,1 (default: the scale's)")
    parser.add_argument("--extra-seeds", default=None,
                        help="comma-separated further training seeds for the scale's chosen methods (cpu: ACT and "
                             "the Progressor variants), trained after everything else; '' for none "
                             "(default: the scale's, cpu: 1)")
    parser.add_argument("--extra-seed-methods", default=None,
                        help="comma-separated methods that get the extra seeds, as their folder names (act, "
                             "progressor_rwr_act, ...; see policies/ of a run), trained in this order (default: the "
                             "scale's); lets several processes share one run's second seeds, each with other methods")
    parser.add_argument("--train-steps", type=int, default=None,
                        help="lerobot-train steps of every policy (default: the scale's)")
    parser.add_argument("--eval-episodes", type=int, default=None,
                        help="test rollouts per policy, lerobot-eval seeds from 1000 (default: the scale's)")
    parser.add_argument("--val-episodes", type=int, default=None,
                        help="validation rollouts per policy, seeds from 0; 0 skips them (default: the scale's)")
    parser.add_argument("--report-only", action="store_true",
                        help="run no stage: write results.md / results.json from the stages already finished "
                             "(the others are listed as not run), e.g. while other processes still work on the run")
    parser.add_argument("--perf", action="store_true",
                        help="instead of the study, run the benchmarks/ scripts and print one table of ratios")
    parser.add_argument("--perf-gpu", action="store_true",
                        help="with --perf: paper-sized settings on CUDA instead of each script's CPU defaults")
    args = parser.parse_args(argv)

    if args.perf:
        print(run_perf_table(GPU_ARGS if args.perf_gpu else None))
        return 0
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    bad = [t for t in tasks if t not in TASKS]
    if bad:
        parser.error(f"unknown task(s) {bad}; choose from {', '.join(TASKS)}")
    scale = SCALES[args.scale]
    if args.policy_seeds:
        scale = dataclasses.replace(scale, policy_seeds=tuple(int(x) for x in args.policy_seeds.split(",")))
    if args.extra_seeds is not None:
        scale = dataclasses.replace(scale, extra_seeds=tuple(int(x) for x in args.extra_seeds.split(",") if x.strip()))
    if args.extra_seed_methods is not None:
        by_slug = {slug(m.name): m.name for m in scale.all_methods}
        wanted = [x.strip() for x in args.extra_seed_methods.split(",") if x.strip()]
        unknown = [x for x in wanted if x not in by_slug]
        if unknown:
            parser.error(f"unknown method(s) {unknown} for --extra-seed-methods; choose from {', '.join(by_slug)}")
        scale = dataclasses.replace(scale, extra_seed_methods=tuple(by_slug[x] for x in wanted))
    if args.train_steps:
        scale = dataclasses.replace(scale, train_steps=args.train_steps)
    if args.eval_episodes is not None:
        scale = dataclasses.replace(scale, eval_episodes=args.eval_episodes)
    if args.val_episodes is not None:
        scale = dataclasses.replace(scale, val_episodes=args.val_episodes)
    name = args.run_name or args.scale
    out = args.out or PROJECT_ROOT / ("results" if args.scale in ("cpu", "paper") else "runs") / name
    run = run_benchmark(tasks, scale, out, name, corpus=args.corpus, report_only=args.report_only)
    print(f"\nresults: {out / 'results.md'}")
    for t in run["tasks"]:
        print(f"{t['task']}: reward plot {t['plot']}\n{' ' * len(t['task'])}  Rerun recording {t['recording']} "
              f"(open with: rerun {t['recording']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
