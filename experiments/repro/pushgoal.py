#!/usr/bin/env python
"""The lwall push goal's distribution, before and after session 23's fix (docs/results.md §4h):

    python experiments/repro/pushgoal.py [--samples 400000] [--seed 0]

Samples the push task's reset layout (block ~ U(region), goal candidates from `LWall.push_draws`)
two ways: one draw clipped to the workspace box (the code before the fix) and `LWall.push_goal`
(the first of `push_candidates` draws inside the box). Prints the share of goals moved onto the
box's edge (for push_goal: the resets with no candidate inside), nearer than the range's low end
and within the success radius, the median distance, and the return of an episode that leaves the
block where it starts with the hand at home (the family's pretraining reward, `Family._shaped`,
times the episode length).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from skill_mjx import envs
from skill_mjx.envs.arm_tasks import BLOCK, BLOCK_HALF, GOAL, LWall, tolerance


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=400_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.samples < 1:
        p.error(f"--samples must be at least 1, got {args.samples}")
    env = envs.make("lwall-pretrain")
    obs0 = env.reset(jax.random.PRNGKey(0), jnp.int32(env.task_names.index("push"))).obs  # the hand at home
    lo, hi = (jnp.asarray(b) for b in LWall.region)
    radius = LWall.thresholds["success_radius"]

    def layouts(key):
        k_b, k_r, k_phi = jax.random.split(key, 3)
        block = jax.random.uniform(k_b, (2,), minval=lo, maxval=hi)
        first, _ = LWall.push_draws(block, k_r, k_phi, 1)  # before the fix: one draw, clipped
        _, inside = LWall.push_draws(block, k_r, k_phi, LWall.push_candidates)
        rows = []
        for goal, edge in ((jnp.clip(first[0], lo, hi), jnp.any(first[0] != jnp.clip(first[0], lo, hi))),
                           (LWall.push_goal(block, k_r, k_phi), ~inside.any())):
            obs = obs0.at[BLOCK].set(jnp.append(block, BLOCK_HALF)).at[GOAL].set(jnp.append(goal, BLOCK_HALF))
            d = jnp.linalg.norm(goal - block)
            success = (d < radius).astype(jnp.float32)
            rest = LWall._shaped(obs, tolerance(d, env.family.place_scale), success)  # a step's reward at rest
            rows.append((edge, d, success, rest))
        return rows

    out = jax.device_get(jax.jit(jax.vmap(layouts))(jax.random.split(jax.random.PRNGKey(args.seed), args.samples)))
    steps = env.episode_length
    print(f"| push goal | moved onto the box's edge | nearer than {LWall.push_range[0]} m | within {radius} m "
          "(solved at reset) | median distance (m) | block left at rest: return (of it from success) |")
    print("|---|---|---|---|---|---|")
    for name, (edge, d, success, rest) in zip(("clipped (before)", "in the box (push_goal)"), out):
        print(f"| {name} | {np.mean(edge):.2%} | {np.mean(d < LWall.push_range[0]):.2%} | {np.mean(success):.2%} | "
              f"{np.median(d):.3f} | {steps * np.mean(rest):.1f} ({steps * np.mean(success):.1f}) |")
    print(f"(in the box: resets with no candidate inside, its goal clipped: {int(np.sum(out[1][0]))} of {args.samples:,})")


if __name__ == "__main__":
    main()
