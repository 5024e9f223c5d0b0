"""The compiled learner: one trace per run, sweeps as one vmapped program,
bad input named when the learner is built, non-finite updates skipped."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fast_pointmass
from skill_mjx import envs
from skill_mjx.config import Config, ConfigError, from_dict
from skill_mjx.learner import hparams_from, make_train_step

# Two updates per env step, so the learner's update loop (a scan; one update has none) is the one
# tested; the `learner` fixture's program is also the cond gate of the mask-gate test, the float32
# side of the bfloat16 test and the folded side (the default) of the fold_bias test (each compile is ~20 s on 2
# CPU cores).
TINY = dict(task=fast_pointmass.NAME, num_envs=4, batch_size=8, seq_len=4, history=2, chunk_iters=20,
            learning_starts=40, replay_capacity=2000, policy_hidden=(32, 32), q_hidden=(32, 32),
            inference_hidden=(32, 32), updates_per_iter=2)


@pytest.fixture(scope="module")
def learner():
    cfg = Config(**TINY)
    return make_train_step(cfg, envs.make(cfg.task), donate=False)


def test_traced_once_across_chunks(learner):
    ts = learner.init(jax.random.PRNGKey(0), hparams_from(learner.config))
    for _ in range(3):
        ts, m = learner.step(ts)
    assert learner.trace_count() == 1
    assert int(ts.iteration) == 3 * learner.config.chunk_iters
    assert int(ts.updates) > 0 and float(m["learner/ready_frac"]) == 1.0
    assert m["embedding/kl"].shape == (2, 2) and float(m["nonfinite"]) == 0.0
    np.testing.assert_allclose(np.diag(m["embedding/kl"]), 0.0, atol=1e-6)


def test_same_seed_same_result_different_seed_differs(learner):
    hp = hparams_from(learner.config)
    run = lambda seed: learner.step(learner.init(jax.random.PRNGKey(seed), hp))[0].params.policy  # noqa: E731
    a, b, c = run(0), run(0), run(1)
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert not all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(c)))


def test_sweep_over_traced_hparams_is_one_program():
    """jit(vmap(step)) over α, learning rates and seeds: one compile, per-point results. Points 0-2
    differ only in lr_embedding: 0 and lr_policy give the same update; 3x lr_policy moves p(z|t)
    exactly 3x as far on the first update (Adam's first step is linear in its rate) and leaves the
    policy's step alone. Point 3 has its own α3, Q rate and seed."""
    cfg = Config(**{**TINY, "learning_starts": 4 * TINY["chunk_iters"], "lr_policy": 1e-3, "updates_per_iter": 1})  # chunk 1: one update
    learner = make_train_step(cfg, envs.make(cfg.task), donate=False)
    hps = jax.tree.map(lambda x: jnp.stack([x] * 4), hparams_from(cfg))
    hps = hps.replace(lr_embedding=jnp.array([0.0, 1e-3, 3e-3, 0.0]), alpha3=hps.alpha3.at[3].set(1.0),
                      lr_q=hps.lr_q.at[3].set(1e-3))
    keys = jnp.stack([jax.random.PRNGKey(0)] * 3 + [jax.random.PRNGKey(1)])
    before = jax.jit(jax.vmap(learner.init))(keys, hps)
    sweep_step = jax.jit(jax.vmap(learner.step))
    after, _ = sweep_step(before)
    np.testing.assert_array_equal(after.updates, [1, 1, 1, 1])
    step = lambda f: [a - b for a, b in zip(jax.tree.leaves(f(after.params)), jax.tree.leaves(f(before.params)))]  # noqa: E731
    for d in step(lambda p: p.embedding):
        assert np.abs(d[0]).max() > 1e-4
        np.testing.assert_array_equal(d[1], d[0])
        np.testing.assert_allclose(d[2], 3 * d[0], rtol=1e-4, atol=1e-7)
    for d in step(lambda p: p.policy):
        np.testing.assert_array_equal(d[2], d[0])
    states, m = sweep_step(after)
    assert m["loss/critic"].shape == (4,)
    np.testing.assert_array_equal(states.opt_state.count, states.updates)  # one Adam step per update, per point
    assert sweep_step._cache_size() == 1
    np.testing.assert_array_equal(states.hparams.alpha3, hps.alpha3)  # lr_alpha3 = 0: α3 stays as set
    p0, p3 = (jax.tree.map(lambda x, i=i: x[i], states.params.policy) for i in (0, 3))
    assert not all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(p0), jax.tree.leaves(p3)))


class _Metered(fast_pointmass.FastPointMass):
    """The twin with two more per-step metrics: 1 on every step, and the task id."""

    def _meter(self, state):
        return state.replace(metrics={**state.metrics, "one": jnp.ones(()), "tid": state.info["task"].astype(jnp.float32)})

    def reset(self, key, task=None):
        return self._meter(super().reset(key, task))

    def step(self, state, action):
        return self._meter(super().step(state, action))


def test_env_metrics_are_logged_per_task_over_the_steps():
    """An env's per-step metrics beyond success (the arm's goal_distance, grasped) reach the log as
    env/<name>: per task, their mean over the chunk's steps (train.chunk_record); here a metric of 1
    reads 1 for both tasks and the task id reads each task's id, over every env step of the chunk."""
    from skill_mjx.train import chunk_record

    cfg = Config(**{**TINY, "learning_starts": 10 ** 6})  # acting only: what is tested is the log's bookkeeping
    lrn = make_train_step(cfg, _Metered(), donate=False)
    _, m = lrn.step(lrn.init(jax.random.PRNGKey(0), hparams_from(cfg)))
    m = jax.device_get(m)
    steps = np.asarray(m["task_steps"])
    assert steps.sum() == cfg.num_envs * cfg.chunk_iters and (steps > 0).all()  # both tasks were drawn
    rec = chunk_record(m)
    assert rec["env/one"] == [1.0, 1.0] and rec["env/tid"] == [0.0, 1.0]
    assert not {"task_steps", "env/one_sum", "return_sum", "success_sum"} & set(rec) and "episodes" in rec
    # and by hand: sums per task over counts, None for a task that ran no step
    hand = chunk_record({"return_sum": [3.0, 0.0], "episodes": [2, 0], "success_sum": [1.0, 0.0],
                         "task_steps": [4, 0], "env/d_sum": [2.0, 0.0], "nonfinite": 0.0})
    assert hand == {"return": [1.5, None], "success": [0.5, None], "episodes": [2, 0], "env/d": [0.5, None],
                    "nonfinite": 0.0}


def test_nonfinite_loss_skips_update_and_is_counted(learner):
    ts = learner.init(jax.random.PRNGKey(0), hparams_from(learner.config))
    ts, _ = learner.step(ts)
    poisoned = ts.replace(hparams=ts.hparams.replace(alpha3=jnp.float32(jnp.nan)))
    before = ts.params
    after, m = learner.step(poisoned)
    assert float(m["learner/skipped_updates"]) == 1.0
    assert int(after.updates) == int(ts.updates)
    for x, y in zip(jax.tree.leaves(before), jax.tree.leaves(after.params)):
        np.testing.assert_array_equal(x, y)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(after.opt_state))


@pytest.mark.parametrize("change,message", [
    (dict(alpha1=-1.0), "alpha1 must be >= 0"),
    (dict(batch_size=0), "batch_size must be > 0"),
    (dict(num_envs=-2), "num_envs must be > 0"),
    (dict(seq_len=500), "fewer than seq_len\\+1\\+history"),
    (dict(embedding="categorical"), "embedding='categorical' is not one of"),
])
def test_bad_config_named(change, message):
    with pytest.raises(ConfigError, match=message):
        Config(**{**TINY, **change})


def test_unknown_task_named_when_built():
    with pytest.raises(envs.UnknownTaskError, match="unknown task 'pointmass-3goal'"):
        envs.make(Config(**{**TINY, "task": "pointmass-3goal"}).task)


def test_unknown_key_suggests_closest():
    with pytest.raises(ConfigError, match="did you mean 'alpha2'"):
        from_dict({"alpah2": 0.1})
    with pytest.raises(ConfigError, match="must be an integer"):
        from_dict({"num_envs": "many"})


def test_mask_gate_matches_cond_gate(learner):
    """The branch-free warm-up (updates computed, kept only once the replay is ready) gives the run
    the default lax.cond gate gives (the `learner` fixture): same update count, same params to float
    tolerance, with the first chunk straddling learning_starts (40 steps over 4 envs: iterations 0-8
    warm up, 9-19 learn)."""
    cfg = learner.config
    env = envs.make(cfg.task)
    out = {}
    for gate, lrn in (("cond", learner), ("mask", make_train_step(cfg, env, donate=False, gate="mask"))):
        ts = lrn.init(jax.random.PRNGKey(3), hparams_from(cfg))
        ms = []
        for _ in range(2):
            ts, m = lrn.step(ts)
            ms.append(m)
        out[gate] = (ts, ms)
    (a, ma), (b, mb) = out["cond"], out["mask"]
    assert cfg.updates_per_iter == 2
    assert int(a.updates) == int(b.updates) == cfg.updates_per_iter * (2 * cfg.chunk_iters - 9)
    for x, y in zip(jax.tree.leaves((a.params, a.target_q)), jax.tree.leaves((b.params, b.target_q))):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
    for k in ("loss/critic", "learner/ready_frac", "learner/skipped_updates"):
        np.testing.assert_allclose(ma[0][k], mb[0][k], rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="gate"):
        make_train_step(cfg, env, gate="maybe")


@pytest.mark.parametrize("max_grad_norm,switch", [(0.0, 0.0), (0.5, 0.0), (0.0, 2.0)])
def test_one_flat_adam_equals_optax_per_network(max_grad_norm, switch):
    """learner.adam_step (all four networks on one flat vector) against optax: clip by global norm
    per group (actor = policy + embedding, Q, inference), Adam at each group's rate, the
    embedding's step at lr_policy for `switch` steps and at lr_embedding after; four steps of
    random gradients."""
    import optax

    from jax.flatten_util import ravel_pytree

    from skill_mjx.learner import adam_init, adam_step
    from skill_mjx.losses import HParams, Params

    rng = np.random.default_rng(0)
    shapes = {"policy": {"w": (3, 4), "b": (4,)}, "q": {"w": (5, 2), "b": (2,)}, "inference": {"w": (2, 2)}, "embedding": {"w": (2, 3)}}
    make = lambda scale: Params(**{k: {n: jnp.asarray(scale * rng.normal(size=s), jnp.float32) for n, s in v.items()}  # noqa: E731
                                   for k, v in shapes.items()})
    params = make(1.0)
    hp = HParams(alpha1=0.0, alpha2=0.0, alpha3=0.0, lr_policy=jnp.float32(1e-2), lr_q=jnp.float32(3e-2),
                 lr_inference=jnp.float32(2e-3), lr_embedding=jnp.float32(5e-4),
                 lr_embedding_switch=jnp.float32(switch), tau=0.0)
    clip = [optax.clip_by_global_norm(max_grad_norm)] if max_grad_norm > 0 else []
    actor = optax.chain(*clip, optax.adam(1.0))  # unit rate, scaled per network below
    q_opt, inf_opt = optax.chain(*clip, optax.adam(3e-2)), optax.chain(*clip, optax.adam(2e-3))
    o_a = actor.init({"policy": params.policy, "embedding": params.embedding})
    o_q, o_i = q_opt.init(params.q), inf_opt.init(params.inference)
    state = adam_init(params)

    @jax.jit  # both sides of one step as one program (op by op, they were ~110 small compiles)
    def both(grads, state, o_a, o_q, o_i, embedding_rate):
        u, state, finite = adam_step(grads, state, hp, max_grad_norm)
        u_a, o_a = actor.update({"policy": grads.policy, "embedding": grads.embedding}, o_a)
        u_q, o_q = q_opt.update(grads.q, o_q)
        u_i, o_i = inf_opt.update(grads.inference, o_i)
        want = Params(policy=jax.tree.map(lambda x: 1e-2 * x, u_a["policy"]), q=u_q, inference=u_i,
                      embedding=jax.tree.map(lambda x: embedding_rate * x, u_a["embedding"]))
        return ravel_pytree(params)[1](u), want, finite, (state, o_a, o_q, o_i)

    for step in range(1, 5):
        got, want, finite, (state, o_a, o_q, o_i) = both(make(2.0), state, o_a, o_q, o_i,
                                                          jnp.float32(1e-2 if step <= switch else 5e-4))
        assert bool(finite)
        for g_, w_ in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(g_, w_, rtol=2e-5, atol=1e-9)
    bad = jax.tree.map(lambda x: x.at[0].set(jnp.nan), make(1.0))
    assert not bool(jax.jit(adam_step, static_argnums=3)(bad, state, hp, max_grad_norm)[2])


def test_bfloat16_compute_matches_float32_and_trains(learner):
    """compute_dtype=bfloat16: same parameters (float32) and output dtypes as float32 (the `learner`
    fixture), outputs within bfloat16's rounding (8 bits of mantissa) of the float32 networks', and a
    chunk learns."""
    l32, cfg32 = learner, learner.config
    cfg16 = cfg32.replace(compute_dtype="bfloat16")
    env = envs.make(cfg32.task)
    l16 = make_train_step(cfg16, env, donate=False)
    ts = l32.init(jax.random.PRNGKey(0), hparams_from(cfg32))
    assert jax.tree.map(lambda x: x.dtype, ts.params) == jax.tree.map(
        lambda x: x.dtype, l16.init(jax.random.PRNGKey(0), hparams_from(cfg16)).params)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, env.obs_size))
    z = jax.random.normal(jax.random.PRNGKey(2), (64, l32.nets.z_dim))
    act = jnp.tanh(jax.random.normal(jax.random.PRNGKey(3), (64, env.action_size)))
    task = jnp.zeros((64,), jnp.int32)
    q32, q16 = (jax.jit(lr.nets.q_value)(ts.params.q, obs, act, z, task) for lr in (l32, l16))
    m32, m16 = (jax.jit(lr.nets.policy.apply)(ts.params.policy, obs, z)[0] for lr in (l32, l16))
    assert q16.dtype == m16.dtype == jnp.float32
    for a, b in ((q32, q16), (m32, m16)):
        scale = float(jnp.max(jnp.abs(a)))
        err = float(jnp.max(jnp.abs(a - b)))
        assert 0.0 < err < 0.03 * scale  # really computed in bfloat16, and close
    ts16 = l16.init(jax.random.PRNGKey(0), hparams_from(cfg16))
    for _ in range(2):
        ts16, m = l16.step(ts16)
    assert int(ts16.updates) > 0 and float(m["learner/skipped_updates"]) == 0.0
    assert np.isfinite(float(m["loss/critic"])) and all(
        np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(ts16.params))


def test_two_critics_train_as_an_ensemble_of_independent_members():
    """q_critics=2: every online and target critic leaf gets a leading axis of 2, the members start
    apart (their own init keys) and the target starts as the online critics; a chunk's updates run,
    finite, and move both members. (The loss's use of their minimum: tests/test_losses.py.)"""
    cfg = Config(**TINY).replace(q_critics=2)
    lr = make_train_step(cfg, envs.make(cfg.task), donate=False)
    ts = lr.init(jax.random.PRNGKey(0), hparams_from(cfg))
    leaves = jax.tree.leaves(ts.params.q)
    assert all(x.shape[0] == 2 for x in leaves + jax.tree.leaves(ts.target_q))
    kernels = [x for x in leaves if x.ndim == 3]
    assert kernels and all(not np.array_equal(x[0], x[1]) for x in kernels)
    assert all(np.array_equal(a, b) for a, b in zip(leaves, jax.tree.leaves(ts.target_q)))
    ts1, m = lr.step(ts)
    assert int(ts1.updates) > 0 and np.isfinite(float(m["loss/critic"])) and float(m["learner/skipped_updates"]) == 0.0
    for before, after in zip(leaves, jax.tree.leaves(ts1.params.q)):
        assert all(not np.array_equal(before[i], after[i]) for i in (0, 1))


def test_folded_bias_is_the_same_networks_and_the_same_training(learner):
    """fold_bias=True ([x, 1] @ [W; b], the default: the `learner` fixture): the same parameter tree and
    initial values as nn.Dense (fold_bias=False; checkpoints interchangeable), the same outputs and
    gradients up to float32 rounding, and two chunks of training from one seed that stay within
    rounding of the unfolded run's."""
    lf, cfgf = learner, learner.config
    assert cfgf.fold_bias  # the default
    cfg = cfgf.replace(fold_bias=False)
    env = envs.make(cfg.task)
    lp = make_train_step(cfg, env, donate=False)
    ts, tsf = (lr.init(jax.random.PRNGKey(0), hparams_from(c)) for lr, c in ((lp, cfg), (lf, cfgf)))
    assert jax.tree.structure(ts.params) == jax.tree.structure(tsf.params)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(ts.params), jax.tree.leaves(tsf.params)))
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, env.obs_size))
    z = jax.random.normal(jax.random.PRNGKey(2), (64, lp.nets.z_dim))
    act = jnp.tanh(jax.random.normal(jax.random.PRNGKey(3), (64, env.action_size)))
    task = jnp.zeros((64,), jnp.int32)
    # non-zero biases, so that the folded row really carries them
    params = jax.tree.map(lambda x: np.asarray(x) + (0.1 * np.sin(np.arange(x.size)).reshape(x.shape)).astype(x.dtype), ts.params)

    def out(lr, p):
        return jnp.sum(lr.nets.q_value(p.q, obs, act, z, task) ** 2) + jnp.sum(lr.nets.policy.apply(p.policy, obs, z)[0] ** 2)

    # the folded networks really fold: one concatenate for [x, 1] and one for [W; b] per layer,
    # beside the input's own (so the comparisons below are not of one function with itself)
    concats = lambda lr: str(jax.make_jaxpr(lambda p: out(lr, p))(params)).count("concatenate")  # noqa: E731
    assert concats(lf) == concats(lp) + 2 * (len(cfg.q_hidden) + 1 + len(cfg.policy_hidden) + 1)
    # each compiled whole (op by op, these were ~180 small programs)
    value_and_grad = lambda lr: jax.jit(jax.value_and_grad(lambda p: out(lr, p)))(params)  # noqa: E731
    (vp, gp), (vf, gf) = value_and_grad(lp), value_and_grad(lf)
    np.testing.assert_allclose(vf, vp, rtol=1e-5)
    for a, b in zip(jax.tree.leaves((gp.q, gp.policy)), jax.tree.leaves((gf.q, gf.policy))):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5 * float(np.max(np.abs(a))))
    assert float(np.max(np.abs(gf.q["params"]["MLP_0"]["Dense_0"]["bias"]))) > 0  # the bias row got a gradient
    for _ in range(2):
        ts, m = lp.step(ts)
        tsf, mf = lf.step(tsf)
    assert int(tsf.updates) == int(ts.updates) > 0
    np.testing.assert_allclose(float(mf["loss/critic"]), float(m["loss/critic"]), rtol=1e-3)
    for a, b in zip(jax.tree.leaves(ts.params), jax.tree.leaves(tsf.params)):
        np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4)


def test_std_bound_setting_reaches_the_policy_and_both_gaussians():
    """`std_bound` is one setting for π, p(z|t) and q(z|a,s^H): a log std pushed past the upper
    bound comes out at the bound under `clip` and just below it under `soft`."""
    from skill_mjx import config as config_module
    from skill_mjx import networks
    from skill_mjx.learner import make_networks

    assert config_module._CHOICES["std_bound"] == networks.STD_BOUNDS  # config.py imports no jax: a copy
    env = envs.make("pointmass-4goal")
    big = jnp.concatenate([jnp.zeros(3), jnp.full(3, 4.0)])  # mean 0, log std 4 (> 2)
    y = 2.0 - np.log1p(np.exp(-2.0))  # by hand: hi - softplus(hi - 4), then lo + softplus(y - lo)
    for kind, want in (("clip", 2.0), ("soft", -5.0 + np.log1p(np.exp(y + 5.0)))):
        nets = make_networks(Config(task="pointmass-4goal", std_bound=kind), env)
        assert nets.policy.std_bound == kind
        # p(z|t) and q share the spec's bound (losses: spec.make of both networks' outputs)
        np.testing.assert_allclose(nets.spec.make(big).log_std, want, atol=1e-5)


def test_embedding_log_std_max_caps_p_z_given_t_and_not_q():
    """`embedding_log_std_max` lowers the upper bound of p(z|t)'s log std only: through Networks.embed a
    log std pushed past it comes out at it, q(z|a,s^H)'s (Networks.infer's spec.make) keeps 2; the
    default is the shared bound; out of (-5, 2] is refused, naming the key."""
    from skill_mjx.config import ConfigError, validate
    from skill_mjx.learner import make_networks

    env = envs.make("pointmass-4goal")
    big = jnp.concatenate([jnp.zeros(3), jnp.full(3, 4.0)])  # mean 0, log std 4
    nets = make_networks(Config(task="pointmass-4goal", embedding_log_std_max=0.0), env)
    np.testing.assert_allclose(nets.spec.make(big, prior=True).log_std, 0.0)
    np.testing.assert_allclose(nets.spec.make(big).log_std, 2.0)  # q(z|.)
    params = nets.embedding.init(jax.random.PRNGKey(0), jnp.zeros(env.num_tasks))
    params = jax.tree.map(lambda x: x + 3.0, params)  # every raw log std 3 + ... > 0
    assert float(jnp.max(nets.embed(params, jnp.arange(env.num_tasks)).log_std)) == pytest.approx(0.0)
    default = make_networks(Config(task="pointmass-4goal"), env)
    np.testing.assert_allclose(default.spec.make(big, prior=True).log_std, 2.0)
    for bad in (-5.0, 2.5):
        with pytest.raises(ConfigError, match="embedding_log_std_max"):
            validate(Config(task="pointmass-4goal", embedding_log_std_max=bad))


def test_alpha3_and_alpha1_tuned_toward_their_target_entropies_by_hand():
    """lr_alpha3 > 0: after one update, α3 · exp(−lr_alpha3 · (H − target · A)) with H that update's
    `entropy/policy`; lr_alpha1 > 0: α1 by the same rule on `entropy/embedding` (H[p(z|t)]) against
    target_embedding_entropy · latent_dim. A target above H raises the weight, one below lowers it. One
    compiled learner tuning both (the targets are static settings: a second one would be a second ~20 s
    compile), targets above H; the rule it applies, learner.alpha_step, is checked by hand for a target below H too."""
    from skill_mjx.learner import alpha_step

    A = envs.make(TINY["task"]).action_size
    lr, lr1 = 0.01, 0.02
    cfg = Config(**{**TINY, "learning_starts": 4 * TINY["chunk_iters"], "updates_per_iter": 1, "alpha3": 0.05,
                    "lr_alpha3": lr, "target_entropy": 10.0,  # lr_alpha3 = 0 (fixed α3): the sweep test above
                    "alpha1": 0.2, "lr_alpha1": lr1, "target_embedding_entropy": 3.0})
    d = cfg.latent_dim
    learner = make_train_step(cfg, envs.make(cfg.task), donate=False)
    after, m = learner.step(learner.init(jax.random.PRNGKey(0), hparams_from(cfg)))  # chunk 1: one update
    assert int(after.updates) == 1
    H, H1 = float(m["entropy/policy"]), float(m["entropy/embedding"])
    assert 10.0 * A > H and 3.0 * d > H1
    assert float(after.hparams.alpha3) == pytest.approx(0.05 * np.exp(-lr * (H - 10.0 * A)), rel=1e-5)
    assert float(after.hparams.alpha3) > 0.05
    assert float(m["learner/alpha3"]) == pytest.approx(0.05)  # the α3 the update used
    assert float(after.hparams.alpha1) == pytest.approx(0.2 * np.exp(-lr1 * (H1 - 3.0 * d)), rel=1e-5)
    assert float(after.hparams.alpha1) > 0.2 and float(m["learner/alpha1"]) == pytest.approx(0.2)
    lowered = float(alpha_step(jnp.float32(0.05), jnp.float32(H), lr, -50.0 * A))  # the rule, a target below H
    assert lowered == pytest.approx(0.05 * np.exp(-lr * (H + 50.0 * A)), rel=1e-5) and lowered < 0.05
    with pytest.raises(ConfigError, match="alpha3"):
        Config(lr_alpha3=0.01, alpha3=0.0)
    with pytest.raises(ConfigError, match="alpha1"):
        Config(lr_alpha1=0.01, alpha1=0.0)
    with pytest.raises(ConfigError, match="embedding=taskid has none"):
        Config(lr_alpha1=0.01, embedding="taskid")
    with pytest.raises(ConfigError, match="out of a Bernoulli embedding's reach"):
        Config(lr_alpha1=0.01, embedding="bernoulli", target_embedding_entropy=0.7)
    Config(lr_alpha1=0.01, embedding="bernoulli", target_embedding_entropy=0.6)  # within reach


def test_sweep_axes_are_the_learners_traced_settings():
    import dataclasses

    from skill_mjx.losses import HParams
    from skill_mjx.sweep import TRACED

    assert set(TRACED) == {f.name for f in dataclasses.fields(HParams)} | {"seed"}
