"""Retrace targets against a slow Python loop, hand-computed values and limits."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from skill_mjx.retrace import retrace_targets


def retrace_loop(q_t, v_t, r_t, discount_t, log_rhos, lambda_=1.0):
    """Eq. 7 written out as an explicit double sum (Munos et al.: no weight on the first action).

    G_i = Σ_{j≥i} (Π_{k=i+1..j} γ_k c_k) · [r_{j+1} + γ_{j+1} V_{j+1} − γ_{j+1} c_{j+1} Q_{j+1}]
    with the last step bootstrapping from V_K only.
    """
    K = len(v_t)
    c = lambda_ * np.minimum(1.0, np.exp(np.asarray(log_rhos, np.float64)))
    q = np.concatenate([np.asarray(q_t, np.float64), [0.0]])  # q[t-1] = Q(s_t), t = 1..K-1
    cc = np.concatenate([c, [0.0]])  # cc[t-1] = c_t; c_K = 0 (bootstrap)
    out = []
    for i in range(K):
        g, weight = 0.0, 1.0
        for j in range(i, K):
            # δ-like term of transition j (ends in s_{j+1}, index j in arrays)
            term = r_t[j] + discount_t[j] * (v_t[j] - cc[j] * q[j])
            g += weight * term
            weight *= discount_t[j] * cc[j]
        out.append(g)
    return np.asarray(out)


@pytest.fixture(params=[False, True], ids=["nojit", "jit"])
def fn(request):
    return jax.jit(retrace_targets) if request.param else retrace_targets


def test_hand_computed(fn):
    # K = 2: s_0, s_1, s_2.  G_1 = r_2 + γ_2 V_2 = 1 + 0.5·4 = 3.
    # G_0 = r_1 + γ_1 (V_1 − c_1 Q_1 + c_1 G_1) with c_1 = min(1, e^{log 0.5}) = 0.5:
    #     = 2 + 0.9·(3 − 0.5·10 + 0.5·3) = 2 + 0.9·(−0.5) = 1.55
    g = fn(
        jnp.array([10.0]), jnp.array([3.0, 4.0]), jnp.array([2.0, 1.0]), jnp.array([0.9, 0.5]),
        jnp.log(jnp.array([0.5])),
    )
    np.testing.assert_allclose(g, [1.55, 3.0], rtol=1e-6)


def test_matches_python_loop(fn):
    rng = np.random.default_rng(0)
    for K in (1, 2, 5, 13):
        q = rng.normal(size=K - 1)
        v = rng.normal(size=K)
        r = rng.normal(size=K)
        d = rng.uniform(0.0, 1.0, size=K)
        lr = rng.normal(size=K - 1)
        lam = 0.8
        got = fn(*(jnp.asarray(x, jnp.float32) for x in (q, v, r, d, lr)), lam)
        np.testing.assert_allclose(got, retrace_loop(q, v, r, d, lr, lam), rtol=1e-5, atol=1e-5)


def test_c_one_is_n_step_expected_sarsa():
    """With c = 1 the corrections telescope: G_t = Σ discounted rewards + γ^{K-t} V_K."""
    rng = np.random.default_rng(1)
    K = 6
    q, v, r = rng.normal(size=K - 1), rng.normal(size=K), rng.normal(size=K)
    d = np.full(K, 0.9)
    # c = 1 with V_t = Q(s_t, a_t) for t < K: the expected-SARSA n-step return.
    v_eq = np.concatenate([q, v[-1:]])
    g = retrace_targets(*(jnp.asarray(x, jnp.float32) for x in (q, v_eq, r, d, np.zeros(K - 1))))
    expected = [sum(0.9**j * r[t + j] for j in range(K - t)) + 0.9 ** (K - t) * v[-1] for t in range(K)]
    np.testing.assert_allclose(g, expected, rtol=1e-5)
    # and for general V the c=1 target equals the loop's n-step form
    g2 = retrace_targets(*(jnp.asarray(x, jnp.float32) for x in (q, v, r, d, np.zeros(K - 1))))
    np.testing.assert_allclose(g2, retrace_loop(q, v, r, d, np.zeros(K - 1)), rtol=1e-5)


def test_c_zero_is_one_step():
    rng = np.random.default_rng(2)
    K = 5
    q, v, r, d = rng.normal(size=K - 1), rng.normal(size=K), rng.normal(size=K), rng.uniform(size=K)
    g = retrace_targets(*(jnp.asarray(x, jnp.float32) for x in (q, v, r, d)), jnp.full(K - 1, -jnp.inf))
    np.testing.assert_allclose(g, r + d * v, rtol=1e-6)
    g_lam0 = retrace_targets(*(jnp.asarray(x, jnp.float32) for x in (q, v, r, d)), jnp.zeros(K - 1), 0.0)
    np.testing.assert_allclose(g_lam0, r + d * v, rtol=1e-6)


def test_batched_with_vmap():
    rng = np.random.default_rng(3)
    B, K = 4, 7
    args = [rng.normal(size=(B, K - 1)), rng.normal(size=(B, K)), rng.normal(size=(B, K)),
            rng.uniform(size=(B, K)), rng.normal(size=(B, K - 1))]
    got = jax.vmap(retrace_targets)(*(jnp.asarray(a, jnp.float32) for a in args))
    for b in range(B):
        np.testing.assert_allclose(got[b], retrace_loop(*(a[b] for a in args)), rtol=1e-5, atol=1e-5)


def test_rejects_bad_shapes():
    with pytest.raises(AssertionError):
        retrace_targets(jnp.zeros(3), jnp.zeros(3), jnp.zeros(3), jnp.zeros(3), jnp.zeros(3))
