"""Task registry: names map to constructors; families name a set of tasks.

``make(name)`` builds a registered task (one env object whose ``reset`` draws
the task id uniformly among the task's ``num_tasks`` members). Families group
a pretraining task and a transfer task under one name (``pointmass``,
``springwall``, ``lwall``, ``railpush``); ``resolve(name)`` maps a family to
its pretraining task so ``TASK=<family>`` and ``TASK=<task>`` both work.
A task may take options (keyword arguments of its constructor, named when it
is registered): the arm tasks take ``place_scale``, the tanh length scale of
their pretraining rewards' place term, and ``grasp_bonus``, the weight of a grasp
term in them (the config keys of those names).

Tasks of one's own (docs/adding-a-task.md) reach the command lines through
``SKILL_MJX_TASK_MODULES``: Python files or module names (``os.pathsep``-separated)
that each entry point imports (`import_task_modules`) before it resolves a
task, so the module's ``register`` calls run in every process that needs them.
``resolve`` imports them too when it meets a name not registered, so every
lookup (``make``, ``train(Config(task=...))``, ``skill_mjx.load``) takes a task
of one's own from the variable; the entry points' early import is for their
one-line error before anything is written.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Callable

from skill_mjx.envs import scene as _scene  # noqa: F401  (first, quiet mjx import)
from skill_mjx.envs.base import Env, State
from skill_mjx.envs.wrappers import VmapEnv, wrap

_REGISTRY: dict[str, Callable[..., Env]] = {}
_OPTIONS: dict[str, tuple[str, ...]] = {}  # task -> the keyword options its constructor takes
# family -> (pretraining task, transfer task or None)
FAMILIES: dict[str, tuple[str, str | None]] = {}


def register(name: str, ctor: Callable[..., Env], options: tuple[str, ...] = ()) -> None:
    """Register `ctor` under `name`; `options`: keyword arguments `ctor` takes (see `make`)."""
    if name in _REGISTRY or name in FAMILIES:
        raise ValueError(f"task name {name!r} is already registered")
    _REGISTRY[name] = ctor
    _OPTIONS[name] = tuple(options)


def register_family(name: str, pretrain: str, transfer: str | None) -> None:
    if name in _REGISTRY or name in FAMILIES:
        raise ValueError(f"family name {name!r} clashes with a registered name")
    FAMILIES[name] = (pretrain, transfer)


def names() -> list[str]:
    return sorted(_REGISTRY)


class UnknownTaskError(ValueError):
    pass


class TaskOptionError(ValueError):
    """A task option (e.g. place_scale) given to a task that does not take it."""


class TaskModuleError(ValueError):
    """A module of SKILL_MJX_TASK_MODULES that is missing or fails to import."""


TASK_MODULES_VAR = "SKILL_MJX_TASK_MODULES"


def import_task_modules(spec: str | None = None) -> list[str]:
    """Import the task modules of `spec` (default: the SKILL_MJX_TASK_MODULES variable): ``os.pathsep``-
    separated paths of Python files (imported under their file name, so a later ``import`` of the
    same name is the same module) or dotted module names. Each is imported once per process.
    Returns the entries imported; raises `TaskModuleError` naming the entry and the cause."""
    spec = os.environ.get(TASK_MODULES_VAR, "") if spec is None else spec
    entries = [e.strip() for e in spec.split(os.pathsep) if e.strip()]
    for entry in entries:
        try:
            if entry.endswith(".py") or os.sep in entry:
                _import_file(entry)
            else:
                importlib.import_module(entry)
        except TaskModuleError:
            raise
        except Exception as e:  # the module's own error, on one line
            cause = str(e).strip().splitlines()[0] if str(e).strip() else ""
            raise TaskModuleError(f"{TASK_MODULES_VAR}: importing {entry} failed: {type(e).__name__}"
                                  + (f": {cause}" if cause else "")) from e
    return entries


def _import_file(entry: str) -> None:
    """Import the Python file `entry` as the module of its file name, unless it already is that module."""
    path = Path(entry).expanduser().resolve()
    if not path.is_file():
        raise TaskModuleError(f"{TASK_MODULES_VAR}: no such file: {entry}")
    loaded = sys.modules.get(path.stem)
    if loaded is not None:
        if Path(getattr(loaded, "__file__", "") or "").resolve() != path:
            raise TaskModuleError(f"{TASK_MODULES_VAR}: {entry} would replace the module {path.stem!r} already "
                                  f"imported from {getattr(loaded, '__file__', None) or 'built-in'}; rename the file")
        return
    module_spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[path.stem] = module
    try:
        module_spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[path.stem]
        raise


def import_task_modules_or_report() -> int | None:
    """`import_task_modules` for an entry point: None when done, 2 after its one error line on stderr."""
    try:
        import_task_modules()
    except TaskModuleError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return None


def resolve(name: str, stage: str = "pretrain") -> str:
    """Map a task or family name to a registered task name, or fail naming the closest.

    A name not registered while SKILL_MJX_TASK_MODULES is set: its modules are imported first (each
    once per process; `TaskModuleError` names an entry that is missing or fails), then looked up again."""
    if name not in FAMILIES and name not in _REGISTRY and os.environ.get(TASK_MODULES_VAR):
        import_task_modules()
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
    own = "" if os.environ.get(TASK_MODULES_VAR) else f" (a task of your own: {TASK_MODULES_VAR}=path/to/module.py)"
    raise UnknownTaskError(f"unknown task {name!r}{hint}; known: {', '.join(known)}{own}")


_CACHE: dict[tuple, Env] = {}


def make(name: str, stage: str = "pretrain", place_scale: float = 0.0, grasp_bonus: float = 0.0) -> Env:
    """Build (once per process and options: one MJX model per task) the task `name`.

    place_scale > 0: the arm tasks' pretraining place term at that tanh length scale (m);
    0 = the task's own. grasp_bonus > 0: the arm tasks' pretraining rewards gain that much a step
    while two fingers touch the block (arm_tasks); 0 = no grasp term. A task without the option
    fails naming it."""
    task = resolve(name, stage)
    options = {k: v for k, v in (("place_scale", place_scale), ("grasp_bonus", grasp_bonus)) if v}
    for option in options:
        if option not in _OPTIONS[task]:
            raise TaskOptionError(f"task {task!r} takes no {option} (it applies to: "
                                  f"{', '.join(n for n in names() if option in _OPTIONS[n])})")
    key = (task, *sorted(options.items()))
    if key not in _CACHE:
        _CACHE[key] = _REGISTRY[task](**options)
    return _CACHE[key]


def for_config(cfg, stage: str = "pretrain") -> Env:
    """`make` of a config's task with the config's task options (``place_scale``, ``grasp_bonus``)."""
    return make(cfg.task, stage, place_scale=cfg.place_scale, grasp_bonus=cfg.grasp_bonus)


def _register_builtin() -> None:
    from skill_mjx.envs import arm, pointmass

    for task_name, spec in pointmass.TASKS.items():
        register(task_name, lambda spec=spec: pointmass.PointMass(spec))
    register("pointmass-sequence", pointmass.PointMassSequence)
    register_family("pointmass", "pointmass-leftright", "pointmass-sequence")
    for task_name, spec in arm.TASKS.items():
        register(task_name, lambda spec=spec, **kw: arm.ArmEnv(spec, **kw), options=("place_scale", "grasp_bonus"))
    for family in arm.FAMILY_NAMES:
        register_family(family, f"{family}-pretrain", f"{family}-transfer")


_register_builtin()

__all__ = ["Env", "State", "UnknownTaskError", "TaskOptionError", "TaskModuleError", "import_task_modules", "import_task_modules_or_report", "VmapEnv", "wrap", "make", "for_config", "resolve", "register", "register_family", "names", "FAMILIES"]
