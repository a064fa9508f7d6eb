"""The correct-vs-failed summary as a static image (matplotlib), for reports and the README.

Top row: one panel per annotator, mean reward ± one standard deviation over episodes at each frame
index, correct against failed (the paper's figure), titled with the AUROC of the per-episode mean.
Bottom row: every annotator min-max normalised over the dataset on one plot (line style per
annotator), so reward models of different scales can be compared. Colours are the ones the Rerun
views use.
"""

from __future__ import annotations

from pathlib import Path

from progressor_lerobot.reward_quality import DatasetRewards, auroc
from progressor_lerobot.viz.rerun_plots import STATUS_WORD, status_color, summary_curves

LINE_STYLES = ("-", "--", ":", "-.")
DEFAULT_SIZE = (1600, 900)
DPI = 100


def _rgb(color: tuple[int, int, int]) -> tuple[float, float, float]:
    return tuple(c / 255 for c in color)


def _auroc_text(data: DatasetRewards, annotator: str) -> str:
    correct, failed = data.of_kind(True), data.of_kind(False)
    if not correct or not failed:
        return "AUROC n/a (needs correct and failed episodes)"
    score = auroc([ep.rewards[annotator].mean() for ep in correct], [ep.rewards[annotator].mean() for ep in failed])
    return f"AUROC of episode mean {score:.2f}"


def summary_figure(data: DatasetRewards, size_px: tuple[int, int] = DEFAULT_SIZE, title: str | None = None):
    """A matplotlib ``Figure`` of ``size_px`` (width, height) pixels at 100 dpi, without pyplot's global state."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    n = len(data.annotators)
    fig = Figure(figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI, layout="constrained")
    grid = fig.add_gridspec(2, n)
    for k, annotator in enumerate(data.annotators):
        ax = fig.add_subplot(grid[0, k])
        for kind, curve in summary_curves(data, annotator).items():
            color = _rgb(status_color(kind))
            label = f"{STATUS_WORD[kind]} (n={len(data.of_kind(kind))})"
            ax.plot(curve.frame_index, curve.mean, color=color, lw=2, label=label)
            ax.fill_between(curve.frame_index, curve.mean - curve.std, curve.mean + curve.std, color=color, alpha=0.2,
                            lw=0)
        ax.set_title(f"{annotator}\n{_auroc_text(data, annotator)}", fontsize=11)
        ax.set_xlabel("frame index")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("reward (mean ± std)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=9)
    ax = fig.add_subplot(grid[1, :])
    for k, annotator in enumerate(data.annotators):
        for kind, curve in summary_curves(data, annotator, normalised=True).items():
            color = _rgb(status_color(kind))
            ax.plot(curve.frame_index, curve.mean, color=color, lw=2, ls=LINE_STYLES[k % len(LINE_STYLES)],
                    label=f"{annotator} {STATUS_WORD[kind]}")
            ax.fill_between(curve.frame_index, curve.mean - curve.std, curve.mean + curve.std, color=color,
                            alpha=0.08, lw=0)
    ax.set_title("all annotators, min-max normalised over the dataset", fontsize=11)
    ax.set_xlabel("frame index")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("normalised reward")
    ax.set_ylim(-0.1, 1.1)
    ax.grid(alpha=0.3)
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=9)
    n_c, n_f = len(data.of_kind(True)), len(data.of_kind(False))
    fig.suptitle(title or f"{data.root.name}: mean reward over time, correct ({n_c}) vs failed ({n_f}) episodes",
                 fontsize=13)
    return fig


def write_summary_png(data: DatasetRewards, path: str | Path, size_px: tuple[int, int] = DEFAULT_SIZE,
                      title: str | None = None) -> Path:
    """Write the summary figure to ``path`` (PNG) at exactly ``size_px`` pixels; returns the path."""
    if not data.episodes:
        raise ValueError("no episodes to summarise")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = summary_figure(data, size_px, title)
    # No bbox_inches="tight": that would crop the canvas and change the promised size.
    fig.savefig(path, dpi=DPI, format="png")
    return path


def png_size(path: str | Path) -> tuple[int, int]:
    """(width, height) read from a PNG's IHDR chunk."""
    header = Path(path).read_bytes()[:24]
    if header[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path} is not a PNG file")
    return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")

