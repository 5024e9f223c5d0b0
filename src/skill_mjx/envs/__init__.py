"""Task registry: names map to constructors; families name a set of tasks.

``make(name)`` builds a registered task (one env object whose ``reset`` draws
the task id uniformly among the task's ``num_tasks`` members). Families group
a pretraining task and a transfer task under one name (``pointmass``,
``springwall``, ``lwall``, ``railpush``); ``resolve(name)`` maps a family to
its pretraining task so ``TASK=<family>`` and ``TASK=<task>`` both work.
"""

from __future__ import annotations

import difflib
from typing import Callable

from skill_mjx.envs import scene as _scene  # noqa: F401  (first, quiet mjx import)
from skill_mjx.envs.base import Env, State
from skill_mjx.envs.wrappers import VmapEnv, wrap

_REGISTRY: dict[str, Callable[[], Env]] = {}
# family -> (pretraining task, transfer task or None)
FAMILIES: dict[str, tuple[str, str | None]] = {}


def register(name: str, ctor: Callable[[], Env]) -> None:
    if name in _REGISTRY or name in FAMILIES:
        raise ValueError(f"task name {name!r} is already registered")
    _REGISTRY[name] = ctor


def register_family(name: str, pretrain: str, transfer: str | None) -> None:
    if name in _REGISTRY or name in FAMILIES:
        raise ValueError(f"family name {name!r} clashes with a registered name")
    FAMILIES[name] = (pretrain, transfer)


def names() -> list[str]:
    return sorted(_REGISTRY)


class UnknownTaskError(ValueError):
    pass


def resolve(name: str, stage: str = "pretrain") -> str:
    """Map a task or family name to a registered task name, or fail naming the closest."""
    if name in FAMILIES:
        pretrain, transfer = FAMILIES[name]
        task = pretrain if stage == "pretrain" else transfer
        if task is None:
            raise UnknownTaskError(f"family {name!r} has no {stage} task")
        return task
    if name in _REGISTRY:
        return name
    known = names() + sorted(FAMILIES)
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise UnknownTaskError(f"unknown task {name!r}{hint}; known: {', '.join(known)}")


_CACHE: dict[str, Env] = {}


def make(name: str, stage: str = "pretrain") -> Env:
    """Build (once per process: one MJX model per task) the task `name`."""
    task = resolve(name, stage)
    if task not in _CACHE:
        _CACHE[task] = _REGISTRY[task]()
    return _CACHE[task]


def _register_builtin() -> None:
    from skill_mjx.envs import arm, pointmass

    for task_name, spec in pointmass.TASKS.items():
        register(task_name, lambda spec=spec: pointmass.PointMass(spec))
    register("pointmass-sequence", pointmass.PointMassSequence)
    register_family("pointmass", "pointmass-leftright", "pointmass-sequence")
    for task_name, spec in arm.TASKS.items():
        register(task_name, lambda spec=spec: arm.ArmEnv(spec))
    for family in arm.FAMILY_NAMES:
        register_family(family, f"{family}-pretrain", f"{family}-transfer")


_register_builtin()

__all__ = ["Env", "State", "UnknownTaskError", "VmapEnv", "wrap", "make", "resolve", "register", "register_family", "names", "FAMILIES"]
