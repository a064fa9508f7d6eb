"""``lerobot``: a thin hydra-style front end for LeRobot's ``lerobot-train``.

The PROGRESSOR design names its training command ``lerobot train policy=rwr_act`` (LeRobot's older
hydra CLI). LeRobot 0.6 has ``lerobot-train --policy.type=rwr_act`` instead; this script maps the
first form onto the second and runs it, so both work::

    lerobot train policy=rwr_act dataset.repo_id=local/x dataset.root=DIR policy.omega=0.1
    ==  lerobot-train --policy.type=rwr_act --dataset.repo_id=local/x --dataset.root=DIR --policy.omega=0.1

Mapping: ``policy=NAME`` / ``env=NAME`` -> ``--policy.type=NAME`` / ``--env.type=NAME``;
``preset=NAME`` -> ``--config_path=<a preset file of this plugin>``; ``key=value`` -> ``--key=value``;
``--key=value`` is passed through. ``--dry-run`` prints the ``lerobot-train`` command instead of
running it. Every other command is refused with a pointer to LeRobot's ``lerobot-*`` commands.
"""

from __future__ import annotations

import importlib.metadata
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

PRESETS_DIR = Path(__file__).parent / "presets"
# TrainPipelineConfig's fields that are draccus choice groups: `policy=act` names their type.
CHOICE_GROUPS = ("policy", "env")
DRY_RUN_FLAG = "--dry-run"

USAGE = """\
usage: lerobot train [KEY=VALUE | --KEY=VALUE | preset=NAME] ... [--dry-run]

Runs LeRobot's `lerobot-train` with the arguments rewritten from the hydra style:
  policy=NAME        -> --policy.type=NAME   (e.g. policy=rwr_act; likewise env=NAME)
  preset=NAME        -> --config_path=FILE   (a preset of the rwr_act plugin: {presets})
  KEY=VALUE          -> --KEY=VALUE          (e.g. dataset.root=/data/x policy.omega=0.1)
  --KEY=VALUE        passed through unchanged
  --dry-run          print the lerobot-train command and exit
Example:
  lerobot train policy=rwr_act dataset.repo_id=local/sim_drawer_open dataset.root=DIR policy.omega=0.1
Run `lerobot-train --help` for every training option. `train` is the only command this shim knows;
anything else is refused: use LeRobot's own commands (lerobot-eval, lerobot-record, ...) for the rest.
"""


class ShimError(ValueError):
    """A command line this shim cannot map onto lerobot-train."""


def available_presets() -> list[str]:
    return sorted(p.stem for p in PRESETS_DIR.glob("*.yaml"))


def lerobot_commands() -> list[str]:
    """The console scripts the installed LeRobot provides (lerobot-train, lerobot-eval, ...)."""
    try:
        scripts = importlib.metadata.distribution("lerobot").entry_points.select(group="console_scripts")
    except importlib.metadata.PackageNotFoundError:
        return []
    return sorted(ep.name for ep in scripts)


def preset_path(name: str) -> Path:
    """The preset file called ``name`` (a bare preset name, or a path to a YAML/JSON file)."""
    as_path = Path(name)
    if as_path.suffix in (".yaml", ".yml", ".json") and as_path.is_file():
        return as_path.resolve()
    candidate = PRESETS_DIR / f"{name}.yaml"
    if not candidate.is_file():
        raise ShimError(f"lerobot: unknown preset {name!r}; available presets: {available_presets()} "
                        "(or give the path of a YAML/JSON config file)")
    return candidate


def translate_train_args(args: Sequence[str]) -> list[str]:
    """Rewrite hydra-style ``key=value`` arguments into ``lerobot-train`` flags."""
    flags = []
    for arg in args:
        if arg.startswith("--"):
            flags.append(arg)
            continue
        key, sep, value = arg.partition("=")
        if not sep or not key:
            raise ShimError(f"lerobot train: cannot read {arg!r}: expected KEY=VALUE (e.g. policy=rwr_act, "
                            "dataset.root=/data/x) or --KEY=VALUE")
        key = key.lstrip("+")  # hydra's "+key=value" (add a key) means the same here
        if key in CHOICE_GROUPS:
            flags.append(f"--{key}.type={value}")
        elif key == "preset":
            flags.append(f"--config_path={preset_path(value)}")
        else:
            flags.append(f"--{key}={value}")
    return flags


def translate(argv: Sequence[str]) -> list[str]:
    """Map a whole ``lerobot ...`` command line (without the program name) onto ``lerobot-train`` args."""
    if not argv:
        raise ShimError("lerobot: missing command (only `train` is known)\n" + USAGE.format(presets=", ".join(available_presets())))
    if argv[0] in ("-h", "--help", "help"):
        raise ShimError(USAGE.format(presets=", ".join(available_presets())))
    command, *rest = argv
    if command != "train":
        commands = ", ".join(lerobot_commands()) or "lerobot-train, lerobot-eval, ..."
        raise ShimError(
            f"lerobot: unknown command {command!r}. This shim only maps `lerobot train key=value ...` onto "
            f"`lerobot-train`. For anything else use LeRobot's own commands: {commands}."
        )
    if any(a in ("-h", "--help") for a in rest):
        raise ShimError(USAGE.format(presets=", ".join(available_presets())))
    return translate_train_args([a for a in rest if a != DRY_RUN_FLAG])


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        train_args = translate(argv)
    except ShimError as e:
        asked_for_help = bool(argv) and (argv[0] == "help" or "-h" in argv or "--help" in argv)
        print(e, file=sys.stdout if asked_for_help else sys.stderr)
        return 0 if asked_for_help else 2
    if DRY_RUN_FLAG in argv:
        print(shlex.join(["lerobot-train", *train_args]))
        return 0
    # Run lerobot-train in this process: its parser reads sys.argv, and its main() imports the
    # installed plugins (this one included) before parsing.
    from lerobot.scripts.lerobot_train import main as lerobot_train_main

    sys.argv = ["lerobot-train", *train_args]
    lerobot_train_main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
