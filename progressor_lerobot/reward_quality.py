"""Can a reward model tell good demonstrations from bad ones? Measures over a dataset's reward columns.

A dataset annotated by ``scripts/annotate_rewards.py`` holds one float32 column ``reward.<annotator>``
per reward model (Progressor also writes ``reward.progressor.mu`` and ``reward.progressor.sigma``) and
the per-frame ``episode_success`` label. :func:`load_rewards` groups them per episode (the plots use
this too); :func:`evaluate_rewards` computes, per annotator:

- AUROC of the per-episode mean reward, correct (positive) vs failed episodes, and the same over the
  last quarter of each episode (where a failed push has stalled);
- monotonicity: the mean over correct episodes of Spearman's rho between reward and frame index;
- the RWR weight contrast ``C(omega) = mean exp(omega r) over correct frames / same over failed frames``
  at the paper's omega = 0.1, and the omega > 0 at which ``C = 2``, so one can see whether the paper's
  omega weights correct data more at all on this reward scale.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import brentq
from scipy.special import logsumexp
from scipy.stats import rankdata, spearmanr

REWARD_PREFIX = "reward."
# Per-annotator auxiliary columns: the mean and standard deviation of Progressor's predicted Normal.
AUX_SUFFIXES = (".mu", ".sigma")
SUCCESS_KEY = "episode_success"
PAPER_OMEGA = 0.1
TARGET_CONTRAST = 2.0


class RewardDataError(ValueError):
    """A dataset lacks what a reward measure or plot needs (reward columns, success labels, episodes)."""


@dataclass
class EpisodeRewards:
    """Rewards of one episode: ``rewards[a]`` (T,) per annotator; ``mu``/``sigma`` where the dataset has them."""

    episode_index: int
    success: bool | None
    frame_index: np.ndarray
    rewards: dict[str, np.ndarray]
    mu: dict[str, np.ndarray] = field(default_factory=dict)
    sigma: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frame_index)


@dataclass
class DatasetRewards:
    root: Path
    annotators: list[str]
    episodes: list[EpisodeRewards]

    def of_kind(self, success: bool) -> list[EpisodeRewards]:
        return [ep for ep in self.episodes if ep.success is success]


def annotator_names(columns: Sequence[str]) -> list[str]:
    """Annotators behind ``reward.*`` columns: ``reward.progressor.mu`` belongs to ``progressor``."""
    names = []
    for col in columns:
        if not col.startswith(REWARD_PREFIX):
            continue
        name = col[len(REWARD_PREFIX):]
        for suffix in AUX_SUFFIXES:
            if name.endswith(suffix):
                name = name[: -len(suffix)]
        if name not in names:
            names.append(name)
    return names


def dataset_args(repo: str | None, root: str | Path | None = None) -> str:
    """``--repo R`` of a suggested command; plus ``--root DIR`` for a dataset id (a recipe knows its root)."""
    args = f"--repo {repo or '<repo>'}"
    if root is not None and (repo is None or "/" in repo):
        args += f" --root {root}"
    return args


def annotate_command(repo: str | None, root: str | Path | None = None) -> str:
    return f"python scripts/annotate_rewards.py {dataset_args(repo, root)}"


BUILTIN_ANNOTATORS = ("progressor", "r3m", "vip")


def comma_list(text: str | None) -> list[str] | None:
    """``"a, b,"`` -> ``["a", "b"]``; None stays None."""
    return None if text is None else [s.strip() for s in text.split(",") if s.strip()]


def add_dataset_arguments(parser, verb: str) -> None:
    """``--repo``, ``--root`` and ``--annotators`` (a list, or None for every ``reward.*`` column) of the reward CLIs."""
    parser.add_argument("--repo", required=True,
                        help="recipe name from datasets/*.yaml (e.g. sim_drawer_open) or a LeRobot repo id")
    parser.add_argument("--root", default=None,
                        help="dataset folder (default: the recipe's root, else $HF_LEROBOT_HOME/<repo>)")
    parser.add_argument("--annotators", default=None, type=comma_list,
                        help=f"comma-separated annotators to {verb}, e.g. progressor,r3m,vip: the part after "
                             "'reward.' of a column (default: every reward.* column)")


def _per_frame(values: np.ndarray, name: str) -> np.ndarray:
    values = np.asarray(values)
    flat = values.reshape(len(values), -1)
    if flat.shape[1] != 1:
        raise RewardDataError(f"column {name!r} has shape {values.shape[1:]} per frame; a reward is one number per frame")
    return flat[:, 0]


def load_rewards(root: str | Path, annotators: Sequence[str] | None = None, *, repo: str | None = None,
                 episodes: Sequence[int] | None = None) -> DatasetRewards:
    """The dataset's reward columns grouped per episode, for ``annotators`` (default: all present).

    ``repo`` only words the error messages (which command makes the missing columns).
    ``episodes`` keeps only those episode indices.
    """
    from progressor_lerobot.columns import frame_table, read_frame_columns, reward_columns

    root = Path(root)
    present = reward_columns(root)
    available = annotator_names(present)
    if not available:
        raise RewardDataError(
            f"dataset {root} has no reward.* columns. Annotate it first, e.g. `{annotate_command(repo, root)}` "
            "(add --model r3m or --model vip for the baselines)."
        )
    if annotators is None:
        annotators = available
    missing = [a for a in annotators if a not in available]
    if missing:
        raise RewardDataError(
            f"no reward column for annotator(s) {missing} in {root}; it has {available} "
            f"(columns {present}). Make one with `{annotate_command(repo, root)} "
            + (f"--model {missing[0]}`." if missing[0] in BUILTIN_ANNOTATORS
               else f"--model MODEL --column {REWARD_PREFIX}{missing[0]}`.")
        )
    wanted = []
    for a in annotators:
        wanted += [c for c in (f"{REWARD_PREFIX}{a}", f"{REWARD_PREFIX}{a}.mu", f"{REWARD_PREFIX}{a}.sigma") if c in present]
    values = {k: _per_frame(v, k) for k, v in read_frame_columns(root, wanted).items()}
    table = frame_table(root)
    episode_ids = table["episode_index"].to_numpy()
    frame_ids = table["frame_index"].to_numpy()
    success = _per_frame(np.stack(table[SUCCESS_KEY].to_numpy()), SUCCESS_KEY) if SUCCESS_KEY in table else None
    keep = sorted(set(episode_ids.tolist())) if episodes is None else list(episodes)
    unknown = sorted(set(keep) - set(episode_ids.tolist()))
    if unknown:
        raise RewardDataError(
            f"episode(s) {unknown} not in {root}; it has episodes 0..{int(episode_ids.max())} ({len(set(episode_ids))} in all)"
        )
    result = []
    for ep in keep:
        rows = np.flatnonzero(episode_ids == ep)
        rows = rows[np.argsort(frame_ids[rows], kind="stable")]

        def column(name: str, _rows: np.ndarray = rows) -> np.ndarray | None:
            return values[name][_rows].astype(np.float64) if name in values else None

        rewards, mu, sigma = {}, {}, {}
        for a in annotators:
            base, m, s = (column(f"{REWARD_PREFIX}{a}{suffix}") for suffix in ("", ".mu", ".sigma"))
            rewards[a] = base if base is not None else m
            if m is not None and s is not None:
                mu[a], sigma[a] = m, s
        label = None if success is None else bool(success[rows[0]])
        result.append(EpisodeRewards(int(ep), label, frame_ids[rows], rewards, mu, sigma))
    return DatasetRewards(root, list(annotators), result)


# ---------------------------------------------------------------------------------------------- measures


def auroc(positive: Sequence[float], negative: Sequence[float]) -> float:
    """P(score of a random positive > that of a random negative), ties counting one half (Mann-Whitney U)."""
    pos, neg = np.asarray(positive, dtype=np.float64), np.asarray(negative, dtype=np.float64)
    if len(pos) == 0 or len(neg) == 0:
        raise ValueError(f"AUROC needs positives and negatives; got {len(pos)} and {len(neg)}")
    ranks = rankdata(np.concatenate([pos, neg]))  # average ranks: ties get half credit
    u = ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2
    return float(u / (len(pos) * len(neg)))


def last_quarter(values: np.ndarray) -> np.ndarray:
    """The last ceil(T/4) values (at least one)."""
    return values[len(values) - max(1, math.ceil(len(values) / 4)):]


def mean_spearman(episodes: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[float | None, int]:
    """Mean Spearman rho of (frame index, reward) pairs over episodes; constant or 1-frame ones are skipped.

    Returns the mean (None when no episode qualifies) and how many episodes it averages.
    """
    rhos = []
    for frames, rewards in episodes:
        if len(rewards) < 2 or np.ptp(rewards) == 0:
            continue
        rhos.append(float(spearmanr(frames, rewards).statistic))
    return (float(np.mean(rhos)) if rhos else None), len(rhos)


def log_contrast(omega: float, correct: np.ndarray, failed: np.ndarray) -> float:
    """log of mean(exp(omega r_correct)) / mean(exp(omega r_failed)), computed without overflow."""
    return float(logsumexp(omega * correct) - math.log(len(correct)) - logsumexp(omega * failed) + math.log(len(failed)))


def omega_for_contrast(correct: np.ndarray, failed: np.ndarray, target: float = TARGET_CONTRAST) -> tuple[float | None, str]:
    """The smallest omega > 0 with contrast ``target``, or None and the reason it does not exist.

    C(0) = 1; as omega grows C tends to infinity when the best correct frame beats the best failed
    one, to 0 when it is worse, and to a finite limit on a tie, so a root is bracketed on a
    log-spaced grid scaled to the rewards' spread and refined with Brent's method.
    """
    spread = float(np.ptp(np.concatenate([correct, failed])))
    if spread == 0:
        return None, "every frame has the same reward, so the contrast is 1 for every omega"
    goal = math.log(target)
    grid = np.logspace(-3, 4, 141) / spread  # omega * spread from 0.001 to 10^4
    values = np.array([log_contrast(w, correct, failed) for w in grid])
    above = np.flatnonzero(values >= goal)
    if len(above) == 0:
        best = int(np.argmax(values))
        return None, (
            f"the contrast never reaches {target:g} for omega > 0 (at most {math.exp(values[best]):.3g} "
            f"at omega={grid[best]:.3g}): correct frames do not score higher than failed ones often enough"
        )
    i = int(above[0])
    if i == 0:
        lo, hi = 0.0, float(grid[0])
    else:
        lo, hi = float(grid[i - 1]), float(grid[i])
    omega = brentq(lambda w: log_contrast(w, correct, failed) - goal, lo, hi, xtol=1e-12 * max(hi, 1.0), rtol=1e-10)
    return float(omega), ""


@dataclass
class AnnotatorQuality:
    annotator: str
    auroc_mean: float
    auroc_last_quarter: float
    spearman_correct: float | None
    spearman_episodes: int
    contrast_at_paper_omega: float
    omega_for_contrast_2: float | None
    omega_note: str
    n_correct: int
    n_failed: int
    n_frames: int


def _check_labels(data: DatasetRewards, repo: str | None) -> tuple[list[EpisodeRewards], list[EpisodeRewards]]:
    if any(ep.success is None for ep in data.episodes):
        raise RewardDataError(
            f"dataset {data.root} has no {SUCCESS_KEY} column, so correct and failed episodes cannot be told apart. "
            f"Label it with `python scripts/label_episodes.py {dataset_args(repo, data.root)} --failed LIST`."
        )
    correct, failed = data.of_kind(True), data.of_kind(False)
    if not correct or not failed:
        raise RewardDataError(
            f"dataset {data.root} has {len(correct)} correct and {len(failed)} failed episodes "
            f"({SUCCESS_KEY}); these measures compare the two, so it needs at least one of each "
            f"(relabel with `python scripts/label_episodes.py {dataset_args(repo, data.root)} --failed LIST`)."
        )
    return correct, failed


def annotator_quality(data: DatasetRewards, annotator: str, omega: float = PAPER_OMEGA,
                      repo: str | None = None) -> AnnotatorQuality:
    correct, failed = _check_labels(data, repo)
    c_mean = [ep.rewards[annotator].mean() for ep in correct]
    f_mean = [ep.rewards[annotator].mean() for ep in failed]
    c_last = [last_quarter(ep.rewards[annotator]).mean() for ep in correct]
    f_last = [last_quarter(ep.rewards[annotator]).mean() for ep in failed]
    rho, n_rho = mean_spearman([(ep.frame_index, ep.rewards[annotator]) for ep in correct])
    c_frames = np.concatenate([ep.rewards[annotator] for ep in correct])
    f_frames = np.concatenate([ep.rewards[annotator] for ep in failed])
    w2, note = omega_for_contrast(c_frames, f_frames)
    return AnnotatorQuality(
        annotator=annotator,
        auroc_mean=auroc(c_mean, f_mean),
        auroc_last_quarter=auroc(c_last, f_last),
        spearman_correct=rho,
        spearman_episodes=n_rho,
        contrast_at_paper_omega=math.exp(log_contrast(omega, c_frames, f_frames)),
        omega_for_contrast_2=w2,
        omega_note=note,
        n_correct=len(correct),
        n_failed=len(failed),
        n_frames=len(c_frames) + len(f_frames),
    )


def evaluate_rewards(root: str | Path, annotators: Sequence[str] | None = None, *, repo: str | None = None,
                     omega: float = PAPER_OMEGA) -> list[AnnotatorQuality]:
    """Every measure for every annotator of the dataset at ``root`` (see the module docstring)."""
    data = load_rewards(root, annotators, repo=repo)
    _check_labels(data, repo)
    return [annotator_quality(data, a, omega, repo) for a in data.annotators]


def _fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def markdown_table(results: Sequence[AnnotatorQuality], omega: float = PAPER_OMEGA) -> str:
    """One row per annotator; a footnote says why an omega for contrast 2 is missing."""
    head = (f"| annotator | AUROC mean | AUROC last quarter | Spearman (correct) | contrast at omega={omega:g} "
            "| omega for contrast 2 | correct | failed |")
    lines = [head, "|" + "---|" * 8]
    notes = []
    for r in results:
        w2 = _fmt(r.omega_for_contrast_2, 4)
        if r.omega_for_contrast_2 is None:
            notes.append(f"- {r.annotator}: no omega gives contrast 2: {r.omega_note}")
            w2 = "impossible"
        lines.append(
            f"| {r.annotator} | {_fmt(r.auroc_mean)} | {_fmt(r.auroc_last_quarter)} | {_fmt(r.spearman_correct)} "
            f"| {r.contrast_at_paper_omega:.4f} | {w2} | {r.n_correct} | {r.n_failed} |"
        )
    return "\n".join(lines + ([""] + notes if notes else []))


def as_json(results: Sequence[AnnotatorQuality]) -> list[dict]:
    return [asdict(r) for r in results]
