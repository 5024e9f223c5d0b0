"""Each loss's gradient reaches exactly the networks it belongs to."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from skill_mjx import networks as nw
from skill_mjx.config import Config
from skill_mjx.learner import hparams_from, make_networks
from skill_mjx.losses import Params, make_loss, masked_means
from skill_mjx.replay import Transition

OBS, ACT, T, B = 4, 2, 3, 8
TERMS = ("loss/critic", "loss/actor", "loss/inference")


class _Env:
    obs_size, action_size, num_tasks = OBS, ACT, T


def _window(cfg, key):
    W = cfg.seq_len + 1 + cfg.history
    ks = jax.random.split(key, 8)
    f = lambda k, *s: jax.random.normal(k, (B, W) + s)  # noqa: E731
    return Transition(
        obs=f(ks[0], OBS), next_obs=f(ks[1], OBS), action=jnp.tanh(f(ks[2], ACT)), action_raw=f(ks[2], ACT),
        reward=f(ks[3]), terminal=jnp.zeros((B, W)), boundary=(jax.random.uniform(ks[4], (B, W)) < 0.1).astype(jnp.float32),
        valid=jnp.ones((B, W)), task=jax.random.randint(ks[5], (B, W), 0, T), ep_step=jnp.tile(jnp.arange(W), (B, 1)),
        z=jax.nn.sigmoid(f(ks[6], cfg.latent_dim)), z_drawn=(jnp.arange(W) % 4 == 0).astype(jnp.float32) * jnp.ones((B, W)),
        logb_a=f(ks[7]) - 2.0, logb_z=jnp.zeros((B, W)),
    )


@pytest.fixture(scope="module", params=["gaussian", "bernoulli"])
def setup(request):
    """The loss of random params on a random window, its total gradient and each term's gradient."""
    cfg = Config(embedding=request.param, seq_len=4, history=2, policy_hidden=(16,), q_hidden=(16,), inference_hidden=(16,),
                 alpha1=0.1, alpha2=0.1, alpha3=0.1, z_period=4)
    nets = make_networks(cfg, _Env)
    loss = make_loss(nets)

    @jax.jit  # one program (op by op, the inits, the loss and its 4 gradients were hundreds of small ones)
    def losses_and_grads(key):
        k = jax.random.split(key, 5)
        z0, a0, o0 = jnp.zeros(cfg.latent_dim), jnp.zeros(ACT), jnp.zeros(OBS)
        params = Params(
            policy=nets.policy.init(k[0], o0, z0), q=nets.q.init(k[1], o0, a0, z0, jnp.zeros(T)),
            inference=nets.inference.init(k[2], jnp.zeros((cfg.history + 1, OBS)), a0),
            embedding=nets.embedding.init(k[3], jnp.zeros(T)),
        )
        target = jax.tree.map(lambda x: x + 0.01, params.q)
        args = (target, nw.RunningStats.create(OBS), _window(cfg, k[4]), hparams_from(cfg), jax.random.PRNGKey(1))
        value, total = jax.value_and_grad(lambda p: loss(p, *args), has_aux=True)(params)
        return value, total, {t: jax.grad(lambda p, t=t: loss(p, *args)[1][t])(params) for t in TERMS}

    return jax.device_get(losses_and_grads(jax.random.PRNGKey(0)))


def _norms(grads):
    return {name: float(sum(np.abs(x).sum() for x in jax.tree.leaves(getattr(grads, name))))
            for name in ("policy", "q", "inference", "embedding")}


@pytest.mark.parametrize("term,reaches", [
    ("loss/critic", {"q"}),
    ("loss/actor", {"policy", "embedding"}),
    ("loss/inference", {"inference"}),
])
def test_gradient_reaches_exactly_its_networks(setup, term, reaches):
    _, _, grads = setup
    norms = _norms(grads[term])
    for name, n in norms.items():
        if name in reaches:
            assert n > 0, f"{term} must move {name}"
        else:
            assert n == 0.0, f"{term} must not move {name} (|grad| = {n})"


def test_total_gradient_is_sum_of_parts(setup):
    _, total, grads = setup
    summed = jax.tree.map(lambda a, b, c: a + b + c, *(grads[t] for t in TERMS))
    for a, b in zip(jax.tree.leaves(total), jax.tree.leaves(summed)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_losses_finite(setup):
    (total, metrics), _, _ = setup
    assert np.isfinite(total)
    assert all(np.isfinite(v) for v in metrics.values())


@pytest.mark.parametrize("use_action", [True, False])
def test_inference_sees_the_action_only_when_asked(use_action):
    """inference_action=False is q(z|s^H): its output does not depend on the action, and its first
    layer takes the flattened segment alone."""
    net = nw.Inference((8,), 4, use_action=use_action)
    seg, a = jnp.ones((3, 2, 5)), jnp.zeros((3, 2))
    params = net.init(jax.random.PRNGKey(0), seg, a)
    kernel = params["params"]["MLP_0"]["Dense_0"]["kernel"]
    assert kernel.shape[0] == 10 + (2 if use_action else 0)
    moved = not np.allclose(net.apply(params, seg, a), net.apply(params, seg, a + 1.0))
    assert moved == use_action


@pytest.mark.parametrize("mask", [
    np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),  # a partial mask
    np.zeros((2, 3)),  # nothing valid: every mean is 0, not NaN
])
def test_masked_means_equal_a_loop_of_masked_means(mask):
    """The single-reduction masked means against the plain loop Σ x·m / max(Σ m, 1), and the
    gradient of one row reaching only that row's input."""
    rows = [np.arange(6.0).reshape(2, 3), -np.ones((2, 3)), np.array([[3.0, -1.0, 8.0], [0.5, 9.0, 9.0]])]
    got = masked_means([jnp.asarray(r) for r in rows], jnp.asarray(mask))
    want = [float(np.sum(r * mask) / max(np.sum(mask), 1.0)) for r in rows]
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-6)
    g = jax.grad(lambda xs: masked_means(xs, jnp.asarray(mask))[1])([jnp.asarray(r) for r in rows])
    np.testing.assert_allclose(np.asarray(g[1]), mask / max(mask.sum(), 1.0))
    assert not np.any(np.asarray(g[0])) and not np.any(np.asarray(g[2]))


def test_two_critics_regress_on_and_climb_their_minimum():
    """q_critics=2 (clipped double-Q) against the one-critic loss: with critic 1 a copy of critic 0 whose
    output is 100 higher, the minimum is critic 0 everywhere, so the Retrace targets and the actor's
    objective are the one-critic loss's; the critic loss is the mean of the two critics' squared errors
    (critic 1's error is critic 0's + 100), and the mean Q is 50 higher."""
    cfg1 = Config(seq_len=4, history=2, policy_hidden=(16,), q_hidden=(16,), inference_hidden=(16,),
                  alpha1=0.1, alpha2=0.1, alpha3=0.1, z_period=4)
    cfg2 = cfg1.replace(q_critics=2)
    nets1, nets2 = make_networks(cfg1, _Env), make_networks(cfg2, _Env)
    assert (nets1.critics, nets2.critics) == (1, 2)
    k = jax.random.split(jax.random.PRNGKey(3), 5)
    z0, a0, o0 = jnp.zeros(cfg1.latent_dim), jnp.zeros(ACT), jnp.zeros(OBS)
    p1 = Params(policy=nets1.policy.init(k[0], o0, z0), q=nets1.q.init(k[1], o0, a0, z0, jnp.zeros(T)),
                inference=nets1.inference.init(k[2], jnp.zeros((cfg1.history + 1, OBS)), a0),
                embedding=nets1.embedding.init(k[3], jnp.zeros(T)))
    shapes2 = jax.eval_shape(nets2.q.init, k[1], o0, a0, z0, jnp.zeros(T))

    def pair(q):  # the ensemble's params: critic 0 = q, critic 1 = q with its output bias + 100
        hi = jax.tree_util.tree_map_with_path(
            lambda path, x: x + 100.0 if "Dense_1" in jax.tree_util.keystr(path) and "bias" in jax.tree_util.keystr(path) else x, q)
        return {"params": {"critics": jax.tree.map(lambda a, b: jnp.stack([a, b]), q["params"], hi["params"])}}

    p2 = p1.replace(q=pair(p1.q))
    assert jax.tree.map(lambda x: x.shape, p2.q) == jax.tree.map(lambda x: x.shape, shapes2)
    target1 = jax.tree.map(lambda x: x + 0.01, p1.q)
    args = (nw.RunningStats.create(OBS), _window(cfg1, k[4]), hparams_from(cfg1), jax.random.PRNGKey(1))
    _, m1 = make_loss(nets1)(p1, target1, *args)
    _, m2 = make_loss(nets2)(p2, pair(target1), *args)
    for name in ("q/target", "loss/actor", "loss/inference", "entropy/policy"):
        np.testing.assert_allclose(m2[name], m1[name], rtol=1e-5, err_msg=name)
    np.testing.assert_allclose(m2["q/online"], m1["q/online"] + 50.0, rtol=1e-5)
    # critic 1's error is e + 100 where critic 0's is e: mean of e² and (e + 100)² = e² + 100 e + 5,000
    e_mean = m1["q/online"] - m1["q/target"]  # the masked mean of e (both means over the same mask)
    np.testing.assert_allclose(m2["loss/critic"], m1["loss/critic"] + 100.0 * e_mean + 5000.0, rtol=1e-4)
