#!/usr/bin/env python
"""Where the time of one learner update goes on the GPU: a device trace of the learner alone, or of
a whole training iteration on a task.

Builds the learner micro-benchmark's program (`bench.py` section `learner`: a 16-env null env,
`--updates` updates per iteration, replay pre-filled) or, with `--task`, the training program of
`make bench`'s train rows on that task (`--envs` envs, `--batch`, `--updates`), runs it under
`jax.profiler.trace`, and
reads the trace back (`jax.profiler.ProfileData`): the kernels on the GPU's streams, their
durations and the gaps between them. Per update it reports

* kernels, and the GPU's busy time (the union of kernel intervals) against the wall time: a busy
  fraction near 1 means the update is bound by the kernels themselves (make them fewer or
  cheaper); a low one means the GPU waits between kernels (launches, loop read-backs, syncs);
* the median kernel and the median gap between consecutive kernels;
* the kernels that take the most time, by name, each with the source op it was fused from
  (the `op_name` metadata of the compiled HLO instruction of the same name; cuBLAS / cuDNN
  kernels have library names and no entry);
* per training iteration, the kernels and busy time of each phase, by the learner's named scopes
  in that metadata (`PHASES`: acting, the env step, the replay insert, the replay sample, the rest
  of the updates; `other` = ops outside them, such as the chunk's loop and its metrics;
  `unattributed` = library kernels).

    python bench/profile_learner.py [--batch 256] [--updates 50] [--chunks 3] [--json out.json]
                                    [--trace-dir DIR] [--set compute_dtype=bfloat16]
    python bench/profile_learner.py --task pointmass-leftright --envs 1024 --batch 102 --updates 1

`span_us_per_update` (first to last kernel of the traced chunks, per update) is the figure to
read; `wall_us_per_update_traced` includes the profiler's own start and stop and overstates it.
On a CPU there are no device streams; the script then says so and reports the wall time only.
"""

from __future__ import annotations

import argparse
import glob
import gzip
import json
import re
import shutil
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "bench"))


def _union(intervals: list[tuple[float, float]]) -> float:
    """Total length covered by [start, end) intervals (ns)."""
    total, cur_s, cur_e = 0.0, None, None
    for s, e in sorted(intervals):
        if cur_e is None or s > cur_e:
            if cur_e is not None:
                total += cur_e - cur_s
            cur_s, cur_e = s, e
        else:
            cur_e = max(cur_e, e)
    if cur_e is not None:
        total += cur_e - cur_s
    return total


_INST = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?metadata=\{[^}]*?op_name=\"([^\"]+)\"")
# (jax 0.11's compiled GPU programs name inlined calls `eval_jaxpr/`: "eval_jaxpr/act/env/vmap()/...")
_NOISE = re.compile(r"jit\(chunk\)/|while/body/|closed_call/|eval_jaxpr/|cond/branch_\d+_fun/")


def kernel_sources(hlo_text: str) -> dict[str, str]:
    """{kernel name: source op} from a compiled program's HLO text. A GPU kernel is named after
    its HLO instruction with '.' and '-' as '_' (fusion `input_reduce_fusion.9` runs as kernel
    `input_reduce_fusion_9`); the op is the instruction's `op_name`, less the loop and call
    scopes every op of the chunk shares."""
    out = {}
    for line in hlo_text.splitlines():
        m = _INST.match(line)
        if m:
            out[re.sub(r"[.\-]", "_", m.group(1))] = source_op(m.group(2))
    return out


def source_op(op_name: str) -> str:
    """An op's name stack less the loop, call and branch scopes that say nothing of its phase."""
    return _NOISE.sub("", op_name)


def stream_kernels(path: str) -> dict[str, list[tuple[str, float, float]]]:
    """{device plane: [(kernel name, start ns, end ns)]} from the stream lines of a trace."""
    from jax.profiler import ProfileData

    data = ProfileData.from_file(path)
    out: dict[str, list] = {}
    for plane in data.planes:
        if not plane.name.startswith("/device:"):
            continue
        ev = [(e.name, e.start_ns, e.end_ns) for line in plane.lines if line.name.startswith("Stream")
              for e in line.events]
        if ev:
            out[plane.name] = ev
    return out


# the learner's named scopes (learner.py, `iteration`), finest first; a kernel's phase is the first
# that its source op starts with
PHASES = ("act/env", "act/insert", "act", "learn/sample", "learn")


def phase_of(source: str | None) -> str:
    if source is None:
        return "unattributed"
    return next((ph for ph in PHASES if source == ph or source.startswith(ph + "/")), "other")


def by_phase(kernels: list[tuple[str, float, float]], iterations: int, sources: dict) -> dict:
    """{phase: kernels and busy µs per iteration} (busy = the union of the phase's own intervals)."""
    groups: dict[str, list] = defaultdict(list)
    for name, s, e in kernels:
        groups[phase_of(sources.get(name))].append((s, e))
    return {ph: {"kernels_per_iter": len(iv) / iterations, "busy_us_per_iter": _union(iv) / 1e3 / iterations}
            for ph, iv in sorted(groups.items(), key=lambda kv: -_union(kv[1]))}


def summarise(kernels: list[tuple[str, float, float]], updates: int, top: int = 15, sources: dict | None = None,
              iterations: int | None = None) -> dict:
    kernels = sorted(kernels, key=lambda k: k[1])
    durs = [e - s for _, s, e in kernels]
    gaps = [max(0.0, kernels[i + 1][1] - kernels[i][2]) for i in range(len(kernels) - 1)]
    span = kernels[-1][2] - kernels[0][1]
    busy = _union([(s, e) for _, s, e in kernels])
    by_name: dict[str, list[float]] = defaultdict(list)
    for (name, s, e) in kernels:
        by_name[name].append(e - s)
    heavy = sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:top]
    out = {} if not iterations else {
        "span_us_per_iter": span / 1e3 / iterations, "busy_us_per_iter": busy / 1e3 / iterations,
        "phases": by_phase(kernels, iterations, sources or {}),
    }
    return {
        **out,
        "kernels": len(kernels),
        "kernels_per_update": len(kernels) / updates,
        "span_us_per_update": span / 1e3 / updates,
        "busy_us_per_update": busy / 1e3 / updates,
        "busy_frac": busy / span if span > 0 else None,
        "kernel_us_median": statistics.median(durs) / 1e3,
        "gap_us_median": statistics.median(gaps) / 1e3 if gaps else None,
        "top": [{"name": n[:120], "source": (sources or {}).get(n), "count_per_update": len(d) / updates,
                 "us_per_update": sum(d) / 1e3 / updates, "share_of_busy": sum(d) / busy if busy else None}
                for n, d in heavy],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default=None, help="a task's training program instead of the learner alone")
    p.add_argument("--envs", type=int, default=16, help="envs (with --task)")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--updates", type=int, default=50, help="updates per iteration (the benchmark's 50)")
    p.add_argument("--chunk-iters", type=int, default=10)
    p.add_argument("--chunks", type=int, default=3, help="chunks traced after warm-up")
    p.add_argument("--trace-dir", default=None, help="keep the trace here (default: a temporary folder)")
    p.add_argument("--json", default=None)
    p.add_argument("--hlo-out", default=None, help="also write the compiled program's HLO text here (gzip if it ends in .gz): "
                   "a kernel's instruction, shapes and fusion, to read offline")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="extra Config fields (e.g. compute_dtype=bfloat16)")
    a = p.parse_args(argv)

    import jax

    from bench import bench_config, null_env
    from skill_mjx.config import from_dict, parse_overrides
    from skill_mjx.learner import hparams_from, make_train_step

    if a.task:
        from skill_mjx import envs

        env = envs.make(a.task)
        base = bench_config(a.task, a.envs, a.batch, a.updates, a.chunk_iters)
    else:
        env = null_env()
        base = bench_config("null", 16, a.batch, a.updates, a.chunk_iters, learning_starts=0)
    cfg = from_dict(parse_overrides(a.set), base=base)
    learner = make_train_step(cfg, env)
    ts = learner.init(jax.random.PRNGKey(0), hparams_from(cfg))
    step = learner.step.lower(ts).compile()
    for _ in range(50):  # warm-up until every iteration learns
        ts, m = step(ts)
        if float(m["learner/ready_frac"]) >= 1.0:
            break
    ts, m = step(ts)
    jax.block_until_ready(ts)
    u0, i0 = int(ts.updates), int(ts.iteration)
    trace_dir = a.trace_dir or tempfile.mkdtemp(prefix="skill_mjx_trace_")
    t = time.perf_counter()
    with jax.profiler.trace(trace_dir):
        for _ in range(a.chunks):
            ts, m = step(ts)
        jax.block_until_ready(ts)
    wall = time.perf_counter() - t
    updates, iterations = int(ts.updates) - u0, int(ts.iteration) - i0
    rec = {"backend": jax.default_backend(), "device": str(jax.devices()[0].device_kind), "task": a.task or "null",
           "envs": cfg.num_envs, "iterations_traced": iterations, "batch": a.batch,
           "seq_len": cfg.seq_len, "updates_per_iter": a.updates, "chunk_iters": a.chunk_iters,
           "updates_traced": updates, "wall_us_per_update_traced": wall / updates * 1e6, "overrides": a.set}
    files = sorted(glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True))
    planes = stream_kernels(files[-1]) if files else {}
    if not a.trace_dir:
        shutil.rmtree(trace_dir, ignore_errors=True)
    if not planes:
        rec["note"] = "no device streams in the trace (CPU backend): wall time only"
    hlo = step.as_text()
    sources = kernel_sources(hlo) if planes else {}
    if a.hlo_out:
        opener = gzip.open if a.hlo_out.endswith(".gz") else open
        with opener(a.hlo_out, "wt") as f:
            f.write(hlo)
    for name, ks in planes.items():
        rec[name] = summarise(ks, updates, sources=sources, iterations=iterations)
    text = json.dumps(rec, indent=1)
    print(text)
    if a.json:
        Path(a.json).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
