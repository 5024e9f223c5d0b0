#!/usr/bin/env python
"""`make bench`: our training speed against the raw simulator and against Brax SAC.

One command runs every measurement and writes ``<out>/benchmarks.md`` (tables,
card, versions, the command) and ``<out>/benchmarks.json`` (every raw
number); the short table is printed last. Sections:

* train   -- env steps/s of full training (acting, replay insert, sampling,
             updates: `Learner.step`, one compiled chunk) at a stated replay
             ratio RR = updates_per_iter * batch_size * seq_len / num_envs, and
             learner updates/s; compile time (AOT lower + compile of the chunk),
             peak GPU memory.
* raw     -- env steps/s of the same task with uniform random actions at the
             same env count: bare ``env.step`` (the ceiling) and the
             learner-facing wrapped env (episode limit, guard, auto-reset).
* brax    -- Brax SAC (``brax.training.agents.sac.train``) on the same task
             through bench/brax_adapter.py at the same env count, batch
             (B*N transitions) and replay ratio: env steps/s and updates/s of
             its steady epochs, time to its first evaluation.
* learner -- updates/s of our update alone (replay pre-filled, Table 1
             networks) at batch 256 x N=10, and sampled transitions/s at 4096 x 10.
* ablation -- side by side in one process at the first env count: the learning gate
             (the default `lax.cond` vs the branch-free mask) at each RR, and the point-mass
             scene's solver caps vs MuJoCo's defaults (wrapped env; random actions, and
             all-ones actions that hold the mass against both slide limits).
* solve   -- wall time, compile included, until pointmass-4goal reaches eval
             success >= 0.9, ours vs Brax SAC.
* xla     -- (not in the default sections) raw and RR-1 training rates of the point mass at the
             first env count under XLA's GPU command-buffer (CUDA graph) settings, one job
             (process) per setting since XLA_FLAGS is read at start-up: off, XLA's default,
             and the default plus WHILE and CONDITIONAL (loops and branches run on the device,
             with no host read-back of the loop condition each trip). XLA_VARIANTS.
* scaling -- (not in the default sections) weak scaling over the GPUs of one host: training at each
             env count per device and RR on 1, 2, 4, 8, ... devices (`--devices`; default powers of
             two up to all visible), through `train.build_learner`, what `DEVICES=D` runs
             (`skill_mjx.parallel`: one shard of envs, replay and batch per device, gradients
             averaged); env steps/s, updates/s and the efficiency rate(D) / (D * rate(1)).

Every measurement job runs in its own subprocess (a crash, an out-of-memory
or a timeout loses only that job; peak memory is per job) under one overall
time budget (``--budget-s``); jobs that do not fit are listed as skipped.
Results merge into an existing ``benchmarks.json`` of the same card: running
the same command again runs only what is missing (``--fresh`` starts over).

Usage (repo root)::

    python bench/bench.py [--quick] [--sizes 1024,4096,16384] [--families pointmass,railpush]
                          [--sections learner,ablation,train,raw,brax,solve] [--rr 1,32] [--no-brax]
                          [--out DIR] [--budget-s 480] [--measure-s 8] [--fresh]
    python bench/bench.py --sections scaling --sizes 4096 [--devices 1,2,4,8] --no-brax   # multi-GPU host
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))  # runs without `pip install -e .` (GPU machine: PYTHONPATH)
sys.path.insert(0, str(ROOT / "bench"))

FAMILY_TASK = {"pointmass": "pointmass-leftright", "railpush": "railpush-pretrain"}
ARM_FAMILIES = ("railpush", "springwall", "lwall")
SEQ_LEN = 10  # N (Table 1 / Config default)
PEER_UPDATES = 8  # MuJoCo Playground's Brax SAC: 8 updates per step (RR 32 at 128 envs, batch 512)
SOLVE_TASK = "pointmass-4goal"
SOLVE_THRESHOLD = 0.9
TARGETS = {"ratio_rr1_arm": 0.5, "speedup": 50.0, "learner_updates": 5000.0, "learner_transitions": 30e6, "compile_s": 60.0}


# =====================================================================================
# Settings shared by orchestrator and workers
# =====================================================================================
def batch_for(rr: float, envs: int, updates: int, seq_len: int = SEQ_LEN) -> int:
    """Batch (sequences) giving replay ratio `rr` at `envs` envs and `updates` per iteration."""
    return max(1, round(rr * envs / (updates * seq_len)))


def updates_for(rr: float) -> int:
    return 1 if rr < PEER_UPDATES else PEER_UPDATES


def replay_capacity(envs: int) -> int:
    return max(100_000, envs * 64)


def actual_rr(updates: int, batch: int, seq_len: int, envs: int) -> float:
    return updates * batch * seq_len / envs


# =====================================================================================
# Worker side (imports jax)
# =====================================================================================
class Out:
    """Appends one JSON record per measurement to the job's result file (survives a kill)."""

    def __init__(self, path: str | None, job: dict):
        self.path, self.job, self.records = path, job, []

    def emit(self, rec: dict) -> None:
        rec = {"job": self.job["id"], **rec}
        self.records.append(rec)
        if self.path:
            with open(self.path, "a") as f:
                f.write(json.dumps(rec, default=_json_default) + "\n")
        print("RESULT " + json.dumps(rec, default=_json_default), flush=True)


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(o)


def _jax():
    import jax

    return jax


def peak_bytes() -> int | None:
    """The device allocator's peak (``peak_bytes_in_use``); None where not reported (CPU)."""
    jax = _jax()
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:
        return None
    if not stats or "peak_bytes_in_use" not in stats:
        return None
    return int(stats["peak_bytes_in_use"])


def program_bytes(compiled) -> int | None:
    """XLA's own footprint of one compiled program (arguments + outputs + temporaries - aliased)."""
    try:
        ma = compiled.memory_analysis()
        if ma is None:
            return None
        return int(ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes - ma.alias_size_in_bytes)
    except Exception:
        return None


def timed_runs(run, block, measure_s: float, deadline: float, group_s: float = 0.5) -> tuple[int, float, list[float]]:
    """Call `run()` (async dispatch) in groups ending in `block()`, until `measure_s` of
    measured time or the deadline. Returns (calls, seconds, seconds per call of each group)."""
    calls, total, per_call = 0, 0.0, []
    group = 1
    while True:
        t = time.perf_counter()
        for _ in range(group):
            run()
        block()
        dt = time.perf_counter() - t
        calls += group
        total += dt
        per_call.append(dt / group)
        if total >= measure_s or time.perf_counter() + 2 * dt > deadline:
            return calls, total, per_call
        group = max(1, min(4 * group, int(group_s / max(dt / group, 1e-6))))


def device_info() -> dict:
    jax = _jax()
    import importlib.metadata as md

    def ver(name):
        try:
            return md.version(name)
        except Exception:
            return None

    dev = jax.devices()[0]
    try:
        import brax  # noqa: F401

        brax_ok = True
        brax_err = None
    except Exception as e:  # noqa: BLE001
        brax_ok, brax_err = False, f"{type(e).__name__}: {e}"
    from skill_mjx import envs

    envs.import_task_modules()  # SKILL_MJX_TASK_MODULES: tasks of one's own are benchmarked too
    return {
        "kind": "device",
        "device_kind": dev.device_kind,
        "platform": dev.platform,
        "device_count": jax.device_count(),
        "jax": jax.__version__,
        "jaxlib": ver("jaxlib"),
        "flax": ver("flax"),
        "mujoco_mjx": ver("mujoco-mjx"),
        "brax": ver("brax") if brax_ok else None,
        "brax_error": brax_err,
        "tasks": envs.names(),
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
    }


# ------------------------------------------------------------------------------- raw
def _substeps(env) -> int | None:
    return getattr(env, "substeps", None) or getattr(getattr(env, "spec", None), "substeps", None)


def measure_raw(job: dict, out: Out, deadline: float) -> None:
    """Random-action env steps/s at the same env count, three ways, each a scan of
    episode_length (mjx, task) or chunk_iters (wrapped) control steps per call:

    mjx      the simulator alone: ``mjx.step`` x substeps with random ctrl
             (bench/env_speed.py's `raw_fn`, the colleague's arm-speed script);
    task     the task's own ``vmap(env.step)`` (physics + observation + reward),
             from a reset state, whole final state returned (nothing is dead code);
    wrapped  what the learner steps: `wrap` (episode limit, guard, auto-reset) + vmap.
    """
    jax = _jax()

    from skill_mjx import envs

    task, E = job["task"], job["envs"]
    env = envs.make(task)
    L, A = env.episode_length, env.action_size
    C = job["chunk_iters"]
    substeps = _substeps(env)
    rec = {"kind": "raw", "task": task, "envs": E, "episode_length": L, "chunk_iters": C, "substeps": substeps}
    key = jax.random.PRNGKey(0)

    # mjx: the physics alone (env_speed.raw_fn), L control steps per call from the reset Data
    try:
        import env_speed

        data0 = jax.jit(lambda k: jax.vmap(env.reset)(jax.random.split(k, E)).pipeline_state)(key)
        raw = env_speed.raw_fn(env.model, E, env.mj_model.nu, substeps, L)
        t = time.perf_counter()
        raw_c = jax.jit(raw).lower(data0, key).compile()
        rec["mjx_compile_s"] = time.perf_counter() - t
        jax.block_until_ready(raw_c(data0, key))  # warm-up
        box = {}

        def run_mjx():
            box["d"] = raw_c(data0, key)

        calls, secs, _ = timed_runs(run_mjx, lambda: jax.block_until_ready(box["d"].qpos), job["measure_s"] / 3, deadline)
        rec["mjx_env_steps_per_s"] = calls * L * E / secs
        rec["mjx_physics_steps_per_s"] = rec["mjx_env_steps_per_s"] * substeps
        rec["mjx_measured_s"] = secs
        del box, data0
    except Exception as e:  # noqa: BLE001  (env_speed.py is a colleague's script: optional here)
        rec["mjx_error"] = f"{type(e).__name__}: {str(e)[:300]}"

    # bare: L control steps of vmap(env.step) from the reset state (the key is threaded through)
    def bare(s0, k):
        k, k_run = jax.random.split(k)

        def body(s, kk):
            a = jax.random.uniform(kk, (E, A), minval=-1.0, maxval=1.0)
            return jax.vmap(env.step)(s, a), None

        s, _ = jax.lax.scan(body, s0, jax.random.split(k_run, L))
        return s, k

    s0 = jax.jit(lambda k: jax.vmap(env.reset)(jax.random.split(k, E)))(key)
    t = time.perf_counter()
    bare_c = jax.jit(bare).lower(s0, key).compile()
    rec["bare_compile_s"] = time.perf_counter() - t
    holder = {}
    holder["s"], holder["k"] = bare_c(s0, key)  # warm-up
    jax.block_until_ready(holder["s"].obs)

    def run():
        holder["s"], holder["k"] = bare_c(s0, holder["k"])

    calls, secs, _ = timed_runs(run, lambda: jax.block_until_ready(holder["s"].obs), job["measure_s"] / 3, deadline)
    rec["bare_env_steps_per_s"] = calls * L * E / secs
    rec["bare_measured_s"] = secs
    del holder["s"]

    # wrapped: what the learner steps (episode limit, non-finite guard, auto-reset)
    rec.update(wrapped_rate(env, E, L, C, job["measure_s"] / 3, deadline))
    rec["peak_bytes"] = peak_bytes()
    out.emit(rec)


def wrapped_rate(env, E: int, L: int, C: int, measure_s: float, deadline: float, actions: str = "random") -> dict:
    """env steps/s of the learner's env (`wrap` + vmap) in a donated scan of C steps; actions "random"
    (uniform) or "corner" (+1 on every actuator: the point mass pressed into the arena corner, both
    slide limits active, as a trained policy that overshoots does)."""
    jax = _jax()
    from skill_mjx.envs import VmapEnv, wrap

    venv = VmapEnv(wrap(env, L), E)
    A = env.action_size

    def wrapped(s, k):
        k, k_run = jax.random.split(k)

        def body(s, kk):
            a = jax.random.uniform(kk, (E, A), minval=-1.0, maxval=1.0) if actions == "random" else jax.numpy.ones((E, A))
            return venv.step(s, a), None

        s, _ = jax.lax.scan(body, s, jax.random.split(k_run, C))
        return s, k

    key = jax.random.PRNGKey(0)
    s = jax.jit(venv.reset)(key)
    t = time.perf_counter()
    wrapped_c = jax.jit(wrapped, donate_argnums=(0,)).lower(s, key).compile()
    rec = {"wrapped_compile_s": time.perf_counter() - t}
    holder = {}
    holder["s"], holder["k"] = wrapped_c(s, key)
    jax.block_until_ready(holder["s"].obs)

    def run_w():
        holder["s"], holder["k"] = wrapped_c(holder["s"], holder["k"])

    calls, secs, _ = timed_runs(run_w, lambda: jax.block_until_ready(holder["s"].obs), measure_s, deadline)
    rec["wrapped_env_steps_per_s"] = calls * C * E / secs
    rec["wrapped_measured_s"] = secs
    return rec


# ----------------------------------------------------------------------------- train
def bench_config(task: str, E: int, B: int, U: int, C: int, **extra):
    from skill_mjx.config import Config

    return Config(task=task, num_envs=E, batch_size=B, seq_len=SEQ_LEN, updates_per_iter=U, chunk_iters=C,
                  replay_capacity=replay_capacity(E), **extra)


def _count(x) -> int:
    """A step counter of the train state as an int (a data-parallel state holds one per shard, all equal)."""
    return int(_jax().device_get(x).reshape(-1)[0])


def run_learner(cfg, env, out: Out, rec: dict, measure_s: float, deadline: float, gate: str | None = None,
                build=None) -> None:
    """Build, AOT-compile and time `Learner.step` (one chunk) for `cfg` on `env`; fills `rec`.

    gate: None = the learner's default (what a user's run gets); the ablation passes both.
    build: (cfg, env) -> learner instead of `make_train_step` (the scaling section's data-parallel one)."""
    jax = _jax()
    from skill_mjx.learner import DEFAULT_GATE, hparams_from, make_train_step

    t_build = time.perf_counter()
    gate = gate or DEFAULT_GATE
    learner = build(cfg, env) if build else make_train_step(cfg, env, gate=gate)
    rec.setdefault("gate", gate)
    ts = learner.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg))
    jax.block_until_ready(ts)
    rec["init_s"] = time.perf_counter() - t_build
    t = time.perf_counter()
    lowered = learner.step.lower(ts)
    rec["lower_s"] = time.perf_counter() - t
    t = time.perf_counter()
    step = lowered.compile()
    rec["compile_only_s"] = time.perf_counter() - t
    rec["compile_s"] = rec["lower_s"] + rec["compile_only_s"]  # trace + lower + XLA compile of the chunk
    rec["program_bytes"] = program_bytes(step)

    # warm-up: until every iteration of a chunk learns (replay holds >= one window / learning_starts)
    t = time.perf_counter()
    warm = 0
    while True:
        ts, m = step(ts)
        warm += 1
        ready = float(m["learner/ready_frac"])
        if warm == 1:
            rec["first_chunk_s"] = time.perf_counter() - t
        if ready >= 1.0 or warm >= 50 or time.perf_counter() > deadline:
            break
    rec["warmup_chunks"] = warm
    it0, up0 = _count(ts.iteration), _count(ts.updates)
    holder = {"ts": ts}
    del ts

    def run():
        holder["ts"], holder["m"] = step(holder["ts"])

    calls, secs, per_call = timed_runs(run, lambda: jax.block_until_ready(holder["ts"].updates), measure_s, deadline)
    ts, m = holder["ts"], holder["m"]
    iters = _count(ts.iteration) - it0
    updates = _count(ts.updates) - up0
    rec.update(
        chunks_measured=calls, measured_s=secs,
        env_steps_per_s=iters * cfg.num_envs / secs,
        updates_per_s=updates / secs,
        sampled_transitions_per_s=updates * cfg.batch_size * cfg.seq_len / secs,
        ready_frac_last=float(m["learner/ready_frac"]),
        skipped_updates=int(calls * cfg.chunk_iters * cfg.updates_per_iter - updates),
        chunk_s_median=statistics.median(per_call),
        peak_bytes=peak_bytes(),
    )
    out.emit(rec)


def run_point(out: Out, rec: dict, deadline: float, measure) -> None:
    """One measurement point of a job: `measure()` fills and emits `rec`. Past the job's deadline the point
    is recorded as skipped; an error (an out-of-memory, say) is recorded, not raised, so the job's other
    points still run."""
    import gc

    if time.perf_counter() > deadline - 5:
        out.emit({**rec, "skipped": "job deadline"})
        return
    try:
        measure()
    except Exception as e:  # noqa: BLE001
        out.emit({**rec, "error": f"{type(e).__name__}: {str(e)[:400]}"})
    gc.collect()


def measure_train(job: dict, out: Out, deadline: float) -> None:
    from skill_mjx import envs

    task, E = job["task"], job["envs"]
    env = envs.make(task)
    for rr in job["rrs"]:
        U = updates_for(rr)
        B = batch_for(rr, E, U)
        rec = {"kind": "train", "task": task, "envs": E, "rr_target": rr, "batch": B, "seq_len": SEQ_LEN,
               "updates_per_iter": U, "chunk_iters": job["chunk_iters"], "rr": actual_rr(U, B, SEQ_LEN, E)}
        run_point(out, rec, deadline, lambda: run_learner(bench_config(task, E, B, U, job["chunk_iters"]), env, out,
                                                          rec, job["measure_s"], deadline))


def measure_ours(job: dict, out: Out, deadline: float) -> None:
    """raw then train at each RR for one (task, envs), in one process."""
    if "raw" in job["sections"]:
        try:
            measure_raw(job, out, deadline)
        except Exception as e:  # noqa: BLE001
            out.emit({"kind": "raw", "task": job["task"], "envs": job["envs"], "error": f"{type(e).__name__}: {str(e)[:400]}"})
    if "train" in job["sections"]:
        measure_train(job, out, deadline)


# --------------------------------------------------------------------------- scaling over devices
def device_counts(visible: int, wanted: list[int] | None = None) -> list[int]:
    """The device counts the scaling section measures: the wanted ones that are visible, or 1, 2, 4, ...
    up to all visible (and all of them when that is not a power of two)."""
    if wanted:
        return [d for d in wanted if 1 <= d <= visible]
    counts = [1 << i for i in range(visible.bit_length()) if 1 << i <= visible]
    return counts if counts[-1] == visible else counts + [visible]


def measure_scaling(job: dict, out: Out, deadline: float) -> None:
    """Weak scaling: `envs` envs, a batch of B sequences and a replay of `replay_capacity(envs)` rows per
    device, so the run's totals are D times one device's, trained by `train.build_learner` (what
    `DEVICES=D` gets: the plain learner on one device, `skill_mjx.parallel` over D); at each RR, the
    device counts in increasing order. Its updates are D-device updates of the D-times batch."""
    jax = _jax()
    from skill_mjx import envs
    from skill_mjx.train import build_learner

    task, E, C = job["task"], job["envs"], job["chunk_iters"]
    env = envs.make(task)
    visible = jax.device_count()
    counts = device_counts(visible, job.get("devices"))
    for rr in job["rrs"]:
        U = updates_for(rr)
        B = batch_for(rr, E, U)
        for D in counts:
            rec = {"kind": "scaling", "task": task, "envs_per_device": E, "devices": D, "visible_devices": visible,
                   "envs": E * D, "batch": B * D, "seq_len": SEQ_LEN, "updates_per_iter": U, "chunk_iters": C,
                   "rr_target": rr, "rr": actual_rr(U, B, SEQ_LEN, E)}
            run_point(out, rec, deadline, lambda: run_learner(
                bench_config(task, E * D, B * D, U, C, devices=D).replace(replay_capacity=replay_capacity(E) * D),
                env, out, rec, job["measure_s"], deadline,
                build=lambda c, e: build_learner(c, e, devices=jax.devices()[: c.devices])[1]))
    asked = set(job.get("devices") or ())
    if asked - set(counts):
        out.emit({"kind": "scaling", "task": task, "envs_per_device": E, "skipped":
                  f"devices {sorted(asked - set(counts))} asked for, {visible} visible"})


# --------------------------------------------------------------------------- xla flags
# (variant, XLA_FLAGS it adds): XLA's GPU command buffers (CUDA graphs) off, as XLA sets them, and with
# while loops and conditionals inside the graphs (CUDA conditional nodes) too
XLA_VARIANTS = (("command-buffers-off", "--xla_gpu_enable_command_buffer="),
                ("default", ""),
                ("while+conditional", "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"))


class _Tagged:
    """An `Out` whose records become kind "xla" rows of one variant (`of`: what was measured)."""

    def __init__(self, out, job: dict):
        self.out, self.tag = out, {"kind": "xla", "what": "xla_flags", "variant": job["variant"], "xla_flags": job["xla_flags"]}

    def emit(self, rec: dict) -> None:
        self.out.emit({**rec, "of": rec.get("kind"), **self.tag})


def measure_xla(job: dict, out: Out, deadline: float) -> None:
    """Raw env, then training at each RR, of one task and env count, in a process started with the
    job's XLA_FLAGS (`run_job` sets them)."""
    measure_ours(job, _Tagged(out, job), deadline)


# --------------------------------------------------------------------------- ablation
def measure_ablation(job: dict, out: Out, deadline: float) -> None:
    """Side by side in one process, on one task and env count, the choices made for speed:
    * gate: warm-up skipped with `lax.cond` vs the branch-free mask (learner.make_train_step);
    * solver: the point-mass scene's solver caps (iterations 4, ls_iterations 6) vs MuJoCo's
      defaults (100, 50), on the learner's env (wrapped), with random actions and with the mass
      held in the arena corner (both slide limits active)."""
    jax = _jax()
    import copy

    from skill_mjx import envs

    task, E = job["task"], job["envs"]
    env = envs.make(task)
    base = {"kind": "ablation", "task": task, "envs": E}
    if hasattr(env, "mj_model"):
        from skill_mjx.envs.scene import mjx

        for variant, actions in (("mujoco-default", "random"), ("scene", "random"),
                                 ("mujoco-default/corner", "corner"), ("scene/corner", "corner")):
            rec = {**base, "what": "solver", "variant": variant, "actions": actions}
            if time.perf_counter() > deadline - 5:
                out.emit({**rec, "skipped": "job deadline"})
                continue
            e = copy.copy(envs.make(task))  # envs.make and load_model cache: never mutate the shared ones
            if variant.startswith("mujoco-default"):
                m = copy.copy(e.mj_model)
                m.opt.iterations, m.opt.ls_iterations = 100, 50
                e.mj_model, e.model = m, mjx.put_model(m)
            rec.update(iterations=int(e.mj_model.opt.iterations), ls_iterations=int(e.mj_model.opt.ls_iterations))
            try:
                rec.update(wrapped_rate(e, E, e.episode_length, job["chunk_iters"], job["measure_s"] / 2, deadline, actions))
            except Exception as ex:  # noqa: BLE001
                rec["error"] = f"{type(ex).__name__}: {str(ex)[:300]}"
            out.emit(rec)
    for rr in job["rrs"]:
        U = updates_for(rr)
        B = batch_for(rr, E, U)
        for gate in ("cond", "mask"):
            rec = {**base, "what": "gate", "variant": gate, "rr_target": rr, "batch": B, "seq_len": SEQ_LEN,
                   "updates_per_iter": U, "chunk_iters": job["chunk_iters"], "rr": actual_rr(U, B, SEQ_LEN, E)}
            run_point(out, rec, deadline, lambda: run_learner(bench_config(task, E, B, U, job["chunk_iters"]), env, out,
                                                              rec, job["measure_s"], deadline, gate=gate))


# --------------------------------------------------------------------------- learner
def null_env(obs_size: int = 34, action_size: int = 9, num_tasks: int = 2, episode_length: int = 200):
    """An env whose step costs ~nothing (arm-sized spaces), so the learner chunk is all updates."""
    jax = _jax()
    import jax.numpy as jnp
    from flax import struct

    from skill_mjx.envs.base import State

    @struct.dataclass
    class NullData:
        qpos: jax.Array
        qvel: jax.Array

    class NullEnv:
        name = "null"
        task_names = tuple(f"t{i}" for i in range(num_tasks))

        def __init__(self):
            self.obs_size, self.action_size, self.num_tasks, self.episode_length = obs_size, action_size, num_tasks, episode_length

        def reset(self, key, task=None):
            k1, k2 = jax.random.split(key)
            task = jax.random.randint(k1, (), 0, num_tasks) if task is None else task
            zero = jnp.zeros((), jnp.float32)
            return State(NullData(jnp.zeros(2), jnp.zeros(2)), jax.random.normal(k2, (obs_size,)), zero, zero,
                         {"success": zero}, {"task": jnp.asarray(task, jnp.int32)})

        def step(self, state, action):
            obs = 0.95 * state.obs + 0.05 * jnp.resize(action, (obs_size,))
            r = (obs[0] > 0).astype(jnp.float32)
            return state.replace(obs=obs, reward=r, metrics={"success": r})

    return NullEnv()


def measure_learner(job: dict, out: Out, deadline: float) -> None:
    """Our update alone: a 16-env null env (free steps) and `updates_per_iter` updates per
    iteration, replay pre-filled by warm-up chunks before timing."""
    env = null_env()
    # (compute_dtype, fold_bias[, q_critics])
    variants = [(*v, 1)[:3] for v in map(tuple, job.get("variants", [("float32", False)]))]
    for B, (dtype, fold, critics) in [(B, v) for B in job["batches"] for v in variants]:
        rec = {"kind": "learner", "batch": B, "seq_len": SEQ_LEN, "envs": 16, "updates_per_iter": job["updates_per_iter"],
               "chunk_iters": job["chunk_iters"], "obs_size": env.obs_size, "action_size": env.action_size,
               "compute_dtype": dtype, "fold_bias": fold, **({"q_critics": critics} if critics > 1 else {})}
        run_point(out, rec, deadline, lambda: run_learner(
            bench_config("null", 16, B, job["updates_per_iter"], job["chunk_iters"], learning_starts=0,
                         compute_dtype=dtype, fold_bias=fold, q_critics=critics),
            env, out, rec, job["measure_s"], deadline))


# ------------------------------------------------------------------------------ brax
def brax_train_kwargs(task_env, E: int, B: int, U: int, seed: int = 0, **over) -> dict:
    import functools

    import flax.linen as nn
    from brax.training.agents.sac import networks as sac_networks

    kw = dict(
        num_envs=E,
        batch_size=B * SEQ_LEN,  # transitions per update = ours (B sequences x N steps)
        grad_updates_per_step=U,  # updates per env step of all envs = ours: same RR
        episode_length=task_env.episode_length,
        learning_rate=1e-4,
        discounting=0.99,
        tau=0.005,
        normalize_observations=True,
        reward_scaling=1.0,
        max_replay_size=replay_capacity(E),
        min_replay_size=E * (SEQ_LEN + 1 + 5),  # as ours: learning starts once a window per env is in
        num_eval_envs=128,
        deterministic_eval=True,
        max_devices_per_host=1,
        seed=seed,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=(200, 200), activation=nn.elu),
    )
    kw.update(over)
    return kw


class _StopBrax(Exception):
    pass


def run_brax(task_env, kw: dict, steps_per_epoch: int, max_epochs: int, on_eval) -> dict:
    """Run `sac.train` with epochs of `steps_per_epoch` training steps (an evaluation after each).
    `on_eval(evals)` sees the evaluations so far (time since the call, env step, metrics) and
    returns True to stop: raised through Brax as an exception from its progress callback."""
    import brax_adapter
    from brax.training.agents.sac import train as sac

    env = brax_adapter.SkillTaskEnv(task_env)
    E = kw["num_envs"]
    prefill = -(-kw["min_replay_size"] // E) * E
    num_evals = max_epochs + 1
    num_timesteps = prefill + max_epochs * steps_per_epoch * E
    log = {"evals": []}
    t0 = time.perf_counter()

    def progress(step, metrics):
        t = time.perf_counter() - t0
        rec = {"t": t, "step": int(step)}
        for k in ("training/sps", "eval/episode_last_success", "eval/episode_reward", "eval/epoch_eval_time", "training/walltime"):
            if k in metrics:
                rec[k] = float(metrics[k])
        log["evals"].append(rec)
        if on_eval(log["evals"]):
            raise _StopBrax

    try:
        sac.train(environment=env, num_timesteps=num_timesteps, num_evals=num_evals, progress_fn=progress, **kw)
        log["finished"] = True
    except _StopBrax:
        log["finished"] = False
    log["wall_s"] = time.perf_counter() - t0
    log["steps_per_epoch"] = steps_per_epoch
    log["prefill_env_steps"] = prefill
    return log


def measure_brax(job: dict, out: Out, deadline: float) -> None:
    from skill_mjx import envs

    task, E = job["task"], job["envs"]
    task_env = envs.make(task)
    for rr in job["rrs"]:
        U = updates_for(rr)
        B = batch_for(rr, E, U)
        rec = {"kind": "brax", "task": task, "envs": E, "rr_target": rr, "batch_transitions": B * SEQ_LEN,
               "grad_updates_per_step": U, "rr": actual_rr(U, B, SEQ_LEN, E)}
        # Epoch length from a prior speed (ours / 10 if known): several epochs fit in measure_s.
        prior = job.get("prior_sps", {}).get(str(rr)) or job["default_prior_sps"]
        epoch_s = max(job["measure_s"] / 4, 0.25)
        n = max(1, int(epoch_s * prior / E))
        rec["steps_per_epoch"] = n
        measure_s = job["measure_s"]

        def on_eval(evals):
            trained = [e for e in evals if e["step"] > 0]
            steady = trained[1:]  # the first trained epoch includes the compile of Brax's training epoch
            steady_s = sum(n * E / e["training/sps"] for e in steady if e.get("training/sps"))
            # stop before the deadline: the next epoch + eval takes about as long as the last steady one
            # (after the first trained epoch, which includes compiles: the prior speed + that eval's time)
            if len(evals) >= 3 and steady:
                nxt = evals[-1]["t"] - evals[-2]["t"]
            else:
                nxt = n * E / prior + evals[-1].get("eval/epoch_eval_time", 0.0)
            return (len(steady) >= 2 and steady_s >= measure_s) or time.perf_counter() + 1.5 * nxt + 5 > deadline

        try:
            kw = brax_train_kwargs(task_env, E, B, U, num_eval_envs=16)  # evals only pace the epochs here: keep them cheap
            log = run_brax(task_env, kw, n, max_epochs=1000, on_eval=on_eval)
        except Exception as e:  # noqa: BLE001
            out.emit({**rec, "error": f"{type(e).__name__}: {str(e)[:400]}", "peak_bytes": peak_bytes()})
            continue
        evals = log["evals"]
        trained = [e for e in evals if e["step"] > 0]
        steady = [e["training/sps"] for e in trained[1:] if e.get("training/sps")]
        rec.update(
            t_first_eval_s=evals[0]["t"] if evals else None,  # step-0 eval: env init + eval compile
            t_first_trained_eval_s=trained[0]["t"] if trained else None,  # + prefill + training-epoch compile + one epoch
            first_epoch_sps=trained[0].get("training/sps") if trained else None,
            epochs_measured=len(steady),
            epoch_sps=steady,
            wall_s=log["wall_s"],
            peak_bytes=peak_bytes(),
            settings={k: (v if isinstance(v, (int, float, bool, str)) else str(v)) for k, v in kw.items() if k != "network_factory"},
            networks="policy 200-200 + 2 x Q 200-200, ELU (make_sac_networks)",
        )
        if steady:
            sps = statistics.median(steady)
            rec["env_steps_per_s"] = sps
            rec["updates_per_s"] = sps * U / E
            rec["sampled_transitions_per_s"] = rec["updates_per_s"] * B * SEQ_LEN
            if trained and trained[0].get("training/sps"):
                # compile of the training epoch ≈ first epoch's time minus a steady epoch's time
                rec["train_compile_est_s"] = n * E / trained[0]["training/sps"] - n * E / sps
        else:
            rec["error"] = "fewer than 2 trained epochs before the deadline"
        out.emit(rec)


# ----------------------------------------------------------------------------- solve
def solve_settings(quick: bool) -> dict:
    """Time-to-solve settings: experiments/pointmass-4goal.yaml scaled to GPU env counts,
    keeping its replay ratio (RR 20) and eval protocol; the same for Brax where it applies."""
    if quick:
        return {"envs": 16, "batch": 32, "updates_per_iter": 1, "chunk_iters": 125, "time_cap_s": 240, "max_env_steps": 400_000}
    return {"envs": 1024, "batch": 256, "updates_per_iter": 8, "chunk_iters": 25, "time_cap_s": 180, "max_env_steps": 50_000_000}


def measure_solve_ours(job: dict, out: Out, deadline: float) -> None:
    jax = _jax()
    import numpy as np

    from skill_mjx import config as config_mod
    from skill_mjx import envs
    from skill_mjx.evaluation import make_evaluator
    from skill_mjx.learner import hparams_from, make_train_step

    s = job["solve"]
    cfg = config_mod.load(
        ROOT / "experiments" / f"{SOLVE_TASK}.yaml",
        [f"num_envs={s['envs']}", f"batch_size={s['batch']}", f"updates_per_iter={s['updates_per_iter']}",
         f"chunk_iters={s['chunk_iters']}", f"replay_capacity={replay_capacity(s['envs'])}"],
    )
    rec = {"kind": "solve", "method": "ours", "task": SOLVE_TASK, "envs": cfg.num_envs, "batch": cfg.batch_size,
           "seq_len": cfg.seq_len, "updates_per_iter": cfg.updates_per_iter, "chunk_iters": cfg.chunk_iters,
           "rr": actual_rr(cfg.updates_per_iter, cfg.batch_size, cfg.seq_len, cfg.num_envs), "threshold": SOLVE_THRESHOLD,
           "eval": f"{cfg.eval_samples} z samples x {cfg.eval_episodes} episodes, mean action, success at the last step",
           "config": {k: v for k, v in cfg.to_dict().items() if k in ("lr_policy", "lr_q", "lr_inference", "tau", "alpha1", "alpha2", "alpha3", "embedding", "learning_starts", "replay_capacity")}}
    cap = min(deadline - 5, time.perf_counter() + s["time_cap_s"])
    t0 = time.perf_counter()
    env = envs.make(SOLVE_TASK)
    learner = make_train_step(cfg, env)
    L = cfg.episode_length or env.episode_length
    evaluate = jax.jit(make_evaluator(learner.nets, env, L, cfg.eval_episodes, cfg.eval_samples))
    ts = learner.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg))
    eval_key = jax.random.PRNGKey(10_000 + cfg.seed)
    history, solved, steps = [], False, 0
    while True:
        ts, m = learner.step(ts)
        steps += learner.env_steps_per_chunk
        if not history:
            jax.block_until_ready(ts.updates)
            rec["first_chunk_s"] = time.perf_counter() - t0  # build + compile + first chunk
        ev = jax.device_get(evaluate(ts.params, ts.norm, eval_key))
        succ = float(np.mean(ev["success"]))
        t = time.perf_counter() - t0
        history.append([round(t, 3), steps, succ])
        if succ >= SOLVE_THRESHOLD:
            solved = True
            break
        if time.perf_counter() > cap or steps >= s["max_env_steps"]:
            break
    rec.update(solved=solved, wall_s=history[-1][0], env_steps=steps, updates=int(ts.updates), final_success=history[-1][2],
               best_success=max(h[2] for h in history), history=history, peak_bytes=peak_bytes())
    out.emit(rec)


def measure_solve_brax(job: dict, out: Out, deadline: float) -> None:
    from skill_mjx import config as config_mod
    from skill_mjx import envs

    s = job["solve"]
    y = config_mod.load(ROOT / "experiments" / f"{SOLVE_TASK}.yaml")
    task_env = envs.make(SOLVE_TASK)
    E, B, U = s["envs"], s["batch"], s["updates_per_iter"]
    kw = brax_train_kwargs(task_env, E, B, U, learning_rate=y.lr_policy, tau=y.tau,
                           min_replay_size=max(y.learning_starts, E * (SEQ_LEN + 1 + 5)))
    rec = {"kind": "solve", "method": "brax", "task": SOLVE_TASK, "envs": E, "batch_transitions": B * SEQ_LEN,
           "grad_updates_per_step": U, "rr": actual_rr(U, B, SEQ_LEN, E), "threshold": SOLVE_THRESHOLD,
           "eval": "128 envs, deterministic policy, eval/episode_last_success (our success: success at the last step)",
           "settings": {k: (v if isinstance(v, (int, float, bool, str)) else str(v)) for k, v in kw.items() if k != "network_factory"}}
    cap_t = min(deadline - 5, time.perf_counter() + s["time_cap_s"]) - time.perf_counter()
    max_epochs = max(1, s["max_env_steps"] // (s["chunk_iters"] * E))
    state = {"solved": False}

    def on_eval(evals):
        r = evals[-1]
        if r["step"] > 0 and r.get("eval/episode_last_success", 0.0) >= SOLVE_THRESHOLD:
            state["solved"] = True
            return True
        return r["t"] > cap_t

    try:
        log = run_brax(task_env, kw, s["chunk_iters"], max_epochs, on_eval)  # an eval every chunk_iters steps, as ours
    except Exception as e:  # noqa: BLE001
        out.emit({**rec, "error": f"{type(e).__name__}: {str(e)[:400]}"})
        return
    ev = log["evals"]
    hist = [[round(e["t"], 3), e["step"], e.get("eval/episode_last_success")] for e in ev]
    trained = [h for h in hist if h[1] > 0]
    rec.update(solved=state["solved"], wall_s=hist[-1][0] if hist else log["wall_s"], env_steps=hist[-1][1] if hist else 0,
               final_success=hist[-1][2] if hist else None,
               best_success=max((h[2] or 0.0) for h in trained) if trained else None,
               t_first_eval_s=hist[0][0] if hist else None, history=hist, peak_bytes=peak_bytes())
    out.emit(rec)


WORKERS = {
    "device": lambda job, out, deadline: out.emit(device_info()),
    "ours": measure_ours,
    "brax": measure_brax,
    "learner": measure_learner,
    "ablation": measure_ablation,
    "xla": measure_xla,
    "scaling": measure_scaling,
    "solve-ours": measure_solve_ours,
    "solve-brax": measure_solve_brax,
}


def worker_main(job: dict, result_file: str | None) -> int:
    out = Out(result_file, job)
    deadline = time.perf_counter() + job["timeout_s"] - 3
    if job["type"] in ("brax", "solve-brax"):
        import brax_adapter  # noqa: F401  (installs the device_put_replicated shim before Brax loads)
    try:
        WORKERS[job["type"]](job, out, deadline)
    except Exception as e:  # noqa: BLE001
        traceback.print_exc()
        out.emit({"kind": "job-error", "error": f"{type(e).__name__}: {str(e)[:400]}"})
        return 1
    return 0


# =====================================================================================
# Orchestrator (never initialises a jax backend itself: the GPU belongs to one worker at a time)
# =====================================================================================
def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny sizes for a CPU smoke run")
    p.add_argument("--sizes", help="env counts, e.g. 1024,4096,16384 (quick: 8,16)")
    p.add_argument("--families", default="pointmass,railpush")
    p.add_argument("--sections", default="learner,ablation,train,raw,brax,solve",
                   help="what to measure (default: all but xla, the XLA command-buffer settings, and scaling, over several GPUs)")
    p.add_argument("--rr", default="1,32", help="replay ratios of our training runs")
    p.add_argument("--devices", help="scaling section: device counts, e.g. 1,2,4,8 (default: 1, 2, 4, ... up to all visible)")
    p.add_argument("--brax-rr", default="32", help="replay ratios of the Brax runs (peer comparison: 32)")
    p.add_argument("--no-brax", action="store_true")
    p.add_argument("--out", help="output folder (default docs/; quick: /tmp/skill_mjx_bench_quick)")
    p.add_argument("--budget-s", type=float, help="total wall-clock budget (default 480; quick 3600)")
    p.add_argument("--measure-s", type=float, help="timed seconds per measurement after warm-up (default 5; quick 1.5)")
    p.add_argument("--chunk-iters", type=int, help="iterations per compiled chunk (default 50; quick 20)")
    p.add_argument("--fresh", action="store_true", help="ignore results already in <out>/benchmarks.json")
    p.add_argument("--inline", action="store_true", help="run jobs in this process (debugging; no isolation)")
    p.add_argument("--render", metavar="JSON", help="only rewrite the markdown next to an existing benchmarks JSON")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--result-file", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def plan(args, existing_done: set[str], tasks_known: list[str] | None) -> tuple[list[dict], list[dict]]:
    """Jobs in priority order, and notes for what is skipped before running."""
    quick = args.quick
    sizes = [int(x) for x in (args.sizes or ("8,16" if quick else "1024,4096,16384")).split(",") if x]
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    rrs = [float(x) for x in args.rr.split(",") if x]
    rrs = [int(r) if r == int(r) else r for r in rrs]
    brax_rrs = [int(float(x)) if float(x) == int(float(x)) else float(x) for x in args.brax_rr.split(",") if x]
    measure_s = args.measure_s or (1.5 if quick else 5.0)
    C = args.chunk_iters or (20 if quick else 50)
    use_brax = not args.no_brax
    jobs, notes = [], []

    def add(job):
        if job["id"] in existing_done:
            print(f"have  {job['id']}: already in benchmarks.json (--fresh reruns it)", flush=True)
        else:
            jobs.append(job)

    if "ablation" in sections and "pointmass" not in families:
        notes.append({"job": "ablation", "note": "not run: it is the point mass's, and --families leaves the point mass out"})
    elif "ablation" in sections:
        add({"id": f"ablation:{FAMILY_TASK['pointmass']}:{sizes[0]}", "type": "ablation", "task": FAMILY_TASK["pointmass"],
             "envs": sizes[0], "rrs": rrs, "chunk_iters": C, "measure_s": measure_s, "est_s": 60 if quick else 240})
    if "learner" in sections:
        add({"id": "learner", "type": "learner", "batches": [16, 64] if quick else [256, 4096], "updates_per_iter": 5 if quick else 50,
             # (Config.compute_dtype, Config.fold_bias[, Config.q_critics]) side by side: full vs mixed precision,
             # bias folded into the matmul, two critics (clipped double-Q)
             "variants": [("float32", False), ("float32", True), ("bfloat16", False), ("float32", False, 2)],
             "chunk_iters": 4 if quick else 10, "measure_s": measure_s, "est_s": 120 if quick else 360})  # H100: 4 rows > 128 s

    def family_jobs(fam):
        task = FAMILY_TASK.get(fam, fam)
        if tasks_known is not None and task not in tasks_known:
            notes.append({"job": f"family {fam}", "note": f"task {task!r} is not registered: skipped"})
            return
        arm = fam in ARM_FAMILIES
        for E in (sizes[:1] if quick and arm and not args.sizes else sizes):  # quick: MJX arm compiles take minutes on CPU
            sec = sorted(sections & {"train", "raw"})
            if sec:
                rr_id = f":rr={','.join(map(str, rrs))}" if "train" in sec else ""
                add({"id": f"ours:{task}:{E}:{'+'.join(sec)}{rr_id}", "type": "ours", "task": task, "envs": E,
                     "sections": sec, "rrs": rrs if "train" in sec else [], "chunk_iters": C, "measure_s": measure_s,
                     "est_s": (120 if arm else 40) * (1 + len(rrs)) if not quick else (150 if arm else 40)})
            if "brax" in sections and use_brax:
                add({"id": f"brax:{task}:{E}:rr={','.join(map(str, brax_rrs))}", "type": "brax", "task": task, "envs": E,
                     "rrs": brax_rrs, "measure_s": measure_s, "default_prior_sps": (2_000 if arm else 20_000) if not quick else 500,
                     "est_s": (180 if arm else 90) if not quick else 120})

    for fam in families[:1]:
        family_jobs(fam)
    if "solve" in sections:
        s = solve_settings(quick)
        add({"id": "solve-ours", "type": "solve-ours", "solve": s, "est_s": s["time_cap_s"]})
        if use_brax:
            add({"id": "solve-brax", "type": "solve-brax", "solve": s, "est_s": s["time_cap_s"]})
    for fam in families[1:]:
        family_jobs(fam)
    if "scaling" in sections:
        wanted = [int(x) for x in args.devices.split(",") if x] if args.devices else None
        for fam in families:
            task = FAMILY_TASK.get(fam, fam)
            if tasks_known is not None and task not in tasks_known:
                notes.append({"job": f"scaling {fam}", "note": f"task {task!r} is not registered: skipped"})
                continue
            for E in sizes:
                add({"id": f"scaling:{task}:{E}:rr={','.join(map(str, rrs))}" + (f":d={args.devices}" if wanted else ""),
                     "type": "scaling", "task": task, "envs": E, "rrs": rrs, "devices": wanted, "chunk_iters": C,
                     "measure_s": measure_s,
                     "est_s": (120 if fam in ARM_FAMILIES else 40) * len(rrs) * (len(wanted) if wanted else 4)})
    if "xla" in sections:
        if args.inline:
            notes.append({"job": "xla", "note": "not run: --inline (XLA_FLAGS take effect only in a fresh process)"})
        for variant, flags in XLA_VARIANTS if not args.inline else ():
            add({"id": f"xla:{FAMILY_TASK['pointmass']}:{sizes[0]}:{variant}", "type": "xla", "task": FAMILY_TASK["pointmass"],
                 "envs": sizes[0], "variant": variant, "xla_flags": flags, "sections": ["raw", "train"], "rrs": [1],
                 "chunk_iters": C, "measure_s": measure_s, "est_s": 40 if quick else 90})
    return jobs, notes


def run_job(job: dict, timeout_s: float, log_path: Path, inline: bool) -> list[dict]:
    job = dict(job, timeout_s=timeout_s)
    fd, res_path = tempfile.mkstemp(prefix="bench-", suffix=".jsonl")
    os.close(fd)
    t0 = time.perf_counter()
    status = "ok"
    log_start = log_path.stat().st_size if log_path.exists() else 0
    if inline:
        rc = worker_main(job, res_path)
        status = "ok" if rc == 0 else f"exit {rc}"
    else:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(job), "--result-file", res_path]
        with open(log_path, "a") as log:
            log.write(f"\n===== {job['id']} (timeout {timeout_s:.0f} s) =====\n")
            log.flush()
            env = dict(os.environ)
            env.pop("JAX_COMPILATION_CACHE_DIR", None)  # compile times are measured: no persistent cache
            if job.get("xla_flags"):  # after the caller's own flags: a later flag wins
                env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {job['xla_flags']}".strip()
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT), env=env)
            try:
                rc = proc.wait(timeout=timeout_s)
                status = "ok" if rc == 0 else f"exit {rc}"
            except subprocess.TimeoutExpired:
                proc.kill()  # our own child, by its handle
                proc.wait()
                status = f"timeout after {timeout_s:.0f} s"
    records = [json.loads(line) for line in Path(res_path).read_text().splitlines() if line.strip()]
    os.unlink(res_path)
    elapsed = time.perf_counter() - t0
    for r in records:
        r.setdefault("job", job["id"])
    if status != "ok":
        tail = ""
        if not inline and log_path.exists():
            with open(log_path, errors="replace") as f:
                f.seek(log_start)
                lines = [ln for ln in f.read().splitlines() if ln.strip() and not ln.startswith(("RESULT ", "====="))]
            tail = " | ".join(lines[-6:])[-600:]
        records.append({"kind": "job-status", "job": job["id"], "error": status, "log_tail": tail})
    for r in records:
        r["job_wall_s"] = elapsed
    return records


def code_version() -> str:
    """A hash of what the numbers depend on (the package, the scenes, the bench): results of
    other code are not merged, so a resumed run never mixes two versions in one table."""
    import hashlib

    h = hashlib.sha256()
    files = sorted([*(ROOT / "src" / "skill_mjx").rglob("*.py"), *(ROOT / "envs_xml").glob("*.xml"),
                    *(ROOT / "bench").glob("*.py")])
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def _variant(r: dict) -> str:
    """A learner record's network variant: its hidden layers' dtype, and whether biases are folded."""
    return (r.get("compute_dtype", "float32") + (", bias folded" if r.get("fold_bias") else "")
            + (f", {r['q_critics']} critics" if r.get("q_critics", 1) > 1 else ""))


def record_key(r: dict) -> str:
    if r.get("kind") in ("job-status", "job-error", "device"):
        return f"{r.get('kind')}|{r.get('job')}"
    parts = [r.get("kind"), r.get("method"), r.get("task"), r.get("envs"), r.get("rr_target"), r.get("batch"),
             r.get("what"), r.get("variant")]
    if r.get("compute_dtype", "float32") != "float32":  # keys of float32 records as before (merges keep working)
        parts.append(r["compute_dtype"])
    if r.get("fold_bias"):
        parts.append("fold_bias")
    if r.get("q_critics", 1) > 1:
        parts.append(f"critics{r['q_critics']}")
    if r.get("kind") == "scaling":
        parts += [f"d{r.get('devices')}", f"per{r.get('envs_per_device')}"]
    return "|".join("" if p is None else str(p) for p in parts)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if args.worker:
        return worker_main(json.loads(args.worker), args.result_file)
    if args.render:
        src = Path(args.render)
        (src.parent / src.name.replace(".json", ".md")).write_text(render_markdown(json.loads(src.read_text())))
        return 0

    t_start = time.perf_counter()
    budget = args.budget_s or (3600.0 if args.quick else 480.0)
    out_dir = Path(args.out or ("/tmp/skill_mjx_bench_quick" if args.quick else ROOT / "docs"))
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = Path(tempfile.gettempdir()) / f"skill_mjx_bench_{os.getpid()}.log"
    command = "python bench/bench.py" + ("" if not argv else " " + shlex.join(argv))
    remaining = lambda: budget - (time.perf_counter() - t_start)  # noqa: E731

    # 1. the device, versions and registered tasks (a short worker: this process keeps off the GPU)
    dev_recs = run_job({"id": "device", "type": "device"}, min(120.0, budget), log_path, args.inline)
    dev = next((r for r in dev_recs if r.get("kind") == "device"), None)
    if dev is None:
        print("could not start a worker:", dev_recs, file=sys.stderr)
        if log_path.exists():
            print(log_path.read_text()[-3000:], file=sys.stderr)
        return 1
    print(f"device: {dev['device_kind']} ({dev['platform']}), jax {dev['jax']}, brax {dev['brax'] or 'not installed'}", flush=True)

    # 2. previous results of this card (merge), then the plan. Besides <out>, full runs mirror their
    #    results to runs/bench/ (git-ignored, so it survives between calls on a warm device machine).
    json_path = out_dir / "benchmarks.json"
    code = code_version()
    mirror = None if args.quick else ROOT / "runs" / "bench" / "benchmarks.json"
    prev = None
    for cand in ([json_path] + ([mirror] if mirror else [])) if not args.fresh else []:
        try:
            data = json.loads(cand.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if data.get("device", {}).get("device_kind") != dev["device_kind"] or data.get("quick") != args.quick:
            print(f"note: {cand} holds results of another card or mode: not merged", flush=True)
            continue
        if data.get("code") != code:
            print(f"note: {cand} holds results of another code version ({data.get('code')}, now {code}): not merged", flush=True)
            continue
        if prev is None or data.get("updated", "") > prev.get("updated", ""):
            prev = data
    records = {record_key(r): r for r in (prev or {}).get("records", [])}
    done_jobs = {r["job"] for r in records.values() if "job" in r} - {
        r["job"] for r in records.values() if r.get("error") or r.get("skipped")}
    use_brax = not args.no_brax
    if use_brax and not dev["brax"]:
        use_brax = False
        brax_note = f"not installed ({dev['brax_error']})"
    else:
        brax_note = None if use_brax else "disabled (--no-brax)"
    args.no_brax = not use_brax
    jobs, notes = plan(args, done_jobs, dev["tasks"])
    commands = list((prev or {}).get("commands", [])) + ([command] if jobs else [])
    meta = {"device": dev, "code": code, "quick": args.quick, "brax_note": brax_note, "commands": commands}

    def save():
        data = dict(meta, updated=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                    notes=notes, records=list(records.values()))
        tmp = json_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(data, indent=1, default=_json_default))
        os.replace(tmp, json_path)
        md = render_markdown(data)
        tmp = (out_dir / "benchmarks.md.tmp")
        tmp.write_text(md)
        os.replace(tmp, out_dir / "benchmarks.md")
        if mirror is not None:
            try:
                mirror.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(json_path, mirror)
            except OSError:
                pass
        env_out = os.environ.get("OUT")
        if env_out and Path(env_out).resolve() != out_dir.resolve():
            try:
                Path(env_out).mkdir(parents=True, exist_ok=True)
                shutil.copy(json_path, Path(env_out) / "benchmarks.json")
                shutil.copy(out_dir / "benchmarks.md", Path(env_out) / "benchmarks.md")
                if log_path.exists():
                    shutil.copy(log_path, Path(env_out) / "bench.log")
            except OSError:
                pass
        return data

    # 3. run the jobs in priority order under the budget; results saved after each job
    train_sps = {(r["task"], r["envs"], r["rr_target"]): r["env_steps_per_s"]
                 for r in records.values() if r.get("kind") == "train" and r.get("env_steps_per_s")}
    for job in jobs:
        rem = remaining() - 5
        if rem < min(job["est_s"], 30):
            notes.append({"job": job["id"], "note": f"not run: {rem:.0f} s of budget left (estimate {job['est_s']} s)"})
            print(f"skip  {job['id']}: budget", flush=True)
            continue
        if job["type"] == "brax":  # size Brax's epochs from our measured speed at the same settings
            job["prior_sps"] = {str(rr): train_sps[(job["task"], job["envs"], rr)] / 10
                                for rr in job["rrs"] if (job["task"], job["envs"], rr) in train_sps}
        print(f"run   {job['id']} (≤ {rem:.0f} s)", flush=True)
        t = time.perf_counter()
        recs = run_job(job, rem, log_path, args.inline)
        for r in recs:
            if r.get("kind") == "train" and r.get("env_steps_per_s"):
                train_sps[(r["task"], r["envs"], r["rr_target"])] = r["env_steps_per_s"]
            records[record_key(r)] = r
        # a job that now ran cleanly clears its old failure records
        if not any(r.get("kind") in ("job-status", "job-error") for r in recs):
            for k in (f"job-status|{job['id']}", f"job-error|{job['id']}"):
                records.pop(k, None)
        print(f"done  {job['id']} in {time.perf_counter() - t:.0f} s: " + "; ".join(_brief(r) for r in recs), flush=True)
        save()
    data = save()
    print()
    print(render_text(data))
    print(f"\nwrote {out_dir / 'benchmarks.md'} and {json_path} (log {log_path})")
    return 0


# =====================================================================================
# Reporting
# =====================================================================================
def _si(x, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    for div, suf in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:.3g} {suf}{unit}".strip()
    return f"{x:.3g}{(' ' + unit) if unit else ''}"


def _mem(b):
    if b is None:
        return "n/a"
    return f"{b / 2**30:.2f} GiB" if b >= 2**30 else f"{b / 2**20:.0f} MiB"


def _s(x):
    return "—" if x is None else f"{x:.1f}"


def _mark(ok):
    return "✓" if ok else "✗"


def _rrs(x):
    return "—" if x is None else (f"{x:.3g}")


def _brief(r):
    k = r.get("kind")
    if r.get("error"):
        return f"{k} ERROR {r['error'][:120]}"
    if r.get("skipped"):
        return f"{k} skipped ({r['skipped']})"
    if k == "raw":
        return f"raw {r['task']} {r['envs']}: bare {_si(r.get('bare_env_steps_per_s'))}/s, wrapped {_si(r.get('wrapped_env_steps_per_s'))}/s"
    if k == "train":
        return f"train {r['task']} {r['envs']} RR {r['rr']:.3g}: {_si(r.get('env_steps_per_s'))} env steps/s, {_si(r.get('updates_per_s'))} upd/s, compile {_s(r.get('compile_s'))} s"
    if k == "brax":
        return f"brax {r['task']} {r['envs']} RR {r['rr']:.3g}: {_si(r.get('env_steps_per_s'))} env steps/s"
    if k == "learner":
        return f"learner {r['batch']}x{r['seq_len']} {_variant(r)}: {_si(r.get('updates_per_s'))} upd/s"
    if k == "ablation":
        v = r.get("env_steps_per_s") or r.get("wrapped_env_steps_per_s")
        return f"ablation {r['what']}={r['variant']}" + (f" RR {r['rr']:.3g}" if r.get("rr") else "") + f": {_si(v)} env steps/s"
    if k == "xla":
        v = r.get("env_steps_per_s") or r.get("wrapped_env_steps_per_s")
        return f"xla {r['variant']} {r.get('of')}" + (f" RR {r['rr']:.3g}" if r.get("rr") else "") + f": {_si(v)} env steps/s"
    if k == "scaling":
        return f"scaling {r['task']} {r['envs_per_device']}/device on {r['devices']}: {_si(r.get('env_steps_per_s'))} env steps/s"
    if k == "solve":
        return f"solve {r['method']}: solved={r.get('solved')} in {_s(r.get('wall_s'))} s"
    if k == "device":
        return f"{r['device_kind']}"
    return str(k)


def _rows(data):
    recs = data["records"]
    raw = {(r["task"], r["envs"]): r for r in recs if r.get("kind") == "raw" and not r.get("error")}
    brax = {(r["task"], r["envs"], r.get("rr_target")): r for r in recs if r.get("kind") == "brax"}
    train = sorted((r for r in recs if r.get("kind") == "train"), key=lambda r: (r["task"], r["envs"], r.get("rr_target") or 0))
    rows = []
    seen_raw = set()
    for r in train:
        key = (r["task"], r["envs"])
        seen_raw.add(key)
        rw = raw.get(key, {})
        bx = brax.get((r["task"], r["envs"], r.get("rr_target")), {})
        rows.append((r, rw, bx))
    for key, rw in raw.items():  # raw measured without a training run
        if key not in seen_raw:
            rows.append(({"task": key[0], "envs": key[1]}, rw, {}))
    return rows


def scaling_rows(data) -> list[tuple[dict, float | None]]:
    """The scaling records in table order, each with its efficiency against the 1-device record of
    the same task, envs per device and RR (None where that is missing or the row failed)."""
    sc = [r for r in data["records"] if r.get("kind") == "scaling"]
    one = {(r["task"], r["envs_per_device"], r.get("rr_target")): r.get("env_steps_per_s")
           for r in sc if r.get("devices") == 1 and r.get("env_steps_per_s")}
    rows = []
    for r in sorted(sc, key=lambda r: (r["task"], r["envs_per_device"], "devices" not in r, r.get("rr_target") or 0,
                                      r.get("devices") or 0)):
        base, sps = one.get((r["task"], r["envs_per_device"], r.get("rr_target"))), r.get("env_steps_per_s")
        rows.append((r, sps / (r["devices"] * base) if base and sps else None))
    return rows


def _targets(r, rw, bx, ratio, speedup):
    out = []
    fam = r["task"].split("-")[0]
    if ratio is not None and fam in ARM_FAMILIES and r.get("rr_target") == 1:
        out.append(f"ratio ≥ {TARGETS['ratio_rr1_arm']:.0%} {_mark(ratio >= TARGETS['ratio_rr1_arm'])}")
    if speedup is not None:
        out.append(f"≥ {TARGETS['speedup']:.0f}× Brax {_mark(speedup >= TARGETS['speedup'])}")
    if r.get("compile_s") is not None:
        out.append(f"compile ≤ {TARGETS['compile_s']:.0f} s {_mark(r['compile_s'] <= TARGETS['compile_s'])}")
    return ", ".join(out) or "—"


def _table_head(L: list, title: str, columns: list) -> int:
    """A section of the markdown: its heading and the header rows of its table; returns the column count."""
    L += [f"## {title}", "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return len(columns)


def _error_row(cells: list, msg: str, ncols: int) -> str:
    """A table row for a job that gave no numbers: its known cells, the message, blanks to `ncols`."""
    cells = [*map(str, cells), msg]
    return "|" + "".join(f" {c} |" if c else " |" for c in cells + [""] * (ncols - len(cells)))


def render_markdown(data: dict) -> str:
    dev = data["device"]
    L = []
    L.append("# Benchmarks")
    L.append("")
    L.append("Generated by `bench/bench.py` (`make bench`); every raw number is in `benchmarks.json` next to this file. "
             "What bounds each number, the profile and what changed since: [performance.md](performance.md).")
    L.append("")
    L.append(f"- card: **{dev['device_kind']}** ({dev['platform']}, {dev['device_count']} device(s) visible; one used "
             f"except in the scaling rows), {dev['cpus']} CPU cores")
    L.append(f"- jax {dev['jax']} (jaxlib {dev['jaxlib']}), flax {dev['flax']}, mujoco-mjx {dev['mujoco_mjx']}, "
             f"brax {dev['brax'] or data.get('brax_note') or 'not installed'}, Python {dev['python']}")
    if data.get("code"):
        L.append(f"- code version {data['code']} (`bench.code_version()`: hash of src/, envs_xml/, bench/)")
    L.append(f"- updated {data['updated']}" + (" — **quick smoke run (tiny sizes): numbers are not benchmarks**" if data.get("quick") else ""))
    L.append("- command(s), run in the repo root:")
    for c in data.get("commands", []):
        L.append(f"  - `{c}`")
    L.append("")
    L.append("Env steps are control steps of one env (physics substeps per control step: point mass 5, arm 4). "
             "RR = sampled transitions per inserted transition = updates_per_iter · batch · N / envs. "
             "Targets are for an H100.")
    L.append("")

    # main table
    rows = _rows(data)
    if rows:
        _main_table(L, data, rows)

    # Brax details
    bx_recs = [r for r in data["records"] if r.get("kind") == "brax"]
    if bx_recs:
        ncols = _table_head(L, "Brax SAC details", [
            "task", "envs", "batch (transitions)", "updates/step", "RR", "env steps/s", "updates/s", "sampled transitions/s",
            "t to eval 0 s", "t to 1st trained eval s", "training compile ≈ s", "epochs measured"])
        for r in sorted(bx_recs, key=lambda r: (r["task"], r["envs"])):
            if r.get("error") and not r.get("env_steps_per_s"):
                L.append(_error_row([r["task"], r["envs"], r.get("batch_transitions"), r.get("grad_updates_per_step"),
                                     _rrs(r.get("rr"))], f"error: {r['error'][:150]}", ncols))
                continue
            L.append(f"| {r['task']} | {r['envs']} | {r['batch_transitions']} | {r['grad_updates_per_step']} | {_rrs(r['rr'])} | "
                     f"{_si(r.get('env_steps_per_s'))} | {_si(r.get('updates_per_s'))} | {_si(r.get('sampled_transitions_per_s'))} | "
                     f"{_s(r.get('t_first_eval_s'))} | {_s(r.get('t_first_trained_eval_s'))} | {_s(r.get('train_compile_est_s'))} | "
                     f"{r.get('epochs_measured')} |")
        L.append("")
        L.append("Brax settings: policy 200-200 and two Q 200-200 (ELU; ours: policy 100-100, one Q 200-200, inference 100-100, "
                 "embedding), observation normalisation on, discount 0.99, learning rate 1e-4 (Table 1), τ 0.005, replay "
                 "capacity as ours, min replay = one window (N+1+H rows) per env as ours, one device; in these speed runs "
                 "16 eval envs (evaluations only pace its epochs and are not timed). Its observation is ours plus the one-hot task id (Brax SAC has no task input). Its "
                 "update samples single transitions (1-step TD) where ours samples B windows of N+1+H rows (Retrace over N).")
        L.append("")

    # learner microbenchmark
    lr = [r for r in data["records"] if r.get("kind") == "learner"]
    if lr:
        ncols = _table_head(L, "Learner alone (replay pre-filled)", [
            "batch × N", "hidden layers", "updates/s", "sampled transitions/s", "compile s", "peak memory", "target"])
        for r in sorted(lr, key=lambda r: (r["batch"], r.get("compute_dtype", "float32") != "float32", bool(r.get("fold_bias")),
                                           r.get("q_critics", 1))):
            dt = _variant(r)
            if r.get("error") or r.get("skipped"):
                L.append(_error_row([f"{r['batch']}×{r['seq_len']}", dt], r.get("error") or r.get("skipped"), ncols))
                continue
            tgt = []
            if r["batch"] == 256:
                tgt.append(f"≥ 5,000 updates/s {_mark(r['updates_per_s'] >= TARGETS['learner_updates'])}")
            if r["batch"] >= 4096:
                tgt.append(f"≥ 30 M transitions/s {_mark(r['sampled_transitions_per_s'] >= TARGETS['learner_transitions'])}")
            L.append(f"| {r['batch']}×{r['seq_len']} | {dt} | {_si(r.get('updates_per_s'))} | {_si(r.get('sampled_transitions_per_s'))} | "
                     f"{_s(r.get('compile_s'))} | {_mem(r.get('peak_bytes'))} | {', '.join(tgt) or '—'} |")
        L.append("")
        r0 = lr[0]
        L.append(f"Our `Learner.step` on a null env (free steps; {r0['envs']} envs, arm-sized spaces obs {r0['obs_size']}, "
                 f"action {r0['action_size']}, 2 tasks) with {r0['updates_per_iter']} updates per iteration, so acting is "
                 "a negligible share; Table 1 networks (policy 100-100, Q 200-200, inference 100-100 over H+1 = 6 states), "
                 "Retrace over N = 10, Adam, Polyak target. Hidden layers bfloat16: `compute_dtype=bfloat16`, mixed "
                 "precision (parameters, output layers, losses and Adam in float32). Bias folded: `fold_bias=true`, each "
                 "layer's bias inside its matmul (`networks.FoldedDense`: the same parameters, no bias-gradient reduction). "
                 "2 critics: `q_critics=2`, clipped double-Q (`networks.QEnsemble`).")
        L.append("")

    # ablations: the speed choices, side by side in one process
    ab = [r for r in data["records"] if r.get("kind") == "ablation"]
    if ab:
        ncols = _table_head(L, "Ablations (side by side, one process)", [
            "what", "variant", "task", "envs", "RR (B×N, U)", "env steps/s", "updates/s", "compile s"])
        for r in ab:
            if r.get("error") or r.get("skipped"):
                L.append(_error_row([r["what"], r["variant"], r["task"], r["envs"], ""], r.get("error") or r.get("skipped"), ncols))
                continue
            if r["what"] == "gate":
                L.append(f"| gate | {r['variant']} | {r['task']} | {r['envs']} | {_rrs(r['rr'])} ({r['batch']}×{r['seq_len']}, "
                         f"{r['updates_per_iter']}) | {_si(r.get('env_steps_per_s'))} | {_si(r.get('updates_per_s'))} | {_s(r.get('compile_s'))} |")
            else:
                L.append(f"| solver | {r['variant']} (iterations {r['iterations']}, ls {r['ls_iterations']}) | {r['task']} | "
                         f"{r['envs']} | {r.get('actions', 'random')} actions, wrapped env | {_si(r.get('wrapped_env_steps_per_s'))} | — | "
                         f"{_s(r.get('wrapped_compile_s'))} |")
        L.append("")
        L.append("gate: how the learner skips updates until the replay is ready — `lax.cond` (a branch in the compiled "
                 "loop, the default) or the mask (updates always computed, kept only when ready). solver: the point-mass "
                 "scene's Newton caps against MuJoCo's defaults.")
        L.append("")

    # XLA's command buffers, one process per setting
    xl = [r for r in data["records"] if r.get("kind") == "xla"]
    if xl:
        ncols = _table_head(L, "XLA command buffers (one process per setting)", [
            "setting", "XLA_FLAGS", "task", "envs", "raw (wrapped) env steps/s", "train RR 1 env steps/s", "train / raw",
            "updates/s", "compile s"])
        order = [v for v, _ in XLA_VARIANTS]
        by = defaultdict(dict)
        for r in xl:
            by[(r["variant"], r["task"], r["envs"])][r.get("of") or "error"] = r
        for (variant, task, E), rs in sorted(by.items(), key=lambda kv: (kv[0][1], kv[0][2], order.index(kv[0][0]) if kv[0][0] in order else 99)):
            raw, tr = rs.get("raw", {}), rs.get("train", {})
            flags = raw.get("xla_flags") or tr.get("xla_flags")
            flags = f"`{flags}`" if flags else "—"
            bad = next((x for x in rs.values() if x.get("error") or x.get("skipped")), None)
            if bad and not tr.get("env_steps_per_s"):
                L.append(_error_row([variant, flags, task, E, ""], bad.get("error") or bad.get("skipped"), ncols))
                continue
            w, t = raw.get("wrapped_env_steps_per_s"), tr.get("env_steps_per_s")
            L.append(f"| {variant} | {flags} | {task} | {E} | {_si(w)} | {_si(t)} | {f'{t / w:.2f}' if w and t else '—'} | "
                     f"{_si(tr.get('updates_per_s'))} | {_s(tr.get('compile_s'))} |")
        L.append("")
        L.append("`python bench/bench.py --sections xla`: each setting in its own process (XLA reads XLA_FLAGS once); the "
                 "learner and its config are the train rows' (RR 1). Command buffers record a run of kernels as one CUDA "
                 "graph; XLA ends a graph at a while loop or conditional unless WHILE / CONDITIONAL are enabled, and "
                 "reads a loop's condition back to the host every trip.")
        L.append("")

    # scaling over devices
    sc = scaling_rows(data)
    if sc:
        ncols = _table_head(L, "Scaling over devices (weak: the same envs and batch per device)", [
            "task", "envs per device", "RR (B×N per device, U)", "devices", "envs", "env steps/s", "updates/s",
            "sampled transitions/s", "efficiency", "compile s", "peak memory (device 0)"])
        for r, eff in sc:
            head = [r["task"], r["envs_per_device"], f"{_rrs(r.get('rr'))} ({r['batch'] // r['devices']}×{r['seq_len']}, "
                    f"{r['updates_per_iter']})" if r.get("batch") else "", r.get("devices", "—"), r.get("envs", "—")]
            if r.get("error") or r.get("skipped"):
                L.append(_error_row(head, r.get("error") or r.get("skipped"), ncols))
                continue
            L.append("| " + " | ".join(map(str, head)) + f" | {_si(r.get('env_steps_per_s'))} | {_si(r.get('updates_per_s'))} | "
                     f"{_si(r.get('sampled_transitions_per_s'))} | {'—' if eff is None else f'{eff:.2f}'} | "
                     f"{_s(r.get('compile_s'))} | {_mem(r.get('peak_bytes'))} |")
        L.append("")
        L.append("`python bench/bench.py --sections scaling --sizes E [--devices 1,2,4,8]`: each device count trains "
                 "through `train.build_learner`, what `DEVICES=D` runs (one device: the plain learner; D devices: "
                 "`skill_mjx.parallel`, a `shard_map` over a 1-D mesh, one shard of envs, replay and batch per device, "
                 "gradients and losses averaged with `pmean` every update). An update is one synchronous update of all D "
                 "shards over the D-times batch, so at a fixed RR updates/s stays flat when scaling is perfect and env "
                 "steps/s grows D-fold. Efficiency = env steps/s at D / (D × env steps/s at 1), the 1-device row of the same "
                 "task, envs per device and RR. The device counts run one after another in one process (peak memory is "
                 "device 0's and includes the earlier counts').")
        L.append("")

    # time to solve
    sv = [r for r in data["records"] if r.get("kind") == "solve"]
    if sv:
        ncols = _table_head(L, f"Time to solve {SOLVE_TASK} (eval success ≥ {SOLVE_THRESHOLD})", [
            "method", "envs", "batch", "updates/iter", "RR", "solved", "wall s (compile incl.)", "env steps", "first eval s",
            "best success"])
        for r in sorted(sv, key=lambda r: r["method"]):
            if r.get("error"):
                L.append(_error_row([r["method"], r.get("envs"), "", "", ""], f"error: {r['error'][:150]}", ncols))
                continue
            batch = f"{r['batch']}×{r['seq_len']}" if r.get("batch") else f"{r.get('batch_transitions')} transitions"
            first = r.get("first_chunk_s") if r["method"] == "ours" else r.get("t_first_eval_s")
            best = r.get("best_success")
            L.append(f"| {r['method']} | {r['envs']} | {batch} | {r.get('updates_per_iter') or r.get('grad_updates_per_step')} | "
                     f"{_rrs(r.get('rr'))} | {'yes' if r.get('solved') else 'no'} | {_s(r.get('wall_s'))} | {_si(r.get('env_steps'))} | "
                     f"{_s(first)} | {'—' if best is None else f'{best:.2f}'} |")
        L.append("")
        L.append(f"Ours: `experiments/{SOLVE_TASK}.yaml` (its learning rates, α, τ) with the envs, batch and updates per "
                 "iteration above (its replay ratio, 20, kept at GPU env counts), evaluated after every chunk with the fixed "
                 "protocol (`skill_mjx.evaluation`: 8 embedding samples × 4 episodes, mean action, success = in a goal at "
                 "the episode's last step); wall time from building the learner (compile included, evaluations included). "
                 "Brax: the same envs, batch (B·N transitions), updates per step, learning rate (the policy's), τ and "
                 "discount, an evaluation every as many env steps as ours, and the same success definition measured by "
                 "Brax's own evaluator through the adapter's `last_success` metric (128 eval envs, deterministic policy); "
                 "wall time from the `train()` call. First eval s: ours = build + compile + first chunk; Brax = its step-0 "
                 "evaluation.")
        L.append("")

    # notes
    problems = [r for r in data["records"] if r.get("error") or r.get("skipped")]
    if problems or data.get("notes"):
        L.append("## Notes")
        L.append("")
        for r in problems:
            what = r.get("job", r.get("kind"))
            msg = r.get("error") or r.get("skipped")
            tail = f" (log: {r['log_tail'][-300:]})" if r.get("log_tail") else ""
            L.append(f"- `{what}` ({r.get('kind')}): {msg}{tail}")
        for n in data.get("notes", []):
            L.append(f"- `{n['job']}`: {n['note']}")
        L.append("")
    return "\n".join(L)


def _main_table(L, data, rows):
    _table_head(L, "Training speed vs the raw simulator and Brax SAC", [
        "section", "task", "envs", "RR (B×N, U)", "ours env steps/s", "raw env steps/s (mjx / task / wrapped)", "ratio",
        "Brax env steps/s", "speed-up", "updates/s (ours / Brax)", "compile s (ours / Brax 1st eval)",
        "peak memory (ours / Brax)", "targets"])
    for r, rw, bx in rows:
        ours = r.get("env_steps_per_s")
        bare = rw.get("bare_env_steps_per_s")
        ratio = ours / bare if ours and bare else None
        bsps = bx.get("env_steps_per_s")
        speedup = ours / bsps if ours and bsps else None
        if r.get("error") or r.get("skipped"):
            ours_s = "error" if r.get("error") else "skipped"
        else:
            ours_s = _si(ours)
        rr = f"{_rrs(r.get('rr'))} ({r['batch']}×{r['seq_len']}, {r['updates_per_iter']})" if r.get("batch") else "—"
        brax_s = "error" if bx.get("error") and not bsps else (_si(bsps) if bx else (data.get("brax_note") or "not run") if r.get("rr_target") in (32, 32.0) else "—")
        L.append(
            f"| {'train' if r.get('batch') else 'raw'} | {r['task']} | {r['envs']} | {rr} | {ours_s} | "
            f"{_si(rw.get('mjx_env_steps_per_s'))} / {_si(bare)} / {_si(rw.get('wrapped_env_steps_per_s'))} | "
            f"{'—' if ratio is None else f'{ratio:.2f}'} | {brax_s} | "
            f"{'—' if speedup is None else f'{speedup:.1f}×'} | {_si(r.get('updates_per_s'))} / {_si(bx.get('updates_per_s'))} | "
            f"{_s(r.get('compile_s'))} / {_s(bx.get('t_first_trained_eval_s'))} | {_mem(r.get('peak_bytes'))} / {_mem(bx.get('peak_bytes')) if bx else '—'} | "
            f"{_targets(r, rw, bx, ratio, speedup)} |"
        )
    L.append("")
    L.append("- **ours**: `Learner.step` (one compiled chunk of `chunk_iters` iterations of: act in all envs, insert, "
             "`updates_per_iter` updates of all four networks, target update), AOT-compiled first (compile = trace + lower + "
             "XLA compile of the chunk), then warm-up chunks until every iteration learns, then chunks timed for the measure "
             "window (grouped dispatch, blocked on the result). Table 1 networks and defaults; N = 10.")
    L.append("- **raw**, uniform random actions, same env count: **mjx** = the simulator alone (`mjx.step` × substeps, "
             "`bench/env_speed.py`'s `raw_fn`); **task** = the task's own `vmap(env.step)` (physics, observation, reward), "
             "both one episode-length scan per call from a reset state (reset not timed); **wrapped** = the learner's env "
             "(`wrap`: episode limit, non-finite guard, auto-reset) in a donated scan of `chunk_iters` steps. "
             "**Ratio = ours / task** (the ceiling of training on that task).")
    L.append("- **Brax**: `brax.training.agents.sac.train` through `bench/brax_adapter.py`, same env count, batch = B·N "
             "transitions, `grad_updates_per_step` = our U (same RR); env steps/s = median of its own `training/sps` over "
             "the epochs after the first (the first includes its compile); updates/s = that × U / envs. "
             "'Brax 1st eval' = seconds from the `train()` call to its first evaluation after training "
             "(env init, eval compile, prefill, training-epoch compile, one epoch).")
    L.append("- peak memory: the device allocator's `peak_bytes_in_use` of the job's process (each job runs in its own "
             "process; the train rows of one size share one process, so the later row's peak includes the earlier's); "
             "XLA's footprint of each compiled chunk alone is `program_bytes` in the JSON. n/a on CPU.")
    L.append("")


def render_text(data: dict) -> str:
    """The short table printed last."""
    dev = data["device"]
    lines = [f"{dev['device_kind']} | jax {dev['jax']} | brax {dev['brax'] or data.get('brax_note') or 'not installed'}"
             + (" | QUICK (tiny sizes)" if data.get("quick") else "")]
    hdr = f"{'task':<20} {'envs':>6} {'RR':>5} {'ours/s':>9} {'mjx/s':>9} {'task/s':>9} {'ratio':>6} {'brax/s':>9} {'x brax':>7} {'upd/s':>8} {'comp s':>7} {'peak':>9}"
    lines += [hdr, "-" * len(hdr)]
    for r, rw, bx in _rows(data):
        ours, bare, bsps = r.get("env_steps_per_s"), rw.get("bare_env_steps_per_s"), bx.get("env_steps_per_s")
        ratio = f"{ours / bare:.2f}" if ours and bare else "—"
        sp = f"{ours / bsps:.1f}" if ours and bsps else "—"
        o = "ERR" if r.get("error") else _si(ours)
        b = "ERR" if (bx.get("error") and not bsps) else _si(bsps)
        lines.append(f"{r['task']:<20} {r['envs']:>6} {_rrs(r.get('rr')):>5} {o:>9} {_si(rw.get('mjx_env_steps_per_s')):>9} {_si(bare):>9} {ratio:>6} {b:>9} {sp:>7} "
                     f"{_si(r.get('updates_per_s')):>8} {_s(r.get('compile_s')):>7} {_mem(r.get('peak_bytes')):>9}")
    for r in sorted((r for r in data["records"] if r.get("kind") == "learner"), key=lambda r: r["batch"]):
        if r.get("updates_per_s"):
            lines.append(f"learner {r['batch']}x{r['seq_len']} {_variant(r)}: {_si(r['updates_per_s'])} updates/s, "
                         f"{_si(r['sampled_transitions_per_s'])} transitions/s, compile {_s(r.get('compile_s'))} s")
        else:
            lines.append(f"learner {r['batch']}x{r['seq_len']} {_variant(r)}: {r.get('error') or r.get('skipped')}")
    for r, eff in scaling_rows(data):
        if r.get("env_steps_per_s"):
            lines.append(f"scaling {r['task']} {r['envs_per_device']}/device RR {_rrs(r.get('rr'))} on {r['devices']}: "
                         f"{_si(r['env_steps_per_s'])} env steps/s, {_si(r.get('updates_per_s'))} upd/s"
                         + ("" if eff is None else f", efficiency {eff:.2f}"))
        else:
            lines.append(f"scaling {r['task']} {r['envs_per_device']}/device on {r.get('devices', '?')}: "
                         f"{r.get('error') or r.get('skipped')}")
    for r in sorted((r for r in data["records"] if r.get("kind") == "solve"), key=lambda r: r["method"]):
        if r.get("error"):
            lines.append(f"solve {r['method']}: ERROR {r['error'][:100]}")
        else:
            best = r.get("best_success")
            lines.append(f"solve {SOLVE_TASK} {r['method']}: {'solved' if r.get('solved') else 'NOT solved'} in {_s(r.get('wall_s'))} s "
                         f"({_si(r.get('env_steps'))} env steps, best success {'—' if best is None else f'{best:.2f}'})")
    errs = [r for r in data["records"] if r.get("error")]
    skipped = [n for n in data.get("notes", []) if n["note"].startswith("not run")]
    if errs or skipped:
        lines.append(f"{len(errs)} error(s), {len(skipped)} job(s) not run for budget: see Notes in benchmarks.md")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
