"""bench/hlo_stats.py reads loops and launches from compiled HLO (the profile of docs/benchmarks.md);
bench/env_speed.py merges earlier runs' rows into one table."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import hlo_stats  # noqa: E402
import env_speed  # noqa: E402


def test_env_speed_merge_keeps_earlier_rows_and_replaces_remeasured_ones():
    prior = [{"family": "a", "envs": 1, "v": "old"}, {"family": "b", "envs": 1, "v": "old"}]
    new = [{"family": "b", "envs": 1, "v": "new"}, {"family": "b", "envs": 4, "v": "new"}]
    merged = env_speed.merge(prior, new, env_speed._key)
    assert [(r["family"], r["envs"], r["v"]) for r in merged] == [("a", 1, "old"), ("b", 1, "new"), ("b", 4, "new")]


def _text(f, *args):
    return jax.jit(f).lower(*args).compile().as_text()


def test_loop_found_with_its_trip_count_and_launches_expanded():
    def f(x, y):
        body = lambda i, c: jnp.sin(c @ y) * 2.0 + i  # noqa: E731  (a dot: not fusible into one kernel with the rest)
        return jax.lax.fori_loop(0, 7, body, x)

    x = jnp.ones((8, 8))
    stats = hlo_stats.chunk_stats(_text(f, x, x))
    assert stats["while_loops"] == 1 and stats["chunk_iterations"] == 7
    per_trip = stats["launches_per_iteration"]
    assert per_trip >= 2  # at least the dot and the read-back of the loop condition
    assert stats["launches_per_chunk"] >= 7 * per_trip
    by_kind = stats["launches_by_kind_per_chunk"]  # the same launches, by kind, loops expanded
    assert abs(sum(by_kind.values()) - stats["launches_per_chunk"]) <= len(by_kind)  # per-kind rounding
    assert by_kind["while read-back"] == 7


def test_threefry_loops_are_not_counted_as_loops():
    """The CPU backend lowers threefry as a 5-trip loop; a GPU fuses it, so it counts as one launch."""
    def g(key):
        return jax.random.normal(key, (16,)).sum()

    text = _text(g, jax.random.PRNGKey(0))
    if jax.default_backend() == "cpu":
        assert " while(" in text  # the rolled threefry loop is there to be recognised
    stats = hlo_stats.chunk_stats(text)
    assert stats["while_loops"] == 0 and stats["launches_per_chunk"] >= 1
