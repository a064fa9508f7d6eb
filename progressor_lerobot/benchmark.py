"""The paper's study on the sim stand-ins: data, reward models, annotation, policies, rollouts.

For each task the pipeline (every stage one documented command, cached and resumable through
:mod:`progressor_lerobot.stages`):

1. ``make_sim_demos.py``: the dataset (correct + failed demonstrations, seed ``data_seed``) and a
   separate corpus of expert demonstrations of the same task (``task-experts``, the paper's sim
   setting; seed ``corpus_seed``), which never contains the dataset's episodes;
2. ``pretrain_progressor.py`` and ``pretrain_baseline.py --method r3m|vip`` on that corpus;
3. ``annotate_rewards.py`` with all three, then ``evaluate_rewards.py --json`` and
   ``plot_rewards.py --png --save``;
4. ``lerobot-train``: vanilla ACT and RWR-ACT with each annotator (identical seeds, steps and
   hyper-parameters), over ``policy_seeds``;
5. ``lerobot-eval`` through the ``progressor_sim`` env plugin: ``eval_episodes`` rollouts on test
   seeds (from :data:`~progressor_lerobot.evaluation.TEST_SEED_START`), and optionally
   ``val_episodes`` on validation seeds (from 0), which are the only ones used for choices;
6. ``results.md`` / ``results.json``.
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from progressor_lerobot import __version__
from progressor_lerobot.evaluation import TEST_SEED_START, VALIDATION_SEED_START, eval_command
from progressor_lerobot.paths import PROJECT_ROOT
from progressor_lerobot.stages import Stage, StageRunner, python_script, venv_command

TASKS = ("drawer-open", "drawer-close", "push-block", "pick-place")
ANNOTATORS = ("progressor", "r3m", "vip")


@dataclass(frozen=True)
class Method:
    """One policy to train: stock ACT, or RWR-ACT on one annotator's reward column."""

    name: str
    policy_type: str
    reward: str | None = None
    extra: tuple[str, ...] = ()

    def policy_args(self) -> list[str]:
        args = [f"--policy.type={self.policy_type}"]
        if self.reward is not None:
            args.append(f"--policy.reward_key=reward.{self.reward}")
        return args + list(self.extra)


# The order is the order of training: vanilla ACT and Progressor-RWR-ACT first, so that an interrupted
# run has the headline comparison.
PAPER_METHODS = (
    Method("ACT", "act"),
    Method("Progressor-RWR-ACT", "rwr_act", "progressor", ("--policy.omega=0.1",)),
    Method("R3M-RWR-ACT", "rwr_act", "r3m", ("--policy.omega=0.1",)),
    Method("VIP-RWR-ACT", "rwr_act", "vip", ("--policy.omega=0.1",)),
)
# Ours, not the paper's: rewards standardised over the dataset so that omega acts on a known scale
# (the paper's omega = 0.1 on raw rewards can leave the weights almost uniform; see evaluate_rewards).
NORMALISED_METHOD = Method("Progressor-RWR-ACT (std. reward, omega=1; ours)", "rwr_act", "progressor",
                           ("--policy.omega=1.0", "--policy.standardize_reward=true"))
# Ours too: the same, on rewards scored against a per-episode goal of a matching scene from the
# expert corpus (``annotate_rewards.py --goal-pool``, see annotation/goal_pool.py); Meta-World moves
# the objects between episodes, so the paper's single goal frame shows another scene than most episodes'.
MATCHED_GOAL_SUFFIX = "_matched"
MATCHED_GOAL_METHOD = Method("Progressor-RWR-ACT (matched goal, std. reward, omega=1; ours)", "rwr_act",
                             "progressor" + MATCHED_GOAL_SUFFIX,
                             ("--policy.omega=1.0", "--policy.standardize_reward=true"))


@dataclass(frozen=True)
class Scale:
    name: str
    n_correct: int
    n_failed: int
    episode_length: int
    image_size: int
    corpus_episodes: int
    progressor_args: tuple[str, ...]
    baseline_args: tuple[str, ...]
    act_args: tuple[str, ...]
    train_steps: int
    batch_size: int
    policy_seeds: tuple[int, ...]
    eval_episodes: int
    val_episodes: int
    methods: tuple[Method, ...] = PAPER_METHODS
    device: str = "cpu"
    # Trained after everything else (corpus task-experts only), on the matched-goal annotations, so
    # adding them to a finished run keeps all its other stages cached.
    matched_goal_methods: tuple[Method, ...] = ()
    # More training seeds for some methods (by name, trained in this order), after everything else of the task.
    extra_seeds: tuple[int, ...] = ()
    extra_seed_methods: tuple[str, ...] = ()

    @property
    def all_methods(self) -> tuple[Method, ...]:
        return self.methods + self.matched_goal_methods

    def seeds(self, method: Method) -> tuple[int, ...]:
        """Every training seed of ``method``: the scale's, plus the extra ones if it has them."""
        extra = self.extra_seeds if method.name in self.extra_seed_methods else ()
        return self.policy_seeds + tuple(s for s in extra if s not in self.policy_seeds)


# A reduced ACT for CPUs: ResNet18 from scratch, 2 encoder / 1 decoder layers; chunking as the paper.
_SMALL_ACT = ("--policy.dim_model=128", "--policy.n_heads=4", "--policy.dim_feedforward=512",
              "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1", "--policy.latent_dim=16",
              "--policy.chunk_size=30", "--policy.n_action_steps=30", "--policy.optimizer_lr=1e-4",
              "--policy.optimizer_lr_backbone=1e-4")
_TINY_ACT = ("--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
             "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.latent_dim=8",
             "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.vision_backbone=resnet18")

SCALES: dict[str, Scale] = {
    # End-to-end check of every stage in a few minutes (CI's integration test): numbers mean nothing.
    "tiny": Scale("tiny", 1, 1, 110, 32, 1, ("--model", "tiny", "--steps", "4", "--batch-size", "4"),
                  ("--config", "small", "--steps", "2", "--batch-size", "4", "--image-size", "32"),
                  _TINY_ACT, 2, 4, (0,), 1, 0, methods=PAPER_METHODS[:2]),
    # The README's main job: one task, small but real, about 7 minutes on 2 idle CPU cores. The tiny
    # Progressor (a 4-layer CNN at 32 px) already separates correct from failed drawer-open demos.
    "smoke": Scale("smoke", 4, 4, 120, 64, 4,
                   ("--model", "tiny", "--steps", "300", "--batch-size", "32", "--preload", "32"),
                   ("--config", "small", "--image-size", "32", "--steps", "100", "--batch-size", "16",
                    "--preload", "32"),
                   _SMALL_ACT, 300, 8, (0,), 3, 0, methods=PAPER_METHODS[:2]),
    # All four tasks on 2 CPU cores in a few hours: 32 px reward models, a reduced ACT at 64 px
    # (~0.3 s a step on an idle 2-core machine), 600 steps: a budget cut, not convergence (drawer-open's
    # ACT loss is 7.1 at step 30, 0.84 at 450, 0.74 at 600, still falling slowly).
    # No validation rollouts: nothing is tuned at this scale (omega and the normalisation are fixed in
    # advance). A second seed for vanilla ACT and the Progressor variants; the R3M / VIP variants
    # (weight contrast ~1.00 at omega = 0.1, i.e. ACT in all but name) keep one.
    "cpu": Scale("cpu", 20, 20, 200, 64, 10,
                 ("--model", "tiny", "--steps", "2000", "--batch-size", "32", "--preload", "32"),
                 ("--config", "small", "--image-size", "32", "--steps", "1000", "--batch-size", "16",
                  "--preload", "32"),
                 _SMALL_ACT, 600, 8, (0,), 20, 0, methods=PAPER_METHODS + (NORMALISED_METHOD,),
                 matched_goal_methods=(MATCHED_GOAL_METHOD,), extra_seeds=(1,),
                 extra_seed_methods=(PAPER_METHODS[0].name, NORMALISED_METHOD.name, MATCHED_GOAL_METHOD.name,
                                     PAPER_METHODS[1].name)),
    # The paper's hyper-parameters (GPU): full ACT, batch 64, lr 1e-5, chunk 30; paper-sized reward models.
    "paper": Scale("paper", 20, 20, 200, 96, 20, ("--config", "paper"), ("--config", "default"),
                   ("--policy.chunk_size=30", "--policy.n_action_steps=30", "--policy.optimizer_lr=1e-5",
                    "--policy.optimizer_lr_backbone=1e-5"),
                   20000, 64, (0, 1), 20, 10, methods=PAPER_METHODS + (NORMALISED_METHOD,), device="cuda",
                   matched_goal_methods=(MATCHED_GOAL_METHOD,)),
}

DATA_SEED, CORPUS_SEED = 0, 1


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def bench_repo(task: str) -> str:
    """The benchmark dataset's repo id of ``task``."""
    return f"local/bench_{slug(task)}"


@dataclass
class TaskPaths:
    root: Path

    @property
    def dataset(self) -> Path:
        return self.root / "data" / "demos"

    @property
    def corpus(self) -> Path:
        return self.root / "data" / "experts"

    @property
    def quality(self) -> Path:
        """evaluate_rewards.py --json of the paper's annotations (single goal frame)."""
        return self.root / "reward_quality.json"

    @property
    def quality_all(self) -> Path:
        """The same over every reward column, matched-goal ones included (written after them)."""
        return self.root / "reward_quality_all.json"

    @property
    def rollouts(self) -> Path:
        """Kept rollout videos (one success, one failure per policy), committed with the report."""
        return self.root / "rollouts"

    @property
    def matched_plot(self) -> Path:
        return self.root / "rewards_matched_goal.png"

    def policy(self, method: Method, seed: int) -> Path:
        return self.root / "policies" / f"{slug(method.name)}_seed{seed}"

    def evaluation(self, method: Method, seed: int, split: str) -> Path:
        return self.root / "eval" / split / f"{slug(method.name)}_seed{seed}"


def reward_model_stages(prefix: str, corpora: list[Path], models: Path, scale: Scale) -> list[Stage]:
    """Pretrain Progressor, R3M and VIP on the correct episodes of ``corpora`` into ``models/<name>``."""
    corpus = [a for c in corpora for a in ("--corpus", f"lerobot:{c}")] + ["--episodes", "success"]
    out = models / "progressor"
    stages = [Stage(f"{prefix}/pretrain-progressor",
                    python_script("pretrain_progressor.py", *corpus, "--output-dir", out, *scale.progressor_args),
                    [out / "model"], "pretrain", clean=[out])]
    for method in ("r3m", "vip"):
        out = models / method
        stages.append(Stage(f"{prefix}/pretrain-{method}",
                            python_script("pretrain_baseline.py", "--method", method, *corpus, "--output-dir", out,
                                          "--device", scale.device, *scale.baseline_args),
                            [out / "model"], "pretrain", clean=[out]))
    return stages


def other_tasks_stages(scale: Scale, root: Path) -> list[Stage]:
    """Corpus ``other-tasks``: expert demos of Meta-World tasks other than the four, and one set of
    reward models pretrained on them that every task's dataset is then annotated with (zero-shot)."""
    from progressor_lerobot.sim.tasks import CORPUS_TASKS

    stages, folders = [], []
    for name in CORPUS_TASKS:
        folder = root / "data" / slug(name)
        stages.append(Stage(f"other-tasks/corpus-{name}",
                            python_script("make_sim_demos.py", "--task", name, "--episode-length", scale.episode_length,
                                          "--image-size", scale.image_size, "--overwrite", "--correct",
                                          scale.corpus_episodes, "--failed", 0, "--repo",
                                          f"local/bench_corpus_{slug(name)}", "--root", folder, "--seed", CORPUS_SEED),
                            [folder / "meta" / "info.json"], "data"))
        folders.append(folder)
    return stages + reward_model_stages("other-tasks", folders, root / "reward_models", scale)


def task_stages(task: str, scale: Scale, paths: TaskPaths, models: Path | None = None) -> list[Stage]:
    """Every stage of one task, in order (see the module docstring).

    ``models``: folder of reward models pretrained elsewhere (corpus ``other-tasks``); None records
    this task's own expert corpus and pretrains on it (corpus ``task-experts``).
    """
    repo = bench_repo(task)
    info = paths.dataset / "meta" / "info.json"
    sim = ("--task", task, "--episode-length", scale.episode_length, "--image-size", scale.image_size, "--overwrite")
    stages = [
        Stage(f"{task}/data", python_script("make_sim_demos.py", *sim, "--correct", scale.n_correct, "--failed",
                                            scale.n_failed, "--repo", repo, "--root", paths.dataset, "--seed", DATA_SEED),
              [info], "data"),
    ]
    matched_goal = models is None and bool(scale.matched_goal_methods)
    if models is None:  # corpus task-experts: this task's own expert corpus and reward models
        models = paths.root / "reward_models"
        stages.append(Stage(f"{task}/corpus", python_script("make_sim_demos.py", *sim, "--correct",
                                                            scale.corpus_episodes, "--failed", 0, "--repo",
                                                            repo + "_experts", "--root", paths.corpus,
                                                            "--seed", CORPUS_SEED),
                            [paths.corpus / "meta" / "info.json"], "data"))
        stages += reward_model_stages(task, [paths.corpus], models, scale)
    stages += annotation_stages(task, scale, paths, models)
    stages.append(reward_quality_stage(f"{task}/reward-quality", task, paths, paths.quality))
    stages.append(Stage(f"{task}/plot",
                        python_script("plot_rewards.py", "--repo", repo, "--root", paths.dataset, "--png",
                                      paths.root / "rewards.png", "--save", paths.root / "rewards.rrd",
                                      "--camera", "fixed"),
                        [paths.root / "rewards.png", paths.root / "rewards.rrd"], "annotate"))
    stages += policy_stages(task, scale, paths, scale.methods, scale.policy_seeds)
    if matched_goal:
        stages += matched_goal_stages(task, scale, paths, models)
        stages += policy_stages(task, scale, paths, scale.matched_goal_methods, scale.policy_seeds)
    # Last, so that adding seeds to a finished run keeps everything else cached.
    available = {m.name: m for m in (scale.all_methods if matched_goal else scale.methods)}
    extra = tuple(available[n] for n in scale.extra_seed_methods if n in available)  # in the order given
    seeds = tuple(s for s in scale.extra_seeds if s not in scale.policy_seeds)
    stages += policy_stages(task, scale, paths, extra, seeds)
    return stages


def annotation_stages(task: str, scale: Scale, paths: TaskPaths, models: Path, column_suffix: str = "",
                      name_suffix: str = "", extra: tuple = ()) -> list[Stage]:
    """``annotate_rewards.py`` with each annotator; ``extra`` flags and ``reward.<name><column_suffix>`` columns."""
    repo = bench_repo(task)
    stages = []
    for annotator in ANNOTATORS:
        column = ("--column", f"reward.{annotator}{column_suffix}") if column_suffix else ()
        stages.append(Stage(f"{task}/annotate-{annotator}{name_suffix}",
                            python_script("annotate_rewards.py", "--repo", repo, "--root", paths.dataset, "--model",
                                          annotator, "--checkpoint", models / annotator / "model", *extra, *column,
                                          "--device", scale.device, "--no-progress"),
                            [paths.dataset / "meta" / "info.json"], "annotate"))
    return stages


def reward_quality_stage(name: str, task: str, paths: TaskPaths, out: Path) -> Stage:
    """``evaluate_rewards.py --json`` over every reward column of the dataset, into ``out``."""
    return Stage(name, python_script("evaluate_rewards.py", "--repo", bench_repo(task), "--root",
                                     paths.dataset, "--json"), [out], "annotate", stdout=out)


def policy_stages(task: str, scale: Scale, paths: TaskPaths, methods: tuple[Method, ...],
                  seeds: tuple[int, ...]) -> list[Stage]:
    """lerobot-train then lerobot-eval (validation, test) of every method and seed."""
    repo = bench_repo(task)
    stages = []
    for method in methods:
        for seed in seeds:
            out = paths.policy(method, seed)
            stages.append(Stage(
                f"{task}/train-{slug(method.name)}-seed{seed}",
                venv_command("lerobot-train", f"--dataset.repo_id={repo}", f"--dataset.root={paths.dataset}",
                             *method.policy_args(), *scale.act_args, f"--policy.device={scale.device}",
                             "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
                             "--policy.temporal_ensemble_coeff=null", "--wandb.enable=false", "--num_workers=0",
                             f"--steps={scale.train_steps}", f"--batch_size={scale.batch_size}",
                             f"--log_freq={max(scale.train_steps // 20, 1)}", f"--save_freq={scale.train_steps}",
                             f"--seed={seed}", f"--output_dir={out}"),
                [out / "checkpoints" / "last" / "pretrained_model"], "train", clean=[out]))
            for split, first_seed, n in (("val", VALIDATION_SEED_START, scale.val_episodes),
                                         ("test", TEST_SEED_START, scale.eval_episodes)):
                if n == 0:
                    continue
                ev = paths.evaluation(method, seed, split)
                stages.append(Stage(
                    f"{task}/eval-{split}-{slug(method.name)}-seed{seed}",
                    eval_command(out / "checkpoints" / "last" / "pretrained_model", task, n, first_seed, ev,
                                 device=scale.device, image_size=scale.image_size,
                                 episode_length=scale.episode_length),
                    [ev / "eval_info.json"], "eval", clean=[ev]))
    return stages


def matched_goal_stages(task: str, scale: Scale, paths: TaskPaths, models: Path) -> list[Stage]:
    """Every annotator again with ``--goal-pool`` = the expert corpus (columns ``reward.<name>_matched``),
    the reward quality of all columns, and a summary plot of the matched ones."""
    repo = bench_repo(task)
    stages = annotation_stages(task, scale, paths, models, MATCHED_GOAL_SUFFIX, "-matched-goal",
                               ("--goal-pool", paths.corpus))
    stages.append(reward_quality_stage(f"{task}/reward-quality-all", task, paths, paths.quality_all))
    stages.append(Stage(f"{task}/plot-matched-goal",
                        python_script("plot_rewards.py", "--repo", repo, "--root", paths.dataset, "--png",
                                      paths.matched_plot, "--annotators",
                                      ",".join(a + MATCHED_GOAL_SUFFIX for a in ANNOTATORS)),
                        [paths.matched_plot], "annotate"))
    return stages


def training_curve(log_file: Path) -> list[tuple[int, float]]:
    """(step, loss) pairs from a lerobot-train log (its ``step:1K ... loss:0.123`` lines)."""
    curve = []
    units = {"K": 1e3, "M": 1e6, "B": 1e9}
    for m in re.finditer(r"step:(\d+(?:\.\d+)?)([KMB]?)\s.*?\bloss:([0-9.eE+-]+)", log_file.read_text(errors="replace")):
        curve.append((int(float(m.group(1)) * units.get(m.group(2), 1)), float(m.group(3))))
    return curve


def _eval_result(path: Path, first_seed: int, n_episodes: int) -> dict | None:
    from progressor_lerobot.evaluation import parse_eval_info

    info = path / "eval_info.json"
    if n_episodes == 0 or not info.exists():
        return None
    return parse_eval_info(json.loads(info.read_text()), seed=first_seed, n_episodes=n_episodes)


def keep_rollout_videos(result: dict | None, eval_dir: Path, dest: Path, prefix: str) -> dict[str, str]:
    """Copy one successful and one failed test rollout video (the first of each that lerobot-eval
    recorded) to ``dest/<prefix>_<outcome>_ep<i>.mp4``, small enough to keep with the report."""
    kept: dict[str, str] = {}
    if not result:
        return kept
    for i, path in enumerate(result["video_paths"]):
        outcome = "success" if result["per_episode"][i]["success"] else "failure"
        # Found under this eval folder, whatever absolute path the run had when it was recorded.
        video = eval_dir / "videos" / Path(path).parent.name / Path(path).name
        if outcome in kept or not video.is_file():
            continue
        target = dest / f"{prefix}_{outcome}_ep{i}.mp4"
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(video, target)
        kept[outcome] = str(target)
    return kept


def collect_task(task: str, scale: Scale, paths: TaskPaths, runner: StageRunner) -> dict:
    quality_file = paths.quality_all if paths.quality_all.exists() else paths.quality
    methods = {}
    for method in scale.all_methods:
        runs = []
        for seed in scale.seeds(method):
            name = f"{task}/train-{slug(method.name)}-seed{seed}"
            log = runner.log_dir / f"{name}.log"
            test = _eval_result(paths.evaluation(method, seed, "test"), TEST_SEED_START, scale.eval_episodes)
            runs.append({
                "seed": seed,
                "test": test,
                "rollout_videos": keep_rollout_videos(test, paths.evaluation(method, seed, "test"),
                                                      paths.rollouts, f"{slug(method.name)}_seed{seed}"),
                "val": _eval_result(paths.evaluation(method, seed, "val"), VALIDATION_SEED_START, scale.val_episodes),
                "loss_curve": training_curve(log) if log.exists() else [],
            })
        methods[method.name] = runs
    return {
        "task": task,
        "reward_quality": json.loads(quality_file.read_text())["annotators"] if quality_file.exists() else None,
        "methods": methods,
        "plot": str(paths.root / "rewards.png"),
        "matched_goal_plot": str(paths.matched_plot) if paths.matched_plot.exists() else None,
        "recording": str(paths.root / "rewards.rrd"),
    }


def _rate(runs: list[dict], split: str) -> str:
    rates = [r[split]["success_rate"] for r in runs if r.get(split)]
    if not rates:
        return "n/a"
    n = sum(r[split]["n_episodes"] for r in runs if r.get(split))
    mean = sum(rates) / len(rates)
    spread = f" [{min(rates):.2f}-{max(rates):.2f}]" if len(rates) > 1 else ""
    return f"{mean:.2f}{spread} (n={n})"


def versions() -> dict:
    import lerobot
    import torch

    try:
        commit = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"], capture_output=True,
                                text=True).stdout.strip()
    except OSError:
        commit = ""
    return {"progressor_lerobot": __version__, "git_commit": commit, "python": platform.python_version(),
            "torch": torch.__version__, "lerobot": getattr(lerobot, "__version__", "?"),
            "machine": f"{platform.machine()}, {platform.processor() or ''} {__import__('os').cpu_count()} cores".strip()}


def _corpus_sentence(corpus: str, n: int) -> str:
    if corpus == "other-tasks":
        return (f"Reward models pretrained once on {n} expert demonstrations of each of four other Meta-World tasks "
                "(corpus `other-tasks`: door-open, window-open, button-press, faucet-open) and applied zero-shot.")
    return f"Reward models pretrained on {n} separate expert demonstrations of the task (corpus `task-experts`)."


def _extra_seeds_sentence(scale: dict) -> str:
    if not scale.get("extra_seeds") or not scale.get("extra_seed_methods"):
        return ""
    return f", plus seeds {list(scale['extra_seeds'])} for {', '.join(scale['extra_seed_methods'])}"


def results_markdown(run: dict) -> str:
    scale = run["scale"]
    lines = [f"# Benchmark run `{run['name']}` (scale `{scale['name']}`)", ""]
    if not run.get("complete"):
        lines += ["**Incomplete run** (interrupted, a stage failed, or stages not run yet): tables show what had "
                  "finished.", ""]
        if run.get("not_run"):
            lines += ["Not run yet: " + ", ".join(f"`{n}`" for n in run["not_run"]) + ".", ""]
    lines += [
             f"Tasks: {', '.join(t['task'] for t in run['tasks'])}. Dataset per task: {scale['n_correct']} correct + "
             f"{scale['n_failed']} failed demonstrations, {scale['episode_length']} steps, {scale['image_size']} px. "
             f"{_corpus_sentence(run.get('corpus', 'task-experts'), scale['corpus_episodes'])} Policies: {scale['train_steps']} steps, batch {scale['batch_size']}, "
             f"seeds {list(scale['policy_seeds'])}{_extra_seeds_sentence(scale)}.", "",
             f"Seeds: demonstrations use recorder seed {DATA_SEED} (dataset) and {CORPUS_SEED} (corpus); rollouts use "
             f"lerobot-eval seeds {VALIDATION_SEED_START}.. (validation, the only ones used for choices) and "
             f"{TEST_SEED_START}.. (test, reported); the env plugin offsets them by 2**32 so they never coincide "
             "with a demonstration.", ""]
    methods = [m["name"] for m in scale["methods"] + scale.get("matched_goal_methods", [])]
    for title, split in (("## Success rate (test rollouts)", "test"), ("Validation rollouts (seeds 0..):", "val")):
        if split == "val" and not scale["val_episodes"]:
            continue
        lines += ([title, ""] if split == "test" else ["", title, ""])
        lines += ["| method | " + " | ".join(t["task"] for t in run["tasks"]) + " |",
                  "|---|" + "---|" * len(run["tasks"])]
        lines += [f"| {m} | " + " | ".join(_rate(t["methods"].get(m, []), split) for t in run["tasks"]) + " |"
                  for m in methods]
    lines += ["", "## Reward quality", ""]
    if scale.get("matched_goal_methods") and run.get("corpus", "task-experts") == "task-experts":
        lines += [f"`<annotator>{MATCHED_GOAL_SUFFIX}`: the same model scored against a goal per episode, the final "
                  "frame of the expert-corpus demonstration whose first frame is nearest to the episode's "
                  "(`annotate_rewards.py --goal-pool`); the others use the paper's single goal frame (final frame "
                  "of the dataset's first correct episode).", ""]
    for t in run["tasks"]:
        lines += [f"### {t['task']}", "", "| annotator | AUROC mean | AUROC last quarter | Spearman (correct) | "
                  "contrast at omega=0.1 | omega for contrast 2 | correct | failed |", "|---|---|---|---|---|---|---|---|"]
        for q in t["reward_quality"] or []:
            w2 = "impossible" if q["omega_for_contrast_2"] is None else f"{q['omega_for_contrast_2']:.3f}"
            sp = "n/a" if q["spearman_correct"] is None else f"{q['spearman_correct']:.3f}"
            lines.append(f"| {q['annotator']} | {q['auroc_mean']:.3f} | {q['auroc_last_quarter']:.3f} | {sp} | "
                         f"{q['contrast_at_paper_omega']:.4f} | {w2} | {q['n_correct']} | {q['n_failed']} |")
        lines += ["", f"![{t['task']} rewards]({Path(t['plot']).relative_to(run['dir'])})", ""]
        if t.get("matched_goal_plot"):
            lines += [f"![{t['task']} rewards, matched goal]({Path(t['matched_goal_plot']).relative_to(run['dir'])})",
                      ""]
    lines += ["Rollout videos: one successful and one failed test rollout per policy (where lerobot-eval recorded "
              "one), in `<task>/rollouts/`.", ""]
    lines += ["## Training loss (first -> last logged value)", "", "| task | method | seed | first | last |",
              "|---|---|---|---|---|"]
    for t in run["tasks"]:
        for name, runs in t["methods"].items():
            for r in runs:
                c = r["loss_curve"]
                if c:
                    lines.append(f"| {t['task']} | {name} | {r['seed']} | {c[0][1]:.3f} (step {c[0][0]}) | "
                                 f"{c[-1][1]:.3f} (step {c[-1][0]}) |")
    lines += ["", "## Wall-clock per stage kind (seconds, this run's stages; cached ones show their original time)", "",
              "| stage | seconds |", "|---|---|"]
    totals: dict[str, float] = {}
    for s in run["stages"]:
        totals[s["group"]] = totals.get(s["group"], 0.0) + s["seconds"]
    lines += [f"| {g} | {v:.0f} |" for g, v in totals.items()]
    lines += ["", "## Versions", "", "```", json.dumps(run["versions"], indent=2), "```", "",
              "## Commands", "", "```"] + [s["command"] for s in run["stages"]] + ["```", ""]
    return "\n".join(lines)


CORPORA = ("task-experts", "other-tasks")


def run_benchmark(tasks: list[str], scale: Scale, out_dir: Path, name: str, corpus: str = "task-experts",
                  report_only: bool = False) -> dict:
    """Run (or resume) every stage of every task; write results.md and results.json into ``out_dir``.

    ``report_only``: run nothing, write the reports from the stages already finished (the others are
    listed as not run and the run is marked incomplete).
    """
    if corpus not in CORPORA:
        raise ValueError(f"unknown corpus {corpus!r}; expected one of {list(CORPORA)}")
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; expected some of {list(TASKS)}")
    out_dir = Path(out_dir).absolute()
    runner = StageRunner(out_dir, report_only=report_only)
    started = time.time()
    task_results: list[dict] = []
    run = {"name": name, "dir": str(out_dir), "scale": asdict(scale), "corpus": corpus, "tasks": task_results,
           "argv": sys.argv}
    try:
        models, shared_ran = None, False
        if corpus == "other-tasks":
            shared = out_dir / "corpus_other_tasks"
            for stage in other_tasks_stages(scale, shared):
                runner.run(stage)
            models, shared_ran = shared / "reward_models", runner.chain_dirty
        for task in tasks:
            paths = TaskPaths(out_dir / slug(task))
            # New reward models invalidate every task's annotations and what follows them.
            runner.reset_chain(dirty=shared_ran)
            try:
                for stage in task_stages(task, scale, paths, models):
                    runner.run(stage)
            finally:
                # Also after an interruption: what finished is reported (missing parts show as n/a).
                task_results.append(collect_task(task, scale, paths, runner))
        run["complete"] = not runner.skipped
        run["not_run"] = runner.skipped
    except BaseException:
        run["complete"] = False
        raise
    finally:
        run.update(stages=runner.summary(), versions=versions(), wall_s=time.time() - started)
        (out_dir / "results.json").write_text(json.dumps(run, indent=2, default=str))
        (out_dir / "results.md").write_text(results_markdown(run))
    return run
