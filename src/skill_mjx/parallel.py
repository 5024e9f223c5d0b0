"""Data-parallel training over devices with JAX's own SPMD machinery.

A run of S shards is one algorithm, whatever the number of devices: shard i
owns ``num_envs/S`` envs, a replay of ``replay_capacity/S`` rows and samples
``batch_size/S`` sequences per update; the networks, optimizer states and
targets are the same on every shard, because each update averages the
gradients (and losses) over the shards and the observation statistics merge
every shard's observations. The total batch, env count and replay size are
the config's.

The state is a `TrainState` with a leading shard axis. On one device the S
shards run as ``jax.vmap(chunk, axis_name="shard")``; on D devices (S a
multiple of D) as ``shard_map`` over a 1-D mesh ``("shard",)``, each device
holding S/D shards (vmapped inside, collectives over both axes). The
test (tests/test_parallel.py) runs 4 shards on 1 device and on 4 forced
host devices and compares them.

Over several processes (`jax.distributed`, skill_mjx.distributed) the mesh
spans every process's devices and each process runs the shards of its own
devices; `local`, `unshard` and `gather` read such arrays on the host
(tests/test_parallel.py: 2 processes of 2 devices against 4 shards on 1).

    sharded = make_sharded_train_step(config, env, shards=4, devices=jax.devices())
    state = sharded.init(jax.random.PRNGKey(0), hparams_from(config))
    state, metrics = sharded.step(state)
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from skill_mjx.config import Config, ConfigError
from skill_mjx.learner import HParams, TrainState, make_train_step

AXIS = "shard"  # the mesh axis (devices)
LOCAL = "local"  # shards of one device (vmap)

try:  # jax >= 0.8
    from jax import shard_map as _shard_map

    def shard_map(f, mesh, in_specs, out_specs):
        return _shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
except ImportError:  # pragma: no cover - older jax
    from jax.experimental.shard_map import shard_map as _shard_map

    def shard_map(f, mesh, in_specs, out_specs):
        return _shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def shard_config(config: Config, shards: int) -> Config:
    """One shard's config: envs, replay, batch and learning start divided by `shards`."""
    for key in ("num_envs", "batch_size", "replay_capacity"):
        if getattr(config, key) % shards:
            raise ConfigError(f"{key}={getattr(config, key)} is not divisible by the {shards} shards")
    return config.replace(num_envs=config.num_envs // shards, batch_size=config.batch_size // shards,
                          replay_capacity=config.replay_capacity // shards,
                          learning_starts=config.learning_starts // shards)


@dataclasses.dataclass(frozen=True)
class ShardedLearner:
    config: Config  # the whole run's config
    shards: int
    devices: tuple
    learner: Any  # one shard's Learner (nets, replay, env of one shard)
    init: Callable[[jax.Array, HParams], TrainState]
    step: Callable[[TrainState], tuple[TrainState, dict]]

    @property
    def env_steps_per_chunk(self) -> int:
        return self.config.chunk_iters * self.config.num_envs

    @property
    def nets(self):
        return self.learner.nets


def local(x):
    """`x` readable on this process: an array that spans other processes' devices (a run over
    several processes) becomes its first shard on this process's devices; others stay as they are."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return x.addressable_shards[0].data
    return x


@jax.jit
def _first(tree):
    return jax.tree.map(lambda x: x[0], tree)


def unshard(tree):
    """Shard 0 of a sharded tree (params, targets and optimizer states are the same on every shard).

    Over several processes: this process's first shard (the same values), on its own device.
    One program for the whole tree (not one small program per leaf's shape)."""
    return _first(jax.tree.map(local, tree))


@functools.lru_cache(maxsize=None)
def _replicate(mesh: Mesh):
    return jax.jit(lambda tree: tree, out_shardings=NamedSharding(mesh, P()))


def gather(tree):
    """Every shard of a sharded tree on the host (numpy), on every process.

    Over several processes a collective (all must call it): the tree is copied whole onto every
    device for a moment (the config's totals, which a one-device run holds on its one device)."""
    leaves = jax.tree.leaves(tree)
    if all(x.is_fully_addressable for x in leaves):
        return jax.device_get(tree)
    return jax.device_get(_replicate(leaves[0].sharding.mesh)(tree))


def make_sharded_train_step(config: Config, env, shards: int, devices=None, donate: bool = True) -> ShardedLearner:
    """A data-parallel learner of `shards` shards over `devices` (default: the first device)."""
    devices = tuple(devices or jax.devices()[:1])
    D = len(devices)
    if shards < 1 or shards % D:
        raise ConfigError(f"shards={shards} must be a positive multiple of the {D} devices")
    axes = (AXIS, LOCAL)
    learner = make_train_step(shard_config(config, shards), env, donate=False, axis_name=axes)
    chunk = learner.step  # jitted, not donating: nested inside the vmap / shard_map below

    def init_all(key, hp):
        ids = jnp.arange(shards)
        return jax.vmap(lambda i: learner.init(key, hp, i))(ids)

    mesh = Mesh(np.asarray(devices), (AXIS,))
    spec = P(AXIS)

    def per_device(state):  # [local, ...] on one device
        return jax.vmap(chunk, axis_name=LOCAL)(state)

    body = shard_map(per_device, mesh, in_specs=(spec,), out_specs=(spec, spec))

    def step(state):
        state, metrics = body(state)
        # metrics: identical on every shard (means and sums over all shards): shard 0's
        return state, jax.tree.map(lambda x: x[0], metrics)

    sharding = NamedSharding(mesh, spec)
    # The state leaves as it came in, sharded over the shard axis: left to XLA, its zero-size leaves
    # (an env's empty Data fields) come back replicated, and the second chunk would compile again
    # for those input shardings. Over several processes the metrics are replicated on every device,
    # so each process reads them; on one process XLA places them.
    spans_processes = len({d.process_index for d in devices}) > 1
    metrics_sharding = NamedSharding(mesh, P()) if spans_processes else None
    return ShardedLearner(
        config=config, shards=shards, devices=devices, learner=learner,
        init=jax.jit(init_all, out_shardings=sharding),
        step=jax.jit(step, donate_argnums=(0,) if donate else (), out_shardings=(sharding, metrics_sharding)),
    )
