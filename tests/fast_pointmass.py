"""A pure-JAX twin of the point mass family for the tests of the trainer's own logic.

The learner's, checkpoint, pipeline, fault and multi-device tests (tests/test_learner.py,
tests/test_checkpoint.py, tests/test_pipeline.py, tests/soak.py, tests/test_parallel.py) check the
trainer — one trace per run, sweeps, gates, bfloat16, folded biases, the tuned α3, checkpoints,
resume, transfer, export, kills, sharding — not the physics, yet each of their programs holds the
env step: on 2 CPU cores an MJX point-mass step is ~11 s of a tiny chunk's ~31 s compile (the slide
limits' constraint solver about half of it) and ~3 s of its tracing. This twin (the idea of Brax's
``fast`` env) keeps the point mass's tasks (left-right, and the sequence transfer task, as the
family ``fast-pointmass``), goals, rewards, observation, action and episodes, and integrates the
same 2-D mass in closed form: MuJoCo's Euler step with implicit damping (v' = (v + h·gear·u/m) /
(1 + h·damping/m), q' = q + h·v'), with the arena's edge a hard clamp where MuJoCo has soft joint
limits. tests/test_envs.py checks it against MuJoCo's own step. Processes import it through
SKILL_MJX_TASK_MODULES, as a task of one's own.

The MJX point mass itself trains in the end-to-end learning test and the API, explore and plot
tests, and its whole state goes through a checkpoint in tests/test_checkpoint.py.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from skill_mjx import envs
from skill_mjx.envs.base import State
from skill_mjx.envs.pointmass import TASKS, PointMass, PointMassSequence

NAME, SEQUENCE, FAMILY = "fast-pointmass-leftright", "fast-pointmass-sequence", "fast-pointmass"
ENV = {"SKILL_MJX_TASK_MODULES": str(Path(__file__).resolve())}  # what a started process needs to find the twin


@struct.dataclass
class Point:
    """The physics state: what the wrappers' non-finite guard reads (qpos, qvel), and the point
    mass's actuator activations, zero-size as in its MJX Data (no stateful actuators): the trainer's
    state then holds a zero-size leaf, as it does with MJX (32 of them there), which sharding and
    checkpoints must carry through."""

    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array


class _Twin:
    """The physics of the twin; tasks, goals, rewards and success are the point mass's own. Its
    constants are read off the point mass's scene (timestep, gear, damping, mass, joint range) and
    its task (substeps)."""

    def __init__(self, *args):
        super().__init__(*args)
        m = self.mj_model
        self._h, self._edge = float(m.opt.timestep), float(m.jnt_range[0, 1])
        self._gear, self._damping = float(m.actuator_gear[0, 0]), float(m.dof_damping[0])
        self._mass = float(m.body_mass[m.jnt_bodyid[0]])

    def _fresh(self, key: jax.Array, task: jax.Array | None) -> State:
        """PointMass.reset without MJX: the task drawn or given, the mass near the centre, at rest."""
        k_task, k_pos = jax.random.split(key)
        if task is None:
            task = jax.random.randint(k_task, (), 0, self.num_tasks)
        qpos = jax.random.uniform(k_pos, (2,), minval=-1.0, maxval=1.0) * self.spec.start_noise
        data = Point(qpos, jnp.zeros((2,)), jnp.zeros((0,)))
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=data, obs=self._obs(data), reward=zero, done=zero, metrics={"success": zero},
                     info={"task": jnp.asarray(task, jnp.int32)})

    def step(self, state: State, action: jax.Array) -> State:
        h, edge, mass = self._h, self._edge, self._mass
        force = self._gear * jnp.clip(action, -1.0, 1.0)

        def substep(_, qv):
            q, v = qv
            v = (v + h * force / mass) / (1.0 + h * self._damping / mass)
            q = q + h * v
            return jnp.clip(q, -edge, edge), jnp.where(jnp.abs(q) >= edge, 0.0, v)

        q, v = jax.lax.fori_loop(0, self.spec.substeps, substep, (state.pipeline_state.qpos, state.pipeline_state.qvel))
        data = Point(q, v, state.pipeline_state.act)
        success, info = self._success(state, q)
        return state.replace(pipeline_state=data, obs=self._obs(data), reward=self._reward(state, q, success),
                             done=jnp.zeros((), jnp.float32), metrics={"success": success}, info=info)


class FastPointMass(_Twin, PointMass):
    def __init__(self):
        super().__init__(TASKS["pointmass-leftright"])
        self.name = NAME

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        return self._fresh(key, task)


class FastPointMassSequence(_Twin, PointMassSequence):
    """The transfer task pointmass-sequence (left goal, then right; the phase flag an extra)."""

    def __init__(self):
        super().__init__()
        self.name = SEQUENCE

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        state = self._fresh(key, jnp.zeros((), jnp.int32))
        return state.replace(info=dict(state.info, extras=jnp.zeros((1,), jnp.float32)))


if NAME not in envs.names():
    envs.register(NAME, FastPointMass)
    envs.register(SEQUENCE, FastPointMassSequence)
    envs.register_family(FAMILY, NAME, SEQUENCE)
