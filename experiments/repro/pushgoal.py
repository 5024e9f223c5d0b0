#!/usr/bin/env python
"""The lwall push goal's distribution, before and after session 23's fix (docs/results.md §4h):

    python experiments/repro/pushgoal.py [--samples 400000] [--seed 0]

Samples the push task's reset layout (block ~ U(region), goal at distance ~ U(push_range) in a
uniform direction) two ways: each draw clipped to the workspace box (the code before the fix) and
`LWall.push_goal` (the first of `push_candidates` draws inside the box). Prints the share of goals
moved onto the box's edge, nearer than the range's low end and within the success radius, the
median distance, how often no candidate is inside, and the return of an episode that leaves the
block where it starts (the pretraining reward 0.25 reach + 0.75 place + success, the hand at its
home position, episode_length steps).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from skill_mjx import envs
from skill_mjx.envs.arm_tasks import BLOCK_HALF, LWall, tolerance

HOME_GRIP = np.array([0.45, 0.0, 0.22])  # the grip site at the home pose (docs/arm-tasks.md)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=400_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.samples < 1:
        p.error(f"--samples must be at least 1, got {args.samples}")
    steps = envs.make("lwall-pretrain").episode_length
    lo, hi = (jnp.asarray(b) for b in LWall.region)
    k_b, k_r, k_phi = jax.random.split(jax.random.PRNGKey(args.seed), 3)
    block = jax.random.uniform(k_b, (args.samples, 2), minval=lo, maxval=hi)
    k_r, k_phi = jax.random.split(k_r, args.samples), jax.random.split(k_phi, args.samples)
    new = jax.jit(jax.vmap(LWall.push_goal))(block, k_r, k_phi)

    def clipped(block, k_r, k_phi):  # before the fix: one draw, clipped to the box
        r = jax.random.uniform(k_r, (), minval=LWall.push_range[0], maxval=LWall.push_range[1])
        phi = jax.random.uniform(k_phi, (), minval=-jnp.pi, maxval=jnp.pi)
        raw = block + r * jnp.stack([jnp.cos(phi), jnp.sin(phi)])
        return jnp.clip(raw, lo, hi), jnp.any((raw < lo) | (raw > hi))

    old, moved = jax.jit(jax.vmap(clipped))(block, k_r, k_phi)

    def none_inside(block, k_r, k_phi):  # every candidate of push_goal outside the box
        n = LWall.push_candidates
        r = jax.random.uniform(k_r, (n,), minval=LWall.push_range[0], maxval=LWall.push_range[1])
        phi = jax.random.uniform(k_phi, (n,), minval=-jnp.pi, maxval=jnp.pi)
        g = block + r[:, None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
        return ~jnp.any(jnp.all((g >= lo) & (g <= hi), axis=-1))

    fallback = jax.jit(jax.vmap(none_inside))(block, k_r, k_phi)
    block, new, old = (np.asarray(x) for x in (block, new, old))
    block_xyz = np.c_[block, np.full(len(block), BLOCK_HALF)]
    reach = 0.25 * np.asarray(tolerance(np.linalg.norm(block_xyz - HOME_GRIP, axis=1), 0.1))
    radius = LWall.thresholds["success_radius"]
    print(f"| push goal | moved onto the box's edge | nearer than {LWall.push_range[0]} m | within {radius} m "
          "(solved at reset) | median distance (m) | block left at rest: return (of it from success) |")
    print("|---|---|---|---|---|---|")
    for name, goal, edge in (("clipped (before)", old, float(np.mean(moved))),
                             ("in the box (push_goal)", new, float(np.mean(fallback)))):
        d = np.linalg.norm(goal - block, axis=1)
        success = (d < radius).astype(float)
        ret = steps * (reach + 0.75 * np.asarray(tolerance(d, LWall.place_scale)) + success)
        print(f"| {name} | {edge:.2%} | {np.mean(d < LWall.push_range[0]):.2%} | {np.mean(success):.2%} | "
              f"{np.median(d):.3f} | {ret.mean():.1f} ({steps * success.mean():.1f}) |")
    print(f"(in the box: the share given is of resets with no candidate inside, clipped; {int(np.sum(fallback))} "
          f"of {args.samples:,})")


if __name__ == "__main__":
    main()
