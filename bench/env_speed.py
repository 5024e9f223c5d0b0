"""Env speed of the arm families: the learner-facing env step against raw MJX.

For each family and batch size it times one jitted `lax.scan` of `--steps`
control steps with uniform random actions (compile excluded and reported
separately, `block_until_ready` around the timed call):

  full  `skill_mjx.envs.wrap` + vmap of `<family>-pretrain` (episode limit,
        non-finite guard, auto-reset, observation, reward, metrics)
  env   the same task's own step, vmapped, without the wrappers
  raw   the same scene: `mjx.step` x substeps with random ctrl and nothing else

Rates are env steps/s (one control step of one env); raw is also given in
physics steps/s (= substeps x env steps). The target is full >= 70% of raw.
`--soak-envs M --soak-steps N` also counts non-finite events (the wrapper's
guard) over N random steps at M envs per family.

  python bench/env_speed.py                                 # 1k, 4k, 16k envs
  python bench/env_speed.py --sizes 4 --steps 5 --soak-envs 4 --soak-steps 20 --out /tmp/x.md
  python bench/env_speed.py --families --merge a.json b.json      # one table from earlier runs

The markdown table goes to `--out` (default docs/env-speed.md) and is printed last.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from mujoco import mjx

from skill_mjx import envs

FAMILIES = ("springwall", "lwall", "railpush")


def _compile(fn, args):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def measure_all(jobs):
    """jobs: [(fn, args)]. Compile all concurrently (XLA compiles in parallel threads; the GPU
    machine has 16 cores and compiles dominate this script), then for each: run once to warm up
    and time a second run. Returns [(compile_s, run_s, out)]; compile_s is each program's own
    wall time to compile (overlapping the others')."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        compiled = list(pool.map(lambda j: _compile(*j), jobs))
    results = []
    for (fn, args), (c, compile_s) in zip(jobs, compiled):
        jax.block_until_ready(c(*args))
        t1 = time.perf_counter()
        out = jax.block_until_ready(c(*args))
        results.append((compile_s, time.perf_counter() - t1, out))
    return results


def rollout_fn(step, num_envs: int, action_size: int, steps: int):
    """scan(steps) of `step` under uniform random actions.

    Returns (state, non-finite events, largest |qvel| seen, largest block speed seen).
    """

    def run(state, key):
        def body(carry, _):
            s, k = carry
            k, k_a = jax.random.split(k)
            a = jax.random.uniform(k_a, (num_envs, action_size), minval=-1.0, maxval=1.0)
            s = step(s, a)
            bad = s.metrics["nonfinite"].sum() if "nonfinite" in s.metrics else jnp.zeros(())
            qvel = s.pipeline_state.qvel
            block_speed = jnp.linalg.norm(qvel[:, 9:12], axis=-1).max()
            return (s, k), (bad, jnp.abs(qvel).max(), block_speed)

        (state, _), (bad, vmax, bmax) = jax.lax.scan(body, (state, key), None, length=steps)
        return state, bad.sum(), vmax.max(), bmax.max()

    return run


def raw_fn(model: mjx.Model, num_envs: int, nu: int, substeps: int, steps: int):
    """scan(steps) of substeps x mjx.step under random ctrl: the simulator alone."""
    one = jax.vmap(lambda d: mjx.step(model, d))

    def run(data, key):
        def body(carry, _):
            d, k = carry
            k, k_a = jax.random.split(k)
            d = d.replace(ctrl=jax.random.uniform(k_a, (num_envs, nu), minval=-1.0, maxval=1.0))
            d = jax.lax.fori_loop(0, substeps, lambda _, x: one(x), d)
            return (d, k), None

        (data, _), _ = jax.lax.scan(body, (data, key), None, length=steps)
        return data

    return run


def bench_family(family: str, num_envs: int, steps: int) -> dict:
    env = envs.make(family, "pretrain")
    key = jax.random.PRNGKey(0)
    full = envs.VmapEnv(envs.wrap(env), num_envs)
    bare = envs.VmapEnv(env, num_envs)
    state = jax.jit(full.reset)(key)
    bare_state = jax.jit(bare.reset)(key)
    row = {"family": family, "task": env.name, "envs": num_envs, "steps": steps, "substeps": env.substeps,
           "device": _device()}
    n = num_envs * steps
    raw = raw_fn(env.model, num_envs, env.mj_model.nu, env.substeps, steps)
    t0 = time.perf_counter()
    (c, t, (_, bad, _, _)), (c2, t2, _), (c3, t3, _) = measure_all([
        (rollout_fn(full.step, num_envs, env.action_size, steps), (state, key)),
        (rollout_fn(bare.step, num_envs, env.action_size, steps), (bare_state, key)),
        (raw, (state.pipeline_state, key)),
    ])
    row["wall_s"] = time.perf_counter() - t0
    row.update(full_compile_s=c, full_s=t, full_env_sps=n / t, full_nonfinite=int(bad))
    row.update(env_compile_s=c2, env_s=t2, env_env_sps=n / t2)
    c, t = c3, t3
    row.update(raw_compile_s=c, raw_s=t, raw_env_sps=n / t, raw_physics_sps=n * env.substeps / t)
    row["full_over_raw"] = row["full_env_sps"] / row["raw_env_sps"]
    row["reset_share"] = 1.0 - row["full_env_sps"] / row["env_env_sps"]
    return row


def soak_family(family: str, num_envs: int, steps: int, chunk: int) -> dict:
    env = envs.make(family, "pretrain")
    venv = envs.VmapEnv(envs.wrap(env), num_envs)
    key = jax.random.PRNGKey(1)
    state = jax.jit(venv.reset)(key)
    run = jax.jit(rollout_fn(venv.step, num_envs, env.action_size, min(chunk, steps)))
    bad, done, vmax, bmax, t0 = 0, 0, 0.0, 0.0, time.perf_counter()
    while done < steps:
        key, k = jax.random.split(key)
        state, b, v, bs = run(state, k)
        bad, vmax, bmax = bad + int(b), max(vmax, float(v)), max(bmax, float(bs))
        done += min(chunk, steps)
    return {"family": family, "envs": num_envs, "steps": done, "nonfinite": bad, "max_abs_qvel": vmax,
            "max_block_speed": bmax, "seconds": time.perf_counter() - t0, "device": _device()}


def _device() -> str:
    dev = jax.devices()[0]
    return getattr(dev, "device_kind", "") or dev.platform


def merge(prior: list[dict], new: list[dict], key) -> list[dict]:
    """prior rows, each replaced by the new row of the same key, then new rows of new keys."""
    fresh = {key(r): r for r in new}
    kept = [fresh.pop(key(r), r) for r in prior]
    return kept + [r for r in new if key(r) in fresh]


def table(rows: list[dict], soaks: list[dict], sources: list[str]) -> str:
    lines = [
        "# Arm env speed",
        "",
        "Written by `bench/env_speed.py` from " + ", ".join(f"`{s}`" for s in sources) + " (every number there; "
        "rows of earlier runs come in through `--merge`). The card is named per row. "
        "Random actions, one jitted scan per measurement, compile excluded.",
        "full = wrap + vmap (auto-reset etc.); env = the task's own step, vmapped; raw = mjx.step x substeps only.",
    ]
    if rows:
        lines += [
            "",
            "| family | envs | card | steps | full env steps/s | env (no wrappers) | raw env steps/s "
            "| raw physics steps/s | full / raw | compile full / raw (s) |",
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
    for r in rows:
        lines.append(
            f"| {r['family']} | {r['envs']} | {r.get('device', '?')} | {r['steps']} | {r['full_env_sps']:,.0f} "
            f"| {r['env_env_sps']:,.0f} "
            f"| {r['raw_env_sps']:,.0f} | {r['raw_physics_sps']:,.0f} | {100 * r['full_over_raw']:.0f}% "
            f"| {r['full_compile_s']:.0f} / {r['raw_compile_s']:.0f} |"
        )
    if soaks:
        lines += [
            "",
            "| soak family | envs | card | random steps | non-finite events | max abs qvel "
            "| max block speed (m/s) | seconds |",
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
        ]
        for s in soaks:
            lines.append(
                f"| {s['family']} | {s['envs']} | {s.get('device', '?')} | {s['steps']} | {s['nonfinite']} "
                f"| {s['max_abs_qvel']:.1f} "
                f"| {s['max_block_speed']:.2f} | {s['seconds']:.0f} |"
            )
    return "\n".join(lines) + "\n"


def _key(r: dict):
    """Rows and soaks are both keyed by (family, envs)."""
    return r["family"], r["envs"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--families", nargs="*", default=list(FAMILIES), choices=FAMILIES)
    p.add_argument("--sizes", nargs="*", type=int, default=[1024, 4096, 16384], help="batch sizes (none: soak only)")
    p.add_argument("--steps", type=int, default=200, help="control steps per timed scan")
    p.add_argument("--soak-envs", type=int, default=0, help="envs for the non-finite soak (0: no soak)")
    p.add_argument("--soak-steps", type=int, default=10_000, help="random steps of the soak")
    p.add_argument("--soak-chunk", type=int, default=500, help="steps per compiled soak chunk")
    p.add_argument("--out", type=Path, default=Path("docs/env-speed.md"), help="markdown table")
    p.add_argument("--json", type=Path, default=None, help="also write all numbers as JSON")
    p.add_argument("--merge", type=Path, nargs="*", default=[],
                   help="earlier --json files: their rows stay in the table unless this run re-measures them")
    p.add_argument("--budget-s", type=float, default=0.0, help="start no measurement after this many seconds (0: no limit)")
    args = p.parse_args(argv)

    rows, soaks, skipped = [], [], []
    t_start = time.perf_counter()

    here = f"this run (jax {jax.__version__}, python {platform.python_version()})"
    measures = bool(args.families and (args.sizes or args.soak_envs))
    sources = [str(p) for p in args.merge] + ([str(args.json) if args.json else here] if measures else [])
    if not measures and not args.merge:
        p.error("nothing to measure or merge (give --families with --sizes or --soak-envs, or --merge)")
    prior_rows, prior_soaks = [], []
    for path in args.merge:
        prior = json.loads(path.read_text())
        prior_rows = merge(prior_rows, prior["rows"], _key)
        prior_soaks = merge(prior_soaks, prior["soaks"], _key)

    def write():  # after every measurement: a run cut short keeps what it measured
        text = table(merge(prior_rows, rows, _key), merge(prior_soaks, soaks, _key), sources) + "".join(f"\nnot run (budget): {s}\n" for s in skipped)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(args.out)
        if args.json is not None:
            args.json.write_text(json.dumps({"rows": rows, "soaks": soaks, "skipped": skipped}, indent=1))
        return text

    def over_budget(what: str) -> bool:
        if args.budget_s and time.perf_counter() - t_start > args.budget_s:
            skipped.append(what)
            return True
        return False

    for family in args.families:
        for n in args.sizes:
            if over_budget(f"{family} at {n} envs"):
                continue
            rows.append(bench_family(family, n, args.steps))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
            write()
        if args.soak_envs > 0 and not over_budget(f"soak {family}"):
            soaks.append(soak_family(family, args.soak_envs, args.soak_steps, args.soak_chunk))
            print(json.dumps(soaks[-1]), file=sys.stderr, flush=True)
            write()
    text = write()
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
