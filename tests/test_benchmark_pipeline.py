"""The benchmark pipeline end to end at the `tiny` scale: every stage through the real commands."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from progressor_lerobot.benchmark import SCALES, training_curve
from progressor_lerobot.perf import parse_ratio
from progressor_lerobot.stages import NOT_RUN, Stage, StageFailed, StageRunner

ROOT = Path(__file__).resolve().parent.parent


def test_parse_ratio_and_training_curve(tmp_path):
    assert parse_ratio("frames/s 10\nratio: 0.953\n") == pytest.approx(0.953)
    assert parse_ratio("ratio (rwr/act) = 1.0031") == pytest.approx(1.0031)
    assert parse_ratio("no number here") is None
    log = tmp_path / "train.log"
    log.write_text("INFO step:200 smpl:3K ep:10 epch:0.5 loss:1.250 grdn:3.1 lr:1.0e-04\n"
                   "INFO step:1K smpl:16K ep:50 epch:2.5 loss:0.310 grdn:1.0 lr:1.0e-04\n")
    assert training_curve(log) == [(200, 1.25), (1000, 0.31)]


def test_stage_cache_and_chain(tmp_path):
    out = tmp_path / "a.txt"
    runner = StageRunner(tmp_path / "run", echo=False)
    first = Stage("t/a", [sys.executable, "-c", f"open({str(out)!r}, 'w').write('x')"], [out])
    second = Stage("t/b", [sys.executable, "-c", "print('hi')"], [])
    assert not runner.run(first).cached and not runner.run(second).cached
    runner = StageRunner(tmp_path / "run", echo=False)
    assert runner.run(first).cached and runner.run(second).cached
    # a changed command reruns its stage and every later stage of the chain
    changed = Stage("t/a", [*first.argv, "#v2"], [out])
    runner = StageRunner(tmp_path / "run", echo=False)
    assert not runner.run(changed).cached and not runner.run(second).cached
    # report-only: finished stages are reported, a new one is listed as not run and does not run
    marker = tmp_path / "ran.txt"
    third = Stage("t/d", [sys.executable, "-c", f"open({str(marker)!r}, 'w').write('x')"], [marker])
    reporter = StageRunner(tmp_path / "run", echo=False, report_only=True)
    assert reporter.run(changed).cached and reporter.run(second).cached
    assert reporter.run(third).returncode == NOT_RUN and not marker.exists() and reporter.skipped == ["t/d"]
    assert [r.name for r in reporter.results] == ["t/a", "t/b"]
    failing = Stage("t/c", [sys.executable, "-c", "import sys; print('broken input'); sys.exit(3)"], [])
    with pytest.raises(StageFailed, match="exit 3") as err:
        runner.run(failing)
    assert "broken input" in str(err.value)


@pytest.mark.slow
def test_tiny_benchmark_end_to_end_through_the_gpu_script(tmp_path):
    """benchmarks/gpu_run.sh at the tiny scale on the CPU: every stage through the real commands."""
    out = tmp_path / "gpu_run"
    env = {**os.environ, "GPU_RUN_SCALE": "tiny", "GPU_RUN_PERF": "none", "GPU_RUN_BUDGET_S": "1200"}
    proc = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_run.sh"), str(out)], capture_output=True,
                          text=True, timeout=1500, env=env)
    study = out / "study"
    assert proc.returncode == 0, proc.stdout[-3000:] + (study.parent / "study.log").read_text()[-3000:]
    assert "study exit code: 0" in (out / "machine.txt").read_text()
    run = json.loads((study / "results.json").read_text())
    assert run["complete"] is True
    task = run["tasks"][0]
    assert task["task"] == "drawer-open"
    assert {q["annotator"] for q in task["reward_quality"]} == {"progressor", "r3m", "vip"}
    scale = SCALES["tiny"]
    for method in scale.methods:
        (result,) = task["methods"][method.name]
        assert result["test"]["n_episodes"] == scale.eval_episodes
        assert 0.0 <= result["test"]["success_rate"] <= 1.0
        assert len(result["loss_curve"]) == scale.train_steps
    assert (study / "drawer_open" / "rewards.png").stat().st_size > 10_000
    assert (study / "drawer_open" / "rewards.rrd").stat().st_size > 1_000
    md = (study / "results.md").read_text()
    assert "## Success rate" in md and "Progressor-RWR-ACT" in md and "lerobot-eval" in md
    # every stage is cached now: the same benchmark command does no work
    cmd = [sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--scale", "tiny", "--tasks", "drawer-open",
           "--out", str(study)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "[run]" not in proc.stdout and proc.stdout.count("[cached]") == len(run["stages"])


def test_unknown_task_is_refused(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--tasks", "open-door",
                           "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown task(s) ['open-door']" in proc.stderr and "drawer-open" in proc.stderr


def test_other_tasks_corpus_is_shared_and_never_the_evaluated_task(tmp_path):
    from progressor_lerobot.benchmark import TaskPaths, other_tasks_stages, task_stages
    from progressor_lerobot.sim.tasks import CORPUS_TASKS, TASKS

    assert not set(CORPUS_TASKS) & set(TASKS)
    scale = SCALES["tiny"]
    shared = other_tasks_stages(scale, tmp_path / "shared")
    recorded = [s.argv[s.argv.index("--task") + 1] for s in shared if "make_sim_demos.py" in s.argv[1]]
    assert recorded == list(CORPUS_TASKS)
    pretrain = [s for s in shared if s.group == "pretrain"]
    assert len(pretrain) == 3 and all(s.command.count("--corpus") == len(CORPUS_TASKS) for s in pretrain)
    stages = task_stages("push-block", scale, TaskPaths(tmp_path / "push"), tmp_path / "shared" / "reward_models")
    names = [s.name for s in stages]
    assert "push-block/corpus" not in names and not any("pretrain" in n for n in names)
    annotate = [s for s in stages if s.group == "annotate" and "annotate_rewards.py" in s.argv[1]]
    assert all(str(tmp_path / "shared" / "reward_models") in s.command for s in annotate)


def test_matched_goal_stages_come_last_and_use_the_expert_corpus(tmp_path):
    """cpu scale: the --goal-pool annotations and their policies follow every paper stage (so adding
    them to a finished run keeps it cached), pool = the task's expert corpus, never the dataset."""
    from progressor_lerobot.benchmark import MATCHED_GOAL_METHOD, TaskPaths, task_stages

    scale = SCALES["cpu"]
    paths = TaskPaths(tmp_path / "drawer")
    stages = task_stages("drawer-open", scale, paths)
    names = [s.name for s in stages]
    first_matched = names.index("drawer-open/annotate-progressor-matched-goal")
    paper_train = [i for i, s in enumerate(stages) if s.group in ("train", "eval") and "matched" not in s.name
                   and s.name.endswith("-seed0")]
    assert max(paper_train) < first_matched
    matched = [s for s in stages[first_matched:] if "annotate_rewards.py" in " ".join(s.argv)]
    assert len(matched) == 3
    for s in matched:
        pool = s.argv[s.argv.index("--goal-pool") + 1]
        assert pool == str(paths.corpus) and pool != str(paths.dataset)
        assert s.argv[s.argv.index("--column") + 1].endswith("_matched")
    train = [s for s in stages if s.name.startswith("drawer-open/train-") and "matched" in s.name]
    assert len(train) == len(scale.seeds(MATCHED_GOAL_METHOD))
    assert "--policy.reward_key=reward.progressor_matched" in train[0].argv
    assert MATCHED_GOAL_METHOD in scale.all_methods
    # corpus other-tasks has no pool of the task itself: no matched-goal stages
    other = task_stages("drawer-open", scale, paths, tmp_path / "shared" / "reward_models")
    assert not any("matched" in s.name for s in other)


def test_results_markdown_lists_every_method_per_task(tmp_path):
    from dataclasses import asdict

    from progressor_lerobot.benchmark import results_markdown

    scale = SCALES["cpu"]
    rate = {"success_rate": 0.25, "n_episodes": 20}
    tasks = [{"task": t, "reward_quality": [], "plot": str(tmp_path / t / "rewards.png"),
              "matched_goal_plot": str(tmp_path / t / "rewards_matched_goal.png"),
              "methods": {m.name: [{"seed": 0, "test": rate, "val": None, "loss_curve": [(30, 7.0), (600, 0.7)]}]
                          for m in scale.all_methods}} for t in ("drawer-open", "push-block")]
    run = {"name": "x", "dir": str(tmp_path), "scale": asdict(scale), "corpus": "task-experts", "tasks": tasks,
           "complete": True, "stages": [], "versions": {}}
    md = results_markdown(run)
    assert "| method | drawer-open | push-block |" in md
    for m in scale.all_methods:
        assert f"| {m.name} | 0.25 (n=20) | 0.25 (n=20) |" in md
    assert "rewards_matched_goal.png" in md and "--goal-pool" in md


def test_extra_seeds_come_last_and_only_for_the_chosen_methods(tmp_path):
    from progressor_lerobot.benchmark import TaskPaths, task_stages

    scale = SCALES["cpu"]
    stages = task_stages("push-block", scale, TaskPaths(tmp_path / "push"))
    train = [s.name for s in stages if "/train-" in s.name]
    seed1 = [n for n in train if n.endswith("-seed1")]
    assert len(seed1) == len(scale.extra_seed_methods) == 4
    assert train[-len(seed1):] == seed1                      # after every seed-0 policy
    assert not any("r3m" in n or "vip" in n for n in seed1)
    for m in scale.all_methods:
        assert scale.seeds(m) == ((0, 1) if m.name in scale.extra_seed_methods else (0,))


def test_one_success_and_one_failure_video_are_kept_per_policy(tmp_path):
    from progressor_lerobot.benchmark import keep_rollout_videos

    ev = tmp_path / "eval"
    (ev / "videos" / "progressor_sim_0").mkdir(parents=True)
    recorded = []
    for i in range(4):
        video = ev / "videos" / "progressor_sim_0" / f"eval_episode_{i}.mp4"
        video.write_bytes(b"video %d" % i)
        recorded.append(f"/elsewhere/old_run/eval/videos/progressor_sim_0/eval_episode_{i}.mp4")  # a moved run
    result = {"video_paths": recorded, "per_episode": [{"success": ok} for ok in (False, False, True, True, False)]}
    kept = keep_rollout_videos(result, ev, tmp_path / "rollouts", "act_seed0")
    assert kept == {"failure": str(tmp_path / "rollouts" / "act_seed0_failure_ep0.mp4"),
                    "success": str(tmp_path / "rollouts" / "act_seed0_success_ep2.mp4")}
    assert Path(kept["success"]).read_bytes() == b"video 2"
    assert keep_rollout_videos(None, ev, tmp_path / "r2", "x") == {} and not (tmp_path / "r2").exists()


def test_unknown_extra_seed_method_is_refused(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--scale", "cpu",
                           "--extra-seed-methods", "act,diffusion", "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "['diffusion']" in proc.stderr and "progressor_rwr_act" in proc.stderr
    assert not any(tmp_path.iterdir())
