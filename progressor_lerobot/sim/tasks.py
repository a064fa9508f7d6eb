"""The four Meta-World stand-ins for the paper's UR5 tasks, and how their failed variants are scripted.

Every failed demonstration is the task's own scripted expert with one change, so that correct and
failed demonstrations move alike until the point where the failure happens:

- ``target_offset``: the expert sees the object (drawer handle, block) shifted by a few cm, so it
  reaches for the wrong place and misses (drawer-open, drawer-close, pick-place);
- ``halt_at_progress``: the expert holds still once the object has covered this fraction of its
  initial distance to the goal (push-block: stops halfway);
- ``halt_after_grasp``: the expert holds still, gripper closed, once it has closed the gripper for a
  few steps (pick-place: lowers, grasps next to the object and stays there).
"""

from __future__ import annotations

from dataclasses import dataclass

import metaworld.policies as mw_policies


@dataclass(frozen=True)
class FailureSpec:
    """How the failed variant of a task's expert is scripted (see the module docstring)."""

    description: str
    # Candidate directions (unit-ish xyz vectors, world frame) of the shift the expert sees; one is
    # picked per episode, its length drawn from ``offset_range`` (metres).
    target_offset_dirs: tuple[tuple[float, float, float], ...] = ()
    offset_range: tuple[float, float] = (0.04, 0.06)
    halt_at_progress: float | None = None
    halt_after_grasp: bool = False


@dataclass(frozen=True)
class SimTask:
    """One simulated task: Meta-World env, its scripted expert, the task text, the failure mode."""

    name: str
    env_name: str
    expert_class: str  # class name in ``metaworld.policies``
    description: str  # LeRobot ``task`` string
    failure: FailureSpec | None  # None: a corpus-only task, recorded with correct demonstrations only

    def make_expert(self) -> mw_policies.Policy:
        return getattr(mw_policies, self.expert_class)()


TASKS: dict[str, SimTask] = {
    t.name: t
    for t in (
        SimTask(
            name="drawer-open",
            env_name="drawer-open-v3",
            expert_class="SawyerDrawerOpenV3Policy",
            description="open the drawer",
            failure=FailureSpec(
                description="approaches the drawer but misses the handle by a few cm",
                # Short of the handle (towards the robot): the hand drops in front of it and the
                # pull catches nothing. Sideways misses were tried and often hook the handle anyway.
                target_offset_dirs=((0.0, -1.0, 0.0),),
                offset_range=(0.04, 0.06),
            ),
        ),
        SimTask(
            name="drawer-close",
            env_name="drawer-close-v3",
            expert_class="SawyerDrawerCloseV3Policy",
            description="close the drawer",
            failure=FailureSpec(
                description="misses the drawer by a few cm, failing to close it",
                # Measured from the handle's centre, so 14-17 cm puts the hand a few cm beside the
                # drawer front: the push goes past it.
                target_offset_dirs=((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
                offset_range=(0.14, 0.17),
            ),
        ),
        SimTask(
            name="push-block",
            env_name="push-v3",
            expert_class="SawyerPushV3Policy",
            description="push the block to the target",
            failure=FailureSpec(
                description="moves the block halfway toward the target, then stops",
                halt_at_progress=0.5,
            ),
        ),
        SimTask(
            name="pick-place",
            env_name="pick-place-v3",
            expert_class="SawyerPickPlaceV3Policy",
            description="pick up the cup and place it in the box",
            failure=FailureSpec(
                description="lowers to pick up the object but misses it by a few cm and stays there",
                # Along the fingers' closing axis: the fingers close beside the object (offsets
                # along y nudged it more often).
                target_offset_dirs=((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
                offset_range=(0.05, 0.07),
                halt_after_grasp=True,
            ),
        ),
    )
}


# Meta-World tasks other than the four, recorded with their experts (correct demonstrations only) as a
# pretraining corpus that shares no task with the evaluated datasets: the benchmark's
# ``--corpus other-tasks``, the analogue of pretraining on human video and transferring zero-shot.
CORPUS_TASKS: dict[str, SimTask] = {
    t.name: t
    for t in (
        SimTask("door-open", "door-open-v3", "SawyerDoorOpenV3Policy", "open the door", None),
        SimTask("window-open", "window-open-v3", "SawyerWindowOpenV3Policy", "open the window", None),
        SimTask("button-press", "button-press-topdown-v3", "SawyerButtonPressTopdownV3Policy",
                "press the button", None),
        SimTask("faucet-open", "faucet-open-v3", "SawyerFaucetOpenV3Policy", "turn the faucet on", None),
    )
}


def get_task(name: str) -> SimTask:
    """The task called ``name`` (a stand-in or a corpus-only task); an unknown name lists the valid ones."""
    task = TASKS.get(name) or CORPUS_TASKS.get(name)
    if task is None:
        raise ValueError(f"unknown sim task {name!r}; expected one of {sorted(TASKS)} "
                         f"(or, for correct-only corpora, {sorted(CORPUS_TASKS)})")
    return task
