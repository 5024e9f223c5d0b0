"""A pure-function trajectory replay buffer on the device (flashbax-style).

Storage is time-major per env: every field is ``[rows, num_envs, ...]`` and
each `add` writes one row (one control step of all envs) at the write head,
wrapping around when full. `sample` draws B windows of ``N+1+H`` consecutive
rows of one env each: H rows of history for the inference segments, then
the N+1 rows s_0..s_N of the learning sequence. Windows never straddle the
write head, so every row of a window was written in order; episode
boundaries inside a window are carried by the ``boundary`` flag and turned
into masks by the learner (`sequence_mask`), so two episodes are never
mixed without a mask.

Sizes are bound once by `make_replay` (ValueError on bad sizes), like
flashbax's ``make_trajectory_buffer``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One control step of one env, as stored (leading axes added by the buffer).

    obs, next_obs: [obs] state before the step and its true successor (the
      last observation before an auto-reset where the episode ended);
    action: [A] squashed action in [-1, 1]; action_raw: [A] pre-tanh action;
    reward: [] task reward; terminal: [] 1 at a true terminal (never for the
      time-limited tasks here); boundary: [] 1 where the episode ended after
      this step (terminal, time-out or guarded non-finite state);
    valid: [] 0 for a guarded non-finite transition (masked);
    task: [] int32 task id; ep_step: [] int32 step index within the episode;
    z: [d] embedding in effect; z_drawn: [] 1 where z was drawn at this step;
    logb_a: [] log b(a|z,s,t); logb_z: [] log b(z|t) of the current draw.
    """

    obs: jax.Array
    next_obs: jax.Array
    action: jax.Array
    action_raw: jax.Array
    reward: jax.Array
    terminal: jax.Array
    boundary: jax.Array
    valid: jax.Array
    task: jax.Array
    ep_step: jax.Array
    z: jax.Array
    z_drawn: jax.Array
    logb_a: jax.Array
    logb_z: jax.Array


@struct.dataclass
class ReplayState:
    data: Transition  # every leaf [rows, num_envs, ...]
    head: jax.Array  # int32: next row to write
    count: jax.Array  # int32: rows written so far (saturates at rows)


@dataclasses.dataclass(frozen=True)
class Replay:
    """Bound sizes and the pure functions over `ReplayState`."""

    rows: int
    num_envs: int
    window: int  # rows per sampled window = N + 1 + H
    init: Callable
    add: Callable
    sample: Callable
    can_sample: Callable


def make_replay(capacity: int, num_envs: int, seq_len: int, history: int, batch_size: int) -> Replay:
    """Replay for `capacity` transitions over `num_envs` parallel envs.

    Windows are ``seq_len + 1 + history`` rows; `sample` returns a
    `Transition` with leaves ``[batch_size, window, ...]``.
    """
    for name, v in (("capacity", capacity), ("num_envs", num_envs), ("seq_len", seq_len), ("batch_size", batch_size)):
        if int(v) <= 0:
            raise ValueError(f"{name} must be positive, got {v}")
    if history < 0:
        raise ValueError(f"history must be >= 0, got {history}")
    rows = capacity // num_envs
    window = seq_len + 1 + history
    if rows < window:
        raise ValueError(
            f"replay_capacity={capacity} over num_envs={num_envs} holds {rows} steps per env, fewer than "
            f"one sampled window of seq_len+1+history={window}"
        )

    def init(example: Transition) -> ReplayState:
        data = jax.tree.map(lambda x: jnp.zeros((rows, num_envs) + jnp.shape(x), jnp.asarray(x).dtype), example)
        return ReplayState(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def add(state: ReplayState, batch: Transition) -> ReplayState:
        """Write one row: every leaf of `batch` is [num_envs, ...]."""
        chex.assert_trees_all_equal_shapes_and_dtypes(
            batch, jax.tree.map(lambda x: x[0], state.data)
        )
        data = jax.tree.map(lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x, state.head, 0), state.data, batch)
        return ReplayState(data, (state.head + 1) % rows, jnp.minimum(state.count + 1, rows))

    def can_sample(state: ReplayState) -> jax.Array:
        return state.count >= window

    def sample(state: ReplayState, key: jax.Array) -> Transition:
        """B windows of consecutive rows, each from one env, oldest-valid to newest."""
        k_env, k_start = jax.random.split(key)
        env = jax.random.randint(k_env, (batch_size,), 0, num_envs)
        # Logical row 0 is the oldest row still held; windows start in [0, count - window].
        oldest = jnp.where(state.count < rows, 0, state.head)
        n_starts = jnp.maximum(state.count - window + 1, 1)
        start = jax.random.randint(k_start, (batch_size,), 0, n_starts)
        row_idx = (oldest + start[:, None] + jnp.arange(window)[None, :]) % rows  # [B, W]
        return jax.tree.map(lambda buf: buf[row_idx, env[:, None]], state.data)

    return Replay(rows, num_envs, window, init, add, sample, can_sample)
