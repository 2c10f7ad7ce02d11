"""Environment kinds and task names, checked without building an environment.

Light at import (the task tables are imported on use), so the command line can name an unknown
task before any work starts.
"""

from __future__ import annotations

from ..exceptions import GeoPropError

ENV_KINDS = ("tabletop", "metaworld")


def check_task(env_kind: str, task: str) -> str:
    """The task's canonical name (MetaWorld without ``-v3``), or a GeoPropError naming the unknown
    environment kind or task and the known ones."""
    if env_kind not in ENV_KINDS:
        raise GeoPropError(f"unknown environment kind {env_kind!r}; choose one of {ENV_KINDS}")
    if env_kind == "tabletop":
        from .tasks import TASKS

        if task not in TASKS:
            raise GeoPropError(f"unknown tabletop task {task!r}; known tasks: {sorted(TASKS)}")
        return task
    from .metaworld_env import metaworld_task_names

    name = task.removesuffix("-v3")
    if name not in metaworld_task_names():
        raise GeoPropError(f"unknown MetaWorld task {task!r}; known tasks: {metaworld_task_names()}")
    return name


def env_kind_of(task: str) -> str:
    """The environment kind a task name belongs to: ``"tabletop"`` for the joint-space tabletop
    tasks, ``"metaworld"`` for MetaWorld's (with or without ``-v3``); a GeoPropError naming both
    task lists otherwise."""
    from .tasks import TASKS

    if task in TASKS:
        return "tabletop"
    from .metaworld_env import metaworld_task_names

    if task.removesuffix("-v3") in metaworld_task_names():
        return "metaworld"
    raise GeoPropError(
        f"unknown task {task!r}: neither a tabletop task {sorted(TASKS)} nor a MetaWorld task {metaworld_task_names()}"
    )
