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

Storage is one float32 array ``[rows, num_envs, F]``: every field of a
`Transition` is packed into F features (the int fields as float32, exact below
2^24, far above any task id or episode step), so an insert is one
dynamic-update-slice and a sample one gather, not one per field (fewer
kernels per update on a GPU). `ReplayState.rows()` unpacks the whole buffer
for inspection.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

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


_FIELDS = tuple(f.name for f in dataclasses.fields(Transition))


@struct.dataclass
class ReplayState:
    data: jax.Array  # [rows, num_envs, F] float32: every Transition field packed (`layout`)
    head: jax.Array  # int32: next row to write
    count: jax.Array  # int32: rows written so far (saturates at rows)
    layout: tuple = struct.field(pytree_node=False)  # ((shape, dtype name) per field), static

    def rows(self) -> Transition:
        """The whole buffer as a `Transition`, leaves [rows, num_envs, ...]."""
        return unpack(self.data, self.layout)

    def with_rows(self, rows: Transition) -> "ReplayState":
        return self.replace(data=pack(rows, self.layout, lead=2))


def _layout(example: Transition) -> tuple:
    return tuple((tuple(jnp.shape(getattr(example, f))), jnp.asarray(getattr(example, f)).dtype.name) for f in _FIELDS)


def pack(t: Transition, layout: tuple, lead: int) -> jax.Array:
    """Fields with `lead` leading axes -> [..., F] float32."""
    parts = []
    for f, (shape, _) in zip(_FIELDS, layout):
        x = jnp.asarray(getattr(t, f))
        parts.append(x.reshape(x.shape[:lead] + (-1,)).astype(jnp.float32))
    return jnp.concatenate(parts, -1)


def unpack(x: jax.Array, layout: tuple) -> Transition:
    """[..., F] -> `Transition` with the same leading axes."""
    out, at = {}, 0
    lead = x.shape[:-1]
    for f, (shape, dtype) in zip(_FIELDS, layout):
        n = math.prod(shape)
        out[f] = x[..., at : at + n].reshape(lead + shape).astype(dtype)
        at += n
    return Transition(**out)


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
        layout = _layout(example)
        features = sum(math.prod(shape) for shape, _ in layout)
        data = jnp.zeros((rows, num_envs, features), jnp.float32)
        return ReplayState(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), layout)

    def add(state: ReplayState, batch: Transition) -> ReplayState:
        """Write one row: every leaf of `batch` is [num_envs, ...]."""
        # Shape and dtype of every field against the buffer's (a silent cast would store e.g. a
        # float task id truncated).
        got = [(jnp.asarray(getattr(batch, f)).dtype.name, tuple(jnp.shape(getattr(batch, f)))) for f in _FIELDS]
        want = [(dtype, (num_envs,) + shape) for shape, dtype in state.layout]
        wrong = [f"{f} is {g[0]}{list(g[1])}, buffer holds {w[0]}{list(w[1])}" for f, g, w in zip(_FIELDS, got, want) if g != w]
        if wrong:
            raise ValueError("replay.add: batch fields differ from the buffer's: " + ", ".join(wrong))
        data = jax.lax.dynamic_update_index_in_dim(state.data, pack(batch, state.layout, lead=1), state.head, 0)
        return state.replace(data=data, head=(state.head + 1) % rows, count=jnp.minimum(state.count + 1, rows))

    def can_sample(state: ReplayState) -> jax.Array:
        return state.count >= window

    def sample(state: ReplayState, key: jax.Array) -> Transition:
        """B windows of consecutive rows, each from one env, oldest-valid to newest."""
        # Logical row 0 is the oldest row still held; windows start in [0, count - window].
        oldest = jnp.where(state.count < rows, 0, state.head)
        n_starts = jnp.maximum(state.count - window + 1, 1)
        pick = jax.random.randint(key, (batch_size,), 0, n_starts * num_envs)  # (start, env) pairs, one draw
        env, start = pick % num_envs, pick // num_envs
        row_idx = (oldest + start[:, None] + jnp.arange(window)[None, :]) % rows  # [B, W]
        return unpack(state.data[row_idx, env[:, None]], state.layout)  # one gather [B, W, F]

    return Replay(rows, num_envs, window, init, add, sample, can_sample)
