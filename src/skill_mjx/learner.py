"""The compiled learner: `TrainState` and `make_train_step(config, env)`.

One call of `Learner.step` runs ``chunk_iters`` iterations inside one
`lax.scan`, each: draw z where due, act in all vmapped envs, insert one row
into replay, then ``updates_per_iter`` updates of all four networks (policy,
Q, inference, embedding) from sampled windows, and the target-network
update. Everything a sweep varies (α1–α3, learning rates, τ, the seed) lives
in the state as traced arrays, so ``jax.jit(jax.vmap(step))`` over stacked
states trains a whole sweep as one program.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct
from jax.flatten_util import ravel_pytree

from skill_mjx import networks as nw
from skill_mjx.config import ALPHA_RANGE, Config, ConfigError
from skill_mjx.embeddings import EmbeddingSpec
from skill_mjx.envs import State, VmapEnv, wrap
from skill_mjx.losses import HParams, Networks, Params, make_loss
from skill_mjx.replay import Replay, ReplayState, Transition, make_replay


@struct.dataclass
class ActorState:
    z: jax.Array  # [E, d] embedding in effect
    z_left: jax.Array  # [E] int32 steps until z is redrawn (<= 0: draw now)
    logb_z: jax.Array  # [E] log b(z|t) of the current draw
    ep_return: jax.Array  # [E] task return of the running episode


@struct.dataclass
class TrainState:
    params: Params
    target_q: Any
    opt_state: AdamState  # one Adam over all four networks (`adam_step`)
    norm: nw.RunningStats
    replay: ReplayState
    env_state: State  # batched [E]
    actor: ActorState
    hparams: HParams
    key: jax.Array
    iteration: jax.Array  # int32 iterations done (env steps of all envs)
    updates: jax.Array  # int32 learner updates done


def hparams_from(config: Config) -> HParams:
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return HParams(
        alpha1=f(config.alpha1), alpha2=f(config.alpha2), alpha3=f(config.alpha3),
        lr_policy=f(config.lr_policy), lr_q=f(config.lr_q), lr_inference=f(config.lr_inference),
        lr_embedding=f(config.lr_embedding), lr_embedding_switch=f(config.lr_embedding_switch), tau=f(config.tau),
    )


def alpha_step(alpha: jax.Array, entropy: jax.Array, lr: float, target: float) -> jax.Array:
    """An entropy weight after one update of SAC's temperature rule (Haarnoja et al. 2018, "SAC and
    applications", Eq. 18): a gradient step on log α of J = α · (H − H̄), H̄ = `target` (nats), H the
    update's estimate (α3: H[π], `entropy/policy`; α1: H[p(z|t)], `entropy/embedding`):
    log α ← log α − lr · (H − H̄), kept in config.ALPHA_RANGE. Too little entropy raises α, too much lowers it."""
    return jnp.clip(alpha * jnp.exp(-lr * (entropy - target)), *ALPHA_RANGE)


def make_networks(config: Config, env) -> Networks:
    dim = {"taskid": env.num_tasks, "none": 0}.get(config.embedding, config.latent_dim)
    spec = EmbeddingSpec(config.embedding, dim, config.temperature, config.std_bound, config.embedding_log_std_max)
    return Networks(
        policy=nw.Policy(config.policy_hidden, env.action_size, dtype=config.compute_dtype, fold_bias=config.fold_bias,
                         std_bound=config.std_bound),
        q=(nw.QNetwork(config.q_hidden, dtype=config.compute_dtype, fold_bias=config.fold_bias) if config.q_critics == 1
           else nw.QEnsemble(config.q_hidden, config.q_critics, dtype=config.compute_dtype, fold_bias=config.fold_bias)),
        inference=nw.Inference(config.inference_hidden, spec.params_size, config.inference_action, dtype=config.compute_dtype,
                               fold_bias=config.fold_bias),
        embedding=nw.Embedding(spec.params_size),
        spec=spec,
        num_tasks=env.num_tasks,
        seq_len=config.seq_len,
        history=config.history,
        gamma=config.gamma,
        retrace_lambda=config.retrace_lambda,
        trace_z_ratio=config.trace_z_ratio,
    )


_ADAM_B1, _ADAM_B2, _ADAM_EPS = 0.9, 0.999, 1e-8  # optax.adam's defaults


@struct.dataclass
class AdamState:
    """One Adam over all four networks: moments as flat vectors in `Params` leaf order."""

    mu: jax.Array
    nu: jax.Array
    count: jax.Array  # int32 steps taken


def _sizes(params: Params) -> list[int]:
    """Parameters per network, in `ravel_pytree(params)`'s order (the fields of `Params`)."""
    return [sum(x.size for x in jax.tree.leaves(getattr(params, f.name))) for f in dataclasses.fields(Params)]


def _per_network(values, sizes: list[int]) -> jax.Array:
    """A flat vector holding values[i] over network i's span (fuses into its consumer)."""
    return jnp.concatenate([jnp.full((n,), v, jnp.float32) for v, n in zip(values, sizes)])


def adam_init(params: Params) -> AdamState:
    zeros = jnp.zeros_like(ravel_pytree(params)[0])
    return AdamState(mu=zeros, nu=zeros, count=jnp.zeros((), jnp.int32))


def adam_step(grads: Params, state: AdamState, hp: HParams, max_grad_norm: float):
    """One Adam step of all four networks on one flat vector (one concatenation, one fused
    elementwise update, instead of three optimisers' chains per leaf). Equals optax's
    `chain(clip_by_global_norm, adam(lr))` per group: actor (policy + embedding, the embedding's
    step at lr_embedding when it is > 0, from step lr_embedding_switch + 1 on), Q, inference.

    Returns (the flat step, in `ravel_pytree(grads)`'s layout; the new state; finite): finite is
    False when any gradient is non-finite; the caller then keeps the old state and applies nothing."""
    sizes = _sizes(grads)
    g = ravel_pytree(grads)[0]
    ends = [sum(sizes[: i + 1]) for i in range(len(sizes))]
    sq = [jnp.sum(jnp.square(g[e - n : e])) for n, e in zip(sizes, ends)]  # per network, static slices
    finite = jnp.isfinite(sum(sq))
    if max_grad_norm > 0:  # clipping groups: actor (policy + embedding), Q, inference
        norms = [jnp.sqrt(sq[0] + sq[3]), jnp.sqrt(sq[1]), jnp.sqrt(sq[2])]
        scale = [jnp.where(n < max_grad_norm, 1.0, max_grad_norm / jnp.where(n > 0, n, 1.0)) for n in norms]
        g = g * _per_network([scale[0], scale[1], scale[2], scale[0]], sizes)
    count = state.count + 1
    mu = _ADAM_B1 * state.mu + (1.0 - _ADAM_B1) * g
    nu = _ADAM_B2 * state.nu + (1.0 - _ADAM_B2) * g * g
    t = count.astype(jnp.float32)
    slow = (hp.lr_embedding > 0) & (t > hp.lr_embedding_switch)  # after `switch` steps at lr_policy
    emb_lr = jnp.where(slow, hp.lr_embedding, hp.lr_policy)
    lr = _per_network([hp.lr_policy, hp.lr_q, hp.lr_inference, emb_lr], sizes)
    u = -lr * (mu / (1.0 - _ADAM_B1**t)) / (jnp.sqrt(nu / (1.0 - _ADAM_B2**t)) + _ADAM_EPS)
    return u, AdamState(mu=mu, nu=nu, count=count), finite


@dataclasses.dataclass(frozen=True)
class Learner:
    """What `make_train_step` builds: static pieces plus the two compiled functions."""

    config: Config
    env: Any  # the wrapped, vmapped env
    nets: Networks
    replay: Replay
    init: Callable[[jax.Array, HParams], TrainState]
    step: Callable[[TrainState], tuple[TrainState, dict]]  # one compiled chunk
    trace_count: Callable[[], int]  # times `step` was traced (recompiles show here)

    @property
    def env_steps_per_chunk(self) -> int:
        return self.config.chunk_iters * self.config.num_envs


DEFAULT_GATE = "cond"  # make_train_step's warm-up gate (bench.py records it)


class Bound:
    """A jitted function with its first argument bound: called like the function of the rest, and
    lowered (``.lower(...)``, for `bench`) with that argument too. The learner's and the evaluator's
    (`evaluation.compile_evaluator`) way to pass a transfer's frozen skill arrays as an argument."""

    def __init__(self, fn, first):
        self.fn, self.first = fn, first

    def __call__(self, *args):
        return self.fn(self.first, *args)

    def lower(self, *args):
        return self.fn.lower(self.first, *args)


def _arrays_as_arguments(config: Config, env, donate: bool, gate: str) -> Learner:
    """`make_train_step` for an env with frozen arrays of its own (``env.arrays()``, rebuilt by
    ``env.with_arrays(a)``: a transfer's skills). Closed over, jit would embed them in the programs
    as constants, so every checkpoint's transfer would be a new program; here they are the programs'
    first argument, and transfers of checkpoints of the same shapes are one program (one compile in
    a process, persistent-cache hits across processes)."""
    base = make_train_step(config, env, donate=False, gate=gate, lift=False)  # static pieces only
    traces = [0]

    def inner(arrays) -> Learner:
        return make_train_step(config, env.with_arrays(arrays), donate=False, gate=gate, lift=False)

    def init(arrays, key, hp):
        return inner(arrays).init(key, hp)

    def chunk(arrays, ts):  # named as the plain learner's program (jit(chunk) in JAX's logs)
        traces[0] += 1
        return inner(arrays).step(ts)

    arrays = env.arrays()
    return dataclasses.replace(base, init=Bound(jax.jit(init), arrays),
                               step=Bound(jax.jit(chunk, donate_argnums=(1,) if donate else ()), arrays),
                               trace_count=lambda: traces[0])


def make_train_step(config: Config, env, donate: bool = True, axis_name: str | None = None, gate: str = DEFAULT_GATE,
                    lift: bool = True) -> Learner:
    """Build the learner for `config` on `env` (an unwrapped registered task).

    axis_name: the learner is one shard of a data-parallel run (`skill_mjx.parallel`): `config`
    holds one shard's envs, replay and batch; gradients, losses and the observation statistics
    are averaged over the named axis (vmap or shard_map), so every shard keeps the same params.
    gate: how an iteration skips learning until the replay holds enough rows: "cond" (default)
    branches with `lax.cond`; "mask" always computes the updates and keeps their result only when
    ready, so the compiled loop has no data-dependent branch. Both give the same result; the choice
    is for speed and is measured side by side by `bench/bench.py`'s ablation section (on CPU the
    mask is slower: XLA fuses the replay insert with the sampling gather and then copies the whole
    buffer every iteration; docs/performance.md).
    An env with frozen arrays (``env.arrays()`` and ``env.with_arrays(a)``, a transfer's skill
    env) gets them as an argument of its programs, not as constants (`_arrays_as_arguments`;
    lift=False embeds them, as does a data-parallel shard).
    Raises `ConfigError` naming the value when sizes are inconsistent.
    """
    if gate not in ("mask", "cond"):
        raise ValueError(f"gate must be 'mask' or 'cond', got {gate!r}")
    if lift and axis_name is None and hasattr(env, "arrays"):
        return _arrays_as_arguments(config, env, donate, gate)
    episode_length = config.episode_length or env.episode_length
    z_period = config.z_period or episode_length
    venv = VmapEnv(wrap(env, episode_length), config.num_envs)
    nets = make_networks(config, env)
    try:
        replay = make_replay(config.replay_capacity, config.num_envs, config.seq_len, config.history, config.batch_size)
    except ValueError as e:
        raise ConfigError(str(e)) from e
    loss_fn = make_loss(nets)
    E, T, d = config.num_envs, env.num_tasks, nets.z_dim
    min_rows = max(replay.window, -(-config.learning_starts // E))
    target_entropy = config.target_entropy * env.action_size  # H̄ of the tuned α3 (lr_alpha3 > 0), nats
    target_embedding = config.target_embedding_entropy * nets.z_dim  # H̄ of the tuned α1 (lr_alpha1 > 0), nats

    def init(key: jax.Array, hp: HParams, shard: jax.Array | None = None) -> TrainState:
        """shard: this shard's index; its envs and RNG stream differ, its networks do not."""
        k_env, k_pi, k_q, k_inf, k_emb, key = jax.random.split(key, 6)
        if shard is not None:
            k_env, key = jax.random.fold_in(k_env, shard), jax.random.fold_in(key, shard)
        env_state = venv.reset(k_env)
        obs = jnp.zeros((env.obs_size,))
        act = jnp.zeros((env.action_size,))
        z = jnp.zeros((d,))
        seg = jnp.zeros((config.history + 1, env.obs_size))
        params = Params(
            policy=nets.policy.init(k_pi, obs, z),
            q=nets.q.init(k_q, obs, act, z, jnp.zeros((T,))),
            inference=nets.inference.init(k_inf, seg, act),
            embedding=nets.embedding.init(k_emb, jnp.zeros((T,))),
        )
        opt_state = adam_init(params)
        example = Transition(
            obs=obs, next_obs=obs, action=act, action_raw=act, reward=jnp.zeros(()), terminal=jnp.zeros(()),
            boundary=jnp.zeros(()), valid=jnp.zeros(()), task=jnp.zeros((), jnp.int32), ep_step=jnp.zeros((), jnp.int32),
            z=z, z_drawn=jnp.zeros(()), logb_a=jnp.zeros(()), logb_z=jnp.zeros(()),
        )
        actor = ActorState(jnp.zeros((E, d)), jnp.zeros((E,), jnp.int32), jnp.zeros((E,)), jnp.zeros((E,)))
        return TrainState(
            params=params, target_q=params.q, opt_state=opt_state, norm=nw.RunningStats.create(env.obs_size),
            replay=replay.init(example), env_state=env_state, actor=actor, hparams=hp, key=key,
            iteration=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32),
        )

    # ---------------------------------------------------------------- learning
    def update(ts: TrainState, key: jax.Array, ready=True) -> tuple[TrainState, dict]:
        """One update; with ready False (warm-up under gate="mask") it changes nothing."""
        k_sample, k_loss = jax.random.split(key)
        with jax.named_scope("sample"):
            win = replay.sample(ts.replay, k_sample)  # leaves [B, H+N+1, ...]
        (total, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            ts.params, ts.target_q, ts.norm, win, ts.hparams, k_loss
        )
        if axis_name is not None:  # data parallel: the mean over shards (equal batch sizes)
            total, metrics, grads = jax.lax.pmean((total, metrics, grads), axis_name)
        hp, p = ts.hparams, ts.params
        u, new_opt, finite = adam_step(grads, ts.opt_state, hp, config.max_grad_norm)
        # A non-finite loss or gradient skips the update (counted) instead of poisoning the run.
        finite = jnp.isfinite(total) & finite
        ok = finite & ready
        u = jnp.where(ok, u, 0.0)  # one select over the flat step instead of one per leaf
        new_opt = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new_opt, ts.opt_state)
        new_params = jax.tree.map(jnp.add, p, ravel_pytree(p)[1](u))
        updates = ts.updates + ok.astype(jnp.int32)
        if config.target_update == "polyak":
            target = jax.tree.map(lambda t, q: jnp.where(ready, t + hp.tau * (q - t), t), ts.target_q, new_params.q)
        else:
            copy = ok & (updates % config.target_period == 0)
            target = jax.tree.map(lambda t, q: jnp.where(copy, q, t), ts.target_q, new_params.q)
        metrics = dict(metrics, **{"learner/skipped_updates": 1.0 - finite.astype(jnp.float32)})
        # α3 and α1 live in the state's hparams: a resumed run goes on from the tuned values
        for field, lr, measured, h_bar in (("alpha3", config.lr_alpha3, "entropy/policy", target_entropy),
                                           ("alpha1", config.lr_alpha1, "entropy/embedding", target_embedding)):
            if lr > 0:
                alpha = getattr(hp, field)
                metrics[f"learner/{field}"] = alpha  # the value this update used (a fixed one is the config's)
                hp = hp.replace(**{field: jnp.where(ok, alpha_step(alpha, metrics[measured], lr, h_bar), alpha)})
        return ts.replace(params=new_params, opt_state=new_opt, target_q=target, updates=updates, hparams=hp), metrics

    def updates_block(ts: TrainState, key: jax.Array, ready=True):
        keys = jax.random.split(key, config.updates_per_iter)
        if config.updates_per_iter == 1:  # no loop of one trip
            ts, metrics = update(ts, keys[0], ready)
            return ts, metrics

        def body(carry, k):  # metrics summed in the carry: no per-update write of stacked outputs
            t, total = carry
            t, m = update(t, k, ready)
            return (t, jax.tree.map(jnp.add, total, m)), None

        zeros = jax.tree.map(jnp.zeros_like, template["learn"])
        (ts, total), _ = jax.lax.scan(body, (ts, zeros), keys)
        return ts, jax.tree.map(lambda x: x / config.updates_per_iter, total)

    # ------------------------------------------------------------------ acting
    def act(ts: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
        k_z, k_a = jax.random.split(key)
        s = ts.env_state
        norm = ts.norm.update(s.obs, axis_name) if config.normalize_obs else ts.norm  # every shard's obs
        task = s.info["task"]  # [E]
        need = ts.actor.z_left <= 0
        emb = nets.embed(ts.params.embedding, task)
        z_new = emb.sample(k_z)
        z = jnp.where(need[:, None], z_new, ts.actor.z)
        logb_z = jnp.where(need, emb.log_prob(z_new), ts.actor.logb_z)
        z_left = jnp.where(need, z_period, ts.actor.z_left) - 1
        mean, log_std = nets.policy.apply(ts.params.policy, norm.normalize(s.obs), z)
        a, u, logb_a = nw.tanh_gaussian_sample(k_a, mean, log_std)
        with jax.named_scope("env"):
            nxt = venv.step(s, a)
        trunc, nonfinite = nxt.info["truncation"], nxt.info["nonfinite"]
        trans = Transition(
            obs=s.obs, next_obs=nxt.info["last_obs"], action=a, action_raw=u, reward=nxt.reward,
            terminal=nxt.done * (1.0 - trunc) * (1.0 - nonfinite), boundary=nxt.done, valid=1.0 - nonfinite,
            task=task, ep_step=s.info["steps"], z=z, z_drawn=need.astype(jnp.float32), logb_a=logb_a, logb_z=logb_z,
        )
        ep_return = ts.actor.ep_return + nxt.reward
        ended = nxt.done * (1.0 - nonfinite)  # episodes that finished normally
        task_hot = jax.nn.one_hot(task, T)  # [E, T]
        per_task = task_hot * ended[:, None]
        # per env: the chunk adds them up and reduces over the envs once at its end (a reduction
        # here, every iteration, became one slow multi-output kernel with the auto-reset's selects)
        metrics = {
            "episodes": per_task,
            "return_sum": per_task * ep_return[:, None],
            "success_sum": per_task * nxt.metrics["success"][:, None],
            "nonfinite": nonfinite,
        }
        # the env's other per-step metrics (the arm's goal_distance, grasped, ...): per task, summed over the
        # steps that ran (the guard zeroes a non-finite step's), for the log's per-step means (train.chunk_record)
        if others := [k for k in nxt.metrics if k not in ("success", "nonfinite")]:
            stepped = task_hot * (1.0 - nonfinite)[:, None]
            metrics["task_steps"] = stepped
            metrics.update({f"env/{k}_sum": stepped * nxt.metrics[k][:, None] for k in others})
        actor = ActorState(
            z=z, z_left=jnp.where(nxt.done > 0, 0, z_left), logb_z=logb_z,
            ep_return=jnp.where(nxt.done > 0, 0.0, ep_return),
        )
        with jax.named_scope("insert"):
            buffer = replay.add(ts.replay, trans)
        return ts.replace(env_state=nxt, actor=actor, norm=norm, replay=buffer), metrics

    template: dict = {}

    def iteration(carry, _):
        # named scopes (act, act/env, act/insert, learn, learn/sample): the compiled ops' op_name
        # metadata, by which bench/profile_learner.py sorts a device trace's kernels into phases
        ts, act_total = carry
        key, k_act, k_upd = jax.random.split(ts.key, 3)
        with jax.named_scope("act"):
            ts, act_metrics = act(ts.replace(key=key), k_act)
            act_total = jax.tree.map(jnp.add, act_total, act_metrics)  # per env, summed over the chunk
        ready = replay.can_sample(ts.replay) & (ts.replay.count >= min_rows)
        with jax.named_scope("learn"):
            if gate == "mask":
                ts, learn_metrics = updates_block(ts, k_upd, ready)
            else:
                skip = lambda ts, k: (ts, jax.tree.map(jnp.zeros_like, template["learn"]))  # noqa: E731
                ts, learn_metrics = jax.lax.cond(ready, updates_block, skip, ts, k_upd)
        ts = ts.replace(iteration=ts.iteration + 1)
        return (ts, act_total), (learn_metrics, ready.astype(jnp.float32))

    traces = [0]

    def chunk(ts: TrainState) -> tuple[TrainState, dict]:
        traces[0] += 1
        template["learn"] = jax.eval_shape(update, ts, ts.key)[1]  # an updates block's metrics: the same tree
        act_zero = jax.tree.map(jnp.zeros_like, jax.eval_shape(act, ts, ts.key)[1])  # as the learn metrics' template
        (ts, act_m), (learn_m, ready) = jax.lax.scan(iteration, (ts, act_zero), None, length=config.chunk_iters)
        n_ready = jnp.maximum(jnp.sum(ready), 1.0)
        out = {k: jnp.sum(jnp.where(ready > 0, v, 0.0)) / n_ready for k, v in learn_m.items()}  # warm-up values unused
        out.update({k: jnp.sum(v, 0) for k, v in act_m.items()})  # over the envs
        out["learner/ready_frac"] = jnp.mean(ready)
        if axis_name is not None:  # counts add up over shards, learner metrics are already means
            out = {k: jax.lax.psum(v, axis_name) if k in act_m else v for k, v in out.items()}
        tasks = jnp.arange(T)
        dists = nets.embed(ts.params.embedding, tasks)
        out["embedding/entropy"] = dists.entropy()  # [T]
        out["embedding/kl"] = jax.vmap(lambda i: jax.vmap(lambda j: _kl(dists, i, j))(tasks))(tasks)  # [T, T]
        return ts, out

    return Learner(
        config=config,
        env=venv,
        nets=nets,
        replay=replay,
        init=jax.jit(init),
        step=jax.jit(chunk, donate_argnums=(0,) if donate else ()),
        trace_count=lambda: traces[0],
    )


def _kl(dists, i, j):
    """KL(p(z|t_i) || p(z|t_j)) from a batched distribution over all tasks."""
    pick = lambda k: jax.tree.map(lambda x: x[k], dists)  # noqa: E731
    return pick(i).kl(pick(j))
