"""``make explore RUN=<dir>``: look inside a run's skill space.

    python -m skill_mjx.explore --run DIR [--out DIR] [--samples 8] [--grid 5] [--task 0]
        [--z 0.1,0.2,0.3] [--z0 ... --z1 ... --k 5] [--threshold 0.1] [--no-video]

Writes into ``<RUN>/explore/`` (or ``--out``):

* ``trajectories.png`` (paper Fig. 3 right): left, ``samples`` embeddings
  z ~ p(z|t) per task, one mean-action episode each with z held, coloured by
  task; right, a ``grid`` × ``grid`` lattice over the two z dimensions along
  which the tasks' embeddings spread most (the others at the tasks' mean),
  coloured by position. Paths are the point mass's (x, y), or the block's on
  arm tasks; goals are drawn;
* ``z.gif``: a video of the skill ``--z`` (default: the mode of task 0's
  embedding), rendered by `skill_mjx.render` (skipped, saying why, without a
  headless GL context);
* ``interpolation.png`` and ``interpolation.gif``: ``k`` skills on the line
  from ``--z0`` to ``--z1`` (default: the modes of tasks 0 and 1), a strip of
  trajectories and one video playing them in turn;
* ``skills.json`` (printed too): the skill count — tasks whose embeddings lie
  within ``threshold`` nats of symmetrised KL, ½(KL(p_i‖p_j) + KL(p_j‖p_i)),
  are one skill; groups are closed under single linkage, so their number is
  how many distinct skills the embedding uses for its T tasks (the paper's
  "minimum number of distinct skills", §6.1);
* ``controller.png`` for a transfer run: the controller's episode, coloured
  by the z it chose every ``z_period`` steps (the other outputs use its skills).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from skill_mjx import api  # noqa: E402
from skill_mjx.plots import save_figure  # noqa: E402

DEFAULT_THRESHOLD = 0.1  # nats of symmetrised KL below which two tasks use the same skill


def note(msg: str) -> None:
    print(f"explore: {msg}", flush=True)


# ------------------------------------------------------------------ skill count


def symmetrised_kl(kl) -> np.ndarray:
    """½(KL(p_i‖p_j) + KL(p_j‖p_i)) of a [T, T] KL matrix."""
    kl = np.asarray(kl, float)
    return 0.5 * (kl + kl.T)


def skill_groups(kl, threshold: float = DEFAULT_THRESHOLD) -> list[list[int]]:
    """Single-linkage groups of tasks: i ~ j when their symmetrised KL is below `threshold`.

    kl: [T, T] KL(p(z|t_i) || p(z|t_j)). Non-finite entries never link. Groups are
    sorted lists of task indices, ordered by their first task.
    """
    sym = symmetrised_kl(kl)
    T = sym.shape[0]
    parent = list(range(T))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(T):
        for j in range(i + 1, T):
            if np.isfinite(sym[i, j]) and sym[i, j] < threshold:
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(T):
        groups.setdefault(root(i), []).append(i)
    return sorted(groups.values(), key=lambda g: g[0])


def skill_count(model: api.SkillModel, threshold: float = DEFAULT_THRESHOLD) -> dict:
    """The skill-count report of a model's embedding (see the module docstring)."""
    names = list(model.env.task_names)
    base = {"run": model.run_dir, "task": model.config.task, "num_tasks": len(names), "threshold_nats": threshold,
            "distance": "symmetrised KL ½(KL(p_i||p_j) + KL(p_j||p_i)), single linkage"}
    if not model.nets.spec.learned:
        return {**base, "distinct_skills": None, "note": f"embedding {model.nets.spec.kind!r} is not learned"}
    kl = np.asarray(jax.device_get(model.kl_matrix()), float)
    groups = skill_groups(kl, threshold)
    return {**base, "distinct_skills": len(groups), "groups": [[names[i] for i in g] for g in groups],
            "kl": kl.tolist(), "symmetrised_kl": symmetrised_kl(kl).tolist()}


def format_skill_count(report: dict) -> str:
    if report.get("distinct_skills") is None:
        return f"skill count: {report.get('note', 'n/a')}"
    groups = "; ".join("{" + ", ".join(g) + "}" for g in report["groups"])
    return (f"skill count: {report['distinct_skills']} distinct skill(s) for {report['num_tasks']} task(s) "
            f"(symmetrised KL < {report['threshold_nats']:g} nats, single linkage): {groups}")


# ------------------------------------------------------------------ z choices


def z_box(model: api.SkillModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, centre) of the region the tasks' embeddings occupy: mean ± 2 std (Gaussian), (0, 1) (Bernoulli)."""
    d = model.z_dim
    if model.nets.spec.kind == "bernoulli":
        return np.zeros(d), np.ones(d), np.full(d, 0.5)
    dists = model.embed(jnp.arange(model.nets.num_tasks))
    mean, std = np.asarray(dists.mean), np.exp(np.asarray(dists.log_std))
    return (mean - 2 * std).min(0), (mean + 2 * std).max(0), mean.mean(0)


def z_grid(model: api.SkillModel, k: int) -> tuple[np.ndarray, tuple[int, int]]:
    """[k·k, d] lattice over the two widest dims of `z_box` (the others at its centre), and those dims."""
    lo, hi, centre = z_box(model)
    dims = tuple(int(i) for i in np.argsort(-(hi - lo))[:2]) if model.z_dim > 1 else (0, 0)
    a, b = np.meshgrid(np.linspace(lo[dims[0]], hi[dims[0]], k), np.linspace(lo[dims[1]], hi[dims[1]], k), indexing="ij")
    z = np.tile(centre, (k * k, 1))
    z[:, dims[0]], z[:, dims[1]] = a.ravel(), b.ravel()
    return z.astype(np.float32), dims


def parse_z(text: str | None, d: int, what: str) -> np.ndarray | None:
    if text is None:
        return None
    try:
        z = np.asarray([float(v) for v in text.split(",")], np.float32)
    except ValueError:
        raise SystemExit(f"explore: {what} must be {d} comma-separated numbers, got {text!r}") from None
    if z.shape != (d,):
        raise SystemExit(f"explore: {what} must have {d} values (the embedding's dimension), got {z.size}")
    return z


def task_index(model, task: str | int) -> int:
    names = list(model.env.task_names)
    if str(task).isdigit() and int(task) < len(names):
        return int(task)
    if task in names:
        return names.index(task)
    raise SystemExit(f"explore: --task {task!r} is not a task of this run ({', '.join(names)}, or 0..{len(names) - 1})")


# ------------------------------------------------------------------ figures


def plane_paths(env, obs: np.ndarray) -> np.ndarray | None:
    """(x, y) paths [..., L+1, 2]: the block on arm tasks, else the point mass."""
    from skill_mjx.plots import plane_paths as paths_of

    paths, _ = paths_of(env, obs.reshape((-1,) + obs.shape[-2:]))
    return None if paths is None else paths.reshape(obs.shape[:-1] + (2,))


def _background(ax, env, adjustable: str = "datalim") -> None:
    goals = [np.asarray(env.goals)[t][np.asarray(env.goal_mask)[t] > 0] for t in range(env.num_tasks)] \
        if hasattr(env, "goals") else []
    extra = [np.asarray(getattr(env, a))[None] for a in ("right",) if hasattr(env, a)]
    for t, gs in enumerate(goals + extra):
        for g in gs:
            ax.add_patch(plt.Circle(g, getattr(env, "goal_radius", 0.1), color=plt.get_cmap("tab10")(t % 10),
                                    alpha=0.15, lw=0))
    ax.set_aspect("equal", adjustable=adjustable)
    ax.set(xlabel="x", ylabel="y")


def _paths(ax, paths, colours, labels=None) -> None:
    for i, (p, c) in enumerate(zip(paths, colours)):
        ax.plot(p[:, 0], p[:, 1], color=c, lw=1, alpha=0.85, label=labels[i] if labels else None)
        ax.plot(*p[0], "k.", ms=3)


def _save(fig, path: Path) -> Path:
    return save_figure(fig, path, dpi=100)


def plot_trajectories(model, out: Path, tasks: np.ndarray, obs_s: np.ndarray, obs_g: np.ndarray, grid: int,
                      dims: tuple[int, int], task: int) -> Path | None:
    """trajectories.png: z ~ p(z|t) per task (left, obs_s [n, L+1, obs]) and a z lattice (right, obs_g)."""
    env = model.env
    paths_s, paths_g = plane_paths(env, obs_s), plane_paths(env, obs_g)
    if paths_s is None:
        note(f"no (x, y) layout known for task {env.name}; no trajectory figures")
        return None
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 5))
    cmap = plt.get_cmap("tab10")
    labels = [env.task_names[int(t)] if i == 0 or tasks[i - 1] != t else None for i, t in enumerate(tasks)]
    _background(left, env)
    _paths(left, paths_s, [cmap(int(t) % 10) for t in tasks], labels)
    left.legend(fontsize=8)
    left.set_title(f"{len(tasks) // max(model.nets.num_tasks, 1)} z ~ p(z|t) per task", fontsize=9)
    _background(right, env)
    u = np.linspace(0, 1, grid)
    colours = [(0.9 * a, 0.35, 0.9 * b) for a in u for b in u]
    _paths(right, paths_g, colours)
    right.set_title(f"{grid}×{grid} grid over z[{dims[0]}] (red) × z[{dims[1]}] (blue), task {env.task_names[task]}",
                    fontsize=9)
    fig.suptitle(f"{Path(model.run_dir).name}: {model.config.task}, {model.nets.spec.kind} embedding, mean actions",
                 fontsize=10)
    return _save(fig, out / "trajectories.png")


def plot_strip(model, zs: np.ndarray, obs: np.ndarray, out: Path) -> Path | None:
    """interpolation.png: one panel per z of `zs` [k, d], obs [k, L+1, obs] their episodes."""
    paths = plane_paths(model.env, obs)
    if paths is None:
        note(f"no (x, y) layout known for task {model.env.name}; no interpolation strip")
        return None
    k = zs.shape[0]
    fig, axes = plt.subplots(1, k, figsize=(2.4 * k, 2.8), squeeze=False)
    reach = [np.abs(paths).max()] + ([np.abs(np.asarray(model.env.goals)).max() + model.env.goal_radius]
                                     if hasattr(model.env, "goals") else [])
    lim = max(reach) * 1.1 + 0.05
    for i, ax in enumerate(axes[0]):
        _background(ax, model.env, adjustable="box")
        _paths(ax, paths[i:i + 1], [plt.get_cmap("viridis")(i / max(k - 1, 1))])
        ax.set(xlim=(-lim, lim), ylim=(-lim, lim))
        ax.set_title(f"λ={i / max(k - 1, 1):.2f}\nz=[{', '.join(f'{v:.2f}' for v in zs[i])}]", fontsize=7)
    return _save(fig, out / "interpolation.png")


def plot_controller(model: api.TransferModel, out: Path, seed: int) -> Path | None:
    """controller.png: a transfer run's controller episode, one colour per z it chose."""
    roll = model.rollout(key=jax.random.PRNGKey(seed), batch=1)
    paths = plane_paths(model.env, np.asarray(roll.obs))
    if paths is None:
        return None
    fig, ax = plt.subplots(figsize=(5, 5))
    _background(ax, model.env)
    P, p = model.z_period, paths[0]
    for s in range(0, p.shape[0] - 1, P):
        ax.plot(p[s:s + P + 1, 0], p[s:s + P + 1, 1], color=plt.get_cmap("viridis")(s / max(p.shape[0] - 1, 1)), lw=1.5)
    what = "flat policy (METHOD=scratch)" if model.skills is None else f"controller, z redrawn every {P} steps"
    ax.set_title(f"{Path(model.run_dir).name}: {what}\n"
                 f"success at the end: {float(roll.final_success[0]):.0f}", fontsize=9)
    return _save(fig, out / "controller.png")


# ------------------------------------------------------------------ videos


def write_video(model, roll: api.Rollout, episodes, out: Path, width: int, height: int, fps: float = 20.0) -> Path | None:
    """Render the `episodes` (indices into ``roll.states``) in turn into one video, or say why not."""
    try:
        from skill_mjx import render
    except ImportError as e:
        note(f"no video ({out.name}): skill_mjx.render is not available ({e})")
        return None
    env = model.env
    dt = render.control_dt(env)
    every = max(1, int(round(1.0 / (fps * dt))))
    states = jax.device_get(roll.states)
    L1 = jax.tree.leaves(states)[0].shape[1]
    datas = [jax.tree.map(lambda x, i=i, t=t: x[i, t], states) for i in episodes for t in range(0, L1, every)]
    try:
        frames = render.draw(env.mj_model, datas, width, height)
    except render.GLUnavailable as e:  # no headless GL (libOSMesa / EGL): the message names the fix
        note(f"no video ({out.name}): {e}")
        return None
    return render.write_video(frames, out, fps=1.0 / (every * dt))


# ------------------------------------------------------------------ driver


def explore(run_dir, out=None, samples: int = 8, grid: int = 5, task="0", z=None, z0=None, z1=None, k: int = 5,
            threshold: float = DEFAULT_THRESHOLD, video: bool = True, seed: int = 0, width: int = 240,
            height: int = 180, steps: int | None = None) -> dict:
    """Everything of the module docstring; returns {"files": [...], "skills": report}.

    run_dir: a run folder, or a model from `skill_mjx.load`.
    """
    loaded = run_dir if isinstance(run_dir, (api.SkillModel, api.TransferModel)) else api.load(run_dir)
    out = Path(out) if out is not None else Path(loaded.run_dir) / "explore"
    out.mkdir(parents=True, exist_ok=True)
    files = []
    if isinstance(loaded, api.TransferModel):
        files.append(plot_controller(loaded, out, seed))
        if loaded.skills is None:
            note("a METHOD=scratch transfer run has no skill space; only controller.png")
            return {"files": [f for f in files if f], "skills": None}
        model = loaded.skills
    else:
        model = loaded
    if not model.nets.spec.learned:
        note(f"embedding {model.nets.spec.kind!r} has no skill space to explore")
        return {"files": [f for f in files if f], "skills": None}
    t = task_index(model, task)
    d, T = model.z_dim, model.nets.num_tasks

    report = skill_count(model, threshold)
    (out / "skills.json").write_text(json.dumps(report, indent=1))
    files.append(out / "skills.json")

    key = jax.random.PRNGKey(seed)
    tasks_s = np.repeat(np.arange(T), samples)
    z_s = np.asarray(model.embed(jnp.asarray(tasks_s)).sample(jax.random.fold_in(key, 1)))
    z_g, dims = z_grid(model, grid)
    modes = np.asarray(model.embed(jnp.arange(T)).mode())
    z = parse_z(z, d, "--z")
    z = modes[t] if z is None else z
    z0, z1 = parse_z(z0, d, "--z0"), parse_z(z1, d, "--z1")
    z0 = modes[0] if z0 is None else z0
    z1 = z1 if z1 is not None else (modes[1] if T > 1 else np.asarray(model.embed(0).sample(jax.random.fold_in(key, 2))))
    lam = np.linspace(0.0, 1.0, max(k, 2))[:, None]
    z_i = ((1 - lam) * z0 + lam * z1).astype(np.float32)

    # one rollout call (one compile) for every skill shown: samples | grid | interpolation | --z,
    # keeping the physics states (for the videos) of the last two parts only
    parts = [z_s, z_g, z_i, np.asarray(z, np.float32)[None]]
    tasks = np.concatenate([tasks_s, np.full(len(z_g) + len(z_i) + 1, t)])
    roll = model.rollout(jnp.asarray(np.concatenate(parts)), key, task=jnp.asarray(tasks), steps=steps,
                         states=len(z_i) + 1 if video else False)
    obs = np.asarray(roll.obs)
    cut = np.cumsum([0] + [len(p) for p in parts])
    part = lambda i: slice(int(cut[i]), int(cut[i + 1]))  # noqa: E731
    files.append(plot_trajectories(model, out, tasks_s, obs[part(0)], obs[part(1)], grid, dims, t))
    files.append(plot_strip(model, z_i, obs[part(2)], out))
    if video:
        files.append(write_video(model, roll, [len(z_i)], out / "z.gif", width, height))  # indices into roll.states
        files.append(write_video(model, roll, range(len(z_i)), out / "interpolation.gif", width, height))
    else:
        note("videos skipped (--no-video)")
    (out / "explore.json").write_text(json.dumps({
        "z": np.asarray(z).tolist(), "z0": z0.tolist(), "z1": z1.tolist(), "k": int(z_i.shape[0]),
        "task": model.env.task_names[t], "grid_dims": list(dims),
        "final_success": {"samples": np.asarray(roll.final_success)[part(0)].tolist(),
                          "z": float(np.asarray(roll.final_success)[cut[3]])},
    }, indent=1))
    return {"files": [f for f in files if f], "skills": report}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m skill_mjx.explore", description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="pretraining or transfer run folder")
    p.add_argument("--out", default=None, help="output folder (default <run>/explore)")
    p.add_argument("--samples", type=int, default=8, help="z ~ p(z|t) per task in trajectories.png")
    p.add_argument("--grid", type=int, default=5, help="lattice size per z dimension in trajectories.png")
    p.add_argument("--task", default="0", help="task (id or name) the chosen skills are rolled out on")
    p.add_argument("--z", default=None, help="skill of the video, comma-separated (default: task's mode)")
    p.add_argument("--z0", default=None, help="interpolation start (default: task 0's mode)")
    p.add_argument("--z1", default=None, help="interpolation end (default: task 1's mode)")
    p.add_argument("--k", type=int, default=5, help="interpolation steps")
    p.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD, help="symmetrised-KL threshold, nats")
    p.add_argument("--no-video", action="store_true", help="skip the videos")
    p.add_argument("--steps", type=int, default=None, help="control steps per episode (default: the run's episode length)")
    p.add_argument("--size", default="240x180", help="video frame size WxH")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from skill_mjx.envs import import_task_modules_or_report

    if (rc := import_task_modules_or_report()) is not None:  # SKILL_MJX_TASK_MODULES: tasks of one's own
        return rc
    from skill_mjx.checkpoint import CheckpointError
    from skill_mjx.config import ConfigError

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
        res = explore(args.run, args.out, args.samples, args.grid, args.task, args.z, args.z0, args.z1, args.k,
                      args.threshold, not args.no_video, args.seed, width, height, args.steps)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for f in res["files"]:
        print(f)
    if res["skills"] is not None:
        print(format_skill_count(res["skills"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
