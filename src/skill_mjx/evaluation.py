"""The one fixed evaluation protocol (DESIGN "Evaluation").

For every task t and every one of ``num_samples`` embedding samples
z ~ p(z|t) (fixed seed), run ``episodes`` episodes with the policy's mean
action and z held for the whole episode (the pretraining ``z_period`` is
not applied: one skill per episode, as in the paper's trajectory figures).
An episode succeeds when the task's ``success`` metric is 1 at its last
step. Returns per-task success rate and mean return, plus the raw
per-episode arrays for interval estimates across seeds.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from skill_mjx import networks as nw
from skill_mjx.cpuhang import cpu_hang_groups
from skill_mjx.learner import Bound
from skill_mjx.losses import Networks


def _reset_keys(key: jax.Array, n: int) -> jax.Array:
    """The `n` envs' reset keys that `rollout` draws from its `key` (its first half, split n ways)."""
    return jax.random.split(jax.random.split(key)[0], n)


def rollout(env, policy: Callable, key: jax.Array, tasks: jax.Array, episode_length: int, reset_keys=None):
    """Run one episode per entry of `tasks` (vmapped, no auto-reset).

    policy(obs [n, obs], key) -> action [n, A]. Returns (returns [n],
    final success [n], positions [n, L+1, obs] of the observations).
    reset_keys: the envs' reset keys [n] (default: `key`'s first half split n ways; `make_evaluator`'s groups
    pass their share of the whole batch's, so that grouping leaves each env's episode as it was).
    """
    k_pol = jax.random.split(key)[1]
    state = jax.vmap(env.reset)(_reset_keys(key, tasks.shape[0]) if reset_keys is None else reset_keys, tasks)

    def body(s, k):
        a = policy(s.obs, k)
        nxt = jax.vmap(env.step)(s, a)
        return nxt, (nxt.reward, nxt.metrics["success"], nxt.obs)

    _, (rew, succ, obs) = jax.lax.scan(body, state, jax.random.split(k_pol, episode_length))
    traj = jnp.concatenate([state.obs[None], obs], 0).swapaxes(0, 1)
    return jnp.sum(rew, 0), succ[-1], traj


def make_evaluator(nets: Networks, env, episode_length: int, episodes: int = 4, num_samples: int = 8, deterministic=True,
                   groups: int | None = None):
    """evaluate(params, norm, key) -> {"success": [T], "return": [T], "episode_success": [T, S*E], ...}.

    groups: the T*S*E episodes run as this many equal groups one after another (`lax.map`) rather than as one
    vmapped batch; None: 1, or on the CPU as many as keep an arm program below the MJX CPU hang's width
    (`cpuhang.cpu_hang_groups`). Each episode's reset key and z are the whole batch's either way, so with the
    mean action (`deterministic`) the results do not depend on it (sampled actions draw each group's own noise)."""
    T = nets.num_tasks
    n = episodes * num_samples
    tasks = jnp.repeat(jnp.arange(T), n)  # [T*n]
    G = cpu_hang_groups(env, T * n) if groups is None else int(groups)
    if G < 1 or (T * n) % G:
        raise ValueError(f"groups={G} must divide the evaluation's {T * n} episodes (tasks x samples x episodes)")

    def evaluate(params, norm: nw.RunningStats, key: jax.Array):
        k_z, k_roll = jax.random.split(key)
        z_keys = jax.random.split(k_z, T * num_samples)
        z = jax.vmap(lambda k, t: nets.embed(params.embedding, t).sample(k))(z_keys, jnp.repeat(jnp.arange(T), num_samples))
        z = jnp.repeat(z, episodes, axis=0)  # [T*n, d]

        def policy_of(z):
            def policy(obs, k):
                mean, log_std = nets.policy.apply(params.policy, norm.normalize(obs), z)
                if deterministic:
                    return jnp.tanh(mean)
                return nw.tanh_gaussian_sample(k, mean, log_std)[0]

            return policy

        if G == 1:
            ret, succ, traj = rollout(env, policy_of(z), k_roll, tasks, episode_length)
        else:  # the same episodes, G groups of T*n/G envs one after another
            reset_keys = _reset_keys(k_roll, T * n)  # the one batch's
            group_keys = jax.random.split(k_roll, G)  # each group's own action noise (sampled actions only)
            split = lambda x: x.reshape((G, -1) + x.shape[1:])  # noqa: E731
            ret, succ, traj = jax.tree.map(
                lambda x: x.reshape((T * n,) + x.shape[2:]),
                jax.lax.map(lambda a: rollout(env, policy_of(a[0]), a[3], a[1], episode_length, reset_keys=a[2]),
                            (split(z), split(tasks), split(reset_keys), group_keys)))
        return {
            "success": succ.reshape(T, n).mean(1),
            "return": ret.reshape(T, n).mean(1),
            "episode_success": succ.reshape(T, n),
            "episode_return": ret.reshape(T, n),
            "trajectories": traj.reshape((T, n) + traj.shape[1:]),
        }

    return evaluate


def compile_evaluator(nets: Networks, env, episode_length: int, episodes: int = 4, num_samples: int = 8):
    """``jax.jit(make_evaluator(...))`` (its groups chosen by `make_evaluator`); an env with frozen arrays of
    its own (a transfer's skill env, ``env.arrays()``) gets them as an argument, not as constants (as
    `learner.make_train_step`)."""
    if not hasattr(env, "arrays"):
        return jax.jit(make_evaluator(nets, env, episode_length, episodes, num_samples))

    def evaluate(arrays, params, norm, key):
        return make_evaluator(nets, env.with_arrays(arrays), episode_length, episodes, num_samples)(params, norm, key)

    return Bound(jax.jit(evaluate), env.arrays())


def evaluate_random(env, episode_length: int, key: jax.Array, episodes_per_task: int = 32):
    """The uniform-random-action baseline under the same protocol."""
    T = env.num_tasks
    tasks = jnp.repeat(jnp.arange(T), episodes_per_task)
    policy = lambda obs, k: jax.random.uniform(k, (obs.shape[0], env.action_size), minval=-1.0, maxval=1.0)  # noqa: E731
    ret, succ, _ = rollout(env, policy, key, tasks, episode_length)
    return {"success": succ.reshape(T, -1).mean(1), "return": ret.reshape(T, -1).mean(1)}
