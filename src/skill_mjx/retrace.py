"""Retrace targets (Munos et al., 2016) via a reverse (unrolled) `lax.scan`, rlax-style.

Unbatched and time-major: vmap over the batch. Used by the critic loss on
entropy-augmented rewards (paper Eq. 4, 7; DESIGN "Learning").
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp


def retrace_targets(
    q_t: chex.Array,
    v_t: chex.Array,
    r_t: chex.Array,
    discount_t: chex.Array,
    log_rhos: chex.Array,
    lambda_: float | chex.Array = 1.0,
) -> chex.Array:
    """Retrace targets G_0..G_{K-1} for one sequence s_0..s_K.

    Index convention (rlax): ``r_t``, ``discount_t`` belong to the transition
    that ENDS in s_t.

    Args:
      q_t: [K-1] Q'(s_t, a_t) for t = 1..K-1 (target network).
      v_t: [K]   E_{a~π} Q'(s_t, a) for t = 1..K.
      r_t: [K]   rewards for t = 1..K.
      discount_t: [K] discounts γ_t for t = 1..K (0 at a true terminal).
      log_rhos: [K-1] log(π·p / b·b) for t = 1..K-1 (-inf cuts the trace).
      lambda_: trace decay λ; the trace coefficient is c_t = λ·min(1, exp(log_rho_t)).

    Returns:
      [K] targets with G_{K-1} = r_K + γ_K·v_K and, for t = K-1..1,
      G_{t-1} = r_t + γ_t·(v_t − c_t·q_t + c_t·G_t).
    """
    chex.assert_rank([q_t, v_t, r_t, discount_t, log_rhos], 1)
    chex.assert_equal_shape([v_t, r_t, discount_t])
    chex.assert_equal_shape([q_t, log_rhos])
    chex.assert_equal(q_t.shape[0] + 1, v_t.shape[0])

    c_t = lambda_ * jnp.minimum(1.0, jnp.exp(log_rhos))
    g_last = r_t[-1] + discount_t[-1] * v_t[-1]

    def backward(g, x):
        r, d, v, q, c = x
        g_prev = r + d * (v - c * q + c * g)
        return g_prev, g_prev

    xs = (r_t[:-1], discount_t[:-1], v_t[:-1], q_t, c_t)
    # Unrolled: K is small and static; a rolled loop costs a host read-back per trip on a GPU.
    _, gs = jax.lax.scan(backward, g_last, xs, reverse=True, unroll=True)
    return jnp.concatenate([gs, g_last[None]])
