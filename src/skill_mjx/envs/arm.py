"""Jaco-like arm manipulation tasks in MJX (paper §6.2, A.7.1).

Robot and scenes: `envs_xml/arm_robot.xml` (a 6-joint arm with a 3-finger hand
after the Kinova JACO2, capsule collision shapes, torque motors on all 9
joints, a free 5 cm block, a goal marker) included by one scene per family:
`arm_springwall.xml`, `arm_lwall.xml`, `arm_railpush.xml`. A family's tasks
share one MJX model; each episode switches the props through `Data`
(`mocap_pos`/`mocap_quat` place or park the walls, table and rail,
`eq_active` holds the block on the rail, the spring is a per-env force on the
block). The reset distributions, rewards and success thresholds of each task
live in `arm_tasks.py`; docs/arm-tasks.md describes them all.

Observation (34), in the paper's order (A.7.1):
  [0:6]   joint angles (qpos)           [6:12]  joint velocities (qvel)
  [12:15] finger angles                  [15:18] finger velocities
  [18:21] end-effector position: the `grip` site (`site_xpos`, i.e. from the
          kinematics of the last substep's start, one 5 ms substep behind qpos)
  [21:24] block position (qpos)          [24:28] block quaternion (qpos, w x y z)
  [28:31] block linear velocity (world frame, qvel)
  [31:34] goal position (`mocap_pos` of the `goal` body)
Action (9): torques in [-1, 1], scaled by the motors' gear to 30.5 N m (joints
1-3), 6.8 N m (joints 4-6) and 1 N m (fingers).

Control step 0.02 s = 4 physics steps of 0.005 s. `reset` is cheap on purpose
(the auto-reset wrapper calls it every step): it starts from an `mjx.Data`
computed once at construction (arm at its home pose, on CPU with
`mujoco.mj_forward`) and writes only qpos/qvel/mocap/eq_active; the arm always
starts at the home pose, so the end-effector position of that precomputed Data
is exact. Derived fields of a reset Data (xpos, contacts, ...) other than the
end effector are those of the home layout until the first `mjx.step`
recomputes them; call `mjx.forward` on it where they matter (rendering does).

Metrics per step: ``success`` (0/1), ``goal_distance`` (block to goal, m) and,
on railpush tasks, ``table_contact`` (1 where any arm geom touched the table
during the step's substeps).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from skill_mjx.envs import arm_tasks
from skill_mjx.envs.base import State
from skill_mjx.envs.scene import load_model, mjx_step

# Home pose: grip site at (0.45, 0, 0.22), hand pointing down, fingers open
# (solved once by damped least squares on the scene; see docs/arm-tasks.md).
HOME_QPOS = (-0.1807, 2.5615, 4.7953, 2.8561, 1.0618, 1.2325, 0.3, 0.3, 0.3)
SUBSTEPS = 4
ARM_DOF = 6
HAND_DOF = 3
BLOCK_QPOS = 9  # the block's free joint follows the 9 robot joints (qpos 9..15, qvel 9..14)


@dataclasses.dataclass(frozen=True)
class ArmTask:
    """A registered arm task: which family members (modes) its task ids run.

    modes[t] names the family member run by task id t (e.g. ("spring", "wall")
    for a pretraining task, ("springwall",) for the transfer task).
    """

    name: str
    family: str
    task_names: tuple[str, ...]
    modes: tuple[str, ...]
    episode_length: int = 200
    extras_size: int = 0


TASKS = {
    "springwall-pretrain": ArmTask("springwall-pretrain", "springwall", ("spring", "wall"), ("spring", "wall")),
    "springwall-transfer": ArmTask(
        "springwall-transfer", "springwall", ("spring_and_wall",), ("springwall",), episode_length=200
    ),
    "lwall-pretrain": ArmTask("lwall-pretrain", "lwall", ("push", "lift"), ("push", "lift")),
    "lwall-transfer": ArmTask("lwall-transfer", "lwall", ("around_lwall",), ("lwall",), episode_length=250),
    "railpush-pretrain": ArmTask(
        "railpush-pretrain", "railpush", ("raillift", "tablepush"), ("raillift", "tablepush")
    ),
    "railpush-transfer": ArmTask(
        "railpush-transfer", "railpush", ("lift_then_push",), ("railpush",), episode_length=300, extras_size=1
    ),
}
FAMILY_NAMES = ("springwall", "lwall", "railpush")


@dataclasses.dataclass(frozen=True)
class Scene:
    """What every task of one family shares: the compiled model and its start Data."""

    mj_model: mujoco.MjModel
    model: mjx.Model
    data0: mjx.Data
    family: arm_tasks.Family


@functools.lru_cache(maxsize=None)
def family_scene(family: str) -> Scene:
    """Load (once per process) a family's scene, its MJX model and home-pose Data."""
    fam = arm_tasks.FAMILIES[family]
    mj_model = load_model(fam.scene)
    mj_data = mujoco.MjData(mj_model)
    mj_data.qpos[: len(HOME_QPOS)] = HOME_QPOS
    mujoco.mj_forward(mj_model, mj_data)
    device = jax.local_devices()[0]  # MJX's default is jax.devices()[0]: another process's in a multi-process run
    model = mjx.put_model(mj_model, impl="jax", device=device)
    data0 = mjx.put_data(mj_model, mj_data, impl="jax", device=device)
    return Scene(mj_model, model, data0, fam(mj_model))


class ArmEnv:
    """One arm task (a family's pretraining or transfer task); see module docstring."""

    obs_size = 34
    action_size = ARM_DOF + HAND_DOF

    def __init__(self, spec: ArmTask, substeps: int = SUBSTEPS, place_scale: float | None = None,
                 grasp_bonus: float | None = None):
        self.spec = spec
        self.name = spec.name
        self.family_name = spec.family
        self.task_names = spec.task_names
        self.num_tasks = len(spec.modes)
        self.episode_length = spec.episode_length
        self.extras_size = spec.extras_size
        self.substeps = int(substeps)
        scene = family_scene(spec.family)
        self.mj_model, self.model, self.data0, self.family = scene.mj_model, scene.model, scene.data0, scene.family
        if place_scale is not None or grasp_bonus is not None:  # the pretraining rewards' options (arm_tasks)
            self.family = type(scene.family)(self.mj_model, place_scale=place_scale, grasp_bonus=grasp_bonus)
        # mode id (index into the family's members) of each task id
        self.task_mode = jnp.asarray([self.family.modes.index(m) for m in spec.modes], jnp.int32)
        for key, value in self.family.thresholds.items():  # success thresholds, e.g. env.success_radius
            setattr(self, key, value)
        self.grip_site = self.mj_model.site("grip").id
        self.goal_mocap = int(self.mj_model.body_mocapid[self.mj_model.body("goal").id])
        self.control_dt = float(self.mj_model.opt.timestep) * self.substeps

    def observe(self, data: mjx.Data) -> jax.Array:
        """The 34-dim observation of `data` (layout in the module docstring)."""
        qpos, qvel, b = data.qpos, data.qvel, BLOCK_QPOS
        return jnp.concatenate(
            [
                qpos[:ARM_DOF],
                qvel[:ARM_DOF],
                qpos[ARM_DOF:b],
                qvel[ARM_DOF:b],
                data.site_xpos[self.grip_site],
                qpos[b : b + 3],
                qpos[b + 3 : b + 7],
                qvel[b : b + 3],
                data.mocap_pos[self.goal_mocap],
            ]
        )

    def _extras(self, data: mjx.Data, mode: jax.Array) -> jax.Array:
        return self.family.extras(data, mode)[: self.extras_size]

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        """A new episode; the task id is given (evaluation) or drawn uniformly."""
        k_task, k_layout = jax.random.split(key)
        if task is None:
            task = jax.random.randint(k_task, (), 0, self.num_tasks, dtype=jnp.int32)
        task = jnp.asarray(task, jnp.int32)
        mode = self.task_mode[task]
        data = self.family.place(self.data0, k_layout, mode)
        zero = jnp.zeros((), jnp.float32)
        metrics = {k: zero for k in (*self.family.metric_names, "grasped")}
        return State(
            pipeline_state=data,
            obs=self.observe(data),
            reward=zero,
            done=zero,
            metrics=metrics,
            info={"task": task, "extras": self._extras(data, mode)},
        )

    def physics(self, data: mjx.Data, action: jax.Array, mode: jax.Array) -> tuple[mjx.Data, jax.Array]:
        """`substeps` physics steps under `action`; returns the Data and the step's
        arm-table contact flag (0/1; always 0 without a table)."""
        data = data.replace(ctrl=jnp.clip(action, -1.0, 1.0))

        def substep(_, carry):
            d, touch = carry
            d = self.family.before_substep(d, mode)
            d = mjx_step(self.model, d)
            return d, jnp.maximum(touch, self.family.table_touch(d))

        return jax.lax.fori_loop(0, self.substeps, substep, (data, jnp.zeros((), jnp.float32)))

    def step(self, state: State, action: jax.Array) -> State:
        mode = self.task_mode[state.info["task"]]
        data, touch = self.physics(state.pipeline_state, action, mode)
        obs = self.observe(data)
        reward, metrics = self.family.evaluate(data, obs, mode, touch)
        metrics = {**metrics, "grasped": self.family.grasped(data)}  # two fingers on the block (logged as env/grasped)
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=reward,
            done=jnp.zeros((), jnp.float32),
            metrics=metrics,
            info={**state.info, "extras": self._extras(data, mode)},
        )
