#!/usr/bin/env python
"""Does the policy read z? How much π's action and its episodes change with z, per task.

    python experiments/repro/zread.py RUN [RUN ...] [--samples 8] [--episodes 4] [--stride 10] [--json OUT]

RUN: run folders or exported skill points (`fig4.py`'s DIR/skills/<name>/points/<i>). A skill embedding is
only of use if π(a|s,z) acts differently for different z; the training log's ``inference/log_q`` says so
indirectly (how well q recovers z from the states and actions), this says it directly. For each task t,
`samples` z ~ p(z|t), `episodes` episodes each with mean actions and z held (the evaluation protocol's
rollouts, `SkillModel.rollout`, keys from PRNGKey(seed + task id)); then, on every `stride`-th state those
episodes visit, π's pre-tanh mean action under each of the task's z samples and under each other task's:

- ``within``: the spread of the mean action over z ~ p(z|t) at one state (the standard deviation over the
  samples, root-mean-square over states and action dimensions);
- ``noise``: π's own standard deviation there (root-mean-square of exp(log std) over states, samples, dims),
  so ``within / noise`` is how many of π's noise widths a draw of z moves the action: near 0, π ignores z;
- ``across``: per other task t', the root-mean-square over states and dims of the difference between the
  mean actions averaged over t's and over t''s z samples (what swapping the task's embedding does), also
  over ``noise``;
- ``end_between`` / ``end_within``: the spread of the episodes' last states (observations normalised by the
  run's statistics, root-mean-square over dims) between the z samples' means and within one z's episodes
  (from the reset distribution alone, since actions are means). Were z without effect, ``end_between``
  would be ``end_within`` / √episodes (the per-z means of E episodes still scatter), printed as the null;
  well above it, the z draws lead to different places (distinguishable skills). For the arm families also
  the hand's end position in metres (``hand_between_m`` / ``hand_within_m``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from skill_mjx import load
from skill_mjx.envs.arm import ArmEnv
from skill_mjx.envs.arm_tasks import GRIP
from report import per_task_table  # experiments/repro, the script's folder


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def action_spread(mean: np.ndarray, log_std: np.ndarray, groups: np.ndarray, own: int) -> dict:
    """π's pre-tanh means and log stds [M states, K z samples, A] at the same states for K samples of z
    labelled by task in `groups` [K] -> ``within`` / ``noise`` / ``across`` above for the task `own`."""
    mine = groups == own
    if not mine.any():
        raise ValueError(f"no z sample of task {own}")
    within = _rms(np.std(mean[:, mine], axis=1))  # std over the task's samples, rms over states and dims
    noise = _rms(np.exp(log_std[:, mine]))
    centre = mean[:, mine].mean(1)
    across = {int(g): _rms(centre - mean[:, groups == g].mean(1)) for g in np.unique(groups) if g != own}
    return {"within": within, "noise": noise, "within_over_noise": within / noise,
            "across": across, "across_over_noise": {g: a / noise for g, a in across.items()}}


def end_spread(end: np.ndarray) -> tuple[float, float]:
    """Last states [S z samples, E episodes, D] -> (between, within): the rms over dims of the standard
    deviation over z of the per-z mean, and of the standard deviation over one z's episodes (pooled). Both
    unbiased (ddof 1), so with z of no effect between² ≈ within² / E."""
    between = _rms(np.std(end.mean(1), axis=0, ddof=1))
    within = _rms(np.sqrt(np.mean(np.var(end, axis=1, ddof=1), axis=0)))
    return between, within


def run_stats(run: Path, samples: int, episodes: int, stride: int, seed: int) -> dict:
    model = load(run)
    names = model.env.task_names
    arm = isinstance(model.env, ArmEnv)
    T = len(names)
    keys = [jax.random.split(jax.random.PRNGKey(seed + t)) for t in range(T)]
    zs = [model.embed(jnp.full((samples,), t)).sample(keys[t][0]) for t in range(T)]  # [S, d] a task
    z_all = jnp.concatenate(zs)  # [T·S, d]
    groups = np.repeat(np.arange(T), samples)
    policy = jax.jit(lambda obs, z: model.nets.policy.apply(model.params.policy, model.norm.normalize(obs), z))
    out = {}
    for t, name in enumerate(names):
        r = model.rollout(jnp.repeat(zs[t], episodes, axis=0), keys[t][1], task=t)
        obs = np.asarray(r.obs)  # [S·E, L+1, obs]
        states = obs[:, ::stride].reshape(-1, obs.shape[-1])  # [M, obs]
        M, K = states.shape[0], z_all.shape[0]
        mean, log_std = policy(jnp.repeat(states, K, axis=0), jnp.tile(z_all, (M, 1)))
        mean = np.asarray(mean).reshape(M, K, -1)
        log_std = np.asarray(log_std).reshape(M, K, -1)
        s = action_spread(mean, log_std, groups, t)
        s["across"] = {names[g]: v for g, v in s["across"].items()}
        s["across_over_noise"] = {names[g]: v for g, v in s["across_over_noise"].items()}
        end = obs[:, -1].reshape(samples, episodes, -1)
        s["end_between"], s["end_within"] = end_spread(np.asarray(model.norm.normalize(jnp.asarray(end))))
        s["end_null"] = s["end_within"] / np.sqrt(episodes)
        if arm:
            s["hand_between_m"], s["hand_within_m"] = end_spread(end[..., GRIP])
        out[name] = s
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--samples", type=int, default=8, help="z samples of p(z|t) per task")
    p.add_argument("--episodes", type=int, default=4, help="episodes per z (2 or more: the within-z spread)")
    p.add_argument("--stride", type=int, default=10, help="every stride-th state of the episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write {run: {task: stats}} to this file")
    args = p.parse_args(argv)
    if args.samples < 2 or args.episodes < 2 or args.stride < 1:
        p.error("--samples and --episodes must be ≥ 2 (spreads over them), --stride ≥ 1")
    return per_task_table(args.runs, lambda run: run_stats(run, args.samples, args.episodes, args.stride, args.seed),
                          _row, "| run | point | task | within (z ~ p(z|t)) | noise σ | within / σ | across / σ | "
                          "end spread between / within z (null) | hand end between / within z (m) |", args.json)


def _row(run, point, task, s) -> str:
    across = ", ".join(f"{k} {v:.2f}" for k, v in s["across_over_noise"].items())
    hand = f"{s['hand_between_m']:.3f} / {s['hand_within_m']:.3f}" if "hand_between_m" in s else "—"
    return (f"| {run} | {point} | {task} | {s['within']:.3f} | {s['noise']:.3f} | {s['within_over_noise']:.2f} | "
            f"{across} | {s['end_between']:.3f} / {s['end_within']:.3f} ({s['end_null']:.3f}) | {hand} |")


if __name__ == "__main__":
    sys.exit(main())
