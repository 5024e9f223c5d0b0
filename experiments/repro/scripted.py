#!/usr/bin/env python
"""A scripted grasp-and-carry controller on the arm tasks: can the arm solve them, and what return does solving earn?

    python experiments/repro/scripted.py --family springwall [--episodes 16] [--seed 0] [--json OUT]
                                         [--zero | --reach | --grasp] [--place-scale S] [--grasp-bonus B]

Runs the real task (`skill_mjx.envs.arm.ArmEnv`, MJX, its own reset distribution, rewards and
success test; no learner) under a hand-written controller and prints, per task of the family's
pretraining and transfer tasks, the episode return, how often the block ends at (and ever
reaches) the goal and, on railpush, for how many steps an arm geom touched the table.

The controller is a Cartesian impedance law on the `grip` site,
tau = Jp^T (Kp (x* - x) - Kd v) + Jr^T (Kr e_R - Kdr w), with the hand held pointing down as at
the home pose (the model compensates the arm's weight itself). The plan is fixed in time: over
the block's start with the hand open (a block that starts below a table, railpush's rail block on
the floor beside it, is taken TABLE_SIDE_OFFSET off-centre, away from the table, so that the
fingers clear the table's edge 1.5 cm from the block; `--centred` takes it at its centre), down
around it, close the fingers, rise, carry to the goal at a height 10 cm above the higher of the
two (a lift task: straight up to the goal), lower onto the goal and hold. No observation but the
block's start and the goal is used, so a failure is the plan's, not the task's: what a success shows is that the task can be solved within an
episode by the arm's torques, and what a solved episode returns (docs/results.md §4f).

`--zero` runs the zero action instead (no torque beyond the model's own gravity compensation, the
fingers' command 0): the return of an arm that does nothing, the level a learning curve starts from.
`--reach` runs the plan's first two phases only (over the block, down around it with the hand open)
and then holds the hand there, open: the return of reaching the block and leaving it where it is,
the behaviour the learner settles on in docs/results.md §4l–n. `--grasp` closes the hand on the block
as the plan does and then holds it there, not lifted. `--place-scale S` and `--grasp-bonus B` set the
pretraining rewards' options (the config keys `place_scale`, 0.1 m unless set, and `grasp_bonus`, 0
unless set), so the returns compare with a run trained under them. Every row also counts the steps
with two fingers on the block (the grasp term's test, `Family.grasped`), whatever the bonus.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from skill_mjx import envs
from skill_mjx.envs import arm
from skill_mjx.envs.arm_tasks import BLOCK, GOAL

KP, KD, KR, KDR = 1500.0, 60.0, 40.0, 2.0  # N/m, N s/m, N m/rad, N m s/rad
GRIP_ABOVE_BLOCK = 0.02  # m: grip site above the block's centre when the hand closes on it
CLEARANCE = 0.10  # m: carry height above the higher of block start and goal (when the block travels)
TABLE_SIDE_OFFSET = 0.015  # m: grasp point moved away from a table beside the block (railpush's rail)
# phase ends (control steps): above (open), down (open), close, rise, carry, lower; then hold
PHASES = (25, 45, 85, 100, 160, 175)
PHASE_NAMES = ("above", "down", "close", "rise", "carry", "lower", "hold")


def ramp(a, b, s):
    return a + (b - a) * jnp.clip(s, 0.0, 1.0)


def grasp_offset(family, start):
    """(2,) xy offset of the grasp from the block's centre: TABLE_SIDE_OFFSET away from the table's
    centre when the family has a table and the block starts below its top, else zero."""
    centre = getattr(family, "table_centre", None)
    if centre is None:
        return jnp.zeros(2)
    away = start[:2] - jnp.asarray(centre)
    below = start[2] < family.thresholds["table_top"]
    return jnp.where(below, TABLE_SIDE_OFFSET * away / jnp.linalg.norm(away), 0.0)


def plan(t, start, goal, offset=None):
    """Grip target (3,) and finger command at control step t, from the block's start and the goal;
    `offset` (2,) moves the grasp point from the block's centre (and the carry's end from the goal,
    so that the block's centre comes to the goal)."""
    above, down, close, rise, carry, lower = PHASES
    offset = jnp.zeros(2) if offset is None else offset
    grasp_xy, goal_xy = start[:2] + offset, goal[:2] + offset
    grasp_z = start[2] + GRIP_ABOVE_BLOCK
    travel = jnp.linalg.norm(goal[:2] - start[:2]) > 0.05  # a lift task's goal is above the start: no clearance
    carry_z = jnp.maximum(start[2], goal[2]) + GRIP_ABOVE_BLOCK + jnp.where(travel, CLEARANCE, 0.0)
    place_z = goal[2] + GRIP_ABOVE_BLOCK
    xy_carry = ramp(grasp_xy, goal_xy, (t - rise) / (carry - rise - 10))
    z = jnp.select(
        [t < above, t < down, t < close, t < rise, t < carry, t < lower],
        [
            carry_z,
            ramp(carry_z, grasp_z, (t - above) / (down - above - 8)),
            grasp_z,
            ramp(grasp_z, carry_z, (t - close) / (rise - close - 3)),
            carry_z,
            ramp(carry_z, place_z, (t - carry) / (lower - carry - 5)),
        ],
        place_z,
    )
    xy = jnp.where(t < rise, grasp_xy, jnp.where(t < carry, xy_carry, goal_xy))
    fingers = jnp.where(t < down, -1.0, 1.0)
    return jnp.append(xy, z), fingers


def grasp_plan(t, start, goal, offset=None):
    """`plan` up to the end of its "close" phase (the fingers closed on the block), after which the
    hand holds the block where it is, not lifted."""
    return plan(jnp.minimum(t, PHASES[2] - 1), start, goal, offset)


def reach_plan(t, start, goal, offset=None):
    """`grasp_plan`'s grip target (over the block, down to the grasp height, then held there) with the
    fingers open throughout, so the block is reached and not taken."""
    return grasp_plan(t, start, goal, offset)[0], jnp.float32(-1.0)


# what the arm does (`run_task`'s behaviour): a plan of grip targets, or None for the zero action
BEHAVIOURS = {"plan": plan, "zero": None, "reach": reach_plan, "grasp": grasp_plan}


def orientation_error(r: jax.Array, r_ref: jax.Array) -> jax.Array:
    """0.5 sum_i r_i x r_ref_i over the columns of two rotation matrices: the axis (times the sine
    of the angle) of the rotation from r back to r_ref, for angles up to 90 degrees."""
    return 0.5 * jnp.sum(jnp.cross(r.T, r_ref.T), axis=0)


def make_controller(env: arm.ArmEnv):
    """action(data, target, fingers): the impedance law above, in the env's [-1, 1] action units."""
    model, site = env.model, env.grip_site
    body = int(env.mj_model.site_bodyid[site])
    gear = jnp.asarray(env.mj_model.actuator_gear[:, 0], jnp.float32)
    r_home = env.data0.site_xmat[site]

    def action(data: mjx.Data, target: jax.Array, fingers: jax.Array) -> jax.Array:
        x, r = data.site_xpos[site], data.site_xmat[site]
        jacp, jacr = mjx.jac(model, data, x, body)  # (nv, 3) each
        v, w = jacp.T @ data.qvel, jacr.T @ data.qvel
        tau = jacp @ (KP * (target - x) - KD * v) + jacr @ (KR * orientation_error(r, r_home) - KDR * w)
        a = (tau[: env.action_size] / gear).at[arm.ARM_DOF :].set(fingers)
        return jnp.clip(a, -1.0, 1.0)

    return action


def run_task(family: str, stage: str, episodes: int, seed: int, centred: bool = False, behaviour: str = "plan",
             place_scale: float = 0.0, grasp_bonus: float = 0.0) -> list[dict]:
    """Per task id of a family's pretraining or transfer task: return, final and any success,
    end distance, steps with two fingers on the block and (railpush) steps with the arm on the table,
    in all and, under the full plan, in each of its phases; `behaviour` names a `BEHAVIOURS` entry
    (the plan, the zero action, reach and hold, grasp and hold). place_scale > 0: the pretraining
    place term's length scale (m); grasp_bonus > 0: the pretraining rewards' grasp term."""
    env = envs.make(family, stage, place_scale=place_scale, grasp_bonus=grasp_bonus)
    follow = BEHAVIOURS[behaviour]
    control = make_controller(env)
    table = "table_contact" in env.family.metric_names  # railpush: an arm geom on the table

    def episode(key, task):
        state = env.reset(key, task)
        start, goal = state.obs[BLOCK], state.obs[GOAL]
        offset = jnp.zeros(2) if centred else grasp_offset(env.family, start)

        def step(state, t):
            if follow is None:  # the zero action: no plan traced
                act = jnp.zeros(env.action_size)
            else:
                act = control(state.pipeline_state, *follow(t, start, goal, offset))
            state = env.step(state, act)
            touch = state.metrics["table_contact"] if table else jnp.zeros(())
            held = env.family.grasped(state.pipeline_state)
            return state, (state.reward, state.metrics["success"], state.metrics["goal_distance"], touch, held)

        _, (reward, success, dist, touch, held) = jax.lax.scan(step, state, jnp.arange(env.episode_length))
        return reward.sum(), success[-1], success.max(), dist[-1], touch, held.sum()

    run = jax.jit(jax.vmap(episode))
    edges = (0, *PHASES, env.episode_length)
    out = []
    for task, task_name in enumerate(env.task_names):
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), task), episodes)
        t0 = time.time()
        ret, final, ever, dist, touch, held = jax.device_get(run(keys, jnp.full((episodes,), task, jnp.int32)))
        out.append(
            {
                "task": f"{env.name}/{task_name}",
                "episodes": episodes,
                "steps": env.episode_length,
                "return_mean": float(np.mean(ret)),
                "return_min": float(np.min(ret)),
                "return_max": float(np.max(ret)),
                "success_final": float(np.mean(final)),
                "success_ever": float(np.mean(ever)),
                "end_distance_median": float(np.median(dist)),
                "table_contact_steps_mean": float(np.mean(touch.sum(1))) if table else None,
                "table_contact_steps_by_phase": (
                    {name: float(np.mean(touch[:, a:b].sum(1))) for name, a, b in zip(PHASE_NAMES, edges, edges[1:])}
                    if table and follow is plan else None),  # the phases are the full plan's
                "grasp_steps_mean": float(np.mean(held)),
                "place_scale": place_scale or None,
                "grasp_bonus": grasp_bonus or None,
                "seconds": round(time.time() - t0, 1),
            }
        )
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--family", choices=arm.FAMILY_NAMES, required=True)
    p.add_argument("--episodes", type=int, default=16, help="episodes per task (one vmapped batch)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.add_argument("--centred", action="store_true", help="grasp every block at its centre (no table-side offset)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--zero", action="store_true", help="the zero action instead of the plan: the return of doing nothing")
    how.add_argument("--reach", action="store_true",
                     help="reach the block and hold the hand there, open: the return of reaching without moving it")
    how.add_argument("--grasp", action="store_true", help="close the hand on the block and hold it there, not lifted")
    p.add_argument("--place-scale", type=float, default=0.0,
                   help="the pretraining place term's tanh length scale in m (config key place_scale; default 0.1)")
    p.add_argument("--grasp-bonus", type=float, default=0.0,
                   help="the pretraining rewards' grasp term a step (config key grasp_bonus; default 0: none)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.place_scale < 0 or not np.isfinite(args.place_scale):
        p.error(f"--place-scale must be a length in m >= 0 (0: the tasks' own), got {args.place_scale}")
    if args.grasp_bonus < 0 or not np.isfinite(args.grasp_bonus):
        p.error(f"--grasp-bonus must be a finite number >= 0, got {args.grasp_bonus}")
    behaviour = next((b for b in ("zero", "reach", "grasp") if getattr(args, b)), "plan")
    rows = []
    for stage in ("pretrain", "transfer"):
        rows += run_task(args.family, stage, args.episodes, args.seed, args.centred, behaviour, args.place_scale,
                         args.grasp_bonus)
    print("| task | episodes | return mean (min–max) | success at end | success ever | end distance median (m) "
          "| steps with the arm on the table (mean) | steps with two fingers on the block (mean) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['task']} | {r['episodes']} × {r['steps']} steps | {r['return_mean']:.1f} "
            f"({r['return_min']:.1f}–{r['return_max']:.1f}) | {r['success_final']:.2f} | "
            f"{r['success_ever']:.2f} | {r['end_distance_median']:.3f} | "
            f"{'—' if r['table_contact_steps_mean'] is None else round(r['table_contact_steps_mean'], 1)} | "
            f"{r['grasp_steps_mean']:.1f} |"
        )
    for r in rows:
        if r["table_contact_steps_by_phase"] is not None:  # the plan's phases (None under --zero)
            phases = ", ".join(f"{k} {v:.1f}" for k, v in r["table_contact_steps_by_phase"].items())
            print(f"{r['task']}: steps with the arm on the table by plan phase (mean): {phases}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
