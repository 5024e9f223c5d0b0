"""Force-controlled 2-D point mass with sparse goal rewards (paper §6.1, A.6).

All point-mass tasks share one scene (`envs_xml/pointmass.xml`) and one MJX
model; a task is a set of goal discs. Reward: 1 for every step the mass is
inside one of its task's goals, 0 elsewhere (sparse). ``success`` is 1 on a
step where the mass is inside a goal of its task.

Observation (4): x, y, vx, vy. Action (2): forces in [-1, 1] (gear 2 N).
Control step 0.05 s = 5 physics steps of 0.01 s; episodes last 50 steps.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from skill_mjx.envs.base import State
from skill_mjx.envs.scene import load_model, physics_step

GOAL_DISTANCE = 0.6
GOAL_RADIUS = 0.15
UP, RIGHT, DOWN, LEFT = [(0.0, GOAL_DISTANCE), (GOAL_DISTANCE, 0.0), (0.0, -GOAL_DISTANCE), (-GOAL_DISTANCE, 0.0)]


@dataclasses.dataclass(frozen=True)
class PointMassTask:
    """goals[t] lists the goal centres of task t (each task may have several)."""

    name: str
    task_names: tuple[str, ...]
    goals: tuple[tuple[tuple[float, float], ...], ...]
    episode_length: int = 50
    substeps: int = 5
    start_noise: float = 0.02
    reward: str = "flat"  # "flat": 1 inside a goal disc; "cone": 1 - d/radius inside (peaks at the centre)

    def __post_init__(self):
        if self.reward not in ("flat", "cone"):
            raise ValueError(f"point-mass reward must be 'flat' or 'cone', got {self.reward!r}")


TASKS = {
    "pointmass-4goal": PointMassTask("pointmass-4goal", ("any-of-4",), ((UP, RIGHT, DOWN, LEFT),)),
    "pointmass-4task-dup": PointMassTask(
        "pointmass-4task-dup", ("up", "right", "up-again", "left"), ((UP,), (RIGHT,), (UP,), (LEFT,))
    ),
    "pointmass-leftright": PointMassTask("pointmass-leftright", ("left", "right"), ((LEFT,), (RIGHT,))),
}


class PointMass:
    """One point-mass task family member; see module docstring."""

    obs_size = 4
    action_size = 2

    def __init__(self, spec: PointMassTask):
        self.spec = spec
        self.name = spec.name
        self.task_names = spec.task_names
        self.num_tasks = len(spec.goals)
        self.episode_length = spec.episode_length
        self.mj_model = load_model("pointmass.xml")
        # on this process's device (MJX's default, jax.devices()[0], is process 0's in a multi-process run)
        self.model = mjx.put_model(self.mj_model, device=jax.local_devices()[0])
        n_max = max(len(g) for g in spec.goals)
        goals = np.zeros((self.num_tasks, n_max, 2), np.float32)
        mask = np.zeros((self.num_tasks, n_max), np.float32)
        for t, gs in enumerate(spec.goals):
            goals[t, : len(gs)] = gs
            mask[t, : len(gs)] = 1.0
        self.goals, self.goal_mask = jnp.asarray(goals), jnp.asarray(mask)  # [T, G, 2], [T, G]
        self.goal_radius = GOAL_RADIUS

    def _obs(self, data: mjx.Data) -> jax.Array:
        return jnp.concatenate([data.qpos[:2], data.qvel[:2]])

    def in_goal(self, pos: jax.Array, task: jax.Array) -> jax.Array:
        dist = jnp.linalg.norm(self.goals[task] - pos, axis=-1)  # [G]
        return jnp.any((dist < self.goal_radius) & (self.goal_mask[task] > 0))

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        k_task, k_pos = jax.random.split(key)
        if task is None:
            task = jax.random.randint(k_task, (), 0, self.num_tasks)
        data = mjx.make_data(self.model)
        qpos = jax.random.uniform(k_pos, (2,), minval=-1.0, maxval=1.0) * self.spec.start_noise
        # No mjx.forward: the observation reads qpos/qvel only and mjx.step runs forward first
        # (the auto-reset builds a fresh state every step, so this is on the hot path).
        data = data.replace(qpos=qpos)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=data,
            obs=self._obs(data),
            reward=zero,
            done=zero,
            metrics={"success": zero},
            info={"task": jnp.asarray(task, jnp.int32)},
        )

    def step(self, state: State, action: jax.Array) -> State:
        data = physics_step(self.model, state.pipeline_state, jnp.clip(action, -1.0, 1.0), self.spec.substeps)
        success, info = self._success(state, data.qpos[:2])
        return state.replace(
            pipeline_state=data,
            obs=self._obs(data),
            reward=self._reward(state, data.qpos[:2], success),
            done=jnp.zeros((), jnp.float32),
            metrics={"success": success},
            info=info,
        )

    def _success(self, state: State, pos: jax.Array) -> tuple[jax.Array, dict]:
        """(success of this step, the next info)."""
        return self.in_goal(pos, state.info["task"]).astype(jnp.float32), state.info

    def _reward(self, state: State, pos: jax.Array, success: jax.Array) -> jax.Array:
        """Sparse: zero outside the task's goals; inside, 1 ("flat") or 1 - d/radius ("cone")."""
        if self.spec.reward == "flat":
            return success
        task = state.info["task"]
        dist = jnp.linalg.norm(self.goals[task] - pos, axis=-1)
        dist = jnp.where(self.goal_mask[task] > 0, dist, jnp.inf).min()
        return jnp.maximum(0.0, 1.0 - dist / self.goal_radius)


class PointMassSequence(PointMass):
    """Transfer task ``pointmass-sequence``: visit the left goal, then the right one.

    Reward (sparse): 1 for each step inside the right goal after the left goal
    was visited; ``success`` is 1 on such a step. The phase flag (left goal
    visited) is an extra only the high-level controller sees
    (``info['extras']``), so the skills' observation space is unchanged.
    Episodes last 100 steps.
    """

    extras_size = 1

    def __init__(self):
        super().__init__(PointMassTask("pointmass-sequence", ("left-then-right",), ((LEFT,),), episode_length=100))
        self.right = jnp.asarray(RIGHT)
        self.left = jnp.asarray(LEFT)

    def _inside(self, pos, centre):
        return jnp.linalg.norm(pos - centre) < self.goal_radius

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        state = super().reset(key, jnp.zeros((), jnp.int32))
        info = dict(state.info, extras=jnp.zeros((1,), jnp.float32))
        return state.replace(info=info)

    def _success(self, state: State, pos: jax.Array) -> tuple[jax.Array, dict]:
        phase = jnp.maximum(state.info["extras"][0], self._inside(pos, self.left).astype(jnp.float32))
        success = (phase * self._inside(pos, self.right)).astype(jnp.float32)
        return success, dict(state.info, extras=phase[None])
