"""Command line: ``python -m skill_mjx pretrain --task NAME [--config FILE] [key=value ...]``.

Bad input (unknown keys or tasks, wrong types or ranges, missing files)
ends in one line on stderr and exit status 2, with nothing written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skill_mjx.config import ConfigError, load
from skill_mjx.envs import UnknownTaskError  # noqa: F401  (re-exported for callers)

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def _config_for(task: str | None, config_path: str | None, overrides: list[str]):
    if config_path is None and task:
        default = EXPERIMENTS / f"{task}.yaml"
        config_path = str(default) if default.is_file() else None
    base = {"task": task} if task else {}
    cfg = load(config_path, overrides, base=base)
    if task and cfg.task != task:  # a file naming another task does not silently win over --task
        cfg = cfg.replace(task=task)
    return cfg


def cmd_pretrain(args) -> int:
    from skill_mjx import envs
    from skill_mjx.train import train

    cfg = _config_for(args.task, args.config, args.overrides)
    envs.resolve(cfg.task)  # fail on an unknown task before anything is built
    result = train(cfg)
    print(f"run folder: {result.run_dir}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="skill_mjx", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pretrain", help="learn the skill embedding on a task or family")
    p.add_argument("--task", default=None, help="task or family name (default: the config's)")
    p.add_argument("--config", default=None, help="experiment file (.yaml/.toml); default experiments/<task>.yaml")
    p.add_argument("overrides", nargs="*", help="key=value overrides")
    p.set_defaults(func=cmd_pretrain)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, UnknownTaskError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
