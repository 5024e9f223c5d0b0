"""Skills exports: a pretraining run's networks without its replay buffer or optimiser state.

A run folder's checkpoints hold the whole training state, the replay buffer included (tens of
MB a run on the arm); a transfer needs only the trained networks and the observation
statistics. ``python -m skill_mjx export --run RUN --to DIR`` (``make export RUN=... TO=...``)
writes them as a folder that every reader of a pretraining run accepts in its place
(``make transfer CKPT=DIR``, `skill_mjx.load`, a transfer sweep's checkpoints):

    DIR/config.yaml        the run's config (``devices: 1``: the networks do not depend on it)
    DIR/skills.json        what this is: format, source run, checkpoint step, the run's devices
    DIR/checkpoints/<step> {"params": all four networks, "norm": observation statistics}, in the
                           checkpoint format (checksums, signature: `skill_mjx.checkpoint`)
    DIR/*.jsonl, point.json  the run's small logs, copied when present

A sweep folder is exported point by point to ``DIR/points/<i>``, so ``CKPT=DIR`` transfers
every point as one vmapped program, as for the sweep itself. The export is built in a hidden
folder beside DIR and renamed into place when complete; an existing DIR is never touched.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

import jax

from skill_mjx import checkpoint
from skill_mjx.config import ConfigError

SKILLS_FILE = "skills.json"
FORMAT = 1
_LOGS = ("metrics.jsonl", "eval.jsonl", "point.json", "transfer.json")  # a run's small logs (transfer.json: transfer runs)


def is_export(path) -> bool:
    """Whether `path` is a skills export (it holds ``skills.json``)."""
    return (Path(path) / SKILLS_FILE).is_file()


def restore_params(run_dir, step: int | None = None, env=None):
    """(learner, params, norm, config, env) of a pretraining run folder or a skills export.

    The one reader of trained networks for transfer and `skill_mjx.load`: a run folder goes
    through `train.restore_run`, an export restores only its params and statistics into the
    shapes a learner of its config would build.
    """
    from skill_mjx import envs
    from skill_mjx.learner import hparams_from
    from skill_mjx.train import build_learner, read_run_config, restore_run

    if not is_export(run_dir):
        learner, state, cfg, env, _ = restore_run(run_dir, step=step, env=env, donate=False)
        return learner, state.params, state.norm, cfg, env
    info = _read_info(Path(run_dir))
    cfg = read_run_config(run_dir)
    env = envs.for_config(cfg) if env is None else env
    _, learner = build_learner(cfg, env, donate=False)
    full = jax.eval_shape(lambda: learner.init(jax.random.PRNGKey(0), hparams_from(cfg)))
    tree, _ = checkpoint.restore(run_dir, {"params": full.params, "norm": full.norm}, cfg,
                                 step=step if step is not None else info["step"])
    return learner, tree["params"], tree["norm"], cfg, env


def copy_logs(src, dest, prefix: str = "") -> None:
    """Copy a run's small logs (those of metrics.jsonl, eval.jsonl, point.json, transfer.json that
    exist in `src`) to `dest` as ``<prefix><name>``."""
    src, dest = Path(src), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in _LOGS:
        if (src / name).is_file():
            shutil.copy(src / name, dest / f"{prefix}{name}")


def _read_info(path: Path) -> dict:
    try:
        info = json.loads((path / SKILLS_FILE).read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path / SKILLS_FILE} is unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(info, dict) or info.get("format") != FORMAT or not isinstance(info.get("step"), int):
        raise ConfigError(f"{path / SKILLS_FILE} is not a skills export of format {FORMAT} with a step")
    return info


def _export_run(run_dir: Path, dest: Path, step: int | None) -> None:
    from skill_mjx.train import restore_run, write_run_config

    if is_export(run_dir):
        raise ConfigError(f"{run_dir} is already a skills export")
    if (run_dir / "transfer.json").is_file():
        raise ConfigError(f"{run_dir} is a transfer run; export the pretraining run it names")
    if step is None and not checkpoint.list_checkpoints(run_dir):
        raise checkpoint.CheckpointError(f"run {run_dir} has no valid checkpoint to export")
    # step None: the newest valid checkpoint (each newer broken one is warned about), read once
    _, state, cfg, _, step = restore_run(run_dir, step=step, donate=False)
    params, norm = state.params, state.norm
    one = cfg.replace(devices=1)
    dest.mkdir(parents=True)
    write_run_config(dest, one)
    checkpoint.save(dest, int(step), {"params": params, "norm": norm}, one, keep=1)
    copy_logs(run_dir, dest)
    info = {"format": FORMAT, "source": str(run_dir), "step": int(step), "devices": cfg.devices}
    (dest / SKILLS_FILE).write_text(json.dumps(info, indent=1))


def export_skills(run_dir, dest, step: int | None = None) -> Path:
    """Export a pretraining run folder (or every point of a sweep folder) to `dest`; returns `dest`.

    Raises ConfigError when `dest` exists or `run_dir` is neither a run nor a sweep folder, and
    the checkpoint errors when a run has no valid checkpoint; nothing is left at `dest` then.
    """
    from skill_mjx.transfer import is_sweep_dir, sweep_ckpts

    run_dir, dest = Path(run_dir), Path(dest)
    if dest.exists():
        raise ConfigError(f"{dest} exists; export to a new folder")
    if not run_dir.is_dir():
        raise ConfigError(f"run folder {run_dir} does not exist")
    is_sweep = is_sweep_dir(run_dir)
    if not is_sweep and not (run_dir / "config.yaml").is_file():
        raise ConfigError(f"{run_dir} is neither a run folder (config.yaml) nor a sweep folder (points/<i>)")
    if is_sweep and step is not None:
        raise ConfigError("--step picks a checkpoint of one run; a sweep's points are exported at their newest")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".{dest.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        if is_sweep:
            for i, point in enumerate(sweep_ckpts(run_dir)):
                _export_run(point, tmp / "points" / str(i), None)
            if (run_dir / "points.json").is_file():
                shutil.copy(run_dir / "points.json", tmp / "points.json")
        else:
            _export_run(run_dir, tmp, step)
        os.rename(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest
