"""The user-facing Python API: ``skill_mjx.load(run_dir)`` and the trained pieces.

    import jax, skill_mjx
    run = skill_mjx.load("runs/pointmass-leftright-20250101-120000")
    z = run.embed(jax.numpy.arange(run.env.num_tasks)).mode()    # [T, d]
    traj = run.rollout(z, jax.random.PRNGKey(0), task=jax.numpy.arange(run.env.num_tasks))

`load` gives a `SkillModel` for a pretraining run (or one point of a sweep)
and a `TransferModel` for a transfer run (a folder with ``transfer.json``).
Both are pytrees (parameters as leaves, networks/env/config static), so
every method is jit-able, also with the model as an argument
(``jax.jit(lambda m, o, z: m.act(o, z))``), and batched: inputs take any
leading batch dimensions. Observations are raw (as the env returns them):
the run's frozen observation normalisation is applied inside.

* ``embed(task_id)`` -> p(z|t), a distribution (``sample(key)``, ``mode()``,
  ``log_prob``, ``entropy``, ``kl``), for integer ids of any shape;
* ``act(obs [..., obs], z [..., d], *, deterministic=True, key=None)`` ->
  action [..., A] in [-1, 1]: tanh of the policy mean, or a sample of
  π(a|s,z) with ``deterministic=False`` and a key;
* ``infer(segment [..., H+1, obs], action [..., A])`` -> q(z|a, s^H), the
  segment being the H+1 states s_{i-H}..s_i (padded with the episode's
  first state, as in training);
* ``q(obs, action, z, task)`` -> Q(s, a; z, t);
* ``choose_z(x [..., obs + extras], *, deterministic=True, key=None)`` ->
  z (transfer runs): the controller f(z|x), mapped onto the skills' space;
* ``rollout(z, key, ...)`` -> `Rollout`: episodes with z held (or, for a
  transfer run without z, chosen by the controller every ``z_period`` steps);
* ``evaluate(...)`` -> the fixed protocol of `skill_mjx.evaluation` on this run.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from skill_mjx import networks as nw
from skill_mjx.config import Config, ConfigError
from skill_mjx.losses import Networks, Params

DEFAULT_TRANSFER_Z_PERIOD = 10  # transfer.run_transfer's default when the config leaves z_period at 0


@struct.dataclass
class Rollout:
    """Episodes of one rollout call; batch dims [...] are those of z (and task).

    obs [..., L+1, obs] (the skills' observations, reset state first),
    action [..., L, A], reward [..., L], success [..., L] (per step),
    z [..., L, d] (the z in effect at each step), task [...],
    states: the `mjx.Data` per step, leaves [..., L+1, ...] (``states=True``), [m, L+1, ...] for the
    last m episodes of the flattened batch (``states=m``, to bound memory), or None.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    success: jax.Array
    z: jax.Array
    task: jax.Array
    states: Any = None

    @property
    def ret(self) -> jax.Array:
        """Episode returns [...]."""
        return jnp.sum(self.reward, -1)

    @property
    def final_success(self) -> jax.Array:
        """Success at the last step [...] (the protocol's per-episode outcome)."""
        return self.success[..., -1]


def _broadcast(*arrays):
    """Broadcast the leading (batch) dims of arrays whose last axis is a feature axis."""
    batch = jnp.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    return [jnp.broadcast_to(a, batch + a.shape[-1:]) for a in arrays]


def _policy_action_impl(policy, params, norm, obs, z, deterministic, key):
    """tanh(mean) or a squashed-Gaussian sample of π(·|obs, z); `deterministic` may be traced."""
    obs, z = _broadcast(jnp.asarray(obs, jnp.float32), jnp.asarray(z, jnp.float32))
    mean, log_std = policy.apply(params, norm.normalize(obs), z)
    if isinstance(deterministic, bool) and deterministic:
        return jnp.tanh(mean)
    sample = nw.tanh_gaussian_sample(key, mean, log_std)[0]
    return sample if isinstance(deterministic, bool) else jnp.where(deterministic, jnp.tanh(mean), sample)


_policy_action_jit = jax.jit(_policy_action_impl, static_argnums=(0, 5))


def _policy_action(policy, params, norm, obs, z, deterministic, key):
    """Compiled once per shape when `deterministic` is a Python bool (fast eager calls), traced otherwise."""
    if key is None and not (isinstance(deterministic, bool) and deterministic):
        raise ValueError("act(..., deterministic=False) needs key=<PRNG key>")
    fn = _policy_action_jit if isinstance(deterministic, bool) else _policy_action_impl
    return fn(policy, params, norm, obs, z, deterministic, key)


@functools.partial(jax.jit, static_argnums=0)
def _embed_jit(nets: Networks, params, task):
    return nets.embed(params, task)


@functools.partial(jax.jit, static_argnums=0)
def _kl_matrix(nets: Networks, params):
    tasks = jnp.arange(nets.num_tasks)
    dists = nets.embed(params, tasks)
    pick = lambda k: jax.tree.map(lambda x: x[k], dists)  # noqa: E731
    return jax.vmap(lambda i: jax.vmap(lambda j: pick(i).kl(pick(j)))(tasks))(tasks)


@functools.partial(jax.jit, static_argnums=0)
def _infer_jit(nets: Networks, params, norm, segment, action):
    return nets.infer(params, norm.normalize(segment), action)


@functools.partial(jax.jit, static_argnums=0)
def _q_jit(nets: Networks, params, norm, obs, action, z, task):
    return nets.q_value(params, norm.normalize(obs), action, z, task)


def _check_tasks(task, num_tasks: int):
    """Integer task ids; concrete ids out of range are refused (one_hot would silently give zeros)."""
    if not isinstance(task, jax.core.Tracer):
        ids = np.asarray(task)
        if ids.size and (ids.min() < 0 or ids.max() >= num_tasks):
            raise ValueError(f"task ids must lie in [0, {num_tasks}), got {ids.tolist()}")
    return jnp.asarray(task, jnp.int32)


@struct.dataclass
class SkillModel:
    """The trained pieces of a pretraining run: p(z|t), π(a|s,z), q(z|a,s^H), Q and the obs statistics."""

    params: Params
    norm: nw.RunningStats
    nets: Networks = struct.field(pytree_node=False)
    env: Any = struct.field(pytree_node=False)  # the task trained on (unwrapped)
    config: Config = struct.field(pytree_node=False)
    run_dir: str = struct.field(pytree_node=False, default="")

    kind = "pretrain"

    @property
    def z_dim(self) -> int:
        return self.nets.z_dim

    @property
    def history(self) -> int:
        """H: inference segments hold H+1 states."""
        return self.nets.history

    @property
    def episode_length(self) -> int:
        return self.config.episode_length or self.env.episode_length

    def embed(self, task_id):
        """p(z|t) for integer task ids of any shape (batched distribution)."""
        return _embed_jit(self.nets, self.params.embedding, _check_tasks(task_id, self.nets.num_tasks))

    def act(self, obs, z, *, deterministic=True, key=None):
        """Action [..., A] in [-1, 1] for raw obs [..., obs] and z [..., d] (leading dims broadcast)."""
        return _policy_action(self.nets.policy, self.params.policy, self.norm, obs, z, deterministic, key)

    def infer(self, segment, action):
        """q(z|a, s^H) for raw segments [..., H+1, obs] (oldest state first) and actions [..., A]."""
        segment, action = jnp.asarray(segment, jnp.float32), jnp.asarray(action, jnp.float32)
        if segment.ndim < 2 or segment.shape[-2] != self.history + 1:
            raise ValueError(f"segment must be [..., H+1={self.history + 1}, obs], got shape {segment.shape}")
        batch = jnp.broadcast_shapes(segment.shape[:-2], action.shape[:-1])
        segment = jnp.broadcast_to(segment, batch + segment.shape[-2:])
        action = jnp.broadcast_to(action, batch + action.shape[-1:])
        return _infer_jit(self.nets, self.params.inference, self.norm, segment, action)

    def q(self, obs, action, z, task):
        """Q(s, a; z, t) [...]."""
        obs, action, z = _broadcast(*(jnp.asarray(x, jnp.float32) for x in (obs, action, z)))
        task = jnp.broadcast_to(_check_tasks(task, self.nets.num_tasks), obs.shape[:-1])
        return _q_jit(self.nets, self.params.q, self.norm, obs, action, z, task)

    def kl_matrix(self) -> jax.Array:
        """[T, T] KL(p(z|t_i) || p(z|t_j))."""
        return _kl_matrix(self.nets, self.params.embedding)

    def rollout(self, z, key, *, task=0, steps: int | None = None, deterministic: bool = True,
                states: bool | int = False) -> Rollout:
        """Episodes of the task with z [..., d] held; `task` ids broadcast to z's batch dims.

        Mean actions (``deterministic=True``) as in the evaluation protocol, else
        policy samples. ``steps`` defaults to the run's episode length; no auto-reset.
        """
        z = jnp.asarray(z, jnp.float32)
        if z.ndim == 0 or z.shape[-1] != self.z_dim:
            raise ValueError(f"z must be [..., {self.z_dim}], got shape {z.shape}")
        task = jnp.broadcast_to(_check_tasks(task, self.nets.num_tasks), z.shape[:-1])
        return _run_episodes(self, z, task, key, steps or self.episode_length, deterministic, states)

    def evaluate(self, episodes: int | None = None, samples: int | None = None, key=None) -> dict:
        """The fixed protocol (`skill_mjx.evaluation.make_evaluator`) with the run's settings by default.

        key defaults to PRNGKey(10_000 + seed), the key of training-time evaluation.
        """
        return _evaluate(self, self.env, episodes, samples, key)


@struct.dataclass
class TransferModel:
    """A transfer run: the controller f(z|x) (or, for ``scratch``, a flat policy) over frozen skills."""

    params: Params  # the transfer learner's (controller's) networks
    norm: nw.RunningStats  # statistics of x
    skills: SkillModel | None  # the frozen pretraining run (None for scratch)
    nets: Networks = struct.field(pytree_node=False)
    env: Any = struct.field(pytree_node=False)  # the transfer task (unwrapped, per step)
    train_env: Any = struct.field(pytree_node=False)  # what the learner trained on (SkillEnv / ExtrasEnv)
    config: Config = struct.field(pytree_node=False)
    method: str = struct.field(pytree_node=False, default="ours")
    family: str = struct.field(pytree_node=False, default="")
    z_period: int = struct.field(pytree_node=False, default=DEFAULT_TRANSFER_Z_PERIOD)
    run_dir: str = struct.field(pytree_node=False, default="")

    kind = "transfer"

    @property
    def z_dim(self) -> int:
        return self.skills.z_dim if self.skills is not None else 0

    @property
    def episode_length(self) -> int:
        """Task steps per episode."""
        return self.env.episode_length

    def _need_skills(self, what: str) -> SkillModel:
        if self.skills is None:
            raise ValueError(f"{what}: a METHOD=scratch transfer run has no skills (no embedding)")
        return self.skills

    def embed(self, task_id):
        """p(z|t) of the frozen skills' pretraining tasks."""
        return self._need_skills("embed").embed(task_id)

    def infer(self, segment, action):
        return self._need_skills("infer").infer(segment, action)

    def act(self, obs, z=None, *, deterministic=True, key=None):
        """The frozen skill policy π(a|s,z); for ``scratch`` the flat policy over x (z must be None)."""
        if self.skills is None:
            if z is not None:
                raise ValueError("a METHOD=scratch transfer run has no z: call act(x) with x = obs + extras")
            x = jnp.asarray(obs, jnp.float32)
            return _policy_action(self.nets.policy, self.params.policy, self.norm, x,
                                  jnp.zeros(x.shape[:-1] + (0,)), deterministic, key)
        return self.skills.act(obs, z, deterministic=deterministic, key=key)

    def choose_z(self, x, *, deterministic=True, key=None):
        """The controller's z [..., d] for x [..., obs + extras]: u ~ f(·|x) in [-1, 1]^k, then z = z_map(u)."""
        self._need_skills("choose_z")
        if key is None and not (isinstance(deterministic, bool) and deterministic):
            raise ValueError("choose_z(..., deterministic=False) needs key=<PRNG key>")
        fn = _choose_z_jit if isinstance(deterministic, bool) else _choose_z
        return fn(self, jnp.asarray(x, jnp.float32), deterministic, key)

    def x_of(self, state) -> jax.Array:
        """x = the transfer task's observation plus its controller-only extras."""
        from skill_mjx.transfer import _x

        return _x(self.env, state)

    def rollout(self, z=None, key=None, *, batch: int = 1, steps: int | None = None, deterministic: bool = True,
                states: bool | int = False) -> Rollout:
        """Episodes of the transfer task. z=None: the controller picks z every ``z_period`` steps
        (``batch`` episodes); z [..., d]: the frozen skills with z held. Scratch: its flat policy."""
        if key is None:
            raise ValueError("rollout needs a PRNG key")
        steps = steps or self.episode_length
        if z is None:
            task = jnp.zeros((batch,), jnp.int32)
            return _run_episodes(self, jnp.zeros((batch, self.z_dim)), task, key, steps, deterministic, states,
                                 controller=True)
        z = jnp.asarray(z, jnp.float32)
        return _run_episodes(self, z, jnp.zeros(z.shape[:-1], jnp.int32), key, steps, deterministic, states)

    def evaluate(self, episodes: int | None = None, samples: int | None = None, key=None) -> dict:
        """The fixed protocol on the env the learner trained on (macro steps of ``z_period`` task steps)."""
        return _evaluate(self, self.train_env, episodes, samples, key)


def _choose_z(model: TransferModel, x, deterministic, key):
    from skill_mjx.transfer import z_map

    u = _policy_action_impl(model.nets.policy, model.params.policy, model.norm, x, jnp.zeros(x.shape[:-1] + (0,)),
                            deterministic, key)
    return z_map(_as_skills(model.skills))[1](u)


_choose_z_jit = jax.jit(_choose_z, static_argnums=2)


def _as_skills(m: SkillModel):
    from skill_mjx.transfer import Skills

    return Skills(m.nets, m.params.policy, m.params.embedding, m.norm, m.params.inference)


# ------------------------------------------------------------------ rollouts and evaluation


@functools.partial(jax.jit, static_argnames=("steps", "deterministic", "states", "controller"))
def _run_episodes(model, z, task, key, steps: int, deterministic: bool, states: bool | int, controller: bool = False):
    batch = z.shape[:-1]
    n = math.prod(batch)
    keep = n if states is True else int(states)  # episodes whose Data is kept: the last `keep`
    z, task = z.reshape(n, z.shape[-1]), task.reshape(n)
    env = model.env
    scratch = isinstance(model, TransferModel) and model.skills is None
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, n), task)

    def pick_z(s, z_now, i, k):
        if not controller or scratch:
            return z_now
        z_new = model.choose_z(model.x_of(s), deterministic=deterministic, key=k)
        return jnp.where(i % model.z_period == 0, z_new, z_now)

    def body(carry, inp):
        s, z_now = carry
        i, k = inp
        k_z, k_a = jax.random.split(k)
        z_now = pick_z(s, z_now, i, k_z)
        if scratch:
            a = model.act(model.x_of(s), deterministic=deterministic, key=k_a)
        else:
            a = model.act(s.obs, z_now, deterministic=deterministic, key=k_a)
        nxt = jax.vmap(env.step)(s, a)
        kept = jax.tree.map(lambda x: x[n - keep:], nxt.pipeline_state) if keep else None
        out = (nxt.obs, a, nxt.reward, nxt.metrics["success"], z_now, kept)
        return (nxt, z_now), out

    xs = (jnp.arange(steps), jax.random.split(k_act, steps))
    _, (obs, act, rew, succ, zs, data) = jax.lax.scan(body, (state, z), xs)
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  [L, n, ...] -> [n, L, ...]
    obs = jnp.concatenate([state.obs[:, None], tm(obs)], 1)
    if keep:
        data = jax.tree.map(lambda first, rest: jnp.concatenate([first[n - keep:, None], tm(rest)], 1),
                            state.pipeline_state, data)
    out = Rollout(obs=obs, action=tm(act), reward=tm(rew), success=tm(succ), z=tm(zs), task=task, states=None)
    out = jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), out)
    if keep and states is True:
        data = jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), data)
    return out.replace(states=data)


@functools.lru_cache(maxsize=16)
def _evaluator(nets, env, episode_length: int, episodes: int, samples: int):
    from skill_mjx.evaluation import make_evaluator

    return jax.jit(make_evaluator(nets, env, episode_length, episodes, samples))


def _evaluate(model, env, episodes, samples, key) -> dict:
    cfg = model.config
    episode_length = cfg.episode_length or env.episode_length
    key = jax.random.PRNGKey(10_000 + cfg.seed) if key is None else key
    evaluate = _evaluator(model.nets, env, int(episode_length), int(episodes or cfg.eval_episodes),
                          int(samples or cfg.eval_samples))
    return jax.device_get(evaluate(model.params, model.norm, key))


# ------------------------------------------------------------------ loading


def is_transfer_run(run_dir) -> bool:
    return (Path(run_dir) / "transfer.json").is_file()


def _restore(run_dir: Path, env, step: int | None):
    from skill_mjx.export import restore_params

    learner, params, norm, _, _ = restore_params(run_dir, step=step, env=env)
    return learner.nets, params, norm


def _check_run_dir(run_dir: Path) -> None:
    from skill_mjx.transfer import is_sweep_dir

    if not run_dir.is_dir():
        raise ConfigError(f"run folder {run_dir} does not exist")
    if is_sweep_dir(run_dir):
        points = sorted(p.name for p in (run_dir / "points").iterdir() if p.is_dir())
        raise ConfigError(f"{run_dir} is a sweep folder; load one of its points, e.g. {run_dir / 'points' / (points or ['0'])[0]}")


def _transfer_z_period(run_dir: Path, info: dict, cfg: Config) -> int:
    """The controller's period: transfer.json's ``z_period``, else read off the logged env steps.

    The transfer learner's config stores z_period=0 (the period lives in the env), but every
    chunk advances chunk_iters·num_envs macro steps of z_period task steps each.
    """
    if info.get("z_period"):
        return int(info["z_period"])
    metrics = run_dir / "metrics.jsonl"
    if metrics.is_file():
        for line in metrics.read_text().splitlines():
            if line.strip():
                steps = json.loads(line).get("env_steps")
                per_chunk = cfg.chunk_iters * cfg.num_envs
                if steps and steps % per_chunk == 0:
                    return int(steps // per_chunk)
                break
    return DEFAULT_TRANSFER_Z_PERIOD


def _find_ckpt(ckpt: str, run_dir: Path) -> Path:
    for cand in (Path(ckpt), run_dir / ckpt, run_dir.parent / Path(ckpt).name):
        if (cand / "config.yaml").is_file():
            return cand
    raise ConfigError(f"transfer run {run_dir}: its pretraining run {ckpt!r} (transfer.json 'ckpt') is not found")


def load(run_dir, *, step: int | None = None) -> SkillModel | TransferModel:
    """Restore a run folder's trained pieces from its newest valid checkpoint (or `step`).

    A folder with ``transfer.json`` gives a `TransferModel` (its skills restored from
    the pretraining run it names), any other run folder a `SkillModel`. A run of a task of
    one's own loads without importing its module by hand when SKILL_MJX_TASK_MODULES names it:
    looking the task up imports the variable's modules (`envs.resolve`; `envs.TaskModuleError`
    names an entry that is missing or fails to import).
    """
    from skill_mjx import envs
    from skill_mjx.train import read_run_config

    run_dir = Path(run_dir)
    _check_run_dir(run_dir)
    cfg = read_run_config(run_dir)
    if not is_transfer_run(run_dir):
        # the lookup first: it imports SKILL_MJX_TASK_MODULES for a name not registered, families included
        if envs.resolve(cfg.task) in {t for _, t in envs.FAMILIES.values() if t}:
            raise ConfigError(f"{run_dir} trained on the transfer task {cfg.task!r} but has no transfer.json "
                              "(family, method, ckpt); write one to load it")
        env = envs.for_config(cfg)
        nets, params, norm = _restore(run_dir, env, step)
        return SkillModel(params=params, norm=norm, nets=nets, env=env, config=cfg, run_dir=str(run_dir))

    from skill_mjx.transfer import check_method, transfer_env

    info = json.loads((run_dir / "transfer.json").read_text())
    family, method = info.get("family"), info.get("method", "ours")
    check_method(method, None)
    skills = None
    if method != "scratch":
        if not info.get("ckpt"):
            raise ConfigError(f"transfer run {run_dir}: transfer.json names no pretraining run ('ckpt')")
        skills = load(_find_ckpt(info["ckpt"], run_dir))
    z_period = _transfer_z_period(run_dir, info, cfg)
    train_env = transfer_env(family, method, _as_skills(skills) if skills is not None else None, z_period)
    nets, params, norm = _restore(run_dir, train_env, step)
    return TransferModel(params=params, norm=norm, skills=skills, nets=nets, env=envs.make(family, stage="transfer"),
                         train_env=train_env, config=cfg, method=method, family=family, z_period=z_period,
                         run_dir=str(run_dir))
