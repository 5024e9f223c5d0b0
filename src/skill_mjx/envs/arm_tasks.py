"""The arm task families: reset layouts, per-substep forces, rewards, success.

Each family owns one scene and a tuple of members ("modes"); a registered
task (`arm.TASKS`) maps its task ids to modes. All modes' layouts are computed
and the episode's mode is selected, so a batch mixing modes runs one program.
Lengths in m; the arm base is at the origin, the workspace lies along +x.

Shaping terms (pretraining rewards), with d distances in m:
  reach = 1 - tanh(|grip - block| / 0.1)        (hand near the block)
  place = 1 - tanh(|block - goal| / s)          (block near the goal; s = place_scale,
                                                 0.1 unless the config's place_scale sets it)
  rise  = clip((z_block - z_start) / (z_goal - z_start), 0, 1)
Pretraining rewards are 0.25*reach + 0.75*(place or rise) + success (at most
2 per step), plus grasp_bonus*grasp when the config's grasp_bonus > 0 (default 0:
no such term), grasp = 1 while at least two of the hand's three fingers touch the
block (a pinch; the palm does not count); transfer rewards are given below per family.

springwall (`arm_springwall.xml`): modes spring, wall, springwall.
  Reset: a centre c ~ U([0.42, 0.58] x [-0.15, 0.15]) and a direction u at a
  uniform angle; block at c - 0.13 u (uniform yaw), goal at c + 0.13 u on the
  floor. spring (spring, springwall): force -20 N/m (p - p_start) - 1 N s/m v on
  the block, applied every substep. wall (wall, springwall): a 16 cm x 6 cm
  wall through c, perpendicular to u. Success: |block - goal| < 0.05.
  Reward: spring/wall shaped (reach, place); springwall sparse (success).
lwall (`arm_lwall.xml`): modes push, lift, lwall.
  push: block ~ U([0.35, 0.65] x [-0.2, 0.2]), goal 0.12-0.25 m away in a uniform
  direction, redrawn until it lies in that box (LWall.push_goal), on the floor;
  success |block - goal| < 0.05.
  lift: block as push; goal 0.15 above the block's start (z = 0.15); success
  z_block >= z_goal - 0.025; shaped with rise. lwall: goal at the workspace
  centre (0.5, 0) inside the corner of an L-shaped wall (walls on its +x and
  +y sides), block on a ring of radius 0.2 around it at a uniform angle;
  sparse reward, success |block - goal| < 0.05.
railpush (`arm_railpush.xml`): modes raillift, tablepush, railpush.
  Table: top at z = 0.12, centre (0.5, 0.2), 28 x 24 cm. Rail at (0.5, 0.04),
  along the table's -y side (fixed: see arm_railpush.xml); it releases the
  block (eq_active off) once the block's centre reaches z = 0.15 (its bottom
  5 mm above the table top).
  raillift: no table; block on the rail, resting on the floor, axis-aligned;
  goal 0.16 above the rail's foot; success z_block >= 0.15 (the release
  height); shaped with rise.
  tablepush: no rail; block on the table 6-9 cm from its centre (uniform
  angle and yaw); goal the table centre; success |xy - centre| < 0.05 with the
  block on the table top; shaped with place.
  railpush: table and rail; goal the table centre; reward
  success + 0.5 (1 - tanh(|block - goal| / 0.2)) (shaped by the distance to the
  table centre); success as tablepush. Extra controller-only feature: 1 once
  the rail has released the block.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

BLOCK_HALF = 0.025
PARK = (0.0, 0.0, -2.0)  # where unused props wait: below the floor, out of reach
BQ = 9  # block qpos address (after the 9 robot joints)
# observation slices used by rewards
GRIP, BLOCK, GOAL = slice(18, 21), slice(21, 24), slice(31, 34)


def yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])


def tolerance(dist: jax.Array, scale: float) -> jax.Array:
    return 1.0 - jnp.tanh(dist / scale)


def pick(mode: jax.Array, *layouts):
    """Select the `mode`-th of several pytrees of equal structure."""
    return jax.tree.map(lambda *xs: jnp.stack(xs)[mode], *layouts)


def _uniform(key, lo, hi):
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    return jax.random.uniform(key, lo.shape, minval=lo, maxval=hi)


class Family:
    """Base: a scene, its members (modes) and their shared machinery."""

    scene: str = ""
    modes: tuple[str, ...] = ()
    thresholds: dict[str, float] = {}
    metric_names: tuple[str, ...] = ("success", "goal_distance")
    place_scale: float = 0.1  # m: tanh length scale of the pretraining rewards' place term
    grasp_bonus: float = 0.0  # the pretraining rewards' grasp term's weight (0: no grasp term)

    def __init__(self, mj_model: mujoco.MjModel, place_scale: float | None = None, grasp_bonus: float | None = None):
        if place_scale is not None:
            if not (isinstance(place_scale, (int, float)) and np.isfinite(place_scale) and place_scale > 0):
                raise ValueError(f"place_scale must be a positive length in m, got {place_scale!r}")
            self.place_scale = float(place_scale)
        if grasp_bonus is not None:
            if not (isinstance(grasp_bonus, (int, float)) and np.isfinite(grasp_bonus) and grasp_bonus >= 0):
                raise ValueError(f"grasp_bonus must be a finite number >= 0, got {grasp_bonus!r}")
            self.grasp_bonus = float(grasp_bonus)
        self.block_body = mj_model.body("block").id
        # finger (0, 1, 2) of each geom: prox_i and tip_i of finger i; -1 for every other geom
        finger = np.full(mj_model.ngeom, -1, np.int32)
        for i in range(3):
            for part in ("prox", "tip"):
                finger[mj_model.geom(f"{part}_{i + 1}").id] = i
        self.finger_of_geom = jnp.asarray(finger)
        self.is_block = jnp.asarray(mj_model.geom_bodyid == self.block_body)
        self.mocap = {
            mj_model.body(i).name: int(mj_model.body_mocapid[i]) for i in range(mj_model.nbody)
            if mj_model.body_mocapid[i] >= 0
        }

    def _write(self, data: mjx.Data, block_pos, block_quat, mocap: dict, eq_active=None) -> mjx.Data:
        qpos = data.qpos.at[BQ : BQ + 3].set(block_pos).at[BQ + 3 : BQ + 7].set(block_quat)
        mocap_pos, mocap_quat = data.mocap_pos, data.mocap_quat
        for name, (pos, quat) in mocap.items():
            mocap_pos = mocap_pos.at[self.mocap[name]].set(pos)
            mocap_quat = mocap_quat.at[self.mocap[name]].set(quat)
        data = data.replace(qpos=qpos, mocap_pos=mocap_pos, mocap_quat=mocap_quat)
        return data if eq_active is None else data.replace(eq_active=eq_active)

    def place(self, data: mjx.Data, key: jax.Array, mode: jax.Array) -> mjx.Data:
        raise NotImplementedError

    def before_substep(self, data: mjx.Data, mode: jax.Array) -> mjx.Data:
        return data

    def table_touch(self, data: mjx.Data) -> jax.Array:
        return jnp.zeros((), jnp.float32)

    def extras(self, data: mjx.Data, mode: jax.Array) -> jax.Array:
        return jnp.zeros((0,), jnp.float32)

    def evaluate(self, data, obs, mode, touch):
        raise NotImplementedError

    @staticmethod
    def _shaped(obs, progress, success):
        reach = tolerance(jnp.linalg.norm(obs[GRIP] - obs[BLOCK]), 0.1)
        return 0.25 * reach + 0.75 * progress + success

    def grasped(self, data: mjx.Data) -> jax.Array:
        """1.0 while at least two different fingers touch the block (a contact of distance < 0
        between the block and a finger's prox or tip geom), else 0.0."""
        contact = data._impl.contact  # MJX (JAX impl) contact slots: static geom pairs, dist < 0 = touching
        g1, g2 = contact.geom[:, 0], contact.geom[:, 1]
        other = jnp.where(self.is_block[g1], g2, jnp.where(self.is_block[g2], g1, -1))
        finger = jnp.where(other >= 0, self.finger_of_geom[jnp.maximum(other, 0)], -1)
        touching = (contact.dist < 0) & (finger >= 0)
        fingers = jnp.stack([jnp.any(touching & (finger == i)) for i in range(3)])
        return (jnp.sum(fingers) >= 2).astype(jnp.float32)

    def _pretrain_reward(self, data, obs, progress, success):
        """`_shaped`, plus grasp_bonus * `grasped` when the bonus is on (when off, the program has no
        grasp term at all)."""
        shaped = self._shaped(obs, progress, success)
        return shaped + self.grasp_bonus * self.grasped(data) if self.grasp_bonus else shaped


_IDENT = jnp.array([1.0, 0.0, 0.0, 0.0])


class SpringWall(Family):
    scene = "arm_springwall.xml"
    modes = ("spring", "wall", "springwall")
    thresholds = {"success_radius": 0.05, "spring_stiffness": 20.0, "spring_damping": 1.0}
    half_span = 0.13

    def place(self, data, key, mode):
        k_c, k_dir, k_yaw = jax.random.split(key, 3)
        centre = _uniform(k_c, (0.42, -0.15), (0.58, 0.15))
        theta = jax.random.uniform(k_dir, (), minval=-jnp.pi, maxval=jnp.pi)
        u = jnp.stack([jnp.cos(theta), jnp.sin(theta)])
        start = jnp.append(centre - self.half_span * u, BLOCK_HALF)
        goal = jnp.append(centre + self.half_span * u, BLOCK_HALF)
        spring_on = mode != 1
        wall_on = mode != 0
        wall = jnp.where(wall_on, jnp.append(centre, 0.0), jnp.asarray(PARK))
        anchor = jnp.where(spring_on, start, jnp.asarray(PARK))
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        mocap = {"goal": (goal, _IDENT), "wall": (wall, yaw_quat(theta)), "anchor": (anchor, _IDENT)}
        return self._write(data, start, yaw_quat(yaw), mocap)

    def before_substep(self, data, mode):
        """The spring: a per-env force towards the anchor (the block's start)."""
        anchor = data.mocap_pos[self.mocap["anchor"]]
        pos, vel = data.qpos[BQ : BQ + 3], data.qvel[BQ : BQ + 3]
        on = (mode != 1).astype(jnp.float32)
        force = -on * (self.thresholds["spring_stiffness"] * (pos - anchor) + self.thresholds["spring_damping"] * vel)
        return data.replace(xfrc_applied=data.xfrc_applied.at[self.block_body, :3].set(force))

    def evaluate(self, data, obs, mode, touch):
        dist = jnp.linalg.norm(obs[BLOCK] - obs[GOAL])
        success = (dist < self.thresholds["success_radius"]).astype(jnp.float32)
        shaped = self._pretrain_reward(data, obs, tolerance(dist, self.place_scale), success)
        reward = jnp.where(mode == 2, success, shaped)
        return reward, {"success": success, "goal_distance": dist}


class LWall(Family):
    scene = "arm_lwall.xml"
    modes = ("push", "lift", "lwall")
    thresholds = {"success_radius": 0.05, "lift_height": 0.15, "lift_tolerance": 0.025, "ring_radius": 0.2}
    centre = (0.5, 0.0)
    region = ((0.35, -0.2), (0.65, 0.2))
    push_range = (0.12, 0.25)  # m: the push goal's distance from the block
    push_candidates = 32

    def place(self, data, key, mode):
        k_b, k_r, k_phi, k_ring, k_yaw = jax.random.split(key, 5)
        block = _uniform(k_b, *self.region)
        push_goal = self.push_goal(block, k_r, k_phi)
        c = jnp.asarray(self.centre)
        psi = jax.random.uniform(k_ring, (), minval=-jnp.pi, maxval=jnp.pi)
        ring = c + self.thresholds["ring_radius"] * jnp.stack([jnp.cos(psi), jnp.sin(psi)])
        h = self.thresholds["lift_height"]
        start, goal = pick(
            mode,
            (block, jnp.append(push_goal, BLOCK_HALF)),
            (block, jnp.append(block, h)),
            (ring, jnp.append(c, BLOCK_HALF)),
        )
        lwall = jnp.where(mode == 2, jnp.append(c, 0.0), jnp.asarray(PARK))
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        mocap = {"goal": (goal, _IDENT), "lwall": (lwall, _IDENT)}
        return self._write(data, jnp.append(start, BLOCK_HALF), yaw_quat(yaw), mocap)

    @classmethod
    def region_bounds(cls):
        """`region`'s lower and upper xy corners as arrays (2,)."""
        return jnp.asarray(cls.region[0]), jnp.asarray(cls.region[1])

    @classmethod
    def push_draws(cls, block, k_r, k_phi, n):
        """n goal candidates (n, 2) for a block at `block` (xy): distance ~ U(push_range), uniform
        angle; and which of them lie in `region` (n,)."""
        lo, hi = cls.region_bounds()
        r = jax.random.uniform(k_r, (n,), minval=cls.push_range[0], maxval=cls.push_range[1])
        phi = jax.random.uniform(k_phi, (n,), minval=-jnp.pi, maxval=jnp.pi)
        goals = block + r[:, None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
        return goals, jnp.all((goals >= lo) & (goals <= hi), axis=-1)

    @classmethod
    def push_goal(cls, block, k_r, k_phi):
        """The push goal: the first of push_candidates draws (`push_draws`) that lies in `region`;
        if none does (p ≈ 3e-6 by Monte Carlo, experiments/repro/pushgoal.py), the first, clipped
        to it. (Clipping every draw, as before session 23, left 59% of goals on the box's edge:
        28% nearer than 0.12 m and 5% within the success radius, a push solved at reset.)"""
        goals, inside = cls.push_draws(block, k_r, k_phi, cls.push_candidates)
        first = jnp.argmax(inside)  # 0 when none is inside
        return jnp.where(inside.any(), goals[first], jnp.clip(goals[0], *cls.region_bounds()))

    def evaluate(self, data, obs, mode, touch):
        block, goal = obs[BLOCK], obs[GOAL]
        dist = jnp.linalg.norm(block - goal)
        at_goal = dist < self.thresholds["success_radius"]
        lifted = block[2] >= goal[2] - self.thresholds["lift_tolerance"]
        success = jnp.where(mode == 1, lifted, at_goal).astype(jnp.float32)
        rise = jnp.clip((block[2] - BLOCK_HALF) / (goal[2] - BLOCK_HALF), 0.0, 1.0)
        shaped = self._pretrain_reward(data, obs, jnp.where(mode == 1, rise, tolerance(dist, self.place_scale)), success)
        reward = jnp.where(mode == 2, success, shaped)
        return reward, {"success": success, "goal_distance": dist}


class RailPush(Family):
    scene = "arm_railpush.xml"
    modes = ("raillift", "tablepush", "railpush")
    thresholds = {
        "success_radius": 0.05,
        "table_top": 0.12,
        "release_height": 0.15,
        "lift_height": 0.16,
    }
    table_centre = (0.5, 0.2)
    rail_xy = (0.5, 0.04)
    metric_names = ("success", "goal_distance", "table_contact")

    def __init__(self, mj_model, place_scale: float | None = None, grasp_bonus: float | None = None):
        super().__init__(mj_model, place_scale, grasp_bonus)
        table = mj_model.geom("table").id
        robot_bodies = {mj_model.body(n).id for n in ("b_1", "b_2", "b_3", "b_4", "b_5", "b_6")}
        robot_bodies |= {b for b in range(mj_model.nbody) if mj_model.body(b).name.startswith("b_finger")}
        self.is_table = jnp.asarray(np.arange(mj_model.ngeom) == table)
        self.is_robot = jnp.asarray(np.isin(mj_model.geom_bodyid, list(robot_bodies)))

    def place(self, data, key, mode):
        k_r, k_phi, k_yaw = jax.random.split(key, 3)
        top, c = self.thresholds["table_top"], jnp.asarray(self.table_centre)
        rail_xy = jnp.asarray(self.rail_xy)
        r = jax.random.uniform(k_r, (), minval=0.06, maxval=0.09)
        phi = jax.random.uniform(k_phi, (), minval=-jnp.pi, maxval=jnp.pi)
        on_table = c + r * jnp.stack([jnp.cos(phi), jnp.sin(phi)])
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        on_rail = mode != 1
        block = jnp.where(on_rail, jnp.append(rail_xy, BLOCK_HALF), jnp.append(on_table, top + BLOCK_HALF))
        quat = jnp.where(on_rail, _IDENT, yaw_quat(yaw))  # the weld holds the carriage's (world) orientation
        goal = jnp.where(
            mode == 0, jnp.append(rail_xy, self.thresholds["lift_height"]), jnp.append(c, top + BLOCK_HALF)
        )
        table = jnp.where(mode != 0, jnp.append(c, top / 2), jnp.asarray(PARK))
        rail = jnp.where(on_rail, jnp.append(rail_xy, 0.0), jnp.asarray(PARK))
        mocap = {"goal": (goal, _IDENT), "table": (table, _IDENT), "rail": (rail, _IDENT)}
        # the carriage starts level with the block (its slide coordinate is 0 at the rail's foot)
        return self._write(data, block, quat, mocap, eq_active=jnp.reshape(on_rail, (1,)))

    def before_substep(self, data, mode):
        """The rail lets the block go once it reaches table height (and never takes it back)."""
        below = data.qpos[BQ + 2] < self.thresholds["release_height"]
        return data.replace(eq_active=data.eq_active & below)

    def table_touch(self, data):
        contact = data._impl.contact  # MJX (JAX impl) contact slots: static geom pairs, dist < 0 = touching
        g1, g2 = contact.geom[:, 0], contact.geom[:, 1]
        pair = (self.is_table[g1] & self.is_robot[g2]) | (self.is_table[g2] & self.is_robot[g1])
        return jnp.any(pair & (contact.dist < 0)).astype(jnp.float32)

    def extras(self, data, mode):
        return 1.0 - data.eq_active[:1].astype(jnp.float32)

    def evaluate(self, data, obs, mode, touch):
        block, goal = obs[BLOCK], obs[GOAL]
        dist = jnp.linalg.norm(block - goal)
        top = self.thresholds["table_top"]
        on_table = (jnp.linalg.norm(block[:2] - goal[:2]) < self.thresholds["success_radius"]) & (
            block[2] > top + BLOCK_HALF - 0.01
        )
        lifted = block[2] >= self.thresholds["release_height"]
        success = jnp.where(mode == 0, lifted, on_table).astype(jnp.float32)
        rise = jnp.clip((block[2] - BLOCK_HALF) / (goal[2] - BLOCK_HALF), 0.0, 1.0)
        shaped = self._pretrain_reward(data, obs, jnp.where(mode == 0, rise, tolerance(dist, self.place_scale)), success)
        reward = jnp.where(mode == 2, success + 0.5 * tolerance(dist, 0.2), shaped)
        return reward, {"success": success, "goal_distance": dist, "table_contact": touch}


FAMILIES = {"springwall": SpringWall, "lwall": LWall, "railpush": RailPush}
