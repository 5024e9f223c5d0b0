"""Flax modules of the method (defaults from the paper's Table 1) and the
squashed-Gaussian policy distribution.

* embedding p_φ(z|t): a linear map from the one-hot task id to the
  embedding's distribution parameters (A.7.2);
* policy π_θ(a|s,z): MLP 100-100, ELU, Gaussian mean and log-std, squashed by
  tanh into [-1, 1] (the env scales to actuator limits);
* Q_ϕ(s,a;z,t): MLP 200-200, ELU, scalar (`QEnsemble`: several, for clipped double-Q);
* inference q_ψ(z|a,s^H): MLP 100-100, ELU, over the flattened segment of H+1
  states and the action, to the embedding class's parameters.
Observation normalisation (running mean/var) is a separate piece of the
networks' state, `RunningStats`, applied before every network.
"""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

POLICY_LOG_STD_MIN, POLICY_LOG_STD_MAX = -5.0, 2.0
STD_BOUNDS = ("clip", "soft")


def bound_log_std(x: jax.Array, lo: float, hi: float, kind: str = "clip") -> jax.Array:
    """A log std kept in [lo, hi] (Config.std_bound).

    ``clip``: ``jnp.clip``; its gradient is zero outside the bounds, so a log std pushed past one
    (by Adam's constant-size steps under a small entropy weight) stays there whatever the loss
    asks later. ``soft``: ``hi - softplus(hi - x)``, then ``lo + softplus(. - lo)`` (the bounded
    log variance of Chua et al. 2018, PETS): close to x inside the bounds, smooth, at most
    softplus(hi - lo) - (hi - lo) (9e-4 for [-5, 2]) beyond them, and its gradient shrinks
    towards a bound but stays nonzero (until float32 underflow, ~100 past it), so every term of
    the loss keeps its say in which way the log std moves.
    """
    if kind == "clip":
        return jnp.clip(x, lo, hi)
    if kind != "soft":
        raise ValueError(f"std_bound must be one of {STD_BOUNDS}, got {kind!r}")
    x = hi - jax.nn.softplus(hi - x)
    return lo + jax.nn.softplus(x - lo)


class FoldedDense(nn.Module):
    """`nn.Dense` with its bias folded into the matmul: ``[x, 1] @ [[W], [b]]``.

    The same parameters (``kernel`` [in, out], ``bias`` [out], the same initialisers) and the
    same function up to float rounding, so checkpoints are interchangeable with `nn.Dense`.
    What differs is the backward pass: the bias gradient comes out of the weight-gradient
    matmul as its last row, instead of a separate reduction over the batch (12 % of an update's
    GPU time at 256 x 10, docs/performance.md §3f). `Config.fold_bias` picks it.
    """

    features: int
    kernel_init: Any = nn.initializers.lecun_normal()
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", self.kernel_init, (x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        x1 = jnp.concatenate([x.astype(self.dtype), jnp.ones(x.shape[:-1] + (1,), self.dtype)], -1)
        return x1 @ jnp.concatenate([kernel, bias[None]], 0).astype(self.dtype)


class MLP(nn.Module):
    """Hidden layers compute in `dtype` (float32, or bfloat16 for mixed precision); the
    parameters and the output layer stay float32, so outputs are float32 either way.
    fold_bias: every layer a `FoldedDense` (same parameters, bias inside the matmul)."""

    hidden: Sequence[int]
    out: int
    final_scale: float = 1.0
    dtype: str = "float32"
    fold_bias: bool = False

    @nn.compact
    def __call__(self, x):
        dense = FoldedDense if self.fold_bias else nn.Dense
        for i, h in enumerate(self.hidden):  # names as nn.Dense's own, either way
            x = nn.elu(dense(h, dtype=jnp.dtype(self.dtype), name=f"Dense_{i}")(x))
        init = nn.initializers.variance_scaling(self.final_scale, "fan_in", "uniform")
        return dense(self.out, kernel_init=init, dtype=jnp.float32, name=f"Dense_{len(self.hidden)}")(x)


class Policy(nn.Module):
    """π(a|s,z) -> (mean, log_std) of the pre-tanh Gaussian."""

    hidden: Sequence[int]
    action_size: int
    dtype: str = "float32"
    fold_bias: bool = False
    std_bound: str = "clip"

    @nn.compact
    def __call__(self, obs, z):
        out = MLP(self.hidden, 2 * self.action_size, final_scale=0.01, dtype=self.dtype, fold_bias=self.fold_bias)(jnp.concatenate([obs, z], -1))
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, bound_log_std(log_std, POLICY_LOG_STD_MIN, POLICY_LOG_STD_MAX, self.std_bound)


class QNetwork(nn.Module):
    """Q(s,a;z,t) -> scalar."""

    hidden: Sequence[int]
    dtype: str = "float32"
    fold_bias: bool = False

    @nn.compact
    def __call__(self, obs, action, z, task_onehot):
        x = jnp.concatenate([obs, action, z, task_onehot], -1)
        return MLP(self.hidden, 1, dtype=self.dtype, fold_bias=self.fold_bias)(x)[..., 0]


class QEnsemble(nn.Module):
    """`n` independent critics Q_i(s,a;z,t) -> [n, ...] (Config.q_critics; clipped double-Q reads their
    minimum). One vmapped module: the members' parameters stacked on a leading axis."""

    hidden: Sequence[int]
    n: int
    dtype: str = "float32"
    fold_bias: bool = False

    @nn.compact
    def __call__(self, obs, action, z, task_onehot):
        members = nn.vmap(QNetwork, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None,
                          out_axes=0, axis_size=self.n)
        return members(self.hidden, self.dtype, self.fold_bias, name="critics")(obs, action, z, task_onehot)


class Inference(nn.Module):
    """q(z|a, s^H): segment [..., H+1, obs] and action -> embedding params.

    use_action False: q(z|s^H), the states alone (the paper's Fig. 1 reading)."""

    hidden: Sequence[int]
    params_size: int
    use_action: bool = True
    dtype: str = "float32"
    fold_bias: bool = False

    @nn.compact
    def __call__(self, segment, action):
        if self.params_size == 0:  # taskid / none baselines: nothing to infer
            return jnp.zeros(action.shape[:-1] + (0,))
        flat = segment.reshape(segment.shape[:-2] + (-1,))
        x = jnp.concatenate([flat, action], -1) if self.use_action else flat
        return MLP(self.hidden, self.params_size, dtype=self.dtype, fold_bias=self.fold_bias)(x)


class Embedding(nn.Module):
    """p(z|t): linear map from the one-hot task id to embedding params."""

    params_size: int

    @nn.compact
    def __call__(self, task_onehot):
        if self.params_size == 0:
            return jnp.zeros(task_onehot.shape[:-1] + (0,))
        return nn.Dense(self.params_size, kernel_init=nn.initializers.normal(0.1))(task_onehot)


# --- squashed Gaussian ---------------------------------------------------------------


def _log_det_tanh(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2), stably: 2·(log 2 − u − softplus(−2u))."""
    return 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))


def gaussian_log_prob(u, mean, log_std):
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def tanh_gaussian_sample(key, mean, log_std):
    """Reparameterised a = tanh(mean + std·ε); returns (a, u, log π(a))."""
    return tanh_gaussian_from_noise(jax.random.normal(key, mean.shape, mean.dtype), mean, log_std)


def tanh_gaussian_from_noise(eps, mean, log_std):
    """`tanh_gaussian_sample` for given standard-normal noise ε (one draw shared by several calls)."""
    u = mean + jnp.exp(log_std) * eps
    logp = gaussian_log_prob(u, mean, log_std) - jnp.sum(_log_det_tanh(u), axis=-1)
    return jnp.tanh(u), u, logp


def tanh_gaussian_log_prob(u, mean, log_std):
    """log π(a) of a = tanh(u), from the stored pre-tanh u (no atanh needed)."""
    return gaussian_log_prob(u, mean, log_std) - jnp.sum(_log_det_tanh(u), axis=-1)


# --- observation normalisation --------------------------------------------------------


@struct.dataclass
class RunningStats:
    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, size: int) -> "RunningStats":
        return cls(jnp.zeros(size), jnp.ones(size), jnp.zeros(()))

    def update(self, x: jax.Array, axis_name=None) -> "RunningStats":
        """Merge a batch x [n, size] (Chan et al. parallel variance).

        axis_name: x is one shard's part of the batch (equal parts); the moments of the whole
        batch are averaged over the named axes, so every shard merges the same statistics."""
        n = x.shape[0]
        b_mean, b_var = jnp.mean(x, 0), jnp.var(x, 0)
        if axis_name is not None:
            b_mean, b_sq = jax.lax.pmean((b_mean, jnp.mean(x * x, 0)), axis_name)
            b_var = jnp.maximum(b_sq - b_mean * b_mean, 0.0)
            n = n * jax.lax.psum(1, axis_name)
        total = self.count + n
        delta = b_mean - self.mean
        mean = self.mean + delta * n / total
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        return RunningStats(mean, m2 / total, total)

    def normalize(self, x: jax.Array) -> jax.Array:
        return jnp.clip((x - self.mean) / jnp.sqrt(self.var + 1e-4), -10.0, 10.0)
