"""How often the point mass sits at a slide limit while `make bench` times its training rows.

    python bench/pointmass_limits.py [--envs 1024] [--rr 1] [--chunks 45]

Builds the bench's training program (`bench.bench_config`: pointmass-leftright, the same envs, batch,
updates per iteration and chunk length as a `train` row at that replay ratio), runs `--chunks` chunks
(the bench's warm-up chunk plus ~44 more cover its 5-s window on an H100 at 1,024 envs, RR 1) and
prints, after every chunk, the fraction of envs with a coordinate at a slide limit (|q| >= 0.99 of the
range 1), with both at once (the ablation's "corner"), and with |x| > 0.45. It tells whether the
Newton solve at the arena's edges (the `ablation` rows' corner actions: the env 1.5x dearer than with
random actions, docs/performance.md §3g) can be what the training rows pay beyond the random-action env rate. Runs on the CPU in ~2 min.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from bench import batch_for, bench_config, updates_for
from skill_mjx import envs
from skill_mjx.learner import hparams_from, make_train_step


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=1024)
    p.add_argument("--rr", type=float, default=1.0)
    p.add_argument("--chunks", type=int, default=45)
    args = p.parse_args(argv)
    U = updates_for(args.rr)
    cfg = bench_config("pointmass-leftright", args.envs, batch_for(args.rr, args.envs, U), U, 50)
    learner = make_train_step(cfg, envs.make(cfg.task))
    ts = learner.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg))
    t0 = time.perf_counter()
    for c in range(args.chunks):
        ts, m = learner.step(ts)
        q = ts.env_state.pipeline_state.qpos
        at = jnp.abs(q) >= 0.99
        print(f"chunk {c}: env steps {int(ts.iteration) * cfg.num_envs:,} updates {int(ts.updates):,} "
              f"ready {float(m['learner/ready_frac']):.2f} | at a limit {float(at.any(-1).mean()):.3f} "
              f"in the corner {float(at.all(-1).mean()):.3f} |x| > 0.45 {float((jnp.abs(q[:, 0]) > 0.45).mean()):.3f} "
              f"| {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
