"""Replay: capacity, wrap-around, key dependence, episode boundaries are masked."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from skill_mjx.losses import segments, sequence_mask
from skill_mjx.replay import Transition, make_replay

E, OBS = 3, 2


def row(step, ep_len=4, env_offset=100.0):
    """Row number `step` for E envs: obs encodes (env, step); episodes of ep_len steps."""
    env = jnp.arange(E, dtype=jnp.float32)
    obs = jnp.stack([env * env_offset + step, jnp.full((E,), float(step))], -1)
    ep_step = jnp.full((E,), step % ep_len, jnp.int32)
    boundary = jnp.full((E,), float(step % ep_len == ep_len - 1))
    f = jnp.zeros((E,))
    return Transition(
        obs=obs, next_obs=obs + 1, action=jnp.zeros((E, 1)), action_raw=jnp.zeros((E, 1)), reward=f, terminal=f,
        boundary=boundary, valid=jnp.ones((E,)), task=jnp.zeros((E,), jnp.int32), ep_step=ep_step,
        z=jnp.zeros((E, 2)), z_drawn=f, logb_a=f, logb_z=f,
    )


def filled(replay, n):
    state = replay.init(jax.tree.map(lambda x: x[0], row(0)))
    add = jax.jit(replay.add)
    for i in range(n):
        state = add(state, row(i))
    return state


def test_bad_sizes_raise():
    with pytest.raises(ValueError, match="capacity"):
        make_replay(0, E, 4, 1, 2)
    with pytest.raises(ValueError, match="fewer than one sampled window"):
        make_replay(10, E, 4, 1, 2)  # 3 rows per env < window 6
    with pytest.raises(ValueError, match="batch_size"):
        make_replay(100, E, 4, 1, 0)


def test_capacity_and_wraparound():
    replay = make_replay(capacity=8 * E, num_envs=E, seq_len=2, history=1, batch_size=5)
    state = filled(replay, 5)
    assert int(state.count) == 5 and int(state.head) == 5
    state = filled(replay, 11)
    assert int(state.count) == 8 and int(state.head) == 3
    # after wrap-around the buffer holds exactly the newest 8 rows (steps 3..10)
    held = sorted(np.asarray(state.rows().obs[:, 0, 1]).tolist())
    assert held == [float(s) for s in range(3, 11)]


def test_can_sample_needs_a_window():
    replay = make_replay(capacity=20 * E, num_envs=E, seq_len=3, history=2, batch_size=4)
    assert not bool(replay.can_sample(filled(replay, 5)))
    assert bool(replay.can_sample(filled(replay, 6)))


def test_windows_are_consecutive_rows_of_one_env_even_after_wrap():
    replay = make_replay(capacity=10 * E, num_envs=E, seq_len=3, history=2, batch_size=256)
    state = filled(replay, 23)  # wrapped twice
    win = jax.jit(replay.sample)(state, jax.random.PRNGKey(0))
    steps = np.asarray(win.obs[..., 1])  # [B, W]
    env = np.asarray(win.obs[..., 0]) - steps  # env * 100
    assert np.all(np.diff(steps, axis=1) == 1), "rows of a window are consecutive in time"
    assert np.all(env == env[:, :1]), "a window never mixes envs"
    assert steps.min() >= 23 - 10 and steps.max() <= 22, "only rows still held, never across the write head"


def test_different_keys_give_different_samples():
    replay = make_replay(capacity=50 * E, num_envs=E, seq_len=3, history=1, batch_size=16)
    state = filled(replay, 40)
    a = replay.sample(state, jax.random.PRNGKey(0)).obs
    b = replay.sample(state, jax.random.PRNGKey(1)).obs
    c = replay.sample(state, jax.random.PRNGKey(0)).obs
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_no_sequence_crosses_an_episode_boundary_unmasked():
    H, N, ep_len = 2, 5, 4
    replay = make_replay(capacity=40 * E, num_envs=E, seq_len=N, history=H, batch_size=512)
    state = filled(replay, 37)
    win = replay.sample(state, jax.random.PRNGKey(3))
    mask = np.asarray(sequence_mask(win, H, N))  # [B, N]
    steps = np.asarray(win.obs[:, H : H + N, 1])
    episode = steps // ep_len
    first = episode[:, :1]
    # every unmasked transition belongs to the episode of s_0; every masked one does not
    np.testing.assert_array_equal(mask > 0, episode == first)
    assert 0 < mask.mean() < 1  # both cases occur
    # inference segments only hold states of the transition's own episode (padded with its first state)
    seg = np.asarray(jax.vmap(lambda o, e: segments(o, e, H, N))(win.obs, win.ep_step))  # [B, N, H+1, obs]
    seg_ep = seg[..., 1] // ep_len
    assert np.all(seg_ep == episode[:, :, None])
    np.testing.assert_array_equal(seg[:, :, -1], np.asarray(win.obs[:, H : H + N]))
    ep_first = (steps // ep_len) * ep_len
    expected_oldest = np.maximum(steps - H, ep_first)
    np.testing.assert_array_equal(seg[:, :, 0, 1], expected_oldest)


def test_packed_storage_gives_back_every_field_exactly_with_its_dtype():
    """One float32 array holds all fields; rows() unpacks them, int fields exact, as int32."""
    replay = make_replay(capacity=8 * E, num_envs=E, seq_len=2, history=1, batch_size=5)
    state = filled(replay, 5)
    assert state.data.dtype == jnp.float32 and state.data.ndim == 3
    rows = state.rows()
    for i in range(5):
        want = row(i)
        for f in ("obs", "next_obs", "boundary", "ep_step", "task"):
            got = getattr(rows, f)[i]
            assert got.dtype == getattr(want, f).dtype, f
            np.testing.assert_array_equal(got, getattr(want, f))
    big = rows.replace(ep_step=rows.ep_step + (1 << 23))  # exact in float32 up to 2^24
    np.testing.assert_array_equal(state.with_rows(big).rows().ep_step, big.ep_step)
    with pytest.raises(ValueError, match=r"obs is float32\[2, 2\], buffer holds float32\[3, 2\]"):
        replay.add(state, jax.tree.map(lambda x: x[:2], row(0)))
    with pytest.raises(ValueError, match=r"task is float32\[3\], buffer holds int32\[3\]"):  # no silent cast
        replay.add(state, row(0).replace(task=jnp.full((E,), 1.7)))
