"""The task table: for each task udit can make demonstrations for, its scripted expert, its step
budget and its success check. ``udit collect``, ``udit eval``, the rollout callback and ``--help``
all read it, so a new task is one entry here (and an expert in :mod:`udit.sim.experts`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from udit.errors import UditError
from udit.sim.experts import DoorExpert, Expert, LiftExpert, NutAssemblySquareExpert, PickPlaceCanExpert, StackExpert


def robosuite_success(env: Any) -> bool:
    """robosuite's own success predicate of the task in its current state.

    ``_check_success`` is private by name, but it is the one predicate every robosuite task defines
    and robomimic scores with; this is the only place udit calls it.
    """
    return bool(env._check_success())


@dataclass(frozen=True)
class Task:
    name: str
    expert: type[Expert]
    # Control steps an episode may take: robomimic's 400 for Lift, Can and Square (so rollouts are
    # judged like published numbers), and the same for the others, where the experts need 90-130.
    max_steps: int = 400
    success: Callable[[Any], bool] = robosuite_success
    # The object a ``distractors=N:similar`` condition copies the look of (udit.sim.perturb); None
    # where no distractor can stand clear of the task (Door's narrow table is the door's).
    look_like: str | None = None


TASKS: dict[str, Task] = {t.name: t for t in (
    Task("Lift", LiftExpert, look_like="cube"),
    Task("PickPlaceCan", PickPlaceCanExpert, look_like="Can"),
    Task("NutAssemblySquare", NutAssemblySquareExpert, look_like="SquareNut"),
    Task("Stack", StackExpert, look_like="cubeA"),
    Task("Door", DoorExpert),
)}
TaskName = Literal["Lift", "PickPlaceCan", "NutAssemblySquare", "Stack", "Door"]
assert set(TaskName.__args__) == set(TASKS), "TaskName must list the task table"


def get_task(name: str) -> Task:
    """The table entry of ``name``, or a one-line error listing the tasks."""
    if name not in TASKS:
        raise UditError(f"unknown task {name!r}; udit has experts and settings for: {', '.join(TASKS)}")
    return TASKS[name]


def step_budget(env_name: str, max_steps: int | None) -> int:
    """``max_steps`` if given, else the task's budget (a task outside the table needs it given)."""
    if max_steps is not None:
        if max_steps < 1:
            raise UditError(f"--max_steps={max_steps}: must be at least 1")
        return max_steps
    if env_name not in TASKS:
        raise UditError(f"task {env_name!r} has no step budget in udit's task table ({', '.join(TASKS)}): "
                        "pass --max_steps")
    return TASKS[env_name].max_steps


def success_check(env_name: str) -> Callable[[Any], bool]:
    """The task's success check; robosuite's own for a task outside the table."""
    return TASKS[env_name].success if env_name in TASKS else robosuite_success


def has_room_for_distractors(env_name: str) -> bool:
    return env_name not in TASKS or TASKS[env_name].look_like is not None


def look_alike(env: Any, env_name: str) -> Any:
    """The robosuite object of env's task whose look similar distractors copy: the table's
    ``look_like``, or the first object of a task outside the table."""
    objects = env.model.mujoco_objects
    named = [o for o in objects if env_name in TASKS and o.name == TASKS[env_name].look_like]
    if not (named or objects):
        raise UditError(f"{env_name} has no object for distractors to look like")
    return (named or objects)[0]
