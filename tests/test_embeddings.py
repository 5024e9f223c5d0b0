"""Embedding distributions against Monte-Carlo estimates and closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from skill_mjx.embeddings import EmbeddingSpec, Gaussian, RelaxedBernoulli

N_MC = 200_000


def _gauss(seed=0, d=3):
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    return Gaussian(jax.random.normal(k1, (d,)), 0.3 * jax.random.normal(k2, (d,)))


def test_gaussian_entropy_and_kl_match_monte_carlo():
    p, q = _gauss(0), _gauss(1)
    z = jax.vmap(p.sample)(jax.random.split(jax.random.PRNGKey(2), N_MC))
    mc_entropy = -jnp.mean(p.log_prob(z))
    mc_kl = jnp.mean(p.log_prob(z) - q.log_prob(z))
    np.testing.assert_allclose(p.entropy(), mc_entropy, atol=0.02)
    np.testing.assert_allclose(p.kl(q), mc_kl, atol=0.03)
    np.testing.assert_allclose(p.kl(p), 0.0, atol=1e-6)


def test_gaussian_log_prob_closed_form():
    p = Gaussian(jnp.array([0.5, -1.0]), jnp.log(jnp.array([2.0, 0.5])))
    z = jnp.array([1.0, 0.0])
    expected = sum(-0.5 * ((zi - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi) for zi, m, s in zip([1.0, 0.0], [0.5, -1.0], [2.0, 0.5]))
    np.testing.assert_allclose(p.log_prob(z), expected, rtol=1e-6)


def test_bernoulli_entropy_and_kl_closed_form_vs_monte_carlo():
    p = RelaxedBernoulli(jnp.array([0.3, -1.2, 2.0]), 0.5)
    q = RelaxedBernoulli(jnp.array([-0.4, 0.1, 1.0]), 0.5)
    probs_p, probs_q = jax.nn.sigmoid(p.logits), jax.nn.sigmoid(q.logits)
    bits = jax.random.bernoulli(jax.random.PRNGKey(0), probs_p, (N_MC, 3)).astype(jnp.float32)
    logp = jnp.sum(bits * jnp.log(probs_p) + (1 - bits) * jnp.log1p(-probs_p), -1)
    logq = jnp.sum(bits * jnp.log(probs_q) + (1 - bits) * jnp.log1p(-probs_q), -1)
    np.testing.assert_allclose(p.entropy(), -jnp.mean(logp), atol=0.01)
    np.testing.assert_allclose(p.kl(q), jnp.mean(logp - logq), atol=0.01)


def test_relaxed_density_integrates_to_one_and_matches_samples():
    logit, tau = 0.7, 0.5
    p = RelaxedBernoulli(jnp.array([logit]), tau)
    dens = lambda y: float(jnp.exp(p.log_prob_unit(jnp.array([y]))))  # noqa: E731
    # integrate in logit space (the density has integrable singularities at 0 and 1)
    sig = lambda x: 1.0 / (1.0 + np.exp(-x))  # noqa: E731
    # logit(y) is Logistic(logit/τ, 1/τ): its mass on [-10, 10] in closed form
    total, _ = integrate.quad(lambda x: dens(sig(x)) * sig(x) * (1 - sig(x)), -10.0, 10.0, limit=200)
    expected = sig((10.0 - logit / tau) * tau) - sig((-10.0 - logit / tau) * tau)
    np.testing.assert_allclose(total, expected, rtol=1e-4)
    # the sampler follows the density: P(y < 0.5) = P(Bernoulli = 0) for the binary Concrete
    y = jax.vmap(p.sample)(jax.random.split(jax.random.PRNGKey(1), N_MC))
    mass_below, _ = integrate.quad(dens, 0.0, 0.5, limit=200)
    np.testing.assert_allclose(jnp.mean(y < 0.5), mass_below, atol=0.005)
    np.testing.assert_allclose(mass_below, 1 - jax.nn.sigmoid(logit), atol=1e-3)


def test_relaxed_log_prob_is_the_logit_space_density_and_bounded():
    logits, tau = jnp.array([0.7, -2.0, 4.0]), 0.5
    p = RelaxedBernoulli(logits, tau)
    y = jax.vmap(p.sample)(jax.random.split(jax.random.PRNGKey(2), 1000))
    # y-density = logit-space density x |dx/dy|, |dx/dy| = 1 / (y (1 - y))
    np.testing.assert_allclose(p.log_prob_unit(y), p.log_prob(y) - jnp.sum(jnp.log(y) + jnp.log1p(-y), -1), rtol=1e-4, atol=1e-4)
    # in logit space: a Logistic(l/τ, 1/τ) density per bit, mass 1 over the real line, never above log(τ/4)
    sig = lambda x: 1.0 / (1.0 + np.exp(-x))  # noqa: E731
    one = RelaxedBernoulli(jnp.array([0.7]), tau)
    total, _ = integrate.quad(lambda x: float(jnp.exp(one.log_prob(jnp.array([sig(x)])))), -12.0, 12.0, limit=200)
    np.testing.assert_allclose(total, sig((12.0 - 0.7 / tau) * tau) - sig((-12.0 - 0.7 / tau) * tau), rtol=1e-4)
    assert total > 0.99
    assert float(jnp.max(p.log_prob(y))) <= 3 * np.log(tau / 4) + 1e-5
    # a collapsing embedding does not earn an unbounded log-density (the y-space one grows as -log(1-y))
    sharp = RelaxedBernoulli(jnp.full((3,), 4.0), tau)  # near-certain bits: y within ~1e-3 of 1
    y_sharp = sharp.sample(jax.random.PRNGKey(3))
    assert float(sharp.log_prob(y_sharp)) <= 3 * np.log(tau / 4) + 1e-5 < float(sharp.log_prob_unit(y_sharp))


def test_concrete_samples_in_unit_interval_and_sharpen_with_lower_temperature():
    logits = jnp.zeros((3,))
    keys = jax.random.split(jax.random.PRNGKey(0), 20_000)
    dist_to_binary = []
    for tau in (2.0, 0.5, 0.1):
        y = jax.vmap(RelaxedBernoulli(logits, tau).sample)(keys)
        assert bool(jnp.all((y > 0) & (y < 1)))
        dist_to_binary.append(float(jnp.mean(jnp.minimum(y, 1 - y))))
    assert dist_to_binary[0] > dist_to_binary[1] > dist_to_binary[2]
    assert dist_to_binary[2] < 0.05


@pytest.mark.parametrize("kind", ["gaussian", "bernoulli"])
def test_reparameterised_gradients_finite_and_nonzero(kind):
    spec = EmbeddingSpec(kind, 3, 0.5)
    params = jnp.linspace(-0.5, 0.5, spec.params_size)
    target = jnp.array([0.9, 0.1, 0.6])

    def f(params):
        z = jax.vmap(spec.make(params).sample)(jax.random.split(jax.random.PRNGKey(0), 256))
        return jnp.mean((z - target) ** 2) - 0.1 * spec.make(params).entropy()

    g = jax.grad(f)(params)
    assert bool(jnp.all(jnp.isfinite(g)))
    assert bool(jnp.all(jnp.abs(g) > 0))


def test_spec_rejects_bad_values():
    with pytest.raises(ValueError, match="unknown embedding kind"):
        EmbeddingSpec("categorical", 3)
    with pytest.raises(ValueError, match="temperature"):
        EmbeddingSpec("bernoulli", 3, 0.0)
    with pytest.raises(ValueError, match="std_bound"):  # raised by networks.bound_log_std
        EmbeddingSpec("gaussian", 3, 0.5, "tanh").make(jnp.zeros(6))


def test_soft_std_bound_stays_in_bounds_is_near_identity_inside_and_keeps_a_gradient_beyond():
    """`bound_log_std`: hand-computed values, and the dead gradient of the clip at a bound."""
    from skill_mjx.networks import bound_log_std

    lo, hi = -5.0, 2.0
    x = jnp.array([-40.0, -6.0, -5.0, -1.0, 0.0, 1.0, 2.0, 3.0, 40.0])
    soft = bound_log_std(x, lo, hi, "soft")
    # within softplus(hi - lo) - (hi - lo) = 9.1e-4 of the bounds (the second softplus's overshoot)
    assert bool(jnp.all((soft >= lo) & (soft <= hi + 1e-3)))
    # at 0: hi - softplus(2) = -0.1269, then lo + softplus(4.8731) = -0.1193 (by hand: log1p(exp(.)))
    sp = lambda v: np.log1p(np.exp(v))  # noqa: E731
    np.testing.assert_allclose(soft[4], lo + sp(hi - sp(hi - 0.0) - lo), atol=1e-6)
    np.testing.assert_allclose(float(soft[4]), -0.1193, atol=1e-4)
    np.testing.assert_allclose(soft[:2], [lo, lo], atol=0.32)  # saturates towards the bounds
    np.testing.assert_allclose(soft[-1], hi, atol=1e-3)
    g_soft = jax.vmap(jax.grad(lambda v: bound_log_std(v, lo, hi, "soft")))(x)
    g_clip = jax.vmap(jax.grad(lambda v: bound_log_std(v, lo, hi, "clip")))(x)
    np.testing.assert_array_equal(np.asarray(g_clip)[[1, 7]], [0.0, 0.0])  # beyond a bound: the clip's gradient is dead
    assert bool(jnp.all(g_soft[1:-1] > 0)) and float(g_soft[4]) > 0.8  # never zero within ~10 of a bound
    np.testing.assert_allclose(bound_log_std(x, lo, hi, "clip"), jnp.clip(x, lo, hi))
    with pytest.raises(ValueError, match="std_bound"):
        bound_log_std(x, lo, hi, "tanh")


def test_soft_std_bound_lets_an_entropy_bonus_and_a_loss_trade_off_where_the_clip_sticks():
    """Adam on -α·H + loss at a Gaussian's log std started past the upper bound: with the clip
    nothing moves (zero gradient); with the soft bound the loss pulls the std down to its optimum."""
    import optax

    def run(kind):
        spec = EmbeddingSpec("gaussian", 1, 0.5, kind)
        opt = optax.adam(0.05, b2=0.99)
        params = jnp.array([0.0, 3.0])  # mean 0, log std 3 (past the bound of 2)
        state = opt.init(params)

        def loss(p):
            d = spec.make(p)  # E[z^2] = std^2 (closed form), minus a small entropy bonus
            return jnp.exp(2 * d.log_std[0]) - 1e-2 * d.entropy()

        def step(_, carry):
            params, state = carry
            upd, state = opt.update(jax.grad(loss)(params), state)
            return optax.apply_updates(params, upd), state

        params, _ = jax.jit(lambda c: jax.lax.fori_loop(0, 3000, step, c))((params, state))
        return float(spec.make(params).log_std[0])

    assert run("clip") == pytest.approx(2.0)  # stuck at the bound
    # the optimum of std^2 - 0.01 log std: std^2 = 0.005, log std = 0.5 log 0.005 = -2.65
    assert run("soft") == pytest.approx(0.5 * np.log(0.005), abs=0.05)


@pytest.mark.parametrize("dist", [Gaussian(jnp.array([[0.5, -1.0]]), jnp.array([[-1.0, 0.0]])),
                                  RelaxedBernoulli(jnp.array([[0.3, -2.0]]), 0.5)])
def test_n_samples_in_one_draw_are_independent_draws_of_the_same_distribution(dist):
    """sample(key, n): n samples along a new leading axis, each distributed as sample(key')
    (means over 20,000 against single draws over 20,000 keys), and not copies of each other."""
    many = dist.sample(jax.random.PRNGKey(0), 20_000)  # [n, 1, 2]
    single = jax.vmap(dist.sample)(jax.random.split(jax.random.PRNGKey(1), 20_000))
    assert many.shape == (20_000,) + dist.sample(jax.random.PRNGKey(2)).shape
    np.testing.assert_allclose(many.mean(0), single.mean(0), atol=0.03)
    np.testing.assert_allclose(many.std(0), single.std(0), atol=0.03)
    assert float(jnp.abs(many[0] - many[1]).max()) > 0
