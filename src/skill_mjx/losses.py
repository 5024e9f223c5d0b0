"""Critic (Retrace), actor + embedding (SVG) and inference losses.

`make_loss(nets)` closes over the static pieces and returns one pure
function whose gradient, taken once with respect to all four networks,
gives each network exactly the gradient of its own objective: every term
that belongs to another network's objective enters through
`jax.lax.stop_gradient` (tested in tests/test_losses.py).

Index convention (DESIGN "Learning"): a sampled window holds H history rows,
then rows s_0..s_N. Transition t = 0..N-1 leaves s_t; its reward and
discount are r_{t+1}, γ_{t+1} in `retrace_targets`' convention.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from skill_mjx import networks as nw
from skill_mjx.embeddings import Constant, EmbeddingSpec
from skill_mjx.replay import Transition
from skill_mjx.retrace import retrace_targets


@struct.dataclass
class Params:
    policy: Any
    q: Any
    inference: Any
    embedding: Any


@struct.dataclass
class HParams:
    """Settings a sweep varies: traced, so `jit(vmap(train))` is one program."""

    alpha1: jax.Array  # weight of H[p(z|t)] (Eq. 3, 5)
    alpha2: jax.Array  # weight of log q(z|a,s^H) in the reward (Eq. 3)
    alpha3: jax.Array  # weight of H[π(a|s,z)] (Eq. 3)
    lr_policy: jax.Array  # Adam step of policy and embedding
    lr_q: jax.Array
    lr_inference: jax.Array
    lr_embedding: jax.Array  # 0 = lr_policy
    lr_embedding_switch: jax.Array  # updates at lr_policy before lr_embedding applies (a fast-then-slow schedule)
    tau: jax.Array  # Polyak rate of the target Q


@dataclasses.dataclass(frozen=True)
class Networks:
    """Static modules and settings shared by acting and learning."""

    policy: nw.Policy
    q: nw.QNetwork
    inference: nw.Inference
    embedding: nw.Embedding
    spec: EmbeddingSpec
    num_tasks: int
    seq_len: int  # N
    history: int  # H
    gamma: float
    retrace_lambda: float
    trace_z_ratio: str  # "per_draw" | "every_step"

    @property
    def z_dim(self) -> int:
        return self.spec.dim

    def embed(self, params, task):
        """p(z|t) for integer task ids of any shape."""
        onehot = jax.nn.one_hot(task, self.num_tasks)
        if self.spec.kind == "taskid":
            return Constant(onehot)
        if self.spec.kind == "none":
            return Constant(jnp.zeros(onehot.shape[:-1] + (0,)))
        return self.spec.make(self.embedding.apply(params, onehot), prior=True)

    @property
    def critics(self) -> int:
        return self.q.n if isinstance(self.q, nw.QEnsemble) else 1

    def q_members(self, params, obs, action, z, task):
        """Every critic's Q: [n, ...] with several (Config.q_critics), [...] with one."""
        return self.q.apply(params, obs, action, z, jax.nn.one_hot(task, self.num_tasks))

    def q_value(self, params, obs, action, z, task):
        """The critic's value: with several critics their minimum (what the targets and the SVG step use)."""
        q = self.q_members(params, obs, action, z, task)
        return jnp.min(q, 0) if self.critics > 1 else q

    def infer(self, params, segment, action):
        out = self.inference.apply(params, segment, action)
        if not self.spec.learned:
            return Constant(jnp.zeros(out.shape[:-1] + (self.z_dim,)))
        return self.spec.make(out)


def segments(obs: jax.Array, ep_step: jax.Array, history: int, seq_len: int) -> jax.Array:
    """Inference segments s^H_t = [s_{t-H}, …, s_t] for t = 0..N-1 of one window.

    obs: [W, obs] normalised window; ep_step: [W] step within the episode.
    Returns [N, H+1, obs]; states before the episode's first are padded with it.
    """
    rows = history + jnp.arange(seq_len)  # [N]
    back = jnp.arange(history, -1, -1)  # [H+1]: H, …, 0
    idx = rows[:, None] - jnp.minimum(back[None, :], ep_step[rows][:, None])
    return obs[idx]


def sequence_mask(win: Transition, history: int, seq_len: int) -> jax.Array:
    """[B, N] 1 for transitions of the episode that s_0 belongs to, 0 after its end.

    m_0 = valid_0;  m_t = m_{t-1} · (1 − boundary_{t-1}) · valid_t.
    """
    cur = slice(history, history + seq_len)
    valid, boundary = win.valid[:, cur], win.boundary[:, cur]
    carry = jnp.concatenate([jnp.ones_like(boundary[:, :1]), 1.0 - boundary[:, :-1]], axis=1)
    return jnp.cumprod(carry * valid, axis=1)


def masked_means(rows, mask):
    """[Σ x·m / max(Σ m, 1) for x in rows]: the masked means of same-shaped arrays, as one
    reduction over their stack (one kernel on a GPU instead of one per array)."""
    sums = jnp.sum(jnp.stack([*rows, jnp.ones_like(mask)]) * mask, axis=tuple(range(1, mask.ndim + 1)))
    return sums[:-1] / jnp.maximum(sums[-1], 1.0)


def make_loss(nets: Networks):
    """Returns ``loss(params, target_q, norm, win, hp, key) -> (total, metrics)``.

    win: a replay window, leaves [B, H+N+1, ...]; norm: `RunningStats`.
    """
    H, N = nets.history, nets.seq_len
    cur = slice(H, H + N)
    sg = jax.lax.stop_gradient

    def loss(params: Params, target_q, norm: nw.RunningStats, win: Transition, hp: HParams, key):
        k_z, k_a = jax.random.split(key)  # one draw for both z samples, one for all three actions
        obs_all = norm.normalize(win.obs)  # [B, W, obs]
        obs = obs_all[:, cur]  # [B, N, obs] s_0..s_{N-1}
        next_obs = norm.normalize(win.next_obs[:, cur])  # [B, N, obs] s_1..s_N
        act, act_raw = win.action[:, cur], win.action_raw[:, cur]  # [B, N, A]
        z, task = win.z[:, cur], win.task[:, cur]  # [B, N, d], [B, N]
        mask = sequence_mask(win, H, N)  # [B, N]
        seg = jax.vmap(lambda o, e: segments(o, e, H, N))(obs_all, win.ep_step)  # [B, N, H+1, obs]

        # Fresh embedding samples: z_v for bootstrapping where z is redrawn at s_{t+1}
        # (no gradient), z_new for the SVG step (reparameterised, gradient reaches φ).
        emb = nets.embed(params.embedding, task)
        z_fresh, z_new = emb.sample(k_z, 2)
        z_fresh = sg(z_fresh)
        z_next_drawn = win.z_drawn[:, H + 1 : H + N + 1] * (1.0 - win.boundary[:, cur])  # [B, N]
        z_v = jnp.where(z_next_drawn[..., None] > 0, z_fresh, z)

        # The policy's three uses, one noise draw: at (s_t, z_t) for H[π] and the trace ratio
        # and at (s_{t+1}, z_v) for V, in one call without gradient (they only enter targets);
        # at (s_t, z_new) for SVG, with gradient: the backward pass runs over that one alone.
        eps = jax.random.normal(k_a, (3,) + act.shape)
        means, log_stds = sg(nets.policy.apply(params.policy, jnp.stack([obs, next_obs]), jnp.stack([z, z_v])))
        a_sg, _, logp_sg = nw.tanh_gaussian_from_noise(eps[:2], means, log_stds)  # [2, B, N, (A)]
        mean, log_std = means[0], log_stds[0]  # π(·|s_t, z_t): the trace ratio
        logp_fresh, a_n = logp_sg[0], a_sg[1]  # H[π] at s_t; a_n ~ π(·|s_{t+1}, z_v) for V
        a_new, _, logp_new = nw.tanh_gaussian_from_noise(eps[2], *nets.policy.apply(params.policy, obs, z_new))

        # Q in two calls: with gradient, online Q(s,a) (critic) and online Q without parameter
        # gradient at (s, a_new, z_new) (SVG), vmapped over the two parameter sets; without,
        # target Q'(s_{t+1}, a_n) and Q'(s_t, a_t) (Retrace), one parameter set over stacked
        # inputs. Kept apart so that the backward pass runs over the first pair only.
        # Several critics (Config.q_critics, clipped double-Q): each regresses on one target built from
        # the target critics' minimum, and the SVG step climbs the online critics' minimum.
        q_of = lambda p, o, a, zz: nets.q_members(p, o, a, zz, task)  # noqa: E731
        q_online, q_new = jnp.unstack(jax.vmap(q_of)(jax.tree.map(lambda q: jnp.stack([q, sg(q)]), params.q),
                                                     jnp.stack([obs, obs]), jnp.stack([act, a_new]), jnp.stack([z, z_new])))
        v_next, q_target_sa = jnp.unstack(sg(jax.vmap(q_of, in_axes=(None, 0, 0, 0))(
            target_q, jnp.stack([next_obs, obs]), jnp.stack([a_n, act]), jnp.stack([z_v, z]))))
        if nets.critics > 1:  # [n, B, N] -> [B, N]
            q_new, v_next, q_target_sa = (jnp.min(x, 0) for x in (q_new, v_next, q_target_sa))

        # Inference q(z|a, s^H): one call; its value enters the reward without gradient.
        log_q_live = nets.infer(params.inference, seg, act).log_prob(z)  # [B, N]
        log_q = sg(log_q_live)

        # --- critic: Retrace on entropy-augmented rewards (Eq. 3, 4, 7) ---------------
        # r̂ = r + α2·log q(z|a,s^H) + α3·H[π(·|s,z)], current networks, no gradient.
        r_hat = win.reward[:, cur] + hp.alpha2 * log_q - hp.alpha3 * logp_fresh  # [B, N]
        # Trace weights c_t (t = 1..N-1): π/b for the action, p/b for z once per draw.
        log_pi = nw.tanh_gaussian_log_prob(act_raw, mean, log_std)
        log_pz = sg(emb.log_prob(z))
        z_weight = win.z_drawn[:, cur] if nets.trace_z_ratio == "per_draw" else 1.0
        log_rho = log_pi - win.logb_a[:, cur] + z_weight * (log_pz - win.logb_z[:, cur])
        cut = (win.boundary[:, H : H + N - 1] > 0) | (win.valid[:, H + 1 : H + N] < 1)
        log_rho = jnp.where(cut, -jnp.inf, log_rho[:, 1:])  # [B, N-1]
        discount = nets.gamma * (1.0 - win.terminal[:, cur])
        targets = jax.vmap(retrace_targets, in_axes=(0, 0, 0, 0, 0, None))(
            q_target_sa[:, 1:], v_next, r_hat, discount, log_rho, nets.retrace_lambda
        )

        # --- actor + embedding: SVG of Q + α3·H[π] + α1·H[p(z|t)] (Eq. 5, 14, 15) ------
        objective = q_new - hp.alpha3 * logp_new + hp.alpha1 * emb.entropy()

        # The three losses (critic: squared Retrace error; actor: −objective; inference:
        # −log q(z|a, s^H) on replayed segments, Eq. 6) and the metrics' masked means, all in ONE
        # reduction over their stack (one kernel on a GPU instead of one per term). Only the loss
        # rows carry a gradient, each exactly that of its own masked mean.
        critic_sq, q_mean = (q_online - sg(targets)) ** 2, q_online
        if nets.critics > 1:  # the critics' mean squared error (each its own gradient) and mean Q
            critic_sq, q_mean = jnp.mean(critic_sq, 0), jnp.mean(q_online, 0)
        rows = [critic_sq, -objective, -log_q_live,
                sg(q_mean), sg(targets), sg(-logp_fresh), sg(emb.entropy()), log_q]
        means = masked_means(rows, mask)
        critic, actor, inference = means[0], means[1], means[2]
        total = critic + actor + inference
        names = ("loss/critic", "loss/actor", "loss/inference", "q/online", "q/target", "entropy/policy",
                 "entropy/embedding", "inference/log_q")
        metrics = {n: means[i] for i, n in enumerate(names)}
        metrics["trace/c_mean"] = jnp.mean(jnp.minimum(1.0, jnp.exp(log_rho)))  # unmasked, [B, N-1]
        metrics["replay/mask_frac"] = jnp.mean(mask)
        return total, metrics

    return loss
