"""Did the arm's skills move the block? Block-to-goal distances of a pretrained run's policy, per task.

    python experiments/repro/pushstats.py RUN [RUN ...] [--samples 8] [--episodes 4] [--json OUT]

RUN: run folders or exported skill points (`fig4.py`'s DIR/skills/<name>/points/<i>). For each
task, `samples` z ~ p(z|t) × `episodes` episodes with mean actions and z held (the evaluation
protocol's rollouts, `SkillModel.rollout`), keys from PRNGKey(seed + task id). A return alone does not say
whether the block moved (the pretraining rewards pay reaching and placing, and the place term's
length scale changes the scale of the return), so this reads the block and the goal out of the
observations (`arm_tasks.BLOCK`, `GOAL`, `GRIP`) and reports, per task, medians over episodes of:
start and end block-goal distance (m), the episode's smallest one, the hand-block distance at
the end, the share of episodes that end ≥ 5 cm nearer the goal than they started, success at
the end and ever, the mean return, and the mean number of steps with two fingers on the block (the
grasp term's test, `Family.grasped`, whatever the run's grasp_bonus). The arm families only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from skill_mjx import load
from skill_mjx.envs.arm_tasks import BLOCK, GOAL, GRIP
from report import per_task_table  # experiments/repro, the script's folder

NEARER_M = 0.05


def stats(obs: np.ndarray, reward: np.ndarray, success: np.ndarray, grasped: np.ndarray) -> dict:
    """Per-episode distances of observations [n, L+1, obs] and grasp flags [n, L] -> the medians, shares
    and means above."""
    d = np.linalg.norm(obs[..., BLOCK] - obs[..., GOAL], axis=-1)  # [n, L+1]
    reach = np.linalg.norm(obs[:, -1, GRIP] - obs[:, -1, BLOCK], axis=-1)
    return {"start_m": float(np.median(d[:, 0])), "end_m": float(np.median(d[:, -1])),
            "min_m": float(np.median(d.min(1))), "hand_block_end_m": float(np.median(reach)),
            "nearer_share": float(np.mean(d[:, -1] <= d[:, 0] - NEARER_M)),
            "success_end": float(np.mean(success[:, -1])), "success_ever": float(np.mean(success.max(1))),
            "return": float(np.mean(reward.sum(1))), "grasp_steps": float(np.mean(grasped.sum(1)))}


def run_stats(run: Path, samples: int, episodes: int, seed: int) -> dict:
    model = load(run)
    names = model.env.task_names
    grasped = jax.jit(jax.vmap(jax.vmap(model.env.family.grasped)))  # over episodes and steps
    out = {}
    for t, name in enumerate(names):
        k_z, k_r = jax.random.split(jax.random.PRNGKey(seed + t))
        z = model.embed(jnp.full((samples,), t)).sample(k_z)  # [S, d]
        z = jnp.repeat(z, episodes, axis=0)
        r = model.rollout(z, k_r, task=t, states=True)
        held = grasped(jax.tree.map(lambda x: x[:, 1:], r.states))  # the state after each step, as the reward reads it
        out[name] = stats(*(np.asarray(x) for x in (r.obs, r.reward, r.success, held)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--samples", type=int, default=8, help="z samples of p(z|t) per task")
    p.add_argument("--episodes", type=int, default=4, help="episodes per z")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write {run: {task: stats}} to this file")
    args = p.parse_args(argv)
    if args.samples < 1 or args.episodes < 1:
        p.error("--samples and --episodes must be ≥ 1")
    return per_task_table(args.runs, lambda run: run_stats(run, args.samples, args.episodes, args.seed), _row,
                          "| run | point | task | start (m) | end (m) | min (m) | hand-block end (m) | ≥ 5 cm nearer | "
                          "success end / ever | return | grasp steps |", args.json)


def _row(run, point, task, s) -> str:
    return (f"| {run} | {point} | {task} | {s['start_m']:.3f} | {s['end_m']:.3f} | {s['min_m']:.3f} | "
            f"{s['hand_block_end_m']:.3f} | {s['nearer_share']:.2f} | {s['success_end']:.2f} / "
            f"{s['success_ever']:.2f} | {s['return']:.1f} | {s['grasp_steps']:.1f} |")


if __name__ == "__main__":
    sys.exit(main())
