#!/usr/bin/env python
"""Add per-frame reward columns (reward.progressor, reward.r3m, reward.vip) to a LeRobot dataset.

Examples:
    python scripts/annotate_rewards.py --repo ur5_drawer_open
    python scripts/annotate_rewards.py --repo sim_drawer_open --model vip --checkpoint outputs/vip_drawer/model
    python scripts/annotate_rewards.py --repo local/my_data --root data/my_data \\
        --checkpoint progressor_metaworld.pth --column reward.progressor_mw
    python scripts/annotate_rewards.py --repo local/my_data --root data/my_data \
        --goal-pool data/expert_demos --column reward.progressor_matched   # objects move between episodes

A frozen reward model scores every frame of the chosen camera against one goal image (by default
the final frame of the first episode with episode_success == 1), or, with --goal-pool, one goal
per episode: the final frame of the reference episode whose first frame looks most like the
episode's own (for scenes whose objects move between episodes). The columns, their stats and a
provenance record are written in one atomic step: on any error (or Ctrl-C) the dataset is left
exactly as it was.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys

RERUN_MODULE = "progressor_lerobot.viz.rerun_plots"
DEFAULT_RRD = "annotation.rrd"


def build_parser() -> argparse.ArgumentParser:
    from progressor_lerobot.annotation.base import BASELINE_REWARDS, available_annotators

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", required=True,
                   help="a recipe name from datasets/*.yaml (gives root, camera and goal rule), "
                        "or a LeRobot dataset id")
    p.add_argument("--root", default=None,
                   help="the dataset's folder (default: the recipe's root, else $HF_LEROBOT_HOME/<repo>)")
    p.add_argument("--model", default="progressor", choices=available_annotators(),
                   help="reward model (default: progressor)")
    p.add_argument("--checkpoint", default=None,
                   help="progressor: an official release .pth, a directory / hub id saved by this project, or an "
                        "output folder of scripts/pretrain_progressor.py (default: $PROGRESSOR_CHECKPOINT, then "
                        "outputs/progressor/model, then runs/progressor/model, then the newest "
                        "runs|results/*/*/reward_models/progressor/model that `make demo` / scripts/benchmark.py "
                        "trained); r3m / vip (required): the authors' model.pt or a folder written by "
                        "scripts/pretrain_baseline.py")
    p.add_argument("--camera", default=None,
                   help="camera fed to the model, e.g. observation.images.fixed or fixed (default: the recipe's, "
                        "else observation.images.fixed)")
    p.add_argument("--goal-episode", type=int, default=None,
                   help="episode whose frame is the goal (default: the recipe's rule, i.e. the first episode with "
                        "episode_success == 1)")
    p.add_argument("--goal-frame", type=int, default=None,
                   help="frame of the goal episode; negative counts from the end (default: -1, its final frame)")
    p.add_argument("--goal-image", default=None,
                   help="an image file used as the goal instead of a dataset frame (overrides --goal-episode/-frame)")
    p.add_argument("--goal-pool", default=None, metavar="DATASET_FOLDER",
                   help="a goal per episode instead of one for all: the final frame of the episode of this other "
                        "LeRobot dataset (its correct episodes when it has episode_success) whose first frame is "
                        "nearest to the episode's first frame; for setups whose objects move between episodes. "
                        "Must not be the annotated dataset; excludes --goal-episode/--goal-frame/--goal-image")
    p.add_argument("--alpha", type=float, default=0.4,
                   help="progressor: reward = mu - alpha * entropy (default: 0.4, the paper's)")
    p.add_argument("--baseline-reward", default="difference", choices=BASELINE_REWARDS,
                   help="r3m / vip: 'difference' writes S(o_j,g) - S(o_{j-1},g) with r_0 = 0 (the paper's); "
                        "'distance' writes S(o_j,g) = -||phi(o_j) - phi(g)||_2 (default: difference)")
    p.add_argument("--batch-size", type=int, default=32,
                   help="frames decoded and encoded per batch (default: 32); results do not depend on it")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N] (default: auto = cuda if available)")
    p.add_argument("--column", default=None,
                   help="name of the reward column (default: reward.<model>); progressor also writes "
                        "<column>.mu and <column>.sigma. Use different names to compare two checkpoints")
    p.add_argument("--output-repo", default=None,
                   help="write an annotated copy as this repo id (beside the source, named after its last part) "
                        "instead of updating the dataset in place")
    p.add_argument("--output-root", default=None, help="folder of the annotated copy (implies a copy)")
    p.add_argument("--overwrite", action="store_true", help="allow replacing an existing copy at the output folder")
    p.add_argument("--push-to-hub", action="store_true",
                   help="push the annotated dataset to the Hugging Face Hub (as --output-repo, else --repo's id)")
    p.add_argument("--rerun", nargs="?", const=DEFAULT_RRD, default=None, metavar="FILE.rrd",
                   help="also log every annotated episode (the camera's frames beside the reward curves, as "
                        "scripts/plot_rewards.py does) and, at the end, the correct-vs-failed summary to a rerun "
                        f"recording FILE.rrd (default with no value: ./{DEFAULT_RRD}); open it with `rerun FILE.rrd`")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


class RerunLogger:
    """The per-episode callback of ``--rerun``: ``rerun_plots.log_annotation`` into a recording at ``path``.

    :meth:`finish`, after the run, adds the correct-vs-failed summary tab, so the recording has the
    layout ``plot_rewards.py`` writes (for this run's annotator and camera).
    """

    def __init__(self, path: str):
        if importlib.util.find_spec(RERUN_MODULE) is None:
            raise ImportError(f"--rerun needs the module {RERUN_MODULE}, which is not installed in this checkout")
        if not path.endswith(".rrd"):
            raise ValueError(f"--rerun expects a file ending in .rrd, got {path}")
        import uuid

        import rerun as rr

        self.plots = importlib.import_module(RERUN_MODULE)
        self.rec = rr.RecordingStream("progressor_lerobot.annotate_rewards", recording_id=uuid.uuid4())
        self.rec.set_sinks(rr.FileSink(path))
        self.episodes, self.root, self.fps = [], None, None

    def __call__(self, episode) -> None:
        self.plots.log_annotation(self.rec, episode.episode_index, episode.success, {episode.camera: episode.frames()},
                                  episode.rewards, fps=episode.fps)
        self.episodes.append(self.plots.annotation_episode(episode.episode_index, episode.success, episode.rewards))
        self.root, self.fps = episode.root, episode.fps
        self.rec.flush()

    def finish(self) -> None:
        self.plots.log_annotation_summary(self.rec, self.root, self.episodes, fps=self.fps)
        self.rec.flush()
        self.rec.disconnect()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    from progressor_lerobot.annotation.base import AnnotationError
    from progressor_lerobot.annotation.pipeline import AnnotateConfig, PushError, annotate_dataset
    from progressor_lerobot.recipes import RecipeError

    try:
        on_episode = RerunLogger(args.rerun) if args.rerun else None
    except (ImportError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = AnnotateConfig(
        repo=args.repo, root=args.root, model=args.model, checkpoint=args.checkpoint, camera=args.camera,
        goal_episode=args.goal_episode, goal_frame=args.goal_frame, goal_image=args.goal_image,
        goal_pool=args.goal_pool, alpha=args.alpha,
        baseline_reward=args.baseline_reward, batch_size=args.batch_size, device=args.device, column=args.column,
        output_repo=args.output_repo, output_root=args.output_root, overwrite=args.overwrite,
        push_to_hub=args.push_to_hub, progress=not args.no_progress,
    )
    try:
        summary = annotate_dataset(cfg, on_episode=on_episode)
    except (AnnotationError, RecipeError, FileExistsError) as e:
        print(f"error: {e}\nnothing was written.", file=sys.stderr)
        return 2
    except PushError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: the dataset is as it was, unless the final atomic write had already finished.",
              file=sys.stderr)
        return 130
    if on_episode is not None:
        on_episode.finish()
    print(summary.format())
    if args.rerun:
        print(f"rerun recording: {args.rerun} (open it with `rerun {args.rerun}`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
