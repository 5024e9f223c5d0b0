"""Arm manipulation envs: props behave, observations are what they claim, every
registered arm task runs finite through the learner-facing wrappers.

CPU compiles of the arm step are the costliest of the suite, so each family's
wrapped, vmapped step is compiled once (module-scoped cache) and shared: it is
the step of an env that runs every mode of the family (task id = mode index;
the registered tasks differ from it only in which modes their ids run, their
episode length and their extras). Each registered task's ids, extras and reset
scene are checked with the task's own reset (a small program), its modes with
the shared step. The physics tests re-lay a batch's scene and step it with it.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from skill_mjx import envs
from skill_mjx.envs import arm, arm_tasks

N_ENVS = 2
ROLLOUT = 100  # steps of random actions per registered task (~30 ms each on a CI core; episodes are 200-300)
ARM_TASKS = sorted(arm.TASKS)


def family_env(family: str) -> arm.ArmEnv:
    """An env of the family that runs all of its modes (task id = mode index) with the longest
    episodes and extras of its registered tasks: one compiled step for every task of the family."""
    modes = arm_tasks.FAMILIES[family].modes
    tasks = [t for t in arm.TASKS.values() if t.family == family]
    return arm.ArmEnv(arm.ArmTask(f"{family}-all", family, modes, modes, episode_length=max(t.episode_length for t in tasks),
                                  extras_size=max(t.extras_size for t in tasks)))


class Compiled:
    """A family's all-modes env (`family_env`), wrapped and vmapped, with reset and step compiled
    ahead of time.

    Programs are traced here, in the main thread and a fixed order (so their
    text, hence their persistent-cache keys, are the same every run), and
    compiled in a thread pool (XLA releases the GIL): on a machine with free
    cores the arm programs compile side by side while the first tests run.
    """

    def __init__(self, family: str, pool: ThreadPoolExecutor):
        self.env = family_env(family)
        self.venv = envs.VmapEnv(envs.wrap(self.env), N_ENVS)
        key = jax.random.PRNGKey(0)
        tasks = jax.ShapeDtypeStruct((N_ENVS,), jnp.int32)
        state_shape = jax.eval_shape(self.venv.reset, key, tasks)
        action = jax.ShapeDtypeStruct((N_ENVS, self.env.action_size), jnp.float32)
        self._reset = pool.submit(jax.jit(self.venv.reset).lower(key, tasks).compile)
        self._step = pool.submit(jax.jit(self.venv.step).lower(state_shape, action).compile)

    def laid_out(self, seed: int, tasks):
        """A reset batch whose envs run the given task ids (= the family's modes)."""
        return self._reset.result()(jax.random.PRNGKey(seed), jnp.asarray(tasks, jnp.int32))

    def step(self, state, action):
        return self._step.result()(state, action)

    def run(self, state, steps: int, action=None):
        action = jnp.zeros((N_ENVS, 9)) if action is None else action
        for _ in range(steps):
            state = self.step(state, action)
        return state


@pytest.fixture(scope="module")
def compiled():
    """family name -> Compiled, for every arm family."""
    pool = ThreadPoolExecutor(max_workers=max(2, min(4, os.cpu_count() or 2)))
    cache = {family: Compiled(family, pool) for family in arm.FAMILY_NAMES}
    yield cache.__getitem__
    pool.shutdown(wait=True)


def _edit(state, **fields):
    """Replace Data fields of a batched state (numpy arrays, [N, ...])."""
    return state.replace(pipeline_state=state.pipeline_state.replace(**{k: jnp.asarray(v) for k, v in fields.items()}))


def _np(x):
    return np.asarray(x, np.float64)


def test_spring_pulls_block_back_to_anchor(compiled):
    c = compiled("springwall")
    state = c.laid_out(0, [0, 1])  # env 0: spring; env 1: wall (no spring), its wall parked
    d = state.pipeline_state
    qpos, mocap = _np(d.qpos).copy(), _np(d.mocap_pos).copy()
    mocap[1, c.env.family.mocap["wall"]] = arm_tasks.PARK
    start = qpos[:, 9:12].copy()
    qpos[:, 9] += 0.12  # pull both blocks 12 cm away from where they started
    state = _edit(state, qpos=qpos, mocap_pos=mocap)
    state = c.run(state, 50)  # 1 s, arm idle
    end = _np(state.pipeline_state.qpos)[:, 9:12]
    dist = np.linalg.norm(end - start, axis=-1)
    assert dist[0] < 0.05, f"spring did not pull the block back: {dist[0]:.3f} m from its anchor"
    assert abs(dist[1] - 0.12) < 0.01, f"without the spring the block moved: {dist[1]:.3f} m"


def test_wall_stops_pushed_block(compiled):
    c = compiled("springwall")
    state = c.laid_out(2, [1, 1])  # both: wall task; env 1's wall parked
    d = state.pipeline_state
    mocap = _np(d.mocap_pos).copy()
    mocap[1, c.env.family.mocap["wall"]] = arm_tasks.PARK
    start = _np(d.qpos)[:, 9:12]
    goal = mocap[:, c.env.family.mocap["goal"]]
    u = (goal - start) / np.linalg.norm(goal - start, axis=-1, keepdims=True)
    qfrc = np.zeros((N_ENVS, c.env.model.nv))
    qfrc[:, 9:12] = 1.2 * u  # push each block towards its goal, through the wall's place
    state = c.run(_edit(state, mocap_pos=mocap, qfrc_applied=qfrc), 25)
    travel = np.sum((_np(state.pipeline_state.qpos)[:, 9:12] - start) * u, axis=-1)
    face = c.env.family.half_span - 0.01 - arm_tasks.BLOCK_HALF  # wall face minus the block's half width
    assert travel[0] < face + 0.01, f"block went through the wall: {travel[0]:.3f} m (wall face at {face:.3f})"
    assert travel[0] > face - 0.03, f"block did not reach the wall: {travel[0]:.3f} m"
    assert travel[1] > 2 * c.env.family.half_span, f"without the wall the block stopped at {travel[1]:.3f} m"


def test_rail_holds_block_vertical_then_releases(compiled):
    c = compiled("railpush")
    fam = c.env.family
    state = c.laid_out(3, [0, 1])  # env 0: raillift (on the rail); env 1: tablepush (no rail)
    d = state.pipeline_state
    qpos, mocap = _np(d.qpos).copy(), _np(d.mocap_pos).copy()
    qpos[:, 0] += 1.5  # swing the idle arm away from the rail (about the base)
    qfrc = np.zeros((N_ENVS, c.env.model.nv))
    qfrc[:, 9:12] = (0.5, 0.3, 2.0)  # sideways and up (weight ~1 N)
    state = _edit(state, qpos=qpos, mocap_pos=mocap, qfrc_applied=qfrc)
    xy0, quat0 = qpos[:, 9:11].copy(), qpos[0, 12:16].copy()
    release = fam.thresholds["release_height"]
    held = []
    for _ in range(30):
        state = c.step(state, jnp.zeros((N_ENVS, 9)))
        q = _np(state.pipeline_state.qpos)
        on = bool(state.pipeline_state.eq_active[0, 0])
        if on:
            held.append((q[0, 11], np.abs(q[0, 9:11] - xy0[0]).max(), np.abs(q[0, 12:16] - quat0).max()))
    assert held and max(h[0] for h in held) > 0.08, "the block did not rise on the rail"
    assert max(h[1] for h in held) < 3e-3, f"block moved sideways on the rail: {max(h[1] for h in held):.4f} m"
    assert max(h[2] for h in held) < 1e-2, "block turned on the rail"
    assert max(h[0] for h in held) < release + 0.02, "rail held the block above table height"
    assert not bool(state.pipeline_state.eq_active[0, 0]), "rail never released the block"
    assert q[0, 11] > release
    assert np.abs(q[0, 9:11] - xy0[0]).max() > 0.01, "released block did not move sideways"
    assert np.abs(q[1, 9:11] - xy0[1]).max() > 0.01, "without the rail the block should slide"


def test_observation_matches_data(compiled):
    c = compiled("lwall")
    state = c.laid_out(4, [0, 1])  # push and lift
    key = jax.random.PRNGKey(5)
    for states_checked in range(2):
        d = state.pipeline_state
        obs = _np(state.obs)
        env = c.env
        np.testing.assert_allclose(obs[:, 18:21], _np(d.site_xpos[:, env.grip_site]), atol=1e-6)
        np.testing.assert_allclose(obs[:, 21:24], _np(d.qpos[:, 9:12]), atol=1e-6)
        np.testing.assert_allclose(obs[:, 24:28], _np(d.qpos[:, 12:16]), atol=1e-6)
        np.testing.assert_allclose(obs[:, 28:31], _np(d.qvel[:, 9:12]), atol=1e-6)
        np.testing.assert_allclose(obs[:, 31:34], _np(d.mocap_pos[:, env.goal_mocap]), atol=1e-6)
        np.testing.assert_allclose(obs[:, :6], _np(d.qpos[:, :6]), atol=1e-6)
        np.testing.assert_allclose(obs[:, 12:15], _np(d.qpos[:, 6:9]), atol=1e-6)
        # the end effector and the block quaternion against MuJoCo's own kinematics of the same qpos
        host = jax.device_get(d)  # numpy: indexing it compiles nothing
        for i in range(N_ENVS):
            mj = mjx.get_data(env.mj_model, jax.tree.map(lambda x, i=i: x[i], host))
            mujoco.mj_kinematics(env.mj_model, mj)
            np.testing.assert_allclose(obs[i, 18:21], mj.site_xpos[env.grip_site], atol=0.02)
            np.testing.assert_allclose(obs[i, 24:28], mj.xquat[env.family.block_body], atol=1e-5)
        for _ in range(5):
            key, k = jax.random.split(key)
            state = c.step(state, jax.random.uniform(k, (N_ENVS, 9), minval=-1, maxval=1))


@pytest.mark.parametrize("name", ARM_TASKS)
def test_registered_arm_task_runs_finite(compiled, name):
    env = envs.make(name)
    assert env.name == name and env.family_name in name and name not in envs.FAMILIES
    assert (env.obs_size, env.action_size, env.num_tasks) == (34, 9, len(env.task_names))
    assert env.num_tasks == (2 if name.endswith("-pretrain") else 1)
    assert not set(env.task_names) & set(envs.FAMILIES)
    # the task's own reset (a small program): its ids, extras and a reset scene
    state = jax.jit(envs.VmapEnv(envs.wrap(env), N_ENVS).reset)(jax.random.PRNGKey(6))
    assert state.obs.shape == (N_ENVS, 34)
    assert state.info["task"].dtype == jnp.int32
    assert state.info["extras"].shape == (N_ENVS, env.extras_size)
    assert env.extras_size == (1 if name == "railpush-transfer" else 0)  # only the transfer's rail flag
    # success is false at reset: evaluated on the reset scene, and reported as such
    modes = env.task_mode[state.info["task"]]
    zero = jnp.zeros(N_ENVS)
    _, m0 = jax.vmap(env.family.evaluate)(state.pipeline_state, state.obs, modes, zero)
    assert not np.any(_np(m0["success"])) and not np.any(_np(state.metrics["success"]))
    # the task's modes run through the family's wrapped step, ROLLOUT steps of random actions (short
    # of the episode's end, whose auto-reset draws any of the family's modes)
    c = compiled(env.family_name)
    state = c.laid_out(6, modes)
    key = jax.random.PRNGKey(7)
    bad = 0.0
    assert ROLLOUT < env.episode_length
    for _ in range(ROLLOUT):
        key, k = jax.random.split(key)
        state = c.step(state, jax.random.uniform(k, (N_ENVS, env.action_size), minval=-1, maxval=1))
        bad += float(state.metrics["nonfinite"].sum())
        assert np.all(np.isin(_np(state.info["task"]), np.asarray(env.task_mode)))  # still this task's modes
    assert bad == 0.0
    assert state.obs.shape == (N_ENVS, 34) and np.all(np.isfinite(_np(state.obs)))
    assert np.all(np.isfinite(_np(state.reward)))
    assert set(state.metrics) >= {"success", "goal_distance"}
    if env.family_name == "railpush":
        assert "table_contact" in state.metrics


def test_reset_with_given_task_lays_out_that_task():
    env = envs.make("lwall-pretrain")
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(8), 3)
    lift = reset(keys, jnp.int32(env.task_names.index("lift")))
    push = reset(keys, jnp.int32(env.task_names.index("push")))
    assert np.all(_np(lift.info["task"]) == 1) and np.all(_np(push.info["task"]) == 0)
    np.testing.assert_allclose(_np(lift.obs[:, 33]), env.lift_height, atol=1e-6)  # goal above the block
    np.testing.assert_allclose(_np(lift.obs[:, 31:33]), _np(lift.obs[:, 21:23]), atol=1e-6)
    np.testing.assert_allclose(_np(push.obs[:, 33]), arm_tasks.BLOCK_HALF, atol=1e-6)  # goal on the floor


def test_lwall_push_goal_lies_in_the_box_at_the_stated_distance():
    """The push goal is 0.12-0.25 m from the block and inside the workspace box, over 2,048 resets
    through the real reset (clipping each draw instead put 5% of goals within the success radius);
    with no candidate inside (a block outside the box, by hand), the first draw clipped to it."""
    env = envs.make("lwall-pretrain")
    push = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(11), 2048), jnp.int32(env.task_names.index("push")))
    block, goal = _np(push.obs[:, 21:23]), _np(push.obs[:, 31:33])
    (lo, hi), (r_lo, r_hi) = np.asarray(arm_tasks.LWall.region), arm_tasks.LWall.push_range
    dist = np.linalg.norm(goal - block, axis=1)
    assert np.all(goal >= lo - 1e-6) and np.all(goal <= hi + 1e-6)
    assert dist.min() >= r_lo - 1e-5 and dist.max() <= r_hi + 1e-5, (dist.min(), dist.max())
    assert 0.15 < np.median(dist) < 0.22  # spread over the range, not piled at one end
    k_r, k_phi = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    far = jnp.array([2.0, 2.0])  # every candidate outside the box: the first, clipped
    r0 = jax.random.uniform(k_r, (arm_tasks.LWall.push_candidates,), minval=r_lo, maxval=r_hi)[0]
    phi0 = jax.random.uniform(k_phi, (arm_tasks.LWall.push_candidates,), minval=-np.pi, maxval=np.pi)[0]
    first = np.asarray(far) + float(r0) * np.array([np.cos(float(phi0)), np.sin(float(phi0))])
    np.testing.assert_allclose(_np(arm_tasks.LWall.push_goal(far, k_r, k_phi)), np.clip(first, lo, hi), atol=1e-6)


def test_grasp_term_counts_two_fingers_on_the_block_by_hand():
    """grasp_bonus > 0: the pretraining reward gains the bonus while two different fingers (prox or
    tip geoms) touch the block, by hand on contact slots set to chosen geom pairs and distances: one
    finger twice, the palm, a finger not quite touching (dist > 0) and two fingers touching each other
    do not count; the transfer reward and a task without the bonus have no grasp term."""
    env, plain = envs.make("springwall-pretrain", grasp_bonus=0.5), envs.make("springwall-pretrain")
    assert env.family.grasp_bonus == 0.5 and plain.family.grasp_bonus == 0.0
    g = {n: env.mj_model.geom(n).id for n in ("block", "palm", "tip_1", "tip_2", "tip_3", "prox_1", "prox_2", "floor")}
    state = env.reset(jax.random.PRNGKey(3), jnp.int32(1))  # the wall task (shaped reward)
    data = state.pipeline_state

    def with_contacts(pairs):  # [(geom name, geom name, dist)] as the contact slots
        c = data._impl.contact
        geom = jnp.asarray([[g[a], g[b]] for a, b, _ in pairs], c.geom.dtype)
        dist = jnp.asarray([d for *_, d in pairs], c.dist.dtype)
        return data.replace(_impl=data._impl.replace(contact=c.replace(geom=geom, dist=dist)))

    cases = [
        ([("block", "tip_1", -1e-3), ("prox_2", "block", -1e-3)], 1.0),  # two fingers, either slot order
        ([("tip_3", "block", -1e-4), ("block", "tip_2", -2e-3), ("block", "floor", -1e-3)], 1.0),
        ([("block", "tip_1", -1e-3), ("block", "prox_1", -1e-3)], 0.0),  # one finger, two of its geoms
        ([("block", "tip_1", -1e-3), ("palm", "block", -1e-3)], 0.0),  # the palm is not a finger
        ([("block", "tip_1", -1e-3), ("block", "prox_2", 1e-3)], 0.0),  # the second finger not touching
        ([("tip_1", "tip_2", -1e-3), ("block", "tip_3", -1e-3)], 0.0),  # fingers on each other, not the block
    ]
    for pairs, want in cases:
        d = with_contacts(pairs)
        assert float(env.family.grasped(d)) == want, pairs
        reward, _ = env.family.evaluate(d, state.obs, env.task_mode[1], 0.0)
        base, _ = plain.family.evaluate(d, state.obs, plain.task_mode[1], 0.0)
        np.testing.assert_allclose(float(reward), float(base) + 0.5 * want, rtol=1e-6, err_msg=str(pairs))
    grasp = with_contacts(cases[0][0])
    transfer = envs.make("springwall-transfer", grasp_bonus=0.5)
    r_t, _ = transfer.family.evaluate(grasp, state.obs, transfer.task_mode[0], 0.0)
    r_0, _ = plain.family.evaluate(grasp, state.obs, transfer.task_mode[0], 0.0)
    assert float(r_t) == float(r_0)  # the sparse transfer reward: no bonus
    with pytest.raises(envs.TaskOptionError, match="takes no grasp_bonus"):
        envs.make("pointmass-4goal", grasp_bonus=0.5)
    with pytest.raises(ValueError, match="grasp_bonus must be a finite number >= 0"):
        arm.ArmEnv(arm.TASKS["springwall-pretrain"], grasp_bonus=-1.0)


def test_place_scale_sets_the_place_terms_length_scale():
    """envs.make(..., place_scale=s) builds the arm task with place = 1 - tanh(d / s) in its
    pretraining reward, checked by hand on reset layouts (springwall: the block at rest, 0.26 m from
    its goal), in every family with a place term (lwall's push, railpush's tablepush: railpush's
    family once refused the option with a TypeError); a task without a place term refuses the
    option, naming it."""
    default, wide = envs.make("springwall-pretrain"), envs.make("springwall-pretrain", place_scale=0.3)
    assert default.family.place_scale == 0.1 and wide.family.place_scale == 0.3
    assert envs.make("springwall-pretrain", place_scale=0.3) is wide  # cached per options
    cases = [(default, 0.1, 1), (wide, 0.3, 1),  # springwall's wall task (shaped reward)
             (envs.make("lwall-pretrain", place_scale=0.3), 0.3, 0),  # push
             (envs.make("railpush-pretrain", place_scale=0.3), 0.3, 1)]  # tablepush
    for env, scale, task in cases:
        assert env.family.place_scale == scale
        state = env.reset(jax.random.PRNGKey(3), jnp.int32(task))
        obs = _np(state.obs)
        d_reach, d_place = np.linalg.norm(obs[18:21] - obs[21:24]), np.linalg.norm(obs[21:24] - obs[31:34])
        if env.family_name == "springwall":
            assert abs(d_place - 0.26) < 1e-5
        reward, metrics = env.family.evaluate(state.pipeline_state, state.obs, env.task_mode[task], 0.0)
        assert float(metrics["success"]) == 0.0, env.name  # no success term in the sum below
        expected = 0.25 * (1 - np.tanh(d_reach / 0.1)) + 0.75 * (1 - np.tanh(d_place / scale))
        np.testing.assert_allclose(float(reward), expected, rtol=1e-5, err_msg=env.name)
    with pytest.raises(envs.TaskOptionError, match="takes no place_scale"):
        envs.make("pointmass-4goal", place_scale=0.3)
    with pytest.raises(ValueError, match="place_scale must be a positive length"):
        arm.ArmEnv(arm.TASKS["springwall-pretrain"], place_scale=-1.0)


def test_cpu_hang_warning_names_arm_programs_of_256_envs_and_more():
    """cpuhang.cpu_hang_warning (docs/reliability.md's CPU hang): a line for 256 or more arm envs in one program on
    the CPU, also under a transfer's skill env (found through `.env`); none below it, none for the point mass;
    cpu_hang_groups: the fewest equal groups below it that divide the envs (an evaluation's, evaluation.py)."""
    from types import SimpleNamespace

    from skill_mjx.cpuhang import CPU_ARM_ENVS_HANG, cpu_hang_arm, cpu_hang_groups, cpu_hang_warning

    assert jax.default_backend() == "cpu" and CPU_ARM_ENVS_HANG == 256
    arm = envs.make("springwall-pretrain")
    line = cpu_hang_warning(arm, 256)
    assert line.startswith("warning: 256 envs of the arm task springwall-pretrain in one program on the CPU")
    assert "docs/reliability.md" in line and "\n" not in line
    assert cpu_hang_warning(SimpleNamespace(env=SimpleNamespace(env=arm)), 2 * 128) == line  # a wrapped arm, 2 points
    assert cpu_hang_warning(arm, 255) is None
    assert cpu_hang_arm(SimpleNamespace(env=arm), 256) is arm and cpu_hang_arm(arm, 255) is None  # the sweep's predicate
    assert cpu_hang_warning(envs.make("pointmass-4goal"), 16_384) is None
    assert [cpu_hang_groups(arm, n) for n in (255, 256, 512, 513, 257)] == [1, 2, 4, 3, 257]  # 257 is prime
    assert cpu_hang_groups(envs.make("pointmass-4goal"), 16_384) == 1
