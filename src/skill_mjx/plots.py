"""The paper's figures from run folders: ``python -m skill_mjx.plots --run DIR``.

    python -m skill_mjx.plots --run DIR [--run DIR2 ...] [--out DIR] [--samples N] [--seed S]

Per run (PNGs in ``DIR/plots/`` unless ``--out`` is given):

* ``curves.png`` (Fig. 4): training success and return per task over env
  steps (metrics.jsonl) and evaluation success per task (eval.jsonl);
* ``trajectories.png`` (Fig. 2 left/middle, Fig. 3 right, Fig. 5 bottom):
  for each task, N embeddings z ~ p(z|t) from the final checkpoint, one
  episode each with the mean action and z held; the point mass's (x, y)
  path with its task's goal discs, or the block's (x, y) path on arm tasks
  (where a printed line per task also says how near the block came to its
  goal: start, closest and final distance, how far it moved from its start,
  and how many rollouts lifted it);
* ``kl.png`` (Fig. 2 right): KL(p(z|t_1) || p(z|t_j)), j ≠ 1, over env steps
  from metrics.jsonl's ``embedding/kl``, and the final T×T matrix;
* ``inference_error.png`` (Fig. 5 top): |E q(z|a, s^H) − z| per step along
  the same trajectories, with segments built as in training.

Several runs (``--run A --run B`` or one folder holding runs) also give
``methods.png``: one curve per method (transfer.json's ``method``, else the
embedding and α2 of the config), mean and min–max band over the seeds.
A figure whose inputs are absent is skipped with a note; transfer runs get
their learning curves only.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from skill_mjx import checkpoint, envs  # noqa: E402
from skill_mjx.evaluation import rollout  # noqa: E402
from skill_mjx.losses import segments  # noqa: E402
from skill_mjx.metrics import read_jsonl  # noqa: E402
from skill_mjx.export import restore_params  # noqa: E402
from skill_mjx.envs.arm import ArmEnv  # noqa: E402
from skill_mjx.envs.arm_tasks import BLOCK, GOAL  # noqa: E402  (block and goal positions, x y z)
from skill_mjx.train import read_run_config  # noqa: E402

BLOCK_XY, BLOCK_Z = slice(BLOCK.start, BLOCK.start + 2), BLOCK.start + 2  # arm observation: the block's x, y and z
GOAL_XY = slice(GOAL.start, GOAL.start + 2)
LIFT_HEIGHT = 0.02  # m above the block's start height that counts as lifted (dots in Fig. 3)


def note(msg: str) -> None:
    print(f"plots: {msg}", flush=True)


# ------------------------------------------------------------------ run folders


def read_records(run_dir, name: str = "metrics") -> list[dict]:
    """The records of ``<name>.jsonl`` ([] when absent); a torn last line (live run) is dropped."""
    path = Path(run_dir) / f"{name}.jsonl"
    return read_jsonl(path, live=True) if path.is_file() else []


def transfer_info(run_dir) -> dict | None:
    """transfer.json of a transfer run, else None."""
    path = Path(run_dir) / "transfer.json"
    return json.loads(path.read_text()) if path.is_file() else None


def is_transfer_run(run_dir, cfg) -> bool:
    """A transfer run: has transfer.json, or trained on a family's transfer task."""
    return transfer_info(run_dir) is not None or cfg.task in {t for _, t in envs.FAMILIES.values() if t}


def method_label(run_dir) -> str:
    """Transfer method, else ``<embedding> α2=<alpha2>`` of a pretraining run."""
    if (info := transfer_info(run_dir)) is not None:
        return str(info.get("method", "?"))
    cfg = read_run_config(run_dir)
    return f"{cfg.embedding} α2={cfg.alpha2:g}"


def expand_runs(paths) -> list[Path]:
    """Run folders (with config.yaml) among `paths`, a folder of runs standing for its runs."""
    runs = []
    for p in map(Path, paths):
        subs = sorted(q for q in p.iterdir() if (q / "config.yaml").is_file()) if p.is_dir() else []
        runs += [p] if (p / "config.yaml").is_file() else subs
    return runs


# ------------------------------------------------------------------ data functions


def series(records: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(env steps [n], values [n, T]) of a per-task list metric; None (no episode) -> NaN."""
    rows = [r for r in records if key in r]
    steps = np.asarray([r["env_steps"] for r in rows], float)
    vals = np.asarray([[np.nan if v is None else v for v in np.atleast_1d(r[key])] for r in rows], float)
    return steps, vals.reshape(len(rows), -1) if rows else np.zeros((0, 0))


def kl_series(records: list[dict], ref: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(env steps [n], KL(p(z|t_ref) || p(z|t_j)) [n, T]) from ``embedding/kl``."""
    rows = [r for r in records if "embedding/kl" in r]
    steps = np.asarray([r["env_steps"] for r in rows], float)
    kl = np.asarray([r["embedding/kl"][ref] for r in rows], float)
    return steps, kl.reshape(len(rows), -1) if rows else np.zeros((0, 0))


def aggregate(curves: list[tuple[np.ndarray, np.ndarray]]):
    """Seeds of one method [(steps, values)] -> (steps, mean, min, max) over the seeds.

    The grid is the steps of the run that ends first; the others are interpolated
    onto it, skipping their NaNs (chunks without a finished episode).
    """
    steps = min((s for s, _ in curves), key=lambda s: s[-1])
    stack = np.asarray([np.interp(steps, s[np.isfinite(v)], v[np.isfinite(v)]) if np.isfinite(v).any()
                        else np.full(len(steps), np.nan) for s, v in curves])
    with warnings.catch_warnings():  # steps where every seed is NaN stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return steps, np.nanmean(stack, 0), np.nanmin(stack, 0), np.nanmax(stack, 0)


def load_run(run_dir):
    """Restore a pretraining run's (or a skills export's) final checkpoint: (nets, params, norm, config, env)."""
    learner, params, norm, cfg, env = restore_params(run_dir)
    return learner.nets, params, norm, cfg, env


def sample_rollouts(nets, params, norm, env, episode_length: int, samples: int, seed: int = 0) -> dict:
    """For each task, `samples` z ~ p(z|t), one mean-action episode each with z held.

    Returns numpy arrays: task [n], z [n, d], obs [n, L+1, obs], action [n, L, A],
    ret [n], success [n] with n = T·samples, task-major.
    """
    tasks = jnp.repeat(jnp.arange(nets.num_tasks), samples)
    out = jax.device_get(_rollouts(nets, env, int(episode_length), params, norm, tasks, jax.random.PRNGKey(seed)))
    return dict(zip(("task", "z", "obs", "action", "ret", "success"), map(np.asarray, out)))


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _rollouts(nets, env, episode_length, params, norm, tasks, key):
    k_z, k_roll = jax.random.split(key)
    z = jax.vmap(lambda k, t: nets.embed(params.embedding, t).sample(k))(jax.random.split(k_z, tasks.shape[0]), tasks)

    def act(obs):
        mean, _ = nets.policy.apply(params.policy, norm.normalize(obs), z)
        return jnp.tanh(mean)

    ret, succ, traj = rollout(env, lambda obs, k: act(obs), k_roll, tasks, episode_length)
    actions = jax.vmap(act, in_axes=1, out_axes=1)(traj[:, :-1])  # the rollout's deterministic actions
    return tasks, z, traj, actions, ret, succ


def _point_estimate(dist):
    """Mean of q(z|·): Gaussian mean, Bernoulli probabilities, else the mode."""
    if hasattr(dist, "logits"):
        return jax.nn.sigmoid(dist.logits)
    return dist.mean if hasattr(dist, "mean") else dist.mode()


def inference_error(nets, params, norm, obs, action, z) -> np.ndarray:
    """|E q(z|a_t, s^H_t) − z| averaged over z's dimensions: [n, L], one value per step.

    obs [n, L+1, obs], action [n, L, A], z [n, d]. Segments s^H_t = [s_{t-H}, …, s_t]
    are built by `losses.segments` exactly as in training (padded with s_0).
    """
    return np.asarray(_errors(nets, params, norm, jnp.asarray(obs), jnp.asarray(action), jnp.asarray(z)))


@functools.partial(jax.jit, static_argnums=0)
def _errors(nets, params, norm, obs, action, z):
    H, L = nets.history, action.shape[1]

    def one(obs, action, z):
        window = jnp.concatenate([jnp.zeros((H,) + obs.shape[1:]), norm.normalize(obs[:L])], 0)  # [H+L, obs]
        ep_step = jnp.concatenate([jnp.zeros(H, jnp.int32), jnp.arange(L, dtype=jnp.int32)])
        seg = segments(window, ep_step, H, L)  # [L, H+1, obs]
        guess = _point_estimate(nets.infer(params.inference, seg, action))  # [L, d]
        return jnp.mean(jnp.abs(guess - z[None]), -1)

    return jax.vmap(one)(obs, action, z)


def is_arm_obs(env, obs: np.ndarray) -> bool:
    return hasattr(env, "family_name") and obs.shape[-1] == ArmEnv.obs_size


def lifted_steps(obs: np.ndarray) -> np.ndarray:
    """[n, L+1]: the block ``LIFT_HEIGHT`` or more above its start height (arm observations)."""
    return obs[..., BLOCK_Z] > obs[:, :1, BLOCK_Z] + LIFT_HEIGHT


def block_goal_summary(obs: np.ndarray, task: np.ndarray, names) -> list[dict]:
    """Per task, how near the block came to its goal in the rollouts (arm observations).

    The distance is |block − goal| in m, as the tasks' ``goal_distance``; per task the medians
    over its rollouts of the distance at the start, the closest along the episode and at the
    end, and of how far the block got from where it started (``moved``, the largest distance
    from its start position); and how many rollouts lifted it (``LIFT_HEIGHT`` above its start
    at some step).
    """
    dist = np.linalg.norm(obs[..., BLOCK] - obs[..., GOAL], axis=-1)  # [n, L+1]
    moved = np.linalg.norm(obs[..., BLOCK] - obs[:, :1, BLOCK], axis=-1).max(-1)
    lifted = lifted_steps(obs).any(-1)
    rows = []
    for t in np.unique(task):
        m = task == t
        rows.append({"task": names[t] if names is not None else int(t), "rollouts": int(m.sum()),
                     "start": float(np.median(dist[m, 0])), "closest": float(np.median(dist[m].min(-1))),
                     "end": float(np.median(dist[m, -1])), "moved": float(np.median(moved[m])),
                     "lifted": int(lifted[m].sum())})
    return rows


def plane_paths(env, obs: np.ndarray):
    """(x, y) paths [n, L+1, 2] in the plane and lifted mask [n, L+1] (None if not an arm task)."""
    if is_arm_obs(env, obs):
        return obs[..., BLOCK_XY], lifted_steps(obs)
    if hasattr(env, "goals"):
        return obs[..., :2], None
    return None, None


# ------------------------------------------------------------------ figures


def _colour(t: int):
    return plt.get_cmap("tab10")(t % 10)


def _styles(tasks: np.ndarray, names) -> list[tuple]:
    """(colour, legend label or None) per trajectory: by task, or by sample when T = 1."""
    if len(set(tasks.tolist())) == 1:
        cmap = plt.get_cmap("viridis")
        many = len(tasks) > 10  # then one legend entry for all
        return [(cmap(i / max(len(tasks) - 1, 1)), (None if i else names[int(tasks[0])]) if many
                 else f"{names[int(tasks[0])]}, z #{i + 1}") for i in range(len(tasks))]
    return [(_colour(int(t)), names[int(t)] if i == 0 or tasks[i - 1] != t else None) for i, t in enumerate(tasks)]


def save_figure(fig, path: Path, dpi: int = 110, rect=None) -> Path:
    """Lay out (inside `rect`, figure fractions (left, bottom, right, top), if given), write
    (making the folder) and close `fig`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _line(ax, x, y, **kw):
    ok = np.isfinite(y)
    ax.plot(x[ok], y[ok], **kw)


def plot_curves(run_dir, out: Path, task_names=None) -> Path | None:
    """curves.png: training success, training return and eval success per task (Fig. 4)."""
    records, evals = read_records(run_dir), read_records(run_dir, "eval")
    if not records and not evals:
        note(f"{run_dir}: no metrics.jsonl or eval.jsonl, no learning curves")
        return None
    panels = [("training success", records, "success"), ("training return", records, "return"),
              ("eval success", evals, "success")]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), sharex=True)
    for ax, (title, recs, key) in zip(axes, panels):
        steps, vals = series(recs, key)
        for t in range(vals.shape[1]):
            name = task_names[t] if task_names and t < len(task_names) else f"task {t + 1}"
            _line(ax, steps, vals[:, t], color=_colour(t), marker="o" if len(steps) < 20 else None, ms=3, label=name)
        ax.set(title=title, xlabel="env steps", ylabel=title.split()[-1])
        ax.set_xlim(left=0)
        if key == "success":
            ax.set_ylim(-0.05, 1.05)
        if not len(steps):
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"learning curves — {Path(run_dir).name}")
    return save_figure(fig, out / "curves.png")


def plot_methods(run_dirs, out: Path) -> Path | None:
    """methods.png: per method, mean and min–max band over its runs (seeds) (Fig. 4)."""
    groups: dict[str, list[Path]] = {}
    for r in run_dirs:
        groups.setdefault(method_label(r), []).append(Path(r))
    panels = [("training return", "metrics", "return"), ("eval success", "eval", "success")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    drew = False
    for ax, (title, name, key) in zip(axes, panels):
        for i, (label, runs) in enumerate(sorted(groups.items())):
            curves = [series(read_records(r, name), key) for r in runs]
            with warnings.catch_warnings():  # chunks where no task finished an episode stay NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                curves = [(s, np.nanmean(v, 1)) for s, v in curves if len(s)]
            if not curves:
                continue
            steps, mean, lo, hi = aggregate(curves)
            ok = np.isfinite(mean)
            ax.plot(steps[ok], mean[ok], color=_colour(i), marker="o" if ok.sum() < 20 else None, ms=3,
                    label=f"{label} (n={len(curves)})")
            ax.fill_between(steps[ok], lo[ok], hi[ok], color=_colour(i), alpha=0.2)
            drew = True
        ax.set(title=f"{title} (mean over tasks; band: min–max over seeds)", xlabel="env steps", ylabel=title.split()[-1])
        ax.title.set_fontsize(10)
        if key == "success":
            ax.set_ylim(-0.05, 1.05)
    if not drew:
        plt.close(fig)
        note("no curves in the given runs, no method comparison")
        return None
    axes[0].legend(fontsize=8)
    return save_figure(fig, out / "methods.png")


def plot_kl(records, out: Path, task_names, ref: int = 0) -> Path | None:
    """kl.png: KL(p(z|t_ref) || p(z|t_j)) over env steps and the final matrix (Fig. 2 right)."""
    steps, kl = kl_series(records, ref)
    if not len(steps) or kl.shape[1] < 2:
        note("one task or no embedding/kl in metrics.jsonl, no KL figure")
        return None
    T = kl.shape[1]
    names = list(task_names) if task_names and len(task_names) == T else [f"task {t + 1}" for t in range(T)]
    fig, (ax, hm) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1.6, 1]})
    for j in range(T):
        if j != ref:
            _line(ax, steps, kl[:, j], color=_colour(j), label=f"KL({names[ref]} ‖ {names[j]})")
    ax.set(title=f"KL between embeddings of {names[ref]} and the other tasks", xlabel="env steps", ylabel="KL divergence")
    ax.legend(fontsize=8)
    final = np.asarray(records[-1]["embedding/kl"], float)
    im = hm.imshow(final, cmap="viridis")
    for i in range(T):
        for j in range(T):
            v = final[i, j] if abs(final[i, j]) > 1e-4 else 0.0  # float noise on the diagonal
            hm.text(j, i, f"{v:.2g}", ha="center", va="center", fontsize=8,
                    color="w" if final[i, j] < 0.5 * np.nanmax(final) else "k")
    hm.set(xticks=range(T), yticks=range(T), xticklabels=names, yticklabels=names,
           title=f"final KL(p(z|row) ‖ p(z|column)), {int(steps[-1]):,} steps", xlabel="t_j", ylabel="t_i")
    hm.title.set_fontsize(9)
    fig.colorbar(im, ax=hm, fraction=0.046)
    return save_figure(fig, out / "kl.png")


def plot_trajectories(env, data: dict, out: Path, title: str) -> Path | None:
    """trajectories.png: (x, y) paths per sampled z, coloured by task, goals drawn."""
    paths, lifted = plane_paths(env, data["obs"])
    if paths is None:
        note(f"no (x, y) layout known for task {env.name}, no trajectory figure")
        return None
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    names = env.task_names
    if hasattr(env, "goals"):
        goals, mask = np.asarray(env.goals), np.asarray(env.goal_mask)
        for t in range(goals.shape[0]):
            for g in goals[t][mask[t] > 0]:
                ax.add_patch(plt.Circle(g, env.goal_radius, color=_colour(t), alpha=0.15, lw=0))
                ax.add_patch(plt.Circle(g, env.goal_radius, fill=False, color=_colour(t), lw=1, ls="--"))
    for i, (path, (colour, label)) in enumerate(zip(paths, _styles(data["task"], names))):
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=1, alpha=0.8, label=label)
        ax.plot(*path[0], "k.", ms=4)
        if lifted is not None:
            ax.plot(path[lifted[i], 0], path[lifted[i], 1], ".", color=colour, ms=4)
            ax.plot(*data["obs"][i, 0, GOAL_XY], "x", color=colour, ms=7, mew=1.5)
    what = "block" if lifted is not None else "point mass"
    extra = " (x: goal, dots: lifted)" if lifted is not None else " (discs: goals)"
    ax.set(title=f"{title}\n{what} paths, one per z ~ p(z|t){extra}", xlabel="x", ylabel="y")
    ax.set_aspect("equal", adjustable="datalim")
    ax.title.set_fontsize(9)
    ax.legend(fontsize=8, loc="best")
    return save_figure(fig, out / "trajectories.png")


def plot_inference_error(errors: np.ndarray, tasks: np.ndarray, names, out: Path, title: str) -> Path:
    """inference_error.png: one curve of |E q(z|a,s^H) − z| per trajectory (Fig. 5 top)."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for e, (colour, label) in zip(errors, _styles(tasks, names)):
        ax.plot(np.arange(len(e)), e, color=colour, lw=1, alpha=0.8, label=label)
    ax.set(title=f"{title}\ninference error along each trajectory", xlabel="step",
           ylabel="mean |E q(z|a, s^H) − z| over z dims", ylim=(0, None))
    ax.title.set_fontsize(9)
    ax.legend(fontsize=8)
    return save_figure(fig, out / "inference_error.png")


# ------------------------------------------------------------------ entry points


def plot_run(run_dir, out=None, samples: int = 8, seed: int = 0) -> list[Path]:
    """All figures of one run into `out` (default ``run_dir/plots``); returns the files written."""
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "plots"
    cfg = read_run_config(run_dir)
    transfer = is_transfer_run(run_dir, cfg)
    try:
        names = envs.make(cfg.task).task_names
    except envs.UnknownTaskError:
        names = None
    written = [plot_curves(run_dir, out, names)]
    if transfer:
        note(f"{run_dir.name}: transfer run, learning curves only")
        return [p for p in written if p]
    if cfg.embedding in ("gaussian", "bernoulli"):
        written.append(plot_kl(read_records(run_dir), out, names))
    else:
        note(f"{run_dir.name}: embedding {cfg.embedding!r} is not learned, no KL figure")
    if cfg.embedding == "none" or not checkpoint.list_checkpoints(run_dir):
        note(f"{run_dir.name}: no embedding or no checkpoint, no trajectory or inference figures")
        return [p for p in written if p]
    nets, params, norm, cfg, env = load_run(run_dir)
    data = sample_rollouts(nets, params, norm, env, cfg.episode_length or env.episode_length, samples, seed)
    title = f"{run_dir.name}\n{cfg.task}, {cfg.embedding} embedding, α1={cfg.alpha1:g} α2={cfg.alpha2:g} α3={cfg.alpha3:g}"
    written.append(plot_trajectories(env, data, out, title))
    if is_arm_obs(env, data["obs"]):
        for row in block_goal_summary(data["obs"], data["task"], env.task_names):
            note(f"{run_dir.name}: {row['task']}: block to goal (median of {row['rollouts']} rollouts) "
                 f"{row['start']:.3f} m at the start, {row['closest']:.3f} closest, {row['end']:.3f} at the end; "
                 f"moved {row['moved']:.3f} m from its start; lifted in {row['lifted']} of {row['rollouts']}")
    if nets.spec.learned:
        errors = inference_error(nets, params, norm, data["obs"], data["action"], data["z"])
        written.append(plot_inference_error(errors, data["task"], env.task_names, out, title))
    else:
        note(f"{run_dir.name}: embedding {cfg.embedding!r} has no inference network, no inference-error figure")
    return [p for p in written if p]


def make_plots(paths, out=None, samples: int = 8, seed: int = 0) -> list[Path]:
    """Figures of every run in `paths`, plus methods.png when there are several runs."""
    runs = expand_runs(paths)
    if not runs:
        raise SystemExit(f"plots: no run folder (with config.yaml) in {', '.join(map(str, paths))}")
    written = []
    for r in runs:
        sub = None if out is None else (Path(out) if len(runs) == 1 else Path(out) / r.name)
        written += plot_run(r, sub, samples, seed)
    if len(runs) > 1 or not (Path(paths[0]) / "config.yaml").is_file():
        common = Path(os.path.commonpath([str(r.parent.resolve()) for r in runs]))
        p = plot_methods(runs, Path(out) if out is not None else common / "plots")
        written += [p] if p else []
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="skill_mjx.plots", description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, help="run folder, or a folder of runs (repeatable)")
    p.add_argument("--out", default=None, help="output folder (default: <run>/plots)")
    p.add_argument("--samples", type=int, default=8, help="embedding samples per task (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples and rollouts")
    args = p.parse_args(argv)
    if (rc := envs.import_task_modules_or_report()) is not None:  # SKILL_MJX_TASK_MODULES: tasks of one's own
        return rc
    for path in make_plots(args.run, args.out, args.samples, args.seed):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
