"""Point-mass tasks through the wrappers: shapes, finiteness, episode limit,
auto-reset with the last observation kept, the non-finite guard, safe scenes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from skill_mjx import envs
from skill_mjx.envs import pointmass
from skill_mjx.envs.scene import UnsafeSceneError, check_scene, load_model

POINTMASS = sorted(pointmass.TASKS)
N_ENVS = 4


@pytest.fixture(scope="module", params=POINTMASS)
def wrapped(request):
    env = envs.make(request.param)
    venv = envs.VmapEnv(envs.wrap(env), N_ENVS)
    return env, jax.jit(venv.reset), jax.jit(venv.step)


def test_reset_and_step_shapes_and_finite(wrapped):
    env, reset, step = wrapped
    s = reset(jax.random.PRNGKey(0))
    assert s.obs.shape == (N_ENVS, env.obs_size) and env.action_size == 2
    assert float(jnp.sum(s.metrics["success"])) == 0.0
    key = jax.random.PRNGKey(1)
    for _ in range(60):
        key, k = jax.random.split(key)
        s = step(s, jax.random.uniform(k, (N_ENVS, env.action_size), minval=-1, maxval=1))
        assert s.obs.shape == (N_ENVS, env.obs_size)
        assert bool(jnp.all(jnp.isfinite(s.obs))) and bool(jnp.all(jnp.isfinite(s.reward)))
    assert set(np.asarray(s.info["task"]).tolist()) <= set(range(env.num_tasks))


def test_wrapped_reset_passes_the_task():
    """The env contract's reset(key, task) through wrap and VmapEnv: one id for all, or one per env."""
    venv = envs.VmapEnv(envs.wrap(envs.make("pointmass-leftright")), N_ENVS)
    reset = jax.jit(venv.reset)
    np.testing.assert_array_equal(reset(jax.random.PRNGKey(0), 1).info["task"], [1] * N_ENVS)
    per_env = jnp.array([0, 1, 1, 0])
    np.testing.assert_array_equal(reset(jax.random.PRNGKey(0), per_env).info["task"], per_env)
    drawn = np.concatenate([np.asarray(venv.reset(jax.random.PRNGKey(i)).info["task"]) for i in range(4)])
    assert set(drawn.tolist()) == {0, 1}  # without a task the env draws one


def test_episode_limit_truncates_and_auto_reset_keeps_last_obs(wrapped):
    env, reset, step = wrapped
    s = reset(jax.random.PRNGKey(0))
    push = jnp.ones((N_ENVS, 2))
    for i in range(env.episode_length):
        prev = s
        s = step(s, push)
        if i < env.episode_length - 1:
            assert float(jnp.max(s.done)) == 0.0
    assert np.all(np.asarray(s.done) == 1.0) and np.all(np.asarray(s.info["truncation"]) == 1.0)
    # the new episode starts near the origin; last_obs is where the old one ended
    assert float(jnp.max(jnp.abs(s.obs[:, :2]))) < 0.05
    assert float(jnp.min(s.info["last_obs"][:, 0])) > 0.5  # pushed far to +x
    assert np.all(np.asarray(s.info["steps"]) == 0)
    assert float(jnp.min(prev.info["last_obs"][:, 0] - prev.obs[:, 0])) == 0.0  # no reset: same obs


def test_nonfinite_action_resets_env_and_is_counted(wrapped):
    env, reset, step = wrapped
    s = reset(jax.random.PRNGKey(0))
    for _ in range(5):
        s = step(s, jnp.ones((N_ENVS, 2)))
    bad = jnp.ones((N_ENVS, 2)).at[1].set(jnp.nan)
    s = step(s, bad)
    assert np.asarray(s.info["nonfinite"]).tolist() == [0.0, 1.0, 0.0, 0.0]
    assert np.asarray(s.metrics["nonfinite"]).tolist() == [0.0, 1.0, 0.0, 0.0]
    assert float(s.done[1]) == 1.0 and float(s.info["truncation"][1]) == 0.0
    assert bool(jnp.all(jnp.isfinite(s.obs))) and bool(jnp.all(jnp.isfinite(s.info["last_obs"])))
    assert int(s.info["steps"][1]) == 0 and int(s.info["steps"][0]) == 6


def test_sparse_reward_only_inside_goals():
    env = envs.make("pointmass-leftright")
    for task, goal in ((0, pointmass.LEFT), (1, pointmass.RIGHT)):
        assert bool(env.in_goal(jnp.array(goal), task))
        assert not bool(env.in_goal(jnp.array([0.0, 0.0]), task))
        other = pointmass.RIGHT if task == 0 else pointmass.LEFT
        assert not bool(env.in_goal(jnp.array(other), task))
    dup = envs.make("pointmass-4task-dup")
    np.testing.assert_array_equal(dup.goals[0], dup.goals[2])  # tasks 1 and 3 (1-based) are identical
    assert not np.array_equal(dup.goals[0], dup.goals[1])


def test_registry_errors_name_the_problem():
    with pytest.raises(envs.UnknownTaskError, match="did you mean 'pointmass-4goal'"):
        envs.make("pointmass-4gaol")
    with pytest.raises(ValueError, match="already registered"):
        envs.register("pointmass-4goal", lambda: None)


def test_scene_escaping_its_folder_is_refused(tmp_path):
    root = tmp_path / "scenes"
    root.mkdir()
    (tmp_path / "secret.xml").write_text("<mujoco/>")
    (root / "bad.xml").write_text('<mujoco><include file="../secret.xml"/></mujoco>')
    (root / "bad_asset.xml").write_text('<mujoco><asset><mesh file="/etc/passwd"/></asset></mujoco>')
    (root / "ok.xml").write_text("<mujoco><worldbody/></mujoco>")
    with pytest.raises(UnsafeSceneError, match="points outside"):
        check_scene(root / "bad.xml", root)
    with pytest.raises(UnsafeSceneError, match="points outside"):
        check_scene(root / "bad_asset.xml", root)
    assert load_model("ok.xml", str(root)).nq == 0


def test_cone_reward_peaks_at_the_goal_centre_and_is_zero_outside():
    import dataclasses

    from skill_mjx.envs import pointmass as pm

    flat = pm.PointMass(pm.TASKS["pointmass-4goal"])
    cone = pm.PointMass(dataclasses.replace(pm.TASKS["pointmass-4goal"], name="cone", reward="cone"))
    state = cone.reset(jax.random.PRNGKey(0))
    up = np.array(pm.UP)
    for pos, want_cone, want_flat in [(up, 1.0, 1.0), (up + [0.075, 0.0], 0.5, 1.0), (up + [0.0, -0.12], 0.2, 1.0),
                                      (up + [0.2, 0.0], 0.0, 0.0), (np.zeros(2), 0.0, 0.0), (np.array(pm.LEFT), 1.0, 1.0)]:
        pos = jnp.asarray(pos, jnp.float32)
        success = cone.in_goal(pos, state.info["task"]).astype(jnp.float32)
        assert float(success) == want_flat
        np.testing.assert_allclose(float(cone._reward(state, pos, success)), want_cone, atol=1e-5)
        assert float(flat._reward(state, pos, success)) == want_flat
    with pytest.raises(ValueError, match="'flat' or 'cone'"):
        dataclasses.replace(pm.TASKS["pointmass-4goal"], reward="gauss")


def _nested_steps(jaxpr) -> list:
    """The jaxprs of the nested jit calls named `step` (scene.mjx_step's) anywhere inside `jaxpr`."""
    found = []
    for eqn in jaxpr.eqns:
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if isinstance(inner, jax.extend.core.Jaxpr):
                    if eqn.params.get("name") == "step":
                        found.append(sub)
                    found += _nested_steps(inner)
    return found


def test_the_physics_step_is_traced_once_per_scene():
    """Envs of one scene share one traced MJX step (scene.mjx_step: jit, the model an argument): the
    step of a second env of the point-mass scene holds the very jaxpr of the first one's, where a
    model closed over (or mjx.step without jit) would trace it again per env."""
    steps = []
    for name in ("pointmass-4goal", "pointmass-leftright"):
        env = envs.wrap(envs.make(name))
        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        steps.append(_nested_steps(jax.make_jaxpr(env.step)(state, jnp.zeros(2)).jaxpr))
    assert len(steps[0]) == len(steps[1]) == 1, steps
    assert steps[0][0] is steps[1][0]


def test_the_tests_pure_jax_twin_follows_mujocos_own_step():
    """tests/fast_pointmass.py (what the trainer's tests train, its module docstring) against MuJoCo's C
    step of the point-mass scene: the same states to float32 rounding over 40 control steps of random
    forces inside the arena, and the same rewards; pushed into a corner for 200 steps, at rest within
    0.2 mm of where MuJoCo's soft joint limits hold the mass (the twin's edge is a hard clamp)."""
    import mujoco

    import fast_pointmass

    twin, env = envs.make(fast_pointmass.NAME), envs.make("pointmass-leftright")
    assert (twin.task_names, twin.obs_size, twin.action_size, twin.episode_length) == (
        env.task_names, env.obs_size, env.action_size, env.episode_length)
    step, rng = jax.jit(twin.step), np.random.default_rng(0)

    def both(forces, check_each):
        state = twin.reset(jax.random.PRNGKey(0), 1)
        data = mujoco.MjData(env.mj_model)
        data.qpos[:] = np.asarray(state.pipeline_state.qpos)
        for u in forces.astype(np.float32):
            state = step(state, jnp.asarray(u))
            data.ctrl[:] = u
            for _ in range(twin.spec.substeps):
                mujoco.mj_step(env.mj_model, data)
            check_each(state, data)
        return np.asarray(state.obs), np.concatenate([data.qpos, data.qvel])

    def same(state, data):
        np.testing.assert_allclose(np.asarray(state.obs), np.concatenate([data.qpos, data.qvel]), atol=1e-5)
        assert float(state.reward) == float(env.in_goal(jnp.asarray(data.qpos, jnp.float32), 1))

    both(rng.uniform(-1, 1, (40, 2)), same)
    corner, mj = both(np.tile([1.0, -1.0], (200, 1)), lambda *_: None)
    np.testing.assert_array_equal(corner, [1.0, -1.0, 0.0, 0.0])
    np.testing.assert_allclose(mj, corner, atol=2e-4)
