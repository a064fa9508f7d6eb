#!/usr/bin/env python
"""Plot a dataset's reward columns in Rerun: per-episode video beside reward curves, plus the summary.

Examples:
    python scripts/plot_rewards.py --repo sim_drawer_open                  # writes rewards_sim_drawer_open.rrd
    python scripts/plot_rewards.py --repo sim_drawer_open --spawn          # opens the Rerun viewer
    python scripts/plot_rewards.py --repo sim_drawer_open --episodes 0,1 --annotators progressor,vip --save r.rrd
    python scripts/plot_rewards.py --repo sim_drawer_open --png summary.png  # static summary figure only

The recording opens on a "Summary" tab (mean reward ± std versus frame index, correct versus failed
episodes, per annotator, raw and min-max normalised) followed by one tab per episode (camera frames
decoded from the dataset's videos beside each annotator's reward; Progressor's mu with a ±sigma band).
Correct episodes are green, failed ones red, everywhere. The summary always covers every episode;
--episodes only limits the per-episode tabs.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

from progressor_lerobot.recipes import RecipeError, resolve_dataset
from progressor_lerobot.reward_quality import RewardDataError, add_dataset_arguments, comma_list, load_rewards


def parse_episodes(text: str | None) -> list[int] | None:
    """``0,3,5`` or ``0-4,7`` (inclusive ranges) -> sorted unique indices."""
    if text is None:
        return None
    out: set[int] = set()
    for item in comma_list(text):
        try:
            if "-" in item:
                a, b = (int(x) for x in item.split("-", 1))
                out.update(range(a, b + 1))
            else:
                out.add(int(item))
        except ValueError:
            raise argparse.ArgumentTypeError(f"--episodes expects indices like 0,3,5 or 0-4; got {item!r}") from None
    return sorted(out)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--png-size expects WIDTHxHEIGHT in pixels, e.g. 1600x900; got {text!r}") from None
    if w < 200 or h < 150:
        raise argparse.ArgumentTypeError(f"--png-size {text}: at least 200x150 pixels")
    return w, h


def parse_quality(text: str) -> int:
    try:
        quality = int(text)
    except ValueError:
        quality = -1
    if not 0 <= quality <= 100:
        raise argparse.ArgumentTypeError(f"--jpeg-quality expects an integer from 0 to 100; got {text!r}")
    return quality


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataset_arguments(p, "plot")
    p.add_argument("--episodes", default=None, type=parse_episodes,
                   help="episodes that get a tab, e.g. 0,3,5 or 0-9 (default: all); the summary uses every episode")
    p.add_argument("--save", metavar="FILE.rrd", default=None, help="write the recording to this .rrd file (default: rewards_<repo>.rrd in the current "
                        "folder; a temporary file with --spawn/--serve; none with --png alone)")
    p.add_argument("--spawn", action="store_true",
                   help="open the native Rerun viewer on the recording (without --save it goes to a temporary file)")
    p.add_argument("--serve", action="store_true",
                   help="serve a web viewer on localhost (http://127.0.0.1:--web-port) until Ctrl-C")
    p.add_argument("--web-port", type=int, default=9090, help="port of the web viewer with --serve (default: 9090)")
    p.add_argument("--camera", default=None,
                   help="comma-separated cameras to show, e.g. fixed or observation.images.fixed,wrist "
                        "(default: every video camera; 'none' shows no video, which is much faster)")
    p.add_argument("--png", metavar="FILE.png", default=None,
                   help="also write the summary plot as a static image (matplotlib); alone, only the image is made")
    p.add_argument("--png-size", type=parse_size, default=(1600, 900), help="PNG size WIDTHxHEIGHT in pixels (default: 1600x900)")
    p.add_argument("--jpeg-quality", type=parse_quality, default=85, metavar="0-100",
                   help="JPEG quality of the camera frames stored in the recording (default: 85; 0 stores raw pixels)")
    return p


def rerun_executable() -> str:
    """The ``rerun`` viewer installed beside this Python (the rerun-sdk wheel ships it)."""
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the `rerun` viewer executable was not found; is rerun-sdk installed in this environment?")
    return found


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        recipe = resolve_dataset(args.repo, args.root)
        root = recipe.dataset_root()
        annotators = args.annotators
        summary = load_rewards(root, annotators, repo=args.repo)
        shown = summary if args.episodes is None else load_rewards(root, annotators, repo=args.repo, episodes=args.episodes)
        from progressor_lerobot.viz.rerun_plots import resolve_cameras

        cams = comma_list(args.camera)
        cameras = [] if cams == ["none"] else resolve_cameras(root, cams)
    except (RecipeError, RewardDataError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    if args.png:
        from progressor_lerobot.viz.summary_png import write_summary_png

        write_summary_png(summary, args.png, args.png_size, title=None)
        print(f"wrote the summary plot to {args.png} ({args.png_size[0]}x{args.png_size[1]} px)")
    wants_rerun = args.save or args.spawn or args.serve
    if args.png and not wants_rerun:
        return 0
    save = Path(args.save) if args.save else None
    if save is None:
        if args.spawn or args.serve:
            save = Path(tempfile.mkdtemp(prefix="plot_rewards_")) / f"rewards_{recipe.name}.rrd"
        else:
            save = Path(f"rewards_{recipe.name}.rrd")
    if save.suffix != ".rrd":
        print(f"error: --save expects a file ending in .rrd, got {save}", file=sys.stderr)
        return 2
    save.parent.mkdir(parents=True, exist_ok=True)

    import rerun as rr

    from progressor_lerobot.viz.rerun_plots import log_dataset

    rec = rr.RecordingStream(f"progressor_lerobot.plot_rewards.{recipe.name}", recording_id=uuid.uuid4())
    rec.set_sinks(rr.FileSink(str(save)))
    log_dataset(rec, shown, summary=summary, cameras=cameras, repo_id=recipe.repo_id,
                jpeg_quality=args.jpeg_quality or None)
    rec.flush()
    rec.disconnect()
    print(f"wrote {save}: {len(shown.episodes)} episode tab(s), annotators {summary.annotators}, "
          f"cameras {cameras or 'none'}; open it with `rerun {save}`")
    if args.spawn:
        subprocess.Popen([rerun_executable(), str(save)], start_new_session=True)
    if args.serve:
        print(f"serving a web viewer on port {args.web_port}: open the 'Hosting a web-viewer at' URL below (Ctrl-C to stop)")
        try:
            subprocess.run([rerun_executable(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
                            str(args.web_port), str(save)], check=False)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
