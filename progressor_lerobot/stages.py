"""Cached, resumable pipeline stages that run the project's documented commands.

A stage is one command line (the same one a user would type) plus the outputs it promises. A stage
whose outputs exist and whose ``.done`` marker records the same command is skipped, so a long run
interrupted anywhere resumes where it stopped. Stages form chains (one per task): once a stage of a
chain really runs, every later stage of that chain runs again too, since its inputs changed.
Every stage logs to ``<run>/logs/<name>.log`` and records its wall-clock seconds.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass
class Stage:
    name: str
    argv: list[str]
    outputs: list[Path] = field(default_factory=list)
    group: str = ""  # the benchmark's stage kind (data, pretrain, annotate, train, eval, ...)
    clean: list[Path] = field(default_factory=list)  # removed before the stage runs (stale partial outputs)
    stdout: Path | None = None  # where the command's standard output goes (default: the stage's log)

    @property
    def command(self) -> str:
        return shlex.join(str(a) for a in self.argv)


@dataclass
class StageResult:
    name: str
    group: str
    command: str
    seconds: float
    cached: bool
    returncode: int
    log: str


#: ``StageResult.returncode`` of a stage that a report-only runner did not run.
NOT_RUN = -2


class StageFailed(RuntimeError):
    def __init__(self, result: StageResult) -> None:
        tail = ""
        try:
            tail = "\n".join(Path(result.log).read_text(errors="replace").splitlines()[-25:])
        except OSError:
            pass
        super().__init__(f"stage {result.name!r} failed (exit {result.returncode}); log {result.log}:\n{tail}")
        self.result = result


class StageRunner:
    """Runs stages in order under ``run_dir``, skipping those already done with the same command."""

    def __init__(self, run_dir: Path, env: dict[str, str] | None = None, echo: bool = True,
                 report_only: bool = False) -> None:
        self.run_dir = Path(run_dir)
        # Run nothing: report the finished stages, list the others as not run (``skipped``).
        self.report_only = report_only
        self.skipped: list[str] = []
        self.log_dir = self.run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", **(env or {})}
        self.echo = echo
        self.results: list[StageResult] = []
        self._chain_dirty = False

    def _say(self, line: str) -> None:
        if self.echo:
            print(line, flush=True)

    @property
    def chain_dirty(self) -> bool:
        """Whether a stage of the current chain really ran (so later ones must run too)."""
        return self._chain_dirty

    def reset_chain(self, dirty: bool = False) -> None:
        """Start a new chain of stages; ``dirty``: its inputs changed, so none of it counts as cached."""
        self._chain_dirty = dirty

    def _marker(self, stage: Stage) -> Path:
        path = self.log_dir / f"{stage.name}.done"
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def is_done(self, stage: Stage) -> bool:
        marker = self._marker(stage)
        if not marker.exists() or not all(Path(p).exists() for p in stage.outputs):
            return False
        return json.loads(marker.read_text()).get("command") == stage.command

    def run(self, stage: Stage) -> StageResult:
        log_path = self.log_dir / f"{stage.name}.log"
        if not self._chain_dirty and self.is_done(stage):
            previous = json.loads(self._marker(stage).read_text())
            result = StageResult(stage.name, stage.group, stage.command, previous["seconds"], True, 0, str(log_path))
            self._say(f"[cached] {stage.name} ({previous['seconds']:.0f} s when run)")
            self.results.append(result)
            return result
        if self.report_only:
            self._say(f"[not run] {stage.name}")
            self.skipped.append(stage.name)
            return StageResult(stage.name, stage.group, stage.command, 0.0, False, NOT_RUN, str(log_path))
        self._chain_dirty = True
        self._marker(stage).unlink(missing_ok=True)
        for path in stage.clean:
            shutil.rmtree(path, ignore_errors=True)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._say(f"[run] {stage.name}: {stage.command}")
        start = time.perf_counter()
        with open(log_path, "w") as fh:
            fh.write(f"$ {stage.command}\n")
            fh.flush()
            if stage.stdout is not None:
                Path(stage.stdout).parent.mkdir(parents=True, exist_ok=True)
                with open(stage.stdout, "w") as out:
                    proc = subprocess.run(stage.argv, stdout=out, stderr=fh, env=self.env)
            else:
                proc = subprocess.run(stage.argv, stdout=fh, stderr=subprocess.STDOUT, env=self.env)
        seconds = time.perf_counter() - start
        result = StageResult(stage.name, stage.group, stage.command, seconds, False, proc.returncode, str(log_path))
        self.results.append(result)
        if proc.returncode != 0:
            raise StageFailed(result)
        missing = [str(p) for p in stage.outputs if not Path(p).exists()]
        if missing:
            result.returncode = -1
            raise StageFailed(result) from FileNotFoundError(f"stage {stage.name} did not write {missing}")
        if stage.stdout is not None and not Path(stage.stdout).stat().st_size:
            raise StageFailed(result) from ValueError(f"stage {stage.name} printed nothing to {stage.stdout}")
        self._marker(stage).write_text(json.dumps({"command": stage.command, "seconds": seconds}))
        self._say(f"[done] {stage.name} in {seconds:.0f} s")
        return result

    def summary(self) -> list[dict]:
        return [asdict(r) for r in self.results]


def python_script(name: str, *args: object) -> list[str]:
    """argv running one of the project's ``scripts/`` with the current interpreter."""
    from progressor_lerobot.paths import PROJECT_ROOT

    return [sys.executable, str(PROJECT_ROOT / "scripts" / name), *[str(a) for a in args]]


def venv_command(name: str, *args: object) -> list[str]:
    """argv of a console script installed beside the current interpreter (lerobot-train, ...)."""
    return [str(Path(sys.executable).parent / name), *[str(a) for a in args]]
