"""Skill-embedding distributions p(z|t) and q(z|a, s^H).

Two classes share one small interface (``sample``, ``log_prob``,
``entropy``, ``kl``), built from raw network outputs by `make_distribution`:

* ``gaussian``: diagonal Gaussian over distrax, params = [mean, log_std]
  (2·dim); samples are reparameterised (paper A.5.1, ε_z ~ N(0, I)).
* ``taskid`` / ``none``: the baselines' deterministic z (one-hot task id,
  or nothing), as a `Constant`.
* ``bernoulli``: a multivariate Bernoulli of ``dim`` bits through its
  Concrete (binary Gumbel-softmax) relaxation (Maddison et al. 2017), params
  = logits (dim). Samples y = sigmoid((l + L)/τ), L ~ Logistic(0, 1), lie in
  (0, 1) and are reparameterised. ``log_prob`` is the density of the relaxed
  sample in logit space (used in acting, trace weights, the inference loss
  and reward; bounded above, see its docstring), ``log_prob_unit`` the
  density on (0, 1);
  ``entropy`` and ``kl`` are the closed forms of the underlying Bernoulli
  (DESIGN "The method").
"""

from __future__ import annotations

import dataclasses

import distrax
import jax
import jax.numpy as jnp
from flax import struct

from skill_mjx.networks import bound_log_std

KINDS = ("gaussian", "bernoulli", "taskid", "none")
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_EPS = 1e-6


def params_size(kind: str, dim: int) -> int:
    if kind == "gaussian":
        return 2 * dim
    if kind == "bernoulli":
        return dim
    if kind in ("taskid", "none"):
        return 0
    raise ValueError(f"unknown embedding kind {kind!r}; choose one of {KINDS}")


def _shape(n: int | None, like: jax.Array) -> tuple:
    return like.shape if n is None else (n,) + like.shape


@struct.dataclass
class Gaussian:
    mean: jax.Array  # [..., d]
    log_std: jax.Array  # [..., d]

    @property
    def _dist(self):
        return distrax.MultivariateNormalDiag(self.mean, jnp.exp(self.log_std))

    def sample(self, key: jax.Array, n: int | None = None) -> jax.Array:
        """One reparameterised sample; with `n`, n of them along a new leading axis (one draw)."""
        eps = jax.random.normal(key, _shape(n, self.mean), self.mean.dtype)
        return self.mean + jnp.exp(self.log_std) * eps

    def log_prob(self, z: jax.Array) -> jax.Array:
        return self._dist.log_prob(z)

    def entropy(self) -> jax.Array:
        return self._dist.entropy()

    def kl(self, other: "Gaussian") -> jax.Array:
        return self._dist.kl_divergence(other._dist)

    def mode(self) -> jax.Array:
        return self.mean


@struct.dataclass
class RelaxedBernoulli:
    logits: jax.Array  # [..., d]
    temperature: jax.Array | float = struct.field(pytree_node=False, default=0.5)

    @property
    def _bernoulli(self):
        return distrax.Independent(distrax.Bernoulli(logits=self.logits), 1)

    def sample(self, key: jax.Array, n: int | None = None) -> jax.Array:
        u = jax.random.uniform(key, _shape(n, self.logits), self.logits.dtype, minval=_EPS, maxval=1.0 - _EPS)
        noise = jnp.log(u) - jnp.log1p(-u)  # Logistic(0, 1)
        # Clipped so that samples stay strictly inside (0, 1) in float32.
        return jnp.clip(jax.nn.sigmoid((self.logits + noise) / self.temperature), _EPS, 1.0 - _EPS)

    def log_prob(self, y: jax.Array) -> jax.Array:
        """Log density of a relaxed sample y ∈ (0,1)^d, taken in logit space: the density of
        x = logit(y) ~ Logistic(l/τ, 1/τ) (Maddison et al. 2017, App. C), bounded above by d·log(τ/4).

        This is what enters the inference reward α2·log q(z|a,s^H), the behaviour log-prob and
        the trace ratio p/b. The density in y-space (`log_prob_unit`) differs from it by
        -Σ log y(1-y), a term of z alone that grows without bound as y nears 0 or 1: as a reward it
        pays for pushing the embedding's bits to certainty (it made p(z|t) collapse to one skill
        on the point mass). It cancels in density ratios and has no gradient in q's parameters.
        """
        y = jnp.clip(y, _EPS, 1.0 - _EPS)
        x = jnp.log(y) - jnp.log1p(-y)  # logit(y)
        u = self.temperature * x - self.logits
        return jnp.sum(jnp.log(self.temperature) - u - 2.0 * jax.nn.softplus(-u), axis=-1)

    def log_prob_unit(self, y: jax.Array) -> jax.Array:
        """Log density of y itself on (0,1)^d (BinConcrete, Maddison et al. Eq. 21)."""
        y = jnp.clip(y, _EPS, 1.0 - _EPS)
        x = jnp.log(y) - jnp.log1p(-y)
        # change of variables y = sigmoid(x): log|dx/dy| = -log y - log(1-y)
        return self.log_prob(y) + jnp.sum(jax.nn.softplus(-x) + jax.nn.softplus(x), axis=-1)

    def entropy(self) -> jax.Array:
        return self._bernoulli.entropy()

    def kl(self, other: "RelaxedBernoulli") -> jax.Array:
        return self._bernoulli.kl_divergence(other._bernoulli)

    def mode(self) -> jax.Array:
        return (self.logits > 0).astype(self.logits.dtype)


@struct.dataclass
class Constant:
    """A point mass at `value`: the ``taskid`` baseline (z = one-hot t) and ``none`` (no z).

    It has no density to speak of: log-probs, entropies and KLs are 0, so the
    embedding and inference terms of the objective vanish.
    """

    value: jax.Array  # [..., d]

    def sample(self, key: jax.Array, n: int | None = None) -> jax.Array:
        return self.value if n is None else jnp.broadcast_to(self.value, _shape(n, self.value))

    def log_prob(self, z: jax.Array) -> jax.Array:
        return jnp.zeros(z.shape[:-1], z.dtype)

    def entropy(self) -> jax.Array:
        return jnp.zeros(self.value.shape[:-1], self.value.dtype)

    def kl(self, other: "Constant") -> jax.Array:
        return jnp.zeros(self.value.shape[:-1], self.value.dtype)

    def mode(self) -> jax.Array:
        return self.value


@dataclasses.dataclass(frozen=True)
class EmbeddingSpec:
    """Static description of an embedding class: kind, dimension, temperature, and how a Gaussian's
    log std is bounded (``networks.bound_log_std``: p(z|t) and q(z|a,s^H) alike, in [LOG_STD_MIN,
    LOG_STD_MAX], except that p(z|t)'s upper bound is ``prior_log_std_max``, Config.embedding_log_std_max)."""

    kind: str = "gaussian"
    dim: int = 3
    temperature: float = 0.5
    std_bound: str = "clip"
    prior_log_std_max: float = LOG_STD_MAX

    def __post_init__(self):
        params_size(self.kind, self.dim)
        if self.dim <= 0 and self.kind != "none":
            raise ValueError(f"latent_dim must be positive, got {self.dim}")
        if not self.temperature > 0:
            raise ValueError(f"temperature must be positive, got {self.temperature}")
        if not LOG_STD_MIN < self.prior_log_std_max <= LOG_STD_MAX:
            raise ValueError(f"prior_log_std_max must be in ({LOG_STD_MIN:g}, {LOG_STD_MAX:g}], got {self.prior_log_std_max}")

    @property
    def params_size(self) -> int:
        return params_size(self.kind, self.dim)

    @property
    def learned(self) -> bool:
        """Whether p(z|t) has parameters (False for the taskid and none baselines)."""
        return self.kind in ("gaussian", "bernoulli")

    def make(self, params: jax.Array, prior: bool = False):
        """Distribution from raw network outputs [..., params_size]; prior: p(z|t)'s (its log std's
        upper bound is `prior_log_std_max`), else q(z|a, s^H)'s."""
        if not self.learned:
            raise ValueError(f"embedding {self.kind!r} has no parameters; use Networks.embed")
        if self.kind == "gaussian":
            mean, log_std = jnp.split(params, 2, axis=-1)
            hi = self.prior_log_std_max if prior else LOG_STD_MAX
            return Gaussian(mean, bound_log_std(log_std, LOG_STD_MIN, hi, self.std_bound))
        return RelaxedBernoulli(params, self.temperature)
