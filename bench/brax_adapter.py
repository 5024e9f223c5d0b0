"""A skill_mjx task as a Brax environment, so Brax's trainers run on our tasks (bench only).

The package never imports Brax; only bench/ does. Brax 0.14.2's
``brax.training.agents.sac.train`` accepts a ``brax.envs.base.Env`` and
wraps it with its own training wrappers (``VmapWrapper`` → ``EpisodeWrapper``
→ ``AutoResetWrapper``, plus ``EvalWrapper`` for evaluation). Our tasks are
single-env pure functions over a `State` with the same field names as
Brax's, so the adapter only

* maps ``reset(rng)`` / ``step(state, action)`` onto the task's own, keeping
  our per-env bookkeeping (``task`` id, arm ``extras``) under
  ``info['inner']`` and leaving Brax's own ``info`` keys untouched;
* appends the one-hot task id to the observation (Brax SAC has no task
  input; our networks get the id through the embedding/Q). Observation size
  = ``obs_size + num_tasks``;
* adds the metric ``last_success``: our ``success`` on the step that ends the
  episode (``info['steps']`` reaching ``episode_length``), else 0. Brax's
  evaluator sums metrics over each eval episode, so
  ``eval/episode_last_success`` is exactly our evaluation's success rate
  (success at the last step of the episode), measured by Brax itself.

No episode limit, auto-reset or non-finite guard here: Brax's wrappers do
the first two, and Brax has no guard (our `wrap` does). Note Brax's
``AutoResetWrapper`` restarts every env from its own first state, so under
Brax each env keeps one task id and one start state for the whole run.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def install_device_put_replicated_shim() -> None:
    """Brax 0.14.2 calls ``jax.device_put_replicated``, which JAX 0.10+ lack (GPU.md)."""
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = lambda x, devs: jax.tree.map(  # noqa: E731
            lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devs))), x
        )


install_device_put_replicated_shim()

from brax.envs.base import Env as BraxEnv  # noqa: E402
from brax.envs.base import State as BraxState  # noqa: E402

from skill_mjx.envs.base import State as SkillState  # noqa: E402


class SkillTaskEnv(BraxEnv):
    """One registered skill_mjx task (unwrapped, unbatched) behind Brax's `Env` interface."""

    def __init__(self, task_env, episode_length: int | None = None):
        self.task = task_env
        self.episode_length = int(episode_length or task_env.episode_length)
        self.num_tasks = int(task_env.num_tasks)
        self._obs_size = int(task_env.obs_size)
        # The inner env's metric and info keys (fixed per task), read from one abstract reset.
        probe = jax.eval_shape(task_env.reset, jax.random.PRNGKey(0))
        self._metric_keys = tuple(probe.metrics)
        self._info_keys = tuple(probe.info)
        if "success" not in self._metric_keys:
            raise ValueError(f"task {task_env.name!r} reports no 'success' metric")

    # --- Brax's Env interface -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return self._obs_size + self.num_tasks

    @property
    def action_size(self) -> int:
        return int(self.task.action_size)

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> BraxState:
        s = self.task.reset(rng)
        metrics = {k: jnp.asarray(s.metrics[k], jnp.float32) for k in self._metric_keys}
        metrics["last_success"] = jnp.zeros((), jnp.float32)
        return BraxState(
            pipeline_state=s.pipeline_state,
            obs=self._observe(s.obs, s.info["task"]),
            reward=jnp.asarray(s.reward, jnp.float32),
            done=jnp.asarray(s.done, jnp.float32),
            metrics=metrics,
            info={"inner": {k: s.info[k] for k in self._info_keys}},
        )

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        inner = SkillState(
            pipeline_state=state.pipeline_state,
            obs=state.obs[: self._obs_size],
            reward=state.reward,
            done=state.done,
            metrics={k: state.metrics[k] for k in self._metric_keys},
            info=dict(state.info["inner"]),
        )
        nxt = self.task.step(inner, action)
        # Brax's EpisodeWrapper keeps info['steps'] (steps before this one; zeroed on auto-reset).
        steps_after = state.info.get("steps", jnp.zeros(())) + 1
        last = (steps_after >= self.episode_length).astype(jnp.float32)
        metrics = dict(state.metrics)  # keeps keys Brax's wrappers added (EvalWrapper's 'reward')
        metrics.update({k: jnp.asarray(nxt.metrics[k], jnp.float32) for k in self._metric_keys})
        metrics["last_success"] = metrics["success"] * last
        info = dict(state.info)
        info["inner"] = {k: nxt.info[k] for k in self._info_keys}
        return state.replace(
            pipeline_state=nxt.pipeline_state,
            obs=self._observe(nxt.obs, info["inner"]["task"]),
            reward=jnp.asarray(nxt.reward, jnp.float32),
            done=jnp.asarray(nxt.done, jnp.float32),
            metrics=metrics,
            info=info,
        )

    # --- helpers ------------------------------------------------------------------------------
    def _observe(self, obs: jax.Array, task: jax.Array) -> jax.Array:
        return jnp.concatenate([obs, jax.nn.one_hot(task, self.num_tasks, dtype=obs.dtype)], -1)
