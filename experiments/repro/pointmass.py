"""Reproduce the paper's point-mass results (Fig. 2, Fig. 5) on the GPU, in one call.

    python experiments/repro/pointmass.py --out $OUT [--only 4goal-gaussian,...]

Runs each experiment as one vmapped sweep over seeds, then for every seed
restores its final checkpoint and measures, with 100 embedding samples per
task and the mean action:
* which goals the trajectories end in (Fig. 2 left/middle: goals reached);
* the KL between task embeddings over training (Fig. 2 right);
* trajectories and the inference error |E q(z|a,s^H) − z| along them (Fig. 5).
Writes ``<out>/pointmass-results.json`` and ``<out>/<exp>-trajectories.npz``
(small); run folders stay under ``<out>/runs``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from skill_mjx import envs
from skill_mjx.export import copy_logs
from skill_mjx.evaluation import rollout
from skill_mjx.losses import segments
from skill_mjx.metrics import read_jsonl
from skill_mjx.sweep import run_sweep
from skill_mjx.transfer import load_skills

HERE = Path(__file__).resolve().parents[1]
EXPERIMENTS = {
    "4goal-gaussian": "gpu-pointmass-4goal-gaussian.yaml",
    "4goal-bernoulli": "gpu-pointmass-4goal-bernoulli.yaml",
    "4task-dup": "gpu-pointmass-4task-dup.yaml",
    "leftright-inference": "gpu-pointmass-leftright.yaml",
    "leftright-noinference": "gpu-pointmass-leftright-noinference.yaml",
}
N_SAMPLES = 100
# The CPU profile: the experiment files' grids at laptop scale (the CPU defaults of experiments/*.yaml).
CPU = {"num_envs": 16, "batch_size": 32, "total_env_steps": 60000, "learning_starts": 1000, "eval_every": 20000,
       "eval_samples": 8}
QUICK = {"num_envs": 8, "batch_size": 16, "total_env_steps": 1600, "learning_starts": 200, "eval_every": 0, "eval_samples": 2}


_ANALYSIS: dict = {}  # one compiled analysis per (task, network shapes): a sweep's points share it


def _analysis_fn(nets, env):
    """jit(policy, embedding, inference, norm, key) -> (success, final positions, trajectories, inference error)."""
    T, H = nets.num_tasks, nets.history
    tasks = jnp.repeat(jnp.arange(T), N_SAMPLES)
    L = env.episode_length

    def run(pol_p, emb_p, inf_p, norm, key):
        z = jax.vmap(lambda k, t: nets.embed(emb_p, t).sample(k))(jax.random.split(key, T * N_SAMPLES), tasks)

        def policy(obs, k):
            mean, _ = nets.policy.apply(pol_p, norm.normalize(obs), z)
            return jnp.tanh(mean)

        _, succ, traj = rollout(env, policy, key, tasks, L)  # traj [T*S, L+1, obs]
        # inference error along each trajectory (Fig. 5 top)
        obs_n = norm.normalize(traj)
        actions = jax.vmap(lambda o, zz: jnp.tanh(nets.policy.apply(pol_p, o, jnp.broadcast_to(zz, (L, zz.shape[0])))[0]))(obs_n[:, :L], z)
        pad = jnp.concatenate([jnp.repeat(obs_n[:, :1], H, 1), obs_n[:, :L]], 1)  # H copies of s_0 before the episode
        ep_step = jnp.concatenate([jnp.zeros((H,), jnp.int32), jnp.arange(L)])
        seg = jax.vmap(lambda o: segments(o, jnp.broadcast_to(ep_step, (o.shape[0],)), H, L))(pad)  # [n, L, H+1, obs]
        q = nets.infer(inf_p, seg, actions)
        q_mean = q.mode() if hasattr(q, "logits") else q.mean
        inf_err = jnp.mean(jnp.abs(q_mean - z[:, None]), -1)  # [n, L]
        return succ, traj, inf_err

    return tasks, jax.jit(run)


def trajectory_spread(xy, tasks) -> tuple[float, list[float]]:
    """How far apart the sampled trajectories run: the standard deviation of the (x, y) position
    across trajectories at each step, averaged over the steps and the two coordinates.

    `xy` [n, steps, 2], `tasks` [n]. Returns (pooled over every trajectory of every task, one value
    per task over that task's trajectories only). Pooled, two tasks that go to opposite sides
    count as spread; per task, only the variety among one task's embedding samples does
    (the distinctness of skills that Fig. 5 is about).
    """
    xy, tasks = np.asarray(xy, np.float64), np.asarray(tasks)
    pooled = float(np.mean(np.std(xy, axis=0)))
    return pooled, [float(np.mean(np.std(xy[tasks == t], axis=0))) for t in np.unique(tasks)]


def reached_goal(traj, env) -> np.ndarray:
    """Per trajectory [n, L+1, ≥2], the index of the goal disc its final position lies in (the goals of
    every task in one list, task-major), or -1 where it ends in none."""
    final = np.asarray(traj)[:, -1, :2]
    goals = np.asarray(env.goals).reshape(-1, 2)
    dists = np.linalg.norm(final[:, None] - goals[None], axis=-1)
    return np.where(dists.min(1) < env.goal_radius, dists.argmin(1), -1)


def analyse_point(point_dir: Path, key):
    skills, cfg = load_skills(point_dir)
    env = envs.make(cfg.task)
    nets, T = skills.nets, skills.nets.num_tasks
    sig = (cfg.task, cfg.embedding, cfg.latent_dim, cfg.temperature, cfg.history, cfg.policy_hidden,
           cfg.inference_hidden, cfg.episode_length)
    if sig not in _ANALYSIS:
        _ANALYSIS[sig] = _analysis_fn(nets, env)
    tasks, run = _ANALYSIS[sig]
    succ, traj, inf_err = jax.device_get(run(skills.policy, skills.embedding, skills.inference, skills.norm, key))
    traj, tasks = np.asarray(traj), np.asarray(tasks)
    reached = reached_goal(traj, env)
    per_task_goals = {int(t): sorted({int(g) for g in reached[tasks == t] if g >= 0}) for t in range(T)}
    inf_err = np.asarray(inf_err)
    metrics = read_jsonl(point_dir / "metrics.jsonl")
    kl = [r["embedding/kl"] for r in metrics]
    spread, spread_per_task = trajectory_spread(traj[:, :, :2], tasks)
    return {
        "task": cfg.task,
        "embedding": cfg.embedding,
        "seed": cfg.seed,
        "alpha1": cfg.alpha1,
        "alpha2": cfg.alpha2,
        "alpha3": cfg.alpha3,
        "lr_embedding": cfg.lr_embedding or cfg.lr_policy,  # the Adam rate p(z|t) learned at
        "lr_embedding_switch": cfg.lr_embedding_switch,  # ... after this many updates at lr_policy
        "z_period": cfg.z_period,  # pretraining steps z was held (0: the whole episode); the analysis holds it throughout
        "success": [float(np.mean(np.asarray(succ)[tasks == t])) for t in range(T)],
        "goals_reached": per_task_goals,
        "n_goals_reached": len({g for gs in per_task_goals.values() for g in gs}),
        "final_kl": kl[-1],
        "kl_steps": [r["env_steps"] for r in metrics],
        "kl": kl,
        "entropy": [r["embedding/entropy"] for r in metrics],
        "train_success": [r.get("success") for r in metrics],
        "inference_error_mean": float(inf_err.mean()),
        "trajectory_spread": spread,  # pooled over tasks
        "trajectory_spread_per_task": spread_per_task,
    }, {"traj": traj[:, :, :2].astype(np.float32), "tasks": np.asarray(tasks), "inf_err": inf_err.astype(np.float32)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--only", default="")
    ap.add_argument("--quick", action="store_true", help="tiny CPU smoke run")
    ap.add_argument("--cpu", action="store_true", help="laptop-scale settings (docs/results.md, CPU rows)")
    ap.add_argument("--runs", default=None, help="where the run folders go (default <out>/runs)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override base settings (after --cpu)")
    ap.add_argument("--grid", nargs="*", default=[], metavar="KEY=V1,V2",
                    help="replace or add grid axes, e.g. alpha2=0.02,0.05 seed=0,1")
    ap.add_argument("--reward", choices=("flat", "cone"), default="flat",
                    help="point-mass goal reward: flat (1 inside a goal, the registered tasks) or cone (1 - d/radius inside)")
    ap.add_argument("--tag", default="", help="suffix of the experiment names in the results (a variant's own entry)")
    args = ap.parse_args()
    from skill_mjx.config import parse_overrides

    overrides = {**(QUICK if args.quick else CPU if args.cpu else {}), **parse_overrides(args.set)}
    grid = {k: [yaml.safe_load(x) for x in v.split(",")] for k, v in (g.split("=", 1) for g in args.grid)}
    if args.reward != "flat":  # variants of the registered point-mass tasks, registered in this process
        import dataclasses

        from skill_mjx.envs import pointmass as pm

        for task, spec in pm.TASKS.items():
            variant = dataclasses.replace(spec, name=f"{task}-{args.reward}", reward=args.reward)
            envs.register(variant.name, lambda v=variant: pm.PointMass(v))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [n for n in EXPERIMENTS if not args.only or n in args.only.split(",")]
    results = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "experiments": {}}
    path = out / "pointmass-results.json"
    if path.exists():
        results = json.loads(path.read_text())
    for name in names:
        t0 = time.perf_counter()
        over = dict(overrides)
        if args.reward != "flat":
            from skill_mjx.sweep import load_sweep

            over["task"] = f"{load_sweep(HERE / EXPERIMENTS[name])[0].task}-{args.reward}"
        run_dir, summary, _ = run_sweep(HERE / EXPERIMENTS[name], verbose=False, run_dir=args.runs or str(out / "runs"),
                                        overrides=over or None, grid=grid or None)
        wall = time.perf_counter() - t0
        points, arrays = [], {}
        for i, d in enumerate(sorted((run_dir / "points").iterdir(), key=lambda p: int(p.name))):
            res, arr = analyse_point(d, jax.random.PRNGKey(123))
            keep = out / f"{name}{args.tag}-metrics"  # small per-point logs travel with the results
            copy_logs(d, keep, f"{i}-")
            points.append(res)
            arrays.update({f"point{i}_{k}": v for k, v in arr.items()})
        entry = name + args.tag
        np.savez_compressed(out / f"{entry}-trajectories.npz", **arrays)
        cfg = json.loads(json.dumps(summary))
        results["experiments"][entry] = {"file": EXPERIMENTS[name], "wall_s": wall, "sweep": cfg, "points": points,
                                         "set": args.set, "grid": args.grid, "device_kind": jax.devices()[0].device_kind}
        path.write_text(json.dumps(results))
        print(f"{entry}: {wall:.0f}s  alpha2={[p['alpha2'] for p in points]}  goals={[p['n_goals_reached'] for p in points]}  success={[p['success'] for p in points]}  "
              f"inf_err={[round(p['inference_error_mean'], 3) for p in points]}", flush=True)


if __name__ == "__main__":
    main()
