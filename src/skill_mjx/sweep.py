"""Sweeps over the traced settings as ONE vmapped program on one device.

A sweep file is data (YAML/TOML)::

    base: pointmass-4goal.yaml      # optional: an experiment file, relative to this file
    total_env_steps: 20000          # any config keys, applied to every point
    grid:                           # axes: only traced settings (and the seed)
      alpha2: [0.0, 0.01]
      seed: [0, 1, 2]

The grid's Cartesian product is stacked into one batch of `TrainState`s and
trained with ``jax.jit(jax.vmap(learner.step))``: one compile, every point in
lock-step. Each point gets ``points/<i>/metrics.jsonl`` and ``eval.jsonl``;
``points.json`` lists the points and their final evaluation.

`run_points` is the loop itself, for any list of points: each point's env is
built inside the vmapped trace from that point's slice of an ``extras``
pytree, so points may also differ in arrays their env closes over (a transfer
sweep's frozen skills, `skill_mjx.transfer.run_transfer_sweep`).
"""

from __future__ import annotations

import functools
import itertools
import json
import signal
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

from skill_mjx import checkpoint, envs, tblog
from skill_mjx.config import ConfigError, check_resume_changes, from_dict, read_file
from skill_mjx.cpuhang import cpu_hang_arm, cpu_hang_warning
from skill_mjx.evaluation import make_evaluator
from skill_mjx.learner import hparams_from, make_train_step
from skill_mjx.metrics import MetricsWriter, to_python
from skill_mjx.train import StopFlag, chunk_record, make_run_dir, out_of_time, write_run_config

TRACED = ("alpha1", "alpha2", "alpha3", "lr_policy", "lr_q", "lr_inference", "lr_embedding", "lr_embedding_switch", "tau", "seed")


def load_sweep(path: str | Path, grid: dict | None = None):
    """-> (base Config, list of grid points as dicts). Raises ConfigError on bad input.

    grid: axes (key -> list of values) that replace the file's axes of the same key or add new ones."""
    path = Path(path)
    data = read_file(path)
    if not isinstance(data, dict):
        raise ConfigError(f"sweep file {path} must be a mapping")
    data = dict(data)
    file_grid = data.pop("grid", None)
    base_file = data.pop("base", None)
    if not isinstance(file_grid, dict) or not file_grid:
        raise ConfigError(f"sweep file {path} needs a non-empty 'grid' mapping of axes to lists")
    values = read_file(path.parent / base_file) if base_file else {}
    cfg = from_dict({**values, **data})
    axes = {}
    for key, vals in {**file_grid, **(grid or {})}.items():
        if key not in TRACED:
            raise ConfigError(f"sweep axis {key!r} is not a traced setting; axes may be {', '.join(TRACED)}")
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"sweep axis {key!r} must be a non-empty list, got {vals!r}")
        axes[key] = vals
    points = [dict(zip(axes, combo)) for combo in itertools.product(*axes.values())]
    for p in points:
        from_dict(p, cfg)  # type and range checks of every point
    return cfg, points


def run_sweep(path: str | Path, write: bool = True, verbose: bool = True, run_dir: str | None = None,
              overrides: dict | None = None, grid: dict | None = None):
    """Train every grid point of the sweep file `path`; `run_dir` overrides the file's output root,
    `overrides` (key -> value) any other base setting, `grid` (key -> list) axes of the grid."""
    base, points = load_sweep(path, grid)
    if clash := sorted(set(overrides or {}) & set(points[0])):  # the grid would override them silently
        raise ConfigError(f"{', '.join(clash)}: an axis of this sweep's grid, so a plain setting of it would be "
                          "ignored; give it as a grid axis")
    if run_dir is not None:
        base = base.replace(run_dir=str(run_dir))
    if overrides:
        base = from_dict(overrides, base)
    if base.devices != 1:
        raise ConfigError(f"a sweep is one vmapped program on one device; remove devices={base.devices}")
    env = envs.for_config(base)
    configs = [from_dict(p, base) for p in points]
    points = [{k: getattr(c, k) for k in p} for p, c in zip(points, configs)]  # typed ("3e-5" in YAML is a string)
    name = base.run_name or f"sweep-{Path(path).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    return run_points(base, configs, points, lambda _: env, None, name, write=write, verbose=verbose)


def resume_sweep(run_dir: str | Path, changes: dict | None = None, verbose: bool = True):
    """Go on with the sweep in folder `run_dir` (written by `run_sweep`) from the newest checkpoint
    step all its points hold, with its own settings and points; `changes` may set only
    `config.RESUME_MAY_CHANGE` (e.g. a larger ``total_env_steps``; ``time_limit_s`` counts from this call).
    The points' logs keep what their checkpoint had seen and go on after it. Same return as `run_sweep`."""
    from skill_mjx.train import read_run_config

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file() or not (run_dir / "points").is_dir():
        raise ConfigError(f"{run_dir} is not a sweep folder (no config.yaml and points/ in it)")
    check_resume_changes(changes or {})
    base = from_dict(changes or {}, read_run_config(run_dir))
    n = sum(1 for d in (run_dir / "points").iterdir() if d.name.isdigit())
    points = []
    for i in range(n):
        f = run_dir / "points" / str(i) / "point.json"
        if not f.is_file():
            raise ConfigError(f"{run_dir}: point {i} has no point.json (not a folder `run_sweep` wrote)")
        points.append(json.loads(f.read_text()))
    configs = [from_dict(p, base) for p in points]
    env = envs.for_config(base)
    return run_points(base, configs, points, lambda _: env, None, run_dir.name, verbose=verbose, resume=run_dir)


def _resume_points(run_dir: Path, configs: list, target, fresh: Callable):
    """(states stacked over points, chunk) from the newest checkpoint step that every point of the
    sweep folder `run_dir` holds and restores into `target` (one point's state shapes). `fresh`:
    the sweep's init, stacked over points, for lean copies (`checkpoint.save_lean_copy`: their replay,
    envs and acting state are the init's; called once, only for one). Raises
    checkpoint.CheckpointError (no step restores for all) or IncompatibleCheckpointError."""
    dirs = [run_dir / "points" / str(i) for i in range(len(configs))]
    init = functools.cache(fresh)

    def restore_all(step):
        restored = [checkpoint.restore(d, target, c, step=step, fill=lambda i=i: jax.tree.map(lambda x: x[i], init()))
                    for i, (d, c) in enumerate(zip(dirs, configs))]
        states = jax.tree.map(lambda *xs: jnp.stack(xs), *[st for st, _ in restored])
        return states, int(restored[0][1]["extra"]["chunk"])

    return checkpoint.at_common_step(dirs, restore_all, f"{run_dir}: no checkpoint step that every point holds restores")


def _cut_logs(point_dir: Path, chunks: int, steps: int) -> None:
    """A resumed point's logs up to its checkpoint: `chunks` training records, evaluations at ≤ `steps`."""
    from skill_mjx.train import _cut_jsonl

    _cut_jsonl(point_dir / "metrics.jsonl", chunks)
    ev = point_dir / "eval.jsonl"
    rows = [json.loads(x) for x in ev.read_text().splitlines() if x.strip()] if ev.exists() else []
    _cut_jsonl(ev, sum(1 for r in rows if r.get("env_steps", 0) <= steps))


def points_evaluator(evaluate_one: Callable, sequential: bool = False) -> Callable:
    """jit(extras, params, norm, key) -> every point's evaluation, stacked over the points (leading axis):
    `evaluate_one(ex, params, norm, key)` vmapped over them, or with `sequential` one point at a time
    (`lax.map`: the same results in a program as wide as one point's; docs/reliability.md, the CPU hang)."""
    if sequential:
        return jax.jit(lambda ex, params, norm, key: jax.lax.map(lambda a: evaluate_one(*a, key), (ex, params, norm)))
    return jax.jit(jax.vmap(evaluate_one, in_axes=(0, 0, 0, None)))


def run_points(base, configs: list, points: list[dict], env_of: Callable, extras, name: str, write: bool = True,
               verbose: bool = True, point_files: list[dict] | None = None, resume: Path | None = None):
    """Train the points `configs` (differing only in traced settings and the seed) as one vmapped program.

    env_of(extra) -> the env of one point, where `extra` is that point's slice of `extras` (a pytree
    with a leading point axis, or None): the env is built inside the vmapped trace, so points may
    differ in arrays the env closes over (a transfer sweep's frozen skills) and still share one
    compile. point_files: per point, extra JSON files to write into its folder (name -> object).
    resume: the sweep folder to go on in (`resume_sweep`); `name` is then unused.
    Checkpoints: every point at every ``checkpoint_every`` env steps and at the end (full state, the
    newest two kept: a kill during a save leaves the step before in every point).
    Returns (run folder or None, per-point summaries, the final states stacked over points)."""
    pick = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    env0 = env_of(pick(extras, 0))  # static sizes, names and the per-chunk budget
    learner = make_train_step(base, env0)
    if warning := cpu_hang_warning(env0, base.num_envs * len(configs)):  # the points' envs are one program
        print(warning, file=sys.stderr, flush=True)
    learner_of = lambda ex: make_train_step(base, env_of(ex), donate=False, lift=False)  # noqa: E731  (traced per lane)
    hps = jax.tree.map(lambda *xs: jnp.stack(xs), *[hparams_from(c) for c in configs])
    keys = jnp.stack([jax.random.PRNGKey(c.seed) for c in configs])
    init_all = jax.vmap(lambda ex, k, hp: learner_of(ex).init(k, hp))
    step = jax.jit(jax.vmap(lambda ex, ts: learner_of(ex).step(ts)), donate_argnums=1)
    episode_length = base.episode_length or env0.episode_length

    def evaluate_one(ex, params, norm, key):
        return make_evaluator(learner.nets, env_of(ex), episode_length, base.eval_episodes, base.eval_samples)(params, norm, key)

    # The points' evaluations as one program: vmapped, or on the CPU, where an arm program of all the points'
    # evaluation envs (tasks x samples x episodes a point) would be wide enough to hang MJX, one point after another
    eval_envs = len(configs) * learner.nets.num_tasks * base.eval_episodes * base.eval_samples
    evaluate = points_evaluator(evaluate_one, sequential=cpu_hang_arm(env0, eval_envs) is not None)
    # env steps of the underlying task per chunk (a transfer macro step is z_period task steps)
    per_chunk = learner.env_steps_per_chunk * getattr(env0, "steps_per_action", 1)
    n_chunks = max(1, -(-base.total_env_steps // per_chunk))
    eval_period = max(1, base.eval_every // per_chunk) if base.eval_every else n_chunks
    ckpt_period = max(1, base.checkpoint_every // per_chunk) if base.checkpoint_every else n_chunks
    start = 0
    if resume is not None:
        # restored into the init's shapes (one point's); the init runs only for lean copies (their replay, envs)
        one = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), jax.eval_shape(init_all, extras, keys, hps))
        states, start = _resume_points(resume, configs, one, fresh=lambda: jax.jit(init_all)(extras, keys, hps))
        if start >= n_chunks:
            raise ConfigError(f"{resume} is trained to {start * per_chunk:,} env steps a point already, this budget's "
                              f"{n_chunks * per_chunk:,} (total_env_steps={base.total_env_steps:,}); raise total_env_steps")
        run_dir = resume
        write_run_config(run_dir, base.replace(run_name=run_dir.name))  # this call's settings (its budget)
    else:
        states = jax.jit(init_all)(extras, keys, hps)
        run_dir = make_run_dir(base.replace(run_name=name)) if write else None
    writers, point_dirs = [], []
    if write:
        for i, (p, c) in enumerate(zip(points, configs)):
            d = run_dir / "points" / str(i)
            if resume is None:
                d.mkdir(parents=True)
                (d / "point.json").write_text(json.dumps(p))
                for fname, obj in (point_files[i] if point_files else {}).items():
                    (d / fname).write_text(json.dumps(obj))
            else:
                _cut_logs(d, start, start * per_chunk)
            write_run_config(d, c)  # each point is a run folder of its own (transfer, plots); a resume's budget
            writers.append(tblog.with_tensorboard(MetricsWriter(d), MetricsWriter(d, "eval"), env0.task_names))
            point_dirs.append(d)
    if resume is not None and verbose:
        print(f"resuming {resume} at chunk {start} ({start * per_chunk:,} env steps a point)", flush=True)

    def save(done: int):
        for i, (d, c) in enumerate(zip(point_dirs, configs)):
            checkpoint.save(d, done * per_chunk, pick(states, i), c, extra={"chunk": done, "evals": -1}, keep=2)

    eval_key = jax.random.PRNGKey(10_000)
    finals = [None] * len(points)

    def run_eval(steps: int) -> None:
        ev = jax.device_get(evaluate(extras, states.params, states.norm, eval_key))
        for i in range(len(points)):
            finals[i] = to_python({"env_steps": steps, "success": ev["success"][i], "return": ev["return"][i]})
            if writers:
                writers[i][1].write(finals[i])

    t_loop = time.perf_counter()
    time_limited = stopped = False
    with StopFlag() as stop:  # SIGINT/SIGTERM: end the running chunk, save every point, return
        for c in range(start, n_chunks):
            t0 = time.perf_counter()
            states, m = step(extras, states)
            m = jax.device_get(m)
            dt = time.perf_counter() - t0
            steps = (c + 1) * per_chunk
            time_limited = out_of_time(base, t_loop) and c + 1 < n_chunks
            for i in range(len(points)):
                mi = {k: v[i] for k, v in m.items()}
                record = to_python({"env_steps": steps, "env_steps_per_s": per_chunk * len(points) / dt,
                                    **chunk_record(mi)})
                if writers:
                    writers[i][0].write(record)
            stopped = stop.signal is not None and c + 1 < n_chunks
            if (c + 1) % eval_period == 0 or c + 1 == n_chunks or (time_limited and not stopped):
                run_eval(steps)
            if verbose:
                print(f"[{100 * (c + 1) / n_chunks:5.1f}%] chunk {c + 1}/{n_chunks} | {len(points)} points | "
                      f"{per_chunk * len(points) / dt:,.0f} env steps/s (all points)", flush=True)
            if stopped or time_limited:
                break
            if write and (c + 1) % ckpt_period == 0 and c + 1 < n_chunks:
                save(c + 1)
        done = c + 1  # chunks trained: all, or up to the time limit or the signal
        if write:  # a final full-state checkpoint per point
            save(done)
    if stopped:
        if verbose:
            print(f"stopped by signal {stop.signal} after chunk {done} ({steps:,} env steps a point); checkpoints saved",
                  flush=True)
        if stop.signal == signal.SIGINT and (finals[0] is None or finals[0]["env_steps"] != steps):
            run_eval(steps)  # after the checkpoints, as a run's Ctrl-C stop (SIGTERM exits without it)
    elif time_limited and verbose:
        print(f"time limit of {base.time_limit_s:g} s reached after chunk {done} ({steps:,} env steps a point); "
              "final evaluation and checkpoints saved", flush=True)
    flags = {"interrupted": True} if stopped else {"time_limited": True} if time_limited else {}  # a signal's stop first
    # env_steps: trained; eval_env_steps where the newest evaluation is older (a SIGTERM stop)
    summary = [{"point": p, **(f or {}), "env_steps": steps,
                **({"eval_env_steps": f["env_steps"]} if f and f["env_steps"] != steps else {}), **flags}
               for p, f in zip(points, finals)]
    if write:
        (run_dir / "points.json").write_text(json.dumps(summary, indent=1))
    if verbose:
        for i, s in enumerate(summary):
            print(f"point {i}: {s['point']} -> success {s.get('success')}")
    return run_dir, summary, states
