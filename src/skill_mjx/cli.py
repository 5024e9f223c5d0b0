"""Command line: ``python -m skill_mjx {pretrain,transfer,sweep} ...``.

    pretrain --task NAME [--config FILE] [--resume [--run DIR]] [key=value ...]
    transfer --task FAMILY --method ours|scratch|taskid|noinference [--ckpt RUN] [--config FILE] [key=value ...]
    transfer ... --ckpt SWEEP [--points 0,1,2] | --ckpt RUN1,RUN2 | --method scratch --seeds 0,1,2
             (several runs or seeds: one vmapped transfer sweep, one compile)
    sweep    --exp FILE
    sweep    --resume SWEEP [total_env_steps=N time_limit_s=S ...]   (go on from its points' checkpoints)
    export   --run RUN|SWEEP --to DIR [--step N]   (networks + statistics, no replay: skill_mjx.export)

Bad input (unknown keys or tasks, wrong types or ranges, missing files, a
checkpoint that does not fit) ends in one line on stderr and exit status 2,
with nothing written.

`python -m skill_mjx pretrain` over several processes (hosts): set
SKILL_MJX_COORDINATOR, SKILL_MJX_NUM_PROCESSES and SKILL_MJX_PROCESS_ID (or
SKILL_MJX_DISTRIBUTED=1 under SLURM / Open MPI) and run one process per host
(`start_processes`, `skill_mjx.distributed`).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from skill_mjx.config import RESUME_MAY_CHANGE, ConfigError, check_resume_changes, from_dict, load, parse_overrides

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def _config_for(task: str | None, config_path: str | None, overrides: list[str], default_name: str | None = None):
    if config_path is None and (default_name or task):
        default = EXPERIMENTS / f"{default_name or task}.yaml"
        config_path = str(default) if default.is_file() else None
    cfg = load(config_path, overrides, base={"task": task} if task else {})
    if task and cfg.task != task:  # --task wins over a file naming another task
        cfg = cfg.replace(task=task)
    return cfg


def _latest_run(run_root: Path, task: str) -> Path:
    runs = sorted((p for p in run_root.glob(f"{task}-*") if (p / "config.yaml").is_file()), key=lambda p: p.stat().st_mtime)
    if not runs:
        raise ConfigError(f"RESUME=1: no run folder for task {task!r} under {run_root}")
    return runs[-1]


def start_processes(argv: list[str]) -> int | None:
    """`jax.distributed.initialize()` when the environment asks for a run over several processes
    (see `skill_mjx.distributed`); call it before anything uses JAX. None to go on; 2 after a
    one-line error (a bad value, or a command other than pretrain)."""
    from skill_mjx import distributed

    command = argv[0] if argv else None
    try:
        if command in ("transfer", "sweep") and distributed.requested():
            raise ConfigError(f"only pretrain runs over several processes; unset the SKILL_MJX_* variables for {command}")
        if command == "pretrain":
            distributed.initialize()
    except ConfigError as e:
        print(f"error: {single_line(e)}", file=sys.stderr)
        return 2
    return None


def cmd_pretrain(args) -> int:
    from skill_mjx import distributed, envs
    from skill_mjx.train import read_run_config, train, write_run_config

    if args.resume:
        run_dir = Path(args.run) if args.run else None
        if run_dir is None:
            cfg = _config_for(args.task, args.config, args.overrides)
            run_dir = _latest_run(Path(cfg.run_dir), envs.resolve(cfg.task))
        cfg = read_run_config(run_dir)
        changes = parse_overrides(args.overrides)
        check_resume_changes(changes)
        cfg = from_dict(changes, cfg)
        if distributed.is_writer():  # process 0 of a run over several processes
            write_run_config(run_dir, cfg)
        result = train(cfg, run_dir=run_dir, resume=True)
    else:
        cfg = _config_for(args.task, args.config, args.overrides)
        cfg = cfg.replace(task=envs.resolve(cfg.task))  # a family name means its pretraining task
        result = train(cfg)
    if distributed.is_writer():
        print(f"run folder: {result.run_dir}")
    return 0


def _int_list(text: str | None, what: str) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated integers, got {text!r}") from None


def transfer_targets(ckpt: str | None, points: list[int] | None) -> list[Path]:
    """The pretraining runs a transfer names ([] for none).

    ckpt: a run folder; a sweep folder (every point, or those in `points`); or run folders
    separated by commas."""
    from skill_mjx.transfer import is_sweep_dir, sweep_ckpts

    runs = [Path(c) for c in (ckpt or "").split(",") if c.strip()]
    for r in runs:
        if not r.is_dir():
            raise ConfigError(f"pretraining run folder not found: {r}")
    is_sweep = len(runs) == 1 and is_sweep_dir(runs[0])
    if points is not None and not is_sweep:
        raise ConfigError("--points selects points of a sweep folder given as --ckpt; "
                          + (f"{ckpt} is not one" if ckpt else "no --ckpt was given"))
    if not is_sweep:
        return runs
    runs = sweep_ckpts(runs[0])
    if points is None:
        return runs
    bad = [i for i in points if not 0 <= i < len(runs)]
    if bad:
        raise ConfigError(f"--points {bad} not in sweep {ckpt} (points 0..{len(runs) - 1})")
    return [runs[i] for i in points]


def cmd_transfer(args) -> int:
    from skill_mjx.transfer import check_method, run_transfer, run_transfer_sweep

    check_method(args.method, None)
    cfg = _config_for(None, args.config, args.overrides, default_name=f"transfer-{args.task}")
    seeds = _int_list(args.seeds, "--seeds") or []
    runs = transfer_targets(args.ckpt, _int_list(args.points, "--points"))
    if max(len(runs), len(seeds)) <= 1:  # one run
        (result, _) = run_transfer(cfg.replace(seed=seeds[0]) if seeds else cfg, args.task, args.method, args.ckpt)
        print(f"run folder: {result.run_dir}")
        return 0
    if len(runs) == 1:  # one pretraining run, several controller seeds
        runs = runs * len(seeds)
    run_dir, _, _ = run_transfer_sweep(cfg, args.task, args.method, runs or None, seeds or None)
    print(f"run folder: {run_dir}")
    return 0


def cmd_export(args) -> int:
    from skill_mjx.export import export_skills

    dest = export_skills(args.run, args.to, step=args.step)
    print(f"skills exported: {dest}")
    return 0


def cmd_sweep(args) -> int:
    from skill_mjx.sweep import resume_sweep, run_sweep

    if (args.exp is None) == (args.resume is None):
        raise ConfigError("sweep takes --exp FILE (a new sweep) or --resume SWEEP_DIR (go on with one), not both")
    if args.overrides and args.exp:
        raise ConfigError("key=value settings go with --resume (e.g. total_env_steps=...); a new sweep's are in its file")
    if args.resume:
        run_dir, summary, _ = resume_sweep(args.resume, parse_overrides(args.overrides))
    else:
        run_dir, summary, _ = run_sweep(args.exp)
    print(f"run folder: {run_dir}")
    if summary[0].get("interrupted") or summary[0].get("time_limited"):  # stopped early: every point saved there
        print(f"go on with: python -m skill_mjx sweep --resume {run_dir}")
    return 0


_LINE_BREAKS = "\n\r\v\f\x1c\x1d\x1e\x85\u2028\u2029"  # what str.splitlines() splits at


def single_line(error) -> str:
    """An error's text on one line: line-break characters from user input (an argument, a file name)
    shown as escapes, so the CLI's error is always the one line it promises."""
    return "".join(repr(c)[1:-1] if c in _LINE_BREAKS else c for c in str(error))


class _Parser(argparse.ArgumentParser):
    """Bad arguments (e.g. an override that starts with '-') end in the CLI's one error line, not
    argparse's usage text and SystemExit."""

    def error(self, message):
        raise ConfigError(message)


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="skill_mjx", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pretrain", help="learn the skill embedding on a task or family")
    p.add_argument("--task", default=None, help="task or family name (default: the config's)")
    p.add_argument("--config", default=None, help="experiment file (.yaml/.toml); default experiments/<task>.yaml")
    p.add_argument("--resume", action="store_true", help="continue the newest run of this task (or --run DIR)")
    p.add_argument("--run", default=None, help="run folder to resume")
    p.add_argument("overrides", nargs="*", help="key=value overrides")
    p.set_defaults(func=cmd_pretrain)
    t = sub.add_parser("transfer", help="learn a controller over frozen skills on a family's transfer task")
    t.add_argument("--task", required=True, help="family name (pointmass, springwall, lwall, railpush)")
    t.add_argument("--method", default="ours", help="ours | scratch | taskid | noinference")
    t.add_argument("--ckpt", default=None, help="pretraining run folder; a sweep folder or RUN1,RUN2,...: one transfer per run, vmapped")
    t.add_argument("--points", default=None, help="with a sweep folder as --ckpt: the points to transfer, e.g. 0,1,2")
    t.add_argument("--seeds", default=None, help="controller seeds, e.g. 0,1,2 (several: one vmapped transfer sweep)")
    t.add_argument("--config", default=None, help="experiment file; default experiments/transfer-<family>.yaml")
    t.add_argument("overrides", nargs="*", help="key=value overrides")
    t.set_defaults(func=cmd_transfer)
    e = sub.add_parser("export", help="write a pretraining run's networks without its replay (a small folder for transfer)")
    e.add_argument("--run", required=True, help="pretraining run folder, or a sweep folder (every point)")
    e.add_argument("--to", required=True, help="new folder to write")
    e.add_argument("--step", type=int, default=None, help="checkpoint step (default: the newest valid one)")
    e.set_defaults(func=cmd_export)
    s = sub.add_parser("sweep", help="a grid over traced settings as one vmapped program")
    s.add_argument("--exp", default=None, help="sweep file (.yaml/.toml)")
    s.add_argument("--resume", default=None, help="a sweep folder to go on with, from its points' newest common checkpoint")
    s.add_argument("overrides", nargs="*", help=f"with --resume: key=value of {', '.join(sorted(RESUME_MAY_CHANGE))}")
    s.set_defaults(func=cmd_sweep)
    try:
        args = parser.parse_args(argv)
    except ConfigError as e:
        print(f"error: {single_line(e)}", file=sys.stderr)
        return 2
    from skill_mjx import envs

    if (rc := envs.import_task_modules_or_report()) is not None:  # SKILL_MJX_TASK_MODULES: tasks of one's own
        return rc
    from skill_mjx.checkpoint import CheckpointError, CheckpointWarning
    from skill_mjx.envs import TaskOptionError, UnknownTaskError
    from skill_mjx.envs.scene import UnsafeSceneError

    with warnings.catch_warnings():
        show = warnings.showwarning

        def one_line(message, category, *rest, **kw):  # "warning: checkpoint 120 is corrupt (...); falling back to 100"
            if issubclass(category, CheckpointWarning):
                print(f"warning: {single_line(message)}", file=sys.stderr, flush=True)
            else:
                show(message, category, *rest, **kw)

        warnings.showwarning = one_line
        warnings.simplefilter("always", CheckpointWarning)  # one line per skipped checkpoint, every time
        try:
            return args.func(args)
        except (ConfigError, UnknownTaskError, TaskOptionError, CheckpointError, UnsafeSceneError, OSError) as e:  # OSError: e.g. a full disk
            print(f"error: {single_line(e)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:  # Ctrl-C outside the training loop (the loop itself saves and exits 0)
            print(f"interrupted: {args.command} stopped outside its training loop; "
                  "checkpoints already in the run folder are intact", file=sys.stderr)
            return 130


if __name__ == "__main__":
    sys.exit(main())
