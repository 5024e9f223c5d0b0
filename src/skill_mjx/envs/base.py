"""The env contract: a pair of pure functions over a `State`, close to Brax's interface.

An env is an object with static attributes (sizes, task count, episode length)
and two pure, jit-able methods:

    reset(key, task=None) -> State  # one env; task id given, or drawn uniformly
    step(state, action) -> State  # one control step (``substeps`` physics steps)

`State.info` always holds ``task`` (int32 scalar, the task id of this episode),
``steps`` (int32, control steps since reset) and ``truncation`` (float, 1 when
the episode limit ended the episode); the episode-limit and auto-reset
wrappers in `wrappers.py` fill them. `State.metrics` holds per-step scalars
(``success`` at least). Names follow Brax (``pipeline_state``,
``info['truncation']``) so that a thin adapter lets Brax's trainers run on
our tasks.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class State:
    """One env's (or, under vmap, a batch of envs') state.

    pipeline_state: the `mjx.Data` of the scene.
    obs: [obs_size] observation seen by the skills (policy, Q, inference).
    reward: [] task reward of the transition that produced this state.
    done: [] 1.0 where the episode ended (terminal or time-out) at this step.
    metrics: per-step scalars, e.g. ``success``.
    info: bookkeeping (``task``, ``steps``, ``truncation``, wrapper fields).
    """

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array] = struct.field(default_factory=dict)
    info: dict[str, Any] = struct.field(default_factory=dict)


class Env(Protocol):
    """What every task exposes. Sizes are Python ints (static under jit)."""

    name: str
    obs_size: int
    action_size: int
    num_tasks: int
    episode_length: int
    task_names: tuple[str, ...]

    def reset(self, key: jax.Array, task: jax.Array | None = None) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...
