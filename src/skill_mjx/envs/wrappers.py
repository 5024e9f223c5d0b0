"""Wrappers that turn a task into what the learner steps: episode limit,
non-finite guard, auto-reset (keeping the last observation), and vmap.

After `wrap(env)`, ``state.info`` carries, for the transition that produced
the state:
  ``truncation``  1.0 where the episode limit ended the episode (not a terminal);
  ``last_obs``    the observation before the auto-reset (equals ``obs`` when
                  the episode did not end), to bootstrap a time-out from;
  ``nonfinite``   1.0 where the physics or the observation went non-finite: the
                  env was reset and the transition must be masked;
  ``rng``         the env's own key for its next reset.
``state.metrics['nonfinite']`` counts (0/1 per env and step) guarded events.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from skill_mjx.envs.base import Env, State


def _all_finite(tree) -> jax.Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


class Wrapped:
    """Episode limit + non-finite guard + auto-reset around one (unbatched) env."""

    def __init__(self, env: Env, episode_length: int | None = None):
        self.env = env
        self.episode_length = int(episode_length or env.episode_length)
        if self.episode_length <= 0:
            raise ValueError(f"episode_length must be positive, got {self.episode_length}")
        for attr in ("name", "obs_size", "action_size", "num_tasks", "task_names"):
            setattr(self, attr, getattr(env, attr))

    def __getattr__(self, item):  # expose task-specific helpers (e.g. success thresholds)
        return getattr(self.env, item)

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        """A fresh episode; `task` (an int id) picks the task, None lets the env draw one.
        Later auto-resets draw their task at random, as the env's ``reset(key)`` does."""
        key, reset_key = jax.random.split(key)
        state = self.env.reset(reset_key, task)
        zero = jnp.zeros((), jnp.float32)
        info = dict(state.info)
        info.update(
            steps=jnp.zeros((), jnp.int32),
            truncation=zero,
            nonfinite=zero,
            last_obs=state.obs,
            rng=key,
        )
        metrics = dict(state.metrics)
        metrics["nonfinite"] = zero
        return state.replace(info=info, metrics=metrics)

    def step(self, state: State, action: jax.Array) -> State:
        # A non-finite action is treated like non-finite physics: the env is reset.
        action_ok = jnp.all(jnp.isfinite(action))
        safe_action = jnp.where(action_ok, action, 0.0)
        nxt = self.env.step(state, safe_action)

        ok = action_ok & _all_finite((nxt.pipeline_state.qpos, nxt.pipeline_state.qvel, nxt.obs, nxt.reward))
        nonfinite = (~ok).astype(jnp.float32)
        steps = state.info["steps"] + 1
        timeout = (steps >= self.episode_length).astype(jnp.float32)
        env_done = jnp.where(ok, nxt.done, 1.0)
        done = jnp.maximum(jnp.maximum(env_done, timeout), nonfinite)
        truncation = timeout * (1.0 - env_done) * (1.0 - nonfinite)

        # Where non-finite, replace what leaves the env with finite stand-ins.
        obs = jnp.where(ok, nxt.obs, state.obs)
        reward = jnp.where(ok, nxt.reward, 0.0)
        metrics = {k: jnp.where(ok, v, 0.0) for k, v in nxt.metrics.items()}
        metrics["nonfinite"] = nonfinite

        rng, reset_key = jax.random.split(state.info["rng"])
        fresh = self.env.reset(reset_key)
        pick = lambda new, old: jnp.where(done > 0, new, old)  # noqa: E731
        pipeline_state = jax.tree.map(pick, fresh.pipeline_state, nxt.pipeline_state)
        info = {}
        for k, v in nxt.info.items():
            info[k] = jax.tree.map(pick, fresh.info[k], v) if k in fresh.info else v
        info.update(
            steps=jnp.where(done > 0, 0, steps).astype(jnp.int32),
            truncation=truncation,
            nonfinite=nonfinite,
            last_obs=obs,
            rng=rng,
        )
        return State(
            pipeline_state=pipeline_state,
            obs=pick(fresh.obs, obs),
            reward=reward,
            done=done,
            metrics=metrics,
            info=info,
        )


def wrap(env: Env, episode_length: int | None = None) -> Wrapped:
    """The learner-facing env: episode limit, guard and auto-reset (unbatched; vmap it)."""
    return Wrapped(env, episode_length)


class VmapEnv:
    """Batched reset/step over ``num_envs`` copies (keys split per env)."""

    def __init__(self, env, num_envs: int):
        if num_envs <= 0:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.env = env
        self.num_envs = int(num_envs)

    def __getattr__(self, item):
        return getattr(self.env, item)

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State:
        """`num_envs` fresh episodes; `task`: one id for all envs, or one per env ([num_envs])."""
        if task is not None:
            task = jnp.broadcast_to(jnp.asarray(task, jnp.int32), (self.num_envs,))
        return jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs), task)  # None: an empty pytree

    def step(self, state: State, action: jax.Array) -> State:
        return jax.vmap(self.env.step)(state, action)
