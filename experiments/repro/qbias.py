"""Does the critic over-value its policy? Q(s, a, z, t) against Monte-Carlo returns of π, per task.

    python experiments/repro/qbias.py RUN [RUN ...] [--episodes 32] [--horizon 800] [--at 0,100,200]
                                      [--blocks 50] [--json OUT]

RUN: run folders or exported skill points (`fig4.py`'s DIR/skills/<name>/points/<i>). For each
task, `episodes` episodes from the env's reset, acting as in training: z ~ p(z|t) redrawn every
``z_period`` steps, actions sampled from π(a|s, z). Each step's
r̂_t = r_t + α2 log q(z_t|a_t, s^H_t) − α3 log π(a_t|s_t, z_t)
is the critic's augmented reward (losses.py: the entropy term of the state the transition leaves,
here one sample of it; under the tuned α3 the last logged value). The episodes run for `horizon` steps, past the task's episode length: the
learner bootstraps through the time limit (a truncation is not a terminal), so its Q is the value
of the task going on. At each step t of --at: the critic's Q(s_t, a_t, z_t, t) against
G_t = Σ_k γ^k r̂_{t+k} up to the horizon (the part left out is ≤ γ^(horizon − t) · max |Q|, printed as
`tail`). Reports per task the mean of Q and of G over the episodes, Q − G with its standard error,
and (Q − G) / |G|. A positive Q − G well beyond its error: the critic over-values the policy.
G is also split into its three sums (the JSON's ``g_reward``, ``g_inference``, ``g_entropy``:
Σ γ^k r, Σ γ^k α2 log q, Σ γ^k (−α3 log π); they add up to G) with the lowest episode's G
(``g_min``), so a heavy tail in G is traced to the term it comes from. Past the episode length the
states are ones the learner never trained on (it resets there), and the inference network's log q
on a few of them can be far off (docs/results.md §4s: log q ~ −10 a step within springwall's 200 steps,
as low as −5 M on single steps past step 300), so ``g_episode`` (column G_L) is G with the inference term
counted within the episode only, and ``bias_episode`` / ``bias_episode_se`` are Q − G_L: the comparison
for a run with α2 > 0 (with α2 = 0, G_L = G). ``--blocks W`` also prints, for a run with α2 > 0, log q per
block of W steps over the episodes (mean, median, lowest; the JSON's ``log_q_blocks`` under each task),
which shows where it goes off.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from skill_mjx import load
from skill_mjx import networks as nw
from skill_mjx.metrics import read_jsonl, write_json


def discounted_returns(r_hat: np.ndarray, gamma: float, live: np.ndarray | None = None) -> np.ndarray:
    """G_t = Σ_{k ≥ 0} γ^k r̂_{t+k} over the steps given, for every t: r_hat [n, L] -> [n, L].

    live [n, L]: 1 while the episode runs, 0 from the step after a true terminal on (those rewards
    are not counted)."""
    r = np.asarray(r_hat, np.float64) * (1.0 if live is None else np.asarray(live, np.float64))
    g = np.zeros_like(r)
    acc = np.zeros(r.shape[0])
    for t in range(r.shape[1] - 1, -1, -1):
        acc = r[:, t] + gamma * acc
        g[:, t] = acc
    return g


def alpha3_in_effect(model, run: Path) -> float:
    """The run's α3: the config's, or under the tuned α3 (lr_alpha3 > 0) its last logged value."""
    if float(model.config.lr_alpha3) <= 0:
        return float(model.config.alpha3)
    rows = [r for r in read_jsonl(run / "metrics.jsonl") if "learner/alpha3" in r] if (run / "metrics.jsonl").exists() else []
    if not rows:
        raise SystemExit(f"{run}: α3 is tuned (lr_alpha3 = {model.config.lr_alpha3}) and metrics.jsonl logs no learner/alpha3")
    return float(rows[-1]["learner/alpha3"])


def shift_in(seg: jax.Array, obs: jax.Array) -> jax.Array:
    """The inference segment s^H one step on: [n, H+1, obs] drops its oldest state, takes `obs` [n, obs]."""
    return jnp.concatenate([seg[:, 1:], obs[:, None]], 1)


def rolling_segments(obs: jax.Array, history: int) -> jax.Array:
    """Segments s^H_t of one episode's states obs [L, obs] from its reset: [L, H+1, obs], the states
    before the first padded with it (as `losses.segments` does)."""
    seg0 = jnp.repeat(obs[None, :1], history + 1, axis=1)  # [1, H+1, obs]
    _, segs = jax.lax.scan(lambda sg, o: (shift_in(sg, o[None]),) * 2, seg0, obs)
    return segs[:, 0]


def _episodes_fn(nets, env, z_period: int, episodes: int, horizon: int, use_inference: bool):
    """jit(params, norm, tasks [n], alpha2, alpha3, key) -> (Q, r, α2 log q, −α3 log π, live), each [L, n]
    (r̂ is the sum of the middle three): every run-specific
    value is an argument, so the program is the same for every point and task of one set of shapes
    (and a persistent compile cache, JAX_COMPILATION_CACHE_DIR, serves the later ones from the first)."""

    def run(params, norm, tasks, alpha2, alpha3, key):
        k_reset, k_run = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, episodes), tasks)

        def body(carry, inp):
            s, z, alive, seg = carry
            i, k = inp
            k_z, k_a = jax.random.split(k)
            z = jnp.where(i % z_period == 0, nets.embed(params.embedding, tasks).sample(k_z), z)
            obs = norm.normalize(s.obs)
            seg = shift_in(seg, obs)  # [s_{t-H}, …, s_t], padded with the reset state
            mean, log_std = nets.policy.apply(params.policy, obs, z)
            a, _, logp = nw.tanh_gaussian_sample(k_a, mean, log_std)
            q = nets.q_value(params.q, obs, a, z, tasks)
            log_q = nets.infer(params.inference, seg, a).log_prob(z) if use_inference else 0.0
            nxt = jax.vmap(env.step)(s, a)
            terms = (nxt.reward, alpha2 * log_q * jnp.ones_like(nxt.reward), -alpha3 * logp)
            return (nxt, z, alive * (1.0 - nxt.done), seg), (q, *terms, alive)

        z0 = jnp.zeros((episodes, nets.z_dim))
        seg0 = jnp.repeat(norm.normalize(state.obs)[:, None], nets.history + 1, axis=1)
        xs = (jnp.arange(horizon), jax.random.split(k_run, horizon))
        return jax.lax.scan(body, (state, z0, jnp.ones(episodes), seg0), xs)[1]

    return jax.jit(run)


def rollout(model, fn, task: int, episodes: int, key: jax.Array, alpha2: float, alpha3: float):
    """Episodes of π acting as in training: (Q(s_t, a_t), r_t, α2 log q(z_t|a_t, s^H_t), −α3 log π(a_t|s_t, z_t),
    live) as numpy, each [n, L]; r̂_t is the sum of the middle three. fn: the model's `_episodes_fn`, built
    once for all its tasks (one compile)."""
    out = fn(model.params, model.norm, jnp.full((episodes,), task, jnp.int32), jnp.float32(alpha2),
             jnp.float32(alpha3), key)
    return tuple(np.asarray(x).T for x in out)  # [L, n] -> [n, L]


def bias_stats(q: np.ndarray, g: np.ndarray) -> dict:
    """Mean Q and G over episodes [n], Q − G with its standard error, (Q − G) / |G|."""
    d = q - g
    se = float(np.std(d, ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return {"q": float(np.mean(q)), "g": float(np.mean(g)), "bias": float(np.mean(d)), "bias_se": se,
            "rel": float(np.mean(d) / abs(np.mean(g))) if np.mean(g) != 0 else float("nan")}


G_PARTS = ("g_reward", "g_inference", "g_entropy")  # G's sums over r, α2 log q and −α3 log π


def bias_table(q: np.ndarray, terms, live: np.ndarray, gamma: float, at: list[int], episode_length: int) -> dict:
    """{t: stats} for each t of `at`, from rollouts q [n, L] and the r̂ terms (r, α2 log q, −α3 log π),
    each [n, L]: Q against G (bias_stats), G's three parts and its lowest episode, and Q − G_L, where
    G_L counts the inference term only at steps < episode_length (the module's doc says why)."""
    parts = {k: discounted_returns(x, gamma, live) for k, x in zip(G_PARTS, terms)}
    g = sum(parts.values())
    in_episode = (np.arange(q.shape[1]) < episode_length).astype(np.float64)
    g_ep = g - parts["g_inference"] + discounted_returns(np.asarray(terms[1]) * in_episode, gamma, live)
    tail = gamma ** (q.shape[1] - np.asarray(at)) * float(np.max(np.abs(q)))
    out = {}
    for s, tl in zip(at, tail):
        ep = bias_stats(q[:, s], g_ep[:, s])
        out[str(s)] = {**bias_stats(q[:, s], g[:, s]), "tail": float(tl), "g_min": float(np.min(g[:, s])),
                       **{k: float(np.mean(v[:, s])) for k, v in parts.items()},
                       "g_episode": ep["g"], "bias_episode": ep["bias"], "bias_episode_se": ep["bias_se"]}
    return out


def log_q_blocks(inf: np.ndarray, alpha2: float, width: int) -> list[dict]:
    """log q = (α2 log q) / α2 [n, L] per block of `width` steps: [{"steps": [first, last], "mean", "median", "min"}]."""
    log_q = np.asarray(inf, np.float64) / alpha2
    return [{"steps": [b, min(b + width, log_q.shape[1]) - 1], "mean": float(np.mean(blk)),
             "median": float(np.median(blk)), "min": float(np.min(blk))}
            for b in range(0, log_q.shape[1], width) for blk in [log_q[:, b:b + width]]]


def run_bias(run: Path, episodes: int, horizon: int, at: list[int], seed: int, blocks: int = 0) -> dict:
    model = load(run)
    if getattr(model, "kind", "") == "transfer":
        raise SystemExit(f"{run} is a transfer run; qbias checks a pretraining run's critic")
    gamma, alpha2, alpha3 = float(model.config.gamma), float(model.config.alpha2), alpha3_in_effect(model, run)
    episode_length = int(model.config.episode_length) or int(model.env.episode_length)
    fn = _episodes_fn(model.nets, model.env, int(model.config.z_period), episodes, horizon, bool(alpha2))
    out = {}
    for t, name in enumerate(model.env.task_names):
        q, *terms, live = rollout(model, fn, t, episodes, jax.random.PRNGKey(seed + t), alpha2, alpha3)
        out[name] = bias_table(q, terms, live, gamma, at, episode_length)
        if blocks and alpha2:
            out[name]["log_q_blocks"] = log_q_blocks(terms[1], alpha2, blocks)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--episodes", type=int, default=32, help="episodes per task")
    p.add_argument("--horizon", type=int, default=800, help="steps per episode (past the task's episode length)")
    p.add_argument("--at", default="0,100,200", help="steps t at which Q(s_t, a_t) is compared with G_t")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--blocks", type=int, default=0, help="also log q per block of this many steps (runs with α2 > 0)")
    p.add_argument("--json", help="also write {run: {task: {t: stats}}} to this file")
    args = p.parse_args(argv)
    try:
        at = sorted({int(x) for x in args.at.split(",") if x.strip()})
    except ValueError:
        p.error(f"--at takes comma-separated steps, got {args.at!r}")
    if args.episodes < 2 or args.horizon < 1 or not at or at[0] < 0 or at[-1] >= args.horizon:
        p.error("need --episodes ≥ 2 and every --at step in [0, --horizon)")
    if args.blocks < 0:
        p.error(f"--blocks takes a number of steps ≥ 1 (0: off), got {args.blocks}")
    rows, report = [], {}
    for run in map(Path, args.runs):
        report[str(run)] = res = run_bias(run, args.episodes, args.horizon, at, args.seed, args.blocks)
        for task, by_t in res.items():
            for b in by_t.get("log_q_blocks", []):
                print(f"{run} {task}: log q over steps {b['steps'][0]}–{b['steps'][1]}: mean {b['mean']:.1f}, "
                      f"median {b['median']:.1f}, lowest {b['min']:.1f}", flush=True)
            for t, s in by_t.items():
                if t == "log_q_blocks":
                    continue
                rows.append(f"| {run} | {task} | {t} | {s['q']:.2f} | {s['g']:.2f} | {s['bias']:+.2f} ± {s['bias_se']:.2f} | "
                            f"{100 * s['rel']:+.0f} % | " + " / ".join(f"{s[k]:.2f}" for k in G_PARTS)
                            + f" | {s['g_min']:.2f} | {s['g_episode']:.2f} | {s['bias_episode']:+.2f} ± "
                            f"{s['bias_episode_se']:.2f} | {s['tail']:.2g} |")
                print(rows[-1], flush=True)
        if args.json:  # after every run, so a run cut short keeps the points it finished
            write_json(args.json, report)
    print(f"| run | task | t | Q(s_t, a_t) | G_t (Monte Carlo) | Q − G ± s.e. | (Q − G) / abs(G) | "
          f"G of r / α2 log q / −α3 log π | lowest G | G_L | Q − G_L ± s.e. | tail ≤ |  "
          f"({args.episodes} episodes a task, horizon {args.horizon})")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
